"""One history's integral features at a stage, from products kept per stored interval.

:class:`Quadrature` integrates ``∫_a^b q(x(t+θ)) dθ`` over a window by Gauss–Legendre
quadrature on each of its pieces (:meth:`Quadrature.window`).  The window's whole stored
intervals are the same pieces at every stage that covers them — the same Gauss nodes,
Hermite values, integrand values and weights — so for one history their products
``q·w`` are computed once per interval and kept; a stage computes only its partial first
piece (and a partial last one), the interval stored since the last call and the
extrapolated step, in one Hermite evaluation and one integrand call, and sums each
integral's products in the order :meth:`Quadrature.window` lays them out.

Stages that ask for the same window again reuse what is already known: RK4's two
middle stages sit at the same time and read only stored nodes (the stage's own state
never enters the window), so the second gets the first's integrals; a step's last
stage and its end node share the window's first piece.  Where each integrand has a
float version (``node_q``: :func:`certify.numeric.compile.elementwise_function`), it
is evaluated node by node on Python floats instead of one numpy call on a few nodes.

The same numbers, bit for bit.  Nodes, weights and Hermite basis weights are the same
IEEE operations in Python floats as the numpy expressions of ``Quadrature.gl`` and
``hermite_weights`` (element by element); values and products are the same elementwise
numpy operations (or the float versions' identical IEEE operations); and one history's
integral is one row sum of the same values in the same order (numpy's pairwise sum of a
single row does not depend on its memory layout).
"""

from __future__ import annotations

import numpy as np

from certify.numeric.dde._hermite import hermite_apply
from certify.numeric.dde._problem import FloatArray
from certify.numeric.dde._solution import Solution

__all__ = ["LeanWindows"]


