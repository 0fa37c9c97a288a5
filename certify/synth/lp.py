"""The candidate step of the synthesis: maximise the worst normalised margin over the rows.

``max t  s.t.  (m0_k + D_k·p) / w_k ≥ t  for every collected row k,  lo ≤ p ≤ hi`` — an LP
(cvxpy, Clarabel), whose optimum ``t*`` is the best worst margin the rows allow in the box.
``t* < 0`` means every ``p`` of the box violates some row.

``objective`` (``--objective gain``): only the rows of the named conditions (the small gain)
enter ``t``; every other row is a constraint ``m_k / w_k ≥ HARD_SLACK`` — the largest small-gain
margin the other conditions' rows allow.  When those constraints are infeasible the plain LP
above is solved instead, so its ``t* < 0`` still says which rows block.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from certify.synth.affine import Rows

__all__ = ["HARD_SLACK", "LPResult", "solve_lp"]

#: the normalised margin the non-objective rows keep under ``objective`` (a strict side, so the
#: rounded point does not land on their boundary)
HARD_SLACK = 1e-6


@dataclass(frozen=True)
class LPResult:
    """``p`` and ``t*`` (``None`` when the solver failed: ``status`` says how)."""

    p: np.ndarray | None
    t: float | None
    status: str


def solve_lp(rows: Sequence[Rows], lo: np.ndarray, hi: np.ndarray,
             objective: frozenset[str] | None = None) -> LPResult:
    """The LP of the module docstring over ``rows`` (at least one row)."""
    import cvxpy as cp  # the solver stack loads only when a synthesis runs

    m0 = np.concatenate([r.m0 for r in rows])
    D = np.concatenate([r.D for r in rows], axis=0)
    w = np.concatenate([r.weight(lo, hi) for r in rows])
    if not (np.all(np.isfinite(m0)) and np.all(np.isfinite(D))):
        return LPResult(None, None, "a row is NaN/inf (the margin is undefined at a counterexample)")
    n = lo.size
    p = cp.Variable(n)
    t = cp.Variable()
    goal = np.concatenate([np.full(r.m0.size, objective is None or r.condition in objective) for r in rows])
    if objective is not None and goal.any() and not goal.all():
        hard = m0[~goal] / w[~goal] + (D[~goal] / w[~goal, None]) @ p >= HARD_SLACK
        cons = [m0[goal] / w[goal] + (D[goal] / w[goal, None]) @ p >= t, hard, p >= lo, p <= hi, t <= 1]
        out = _solve(cp.Problem(cp.Maximize(t), cons), p, t, n, lo, hi, m0[goal], D[goal], w[goal])
        if out.p is not None:
            return out
    cons = [m0 / w + (D / w[:, None]) @ p >= t, p >= lo, p <= hi]
    return _solve(cp.Problem(cp.Maximize(t), cons), p, t, n, lo, hi, m0, D, w)


def _solve(prob, p, t, n: int, lo: np.ndarray, hi: np.ndarray, m0: np.ndarray, D: np.ndarray,
           w: np.ndarray) -> LPResult:
    import cvxpy as cp  # the solver stack loads only when a synthesis runs

    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        return LPResult(None, None, f"solver error: {exc}")
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or p.value is None or t.value is None:
        return LPResult(None, None, f"LP status {prob.status}")
    pv = np.clip(np.asarray(p.value, dtype=float).reshape(n), lo, hi)
    tv = float(t.value)
    if not math.isfinite(tv):
        return LPResult(None, None, "LP returned a non-finite optimum")
    # the exact worst margin at the (clipped) point, not the solver's t
    worst = float(np.min(m0 / w + (D / w[:, None]) @ pv))
    return LPResult(pv, worst, str(prob.status))
