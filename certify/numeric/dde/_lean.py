"""One history's integral features at a stage, from products kept per stored interval.

:class:`Quadrature` integrates ``∫_a^b q(x(t+θ)) dθ`` over a window by Gauss–Legendre
quadrature on each of its pieces (:meth:`Quadrature.window`).  The window's whole stored
intervals are the same pieces at every stage that covers them — the same Gauss nodes,
Hermite values, integrand values and weights — so for one history their products
``q·w`` are computed once per interval and kept; a stage computes only its partial first
piece (and a partial last one), the interval stored since the last call and the
extrapolated step, in one Hermite evaluation and one integrand call, and sums each
integral's products in the order :meth:`Quadrature.window` lays them out.

The same numbers, bit for bit.  Nodes, weights and Hermite basis weights are the same
IEEE operations in Python floats as the numpy expressions of ``Quadrature.gl`` and
``hermite_weights`` (element by element); values and products are the same elementwise
numpy operations; and one history's integral is one row sum of the same values in the
same order (numpy's pairwise sum of a single row does not depend on its memory layout).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from certify.numeric.dde._hermite import hermite_apply
from certify.numeric.dde._problem import FloatArray
from certify.numeric.dde._solution import Solution

__all__ = ["LeanWindows"]


class LeanWindows:
    """The integrals of one history, window by window (θ-free integrands, no groups).

    ``windows``: ``{(a, b): [integral positions]}``; ``batches``: ``IntegralGroup`` s whose
    integrands are evaluated in one call; ``specs``: the problem's ``IntegralSpec`` s.
    """

    def __init__(self, sol: Solution, gx: FloatArray, gw: FloatArray, k: int,
                 windows: dict[tuple[float, float], list[int]], specs, batches):
        self.sol, self.k = sol, k
        self.gx, self.gw = gx.tolist(), gw.tolist()
        self.g = len(self.gx)
        # per window: [members, evaluations, kept products (members, intervals·g), done]
        self.entries: list[list[Any]] = []
        for (a, b), members in windows.items():
            row = {i: r for r, i in enumerate(members)}
            left = set(members)
            evals: list = []
            for bt in batches:
                if bt.index and bt.index[0] in row:
                    evals.append((True, bt.q, np.array([row[i] for i in bt.index], dtype=np.intp)))
                    left -= set(bt.index)
            evals.extend((False, specs[i].q, row[i]) for i in members if i in left)
            if len(evals) == 1 and np.array_equal(evals[0][2], np.arange(len(members))):
                evals[0] = (True, evals[0][1], None)  # one batch, in member order
            self.entries.append([a, b, members, evals, None, 0])

    def _q(self, evals: list, size: int, xs: FloatArray, theta: FloatArray) -> FloatArray:
        """The integrands of one window's integrals at ``xs (1, n, K)``: ``(size, K)``."""
        if evals[0][2] is None:
            return np.asarray(evals[0][1](xs, theta), dtype=float)[0]
        out = np.empty((size, theta.size))
        for batch, q, rows in evals:
            v = np.asarray(q(xs, theta), dtype=float)
            out[rows] = v[0] if batch else v
        return out

    def __call__(self, t: float) -> FloatArray | None:
        """``(1, k)`` at a stage or node at ``t``, or None where the general path must run
        (a window reaching into the initial history, or shorter than a step)."""
        sol = self.sol
        N = sol.N
        if N < 2:
            return None
        T = sol.T
        tn = float(T[N - 1])
        gx, gw, g = self.gx, self.gw, self.g
        out = np.empty((1, self.k))
        for entry in self.entries:
            a, b, members, evals, kept, done = entry
            lo, hi = t + a, t + b
            b2 = min(hi, tn)
            if lo < 0 or not b2 > lo:
                return None
            Ts = T[:N]
            j0 = int(Ts.searchsorted(lo, side="right")) - 1
            j1 = int(Ts.searchsorted(b2, side="left"))
            if j1 - j0 < 2:
                return None
            last_whole = b2 == float(T[j1])
            k_end = j1 if last_whole else j1 - 1  # kept intervals j0+1 .. k_end-1
            if kept is None or kept.shape[1] < g * sol.cap:
                grown = np.empty((len(members), g * sol.cap))
                if kept is not None:
                    grown[:, :g * done] = kept[:, :g * done]
                kept = entry[4] = grown
            # the pieces: newly kept intervals, the first, a partial last one, the step
            pieces = [(float(T[k]), float(T[k + 1]), k) for k in range(done, k_end)]
            pieces.append((lo, float(T[j0 + 1]), j0))
            if not last_whole:
                pieces.append((float(T[j1 - 1]), b2, j1 - 1))
            extra = hi > tn + sol.tol
            herm_extra = extra and sol.dense is None and not sol.is_break[N - 1]
            if herm_extra:
                pieces.append((tn, hi, N - 2))  # Solution.extrap's Hermite piece
            elif extra:
                pieces.append((tn, hi, -1))
            nodes: list[float] = []
            weights: list[float] = []
            js: list[int] = []
            hw: list[list[float]] = [[], [], [], []]
            for p, q, j in pieces:
                mid, half = 0.5 * (p + q), 0.5 * (q - p)  # Quadrature.gl
                for x, wx in zip(gx, gw):
                    s = mid + half * x
                    nodes.append(s)
                    weights.append(half * wx)
                    if j >= 0:  # hermite_weights, element by element
                        t0 = float(T[j])
                        dt = float(T[j + 1]) - t0
                        r = (s - t0) / dt
                        r2 = r * r
                        r3 = r2 * r
                        hw[0].append(2 * r3 - 3 * r2 + 1)
                        hw[1].append((r3 - 2 * r2 + r) * dt)
                        hw[2].append(-2 * r3 + 3 * r2)
                        hw[3].append((r3 - r2) * dt)
                        js.append(j)
            m_h = len(js)
            w4 = np.array(hw).reshape(4, m_h, 1, 1)
            xs = hermite_apply(sol.Z, sol.FR, sol.FL, np.array(js, dtype=np.intp), tuple(w4))
            node_arr = np.array(nodes)
            if extra and not herm_extra:
                xs = np.concatenate([xs, sol.extrap(node_arr[m_h:])])
            xs = xs[:, :, :sol.n].transpose(1, 2, 0)
            prod = self._q(evals, len(members), xs, node_arr) * np.array(weights)
            m_k = g * (k_end - done) if k_end > done else 0
            if m_k:
                kept[:, g * done:g * k_end] = prod[:, :m_k]
                entry[5] = done = k_end
            parts = [prod[:, m_k:m_k + g], kept[:, g * (j0 + 1):g * k_end]]
            if not last_whole:
                parts.append(prod[:, m_k + g:m_k + 2 * g])
            if extra:
                parts.append(prod[:, -g:])
            out[0, members] = np.concatenate(parts, axis=1).sum(axis=1)
        return out