class _Window:
    """One window's integrals: members, integrand calls, kept products, cached pieces."""

    __slots__ = ("a", "b", "done", "evals", "first", "floats", "kept", "last", "members")

    def __init__(self, a: float, b: float, members: list[int], evals: list, floats):
        self.a, self.b, self.members = a, b, members
        self.evals = evals  # [(batch?, q, rows)]: numpy calls, rows None = all members in order
        self.floats = floats  # f(x, θ) → every member's q at one node (floats), or None
        self.kept: FloatArray | None = None  # (members, intervals·g) products
        self.done = 0  # intervals kept
        self.first: tuple | None = None  # (lo, j0, products (members, g)) of the first piece
        self.last: tuple | None = None  # (b2, j, products) of a partial last piece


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
        self.windows: list[_Window] = []
        self._last: tuple | None = None  # (t, N, integrals) of the last call without dense output
        for (a, b), members in windows.items():
            row = {i: r for r, i in enumerate(members)}
            left = set(members)
            evals: list = []
            floats: list = []  # (node_q or None, rows), as evals
            for bt in batches:
                if bt.index and bt.index[0] in row:
                    rows = [row[i] for i in bt.index]
                    evals.append((True, bt.q, np.array(rows, dtype=np.intp)))
                    floats.append((bt.node_q, rows))
                    left -= set(bt.index)
            for i in members:
                if i in left:
                    evals.append((False, specs[i].q, row[i]))
                    floats.append((specs[i].node_q, row[i]))
            if len(evals) == 1 and np.array_equal(evals[0][2], np.arange(len(members))):
                evals[0] = (True, evals[0][1], None)  # one batch, in member order
            self.windows.append(_Window(a, b, members, evals,
                                        self._node_function(floats, len(members))))

    def _q(self, evals: list, size: int, xs: FloatArray, theta: FloatArray) -> FloatArray:
        """The integrands of one window's integrals at ``xs (1, n, K)``: ``(size, K)``."""
        if evals[0][2] is None:
            return np.asarray(evals[0][1](xs, theta), dtype=float)[0]
        out = np.empty((size, theta.size))
        for batch, q, rows in evals:
            v = np.asarray(q(xs, theta), dtype=float)
            out[rows] = v[0] if batch else v
        return out

    @staticmethod
    def _node_function(floats: list, size: int):
        """``f(x, θ) → [q of every member]`` at one node from the float versions, or None
        where one of them has none."""
        if any(nq is None for nq, _ in floats):
            return None
        if len(floats) == 1 and floats[0][1] == list(range(size)):
            return floats[0][0]  # one batch, in member order

        def f(x: list, s: float) -> list:
            out = [0.0] * size
            for nq, at in floats:
                v = nq(x, s)
                if type(at) is int:
                    out[at] = v
                else:
                    for r, vr in zip(at, v):
                        out[r] = vr
            return out

        return f

    @staticmethod
    def _q_floats(f, xl: list, nodes: list[float], weights: list[float]) -> FloatArray | None:
        """The products ``q·w`` ``(members, K)`` of :meth:`_q` from the float versions, or
        None where one raised (numpy's inf or NaN: the numpy call gives them)."""
        try:
            vals = [f(x, s) for x, s in zip(xl, nodes)]
        except (ArithmeticError, ValueError, TypeError):
            return None
        return (np.array(vals, dtype=float) * np.array(weights)[:, None]).T

    def __call__(self, t: float) -> FloatArray | None:
        """``(1, k)`` at a stage or node at ``t``, or None where the general path must run
        (a window reaching into the initial history, or shorter than a step)."""
        sol = self.sol
        N = sol.N
        if N < 2:
            return None
        # the window reads stored nodes and (without a step's dense output) the last
        # interval's extrapolation only: at the same t and N the integrals are the same
        plain = sol.dense is None
        last = self._last
        if plain and last is not None and last[0] == t and last[1] == N:
            return last[2].copy()
        T = sol.T
        tn = float(T[N - 1])
        out = np.empty((1, self.k))
        for win in self.windows:
            sums = self._window(win, t, N, T, tn)
            if sums is None:
                return None
            out[0, win.members] = sums
        self._last = (t, N, out.copy()) if plain else None
        return out

    def _window(self, win: _Window, t: float, N: int, T: FloatArray, tn: float) -> FloatArray | None:
        """One window's integrals at ``t`` ``(members,)``, or None (the general path)."""
        sol = self.sol
        gx, gw, g = self.gx, self.gw, self.g
        lo, hi = t + win.a, t + win.b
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
        size = len(win.members)
        kept, done = win.kept, win.done
        if kept is None or kept.shape[1] < g * sol.cap:
            grown = np.empty((size, g * sol.cap))
            if kept is not None:
                grown[:, :g * done] = kept[:, :g * done]
            kept = win.kept = grown
        # the pieces still to compute: newly kept intervals, the first (unless known), a
        # partial last one (unless known), the step
        pieces = [(float(T[k]), float(T[k + 1]), k) for k in range(done, k_end)]
        m_k = g * len(pieces)
        first = win.first if win.first is not None and win.first[0] == lo and win.first[1] == j0 else None
        if first is None:
            pieces.append((lo, float(T[j0 + 1]), j0))
        part = None
        if not last_whole:
            part = win.last if win.last is not None and win.last[0] == b2 and win.last[1] == j1 - 1 else None
            if part is None:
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
        n = sol.n
        stepped = extra and not herm_extra  # the step's own continuous extension
        prod = None
        if win.floats is not None:
            xl = xs[:, 0, :n].tolist()
            if stepped:
                on_floats = getattr(sol.dense, "floats", None)  # the same operations as extrap's
                xl += ([row[:n] for row in on_floats(nodes[m_h:])] if on_floats is not None
                       else sol.extrap(np.array(nodes[m_h:]))[:, 0, :n].tolist())
            prod = self._q_floats(win.floats, xl, nodes, weights)
        if prod is None and stepped:
            xs = np.concatenate([xs, sol.extrap(np.array(nodes[m_h:]))])
        if prod is None:
            node_arr = np.array(nodes)
            prod = self._q(win.evals, size, xs[:, :, :n].transpose(1, 2, 0), node_arr) \
                * np.array(weights)
        if m_k:
            kept[:, g * done:g * k_end] = prod[:, :m_k]
            win.done = k_end
        at = m_k
        if first is None:
            win.first = first = (lo, j0, prod[:, at:at + g])
            at += g
        parts = [first[2], kept[:, g * (j0 + 1):g * k_end]]
        if not last_whole:
            if part is None:
                win.last = part = (b2, j1 - 1, prod[:, at:at + g])
                at += g
            parts.append(part[2])
        if extra:
            parts.append(prod[:, at:at + g])
        return np.concatenate(parts, axis=1).sum(axis=1)
