"""Node quantities computed after a fixed-step run instead of at every node.

When nothing read during the run needs the integral features (the right-hand side, the
controller and the stop rule do not read them: only the monitors do, e.g. the ``V_i2``
terms of a certificate) and the monitors are deferred
(:attr:`~certify.numeric.dde.DDEProblem.deferred_monitor`), the values recorded at node
``i`` depend on the stored nodes ``0..i`` and on the step that produced node ``i`` alone.
They are computed here once the run is over, for every node at once: the integral
features with the same quadrature, the same Hermite and Runge–Kutta dense formulas and the
same row sums as :meth:`Quadrature.integrals` at node ``i`` (element by element the same
operations, so the same numbers, bit for bit), then the monitors node by node with the
arguments they would have had.
"""

from __future__ import annotations

import numpy as np

from certify.numeric.dde._hermite import hermite
from certify.numeric.dde._problem import FloatArray
from certify.numeric.dde._quadrature import Quadrature

__all__ = ["node_integrals"]

#: values of one batched integrand call (nodes × batch × states × quadrature nodes)
_CHUNK = 1 << 18


def _windows(quad: Quadrature, a: float, b: float, ks: FloatArray):
    """Per node the quadrature values of window ``[t+a, t+b]`` as :meth:`Quadrature.window`
    computes them at that node: ``(parts [(k, B, n)], θ, w)`` or None per node.

    Node ``i`` sees nodes ``0..i−1`` stored and step ``i−1``'s RK4 continuous extension
    (``ks[i−1]`` = its stages 2–4, stage 1 is ``FR[i−1]``) beyond them; the pieces are
    concatenated in :meth:`Quadrature.window`'s order: history, stored intervals, the step.
    """
    sol = quad.sol
    T, n, tol = sol.T, sol.n, sol.tol
    gx, gw = quad.gx, quad.gw
    g = gx.size
    hist: list[FloatArray] = []  # history values of the nodes that reach back before 0
    st_lo: list[FloatArray] = []  # stored pieces of every node: ends, interval, block slot
    st_hi: list[FloatArray] = []
    st_j: list[FloatArray] = []
    ex: list[tuple[int, float, float]] = []  # extrapolated pieces: (node, lo, hi)
    plan: list[list] = []  # per node: [(kind, slot or array, nodes, weights)]
    for i in range(sol.N):
        t = float(T[i])
        lo, hi = t + a, t + b
        parts: list = []
        if lo < 0:
            nodes, w = quad.history_quad_nodes(lo, min(hi, 0.0), False)
            if nodes.size:
                hist.append(sol.history(nodes).transpose(2, 0, 1))  # (a view, as in window)
                parts.append(("v", len(hist) - 1, nodes, w))
        if i == 0:
            hi = min(hi, 0.0)
            N, tn = 1, 0.0
        else:
            N, tn = i, float(T[i - 1])
        a2, b2 = max(lo, 0.0), min(hi, tn)
        if b2 > a2 and N >= 2:
            Ts = T[:N]
            j0 = int(np.searchsorted(Ts, a2, side="right")) - 1
            j1 = int(np.searchsorted(Ts, b2, side="left"))
            edges = np.concatenate([[a2], Ts[j0 + 1 : j1], [b2]])
            elo, ehi = edges[:-1], edges[1:]
            keep = ehi - elo > 0
            idx = np.nonzero(keep)[0]
            st_lo.append(elo[keep])
            st_hi.append(ehi[keep])
            st_j.append(np.minimum(j0 + idx, N - 2))
            parts.append(("s", len(st_lo) - 1, None, None))
        a3 = max(lo, tn)
        if i > 0 and hi > a3 + tol:
            ex.append((i, a3, hi))
            parts.append(("e", len(ex) - 1, None, None))
        plan.append(parts)
    # every stored piece of every node: Gauss nodes as Quadrature.gl, one Hermite call
    st_pos: list[int] = []
    if st_lo:
        lo_all, hi_all = np.concatenate(st_lo), np.concatenate(st_hi)
        mid, half = 0.5 * (lo_all + hi_all), 0.5 * (hi_all - lo_all)
        s_nodes = mid[:, None] + half[:, None] * gx[None, :]
        s_w = half[:, None] * gw[None, :]
        j = np.repeat(np.concatenate(st_j), g)
        s_vals = hermite(T, sol.Z, sol.FR, sol.FL, j, s_nodes.ravel())[:, :, :n]
        start = 0
        for x in st_lo:
            st_pos.append(start)
            start += x.size
    # the last interval of every node: its step's RK4 dense output (rk4_dense), batched
    if ex:
        ei = np.array([e[0] for e in ex], dtype=np.intp)
        elo = np.array([e[1] for e in ex])
        ehi = np.array([e[2] for e in ex])
        mid, half = 0.5 * (elo + ehi), 0.5 * (ehi - elo)
        e_nodes = mid[:, None] + half[:, None] * gx[None, :]  # (E, g)
        e_w = half[:, None] * gw[None, :]
        t0 = T[ei - 1]
        h = np.array([float(T[k]) - float(T[k - 1]) for k in ei])  # as the stepper's floats
        th = ((e_nodes - t0[:, None]) / h[:, None])[:, :, None, None]
        b1 = th - 1.5 * th**2 + (2 / 3) * th**3
        b23 = th**2 - (2 / 3) * th**3
        b4 = -0.5 * th**2 + (2 / 3) * th**3
        k1, k2, k3, k4 = sol.FR[ei - 1], ks[ei - 1, 0], ks[ei - 1, 1], ks[ei - 1, 2]
        val = sol.Z[ei - 1][:, None] + h[:, None, None, None] * (
            b1 * k1[:, None] + b23 * (k2 + k3)[:, None] + b4 * k4[:, None])
        e_vals = val[:, :, :, :n]  # (E, g, B, n)
    windows: list = []
    for i, parts in enumerate(plan):
        if not parts:
            windows.append(None)
            continue
        xs, nodes, weights = [], [], []
        for kind, slot, nd, w in parts:
            if kind == "v":
                xs.append(hist[slot])
                nodes.append(nd)
                weights.append(w)
            elif kind == "s":
                p0 = st_pos[slot]
                c = st_lo[slot].size
                xs.append(s_vals[g * p0:g * (p0 + c)])
                nodes.append(s_nodes[p0:p0 + c].ravel())
                weights.append(s_w[p0:p0 + c].ravel())
            else:
                xs.append(e_vals[slot])
                nodes.append(e_nodes[slot])
                weights.append(e_w[slot])
        windows.append((xs, np.concatenate(nodes) - T[i], np.concatenate(weights)))
    return windows


