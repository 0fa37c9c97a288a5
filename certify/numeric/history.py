"""Batches of piecewise-continuous histories, samplers, and feature evaluation.

A :class:`History` batch represents ``B`` functions ``φ ∈ PC([-Δ, 0], Rⁿ)``: linear
on each piece ``[e_k, e_{k+1}]`` of a common edge grid, with jumps allowed at every
edge (``left``/``right`` are the one-sided end values of each piece), plus optional
*point values* at feature instants that override the pieces there.  Point values at
distinct instants are independent of each other and of the integrals (a PC
function can be changed on a null set — DESIGN.md §1), so this family reaches every
combination of feature values the conditions can see.

Features are evaluated exactly as defined in :mod:`certify.model.features`: point
values by reading (or interpolating) the pieces, integrals by Gauss–Legendre
quadrature on each piece (exact for polynomial integrands of degree < 2·nodes).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy as sp

from certify.errors import UsageError
from certify.model.features import THETA, DelayFeature, DoubleIntegralFeature, IntegralFeature, StateFeature
from certify.model.system import Model
from certify.numeric.compile import integrand_function

__all__ = [
    "FAMILIES",
    "History",
    "concat_histories",
    "default_edges",
    "evaluate_features",
    "integral_spec",
    "on_edges",
    "region_box",
    "sample_histories",
    "scaled_about",
]

FAMILIES = ("constant", "piecewise-constant", "piecewise-linear", "smooth", "spikes")


@dataclass(frozen=True, eq=False)
class History:
    """A batch of PC histories on ``[edges[0], 0] = [-Δ, 0]`` (see module docstring).

    ``left``/``right`` have shape ``(B, n, P)`` for ``P = len(edges) - 1`` pieces and
    the model's ``n`` states in model order; ``points`` maps an instant ``θ ≤ 0`` to
    ``(B, n)`` point values overriding the pieces at that instant.
    """

    edges: np.ndarray
    left: np.ndarray
    right: np.ndarray
    points: Mapping[float, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        e = np.asarray(self.edges, dtype=float)
        if e.ndim != 1 or e.size < 2 or np.any(np.diff(e) <= 0) or e[-1] != 0.0:
            raise UsageError("edges must be strictly increasing and end at 0")
        left = np.asarray(self.left, dtype=float)
        right = np.asarray(self.right, dtype=float)
        if left.ndim != 3 or left.shape != right.shape or left.shape[2] != e.size - 1:
            raise UsageError(
                f"left/right must have shape (B, n, {e.size - 1}); got {left.shape}, {right.shape}"
            )
        pts = {float(k): np.asarray(v, dtype=float) for k, v in dict(self.points).items()}
        for k, v in pts.items():
            if not (e[0] <= k <= 0) or v.shape != left.shape[:2]:
                raise UsageError(f"point values at θ={k} must have shape {left.shape[:2]}")
        object.__setattr__(self, "edges", e)
        object.__setattr__(self, "left", left)
        object.__setattr__(self, "right", right)
        object.__setattr__(self, "points", pts)

    @property
    def batch(self) -> int:
        return self.left.shape[0]

    @property
    def n(self) -> int:
        return self.left.shape[1]

    def __getitem__(self, idx) -> History:
        """Sub-batch (keeps the batch axis)."""
        idx = np.atleast_1d(np.arange(self.batch)[idx])
        return History(self.edges, self.left[idx], self.right[idx],
                       {k: v[idx] for k, v in self.points.items()})

    def value_at(self, theta: float) -> np.ndarray:
        """``φ(θ)`` for every history, ``(B, n)``: point value if set, else right-continuous."""
        theta = float(theta)
        for k, v in self.points.items():
            if abs(k - theta) <= 1e-12 * max(1.0, abs(theta)):
                return v
        return _piece_value(self.edges, self.left, self.right, theta)

    def sup_norm(self, center: np.ndarray | None = None) -> np.ndarray:
        """``‖φ − center‖ = sup_θ |φ(θ) − center|`` (Euclidean in Rⁿ), ``(B,)``."""
        c = np.zeros(self.n) if center is None else np.asarray(center, dtype=float)
        ends = [self.left - c[None, :, None], self.right - c[None, :, None]]
        # Linear pieces: the sup of a convex norm on a segment is at an end.
        norms = [np.sqrt((x**2).sum(axis=1)).max(axis=1) for x in ends]
        out = np.maximum(*norms)
        for v in self.points.values():
            out = np.maximum(out, np.sqrt(((v - c) ** 2).sum(axis=1)))
        return out

    def grid(self, per_piece: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """``(theta, values (B, n, K))`` for plotting and reports (jumps as repeated θ)."""
        thetas, vals = [], []
        for k in range(self.edges.size - 1):
            t = np.linspace(self.edges[k], self.edges[k + 1], per_piece)
            w = (t - self.edges[k]) / (self.edges[k + 1] - self.edges[k])
            thetas.append(t)
            vals.append(self.left[:, :, k:k + 1] * (1 - w) + self.right[:, :, k:k + 1] * w)
        return np.concatenate(thetas), np.concatenate(vals, axis=2)


def _piece_value(e: np.ndarray, left: np.ndarray, right: np.ndarray, theta: float) -> np.ndarray:
    """The right-continuous value of the linear pieces at ``θ`` (point values aside), ``(B, n)``."""
    if theta >= 0.0:
        return right[:, :, -1]
    k = int(np.clip(np.searchsorted(e, theta, side="right") - 1, 0, e.size - 2))
    w = (theta - e[k]) / (e[k + 1] - e[k])
    return left[:, :, k] * (1 - w) + right[:, :, k] * w


def on_edges(hist: History, edges: np.ndarray) -> History:
    """The same histories on a finer grid ``edges`` (a superset of ``hist.edges``): each new
    piece is the part of an old linear piece it lies in, so nothing changes but the grid."""
    e = np.asarray(edges, dtype=float)
    if e.size == hist.edges.size and np.array_equal(e, hist.edges):
        return hist
    a, b = e[:-1], e[1:]
    j = np.clip(np.searchsorted(hist.edges, a, side="right") - 1, 0, hist.edges.size - 2)
    e0, e1 = hist.edges[j], hist.edges[j + 1]
    wa, wb = (a - e0) / (e1 - e0), (b - e0) / (e1 - e0)
    L, R = hist.left[:, :, j], hist.right[:, :, j]
    return History(e, L * (1 - wa) + R * wa, L * (1 - wb) + R * wb, dict(hist.points))


def concat_histories(parts: list[History]) -> History:
    """Concatenate batches, on the union of their edge grids (point values filled from the pieces)."""
    edges = parts[0].edges
    if any(p.edges.size != edges.size or not np.array_equal(p.edges, edges) for p in parts[1:]):
        edges = np.unique(np.concatenate([p.edges for p in parts]))
        parts = [on_edges(p, edges) for p in parts]
    keys = sorted(set().union(*(p.points for p in parts)))
    return History(
        parts[0].edges,
        np.concatenate([p.left for p in parts]),
        np.concatenate([p.right for p in parts]),
        {t: np.concatenate([p.value_at(t) for p in parts]) for t in keys},
    )


def scaled_about(hist: History, centre: np.ndarray, lam: float) -> History:
    """``centre + λ(φ − centre)`` for every history of the batch (pieces and point values)."""
    c = np.asarray(centre, dtype=float)
    L = c[None, :, None] + lam * (hist.left - c[None, :, None])
    R = c[None, :, None] + lam * (hist.right - c[None, :, None])
    pts = {k: c[None, :] + lam * (v - c[None, :]) for k, v in hist.points.items()}
    return History(hist.edges, L, R, pts)


def default_edges(model: Model, pieces: int = 16) -> np.ndarray:
    """A uniform grid of ``pieces`` pieces on ``[-Δ, 0]`` refined by every feature instant."""
    delta = float(model.delta)
    inst = [float(t) for t in model.features.instants()]
    e = np.union1d(np.linspace(-delta, 0.0, pieces + 1), np.asarray(inst, dtype=float))
    # Merge near-duplicates so no piece is degenerate.
    keep = [e[0]]
    for x in e[1:]:
        if x - keep[-1] > 1e-9 * max(1.0, delta):
            keep.append(x)
        else:
            keep[-1] = x if x in inst or x == 0.0 else keep[-1]
    keep[-1] = 0.0
    return np.asarray(keep)


def region_box(model: Model) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of the model's sampling region (every state, model order)."""
    lo = np.array([float(r[0]) for sub in model.subsystems for r in sub.region])
    hi = np.array([float(r[1]) for sub in model.subsystems for r in sub.region])
    return lo, hi


