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

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal, NamedTuple

import numpy as np

from certify.errors import UsageError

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

InfeasiblePolicy = Literal["hold", "nominal", "least-violation"]
SolverName = Literal["auto", "daqp", "clarabel", "scs", "osqp"]

STATUSES: tuple[str, ...] = ("optimal", "infeasible", "fallback")
POLICIES: tuple[str, ...] = ("hold", "nominal", "least-violation")
SOLVERS: tuple[str, ...] = ("auto", "daqp", "clarabel", "scs", "osqp")
_APPLIED: tuple[str, ...] = ("qp", "hold", "nominal", "least-violation")

# Tolerances that make each cvxpy solver accurate enough for a safety filter (their
# defaults are not: see the module docstring).  Overridable via QPSettings.solver_options.
SAFE_SOLVER_OPTIONS: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {
        "clarabel": MappingProxyType(
            {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "tol_ktratio": 1e-10}
        ),
        "osqp": MappingProxyType({"eps_abs": 1e-10, "eps_rel": 1e-10, "polish": True, "max_iter": 200_000}),
        "scs": MappingProxyType({"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iters": 200_000}),
    }
)

# Flags a backend reports for one solve (internal).
_OK, _INFEASIBLE, _FAILED = 0, 1, 2


# --------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class QPSettings:
    """How a :class:`SafetyFilter` solves eq. (11) and what it does when it cannot.

    ``solver``: ``"auto"`` (= ``"daqp"``, the fast exact path), ``"daqp"``, or a cvxpy
    path ``"clarabel"`` / ``"scs"`` / ``"osqp"``.
    ``on_infeasible``: the policy applied when the QP is infeasible or the solver fails.
    ``feas_tol``: relative tolerance for ``A u ≤ b`` (see the module docstring).
    ``max_iter``: iteration limit handed to the solver.
    ``solver_options``: extra keyword options for the solver; they override
    :data:`SAFE_SOLVER_OPTIONS` (for DAQP: its settings, e.g. ``primal_tol``).
    """

    solver: SolverName = "auto"
    on_infeasible: InfeasiblePolicy = "least-violation"
    feas_tol: float = 1e-9
    max_iter: int = 10_000
    solver_options: Mapping[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise UsageError(f"solver={self.solver!r} must be one of {SOLVERS}")
        if self.on_infeasible not in POLICIES:
            raise UsageError(f"on_infeasible={self.on_infeasible!r} must be one of {POLICIES}")
        tol = self.feas_tol
        if (
            isinstance(tol, bool)
            or not isinstance(tol, (int, float))
            or not math.isfinite(tol)
            or not 0 < tol <= 1e-3
        ):
            raise UsageError(
                f"feas_tol={tol!r} must be a number in (0, 1e-3]; a safety filter that "
                "accepts larger violations is not checking its constraints"
            )
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int):
            raise UsageError(f"max_iter={self.max_iter!r} must be a positive int")
        if self.max_iter <= 0:
            raise UsageError(f"max_iter={self.max_iter!r} must be a positive int")
        if not isinstance(self.solver_options, Mapping) or not all(
            isinstance(key, str) for key in self.solver_options
        ):
            raise UsageError(f"solver_options={self.solver_options!r} must be a mapping with str keys")
        object.__setattr__(self, "feas_tol", float(tol))
        object.__setattr__(self, "solver_options", MappingProxyType(dict(self.solver_options)))

    @property
    def resolved_solver(self) -> str:
        """The solver actually used (``"auto"`` resolves to ``"daqp"``)."""
        return "daqp" if self.solver == "auto" else self.solver


# --------------------------------------------------------------------------- results


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class _QPFields(NamedTuple):
    u: np.ndarray
    status: str | np.ndarray
    applied: str | np.ndarray
    violation: float | np.ndarray
    multipliers: np.ndarray
    box_multipliers: np.ndarray
    iterations: int | np.ndarray
    solver: str


class QPResult(_QPFields):
    """The outcome of one QP (scalar fields) or of a batch (arrays over the batch).

    ``u``: applied input, ``(m,)`` or ``(B, m)``, always finite and inside the box.
    ``status``: ``"optimal" | "infeasible" | "fallback"`` (str, or ``(B,)`` array).
    ``applied``: ``"qp" | "hold" | "nominal" | "least-violation"``.
    ``violation``: measured ``max(0, max_r(a_r·u − b_r))`` of the applied ``u``.
    ``multipliers``: ``λ`` of ``A u ≤ b`` for the objective ``‖u − u_nom‖²``, ``(k,)`` or
    ``(B, k)``; NaN where the status is not optimal (there is no QP solution to have
    multipliers).  ``box_multipliers``: signed ``ν`` of the box, likewise.
    ``iterations``: solver iterations (all stages).  ``solver``: the solver's name.

    Immutable (a named tuple: constructing a frozen dataclass cost more than a tenth of
    a fast solve).  The arrays are not copied (a copy would cost as much as the rest of a fast solve);
    batch results are read-only, single results are fresh arrays owned by the caller.
    """

    __slots__ = ()

    def __new__(cls, u, status, applied, violation, multipliers, box_multipliers, iterations, solver):
        self = tuple.__new__(cls, (u, status, applied, violation, multipliers, box_multipliers,
                                   iterations, solver))
        # The one invariant a controller relies on blindly: a usable, finite input.
        # (math.isfinite over a short list is ~4x cheaper than np.isfinite(u).all().)
        finite = all(map(math.isfinite, u.tolist())) if u.ndim == 1 else np.isfinite(u).all()
        if not finite:
            raise UsageError(f"QPResult.u={u!r} is not finite; this is a bug in certify")
        if multipliers.shape[:-1] != u.shape[:-1] or box_multipliers.shape != u.shape:
            raise UsageError(
                f"multiplier shapes {multipliers.shape}, {box_multipliers.shape} "
                f"do not match u {u.shape}"
            )
        return self

    @property
    def batched(self) -> bool:
        """Whether this is the result of :meth:`SafetyFilter.solve_batch`."""
        return self.u.ndim == 2

    @property
    def ok(self) -> bool:
        """True iff every QP in this result was solved (status optimal)."""
        if self.batched:
            return bool(np.all(self.status == "optimal"))
        return self.status == "optimal"


