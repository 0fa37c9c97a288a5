"""History batches as arrays: evaluation, projection onto {b_i = 0}, and exact reduction of units."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import sympy as sp

from certify.conditions.local.structure import Structure
from certify.conditions.rules import (
    deviation_norm,
)
from certify.numeric.compile import Evaluator
from certify.numeric.history import History, evaluate_features

#: a sampling unit: this many instances × this many samples, one generator each
UNIT_INSTANCES = 64
UNIT_SAMPLES = 1024
#: candidates kept per instance (search starts and counterexample candidates)
KEEP = 2
NOKEY = np.iinfo(np.int64).max



# --------------------------------------------------------------------------- evaluation
def trusted_history(edges: np.ndarray, left: np.ndarray, right: np.ndarray,
                    points: Mapping[float, np.ndarray] | None = None) -> History:
    """A :class:`History` of arrays this module built from validated ones, not validated again.

    ``History.__post_init__`` checks the edges and every shape and converts to float arrays
    (no copies for float64 input); the batches built here (slices, boxes, search proposals
    of validated histories) already satisfy it, and the checks ran on every search step.
    ``tests/test_local_speed_equivalence.py`` checks that this gives what the validating
    constructor gives."""
    h = object.__new__(History)
    object.__setattr__(h, "edges", edges)
    object.__setattr__(h, "left", left)
    object.__setattr__(h, "right", right)
    object.__setattr__(h, "points", {} if points is None else dict(points))
    return h


def with_points(h: History, instants: Sequence[float]) -> History:
    """Explicit point values at every feature instant (so search can move them independently)."""
    pts = dict(h.points)
    for t in instants:
        if not any(abs(k - t) <= 1e-12 for k in pts):
            pts[t] = h.value_at(t).copy()
    return trusted_history(h.edges, h.left, h.right, pts)


def _box(span: np.ndarray, lo: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``lo + span·u`` in one fresh array (the product's; the sum in place — same floats)."""
    out = span * u
    out += lo
    return out


def boxed(h: History, lo: np.ndarray, hi: np.ndarray) -> History:
    """A unit-box batch mapped row by row into the boxes ``[lo, hi]`` (``(B, n)`` each)."""
    span = hi - lo
    s3, l3 = span[:, :, None], lo[:, :, None]
    return trusted_history(h.edges, _box(s3, l3, h.left), _box(s3, l3, h.right),
                           {t: _box(span, lo, v) for t, v in h.points.items()})


def nonzero_rows(st: Structure, hist: History, inst: np.ndarray) -> np.ndarray:
    """Domain of (5): ``φ_i ≠ x_i*`` in the own output coordinates (on the whole history)."""
    return deviation_norm(hist, st.own_output, st.x_star[inst]) > 0


def columns(st: Structure, hist: History, inst: np.ndarray, nodes: int, ev: Evaluator
            ) -> tuple[dict, list[sp.Symbol]]:
    """The evaluator's inputs on rows of instances ``inst``: features, and per-index parameters."""
    pset = set(st.params)
    fsyms = [s for s in ev.features if s not in pset]
    F = evaluate_features(st.nbhd, hist, fsyms, nodes=nodes) if fsyms else np.zeros((0, hist.batch))
    cols = {s: F[k] for k, s in enumerate(fsyms)}
    for q, sym in enumerate(st.params):
        cols[sym] = st.param_values[inst, q]
    return cols, fsyms


def outputs(st: Structure, hist: History, inst: np.ndarray, nodes: int
            ) -> tuple[dict[str, np.ndarray], dict]:
    """``(evaluator outputs, input columns)`` on rows of instances ``inst``."""
    cols, _ = columns(st, hist, inst, nodes, st.evaluator)
    return st.evaluator({s: cols[s] for s in st.evaluator.features}), cols


def evaluate_margin(
    st: Structure, hist: History, inst: np.ndarray, nodes: int, project: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray, History]:
    """Decrease: ``(margin, scale, converged, moved history)`` for rows of ``inst``."""
    cols, _ = columns(st, hist, inst, nodes, st.evaluator)
    ok = np.ones(hist.batch, dtype=bool)
    if project and st.jac is not None:
        ok, cols, hist = _project(st, hist, cols, inst, nodes)
    out = st.evaluator({s: cols[s] for s in st.evaluator.features})
    return out["m"], out["scale"], ok, hist


