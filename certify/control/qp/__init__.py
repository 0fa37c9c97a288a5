"""The QP safety filter of eq. (11), one QP per subsystem.

For subsystem ``i`` with ``m`` inputs and ``k`` barriers, eq. (11) reads

    minimise ‖u − u_nom‖²   subject to   A u ≤ b,   lower ≤ u ≤ upper,

with one row of ``A`` per barrier: ``A_i = L_{g_i} B_i1(φ)`` and the *corrected*
``b_i = η_i(h_i) − Σ_j χ_ij(h_j) − L_f B_i1 − D⁺B_i2`` (DESIGN.md §1, item 5: the
printed ``b_i`` has its sign flipped and applies ``η`` to ``B`` rather than ``h``).  The
box is the paper's remark after (11) ("if the control inputs are constrained, then the
input constraints can be embedded").  This module works on plain arrays: the caller
evaluates ``A`` and ``b``; nothing here knows the model.

Semantics (what every call returns, see :class:`QPResult`):

``status``
    * ``"optimal"`` — the QP was solved and ``u`` is its minimiser, *verified* here,
      independently of the solver: every row satisfies ``a_r·u − b_r ≤ feas_tol·s_r``
      with ``s_r = max(1, |b_r|, ‖a_r‖₁‖u‖∞)`` (a bound on the rounding error of that
      residual), and ``u`` lies in the box exactly (it is clipped to it).
    * ``"infeasible"`` — the QP has no feasible point: the least-violation LP
      ``min t s.t. A u − b ≤ t, box`` has optimum ``t* > feas_tol``, i.e. no input in
      the box meets every barrier constraint.  ``u`` is the configured fallback.
    * ``"fallback"`` — the solver produced neither a verified solution nor a confirmed
      infeasibility (iteration limit, numerical failure, a claimed optimum that fails
      verification).  ``u`` is the configured fallback.

``applied``
    what produced ``u``: ``"qp"`` (only with status optimal), or the policy that was
    applied: ``"hold"`` (``u_prev`` clipped to the box; zeros when no ``u_prev`` is
    given), ``"nominal"`` (``u_nom`` clipped to the box) or ``"least-violation"``
    (the inputs in the box with the lexicographically least violations — least maximal
    violation ``t*``, then least among the remaining rows, and so on — and among them
    the one closest to ``u_nom``).  If the least-violation LP itself fails, ``"nominal"`` is
    applied and recorded as such.

``violation``
    ``max(0, max_r(a_r·u − b_r))`` of the returned ``u`` in the units of ``b`` — always
    measured, never assumed; it is tiny but not forced to 0 when optimal.  The box is
    always met exactly.

Constraints are never relaxed silently: a fallback ``u`` carries its violation and the
status says the QP was not solved.  No returned ``u`` is ever NaN.  Non-finite inputs
(``u_nom``, ``A``, ``b``, ``u_prev``) raise :class:`~certify.errors.UsageError` naming the
array and entry: no safe input can be derived from a barrier that failed to evaluate,
and the caller (simulator, controller) must decide what to do.

Degenerate rows: an all-zero row ``a_r = 0`` does not depend on ``u``; with
``b_r ≥ −tol`` it is trivially satisfied and dropped, with ``b_r < −tol`` the QP is
infeasible.  Duplicate or parallel rows are passed on (both solvers handle them).

Two solver paths:

* ``"daqp"`` (the default, ``solver="auto"``): DAQP's dual active-set method
  (Arnström, Bemporad, Axehill 2022) through its direct Python API, exact up to
  rounding on these small dense strictly convex QPs (``H = I``).  Rows are normalised
  to unit length first, so DAQP's absolute primal tolerance is a distance in input space.
* ``"clarabel"``, ``"scs"``, ``"osqp"``: a cvxpy problem with Parameters, built once
  per filter and re-solved.  Their *default* tolerances are unfit for a safety filter
  (OSQP eps 1e-3 violated constraints by up to 6.5e-3; SCS ≈ 1e-4; interior point
  ≈ 1e-5 in ``u``), so tight tolerances are set here (:data:`SAFE_SOLVER_OPTIONS`); a
  solution that still misses ``feas_tol`` is reported as ``"fallback"``, not optimal.

Multipliers refer to the objective of eq. (11) as printed, ``‖u − u_nom‖²``:
``2(u − u_nom) + Aᵀλ + ν = 0``, ``λ ≥ 0``, ``λ_r (a_r·u − b_r) = 0``; ``ν_j > 0`` only
at ``u_j = upper_j``, ``ν_j < 0`` only at ``u_j = lower_j``.  See :func:`kkt_residuals`.
"""

from certify.control.qp._filter import SafetyFilter
from certify.control.qp._results import KKTResiduals, QPResult, StatusLog, kkt_residuals
from certify.control.qp._settings import (
    POLICIES,
    SAFE_SOLVER_OPTIONS,
    SOLVERS,
    STATUSES,
    InfeasiblePolicy,
    QPSettings,
    SolverName,
)

__all__ = [
    "POLICIES",
    "SAFE_SOLVER_OPTIONS",
    "SOLVERS",
    "STATUSES",
    "InfeasiblePolicy",
    "KKTResiduals",
    "QPResult",
    "QPSettings",
    "SafetyFilter",
    "SolverName",
    "StatusLog",
    "kkt_residuals",
]
