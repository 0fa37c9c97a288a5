"""Reference integrator for interconnected time-delay systems, paper eq. (1).

Solves ``ẋ = f(x_t) + g(x_t) u`` (eq. (1), stacked over the subsystems) from an
initial history ``ξ ∈ PC([-Δ, 0], Rⁿ)``, for a batch of histories at once.  The
engine is generic: the right-hand side sees the *features* of the history
(DESIGN §1) — the current state ``x(t)``, point delays ``x(t − τ)`` and integral
terms ``∫_a^b q(x(t+θ), θ) dθ`` — so a compiled certify model plugs in directly.

How it keeps its order (why each piece is there):

* Delayed values come from a cubic Hermite interpolant of the stored nodes and
  their *exact* derivatives (``ẋ`` evaluated at every node), O(h⁴) like RK4
  itself; linear interpolation would make the method second-order.  For
  ``t − τ ≤ 0`` the exact history is called.
* A history that is not itself a solution makes the solution's derivatives jump
  at ``θ_j + τ, θ_j + 2τ, …`` (method of steps).  Those instants, to
  ``discontinuity_order`` lags deep, are nodes of the step sequence; at nodes where
  a delayed *value* jumps (``t − τ`` hits a jump of ξ) both one-sided derivatives
  are stored and each Hermite piece uses the one from its own side.
* The step never exceeds the smallest delay, so every delayed value a stage needs
  is already stored: the scheme is explicit, no iteration.  Fixed-step RK4 knows
  every instant ``t − τ`` it will read from its grid, so it classifies them up front
  and interpolates them in blocks of about ``τ/h`` steps (``LookupPlan``; the same
  values, bit for bit, as interpolating one instant at a time).
* Distributed delays: either Gauss–Legendre quadrature of the dense history on each
  stored interval (split at the jumps of ξ), or augmented states ``y = ∫_a^b q``
  integrated with their exact Leibniz derivative ``q(x(t+b)) − q(x(t+a))`` (DESIGN
  §1 table; only for θ-independent ``q``).
* Sampled-data control holds ``u`` (zero-order hold) between sample instants, which
  are nodes; continuous control is re-evaluated at every stage on the live buffer.

Nothing that fails is reported as success: a non-finite or too large state, a
non-finite input or monitored value ends that batch member with a status that
says what happened and when; its later samples are NaN.

The package, one concern a module: ``_problem`` (the problem and the settings),
``_grid`` (the step and the nodes it must hit), ``_tableaux`` (Runge–Kutta
coefficients and dense outputs), ``_hermite`` and ``_solution`` (the stored nodes and
the dense solution), ``_lookup`` (planned delayed values), ``_quadrature`` (integral
features; ``_lean``: one history's, from products kept per stored interval), ``_deferred``
(monitors and integral features after a fixed-step run), ``_run`` (the stepper and
:func:`integrate`), ``_trajectory`` (the result).
"""

from certify.numeric.dde._problem import (
    DEFAULT_STEP,
    DDEProblem,
    IntegralGroup,
    IntegralSpec,
    SolverSettings,
)
from certify.numeric.dde._run import integrate
from certify.numeric.dde._trajectory import Trajectory

__all__ = [
    "DEFAULT_STEP",
    "DDEProblem",
    "IntegralGroup",
    "IntegralSpec",
    "SolverSettings",
    "Trajectory",
    "integrate",
]