def _project(st: Structure, hist: History, cols: dict, inst: np.ndarray, nodes: int,
             max_iter: int = 300, tol: float = 1e-13, step_tol: float = 1e-12):
    """Gauss–Newton on the own current state onto ``{b_i = 0}`` (a point value at θ = 0).

    The stopping rule of :func:`certify.search.project.project`, which the full checker
    uses (that one compiles the constraint with one instance's parameter values): converged
    means ``‖c‖ ≤ tol·(1 + ‖c(start)‖)`` *and* a last step ``≤ step_tol·(1 + ‖x‖)`` (degenerate
    zeros such as ``c = x⁴`` converge only linearly), a row whose residual does not halve in
    ten steps is stuck.  Each row moves on its own, so results do not depend on the batch.
    """
    assert st.jac is not None
    states = list(st.nbhd.states)
    own = [states.index(s) for s in st.own_states]
    own_syms = [st.nbhd.features.states[s] for s in st.own_states]
    for s in own_syms:
        cols.setdefault(s, hist.value_at(0.0)[:, states.index(s.name)].copy())
    missing = [s for s in st.jac.features if s not in cols]
    if missing:
        Fm = evaluate_features(st.nbhd, hist, missing, nodes=nodes)
        for k, s in enumerate(missing):
            cols[s] = Fm[k]
    B, K = hist.batch, len(own_syms)
    x = np.stack([np.asarray(cols[s], dtype=float).copy() for s in own_syms], axis=1)  # (B, K)
    base = {s: np.asarray(cols[s], dtype=float) for s in st.jac.features}

    def cj(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sub = {s: v[rows] for s, v in base.items()}
        for k, s in enumerate(own_syms):
            if s in sub:
                sub[s] = x[rows, k]
        o = st.jac(sub)
        c = np.asarray(o["c"], dtype=float).reshape(rows.size, -1)
        return c, np.asarray(o["J"], dtype=float).reshape(rows.size, c.shape[1], K)

    act = np.arange(B)
    c, J = cj(act)
    c, J = c.copy(), J.copy()
    with np.errstate(over="ignore", invalid="ignore"):
        c0 = np.sqrt((c**2).sum(axis=1))
    thresh = tol * (1.0 + np.where(np.isfinite(c0), c0, 0.0))
    last = np.full(B, np.inf)
    checkpoint = np.full(B, np.inf)
    stuck = np.zeros(B, dtype=bool)
    for it in range(1, max_iter + 1):
        with np.errstate(over="ignore", invalid="ignore"):
            res = np.sqrt((c[act] ** 2).sum(axis=1))
            xn = np.sqrt((x[act] ** 2).sum(axis=1))
            if it % 10 == 1:
                stuck[act] |= (~(res <= 0.5 * checkpoint[act]) & np.isfinite(checkpoint[act])
                               & (res > thresh[act]))
                checkpoint[act] = res
        done = (res <= thresh[act]) & (last[act] <= step_tol * (1.0 + xn))
        act = act[~done & ~stuck[act]]
        if not act.size:
            break
        fin = np.isfinite(c[act]).all(axis=1) & np.isfinite(J[act]).all(axis=(1, 2))
        stuck[act[~fin]] = True
        idx = act[fin]
        if not idx.size:
            continue
        with np.errstate(all="ignore"):
            if c.shape[1] == 1:  # pinv of a row g is gᵀ/|g|² (as project(); the SVD was most of it)
                g = J[idx, 0, :]
                nn = (g * g).sum(axis=1)
                step = np.where((nn > 0)[:, None], g * (c[idx, 0] / np.where(nn > 0, nn, 1.0))[:, None], 0.0)
            else:
                step = np.einsum("bkr,br->bk", np.linalg.pinv(J[idx], rcond=1e-13), c[idx])
        step[~np.isfinite(step)] = 0.0
        x[idx] -= step
        last[idx] = np.sqrt((step**2).sum(axis=1))
        c[idx], J[idx] = cj(idx)
    with np.errstate(over="ignore", invalid="ignore"):
        res = np.sqrt((c**2).sum(axis=1))
        xn = np.sqrt((x**2).sum(axis=1))
    ok = (res <= thresh) & (last <= step_tol * (1.0 + xn)) & np.all(np.isfinite(x), axis=1)
    for k, s in enumerate(own_syms):
        cols[s] = x[:, k]
    pts = dict(hist.points)
    p0 = hist.value_at(0.0).copy()
    p0[:, own] = x
    pts[0.0] = p0
    return ok, cols, trusted_history(hist.edges, hist.left, hist.right, pts)


# --------------------------------------------------------------------------- reduction
def hist_data(h: History, instants: Sequence[float], rows: np.ndarray | None = None
              ) -> dict[str, np.ndarray]:
    """A history batch as arrays: ``left``/``right`` ``(B, n, P)``, ``points`` ``(B, T, n)``."""
    pts = np.stack([h.value_at(t) for t in instants], axis=1)
    if rows is None:
        return {"left": h.left, "right": h.right, "points": pts}
    return {"left": h.left[rows], "right": h.right[rows], "points": pts[rows]}


def hist_of(d: Mapping[str, np.ndarray], edges: np.ndarray, instants: Sequence[float]) -> History:
    P = d["points"]
    return trusted_history(edges, d["left"], d["right"], {t: P[:, q] for q, t in enumerate(instants)})


def smallest(cell: np.ndarray, value: np.ndarray, key: np.ndarray, K: int
             ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per cell its ``K`` rows of smallest ``(value, key, row)`` among ``value < inf``.

    Returns ``(cells, rows)`` per rank ``0 … K−1``: the order of
    ``np.lexsort((key, value, cell))`` (ties in value by key, then by row), by segment
    minima over the rows sorted by cell — a stable integer sort and a few passes per rank
    instead of sorting the floats (``−inf`` is a value; ``-0.0`` ties ``0.0`` as in a
    comparison sort)."""
    r0 = np.nonzero(value < np.inf)[0]
    if not r0.size:
        return [(r0, r0)] * K
    o = r0[np.argsort(cell[r0], kind="stable")]  # by cell, rows in order within a cell
    cs = cell[o]
    first = np.r_[0, np.nonzero(cs[1:] != cs[:-1])[0] + 1]
    seg = np.repeat(np.arange(first.size), np.diff(np.r_[first, o.size]))
    v, kk, at = value[o], key[o], np.arange(o.size)
    out = []
    for _ in range(K):
        m = np.minimum.reduceat(v, first)
        cand = v == m[seg]
        cand &= kk == np.minimum.reduceat(np.where(cand, kk, NOKEY), first)[seg]
        pos = np.minimum.reduceat(np.where(cand, at, o.size), first)[m < np.inf]
        out.append((cs[pos], o[pos]))
        v[pos] = np.inf  # (v is this function's copy)
    return out


@dataclass
class Best:
    """The ``K`` smallest ``(value, key)`` per (instance, group) with their data; order-independent.

    ``value`` ``(N, G, K)`` (``+inf`` = empty slot; ``−inf`` is a value), ``key`` the sample
    index (ties: the smaller wins), ``data[name]`` ``(N, G, K, …)``.
    """

    value: np.ndarray
    key: np.ndarray
    data: dict[str, np.ndarray]

    @classmethod
    def rows(cls, N: int, G: int, K: int, inst: np.ndarray, grp: np.ndarray | int, value: np.ndarray,
             key: np.ndarray, data: Mapping[str, np.ndarray], src: np.ndarray | None = None,
             flat: Mapping[str, np.ndarray] | None = None) -> Best:
        """From rows: instance (relative to the block), group, value, key and data.

        ``data[name][src[row]]`` is the row's data (``src`` default: the identity), so one
        history batch can serve several groups without being copied for each;
        ``flat[name][row]`` is data given per row."""
        flat = flat or {}
        grp = np.broadcast_to(np.asarray(grp), inst.shape)
        value = np.where(np.isnan(value), np.inf, value)
        out_v = np.full((N * G, K), np.inf)
        out_k = np.full((N * G, K), NOKEY, dtype=np.int64)
        out_d = {n: np.zeros((N * G, K, *a.shape[1:])) for n, a in [*data.items(), *flat.items()]}
        cell = inst * G + grp
        for k, (c, rows) in enumerate(smallest(cell, value, key, K)):
            if rows.size:
                out_v[c, k] = value[rows]
                out_k[c, k] = key[rows]
                for n, a in data.items():
                    out_d[n][c, k] = a[rows if src is None else src[rows]]
                for n, a in flat.items():
                    out_d[n][c, k] = a[rows]
        return cls(out_v.reshape(N, G, K), out_k.reshape(N, G, K),
                   {n: a.reshape(N, G, K, *a.shape[2:]) for n, a in out_d.items()})

    def merge(self, other: Best) -> Best:
        K = self.value.shape[2]
        v = np.concatenate([self.value, other.value], axis=2)
        k = np.concatenate([self.key, other.key], axis=2)
        order = np.lexsort((k, v), axis=-1)[..., :K]

        def take(a, b):
            both = np.concatenate([a, b], axis=2)
            return np.take_along_axis(both, order.reshape(*order.shape, *([1] * (both.ndim - 3))), axis=2)

        return Best(np.take_along_axis(v, order, axis=2), np.take_along_axis(k, order, axis=2),
                    {n: take(a, other.data[n]) for n, a in self.data.items()})


@dataclass
class Partial:
    """The exact reduction of some units of one instance block: counts and best candidates."""

    counts: dict[str, np.ndarray]
    best: dict[str, Best]

    def merge(self, other: Partial) -> Partial:
        return Partial({n: a + other.counts[n] for n, a in self.counts.items()},
                       {n: b.merge(other.best[n]) for n, b in self.best.items()})


def count_rows(N: int, inst: np.ndarray, mask: np.ndarray, grp: np.ndarray | None = None, G: int = 1
           ) -> np.ndarray:
    """Per instance (and group) counts of ``mask``."""
    if grp is None:
        return np.bincount(inst, weights=mask, minlength=N).astype(np.int64)
    return np.bincount(inst * G + grp, weights=mask, minlength=N * G).astype(np.int64).reshape(N, G)

