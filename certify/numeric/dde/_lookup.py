"""Every delayed value of a fixed-step RK4 run, planned from its grid and read in blocks."""

from __future__ import annotations

import numpy as np

from certify.numeric.dde._hermite import hermite_apply, hermite_weights
from certify.numeric.dde._problem import FloatArray
from certify.numeric.dde._solution import Solution

__all__ = ["LookupPlan"]


class LookupPlan:
    """Every delayed value a fixed-step RK4 run reads, planned from its grid.

    On a fixed grid the instants ``t − τ_k`` read at every node (right side), at the two
    mid stages of a step (they share theirs) and at its last stage are known before the
    run starts, and since ``h ≤ τ_min`` each of them lies in the history or on an
    interval that is already stored when it is read (the method of steps).  They are
    classified here (vectorised, ``CHUNK`` events at a time) exactly as
    :meth:`Solution.point` classifies one instant (history with its one-sided values at
    declared jumps, a stored node within ``tol``, or the cubic Hermite piece of
    interval ``j``), and evaluated in blocks: when an event is
    read that is not in the current block, it and every following event whose nodes are
    all stored are evaluated at once — one vectorised Hermite evaluation for about
    ``3 τ_min / h`` events, one history call for the first ``τ`` — instead of one search
    and four small products per stage.  Same formulas, same order of operations, same
    snapping: the values are the pointwise path's, bit for bit.

    Event ``e = 3 i + c``: ``c = 0`` node ``i`` (right side), ``c = 1`` the mid stages of
    step ``i``, ``c = 2`` its last stage (left side).
    """

    _HIST, _NODE, _HERM = 0, 1, 2
    #: elements per block buffer (delays × batch × states per event): ~1 MB
    BLOCK_ELEMENTS = 1 << 17
    #: events classified at a time (the plan's memory is O(CHUNK · delays), not O(steps))
    CHUNK = 3 * 1024

    def __init__(self, sol: Solution, delays: FloatArray, grid: FloatArray):
        self.grid = grid
        self.ns = grid.size - 1
        self.n_events = 3 * self.ns + 1
        self.tol = sol.tol
        self.delays = delays
        self.nd = delays.size
        self.jumps = sol.jumps
        per_event = max(1, self.nd * sol.B * sol.n)
        self.cap = int(min(self.n_events, max(4, self.BLOCK_ELEMENTS // per_event)))
        self.buf = np.empty((self.cap, self.nd, sol.B, sol.n))
        self.e0 = self.e1 = 0  # the block in buf
        self.c0 = self.c1 = 0  # the classified chunk

    def _classify(self, c0: int) -> None:
        """Classify events ``[c0, c0 + CHUNK)`` as :meth:`Solution.point` would."""
        grid, ns, tol, jumps = self.grid, self.ns, self.tol, self.jumps
        c1 = min(self.n_events, c0 + self.CHUNK)
        ev = np.arange(c0, c1)
        i, c = ev // 3, ev % 3
        ip = np.minimum(i + 1, ns)
        # the stage times as the step computes them: t, t + 0.5 h, t + 1.0 h
        ts = grid[i] + np.array([0.0, 0.5, 1.0])[c] * (grid[ip] - grid[i])
        ts[c == 0] = grid[i[c == 0]]
        left = c == 2
        s = ts[:, None] - self.delays[None, :]  # (E, nd)
        left_at_0 = bool(jumps.size) and jumps[-1] == 0
        hist = (s < -tol) | ((s <= tol) & left[:, None] & left_at_0)
        stored = ~hist & (s > tol)
        j = np.clip(np.searchsorted(grid, s, side="right") - 1, 0, ns)
        lo = stored & (np.abs(s - grid[j]) <= tol)
        j1 = np.minimum(j + 1, ns)
        hi = stored & ~lo & (j + 1 <= ns) & (np.abs(s - grid[j1]) <= tol)
        herm = stored & ~lo & ~hi
        kind = np.full(s.shape, self._NODE, dtype=np.int8)  # s within tol of 0: node 0
        idx = np.zeros(s.shape, dtype=np.intp)
        kind[herm] = self._HERM
        idx[herm] = j[herm]
        idx[lo] = j[lo]
        idx[hi] = j1[hi]
        need = idx + herm  # the last node each value reads
        # history: ξ(s), or its one-sided value at a declared jump (as Solution.history_sided)
        theta = np.minimum(s, 0.0)
        kind[hist] = self._HIST
        need[hist] = -1
        if jumps.size and hist.any():
            near = np.abs(theta[:, :, None] - jumps[None, None, :])
            at = hist & (near.min(axis=2) <= tol)
            jj = jumps[near.argmin(axis=2)]
            side_left = np.broadcast_to(left[:, None], s.shape)
            own = at & (jj == 0.0) & ~side_left  # x(0) itself, from the right
            kind[own], idx[own], need[own] = self._NODE, 0, 0
            rest = at & ~own
            theta[rest] = np.where(side_left[rest], np.nextafter(jj[rest], -np.inf),
                                   np.nextafter(jj[rest], np.inf))
        # positions (e − c0)·nd + k of each kind, with what evaluating them takes
        kind, idx, theta, s = kind.ravel(), idx.ravel(), theta.ravel(), s.ravel()
        self.herm_pos = np.flatnonzero(kind == self._HERM)
        self.herm_j = idx[self.herm_pos]
        self.herm_w = hermite_weights(grid, self.herm_j, s[self.herm_pos])
        self.node_pos = np.flatnonzero(kind == self._NODE)
        self.node_j = idx[self.node_pos]
        self.hist_pos = np.flatnonzero(kind == self._HIST)
        self.hist_theta = theta[self.hist_pos]
        self.need = need.max(axis=1)
        self.need_cum = np.maximum.accumulate(self.need)
        self.c0, self.c1 = c0, c1

    def values(self, sol: Solution, e: int) -> FloatArray | None:
        """``xd`` ``(nd, B, n)`` of event ``e``, or None when its nodes are not stored yet."""
        if self.e0 <= e < self.e1:
            return self.buf[e - self.e0]
        if not self.c0 <= e < self.c1:
            self._classify(e)
        c0 = self.c0
        avail = sol.N - 1
        if self.need[e - c0] > avail:
            return None  # (only if the step exceeded the smallest delay: pointwise path)
        e_end = c0 + int(self.need_cum.searchsorted(avail, side="right"))
        e_end = min(max(e_end, e + 1), e + self.cap, self.c1)
        n = sol.n
        lo, hi = (e - c0) * self.nd, (e_end - c0) * self.nd
        flat = self.buf[: e_end - e].reshape(-1, sol.B, n)
        a, b = self.herm_pos.searchsorted((lo, hi))
        if b > a:
            w = tuple(wk[a:b] for wk in self.herm_w)
            flat[self.herm_pos[a:b] - lo] = hermite_apply(
                sol.Z, sol.FR, sol.FL, self.herm_j[a:b], w)[:, :, :n]
        a, b = self.node_pos.searchsorted((lo, hi))
        if b > a:
            flat[self.node_pos[a:b] - lo] = sol.Z[self.node_j[a:b], :, :n]
        a, b = self.hist_pos.searchsorted((lo, hi))
        if b > a:
            flat[self.hist_pos[a:b] - lo] = sol.history(self.hist_theta[a:b]).transpose(2, 0, 1)
        self.e0, self.e1 = e, e_end
        return self.buf[0]

