"""Integral features of the dense solution: ``∫_a^b q(x(t+θ), θ) dθ`` (DESIGN §1).

Either Gauss–Legendre quadrature of the dense history on each stored interval (the
history part split at the jumps of ξ), or — for augmented states ``y = ∫_a^b q`` —
their exact Leibniz derivative ``q(x(t+b)) − q(x(t+a))`` (only for θ-independent ``q``).
"""

from __future__ import annotations

import math
from itertools import pairwise
from typing import Any

import numpy as np
from numpy.typing import NDArray

from certify.errors import UsageError
from certify.numeric.dde._hermite import hermite
from certify.numeric.dde._lean import LeanWindows
from certify.numeric.dde._problem import (
    DDEProblem,
    FloatArray,
    IntegralGroup,
    IntegralSpec,
    SolverSettings,
)
from certify.numeric.dde._solution import Solution

__all__ = ["Quadrature"]


class Quadrature:
    """The integral features of one integration, read from its :class:`Solution`."""

    #: values per chunk of an integral group's integrand (IntegralGroup.q_rows)
    GROUP_CHUNK = 1 << 16
    #: states × batch from which interpolated quadrature nodes are kept (below: recomputed)
    NODE_CACHE_MIN = 512
    #: one history's integrals from kept interval products (:meth:`lean_integrals`); False
    #: runs the general path everywhere (the tests compare the two)
    LEAN = True

    def __init__(self, problem: DDEProblem, settings: SolverSettings, sol: Solution, h: float):
        self.sol = sol
        self.h = h
        self.specs = problem.integrals
        self.k = len(problem.integrals)
        # integral groups (index arrays) and the integrals evaluated one by one
        self._groups = [(g, np.asarray(g.index, dtype=np.intp)) for g in problem.integral_groups
                        if g.index]
        self._batches = tuple(problem.integral_batches)
        grouped = {i for g in problem.integral_groups for i in g.index}
        self._singles = [i for i in range(self.k) if i not in grouped]
        gx, gw = np.polynomial.legendre.leggauss(settings.quad_nodes)
        self.gx, self.gw = gx, gw
        self._node_cache: tuple[FloatArray, NDArray] | None = None  # see stored_values
        self._lean: LeanWindows | None = None  # see lean_integrals

    def start(self, augmented: bool) -> None:
        """Size the kept quadrature nodes once the batch is known (large networks only)."""
        B, n = self.sol.B, self.sol.n
        if self.k and not augmented and B * n >= self.NODE_CACHE_MIN:
            # intervals of the longest window (fixed step: its length / h, plus slack)
            span = max((s.b - s.a for s in self.specs), default=0.0)
            R = 2 * math.ceil(span / self.h + 1e-9) + 8
            self._node_cache = (np.empty((R, self.gx.size, B, n)), np.full(R, -1))
        self._lean = None
        if (self.LEAN and self.k and not augmented and B == 1 and B * n < self.NODE_CACHE_MIN
                and not self._groups and all(s.theta_free for s in self.specs)):
            windows: dict[tuple[float, float], list[int]] = {}
            for i, spec in enumerate(self.specs):
                windows.setdefault((spec.a, spec.b), []).append(i)
            self._lean = LeanWindows(self.sol, self.gx, self.gw, self.k, windows, self.specs,
                                     self._batches)

    def gl(self, edges: FloatArray) -> tuple[FloatArray, FloatArray, NDArray]:
        """Gauss nodes/weights on each piece [edges[i], edges[i+1]] (+ piece index)."""
        lo, hi = edges[:-1], edges[1:]
        keep = hi - lo > 0
        lo, hi = lo[keep], hi[keep]
        idx = np.nonzero(keep)[0]
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        nodes = (mid[:, None] + half[:, None] * self.gx[None, :]).ravel()
        weights = (half[:, None] * self.gw[None, :]).ravel()
        return nodes, weights, np.repeat(idx, self.gx.size)

    def history_quad_nodes(self, lo: float, hi: float, fine: bool) -> tuple[FloatArray, ...]:
        """Gauss nodes and weights on ``[lo, hi] ⊂ [-Δ, 0]``, split at the jumps of ξ."""
        inner = self.sol.jumps[(self.sol.jumps > lo) & (self.sol.jumps < hi)]
        edges = np.concatenate([[lo], inner, [hi]])
        # ξ is smooth between its jumps but otherwise unknown: pieces no longer than the
        # step (h/4 for the one-off initial value of an augmented state) keep this
        # quadrature at the accuracy of the one on the computed solution
        size = self.h / 4 if fine else self.h
        sub = []
        for a, b in pairwise(edges):
            kk = max(1, math.ceil((b - a) / size - 1e-9))
            sub.append(a + (b - a) * np.arange(kk) / kk)
        edges = np.concatenate([*sub, [hi]])
        nodes, w, _ = self.gl(edges)
        return nodes, w

    def window(
        self, a: float, b: float, t: float, z: FloatArray, fine: bool = False
    ) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """Quadrature nodes of ``[t+a, t+b]`` on the dense history: ``(xs (B, n, K), θ, w)``.

        Shared by every integral over the same window (the robots' four ``V_i2`` read
        the same ``[t−Δ, t]``): the history is interpolated once, not once per integral.
        """
        sol = self.sol
        lo, hi = t + a, t + b
        parts_x, parts_s, parts_w = [], [], []
        if lo < 0:
            nodes, w = self.history_quad_nodes(lo, min(hi, 0.0), fine)
            if nodes.size:
                parts_x.append(sol.history(nodes).transpose(2, 0, 1))
                parts_s.append(nodes)
                parts_w.append(w)
        N = sol.N
        if N == 0:  # at t = 0 the window lies in the history
            hi = min(hi, 0.0)
            N, tn = 1, 0.0
        else:
            tn = sol.T[N - 1]
        a2, b2 = max(lo, 0.0), min(hi, tn)
        if b2 > a2 and N >= 2:
            T = sol.T[:N]
            j0 = int(np.searchsorted(T, a2, side="right")) - 1
            j1 = int(np.searchsorted(T, b2, side="left"))
            edges = np.concatenate([[a2], T[j0 + 1 : j1], [b2]])
            nodes, w, piece = self.gl(edges)
            j = np.minimum(j0 + piece, N - 2)
            parts_x.append(self.stored_values(edges, j, nodes))
            parts_s.append(nodes)
            parts_w.append(w)
        a3 = max(lo, tn)
        if hi > a3 + sol.tol:
            nodes, w, _ = self.gl(np.array([a3, hi]))
            parts_x.append(sol.extrap(nodes)[:, :, : sol.n])
            parts_s.append(nodes)
            parts_w.append(w)
        if not parts_x:
            return None
        xs = np.concatenate(parts_x, axis=0).transpose(1, 2, 0)  # (B, n, K)
        return xs, np.concatenate(parts_s) - t, np.concatenate(parts_w)

    def stored_values(self, edges: FloatArray, j: NDArray, nodes: FloatArray) -> FloatArray:
        """The dense solution at Gauss nodes on stored intervals: ``(K, B, n)``.

        The nodes of a whole stored interval ``[T_j, T_{j+1}]`` are the same at every stage
        whose window covers it, and so are their Hermite values (nodes and values depend on
        the stored ``T, Z, FR, FL`` of ``j, j+1`` alone): for a large network they are kept
        in a ring of intervals instead of being re-interpolated at every stage — a
        window of 50 intervals shifts by one per step.  The same numbers, bit for bit;
        partial pieces at the window's ends are interpolated as before.
        """
        sol = self.sol
        n = sol.n
        if sol.B * n < self.NODE_CACHE_MIN:
            return hermite(sol.T, sol.Z, sol.FR, sol.FL, j, nodes)[:, :, :n]
        g = self.gx.size
        lo, hi = edges[:-1], edges[1:]
        keep = hi - lo > 0
        lo, hi = lo[keep], hi[keep]
        jp = j[::g]  # the interval of each kept piece
        T = sol.T
        full = (lo == T[jp]) & (hi == T[jp + 1])
        cache = self._node_cache
        R = 0 if cache is None else cache[0].shape[0]
        fj = jp[full]
        if fj.size == 0 or fj.size > R or (fj.size > 1 and np.unique(fj % R).size < fj.size):
            return hermite(sol.T, sol.Z, sol.FR, sol.FL, j, nodes)[:, :, :n]
        vals, tags = cache
        slots = fj % R
        miss = tags[slots] != fj
        if miss.any():
            mj = fj[miss]
            pos = (np.flatnonzero(full)[miss][:, None] * g + np.arange(g)).ravel()
            new = hermite(sol.T, sol.Z, sol.FR, sol.FL, np.repeat(mj, g), nodes[pos])
            vals[slots[miss]] = new[:, :, :n].reshape(mj.size, g, sol.B, n)
            tags[slots[miss]] = mj
        out = np.empty((nodes.size, sol.B, n))
        fpos = (np.flatnonzero(full)[:, None] * g + np.arange(g)).ravel()
        out[fpos] = vals[slots].reshape(-1, sol.B, n)
        if not full.all():
            ppos = (np.flatnonzero(~full)[:, None] * g + np.arange(g)).ravel()
            out[ppos] = hermite(sol.T, sol.Z, sol.FR, sol.FL, j[ppos], nodes[ppos])[:, :, :n]
        return out

    def quad(self, spec: IntegralSpec, t: float, z: FloatArray, fine: bool = False,
             window: tuple[FloatArray, FloatArray, FloatArray] | None = None) -> FloatArray:
        """∫_a^b q(x(t+θ), θ) dθ by Gauss–Legendre on the dense history: (B,)."""
        win = self.window(spec.a, spec.b, t, z, fine) if window is None else window
        if win is None:
            return np.zeros(self.sol.B)
        xs, theta, w = win
        qv = np.asarray(spec.q(xs, theta), dtype=float)
        # an elementwise product and row sums, not BLAS: a batch member gets the same
        # bits whatever the batch size
        return (qv * w[None, :]).sum(axis=1)

    def integrals(self, t: float, z: FloatArray, fine: bool = False) -> FloatArray:
        """Every integral feature at a stage or node: ``(B, k)``.

        An :class:`IntegralGroup` is one integrand call and one row-sum for all its
        members (the same products and sums per member as :meth:`quad`)."""
        sol = self.sol
        if self._lean is not None and not fine:
            lean = self.lean_integrals(t, z)
            if lean is not None:
                return lean
        wins: dict[tuple[float, float], Any] = {}
        out = np.empty((sol.B, self.k))
        for g, idx in self._groups:
            key = (g.a, g.b)
            if key not in wins:
                wins[key] = self.window(g.a, g.b, t, z, fine)
            win = wins[key]
            if win is None:
                out[:, idx] = 0.0
                continue
            self.group_sums(g, idx, win, out)
        for i in self._singles:
            spec = self.specs[i]
            key = (spec.a, spec.b)
            if key not in wins:
                wins[key] = self.window(spec.a, spec.b, t, z, fine)
            out[:, i] = self.quad(spec, t, z, window=wins[key])
        return out

    def lean_integrals(self, t: float, z: FloatArray) -> FloatArray | None:
        """:meth:`integrals` for one history and θ-free integrands (:class:`LeanWindows`:
        products kept per stored interval, the same numbers), or None: the general path."""
        return None if self._lean is None else self._lean(t)

    def group_sums(self, g: IntegralGroup, idx: NDArray, win: tuple[FloatArray, FloatArray, FloatArray],
                   out: FloatArray) -> None:
        """``out[:, idx]`` = the integrals of group ``g`` on window ``win`` ``(xs, θ, w)``."""
        xs, theta, w = win
        B = xs.shape[0]
        step = idx.size if g.q_rows is None else max(1, self.GROUP_CHUNK // (B * theta.size))
        for r0 in range(0, idx.size, step):
            sl = slice(r0, min(r0 + step, idx.size))
            qv = np.asarray(g.q(xs, theta) if step >= idx.size else g.q_rows(xs, theta, sl),
                            dtype=float)
            want = (B, sl.stop - sl.start, theta.size)
            if qv.shape != want:
                raise UsageError(f"IntegralGroup.q returned shape {qv.shape}; expected "
                                 f"(B, members, K) = {want}")
            out[:, idx[sl]] = (qv * w).sum(axis=2)  # per member: the same row sums

    def leibniz(self, t: float, z: FloatArray, side: str) -> FloatArray:
        """ẏ of the augmented states ``y = ∫_a^b q``: ``q(x(t+b)) − q(x(t+a))``, ``(B, k)``."""
        point = self.sol.point
        dy = np.empty((self.sol.B, self.k))
        for g, idx in self._groups:
            xb = point(t + g.b, side, t, z)
            xa = point(t + g.a, side, t, z)
            th = np.array([g.b, g.a])
            qv = np.asarray(g.q(np.stack([xb, xa], axis=2), th), dtype=float)
            dy[:, idx] = qv[:, :, 0] - qv[:, :, 1]
        for i in self._singles:
            spec = self.specs[i]
            xb = point(t + spec.b, side, t, z)
            xa = point(t + spec.a, side, t, z)
            th = np.array([spec.b, spec.a])
            qv = np.asarray(spec.q(np.stack([xb, xa], axis=2), th), dtype=float)
            dy[:, i] = qv[:, 0] - qv[:, 1]
        return dy
