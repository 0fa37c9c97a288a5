"""The fast paths of :mod:`certify.conditions.local` give the floats of the plain code they replaced.

Local checking at p = 10⁴ spends its time in a few array kernels (the search's proposals,
the DSCP shell rescaling, sup-norm deviations); each was rewritten to avoid temporaries
or numpy's slow short-row reductions.  The reference implementations below are the code
as it was before, and every comparison is exact (``array_equal``): the same seed must
give the same document, bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from certify.conditions.local.arrays import smallest as _smallest
from certify.conditions.local.arrays import trusted_history as _trusted
from certify.conditions.local.dscp import to_shell as _shell
from certify.conditions.rules import deviation_norm as _deviation
from certify.conditions.rules import row_max as _rowmax
from certify.numeric.history import History
from certify.search.batched import LAMBDA, SIGMA_STOP
from certify.search.batched import evolve as _es


def _ref_es(objective, L_, R, P, lo, hi, streams, iters, lam=LAMBDA, repair=None, centre=None):
    """:func:`certify.search.batched.evolve` before its buffers (one temporary per operation)."""
    B = L_.shape[0]
    rows0 = np.arange(B)
    L_, R, P = repair(L_, R, P, rows0) if repair is not None else (L_.copy(), R.copy(), P.copy())
    val = objective(L_, R, P, rows0)
    span = hi - lo
    sigma = np.full(B, 0.1)

    def noise(tail):
        return np.concatenate([rg.standard_normal((nb * lam, *tail), dtype=np.float32)
                               for rg, nb in streams]).reshape(B, lam, *tail)

    n = L_.shape[1]
    for _ in range(iters):
        nL, nR, nP = noise(L_.shape[1:]), noise(R.shape[1:]), noise(P.shape[1:])
        if centre is not None:
            pick = np.concatenate([rg.integers(0, n, nb) for rg, nb in streams])
            fac = np.concatenate([rg.random(nb) for rg, nb in streams])
        act = np.nonzero(sigma > SIGMA_STOP)[0]
        if not act.size:
            break
        rep = np.repeat(act, lam)
        sg = (sigma[act][:, None] * span[act])[:, None]
        lo_a, hi_a = lo[act][:, None], hi[act][:, None]
        Lp = np.clip(L_[act][:, None] + sg[..., None] * nL[act], lo_a[..., None], hi_a[..., None])
        Rp = np.clip(R[act][:, None] + sg[..., None] * nR[act], lo_a[..., None], hi_a[..., None])
        Pp = np.clip(P[act][:, None] + sg[:, :, None, :] * nP[act], lo_a[:, :, None, :], hi_a[:, :, None, :])
        if centre is not None:
            a_ = np.arange(act.size)
            j_, f_, c_ = pick[act], fac[act], centre[act, pick[act]]
            for X, src in ((Lp, L_), (Rp, R)):
                X[:, 0] = src[act]
                X[a_, 0, j_] = c_[:, None] + f_[:, None] * (src[act, j_] - c_[:, None])
            Pp[:, 0] = P[act]
            Pp[a_, 0, :, j_] = c_[:, None] + f_[:, None] * (P[act, :, j_] - c_[:, None])
        Lp, Rp, Pp = (x.reshape(act.size * lam, *x.shape[2:]) for x in (Lp, Rp, Pp))
        if repair is not None:
            Lp, Rp, Pp = repair(Lp, Rp, Pp, rep)
        pv = objective(Lp, Rp, Pp, rep).reshape(act.size, lam)
        best = pv.argmin(axis=1)
        bv = pv[np.arange(act.size), best]
        better = bv < val[act]
        idx = np.arange(act.size) * lam + best
        win = act[better]
        L_[win], R[win], P[win] = Lp[idx[better]], Rp[idx[better]], Pp[idx[better]]
        val[win] = bv[better]
        sigma[act] = np.clip(np.where(better, sigma[act] * 1.5, sigma[act] * 0.8), 1e-9, 0.5)
    return L_, R, P, val


def _ref_shell(L_, R, P, c, lo, hi, target=None):
    cc, cp = c[:, :, None], c[:, None, :]
    dL, dR, dP = L_ - cc, R - cc, P - cp
    n2 = np.maximum(np.einsum("bnp,bnp->bp", dL, dL).max(axis=1),
                    np.einsum("bnp,bnp->bp", dR, dR).max(axis=1))
    n2 = np.maximum(n2, np.einsum("btn,btn->bt", dP, dP).max(axis=1))
    nrm = np.sqrt(n2)
    if target is None:
        target = np.clip(nrm, lo, hi)
    t = np.where(nrm > 0, target / np.where(nrm > 0, nrm, 1.0), 0.0)
    return dL * t[:, None, None] + cc, dR * t[:, None, None] + cc, dP * t[:, None, None] + cp


def _ref_deviation(hist, idx, centre):
    idx = list(idx)
    c = centre[:, :, None]
    ends = [hist.left[:, idx, :] - c, hist.right[:, idx, :] - c]
    out = np.maximum(*(np.sqrt((e**2).sum(axis=1)).max(axis=1) for e in ends))
    for v in hist.points.values():
        out = np.maximum(out, np.sqrt(((v[:, idx] - centre) ** 2).sum(axis=1)))
    return out


def _batch(rng, B, n=3, P=5, T=2, scale=1.0):
    return (rng.normal(size=(B, n, P)) * scale, rng.normal(size=(B, n, P)) * scale,
            rng.normal(size=(B, T, n)) * scale)


def _objective(c):
    """A rough objective with ties, +inf and rows that converge (so some rows stop searching)."""
    def f(L_, R, P, rows):
        v = np.round(((L_ - c[rows][:, :, None]) ** 2).sum(axis=(1, 2)) + (P ** 2).sum(axis=(1, 2)), 1)
        v[rows % 7 == 3] = np.inf
        return v
    return f


def _flat(c):
    """Every proposal fails: every row stops after ~41 steps and the search ends early."""
    return lambda L_, R, P, rows: np.zeros(rows.size)


@pytest.mark.parametrize(("with_repair", "objective"),
                         [(False, _objective), (True, _objective), (True, _flat)])
def test_search_explores_exactly_as_before(with_repair, objective):
    rng = np.random.default_rng(11)
    sizes = (5, 0, 9, 3)  # instance blocks, one empty
    B = sum(sizes)
    L0, R0, P0 = _batch(rng, B)
    c = rng.normal(size=(B, 3)) * 0.1
    lo, hi = c - 2.0, c + 2.0
    d = np.full(B, 0.5)

    def repair_new(L_, R, P, rows):
        return _shell(L_, R, P, c[rows], d[rows] / 10, d[rows], inplace=True)

    def repair_old(L_, R, P, rows):
        return _ref_shell(L_, R, P, c[rows], d[rows] / 10, d[rows])

    def streams():
        return [(np.random.default_rng([3, k]), nb) for k, nb in enumerate(sizes)]

    # 60 steps: the rows whose objective is +inf stop searching after ~41 (a partial batch)
    new = _es(objective(c), L0, R0, P0, lo, hi, streams(), 60, centre=c,
              repair=repair_new if with_repair else None)
    old = _ref_es(objective(c), L0, R0, P0, lo, hi, streams(), 60, centre=c,
                  repair=repair_old if with_repair else None)
    for a, b in zip(new, old):
        assert np.array_equal(a, b)
    assert np.array_equal(_es(objective(c), L0, R0, P0, lo, hi, streams(), 0)[0], L0)  # no steps


def test_shell_in_place_and_row_maxima_are_the_plain_floats():
    rng = np.random.default_rng(5)
    for scale in (1e-9, 1.0, 1e6):
        L_, R, P = _batch(rng, 257, P=16, scale=scale)
        L_[3] = 0.0  # a zero deviation (no rescaling)
        c = np.zeros((257, 3))
        c[5:] = rng.normal(size=(252, 3)) * scale
        lo, hi = np.full(257, 0.1 * scale), np.full(257, scale)
        ref = _ref_shell(L_, R, P, c, lo, hi)
        fresh = (L_.copy(), R.copy(), P.copy())
        for got in (_shell(L_, R, P, c, lo, hi), _shell(*fresh, c, lo, hi, inplace=True)):
            for a, b in zip(got, ref):
                assert np.array_equal(a, b)
    for K in (1, 2, 3, 7, 16, 17):
        a = rng.normal(size=(100, K))
        a[rng.random(a.shape) < 0.05] = np.inf
        a[rng.random(a.shape) < 0.02] = np.nan
        assert np.array_equal(_rowmax(a), a.max(axis=1), equal_nan=True)


def test_deviation_and_trusted_histories_are_the_plain_ones():
    rng = np.random.default_rng(7)
    edges = np.linspace(-0.5, 0.0, 6)
    L_, R, P = _batch(rng, 40)
    L_[:3] *= 1e-170  # squares underflow: a deviation of 0 (as before) — the domain test reads it
    pts = {0.0: P[:, 0], -0.5: P[:, 1]}
    h = History(edges, L_, R, pts)
    t = _trusted(h.edges, h.left, h.right, h.points)
    assert vars(t).keys() == vars(h).keys()
    assert all(np.array_equal(getattr(t, k), getattr(h, k)) for k in ("edges", "left", "right"))
    assert t.points.keys() == h.points.keys() and all(t.points[k] is h.points[k] for k in h.points)
    centre = rng.normal(size=(40, 2))
    for idx in ([1], [0, 2]):
        got, ref = _deviation(h, idx, centre[:, : len(idx)]), _ref_deviation(h, idx, centre[:, : len(idx)])
        assert np.array_equal(got, ref)
        # one centre for every row: the full checker's lyapunov._deviation_norm as it was
        c1 = centre[0, : len(idx)]
        ends = [h.left[:, idx, :] - c1[None, :, None], h.right[:, idx, :] - c1[None, :, None]]
        old = np.maximum(*(np.sqrt((e**2).sum(axis=1)).max(axis=1) for e in ends))
        for v in h.points.values():
            old = np.maximum(old, np.sqrt(((v[:, idx] - c1[None, :]) ** 2).sum(axis=1)))
        assert np.array_equal(_deviation(h, idx, c1), old)


def test_smallest_per_cell_is_lexsorts_order():
    """:func:`_smallest` picks what ``np.lexsort((key, value, cell))`` put first in each cell."""
    rng = np.random.default_rng(0)
    specials = np.array([-np.inf, np.inf, 0.0, -0.0, 1.0, 2.0, 2.0, 3.0])
    for trial in range(200):
        B = int(rng.integers(0, 200))
        cell = rng.integers(0, 15, B)
        value = rng.choice(specials, B) if trial % 2 else np.round(rng.normal(size=B), 1)
        key = rng.integers(0, 6, B)  # repeated keys: ties go to the earlier row
        r0 = np.nonzero(value < np.inf)[0]
        order = r0[np.lexsort((key[r0], value[r0], cell[r0]))]
        cs = cell[order]
        first = np.r_[0, np.nonzero(cs[1:] != cs[:-1])[0] + 1] if order.size else order
        ends = np.r_[first[1:], order.size]
        for k, (c, rows) in enumerate(_smallest(cell, value, key, 3)):
            pos = first + k
            pos = pos[pos < ends]
            assert np.array_equal(c, cs[pos]) and np.array_equal(rows, order[pos])
