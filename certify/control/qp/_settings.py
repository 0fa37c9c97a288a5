"""Settings of the QP safety filter of eq. (11): solvers, policies and their tolerances."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal

from certify.errors import UsageError

__all__ = [
    "APPLIED",
    "FLAG_FAILED",
    "FLAG_INFEASIBLE",
    "FLAG_OK",
    "POLICIES",
    "SAFE_SOLVER_OPTIONS",
    "SOLVERS",
    "STATUSES",
    "InfeasiblePolicy",
    "QPSettings",
    "SolverName",
]

InfeasiblePolicy = Literal["hold", "nominal", "least-violation"]
SolverName = Literal["auto", "daqp", "clarabel", "scs", "osqp"]

STATUSES: tuple[str, ...] = ("optimal", "infeasible", "fallback")
POLICIES: tuple[str, ...] = ("hold", "nominal", "least-violation")
SOLVERS: tuple[str, ...] = ("auto", "daqp", "clarabel", "scs", "osqp")
#: what produced an input: the QP, or the policy applied instead
APPLIED: tuple[str, ...] = ("qp", "hold", "nominal", "least-violation")

# Tolerances that make each cvxpy solver accurate enough for a safety filter (their
# defaults are not: see :mod:`certify.control.qp`).  Overridable via QPSettings.solver_options.
SAFE_SOLVER_OPTIONS: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {
        "clarabel": MappingProxyType(
            {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "tol_ktratio": 1e-10}
        ),
        "osqp": MappingProxyType({"eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True,
                                  "max_iter": 200_000}),
        "scs": MappingProxyType({"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iters": 200_000}),
    }
)

# Flags a backend reports for one solve (the filter's, not part of a result).
FLAG_OK, FLAG_INFEASIBLE, FLAG_FAILED = 0, 1, 2


@dataclass(frozen=True)
class QPSettings:
    """How a :class:`SafetyFilter` solves eq. (11) and what it does when it cannot.

    ``solver``: ``"auto"`` (= ``"daqp"``, the fast exact path), ``"daqp"``, or a cvxpy
    path ``"clarabel"`` / ``"scs"`` / ``"osqp"``.
    ``on_infeasible``: the policy applied when the QP is infeasible or the solver fails.
    ``feas_tol``: relative tolerance for ``A u ≤ b`` (see :mod:`certify.control.qp`).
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
