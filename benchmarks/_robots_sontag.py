"""The robots of ``models/robots.toml`` under Theorem 1's universal formula (6), by hand.

The benchmark's like-for-like reference for the model file's ``sontag`` run: the same
closed loop — eq. (18) with the four MCLFs of paper Section V — written out in numpy on
certify's DDE engine, without the model loader or its compiled evaluators (only the
engine and the formula (6) itself, :func:`certify.control.sontag.sontag_inputs`).  What
the model-file path costs over this is the price of the pipeline, not of the mathematics.

Parameters are the model file's (DESIGN §1 item 10 for the choices): k = 0.05, ε = 0.1,
τ = Δ = 0.5, R_w = 0.02, L = 0.2, σ = (0.1, 0.1, 0.15, 0.05) (item 6), ρ̄ = 1, γ̄ = 0.2 for
all i, j (item 2), targets q_i as printed in the model (rounded to 1e-3).

Theorem 1's terms, derived by hand for robot i with ``e_i = p_i(t) − q_i`` and
``ê_i = p_i(t − τ) − q_i`` (the delayed own position), ``I_i = ∫_{−Δ}^0 |p_i(t+θ) − q_i|² dθ``:

* ``V_i = |e_i|² + σ_i I_i``  (V_i1 + V_i2, item 8: the window is θ ∈ [−Δ, 0]);
* ``L_{f_i}V_i1 = 2 e_i · f_i`` with ``f_i = Σ_{j≠i} k (p_i − p̂_j)/(|p_i − p̂_j| + ε)`` (the
  model's reading of eq. (18): own position now, neighbour j's delayed by τ);
* ``D⁺V_i2 = σ_i (|e_i|² − |ê_i|²)`` (Leibniz, DESIGN §1 table);
* ``𝔞_i = L_{f_i}V_i1 + D⁺V_i2 + ρ̄ V_i − γ̄ Σ_{j=1}^4 V_j``;
* ``𝔟_i = L_{g_i}V_i1 = 2 e_iᵀ G_i``, ``G_i`` the position rows of ``g_i = R(θ_i) J⁻ᵀ R_w``,
  so ``𝔟_iᵀ = 2 (R_w J⁻ᵀ)_{1:2}ᵀ R(θ_i)ᵀ e_i``.

``J⁻ᵀ`` is written in closed form, ``[[0, √3/3, −√3/3], [−2/3, 1/3, 1/3], [1/(3L)]·3]``
(the model file's exact sympy inverse); the planar vectors are complex numbers as in
:mod:`_robots_reference` (a rotation by θ is a product with ``e^{iθ}``), whose coupling
``f`` and input map this module reuses.
"""

from __future__ import annotations

import math

import _robots_reference as R
import numpy as np

from certify.control.sontag import sontag_inputs
from certify.numeric.dde import (
    DDEProblem,
    IntegralGroup,
    IntegralSpec,
    SolverSettings,
    Trajectory,
    integrate,
)

__all__ = ["J_INV_T", "ROBOTS", "SIGMA", "START", "TARGETS", "P", "a_b", "closed_loop",
           "control", "problem", "run"]

P = 4
K, EPS, TAU = 0.05, 0.1, 0.5
RW, L_BODY = 0.02, 0.2
SIGMA = np.array([0.1, 0.1, 0.15, 0.05])
RHOBAR, GBAR = 1.0, 0.2
#: q_i, (4, 2): the model file's values
TARGETS = np.array([[0.75, 1.299], [-1.299, 0.75], [-0.75, -1.299], [1.299, -0.75]])
#: ξ of the model file: every robot at rest on the radius-2 circle, θ = 0 (a constant history)
START = np.array([[2.0, 0.0, 0.0, 0.0, 2.0, 0.0, -2.0, 0.0, 0.0, 0.0, -2.0, 0.0]])

_S3 = math.sqrt(3.0) / 3.0
#: J⁻ᵀ in closed form (J of eq. (18) as printed)
J_INV_T = np.array([[0.0, _S3, -_S3], [-2.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0],
                    [1.0 / (3.0 * L_BODY)] * 3])
_TQ = TARGETS.view(np.complex128)[:, 0]  # q_i as px + i py, (4,)
#: 𝔟ᵀ = 2 (R_w J⁻ᵀ)_{1:2}ᵀ (R(θ)ᵀ e): real and imaginary part of the rotated e times these rows
_B_ROWS = 2.0 * RW * J_INV_T[:2]
#: the robots of :mod:`_robots_reference` with this model's parameters: its coupling f and its
#: input map (the same R_w, L; J⁻ᵀ by numpy's inverse, equal to this one to rounding — a test)
ROBOTS = R.Robots(p=P, k=K, eps=EPS, tau=TAU, targets=TARGETS,
                  starts=START.reshape(P, 3)[:, :2].copy())


