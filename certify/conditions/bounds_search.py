"""The feature-space search for Def. 4(i) with given bounds (``mclf.bounds[i]``).

``V_i = V_i1(φ(0)) + V_i2(φ)``: the point value and the integrals of ``V_i2`` are independent
for PC histories, so ``V_i − α1(|φ_i(0) − x*|)`` can be negative only in a corner of the
feature box (``φ(0)`` far from ``x*``, the integrals at their least), which sampled histories,
continuous up to θ = 0, do not reach.  Each bound is searched on its own
(:func:`certify.search.feature_space.search_feature_space`) over the region and over boxes
around ``x*`` of the radii the sampler uses:

* ``α1(|φ_i(0) − x*|) ≤ V_i`` directly (its margin is a function of features);
* ``V_i ≤ α2(‖φ_i − x*‖)`` on histories with values in a box of Euclidean radius ``r``
  around ``x*`` in the output coordinates, where ``‖φ_i − x*‖ ≤ r``, so a history with
  ``V_i > α2(r)`` violates the bound when ``α2`` is nondecreasing (Def. 4: class K∞).  The
  caller evaluates the history's own sup norm, so a candidate is never trusted, only tried.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import sympy as sp

from certify.conditions.rules import BOUNDS_SHELLS
from certify.model.system import Model, S
from certify.numeric.history import History, concat_histories, region_box
from certify.search.feature_space import FS_ITERATIONS, guarded_search, has_integrals, merge_evidence

__all__ = ["bounds_candidates"]


def _boxes(model: Model, x_star: np.ndarray, out_idx: Sequence[int]
           ) -> list[tuple[float | None, tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]]:
    """``(r, box for α1, box for α2)``: the region (``r`` its largest distance from ``x*`` in
    the output coordinates) and the sampler's shells ``x* ± r``; the α2 box keeps the output
    coordinates within Euclidean radius ``r``."""
    lo, hi = region_box(model)
    k = max(1, len(out_idx))
    idx = list(out_idx)
    far = np.maximum(np.abs(lo[idx] - x_star[idx]), np.abs(hi[idx] - x_star[idx]))
    out = []
    for r in (None, *BOUNDS_SHELLS):
        if r is None:
            box = (lo.copy(), hi.copy())
            radius = float(np.linalg.norm(far))
        else:
            box = (x_star - r, x_star + r)
            radius = float(r)
        lo2, hi2 = box[0].copy(), box[1].copy()
        if r is not None:  # x* ± r/√k in every output coordinate: Euclidean radius ≤ r
            lo2[idx] = x_star[idx] - r / np.sqrt(k)
            hi2[idx] = x_star[idx] + r / np.sqrt(k)
        out.append((radius, box, (lo2, hi2)))
    return out


def bounds_candidates(model: Model, x_star: np.ndarray, out_idx: Sequence[int], *,
                      V: sp.Expr, scale: sp.Expr, lower: sp.Expr | None, alpha1: sp.Expr | None,
                      alpha2: sp.Expr | None, rng: np.random.Generator, starts: int,
                      iterations: int) -> tuple[History | None, dict | None]:
    """Candidate histories for ``V_i − α1(|φ_i(0)−x*|) < 0`` (``lower``, given ``alpha1``) and
    ``α2(‖φ_i−x*‖) − V_i < 0`` (given ``alpha2``), and the searches' evidence (``None``: no
    search, ``V_i`` reads no integral)."""
    if not has_integrals(model, V):
        return None, None
    found: list[History] = []
    evidence: list[dict] = []
    kw = {"starts": starts, "iterations": min(FS_ITERATIONS, iterations)}
    a2 = None if alpha2 is None else model.numeric(alpha2)
    for radius, box1, box2 in _boxes(model, x_star, out_idx):
        if lower is not None and alpha1 is not None:
            hist, ev = guarded_search(model, lower, scale + sp.Abs(lower - V), rng, box=box1, **kw)
            evidence.append(ev)
            if hist is not None:
                found.append(hist)
        if a2 is not None and np.isfinite(radius):
            bound = a2.xreplace({S: sp.Float(radius, 30)})
            hist, ev = guarded_search(model, bound - V, scale + sp.Abs(bound), rng, box=box2, **kw)
            evidence.append(ev)
            if hist is not None:
                found.append(hist)
    return (concat_histories(found) if found else None), merge_evidence(evidence)
