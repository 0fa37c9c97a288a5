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
_INPUT_T = (RHO_W * J_INV_T).T  # u @ _INPUT_T = ρ_w J⁻ᵀ u, row-wise
_FEEDBACK = J / RHO_W  # v @ _FEEDBACK = Jᵀ v / ρ_w, row-wise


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
        object.__setattr__(self, "_offset",
                           np.concatenate([self.targets, np.zeros((self.p, 1))], axis=1))
        # the pair weights' numerator: k off the diagonal, 0 on it (no j = i term)
        object.__setattr__(self, "_k_offdiag", self.k * (1.0 - np.eye(self.p)))

    @property
    def n(self) -> int:
        return 3 * self.p

    @property
    def offset(self) -> np.ndarray:
        """The equilibrium (q_i, 0) per robot, (p, 3): ``e = x − offset``."""
        return self._offset

    @property
    def k_offdiag(self) -> np.ndarray:
        """``k (1 − δ_ij)``, (p, p): the coupling gain of each ordered pair."""
        return self._k_offdiag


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


def _plane(a: np.ndarray) -> np.ndarray:
    """The positions of (…, p, 3) robot states as complex numbers ``px + i py``, (…, p).

    A zero-copy view (each robot's ``(px, py)`` pair is contiguous), and it is written
    through: planar vectors as complex numbers turn a rotation by θ into one product
    with ``e^{iθ}`` and a distance into one ``abs``.
    """
    return a[..., :2].view(np.complex128)[..., 0]


def coupling(r: Robots, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """f(x_t) of eq. (18) for states ``x`` and delayed states ``xd``, both (B, p, 3)."""
    f = np.zeros_like(x)
    pf = _plane(f)
    pf[...] = coupling_plane(r, _plane(x), _plane(xd))
    return f


def coupling_plane(r: Robots, P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The planar coupling ``f_i1 + i f_i2`` from positions ``P`` and delayed ``Q`` (B, p).

    ``f_i = Σ_{j≠i} k (p_i − q_j) / (|p_i − q_j| + ε)`` with positions as complex
    numbers (q = delayed positions): the (B, p, p) differences, one weight per pair
    (``k`` off the diagonal, 0 on it, so the j = i term vanishes), and one row-wise dot.
    """
    D = P[:, :, None] - Q[:, None, :]  # (B, i, j)
    w = r.k_offdiag / (np.abs(D) + r.eps)
    return _rowdot(w, D)


def _rowdot_einsum(w: np.ndarray, D: np.ndarray) -> np.ndarray:
    return np.einsum("bij,bij->bi", w, D)


#: ``Σ_j w_ij D_ij`` for real ``w``, complex ``D`` (B, p, p) -> (B, p); ``np.vecdot``
#: (numpy >= 2) conjugates its first argument, which is void for a real ``w``
_rowdot = getattr(np, "vecdot", _rowdot_einsum)


def input_apply(theta: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``R(θ) J⁻ᵀ ρ_w u`` for θ (B, p) and u (B, p, 3)."""
    v = u @ _INPUT_T  # (J⁻ᵀ ρ_w u)_l = Σ_k (ρ_w J⁻ᵀ)_lk u_k
    pv = _plane(v)
    pv *= np.exp(theta * 1j)  # R(θ) on (v_1, v_2) is the product with e^{iθ}; v_3 unchanged
    return v


def feedback(r: Robots, x: np.ndarray) -> np.ndarray:
    """``u = M(θ)⁻¹ (−K e)`` with ``M⁻¹ = Jᵀ R(θ)ᵀ / ρ_w``: (B, p, 3)."""
    w = (r.offset - x) * r.gain  # −K e, e = (p − q, θ)
    pw = _plane(w)
    pw *= np.exp(x[..., 2] * -1j)  # R(θ)ᵀ = R(−θ)
    return w @ _FEEDBACK  # (Jᵀ v)_l / ρ_w = Σ_k v_k J_kl / ρ_w


def feedback_flat(r: Robots, x: np.ndarray) -> np.ndarray:
    """:func:`feedback` for flat states (B, 3p) -> (B, 3p)."""
    return feedback(r, x.reshape(x.shape[0], r.p, 3)).reshape(x.shape)


def open_loop_flat(r: Robots, x: np.ndarray, xd: np.ndarray, u: np.ndarray) -> np.ndarray:
    """ẋ = f(x_t) + M(θ) u for flat states, delayed states and inputs (B, 3p)."""
    shape = (x.shape[0], r.p, 3)
    X = x.reshape(shape)
    dx = input_apply(X[..., 2], u.reshape(shape))
    pd = _plane(dx)
    pd += coupling_plane(r, _plane(X), _plane(xd.reshape(shape)))
    return dx.reshape(x.shape)


def closed_loop(r: Robots, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """ẋ of the closed loop for flat states (B, 3p): f + M(θ) u(x)."""
    return open_loop_flat(r, x, xd, feedback_flat(r, x))


def jitcdde_equations(r: Robots, helpers: bool = True) -> tuple[list, list]:
    """The same closed loop as symengine expressions for jitcdde: ``(f_sym, helpers)``.

    ``helpers=True`` (what a jitcdde user would write for an all-to-all coupling): the
    2p delayed positions ``y(j, t−τ)`` are jitcdde *helpers*, computed once per
    evaluation; with ``automatic_anchor_helpers=True`` the past is searched once for the
    single delay.  ``helpers=False`` writes every delayed value inline: each of the
    6 p (p−1) occurrences is its own past lookup and Hermite interpolation in the
    generated C (jitcdde's ``past_calls``), which is what made the 100-robot compile
    run for more than 7 minutes (and the run 6× slower at p = 10).
    """
    import symengine as se
    from jitcdde import t, y

    if helpers:
        qx = [se.Symbol(f"qx{j}") for j in range(r.p)]
        qy = [se.Symbol(f"qy{j}") for j in range(r.p)]
        helper_list = [(qx[j], y(3 * j, t - r.tau)) for j in range(r.p)]
        helper_list += [(qy[j], y(3 * j + 1, t - r.tau)) for j in range(r.p)]
    else:
        qx = [y(3 * j, t - r.tau) for j in range(r.p)]
        qy = [y(3 * j + 1, t - r.tau) for j in range(r.p)]
        helper_list = []
    exprs = []
    for i in range(r.p):
        px, py, th = y(3 * i), y(3 * i + 1), y(3 * i + 2)
        fx, fy = [], []
        for j in range(r.p):
            if j == i:
                continue
            dx = px - qx[j]
            dy = py - qy[j]
            w = r.k / (se.sqrt(dx**2 + dy**2) + r.eps)
            fx.append(w * dx)
            fy.append(w * dy)
        e = [px - float(r.targets[i, 0]), py - float(r.targets[i, 1]), th]
        w = [-r.gain * ei for ei in e]
        c, s = se.cos(th), se.sin(th)
        rt = [c * w[0] + s * w[1], -s * w[0] + c * w[1], w[2]]
        u = [sum(float(J[k, m]) * rt[k] for k in range(3)) / RHO_W for m in range(3)]
        v = [RHO_W * sum(float(J_INV_T[m, k]) * u[k] for k in range(3)) for m in range(3)]
        # one Add of all terms (repeated += rebuilds a growing sum: quadratic)
        exprs += [se.Add(*fx) + c * v[0] - s * v[1], se.Add(*fy) + s * v[0] + c * v[1], v[2]]
    return exprs, helper_list
