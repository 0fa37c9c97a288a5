"""Step sequences for the delay integrator: propagated discontinuities and the grid.

A delay equation started from a history ξ that is not itself a solution has a
solution whose derivatives jump at t = θ_j + Σ m_i τ_i (θ_j a jump of ξ, or θ = 0
where ξ'(0⁻) ≠ ẋ(0⁺)): the method of steps.  A fixed-order Runge–Kutta method
loses its order on a step that straddles such a point, so every one of them up to
``order`` lags deep is made a node of the step sequence.
"""

from __future__ import annotations

from collections.abc import Iterable
from itertools import pairwise

import numpy as np

__all__ = ["propagated_breakpoints", "segment_grid"]


def _tol(t_final: float) -> float:
    # Points closer than this are the same point: it is far above rounding
    # in sums of a few delays and far below any sensible step.
    return 1e-10 * max(1.0, abs(t_final))


def _unique_sorted(values: Iterable[float], tol: float) -> list[float]:
    out: list[float] = []
    for v in sorted(values):
        if not out or v - out[-1] > tol:
            out.append(v)
    return out


def propagated_breakpoints(
    sources: Iterable[float],
    lags: Iterable[float],
    t_final: float,
    order: int,
    *,
    max_points: int = 200_000,
) -> list[float]:
    """Points in (0, t_final) reached from ``sources`` by adding 1..``order`` lags.

    ``sources`` are instants (≤ t_final) where something in the solution, the
    history or the input jumps; ``lags`` are the positive delays through which the
    right-hand side sees the past (discrete delays and integral window ends).
    """
    tol = _tol(t_final)
    lag_list = _unique_sorted((float(L) for L in lags if L > tol), tol)
    frontier = _unique_sorted((float(s) for s in sources), tol)
    found: set[float] = set()
    for _ in range(order):
        nxt = [p + L for p in frontier for L in lag_list if p + L < t_final - tol]
        frontier = _unique_sorted(nxt, tol)
        found.update(p for p in frontier if p > tol)
        if len(found) > max_points:
            raise ValueError(
                f"more than {max_points} propagated discontinuities before t_final={t_final}: "
                "lower SolverSettings.discontinuity_order or the number of distinct delays"
            )
        if not frontier:
            break
    return _unique_sorted(found, tol)


def segment_grid(breakpoints: Iterable[float], t_final: float, h_max: float) -> np.ndarray:
    """Nodes 0 = t_0 < … < t_N = t_final containing every breakpoint.

    Each segment between consecutive breakpoints is cut into the fewest equal
    steps no longer than ``h_max``; when ``h_max`` divides the delays and the
    breakpoints are multiples of them this is exactly the uniform grid.
    """
    tol = _tol(t_final)
    pts = _unique_sorted(
        [0.0, float(t_final), *(b for b in breakpoints if tol < b < t_final - tol)], tol
    )
    pieces = []
    for lo, hi in pairwise(pts):
        k = max(1, int(np.ceil((hi - lo) / h_max - 1e-9)))
        # lo + (hi-lo)*i/k keeps both ends exact, unlike cumulative sums of h.
        pieces.append(lo + (hi - lo) * np.arange(k) / k)
    pieces.append(np.array([float(t_final)]))
    return np.concatenate(pieces)
