"""A batched (1+λ) evolution strategy on history arrays, one box per row.

The local checker's search (:mod:`certify.conditions.local`): thousands of instances'
starts move at once, each block of rows drawing from its own generator.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import numpy as np

#: the local checker's search: KEEP starts × LAMBDA offspring per instance for at most SEARCH_STEPS
#: steps (``settings.search_iterations`` if fewer; DSCP: a quarter per shell, as the full
#: checker's).  The full checker runs 16 L-BFGS-B starts per condition, far beyond a
#: per-instance budget at 10⁴ instances; a start stops once its step size falls below
#: SIGMA_STOP (converged)
SEARCH_STEPS = 40
LAMBDA = 4
SIGMA_STOP = 1e-5


# --------------------------------------------------------------------------- search
def evolve(objective, L, R, P, lo, hi, streams, iters: int, lam: int = LAMBDA, repair=None, centre=None):
    """Batched (1+λ) evolution strategy on history arrays, one box per row; lower is better.

    ``L``/``R`` ``(B, n, P)``, ``P`` ``(B, T, n)`` point values, ``lo``/``hi`` ``(B, n)``;
    ``objective(L, R, P, rows)`` gives a value per row (``rows`` index the starts);
    ``repair(L, R, P, rows)`` maps proposals back into the domain (it may work in place:
    the arrays it is given are this function's own).  Step sizes follow the
    1/5 rule as :func:`certify.search.evolution.local_search`; a row whose step size has
    shrunk below ``SIGMA_STOP`` (about 45 failures in a row) has converged and is no longer
    evaluated.  ``streams`` are ``(generator, rows)`` for consecutive row ranges (instance
    blocks): each range draws its perturbations from its own generator, for every row
    whether it is still searching or not, so several blocks searched in one batch give
    exactly what each would give alone.

    Every step draws into the same buffers and builds its proposals in the same buffers
    (no temporaries of the proposals' size besides the repair's and the objective's).
    """
    B = L.shape[0]
    rows0 = np.arange(B)
    L, R, P = L.copy(), R.copy(), P.copy()
    if repair is not None:
        L, R, P = repair(L, R, P, rows0)
    val = objective(L, R, P, rows0)
    span = hi - lo
    sigma = np.full(B, 0.1)
    # single precision: drawing the normals was a fifth of a search; a step's direction
    # needs no more digits (the histories themselves stay float64).  Each stream fills its
    # rows of one buffer per array, in the order L, R, P (one generator call per stream and
    # array, as np.concatenate of per-stream draws had it: the same numbers), then the
    # centre step's state and factor
    tails = (L.shape[1:], R.shape[1:], P.shape[1:])
    pbuf = [np.empty((B, lam, *t)) for t in tails]
    n = L.shape[1]
    # two sets of noise buffers: step k+1's numbers are drawn into one while step k reads
    # the other
    nbufs = [[np.empty((B * lam, *t), dtype=np.float32) for t in tails] for _ in range(2)]

    def draw(k):
        out = []
        for buf, tail in zip(nbufs[k % 2], tails):
            pos = 0
            for rg, nb in streams:
                rg.standard_normal(out=buf[pos:pos + nb * lam], dtype=np.float32)
                pos += nb * lam
            out.append(buf.reshape(B, lam, *tail))
        if centre is not None:
            # the first offspring of each row instead shrinks one state's whole history towards
            # the equilibrium by a random factor: V_j → 0 is a direction margins care about and
            # Gaussian steps in n·(2P + T) coordinates find only slowly
            out.append(np.concatenate([rg.integers(0, n, nb) for rg, nb in streams]))
            out.append(np.concatenate([rg.random(nb) for rg, nb in streams]))
        return out

    with _prefetch(draw, iters) as draws:
        return _es_steps(objective, L, R, P, lo, hi, val, span, sigma, draws, iters, lam, repair, centre,
                         pbuf)


@contextmanager
def _prefetch(fn, count: int):
    """``fn(0), fn(1), …, fn(count − 1)`` as an iterator, each computed while the caller uses the last.

    The search's random numbers (a fifth of it) are drawn in a helper thread while the
    caller evaluates the previous step (numpy's generators release the GIL while filling).
    Each generator is used by that thread alone and in the original order, so the numbers
    are the same; the thread may run one call further than the caller consumes (a search
    that converged early) — the generators are the search's own and are then discarded.
    """
    if count <= 0:
        yield iter(())
        return
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="certify-local-draw") as ex:
        pending = [ex.submit(fn, 0)]

        def gen():
            for k in range(count):
                res = pending.pop().result()
                if k + 1 < count:
                    pending.append(ex.submit(fn, k + 1))
                yield res

        yield gen()


def _es_steps(objective, L, R, P, lo, hi, val, span, sigma, draws, iters, lam, repair, centre, pbuf):
    """The steps of :func:`evolve` (``draws`` yields each step's random numbers)."""
    B = L.shape[0]
    for drawn in draws:
        if centre is not None:
            nL, nR, nP, pick, fac = drawn
        else:
            nL, nR, nP = drawn
        act = np.nonzero(sigma > SIGMA_STOP)[0]
        if not act.size:
            break
        A = act.size
        full = A == B  # every row still searching: slices instead of gathered copies
        rep = np.repeat(act, lam)
        sg = (sigma[act][:, None] * span[act])[:, None]  # (A, 1, n)
        lo_a, hi_a = lo[act][:, None], hi[act][:, None]
        # x + σ·span·N, clipped to the box: the product in the proposal buffer, then in place
        # (the same floats as the expression's temporaries).  With a centre, offspring 0 is
        # the centre step instead (written below, over the whole offspring): not computed
        g0 = 0 if centre is None else 1
        props = []
        for X, N_, buf, s_, l_, h_ in ((L, nL, pbuf[0], sg[..., None], lo_a[..., None], hi_a[..., None]),
                                       (R, nR, pbuf[1], sg[..., None], lo_a[..., None], hi_a[..., None]),
                                       (P, nP, pbuf[2], sg[:, :, None, :], lo_a[:, :, None, :],
                                        hi_a[:, :, None, :])):
            whole = buf[:A]
            out = whole[:, g0:]
            np.multiply(s_, N_[:, g0:] if full else N_[act, g0:], out=out)
            out += (X if full else X[act])[:, None]
            np.clip(out, l_, h_, out=out)
            props.append(whole)
        Lp, Rp, Pp = props
        if centre is not None:
            a_ = np.arange(A)
            j_, f_, c_ = pick[act], fac[act], centre[act, pick[act]]
            for X, src in ((Lp, L), (Rp, R)):
                X[:, 0] = src[act]
                X[a_, 0, j_] = c_[:, None] + f_[:, None] * (src[act, j_] - c_[:, None])
            Pp[:, 0] = P[act]
            Pp[a_, 0, :, j_] = c_[:, None] + f_[:, None] * (P[act, :, j_] - c_[:, None])
        Lp, Rp, Pp = (x.reshape(A * lam, *x.shape[2:]) for x in (Lp, Rp, Pp))
        if repair is not None:
            Lp, Rp, Pp = repair(Lp, Rp, Pp, rep)
        pv = objective(Lp, Rp, Pp, rep).reshape(A, lam)
        best = pv.argmin(axis=1)
        bv = pv[np.arange(A), best]
        better = bv < val[act]
        idx = np.arange(A) * lam + best
        win = act[better]
        L[win], R[win], P[win] = Lp[idx[better]], Rp[idx[better]], Pp[idx[better]]
        val[win] = bv[better]
        sigma[act] = np.clip(np.where(better, sigma[act] * 1.5, sigma[act] * 0.8), 1e-9, 0.5)
    return L, R, P, val
