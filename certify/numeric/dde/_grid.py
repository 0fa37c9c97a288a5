"""Step sequences for the delay integrator: propagated discontinuities, the grid, the step.

A delay equation started from a history ξ that is not itself a solution has a
solution whose derivatives jump at t = θ_j + Σ m_i τ_i (θ_j a jump of ξ, or θ = 0
where ξ'(0⁻) ≠ ẋ(0⁺)): the method of steps.  A fixed-order Runge–Kutta method
loses its order on a step that straddles such a point, so every one of them up to
``order`` lags deep is made a node of the step sequence.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from certify.errors import UsageError
from certify.numeric.dde._problem import DEFAULT_STEP, DDEProblem, FloatArray, SolverSettings

__all__ = ["StepPlan", "propagated_breakpoints", "segment_grid"]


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


def segment_grid(breakpoints: Iterable[float], t_final: float, h_max: float,
                 substeps: int = 1) -> np.ndarray:
    """Nodes 0 = t_0 < … < t_N = t_final containing every breakpoint.

    Each segment between consecutive breakpoints is cut into the fewest equal
    steps no longer than ``h_max``; when ``h_max`` divides the delays and the
    breakpoints are multiples of them this is exactly the uniform grid.  With
    ``substeps = s`` each of those steps is cut into ``s`` equal ones: the nodes
    contain the nodes for ``s = 1`` bit for bit (``(hi−lo)·(s·i)/(s·k)`` rounds as
    ``(hi−lo)·i/k`` does for ``s`` a power of two).
    """
    tol = _tol(t_final)
    pts = _unique_sorted(
        [0.0, float(t_final), *(b for b in breakpoints if tol < b < t_final - tol)], tol
    )
    pieces = []
    for lo, hi in pairwise(pts):
        k = substeps * max(1, int(np.ceil((hi - lo) / h_max - 1e-9)))
        # lo + (hi-lo)*i/k keeps both ends exact, unlike cumulative sums of h.
        pieces.append(lo + (hi - lo) * np.arange(k) / k)
    pieces.append(np.array([float(t_final)]))
    return np.concatenate(pieces)


class StepPlan:
    """The step and the nodes a run must have, before it starts (the method of steps).

    * ``h``: the fixed step (rk4) or the largest one (adaptive); by default it divides
      the smallest delay, and it never exceeds it, so that every delayed value a stage
      reads is already stored and the scheme stays explicit.
    * ``breaks``: the jumps of ξ and θ = 0 propagated through the lags, and the sample
      instants of a zero-order-hold input: nodes of the step sequence.
    * ``value_jumps``: nodes where a delayed *value* (not just a derivative) jumps, where
      both one-sided derivatives are stored.
    """

    def __init__(self, problem: DDEProblem, t_final: float, settings: SolverSettings,
                 augmented: bool):
        p = problem
        self.tol = tol = _tol(t_final)
        delays = np.asarray(p.delays, dtype=float)
        self.tau_min = float(delays.min()) if delays.size else math.inf

        # the step: divides the smallest delay where it can, never exceeds it
        if settings.h is None:
            if math.isfinite(self.tau_min):
                self.h = self.tau_min / math.ceil(self.tau_min / DEFAULT_STEP - 1e-9)
            else:
                self.h = DEFAULT_STEP
        else:
            self.h = float(settings.h)
            if self.h > self.tau_min * (1 + 1e-12):
                raise UsageError(
                    f"h={self.h!r} exceeds the smallest delay {self.tau_min!r}: the scheme "
                    "needs every delayed value already computed; pass h <= min(delays)"
                )
        self.Ts = settings.sample_period

        # breakpoints: jumps of ξ and θ=0, propagated through the lags
        lags = [*p.delays, *(-s.a for s in p.integrals), *(-s.b for s in p.integrals)]
        sources = [*p.history_jumps, 0.0]
        self.samples: list[float] = []
        if self.Ts is not None:
            ns = math.floor(t_final / self.Ts + 1e-9)
            self.samples = [i * self.Ts for i in range(ns + 1) if i * self.Ts < t_final - tol]
            sources += self.samples
        self.breaks = np.asarray(
            propagated_breakpoints(sources, lags, t_final, settings.discontinuity_order)
            + [s for s in self.samples if s > tol],
            dtype=float,
        )
        self.breaks.sort()
        # nodes where some delayed *value* (not just a derivative) jumps: both
        # one-sided derivatives are needed there
        vj = [j + d for j in p.history_jumps for d in p.delays if j + d > tol]
        if augmented:
            vj += [j - s.a for j in p.history_jumps for s in p.integrals if j - s.a > tol]
            vj += [j - s.b for j in p.history_jumps for s in p.integrals if j - s.b > tol]
        self.value_jumps = np.asarray(sorted(vj), dtype=float)
        self.sample_arr = np.asarray(self.samples, dtype=float)

    def near(self, arr: FloatArray, t: float) -> bool:
        """Whether ``t`` is one of the instants ``arr`` (within the plan's tolerance)."""
        return bool(arr.size) and bool(np.min(np.abs(arr - t)) <= self.tol)

    def near_grid(self, arr: FloatArray, grid: FloatArray) -> NDArray[np.bool_]:
        """:meth:`near` for every node of ``grid`` at once (``arr`` sorted)."""
        if not arr.size:
            return np.zeros(grid.size, dtype=bool)
        k = np.clip(np.searchsorted(arr, grid), 1, arr.size - 1) if arr.size > 1 else None
        if k is None:
            return np.abs(grid - arr[0]) <= self.tol
        d = np.minimum(np.abs(grid - arr[k - 1]), np.abs(grid - arr[k]))
        return d <= self.tol

    def node_flags(self, grid: FloatArray) -> list[tuple[bool, bool]]:
        """``(sample, jump)`` of every node of a fixed grid, classified once (vectorised).

        ``sample``: a new input sample is taken there; ``jump``: ẋ may jump there (a
        sample, or a delayed value jumping).
        """
        sample = self.near_grid(self.sample_arr, grid)
        return list(zip(sample.tolist(), (sample | self.near_grid(self.value_jumps, grid)).tolist()))

    def flags_at(self, t: float) -> tuple[bool, bool]:
        """:meth:`node_flags` of one node at ``t`` (adaptive steps)."""
        sample = self.Ts is not None and self.near(self.sample_arr, t)
        return sample, sample or self.near(self.value_jumps, t)