@dataclass(frozen=True)
class KKTResiduals:
    """Residuals of the KKT conditions of eq. (11) (all ≥ 0; 0 means exact).

    ``primal``: ``max(0, A u − b, lower − u, u − upper)``.
    ``dual``: ``max(0, −λ)`` and any ``ν`` of the wrong sign or at an infinite bound.
    ``complementarity``: ``max |λ_r (a_r·u − b_r)|`` and ``|ν_j|·(distance to its bound)``.
    ``stationarity``: ``‖2(u − u_nom) + Aᵀλ + ν‖∞``.
    """

    primal: float
    dual: float
    complementarity: float
    stationarity: float

    @property
    def worst(self) -> float:
        return max(self.primal, self.dual, self.complementarity, self.stationarity)


def kkt_residuals(
    u_nom: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    u: np.ndarray,
    multipliers: np.ndarray,
    box_multipliers: np.ndarray,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
) -> KKTResiduals:
    """KKT residuals of a candidate solution of one QP of eq. (11) (see :class:`KKTResiduals`).

    Independent of any solver: it is how the tests judge every solver path.
    """
    u_nom, u = np.asarray(u_nom, float), np.asarray(u, float)
    A, b = np.asarray(A, float).reshape(-1, u.size), np.asarray(b, float)
    lam, nu = np.asarray(multipliers, float), np.asarray(box_multipliers, float)
    m = u.size
    lo = np.full(m, -np.inf) if lower is None else np.broadcast_to(np.asarray(lower, float), m)
    hi = np.full(m, np.inf) if upper is None else np.broadcast_to(np.asarray(upper, float), m)
    if not (np.isfinite(lam).all() and np.isfinite(nu).all()):
        inf = math.inf
        return KKTResiduals(inf, inf, inf, inf)
    r = A @ u - b
    primal = max(0.0, float(np.max(r, initial=0.0)), float(np.max(lo - u)), float(np.max(u - hi)))
    nu_up, nu_lo = np.maximum(nu, 0.0), np.maximum(-nu, 0.0)
    # A multiplier on an absent (infinite) bound is itself a dual violation.
    bad_up = np.where(np.isfinite(hi), 0.0, nu_up)
    bad_lo = np.where(np.isfinite(lo), 0.0, nu_lo)
    dual = max(0.0, float(np.max(-lam, initial=0.0)), float(np.max(bad_up)), float(np.max(bad_lo)))
    gap_up = np.where(np.isfinite(hi), hi - u, 0.0)
    gap_lo = np.where(np.isfinite(lo), u - lo, 0.0)
    comp = max(
        float(np.max(np.abs(lam * r), initial=0.0)),
        float(np.max(np.abs(nu_up * gap_up))),
        float(np.max(np.abs(nu_lo * gap_lo))),
    )
    stat = float(np.max(np.abs(2.0 * (u - u_nom) + A.T @ lam + nu)))
    return KKTResiduals(primal, dual, comp, stat)


# --------------------------------------------------------------------------- log


