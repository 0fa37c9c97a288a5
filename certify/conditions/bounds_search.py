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
  radii: the sampler's shells, a log grid and where ``α2(r)/r²`` or ``α2(r)/r`` has a local
  minimum (a finite set: a dip of α2 between them is not searched).  The caller evaluates the
  history's own sup norm, so a candidate is never trusted, only tried.

*Domain.*  DESIGN.md §1 lists the domain of ``mclf.bounds`` as the region: a counterexample
must be a history with values in the region box, so every box here (and the sampler's
shells, :func:`shell_box`) is intersected with it.  A bound that fails only outside the
region is not a counterexample to the condition certify checks.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import sympy as sp

from certify.conditions.rules import BOUNDS_SHELLS
from certify.model.system import Model, S
from certify.numeric.history import History, concat_histories, region_box
from certify.search.feature_space import FS_ITERATIONS, guarded_search, has_integrals, merge_evidence

__all__ = ["bounds_candidates", "domain_text", "shell_box"]


def shell_box(model: Model, x_star: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """The box ``x* ± r`` (every state) intersected with the region box: the shell's share of
    the condition's domain (DESIGN.md §1, ``mclf.bounds``: region).  ``x*`` lies in the region,
    so the intersection is never empty."""
    lo, hi = region_box(model)
    return np.maximum(lo, x_star - r), np.minimum(hi, x_star + r)


def domain_text(model: Model) -> str:
    """The domain a counterexample of ``mclf.bounds`` lies in, for its message."""
    lo, hi = region_box(model)
    box = ", ".join(f"{s} ∈ [{a:g}, {b:g}]" for s, a, b in zip(model.states, lo, hi))
    return f"a history with values in the region ({box})"


#: radii of the α2 search besides the sampler's shells: a log grid out to the region's corner
#: and the local minima of α2(r)/r² and α2(r)/r there (where a slowly growing α2 dips)
_A2_GRID, _A2_DIPS = 12, 8


def _a2_radii(model: Model, alpha2: sp.Expr | None, rmax: float) -> list[float]:
    if alpha2 is None:
        return []
    # radii beyond the region's corner give the region box itself (boxes are cut to the
    # region) with a larger α2(r): a weaker test, but the grid's points inside stay put
    grid = np.geomspace(1e-3, max(rmax, 10.0), 600)
    out = list(np.geomspace(1e-3, max(rmax, 10.0), _A2_GRID))
    fn = sp.lambdify([S], model.numeric(alpha2), "numpy")
    with np.errstate(all="ignore"):
        a = np.broadcast_to(np.asarray(fn(grid), float), grid.shape)
    for p in (2, 1):
        g = a / grid**p
        dips = np.flatnonzero((g[1:-1] < g[:-2]) & (g[1:-1] <= g[2:])) + 1
        out += list(grid[dips[np.argsort(g[dips])][:_A2_DIPS]])
    return sorted({float(r) for r in out})


_Box = tuple[np.ndarray, np.ndarray]


def _boxes(model: Model, x_star: np.ndarray, out_idx: Sequence[int], alpha2: sp.Expr | None = None
           ) -> list[tuple[float, _Box | None, _Box]]:
    """``(r, box for α1 or None, box for α2)``: the region (``r`` its largest distance from ``x*``
    in the output coordinates), the sampler's shells ``x* ± r`` and, for α2 only, the radii of
    :func:`_a2_radii`; the α2 box keeps the output coordinates within Euclidean radius ``r``.
    Every box is cut to the region (the condition's domain), and duplicates are dropped."""
    lo, hi = region_box(model)
    k = max(1, len(out_idx))
    idx = list(out_idx)
    far = np.maximum(np.abs(lo[idx] - x_star[idx]), np.abs(hi[idx] - x_star[idx]))
    out: list = []
    extra = [r for r in _a2_radii(model, alpha2, float(np.linalg.norm(far))) if r not in BOUNDS_SHELLS]
    for r in (None, *BOUNDS_SHELLS, *extra):
        if r is None:
            box = (lo.copy(), hi.copy())
            radius = float(np.linalg.norm(far))
        else:
            box = shell_box(model, x_star, r)
            radius = float(r)
        lo2, hi2 = box[0].copy(), box[1].copy()
        if r is not None:  # x* ± r/√k in every output coordinate: Euclidean radius ≤ r
            lo2[idx] = np.maximum(lo[idx], x_star[idx] - r / np.sqrt(k))
            hi2[idx] = np.minimum(hi[idx], x_star[idx] + r / np.sqrt(k))
        out.append((radius, None if r in extra else box, (lo2, hi2)))
    return out


def bounds_candidates(model: Model, x_star: np.ndarray, out_idx: Sequence[int], *,
                      V: sp.Expr, scale: sp.Expr, lower: sp.Expr | None, alpha1: sp.Expr | None,
                      alpha2: sp.Expr | None, rng: np.random.Generator, starts: int,
                      iterations: int) -> tuple[History | None, dict | None]:
    """Candidate histories for ``V_i − α1(|φ_i(0)−x*|) < 0`` (``lower``, given ``alpha1``) and
    ``α2(‖φ_i−x*‖) − V_i < 0`` (given ``alpha2``; also without integrals: the sup norm couples
    the point value to the rest of the history), and the searches' evidence (``None``: no
    search)."""
    integrals = has_integrals(model, V)
    if not integrals and alpha2 is None:  # point values alone: the samples and shells cover them
        return None, None
    found: list[History] = []
    evidence: list[dict] = []
    kw = {"starts": starts, "iterations": min(FS_ITERATIONS, iterations)}
    a2 = None if alpha2 is None else model.numeric(alpha2)
    for radius, box1, box2 in _boxes(model, x_star, out_idx, alpha2):
        if lower is not None and alpha1 is not None and box1 is not None and integrals:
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