def _draw(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, shape) -> np.ndarray:
    u = rng.random((*shape[:1], lo.size, *shape[1:]))
    span = (hi - lo).reshape((1, -1) + (1,) * (len(shape) - 1))
    return lo.reshape(span.shape) + span * u


def sample_histories(
    model: Model,
    n: int,
    rng: np.random.Generator,
    *,
    family: str | Sequence[str] = "mixed",
    box: tuple[np.ndarray, np.ndarray] | None = None,
    edges: np.ndarray | None = None,
) -> History:
    """Draw ``n`` histories with values in ``box`` (default: the model's region).

    ``family`` is one of :data:`FAMILIES` or ``"mixed"`` (an equal share of each).
    ``spikes`` are piecewise-linear histories whose point values at the feature
    instants are drawn independently — the thin sets that random continuous
    histories never reach.
    """
    if n < 0:
        raise UsageError(f"n={n!r} must be non-negative")
    fams = list(FAMILIES) if family == "mixed" else [family] if isinstance(family, str) else list(family)
    for f in fams:
        if f not in FAMILIES:
            raise UsageError(f"family={f!r} must be one of {', '.join(FAMILIES)} or 'mixed'")
    lo, hi = region_box(model) if box is None else (np.asarray(box[0], float), np.asarray(box[1], float))
    e = default_edges(model) if edges is None else np.asarray(edges, dtype=float)
    P = e.size - 1
    counts = [n // len(fams) + (1 if i < n % len(fams) else 0) for i in range(len(fams))]
    lefts, rights, pts = [], [], {}
    inst = [float(t) for t in model.features.instants()]
    point_blocks: dict[float, list[np.ndarray]] = {t: [] for t in inst}
    any_points = False
    for fam, c in zip(fams, counts):
        if c == 0:
            continue
        if fam == "constant":
            v = _draw(rng, lo, hi, (c, 1))
            L = R = np.repeat(v, P, axis=2)
        elif fam == "piecewise-constant":
            L = R = _draw(rng, lo, hi, (c, P))
        elif fam in ("piecewise-linear", "spikes"):
            v = _draw(rng, lo, hi, (c, P + 1))
            L, R = v[:, :, :-1], v[:, :, 1:]
        else:  # smooth: a few random Fourier modes, squashed into the box
            t = (e - e[0]) / (e[-1] - e[0])
            modes = 3
            amp = rng.normal(size=(c, lo.size, modes)) / np.arange(1, modes + 1)
            phase = rng.random((c, lo.size, modes)) * 2 * np.pi
            off = rng.normal(size=(c, lo.size, 1))
            s = off + np.einsum("bnm,bnmk->bnk", amp,
                                np.sin(np.pi * np.arange(1, modes + 1)[None, None, :, None]
                                       * t[None, None, None, :] + phase[..., None]))
            u = 0.5 * (1 + np.tanh(s))
            v = lo[None, :, None] + (hi - lo)[None, :, None] * u
            L, R = v[:, :, :-1], v[:, :, 1:]
        lefts.append(L)
        rights.append(R)
        for t0 in inst:
            if fam == "spikes":
                point_blocks[t0].append(_draw(rng, lo, hi, (c,))[:, :])
                any_points = True
            else:
                point_blocks[t0].append(None)  # type: ignore[arg-type]
    if not lefts:
        z = np.zeros((0, lo.size, P))
        return History(e, z, z)
    left = np.concatenate(lefts)
    right = np.concatenate(rights)
    if any_points:
        for t0, blocks in point_blocks.items():
            filled = [_piece_value(e, L, R, t0) if blk is None else blk
                      for blk, L, R in zip(blocks, lefts, rights)]
            pts[t0] = np.concatenate(filled)
    return History(e, left, right, pts)


@functools.lru_cache(maxsize=64)
def _gauss(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss–Legendre nodes and weights on [-1, 1] (cached: callers do not modify them)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    x.flags.writeable = False
    w.flags.writeable = False
    return x, w


def evaluate_features(
    model: Model,
    hist: History,
    symbols: Sequence[sp.Symbol],
    *,
    nodes: int = 6,
    subdivide: int = 1,
) -> np.ndarray:
    """Values of feature ``symbols`` on every history: ``(len(symbols), B)``.

    Integrals use ``nodes``-point Gauss–Legendre on each piece (each split into
    ``subdivide`` parts); re-evaluating a counterexample with larger values is the
    "finer quadrature" check of DESIGN.md §2.
    """
    if hist.n != len(model.states):
        raise UsageError(f"history has {hist.n} states; the model has {len(model.states)}")
    index = {s: k for k, s in enumerate(model.states)}
    out = np.empty((len(symbols), hist.batch))
    # compiled integrands, cached on the model: streaming checks call this once per chunk,
    # and lambdify costs milliseconds per integrand
    cache: dict = model.__dict__.setdefault("_integrand_cache", {})
    x, w = _gauss(nodes)
    for r, sym in enumerate(symbols):
        feat = model.features.feature(sym)
        if isinstance(feat, StateFeature):
            out[r] = hist.value_at(0.0)[:, index[feat.state]]
        elif isinstance(feat, DelayFeature):
            out[r] = hist.value_at(-float(feat.tau))[:, index[feat.state]]
        elif isinstance(feat, IntegralFeature | DoubleIntegralFeature):
            # keyed by the feature symbol, which names its integrand uniquely (an srepr key
            # cost more than the quadrature on small batches)
            key = (type(feat), sym)
            if key not in cache:
                q, a, b = integral_spec(feat)
                fn = integrand_function(model, q)
                cache[key] = (fn, _exact_nodes(model, q), _PolyIntegrand.of(model, q, fn.states), a, b)
            fn, exact, poly, a, b = cache[key]
            # A polynomial integrand of degree d on linear pieces is integrated exactly
            # by ⌊d/2⌋+1 Gauss nodes; more nodes cost time and change only rounding.
            g = nodes if exact is None else min(nodes, exact)
            xg, wg = (x, w) if g == nodes else _gauss(g)
            used = [index[name] for name in fn.states]
            if poly is not None:
                out[r] = poly.integrate(hist, a, b, xg, wg, subdivide, used)
            else:
                out[r] = _quadrature(fn, hist, a, b, xg, wg, subdivide, used)
        else:  # pragma: no cover
            raise TypeError(feat)
    return out


def integral_spec(feat: IntegralFeature | DoubleIntegralFeature) -> tuple[sp.Expr, float, float]:
    """``(q, a, b)`` with the feature equal to ``∫_a^b q(φ(θ), θ) dθ``.

    A double integral ``∫_{-τ}^0 ∫_s^0 q dθ ds`` is ``∫_{-τ}^0 (θ + τ) q(φ(θ)) dθ`` (Fubini).
    """
    if isinstance(feat, IntegralFeature):
        return feat.integrand, float(feat.a), float(feat.b)
    return (THETA + feat.tau) * feat.integrand, -float(feat.tau), 0.0


#: Largest state degree, and most distinct end-value products, for the moment quadrature.
POLY_DEGREE = 4
POLY_PRODUCTS = 64


@dataclass(frozen=True, eq=False)
class _PolyIntegrand:
    """An integrand homogeneous in the states, ``q = Σ_k c_k(θ) Π_j x_j^{e_kj}``, integrated by moments.

    On a linear piece ``x_j(θ) = (1 − s) L_j + s R_j`` (``s`` the piece's own coordinate), so
    ``∫ c_k(θ) Π x_j^{e_kj} dθ`` is a polynomial in the end values ``L, R`` whose
    coefficients are moments ``∫ c_k(θ) (1 − s)^{d−m} s^m dθ``.  The moments are taken by
    the *same* Gauss–Legendre rule (nodes, pieces, subdivisions) as :func:`_quadrature`, so
    the two give the same number up to rounding — the same rule, evaluated as a few products
    of end values per piece instead of interpolating every state at every node.  On the
    ring's ``e^{λθ} x²`` that is three products of ``(B, pieces)`` arrays instead of 96
    node evaluations per history (≈ 6× faster; benchmarks/README.md).
    """

    terms: tuple[tuple[tuple[int, ...], Any], ...]  # (state positions with multiplicity, c(θ))
    _plans: dict = field(default_factory=dict, repr=False)

    @staticmethod
    def of(model: Model, q: sp.Expr, states: Sequence[str]) -> _PolyIntegrand | None:
        """The decomposition of ``q`` over ``states`` (``fn.states`` order), or None if ``q`` is not
        a *homogeneous* polynomial of degree ≤ :data:`POLY_DEGREE` in them with coefficients in
        ``θ`` alone.

        Homogeneous only: expanding ``(x − c)²`` into ``x² − 2cx + c²`` sums terms of size
        ``c²`` to a result of size ``(x − c)²``, so next to ``x = c`` the moments kept about
        half the digits the node rule keeps (the robots' ``∫ (p − q)²`` at ``‖φ − x*‖ = 1e-8``:
        relative error ~10, and a DSCP curve that rose again in its last shell).  A form of
        one degree has no such cancellation beyond the node rule's own.
        """
        q = sp.sympify(q).xreplace(model.values)
        syms = [model.features.states[s] for s in states]
        if not syms or not q.is_polynomial(*syms):
            return None
        poly = sp.Poly(q, *syms)
        if len({sum(monom) for monom in poly.monoms()}) != 1:
            return None  # mixed degrees: cancellation (above); the node rule evaluates q as written
        terms = []
        for monom, coeff in poly.terms():
            if not coeff.free_symbols <= {THETA} or sum(monom) > POLY_DEGREE:
                return None
            f = sp.lambdify([THETA], coeff, modules="numpy")
            factors = tuple(j for j, e in enumerate(monom) for _ in range(e))
            terms.append((factors, f))
        keys = {k for fac, _ in terms for k in _expansion(fac)}
        return _PolyIntegrand(tuple(terms)) if len(keys) <= POLY_PRODUCTS else None

    def _plan(self, edges: np.ndarray, a: float, b: float, x: np.ndarray, w: np.ndarray,
              subdivide: int) -> tuple[np.ndarray, list[tuple[tuple[int, ...], tuple[int, ...], np.ndarray]]]:
        """``(live pieces, [(L factors, R factors, weight per live piece)])`` for one rule (cached)."""
        key = (edges.tobytes(), a, b, x.size, subdivide)
        plan = self._plans.get(key)
        if plan is not None:
            return plan
        lo = np.maximum(edges[:-1], a)
        hi = np.minimum(edges[1:], b)
        live = np.nonzero(hi > lo)[0]
        ek, ek1 = edges[live][:, None], edges[live + 1][:, None]
        acc: dict[tuple[tuple[int, ...], tuple[int, ...]], np.ndarray] = {}
        with np.errstate(all="ignore"):
            for part in range(subdivide):  # the pieces, parts and nodes of _quadrature
                plo = lo[live] + (hi[live] - lo[live]) * part / subdivide
                phi = lo[live] + (hi[live] - lo[live]) * (part + 1) / subdivide
                half = 0.5 * (phi - plo)
                theta = 0.5 * (phi + plo)[:, None] + half[:, None] * x[None, :]  # (P', G)
                s = (theta - ek) / (ek1 - ek)
                hw = half[:, None] * w[None, :]
                for factors, c in self.terms:
                    cw = hw * np.broadcast_to(np.asarray(c(theta), dtype=float), theta.shape)
                    d = len(factors)
                    mom = [(cw * (1 - s) ** (d - m) * s**m).sum(axis=1) for m in range(d + 1)]
                    for k, count in _expansion(factors).items():
                        acc[k] = acc.get(k, 0.0) + count * mom[len(k[1])]
        plan = (live, [(lk, rk, np.asarray(v, dtype=float)) for (lk, rk), v in acc.items()])
        self._plans[key] = plan
        return plan

    def integrate(self, hist: History, a: float, b: float, x: np.ndarray, w: np.ndarray,
                  subdivide: int, used: Sequence[int]) -> np.ndarray:
        """The Gauss–Legendre ``∫_a^b q dθ`` of :func:`_quadrature` for every history, by moments."""
        live, prods = self._plan(hist.edges, a, b, x, w, subdivide)
        B = hist.batch
        total = np.zeros(B)
        if not live.size or not B:
            return total
        # a contiguous run of pieces as a slice: fancy indexing the (B, n, P) arrays cost
        # more than the whole quadrature
        sl = slice(int(live[0]), int(live[-1]) + 1) if live[-1] - live[0] + 1 == live.size else live
        for i in range(0, B, MOMENT_CHUNK):
            rows = slice(i, i + MOMENT_CHUNK)
            L = [np.ascontiguousarray(hist.left[rows, j, sl]) for j in used]  # (b, P') per state
            R = [np.ascontiguousarray(hist.right[rows, j, sl]) for j in used]
            t = total[rows]
            with np.errstate(all="ignore"):
                for lk, rk, wv in prods:
                    ends = [L[j] for j in lk] + [R[j] for j in rk]
                    if not ends:
                        t += wv.sum()
                        continue
                    p = ends[0] if len(ends) == 1 else ends[0] * ends[1]
                    for e in ends[2:]:
                        p *= e
                    t += p @ wv
        return total


#: Histories per moment-quadrature chunk: ``(chunk, pieces)`` end-value slices per state.
MOMENT_CHUNK = 16384


@functools.lru_cache(maxsize=256)
def _expansion(factors: tuple[int, ...]) -> dict[tuple[tuple[int, ...], tuple[int, ...]], int]:
    """``Π_t ((1 − s) L_{f_t} + s R_{f_t})`` as ``{(L factors, R factors): multiplicity}``.

    The power of ``s`` of a product is its number of right-end factors; equal products from
    different subsets (repeated factors) are merged with their multiplicity."""
    out: dict[tuple[tuple[int, ...], tuple[int, ...]], int] = {}
    d = len(factors)
    for mask in range(1 << d):
        lk = tuple(sorted(factors[t] for t in range(d) if not mask >> t & 1))
        rk = tuple(sorted(factors[t] for t in range(d) if mask >> t & 1))
        out[(lk, rk)] = out.get((lk, rk), 0) + 1
    return out


def _exact_nodes(model: Model, q: sp.Expr) -> int | None:
    """Gauss nodes that integrate ``q`` exactly on linear pieces, or None if not polynomial."""
    q = sp.sympify(q).xreplace(model.values)
    gens = [*model.state_symbols, THETA]
    if not q.is_polynomial(*gens):
        return None
    deg = sp.Poly(q, *gens).total_degree()
    return deg // 2 + 1


#: Histories per quadrature chunk: keeps the (chunk, n, pieces, nodes) temporaries in cache.
CHUNK = 4096


def _quadrature(fn, hist: History, a: float, b: float, x, w, subdivide: int,
                used: Sequence[int]) -> np.ndarray:
    """Gauss–Legendre ``∫_a^b q(φ(θ), θ) dθ`` on the linear pieces of every history.

    Only the states ``used`` (model-order indices, in ``fn.states`` order) that the
    integrand reads are interpolated at the nodes: on a network a subsystem's integrand
    reads a few of many states.
    """
    if hist.batch == 0:  # (reshape(0, -1) below is ambiguous)
        return np.zeros(0)
    if hist.batch > CHUNK:
        return np.concatenate([
            _quadrature(fn, History(hist.edges, hist.left[i:i + CHUNK], hist.right[i:i + CHUNK]),
                        a, b, x, w, subdivide, used)
            for i in range(0, hist.batch, CHUNK)
        ])
    e = hist.edges
    lo = np.maximum(e[:-1], a)
    hi = np.minimum(e[1:], b)
    live = np.nonzero(hi > lo)[0]
    total = np.zeros(hist.batch)
    cols = list(used)
    sl = slice(int(live[0]), int(live[-1]) + 1) if live.size and live[-1] - live[0] + 1 == live.size else live
    for part in range(subdivide):
        plo = lo[live] + (hi[live] - lo[live]) * part / subdivide
        phi = lo[live] + (hi[live] - lo[live]) * (part + 1) / subdivide
        half = 0.5 * (phi - plo)
        theta = 0.5 * (phi + plo)[:, None] + half[:, None] * x[None, :]  # (P', G)
        ek, ek1 = e[live][:, None], e[live + 1][:, None]
        frac = (theta - ek) / (ek1 - ek)  # (P', G)
        L = hist.left[:, cols][:, :, sl][..., None]
        R = hist.right[:, cols][:, :, sl][..., None]
        vals = L + (R - L) * frac[None, None]  # (B, n_used, P', G)
        q = fn({name: vals[:, j] for j, name in enumerate(fn.states)}, theta[None])
        q = np.broadcast_to(q, (hist.batch, *theta.shape))
        # Σ_p Σ_g half_p w_g q_bpg as one matrix-vector product
        total += q.reshape(hist.batch, -1) @ (half[:, None] * w[None, :]).ravel()
    return total