class StatusLog:
    """Every call's status, applied policy, violation and wall time, for the report.

    A filter appends to its log on every :meth:`SafetyFilter.solve` and once per problem
    on :meth:`SafetyFilter.solve_batch` (a batch records its mean time per problem).
    """

    def __init__(self) -> None:
        self._status: list[int] = []
        self._applied: list[int] = []
        self._violation: list[float] = []
        self._seconds: list[float] = []

    def record(self, status: str, applied: str, violation: float, seconds: float) -> None:
        """Append one call."""
        self._status.append(STATUSES.index(status))
        self._applied.append(_APPLIED.index(applied))
        self._violation.append(float(violation))
        self._seconds.append(float(seconds))

    def _record_codes(self, status: int, applied: int, violation: float, seconds: float) -> None:
        self._status.append(status)
        self._applied.append(applied)
        self._violation.append(violation)
        self._seconds.append(seconds)

    def _record_batch(
        self, status: np.ndarray, applied: np.ndarray, violation: np.ndarray, seconds: float
    ) -> None:
        self._status.extend(status.tolist())
        self._applied.extend(applied.tolist())
        self._violation.extend(violation.tolist())
        self._seconds.extend([seconds] * status.size)

    def __len__(self) -> int:
        return len(self._status)

    @property
    def statuses(self) -> np.ndarray:
        return np.array([STATUSES[s] for s in self._status], dtype=object)

    @property
    def applied(self) -> np.ndarray:
        return np.array([_APPLIED[a] for a in self._applied], dtype=object)

    @property
    def violations(self) -> np.ndarray:
        return np.array(self._violation, dtype=float)

    @property
    def seconds(self) -> np.ndarray:
        return np.array(self._seconds, dtype=float)

    def counts(self) -> dict[str, int]:
        """Number of calls per status (all three keys always present)."""
        codes = np.bincount(np.asarray(self._status, dtype=int), minlength=len(STATUSES))
        return {s: int(c) for s, c in zip(STATUSES, codes)}

    def summary(self) -> dict[str, Any]:
        """A JSON-ready summary: counts, policies applied, worst violation and where."""
        n = len(self)
        viol = self.violations
        worst = int(np.argmax(viol)) if n else None
        applied = np.bincount(np.asarray(self._applied, dtype=int), minlength=len(_APPLIED))
        return {
            "calls": n,
            "status": self.counts(),
            "applied": {a: int(c) for a, c in zip(_APPLIED, applied)},
            "max_violation": float(viol[worst]) if n else 0.0,
            "worst_call": worst,
            "total_seconds": float(np.sum(self._seconds)),
        }

    def clear(self) -> None:
        self._status.clear()
        self._applied.clear()
        self._violation.clear()
        self._seconds.clear()


# --------------------------------------------------------------------------- backends
#
# A backend solves one QP  min ½‖u‖² − u_nomᵀu  (equivalently ‖u − u_nom‖²)  s.t.
# A u ≤ b and the box, and the least-violation LP  min t  s.t.  A u − t ≤ b, box, t ≥ 0.
# It reports a flag and never judges its own answer: the filter verifies.


class _DaqpBackend:
    """DAQP's direct API (``daqp.solve``), stateless: a fresh workspace per call.

    ``daqp.Model`` re-uses its working set between calls, which makes results depend
    (at rounding level) on the call history; it was not faster here (measured 3.5 µs
    against 3.8 µs per solve), so the stateless call keeps same-input ⇒ same-output.
    """

    name = "daqp"

    def __init__(self, m: int, k: int, lo: np.ndarray, hi: np.ndarray, settings: QPSettings):
        import daqp  # imported here so that the cvxpy paths work without it

        self._solve = daqp.solve
        self.m, self.k = m, k
        self.has_box = bool(np.isfinite(lo).any() or np.isfinite(hi).any())
        self.nb = m if self.has_box else 0
        self.lo, self.hi = lo, hi
        self.H = np.eye(m)
        self.sense = np.zeros(self.nb + k, dtype=np.int32)
        inf_k = np.full(k, -np.inf)
        self.blower = np.concatenate((lo, inf_k)) if self.has_box else inf_k
        self.bupper = np.concatenate((hi, np.zeros(k))) if self.has_box else np.zeros(k)
        # DAQP's default primal tolerance (1e-6) is far too loose for a safety filter.
        self.opts: dict[str, Any] = {
            "primal_tol": min(1e-10, settings.feas_tol * 0.1),
            "iter_limit": settings.max_iter,
        }
        self.opts.update(settings.solver_options)
        # Least-violation LP over (u, t); DAQP solves LPs by proximal-point iterations.
        self.H_lp = np.zeros((m + 1, m + 1))
        self.f_lp = np.zeros(m + 1)
        self.f_lp[m] = 1.0
        self.lp_lower = np.concatenate((lo, [0.0], inf_k))
        self.lp_upper_box = np.concatenate((hi, [np.inf]))
        self.lp_sense = np.zeros(m + 1 + k, dtype=np.int32)

    def qp(self, u_nom: np.ndarray, A: np.ndarray, b: np.ndarray):
        """(x, λ, ν, flag, iterations); λ, ν for the objective ‖u − u_nom‖² (hence 2×)."""
        bupper = self.bupper
        bupper[self.nb :] = b  # DAQP copies its inputs, so the buffer can be re-used
        x, _, flag, info = self._solve(self.H, -u_nom, A, bupper, self.blower, self.sense, **self.opts)
        if flag != 1:
            return None, None, None, (_INFEASIBLE if flag == -1 else _FAILED), info["iterations"]
        lam = info["lam"]
        lam *= 2.0
        nb = self.nb
        return x, lam[nb:], (lam[:nb] if nb else np.zeros(self.m)), _OK, info["iterations"]

    def lp(self, A: np.ndarray, b: np.ndarray, w: np.ndarray):
        """min t s.t. a_r·u − w_r t ≤ b_r, box, t ≥ 0: (u, row duals, flag, iterations).

        Raw rows, so that t is a violation in the units of b (an all-zero row simply
        contributes t ≥ −b_r); ``w_r = 0`` fixes a row's relaxation into ``b_r``.
        """
        Aext = np.hstack((A, -w[:, None]))
        bupper = np.concatenate((self.lp_upper_box, b))
        x, _, flag, info = self._solve(
            self.H_lp, self.f_lp, Aext, bupper, self.lp_lower, self.lp_sense, **self.opts
        )
        if flag == 1:
            return x[: self.m], info["lam"][self.m + 1 :], _OK, info["iterations"]
        return None, None, _FAILED, info["iterations"]


