"""The candidate step of the synthesis: maximise the worst normalised margin over the rows.

``max t  s.t.  (m0_k + D_k·p) / w_k ≥ t  for every collected row k,  lo ≤ p ≤ hi`` — an LP
(cvxpy, Clarabel), whose optimum ``t*`` is the best worst margin the rows allow in the box.
``t* < 0`` means every ``p`` of the box violates some row.

``--objective gain`` (:func:`solve_gain_lp`): minimise the small gain's ``κ ≥ ρ(M)`` — with
``ζ > 0`` fixed, ``Σ_i ζ_i γ̄_ij(p) ≤ κ ζ_j ρ̃_j(p)`` for every ``j`` is linear in ``p`` at fixed
``κ``, so ``κ`` is bisected over LP feasibility problems — subject to every other row keeping
``m_k / w_k ≥ HARD_SLACK``; ``ζ`` is then moved to the Perron vector at the new point and the
bisection repeated (a few alternations: each is sufficient for ``ρ(M) ≤ κ``, and with ζ the
Perron vector the bound is tight at that point).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from certify.synth.affine import GainRows, Rows

__all__ = ["HARD_SLACK", "LPResult", "solve_gain_lp", "solve_lp"]

#: the normalised margin the non-objective rows keep under ``objective`` (a strict side, so the
#: rounded point does not land on their boundary)
HARD_SLACK = 1e-6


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


#: alternations of ζ (Perron vector) and the κ bisection; bisection steps per alternation
GAIN_ALTERNATIONS, GAIN_BISECTIONS = 8, 30


def _gain_slacks(g: GainRows, z: np.ndarray, kappa: float, p) -> list:
    """``(κ ζ_j ρ̃_j(p) − Σ_i ζ_i γ̄_ij(p)) / (κ ζ_j)`` per column ``j``: ≥ 0 gives ``ρ(M) ≤ κ`` at this ζ."""
    out = []
    for j, (c, gr) in enumerate(g.rho):
        inflow = sum(z[i] * (cc + gg @ p) for (i, jj), (cc, gg) in g.gamma.items() if jj == j)
        out.append((kappa * z[j] * (c + gr @ p) - inflow) / (kappa * z[j]))
    return out


def _gain_cons(cp, g: GainRows, z: np.ndarray, kappa: float, p) -> list:
    cons = [s >= 0 for s in _gain_slacks(g, z, kappa, p)]
    cons += [c + gr @ p >= HARD_SLACK for c, gr in g.rho]
    return cons


def _m(g: GainRows, p: np.ndarray) -> np.ndarray:
    rho, G = g.matrices(p)
    return G / rho[None, :]


def solve_gain_lp(hard: Sequence[Rows], gains: Sequence[GainRows], lo: np.ndarray, hi: np.ndarray,
                  start: np.ndarray) -> LPResult:
    """The ``--objective gain`` step (module docstring): ``t = 1 − κ`` at the best point found."""
    import cvxpy as cp  # the solver stack loads only when a synthesis runs

    n = lo.size
    p = cp.Variable(n)
    base = [p >= lo, p <= hi]
    if hard:
        m0 = np.concatenate([r.m0 for r in hard])
        D = np.concatenate([r.D for r in hard], axis=0)
        w = np.concatenate([r.weight(lo, hi) for r in hard])
        if not (np.all(np.isfinite(m0)) and np.all(np.isfinite(D))):
            return LPResult(None, None, "a row is NaN/inf (the margin is undefined at a counterexample)")
        base.append(m0 / w + (D / w[:, None]) @ p >= HARD_SLACK)
    best: tuple[float, np.ndarray] | None = None
    point = np.asarray(start, dtype=float)
    for _ in range(GAIN_ALTERNATIONS):
        zs = [g.zeta(point) for g in gains]
        lo_k, hi_k, found = 0.0, 1.0, None
        for _ in range(GAIN_BISECTIONS):
            k = (lo_k + hi_k) / 2
            cons = base + [c for g, z in zip(gains, zs) for c in _gain_cons(cp, g, z, k, p)]
            prob = cp.Problem(cp.Minimize(0), cons)
            try:
                prob.solve(solver=cp.CLARABEL)
            except cp.error.SolverError:
                lo_k = k
                continue
            if prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and p.value is not None:
                hi_k, found = k, np.clip(np.asarray(p.value, dtype=float).reshape(n), lo, hi)
            else:
                lo_k = k
        if found is None:
            break
        # at the best κ, the point with the most slack in the other columns: moving ζ to the
        # Perron vector there lowers κ in the next alternation (the LP's vertex may be any point)
        cons = base + [c for g, z in zip(gains, zs) for c in _gain_cons(cp, g, z, hi_k, p)]
        slack = sum(s for g, z in zip(gains, zs) for s in _gain_slacks(g, z, hi_k, p))
        prob = cp.Problem(cp.Maximize(slack), cons)
        try:
            prob.solve(solver=cp.CLARABEL)
            if prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and p.value is not None:
                found = np.clip(np.asarray(p.value, dtype=float).reshape(n), lo, hi)
        except cp.error.SolverError:
            pass
        hi_k = max(max(float(np.max(np.abs(np.linalg.eigvals(_m(g, found))))) for g in gains), 0.0)
        if best is None or hi_k < best[0] - 1e-9:
            best, point = (hi_k, found), found
        else:
            break
    if best is None:
        return LPResult(None, None, "no point of the box keeps the other rows and ρ(M) < 1 with these ζ")
    return LPResult(best[1], 1.0 - best[0], "optimal")
