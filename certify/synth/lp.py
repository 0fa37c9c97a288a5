"""The candidate step of the synthesis: maximise the worst normalised margin over the rows.

``max t  s.t.  (m0_k + D_k·p) / w_k ≥ t  for every collected row k,  lo ≤ p ≤ hi`` — an LP
(cvxpy, Clarabel), whose optimum ``t*`` is the best worst margin the rows allow in the box.
``t* < 0`` means every ``p`` of the box violates some row.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from certify.synth.affine import Rows

__all__ = ["LPResult", "solve_lp"]


@dataclass(frozen=True)
class LPResult:
    """``p`` and ``t*`` (``None`` when the solver failed: ``status`` says how)."""

    p: np.ndarray | None
    t: float | None
    status: str


def solve_lp(rows: Sequence[Rows], lo: np.ndarray, hi: np.ndarray) -> LPResult:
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
    cons = [m0 / w + (D / w[:, None]) @ p >= t, p >= lo, p <= hi]
    prob = cp.Problem(cp.Maximize(t), cons)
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