class _CvxpyBackend:
    """A cvxpy problem with Parameters, built once per filter and re-solved (DPP)."""

    def __init__(self, m: int, k: int, lo: np.ndarray, hi: np.ndarray, settings: QPSettings):
        import cvxpy as cp

        self._cp = cp
        self.name = settings.resolved_solver
        self.m, self.k = m, k
        self.u = cp.Variable(m)
        self.t = cp.Variable()
        self.p_nom = cp.Parameter(m)
        self.p_A = cp.Parameter((k, m))
        self.p_b = cp.Parameter(k)
        self.i_lo, self.i_hi = np.flatnonzero(np.isfinite(lo)), np.flatnonzero(np.isfinite(hi))
        box = []
        if self.i_hi.size:
            box.append(self.u[self.i_hi] <= hi[self.i_hi])
        if self.i_lo.size:
            box.append(self.u[self.i_lo] >= lo[self.i_lo])
        self.box = box
        self.rows = self.p_A @ self.u <= self.p_b
        self.qp_problem = cp.Problem(cp.Minimize(cp.sum_squares(self.u - self.p_nom)), [self.rows, *box])
        self.p_w = cp.Parameter(k, nonneg=True)
        self.lp_rows = self.p_A @ self.u - cp.multiply(self.p_w, self.t) <= self.p_b
        self.lp_problem = cp.Problem(cp.Minimize(self.t), [self.lp_rows, self.t >= 0, *box])
        self.solver = {"clarabel": cp.CLARABEL, "scs": cp.SCS, "osqp": cp.OSQP}[self.name]
        opts = dict(SAFE_SOLVER_OPTIONS[self.name])
        opts.update(settings.solver_options)
        if self.name == "clarabel":
            opts.setdefault("max_iter", settings.max_iter)
        self.opts = opts

    def _run(self, problem: Any) -> int:
        cp = self._cp
        try:
            # cvxpy warns on "inaccurate" results; the filter verifies every solution
            # itself and reports a failure as status "fallback", so the warning is noise.
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                problem.solve(solver=self.solver, warm_start=False, **self.opts)
        except cp.SolverError:
            return _FAILED
        if problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return _OK  # verified by the caller, "inaccurate" or not
        if problem.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            return _INFEASIBLE
        return _FAILED

    @staticmethod
    def _iters(problem: Any) -> int:
        stats = problem.solver_stats
        return int(stats.num_iters) if stats is not None and stats.num_iters is not None else 0

    def qp(self, u_nom: np.ndarray, A: np.ndarray, b: np.ndarray):
        self.p_nom.value, self.p_A.value, self.p_b.value = u_nom, A, b
        flag = self._run(self.qp_problem)
        iters = self._iters(self.qp_problem)
        x = self.u.value
        if flag != _OK or x is None or not np.isfinite(x).all():
            return None, None, None, (flag if flag != _OK else _FAILED), iters
        lam = np.asarray(self.rows.dual_value, float).reshape(self.k)
        nu = np.zeros(self.m)
        pos = 0
        if self.i_hi.size:
            nu[self.i_hi] += np.asarray(self.box[pos].dual_value, float).reshape(-1)
            pos += 1
        if self.i_lo.size:
            nu[self.i_lo] -= np.asarray(self.box[pos].dual_value, float).reshape(-1)
        return np.array(x, float), lam, nu, _OK, iters

    def lp(self, A: np.ndarray, b: np.ndarray, w: np.ndarray):
        self.p_A.value, self.p_b.value, self.p_w.value = A, b, w
        flag = self._run(self.lp_problem)
        x = self.u.value
        iters = self._iters(self.lp_problem)
        if flag != _OK or x is None or not np.isfinite(x).all():
            return None, None, _FAILED, iters
        lam = np.asarray(self.lp_rows.dual_value, float).reshape(self.k)
        return np.array(x, float), lam, _OK, iters


# --------------------------------------------------------------------------- filter


def _as_bound(value: Any, m: int, name: str, default: float) -> np.ndarray:
    if value is None:
        return np.full(m, default)
    try:
        arr = np.array(np.broadcast_to(np.asarray(value, dtype=float), (m,)))
    except (TypeError, ValueError) as exc:
        raise UsageError(f"{name}={value!r} must be a number or an array of shape ({m},)") from exc
    if np.isnan(arr).any():
        raise UsageError(f"{name}={value!r} contains NaN; use ±inf for an absent bound")
    return arr


def _first_bad(arr: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])


