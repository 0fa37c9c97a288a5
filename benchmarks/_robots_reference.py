"""The robots of paper Section V, eq. (18), written out by hand for the baselines.

Standalone on purpose (numpy, plus symengine for jitcdde): the simulator benchmark
must not depend on the model-file pipeline, and this file can later be replaced by
(and cross-checked against) the model file.

State of robot i: ``x_i = (px, py, θ)``;
``ẋ_i = f_i(x_t) + R(θ_i) J⁻ᵀ ρ_w u_i`` with
``f_il = Σ_{j≠i} k (x_il(t) − x_jl(t−τ)) / (‖p_i(t) − p_j(t−τ)‖ + ε)``, l ∈ {1, 2},
``f_i3 = 0``: each robot sees its neighbours through the delay τ = Δ = 0.5 and itself
now (the j = i term is identically zero then, so it is left out).  Choices the paper
leaves open (DESIGN §1, correction 10): k = 0.05, ε = 0.1, all-to-all graph,
targets and starts below.

The fixed feedback inverts the input map, ``u_i = M(θ_i)⁻¹ (−K e_i)`` with
``e_i = (p_i − q_i, θ_i)`` and ``M(θ) = R(θ) J⁻ᵀ ρ_w`` (``M⁻¹ = Jᵀ R(θ)ᵀ / ρ_w``), so the
closed loop is ``ẋ_i = f_i − K e_i``: the coupling is bounded by ``k (p−1)``, so with
K = 1 every robot settles near its target (the benchmark prints how close).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

RHO_W = 0.02
L_BODY = 0.2
C6, S6 = np.cos(np.pi / 6), np.sin(np.pi / 6)
J = np.array([[0.0, C6, -C6], [-1.0, S6, S6], [L_BODY, L_BODY, L_BODY]])
J_INV_T = np.linalg.inv(J).T


def _targets(p: int) -> np.ndarray:
    ang = 2 * np.pi * np.arange(p) / p + np.pi / 3
    return 1.5 * np.stack([np.cos(ang), np.sin(ang)], axis=1) * max(1.0, p / 4)


def _starts(p: int) -> np.ndarray:
    ang = 2 * np.pi * np.arange(p) / p
    return 2.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1) * max(1.0, p / 4)


@dataclass(frozen=True)
class Robots:
    """Parameters of the p-robot closed loop (Section V with the choices above)."""

    p: int = 4
    k: float = 0.05
    eps: float = 0.1
    tau: float = 0.5
    gain: float = 1.0
    targets: np.ndarray = field(default=None)  # type: ignore[assignment]
    starts: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.p < 2:
            raise ValueError(f"p={self.p!r} must be at least 2 robots")
        if self.targets is None:
            object.__setattr__(self, "targets", _targets(self.p))
        if self.starts is None:
            object.__setattr__(self, "starts", _starts(self.p))

    @property
    def n(self) -> int:
        return 3 * self.p


def initial_histories(r: Robots, batch: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Linear histories ξ(θ) = x0 + θ v (θ ∈ [−τ, 0]) for ``batch`` members.

    Member 0 is the nominal start at rest-ish; the others are perturbed starts and
    velocities from ``numpy.random.default_rng(seed)``.  Returns ``x0, v`` ``(B, 3p)``.
    """
    rng = np.random.default_rng(seed)
    base = np.concatenate([r.starts, np.zeros((r.p, 1))], axis=1).ravel()
    x0 = base + rng.normal(scale=0.3, size=(batch, r.n))
    v = rng.normal(scale=0.2, size=(batch, r.n))
    x0[0], v[0] = base, 0.1 * np.ones(r.n)
    return x0, v


def coupling(r: Robots, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """f(x_t) of eq. (18) for states ``x`` and delayed states ``xd``, both (B, p, 3)."""
    diff = x[:, :, None, :2] - xd[:, None, :, :2]  # (B, i, j, 2)
    dist = np.sqrt(np.sum(diff * diff, axis=-1))
    w = r.k / (dist + r.eps)
    idx = np.arange(r.p)
    w[:, idx, idx] = 0.0
    f = np.zeros_like(x)
    f[:, :, :2] = np.einsum("bij,bijl->bil", w, diff)
    return f


def input_apply(theta: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``R(θ) J⁻ᵀ ρ_w u`` for θ (B, p) and u (B, p, 3)."""
    v = RHO_W * np.einsum("lk,bik->bil", J_INV_T, u)
    c, s = np.cos(theta), np.sin(theta)
    out = np.empty_like(v)
    out[..., 0] = c * v[..., 0] - s * v[..., 1]
    out[..., 1] = s * v[..., 0] + c * v[..., 1]
    out[..., 2] = v[..., 2]
    return out


def feedback(r: Robots, x: np.ndarray) -> np.ndarray:
    """``u = M(θ)⁻¹ (−K e)`` with ``M⁻¹ = Jᵀ R(θ)ᵀ / ρ_w``: (B, p, 3)."""
    e = x.copy()
    e[..., :2] -= r.targets
    w = -r.gain * e
    c, s = np.cos(x[..., 2]), np.sin(x[..., 2])
    rt = np.empty_like(w)
    rt[..., 0] = c * w[..., 0] + s * w[..., 1]
    rt[..., 1] = -s * w[..., 0] + c * w[..., 1]
    rt[..., 2] = w[..., 2]
    return np.einsum("kl,bik->bil", J, rt) / RHO_W  # Jᵀ applied: (Jᵀ v)_l = Σ_k J_kl v_k


def closed_loop(r: Robots, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """ẋ of the closed loop for flat states (B, 3p): f + M(θ) u(x)."""
    B = x.shape[0]
    X = x.reshape(B, r.p, 3)
    Xd = xd.reshape(B, r.p, 3)
    u = feedback(r, X)
    return (coupling(r, X, Xd) + input_apply(X[..., 2], u)).reshape(B, r.n)


def jitcdde_equations(r: Robots) -> list:
    """The same closed loop as symengine expressions for jitcdde (``y(i, t−τ)``)."""
    import symengine as se
    from jitcdde import t, y

    exprs = []
    for i in range(r.p):
        px, py, th = y(3 * i), y(3 * i + 1), y(3 * i + 2)
        fx = fy = 0
        for j in range(r.p):
            if j == i:
                continue
            dx = px - y(3 * j, t - r.tau)
            dy = py - y(3 * j + 1, t - r.tau)
            w = r.k / (se.sqrt(dx**2 + dy**2) + r.eps)
            fx += w * dx
            fy += w * dy
        e = [px - float(r.targets[i, 0]), py - float(r.targets[i, 1]), th]
        w = [-r.gain * ei for ei in e]
        c, s = se.cos(th), se.sin(th)
        rt = [c * w[0] + s * w[1], -s * w[0] + c * w[1], w[2]]
        u = [sum(float(J[k, m]) * rt[k] for k in range(3)) / RHO_W for m in range(3)]
        v = [RHO_W * sum(float(J_INV_T[m, k]) * u[k] for k in range(3)) for m in range(3)]
        exprs += [fx + c * v[0] - s * v[1], fy + s * v[0] + c * v[1], v[2]]
    return exprs