def node_integrals(quad: Quadrature, ks: FloatArray) -> FloatArray:
    """Every integral feature at every stored node, ``(N, B, k)``: what
    :meth:`Quadrature.integrals` returned at node ``i`` of a fixed-step RK4 run.

    ``ks`` ``(N, 3, B, nz)``: stages 2–4 of the step ending at each node ``i + 1``.  Each
    node's window is handed to the quadrature's own integrand calls and row sums
    (:meth:`Quadrature.quad`, :meth:`Quadrature.group_sums`) in the layout
    :meth:`Quadrature.window` gives it — numpy's row sums follow the memory layout, so
    the layout is part of "the same operations".  For one history and θ-free single
    integrands the nodes whose windows have the same size are one integrand call and one
    row sum over ``(nodes, K)``: each row is then a contiguous sum of K values, as the
    ``(1, K)`` row of the node is.
    """
    sol = quad.sol
    N, B = sol.N, sol.B
    out = np.zeros((N, B, quad.k))
    wins: dict[tuple[float, float], tuple] = {}

    def windows_of(a: float, b: float):
        if (a, b) not in wins:
            wins[(a, b)] = _windows(quad, a, b, ks)
        return wins[(a, b)]

    def node_window(win) -> tuple[FloatArray, FloatArray, FloatArray]:
        parts, theta, w = win
        # concatenated and transposed as Quadrature.window does: numpy lays the result out
        # after its parts, and the row sums follow that layout
        return np.concatenate(parts, axis=0).transpose(1, 2, 0), theta, w

    for g, idx in quad._groups:
        windows = windows_of(g.a, g.b)
        for i, win in enumerate(windows):
            if win is not None:
                quad.group_sums(g, idx, node_window(win), out[i])
    for k in quad._singles:
        spec = quad.specs[k]
        windows = windows_of(spec.a, spec.b)
        if B != 1 or not spec.theta_free:
            for i, win in enumerate(windows):
                if win is not None:
                    out[i, :, k] = quad.quad(spec, 0.0, None, window=node_window(win))  # type: ignore[arg-type]
            continue
        by_size: dict[int, list[int]] = {}
        for i, win in enumerate(windows):
            if win is not None:
                by_size.setdefault(win[1].size, []).append(i)
        n = sol.n
        for K, nodes_i in by_size.items():
            per = max(1, _CHUNK // (n * K))
            for c0 in range(0, len(nodes_i), per):
                sel = nodes_i[c0:c0 + per]
                xs = np.stack([np.concatenate(windows[i][0], axis=0) for i in sel])
                xs = xs.reshape(len(sel), K, n).transpose(0, 2, 1)  # (G, n, K)
                w = np.stack([windows[i][2] for i in sel])
                qv = np.asarray(spec.q(xs, windows[sel[0]][1]), dtype=float)
                out[sel, 0, k] = (qv * w).sum(axis=1)
    return out