def _errors(x: np.ndarray, xd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``e_i`` and ``ê_i`` as complex numbers (B, 4) from flat states (B, 12)."""
    X = x.reshape(x.shape[0], P, 3)
    XD = xd.reshape(xd.shape[0], P, 3)
    return R._plane(X) - _TQ, R._plane(XD) - _TQ


def _sq(z: np.ndarray) -> np.ndarray:
    """``|z|²`` of planar vectors as complex numbers (the integrand's form, (px−qx)² + (py−qy)²)."""
    return z.real ** 2 + z.imag ** 2


def a_b(x: np.ndarray, xd: np.ndarray, I: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Theorem 1's 𝔞_i, 𝔟_i and V_i of all four robots: ``(a (B, 4), b (B, 4, 3), V (B, 4))``.

    ``x`` (B, 12) current states, ``xd`` (B, 12) the states delayed by τ, ``I`` (B, 4) the
    integrals ``∫_{−Δ}^0 |p_i(t+θ) − q_i|² dθ`` (module docstring for the formulas).
    """
    X = x.reshape(x.shape[0], P, 3)
    e, ed = _errors(x, xd)
    f = R.coupling_plane(ROBOTS, R._plane(X), R._plane(xd.reshape(X.shape)))  # f_i1 + i f_i2
    e2 = _sq(e)
    V = e2 + SIGMA * I
    lfv1 = 2.0 * (e.real * f.real + e.imag * f.imag)
    dv2 = SIGMA * (e2 - _sq(ed))
    a = lfv1 + dv2 + RHOBAR * V - GBAR * V.sum(axis=1, keepdims=True)
    w = e * np.exp(X[..., 2] * -1j)  # R(θ_i)ᵀ e_i
    b = w.real[..., None] * _B_ROWS[0] + w.imag[..., None] * _B_ROWS[1]
    return a, b, V


def control(t: float, x: np.ndarray, xd: np.ndarray, aux: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (6) for every robot, ``u (B, 12)`` and status (B,): 0, or 1 where u is not finite.

    ``u_i = 0`` where ``V_i = 0`` (φ = 0: the "otherwise" branch of (6)).
    """
    a, b, V = a_b(x, xd[0], aux)
    u = sontag_inputs(a, b, at_origin=V == 0).reshape(x.shape[0], 3 * P)
    return u, (~np.isfinite(u).all(axis=1)).astype(np.int64)


def closed_loop(t: float, x: np.ndarray, xd: np.ndarray, aux: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Eq. (18): ``ẋ_i = f_i(x_t) + R(θ_i) J⁻ᵀ R_w u_i`` for flat states (B, 12)."""
    return R.open_loop_flat(ROBOTS, x, xd[0], u)


def _integrand(i: int):
    def q(xs: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return (xs[:, 3 * i] - TARGETS[i, 0]) ** 2 + (xs[:, 3 * i + 1] - TARGETS[i, 1]) ** 2
    return q


def _integrands(xs: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """All four integrands at once, (B, 4, K) from ``xs`` (B, 12, K)."""
    d = xs.reshape(xs.shape[0], P, 3, -1)[:, :, :2] - TARGETS[None, :, :, None]
    return d[:, :, 0] ** 2 + d[:, :, 1] ** 2


def problem(x0: np.ndarray = START, v: np.ndarray | None = None) -> DDEProblem:
    """The closed loop as a :class:`DDEProblem` from the linear histories ``x0 + θ v``.

    ``x0``, ``v`` (B, 12); ``v = None`` is 0, the model file's constant history ξ
    (:data:`START`).  The four ``V_i2`` integrals are the engine's integral features
    (one integrand call for all four where one history is integrated), read by (6).
    """
    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    v = np.zeros_like(x0) if v is None else np.atleast_2d(np.asarray(v, dtype=float))

    def history(th: np.ndarray) -> np.ndarray:
        return x0[:, :, None] + v[:, :, None] * th[None, None, :]

    specs = tuple(IntegralSpec(_integrand(i), -TAU, 0.0, name=f"I{i + 1}", theta_free=True)
                  for i in range(P))
    return DDEProblem(n=3 * P, rhs=closed_loop, history=history, delays=(TAU,), integrals=specs,
                      integral_batches=(IntegralGroup(_integrands, -TAU, 0.0, tuple(range(P))),),
                      m=3 * P, control=control, integrals_in_rhs=False, integrals_in_control=True)


def run(t_final: float = 20.0, h: float = 0.05, x0: np.ndarray = START,
        v: np.ndarray | None = None) -> Trajectory:
    """The integrated closed loop (:class:`certify.numeric.dde.Trajectory`)."""
    return integrate(problem(x0, v), t_final, SolverSettings(h=h))