def _norms(A: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...ij,...ij->...i", A, A))


_F64 = np.dtype(np.float64)


class SafetyFilter:
    """The QP of eq. (11) for one subsystem: ``m`` inputs, ``k`` barrier rows, a box.

    ``lower``/``upper``: scalars or ``(m,)`` arrays, ``±inf`` for an absent bound.
    Built once (the cvxpy problem, the DAQP buffers) and re-solved on every call; every
    call is appended to :attr:`log`.  See the module docstring for the exact meaning of
    status, applied policy and violation.  Not thread-safe (it re-uses buffers).
    """

    def __init__(
        self,
        m: int,
        k: int,
        lower: Any = None,
        upper: Any = None,
        settings: QPSettings | None = None,
        log: StatusLog | None = None,
    ):
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
            raise UsageError(f"m={m!r} must be a positive int (number of inputs)")
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
            raise UsageError(f"k={k!r} must be a non-negative int (number of barrier rows)")
        settings = QPSettings() if settings is None else settings
        if not isinstance(settings, QPSettings):
            raise UsageError(f"settings={settings!r} must be a QPSettings")
        if log is not None and not isinstance(log, StatusLog):
            raise UsageError(f"log={log!r} must be a StatusLog or None")
        self.m, self.k = int(m), int(k)
        self.lower = _readonly(_as_bound(lower, self.m, "lower", -np.inf))
        self.upper = _readonly(_as_bound(upper, self.m, "upper", np.inf))
        if np.any(self.lower > self.upper) or np.any(self.lower == np.inf) or np.any(self.upper == -np.inf):
            raise UsageError(
                f"input box lower={self.lower.tolist()!r}, upper={self.upper.tolist()!r} is "
                "empty; need lower <= upper, lower < inf and upper > -inf"
            )
        self.settings = settings
        self.log = StatusLog() if log is None else log
        self.solver_name = settings.resolved_solver
        self._policy = _APPLIED.index(settings.on_infeasible)
        self._tol = settings.feas_tol
        self._has_box = bool(np.isfinite(self.lower).any() or np.isfinite(self.upper).any())
        if self.k == 0:
            self._backend: Any = None  # no barrier: eq. (11) is the projection onto the box
        elif self.solver_name == "daqp":
            self._backend = _DaqpBackend(self.m, self.k, self.lower, self.upper, settings)
        else:
            self._backend = _CvxpyBackend(self.m, self.k, self.lower, self.upper, settings)
        self._nan_k = _readonly(np.full(self.k, np.nan))
        self._nan_m = _readonly(np.full(self.m, np.nan))
        self._daqp = self.solver_name == "daqp" and self.k > 0

    def __repr__(self) -> str:
        return (
            f"SafetyFilter(m={self.m}, k={self.k}, lower={self.lower.tolist()}, "
            f"upper={self.upper.tolist()}, settings={self.settings!r})"
        )

    # ---------------------------------------------------------------- validation

    def _coerce(self, u_nom: Any, A: Any, b: Any, u_prev: Any, lead: tuple[int, ...]):
        """Arrays of the right dtype and shape (finiteness is checked separately)."""
        m, k = self.m, self.k
        if not (type(u_nom) is np.ndarray and u_nom.dtype == _F64):
            u_nom = np.asarray(u_nom, dtype=float)
        if not (type(A) is np.ndarray and A.dtype == _F64):
            A = np.asarray(A, dtype=float)
        if not (type(b) is np.ndarray and b.dtype == _F64):
            b = np.asarray(b, dtype=float)
        if u_nom.shape != (*lead, m) or A.shape != (*lead, k, m) or b.shape != (*lead, k):
            raise UsageError(
                f"shapes u_nom {u_nom.shape}, A {A.shape}, b {b.shape}; expected "
                f"{(*lead, m)}, {(*lead, k, m)}, {(*lead, k)} for this filter (m={m}, k={k})"
            )
        if u_prev is not None:
            u_prev = np.asarray(u_prev, dtype=float)
            if u_prev.shape != (*lead, m):
                raise UsageError(f"u_prev has shape {u_prev.shape}, expected {(*lead, m)}")
            if not np.isfinite(u_prev).all():
                raise UsageError(f"u_prev is not finite at index {_first_bad(u_prev)}")
        return u_nom, A, b, u_prev

    @staticmethod
    def _require_finite(u_nom: np.ndarray, A: np.ndarray, b: np.ndarray) -> None:
        for name, arr in (("u_nom", u_nom), ("A", A), ("b", b)):
            if not np.isfinite(arr).all():
                bad = _first_bad(arr)
                raise UsageError(
                    f"{name} is not finite at index {bad} (value {arr[bad]!r}): the barrier "
                    "or nominal controller failed to evaluate upstream, and no safe input "
                    "can be derived from it; fix or catch it there"
                )

    def _fast(self, u_nom: np.ndarray, A: np.ndarray, b: np.ndarray):
        """DAQP solve + verification for the common case, or the iteration count.

        Finiteness of the data is *implied* here instead of checked up front: with
        ``u`` finite, a non-finite entry in row ``r`` of ``A`` or in ``b_r`` makes
        ``(A u − b)_r`` NaN or ±inf (``inf·0`` is NaN), and ``u_nom`` enters the sum
        checked below; anything non-finite falls through to the slow path, which
        raises.  This saves about a microsecond per call.
        """
        be = self._backend
        bupper = be.bupper
        bupper[be.nb :] = b
        x, _, flag, info = be._solve(be.H, -u_nom, A, bupper, be.blower, be.sense, **be.opts)
        if flag != 1:
            return info["iterations"]
        if self._has_box:
            np.maximum(x, self.lower, out=x)
            np.minimum(x, self.upper, out=x)
        r = A @ x
        r -= b
        rl = r.tolist()
        rmax = max(rl)
        # Python's max ignores NaN, hence the finiteness of the sum (which overflows only
        # for |r| ~ 1e308; such a problem takes the careful slow path).
        if rmax <= self._tol and math.isfinite(sum(rl) + sum(u_nom.tolist())):
            lam = info["lam"]
            lam *= 2.0  # multipliers of ‖u − u_nom‖², DAQP's are for ½‖u‖² − u_nomᵀu
            nb = be.nb
            nu = lam[:nb] if nb else np.zeros(self.m)
            return x, (rmax if rmax > 0.0 else 0.0), lam[nb:], nu, info["iterations"]
        return info["iterations"]

    # ---------------------------------------------------------------- core, one problem

    def _clip(self, x: np.ndarray) -> np.ndarray:
        if self._has_box:
            np.maximum(x, self.lower, out=x)
            np.minimum(x, self.upper, out=x)
        return x

    def _feasible(self, A: np.ndarray, b: np.ndarray, u: np.ndarray) -> tuple[bool, float]:
        """Verify ``A u ≤ b`` within ``feas_tol·s_r``; also return the measured violation."""
        r = A @ u
        r -= b
        rmax = float(r.max())
        if rmax <= self._tol:  # s_r ≥ 1: sufficient, and the common case
            return True, max(rmax, 0.0)
        if not math.isfinite(rmax):
            return False, math.inf
        scale = np.abs(A).sum(axis=-1) * float(np.max(np.abs(u)))
        ok = bool(np.all(r <= self._tol * np.maximum(np.maximum(scale, np.abs(b)), 1.0)))
        return ok, rmax

    def _one(self, u_nom: np.ndarray, A: np.ndarray, b: np.ndarray, u_prev: np.ndarray | None):
        """Solve one problem: (u, status, applied, violation, λ, ν, iterations)."""
        if self.k == 0:
            u = self._clip(u_nom.copy())
            # Projection onto the box: ν = 2(u_nom − u) makes stationarity exact.
            return u, 0, 0, 0.0, self._nan_k, 2.0 * (u_nom - u), 0
        x, lam, nu, flag, iters = self._backend.qp(u_nom, A, b)
        if flag == _OK:
            u = self._clip(x)
            ok, viol = self._feasible(A, b, u)
            if ok:
                return u, 0, 0, viol, lam, nu, iters
        return self._fallback(u_nom, A, b, u_prev, iters)

    def _violation(self, A: np.ndarray, b: np.ndarray, u: np.ndarray) -> float:
        return max(0.0, float(np.max(A @ u - b)))

    def _fallback(self, u_nom, A, b, u_prev, iters):
        """The QP was not solved: decide infeasible vs fallback, then apply the policy."""
        norms = _norms(A)
        zero = norms == 0.0
        safe = np.where(zero, 1.0, norms)
        # An all-zero row with b_r < −tol cannot be met by any u: certainly infeasible.
        certain = bool(np.any(b[zero] < -self._tol * np.maximum(np.abs(b[zero]), 1.0)))
        # The least-violation LP with every row free: t* > tol certifies that no input
        # in the box meets every row.
        x1, lam1, flag, it = self._backend.lp(A, b, np.ones(self.k))
        iters += it
        u_lv = None
        if flag == _OK:
            u1 = self._clip(x1)
            feasible1, _ = self._feasible(A, b, u1)
            r1 = A @ u1 - b
            if feasible1 and not certain:
                # Feasible after all (the QP solve failed for numerical reasons): re-solve
                # with unit rows, relaxed by at most what u1 already violates (≤ tol), and
                # accept only a verified solution.
                x2, lam, nu, flag2, it2 = self._backend.qp(
                    u_nom, A / safe[:, None], (b + np.maximum(r1, 0.0)) / safe
                )
                iters += it2
                if flag2 == _OK:
                    u2 = self._clip(x2)
                    ok, viol = self._feasible(A, b, u2)
                    if ok:
                        return u2, 0, 0, viol, lam / safe, nu, iters
                status = 2
                u_lv = u1
            else:
                # "infeasible" needs evidence that does not trust the solver: the LP's
                # row duals as a Farkas certificate (see _infeasibility_bound).
                bound = self._infeasibility_bound(A, b, lam1)
                certified = bound > self._tol * max(1.0, float(np.abs(b).max()))
                status = 1 if (certified or certain) else 2
                if self._policy == 3:
                    u_lv, it = self._least_violating(u_nom, A, b, safe, u1, r1, lam1)
                    iters += it
        else:
            status = 1 if certain else 2
        policy = self._policy
        if policy == 3 and u_lv is None:
            policy = 2  # the LP failed: nominal (clipped), recorded as such
        if policy == 1:
            u = self._clip(np.zeros(self.m) if u_prev is None else u_prev.copy())
        elif policy == 2:
            u = self._clip(u_nom.copy())
        else:
            u = u_lv
        return u, status, policy, self._violation(A, b, u), self._nan_k, self._nan_m, iters

    def _infeasibility_bound(self, A: np.ndarray, b: np.ndarray, y: np.ndarray) -> float:
        """A certified lower bound on ``max_r (a_r·u − b_r)`` over the whole box.

        For weights ``y ≥ 0`` with ``Σ y = 1``: ``max_r (A u − b)_r ≥ yᵀ(A u − b) ≥
        min_{u ∈ box} (Aᵀy)ᵀu − bᵀy``, and the minimum over a box is explicit.  A positive
        value proves the QP infeasible (Farkas), whichever solver produced ``y``.
        Unbounded coordinates need ``(Aᵀy)_j = 0`` up to rounding, else −inf.
        """
        y = np.maximum(np.asarray(y, float), 0.0)
        total = float(y.sum())
        if not (math.isfinite(total) and total > 0.0):
            return -math.inf
        y = y / total
        best = self._bound_for(A, b, y)
        unbounded = ~(np.isfinite(self.lower) & np.isfinite(self.upper))
        if unbounded.any():
            # Duals from DAQP's proximal LP iterations are only ~1e-7 accurate, and an
            # unbounded coordinate needs (Aᵀy)_j = 0: correct y on its support by the
            # least-norm step onto {A_Sᵀy_S = 0 on those coordinates, Σ y_S = 1}.
            S = y > 1e-6 * float(y.max())
            M = np.vstack((A[S][:, unbounded].T, np.ones((1, int(S.sum())))))
            rhs = np.zeros(M.shape[0])
            rhs[-1] = 1.0
            step = np.linalg.lstsq(M, rhs - M @ y[S], rcond=None)[0]
            ys = y[S] + step
            if np.all(ys >= 0.0):
                y2 = np.zeros_like(y)
                y2[S] = ys
                best = max(best, self._bound_for(A, b, y2 / y2.sum()))
        return best

    def _bound_for(self, A: np.ndarray, b: np.ndarray, y: np.ndarray) -> float:
        g = A.T @ y
        noise = 1e-12 * (np.abs(A).T @ y)
        g = np.where(np.abs(g) <= noise, 0.0, g)
        lo, hi = self.lower, self.upper
        with np.errstate(invalid="ignore"):
            terms = np.where(g > 0, g * lo, np.where(g < 0, g * hi, 0.0))
        value = float(terms.sum() - b @ y)
        return value if math.isfinite(value) else -math.inf

    def _least_violating(self, u_nom, A, b, safe, u, r, lam):
        """Lexicographic least violation, then the point closest to ``u_nom``.

        Minimising only the *maximal* violation would let every other row be violated
        as much as the worst one (an all-zero row with b < 0 fixes t* whatever u is).
        So, as in lexicographic min-max: the rows that bind at t* (positive LP dual)
        get their relaxation fixed at t*, and t is minimised again over the remaining
        rows, until the rest can be met.  Finally the QP is solved with every row
        relaxed by what the last LP point ``u`` violates it by (so it is feasible), which
        picks, among the least-violating inputs, the one closest to ``u_nom``.
        Returns (u, iterations); ``u`` is the last LP point if the final QP fails.
        """
        k, tol, iters = self.k, self._tol, 0
        free = np.ones(k, dtype=bool)
        relax = np.zeros(k)
        for _ in range(k):
            t = max(float(r[free].max()), 0.0)
            if t <= tol * max(1.0, float(np.abs(b[free]).max())):
                break
            binding = free & (lam > 1e-9 * max(1.0, float(lam.max())))
            if not binding.any():  # dual degenerate: fix the rows attaining t instead
                binding = free & (r >= t - tol * max(1.0, t))
            relax[binding] = t
            free &= ~binding
            if not free.any():
                break
            x, lam_next, flag, it = self._backend.lp(A, b + relax, free.astype(float))
            iters += it
            if flag != _OK:
                break
            u_next = self._clip(x)
            r_next = A @ u_next - b
            fixed = ~free
            if np.any(r_next[fixed] > relax[fixed] + tol * np.maximum(1.0, relax[fixed])):
                break  # the LP did not respect the fixed rows: keep the previous point
            u, r, lam = u_next, r_next, lam_next
        bound = b + np.maximum(r, 0.0)  # u meets it: the final QP is feasible
        x2, _, _, flag, it = self._backend.qp(u_nom, A / safe[:, None], bound / safe)
        iters += it
        if flag == _OK:
            u2 = self._clip(x2)
            r2 = A @ u2 - b
            # Accept only if no row is (beyond rounding) worse than at the LP point.
            if np.all(r2 <= np.maximum(r, 0.0) + tol * np.maximum(1.0, np.abs(bound))):
                return u2, iters
        return u, iters

    # ---------------------------------------------------------------- public

    def solve(self, u_nom: Any, A: Any, b: Any, u_prev: Any = None) -> QPResult:
        """Solve one QP of eq. (11): ``u_nom (m,)``, ``A (k, m)``, ``b (k,)``.

        ``u_prev`` is the last applied input, used by the ``"hold"`` policy (zeros when
        omitted).  Raises :class:`~certify.errors.UsageError` on a wrong shape or on
        non-finite data.
        """
        t0 = time.perf_counter()
        u_nom, A, b, u_prev = self._coerce(u_nom, A, b, u_prev, ())
        iters = 0
        if self._daqp:
            out = self._fast(u_nom, A, b)
            if type(out) is tuple:
                u, viol, lam, nu, iters = out
                self.log._record_codes(0, 0, viol, time.perf_counter() - t0)
                return QPResult(u, "optimal", "qp", viol, lam, nu, iters, "daqp")
            iters = out
        self._require_finite(u_nom, A, b)
        if self._daqp:  # the QP was tried: it failed or did not verify
            res = self._fallback(u_nom, A, b, u_prev, iters)
        else:
            res = self._one(u_nom, A, b, u_prev)
        u, st, ap, viol, lam, nu, iters = res
        self.log._record_codes(st, ap, viol, time.perf_counter() - t0)
        return QPResult(u, STATUSES[st], _APPLIED[ap], viol, lam, nu, iters, self.solver_name)

    def solve_batch(self, u_nom: Any, A: Any, b: Any, u_prev: Any = None) -> QPResult:
        """Solve ``B`` independent QPs: ``u_nom (B, m)``, ``A (B, k, m)``, ``b (B, k)``.

        Problem by problem the same result as :meth:`solve`; the fields become arrays
        over the batch.  Each problem is recorded in :attr:`log`.
        """
        t0 = time.perf_counter()
        u_nom = np.asarray(u_nom, dtype=float)
        if u_nom.ndim != 2:
            raise UsageError(f"u_nom has shape {u_nom.shape}, expected (B, {self.m})")
        n, m, k = u_nom.shape[0], self.m, self.k
        u_nom, A, b, u_prev = self._coerce(u_nom, A, b, u_prev, (n,))
        self._require_finite(u_nom, A, b)
        U = np.empty((n, m))
        lam = np.empty((n, k))
        nu = np.empty((n, m))
        st = np.zeros(n, dtype=np.int64)
        ap = np.zeros(n, dtype=np.int64)
        viol = np.empty(n)
        iters = np.zeros(n, dtype=np.int64)
        todo: list[int] = []
        if self._daqp:
            # One DAQP call per problem, everything else vectorised over the batch.
            be = self._backend
            nb = be.nb
            F = -u_nom
            BU = np.empty((n, nb + k))
            BU[:, :nb] = self.upper if nb else 0.0
            BU[:, nb:] = b
            solve, H, bl, sense, opts = be._solve, be.H, be.blower, be.sense, be.opts
            ok = np.zeros(n, dtype=bool)
            LAM = np.zeros((n, nb + k))
            for i in range(n):
                x, _, flag, info = solve(H, F[i], A[i], BU[i], bl, sense, **opts)
                iters[i] = info["iterations"]
                if flag == 1:
                    U[i] = x
                    LAM[i] = info["lam"]
                    ok[i] = True
            U[~ok] = 0.0
            self._clip(U)
            # Stacked matmul: the same rounding as A[i] @ U[i] in solve() (einsum is not).
            r = (A @ U[:, :, None])[:, :, 0] - b
            rmax = r.max(axis=1)
            good = ok & (rmax <= self._tol)
            viol[good] = np.maximum(rmax[good], 0.0)
            LAM *= 2.0
            lam[good] = LAM[good, nb:]
            nu[good] = LAM[good, :nb] if nb else 0.0
            # Rows within the scaled tolerance of _feasible are re-judged one by one.
            for i in np.flatnonzero(ok & ~good).tolist():
                feasible, v = self._feasible(A[i], b[i], U[i])
                if feasible:
                    good[i], viol[i], lam[i] = True, v, LAM[i, nb:]
                    nu[i] = LAM[i, :nb] if nb else 0.0
            todo = np.flatnonzero(~good).tolist()
        else:
            todo = list(range(n))
        for i in todo:
            up = None if u_prev is None else u_prev[i]
            if self._daqp:
                res = self._fallback(u_nom[i], A[i], b[i], up, int(iters[i]))
            else:
                res = self._one(u_nom[i], A[i], b[i], up)
            U[i], st[i], ap[i], viol[i], lam[i], nu[i], iters[i] = res
        self.log._record_batch(st, ap, viol, (time.perf_counter() - t0) / max(n, 1))
        table_s, table_a = np.array(STATUSES, dtype=object), np.array(_APPLIED, dtype=object)
        return QPResult(
            _readonly(U),
            _readonly(table_s[st]),
            _readonly(table_a[ap]),
            _readonly(viol),
            _readonly(lam),
            _readonly(nu),
            _readonly(iters),
            self.solver_name,
        )
