"""A (1+λ) evolution strategy on history batches: the search of the DSCP shells and of
``{b_i = 0}`` when the constraint reads more than the current state (eq. (5), Def. 5)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from certify.numeric.history import History

__all__ = ["local_search"]


def local_search(
    objective: Callable[[History], np.ndarray],
    starts: History,
    rng: np.random.Generator,
    box: tuple[np.ndarray, np.ndarray],
    iterations: int,
    *,
    offspring: int = 8,
    repair: Callable[[History], History] | None = None,
) -> tuple[History, np.ndarray]:
    """Minimise ``objective`` from each start by a (1+λ) evolution strategy on the history arrays.

    Moves the pieces' end values and the independent point values (PC histories), clipped
    to ``box``; ``repair`` maps proposals back into the domain (e.g. projection onto
    ``{b_i = 0}`` or rescaling into a DSCP shell).  Step sizes adapt by the 1/5 rule.
    Deterministic for a given ``rng``.  Returns the best history per start and its value.
    """
    lo, hi = (np.asarray(b, dtype=float) for b in box)
    span = (hi - lo)[None, :, None]
    S0 = starts.batch
    cur = starts if repair is None else repair(starts)
    val = np.asarray(objective(cur), dtype=float)
    val = np.where(np.isnan(val), np.inf, val)
    sigma = np.full(S0, 0.1)
    keys = sorted(cur.points)
    for _ in range(iterations):
        rep = np.repeat(np.arange(S0), offspring)
        sg = sigma[rep][:, None, None]
        L = cur.left[rep] + sg * span * rng.standard_normal(cur.left[rep].shape)
        R = cur.right[rep] + sg * span * rng.standard_normal(cur.right[rep].shape)
        pts = {}
        for k in keys:
            p = cur.points[k][rep]
            pts[k] = np.clip(p + sg[:, :, 0] * span[:, :, 0] * rng.standard_normal(p.shape), lo, hi)
        L = np.clip(L, lo[None, :, None], hi[None, :, None])
        R = np.clip(R, lo[None, :, None], hi[None, :, None])
        prop = History(cur.edges, L, R, pts)
        if repair is not None:
            prop = repair(prop)
        pv = np.asarray(objective(prop), dtype=float).reshape(S0, offspring)
        pv = np.where(np.isnan(pv), np.inf, pv)
        best = pv.argmin(axis=1)
        bv = pv[np.arange(S0), best]
        better = bv < val
        idx = np.arange(S0) * offspring + best
        if better.any():
            take = np.where(better, idx, -1)
            sel = [int(t) if t >= 0 else None for t in take]
            newL = np.stack([prop.left[s] if s is not None else cur.left[i] for i, s in enumerate(sel)])
            newR = np.stack([prop.right[s] if s is not None else cur.right[i] for i, s in enumerate(sel)])
            newP = {k: np.stack([prop.points[k][s] if s is not None else cur.points[k][i]
                                 for i, s in enumerate(sel)]) for k in keys}
            cur = History(cur.edges, newL, newR, newP)
            val = np.where(better, bv, val)
        sigma = np.clip(np.where(better, sigma * 1.5, sigma * 0.8), 1e-9, 0.5)
    return cur, val

