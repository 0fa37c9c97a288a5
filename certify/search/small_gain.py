"""Complete search of the nonlinear small-gain condition, Def. 4(iii) / Def. 6(iii).

Reading (as :mod:`certify.conditions.small_gain` reads item (iii)): with
``A_i = ρ_i − γ_ii`` (DESIGN.md correction 2 folds a diagonal gain into the decay) and
``Γ_i(r) = Σ_{j≠i} γ_ij(r_j)``, item (iii) fails at ``s ≥ 0, s ≠ 0`` iff
``Γ_i(A⁻¹(s)) ≥ s_i`` for every ``i`` — then ``ζᵀΓ(A⁻¹(s)) ≥ ζᵀs`` for every ``ζ > 0``.
So the quantity deciding it is the ratio

    R(s) = min_{i: s_i > 0} Γ_i(A⁻¹(s)) / s_i,     violated iff R(s) ≥ 1.

*Parametrisation without an inverse.*  Put ``r = A⁻¹(s)``, i.e. ``s_i = A_i(r_i)``; then
``R = min_i Γ_i(r) / A_i(r_i)`` needs no inversion, and both sides are enclosed directly
with arb intervals (:func:`certify.prove._arb_eval.compile_interval`).  Directions of
``r`` are the ``p`` facets ``{r : r_k = ‖r‖∞}`` of the positive orthant's max-norm
sphere (the simplex of directions, in the chart where each facet is a box
``u ∈ [0, 1]^{p−1}``) and magnitudes the natural log ``t = ln ‖r‖∞``: a point of facet ``k``
is ``r_k = e^t``, ``r_j = u_j e^t``.

*Range.*  ``[r_lo, r_hi]`` is chosen with ``A_j(r_lo) ≤ s_lo`` and ``A_j(r_hi) ≥ s_hi`` for
every ``j``, both checked in arb.  For any ``s`` with ``‖s‖∞ = s_k ∈ [s_lo, s_hi]`` the
intermediate value theorem (``A_j`` continuous, ``A_j(0) = 0``) gives a preimage with
``r_k ∈ [r_lo, r_hi]`` and every ``r_j ∈ [0, r_hi]``, so ``‖r‖∞ ∈ [r_lo, r_hi]``: the boxes
cover every such ``s``.  With ``A_i`` increasing (class K, which Def. 4(iii) needs for
``A⁻¹`` to exist) that preimage is ``A⁻¹(s)``.  Outside ``‖s‖∞ ∈ [s_lo, s_hi]`` nothing is
claimed.

*Branch and bound.*  A box is *decided* when some ``i`` has
``sup Γ_i(R) < inf A_i(R_i)`` on it (then ``R < 1`` on the whole box, rigorously).  An
undecided box has its midpoint evaluated, as point intervals: if every ``i`` has
``inf Γ_i / sup A_i ≥ 1 + tol`` the violation is certain; it is re-evaluated independently
(``s = A(r)`` rounded to floats, ``A⁻¹(s)`` solved again by bisection in 50-digit mpmath)
before it is reported.  Otherwise the box is bisected, largest enclosure of ``R`` first.
Every box decided → *passed* on the stated range (rigorous there, not a proof of item
(iii), whose tails are unbounded); budget exhausted → *inconclusive* with the fraction of
the parameter volume decided.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import mpmath
import sympy as sp
from flint import arb

from certify.errors import UsageError
from certify.model.system import S
from certify.prove._arb_eval import Compiled, Interval, compile_interval

__all__ = ["GainSearchResult", "search_small_gain"]

_ZERO = arb(0)


@dataclass(frozen=True)
class GainSearchResult:
    """Outcome of :func:`search_small_gain` — never *proved* (the tails are not searched).

    ``worst_ratio``/``worst_s``: the largest ``R(s)`` at the evaluated midpoints and its
    ``s``; ``bound``: a rigorous upper bound of ``R`` over the whole range when *passed*
    (the largest enclosure among the decided boxes); ``covered``: the fraction of the
    (direction, log-magnitude) volume decided; ``boxes``: boxes evaluated.
    """

    status: Literal["passed", "falsified", "inconclusive"]
    message: str
    worst_ratio: float
    worst_s: tuple[float, ...]
    boxes: int
    covered: float
    s_range: tuple[float, float]
    bound: float | None = None


@dataclass
class _Box:
    k: int  # facet: r_k = ‖r‖∞ = e^t
    t: tuple[float, float]
    u: tuple[tuple[float, float], ...]  # r_j / r_k for j ≠ k, in index order

    def volume(self) -> float:
        v = self.t[1] - self.t[0]
        for a, b in self.u:
            v *= b - a
        return v


class _Gain:
    """One gain ``f(s)`` as an interval function of float endpoints, tight where ``f`` is
    shown increasing.

    Class-K gains are increasing, and then ``f([lo, hi]) = [f(lo), f(hi)]`` — two point
    evaluations (cached: neighbouring boxes share their endpoints), without the
    overestimation of the natural interval extension (which for ``s²/(1+s)`` divides by the
    low end and multiplies by the high one).  Monotonicity is not assumed: ``f' ≥ 0`` is
    proved in arb on ``[x0, x1]`` by bisection (:meth:`prove_increasing`), and outside that
    interval (or if the proof fails) the natural extension is used, so the enclosure is
    rigorous either way.
    """

    def __init__(self, expr: sp.Expr):
        self.expr = expr
        self.f = compile_interval(expr, [S])
        self.mono: tuple[float, float] | None = None
        self._cache: dict[float, Interval | None] = {}
        try:
            fl = sp.lambdify([S], expr, "math")
        except (TypeError, ValueError, NameError):  # pragma: no cover - a head math lacks
            fl = None
        self.float = fl

    def prove_increasing(self, x0: float, x1: float) -> None:
        # f' ≥ 0 shows f increasing only where f is continuous: atan2 jumps across its cut
        # with a derivative that shows no trace of it, and a pole (1/0, tan) is caught by
        # requiring a finite enclosure of f itself on every piece (_increasing_on)
        if self.expr.has(sp.atan2):
            return
        try:
            # factored: the raw quotient rule (u'v − uv')/v² cancels in interval arithmetic
            df = compile_interval(sp.factor(sp.together(sp.diff(self.expr, S))), [S])
        except UsageError:  # a head the interval evaluator lacks: natural extension only
            return
        if _increasing_on(df, x0, x1, self.f):
            self.mono = (x0, x1)

    def point(self, x: float) -> Interval | None:
        hit = self._cache.get(x, False)
        if hit is False:
            b = arb(x)
            hit = self._cache[x] = self.f([(b, b)])
        return hit  # type: ignore[return-value]

    def __call__(self, lo: float, hi: float) -> Interval | None:
        mono = self.mono
        if mono is None or hi > mono[1]:
            return self.f([(arb(lo), arb(hi))])
        x0 = mono[0]
        if lo >= x0:
            a, b = self.point(lo), self.point(hi)
            return None if a is None or b is None else (a[0], b[1])
        low = self.f([(arb(lo), arb(min(hi, x0)))])
        if hi <= x0 or low is None:
            return low
        b = self.point(hi)
        return None if b is None else (min(low[0], b[0]), max(low[1], b[1]))


def _increasing_on(df: Compiled, x0: float, x1: float, f: Compiled, budget: int = 4000) -> bool:
    """``f' ≥ 0`` on ``[x0, x1]`` (0 < x0 < x1), proved by arb enclosures of ``f'`` on a
    geometric bisection of the interval (at most ``budget`` pieces), each piece also with a
    finite enclosure of ``f`` (so ``f`` has no pole there and the mean-value argument holds)."""
    stack = [(x0, x1)]
    n = 0
    while stack:
        a, b = stack.pop()
        n += 1
        if n > budget:
            return False
        v = df([(arb(a), arb(b))])
        if v is not None and v[0] >= 0 and f([(arb(a), arb(b))]) is not None:
            continue
        m = math.sqrt(a * b) if b > 4 * a else 0.5 * (a + b)
        if not a < m < b:
            return False
        stack += [(a, m), (m, b)]
    return True


class _Gains:
    """The compiled ``A_i`` and ``γ_ij`` (``j ≠ i``) of a network, as interval functions of ``s``."""

    def __init__(self, decay: Sequence[sp.Expr], coupling: Sequence[Sequence[sp.Expr]]):
        p = len(decay)
        self.p = p
        self.a_expr = [sp.sympify(decay[i]) - sp.sympify(coupling[i][i]) for i in range(p)]
        self.a = [_Gain(e) for e in self.a_expr]
        self.g = [[(j, _Gain(sp.sympify(coupling[i][j]))) for j in range(p)
                   if j != i and sp.sympify(coupling[i][j]) != 0] for i in range(p)]

    @property
    def g_expr(self) -> list[list[tuple[int, sp.Expr]]]:
        return [[(j, f.expr) for j, f in row] for row in self.g]

    def tighten(self, x0: float, x1: float) -> None:
        """Use monotone enclosures where ``f' ≥ 0`` is proved on ``[x0, x1]``."""
        for f in [*self.a, *(f for row in self.g for _, f in row)]:
            f.prove_increasing(x0, x1)

    def gamma(self, i: int, r: Sequence[tuple[float, float]]) -> Interval | None:
        lo, hi = _ZERO, _ZERO
        for j, f in self.g[i]:
            v = f(*r[j])
            if v is None:
                return None
            lo, hi = (lo + v[0]).lower(), (hi + v[1]).upper()
        return (lo, hi)

    def float_ratio(self, r: Sequence[float]) -> float:
        """``R`` at a point in floats (a screen only; NaN when a float evaluation fails)."""
        out = math.inf
        try:
            for i in range(self.p):
                a = self.a[i].float(r[i])  # type: ignore[misc]
                if a > 0:
                    out = min(out, sum(f.float(r[j]) for j, f in self.g[i]) / a)  # type: ignore[misc]
        except (TypeError, ValueError, ArithmeticError):
            return math.nan
        return out


_EXP_CACHE: dict[float, tuple[float, float]] = {}


def _exp_bounds(t: float) -> tuple[float, float]:
    """Floats ``lo ≤ e^t ≤ hi`` (arb's enclosure, rounded outward to doubles)."""
    hit = _EXP_CACHE.get(t)
    if hit is None:
        e = arb(t).exp()
        hit = (math.nextafter(float(e.lower()), 0.0), math.nextafter(float(e.upper()), math.inf))
        if len(_EXP_CACHE) < 100_000:
            _EXP_CACHE[t] = hit
    return hit


def _r_intervals(box: _Box, p: int) -> list[tuple[float, float]]:
    """Float intervals containing ``r_j`` on the box (products rounded outward by one ulp)."""
    e0 = _exp_bounds(box.t[0])[0]
    e1 = _exp_bounds(box.t[1])[1]
    out: list[tuple[float, float]] = []
    it = iter(box.u)
    for j in range(p):
        if j == box.k:
            out.append((e0, e1))
        else:
            a, b = next(it)
            out.append((math.nextafter(a * e0, 0.0) if a > 0 else 0.0,
                        math.nextafter(b * e1, math.inf)))
    return out


def _midpoint(box: _Box, p: int) -> list[float]:
    rk = math.exp(0.5 * (box.t[0] + box.t[1]))
    it = iter(box.u)
    return [rk if j == box.k else 0.5 * sum(next(it)) * rk for j in range(p)]


def _score(g: _Gains, r: Sequence[tuple[float, float]]) -> tuple[bool, float]:
    """(decided, an upper bound of R on the box as a float for the search order)."""
    best = math.inf
    for i in range(g.p):
        a = g.a[i](*r[i])
        if a is None or not a[0] > 0:
            continue
        gi = g.gamma(i, r)
        if gi is None:
            continue
        if gi[1] < a[0]:
            return True, float((gi[1] / a[0]).upper())
        best = min(best, float((gi[1] / a[0]).upper()))
    return False, best


def _point_ratio(g: _Gains, r: Sequence[float]) -> tuple[float, float, list[float]] | None:
    """(certain lower bound of R, its float value, s = A(r)) at a point, or None if undefined."""
    lo_all, mid_all, s = math.inf, math.inf, []
    pts = [(x, x) for x in r]
    for i in range(g.p):
        a = g.a[i].point(r[i])
        gi = g.gamma(i, pts)
        if a is None or gi is None:
            return None
        s.append(float(a[0].union(a[1]).mid()))
        if a[1] <= 0:  # s_i = 0: Γ_i ≥ 0 = s_i holds, component i cannot save the point
            continue
        if not a[0] > 0:  # sign of s_i uncertain: no certain violation here
            return -math.inf, -math.inf, s
        lo_all = min(lo_all, float((gi[0] / a[1]).lower()))
        mid_all = min(mid_all, float(gi[0].union(gi[1]).mid() / a[0].union(a[1]).mid()))
    return lo_all, mid_all, s


def _reevaluate(g: _Gains, s: Sequence[float], tol: float) -> float | None:
    """``R(s)`` by the inverse, independently of the search: ``A_j⁻¹(s_j)`` by bisection
    in 50-digit mpmath (``A_j`` continuous with ``A_j(0) = 0``), then ``Γ_i(r)/s_i``."""
    with mpmath.workdps(50):
        a_fns = [sp.lambdify([S], e, "mpmath") for e in g.a_expr]
        r = []
        for j, sj in enumerate(s):
            y = mpmath.mpf(sj)
            if y <= 0:
                r.append(mpmath.mpf(0))
                continue
            lo, hi = mpmath.mpf(0), max(y, mpmath.mpf(1))
            for _ in range(2000):
                if a_fns[j](hi) >= y:
                    break
                hi *= 2
            else:
                return None
            for _ in range(200):  # 2^-200 of the bracket: far below 50 digits
                mid = (lo + hi) / 2
                if a_fns[j](mid) < y:
                    lo = mid
                else:
                    hi = mid
            r.append((lo + hi) / 2)
        ratios = []
        for i in range(g.p):
            if s[i] <= 0:
                continue
            tot = mpmath.mpf(0)
            for j, e in g.g_expr[i]:
                tot += sp.lambdify([S], e, "mpmath")(r[j])
            ratios.append(tot / mpmath.mpf(s[i]))
        return float(min(ratios)) if ratios else None


def _range(g: _Gains, s_lo: float, s_hi: float) -> tuple[float, float] | str:
    """``[r_lo, r_hi]`` with ``A_j(r_lo) ≤ s_lo`` and ``A_j(r_hi) ≥ s_hi`` for all ``j`` (arb),
    or the reason there is none."""
    r_lo = s_lo
    for _ in range(3000):
        vals = [g.a[j].point(r_lo) for j in range(g.p)]
        if all(v is not None and v[1] <= s_lo for v in vals):
            break
        r_lo /= 2
        if r_lo == 0:
            break
    else:
        r_lo = 0.0
    if r_lo == 0:
        return f"A_i = ρ_i − γ_ii does not fall to {s_lo:g} at any r > 0 (it is not of class K)"
    r_hi = s_hi
    while r_hi < 1e300:
        vals = [g.a[j].point(r_hi) for j in range(g.p)]
        if all(v is not None and v[0] >= s_hi for v in vals):
            return r_lo, r_hi
        r_hi *= 2
    bad = [i for i in range(g.p) if (v := g.a[i].point(1e300)) is None or not v[0] >= s_hi]
    return (f"A_{bad[0] + 1} = {g.a_expr[bad[0]]} stays below {s_hi:g} (or is undefined) up to "
            "r = 1e300: its inverse A⁻¹(s) is not defined on the range searched; item (iii) needs "
            "A_i of class K∞ there")


def _widest(box: _Box) -> int:
    """The dimension to bisect: the widest, log magnitude ``t`` against the ``u`` fractions."""
    widths = [box.t[1] - box.t[0]] + [b - a for a, b in box.u]
    return max(range(len(widths)), key=widths.__getitem__)


def _split(box: _Box, d: int) -> tuple[_Box, _Box]:
    """Bisect ``box`` in dimension ``d`` (0: log magnitude ``t``, ``1 + j``: the ``j``-th ``u``)."""
    if d == 0:
        m = 0.5 * (box.t[0] + box.t[1])
        return _Box(box.k, (box.t[0], m), box.u), _Box(box.k, (m, box.t[1]), box.u)
    a, b = box.u[d - 1]
    m = 0.5 * (a + b)
    lo = (*box.u[: d - 1], (a, m), *box.u[d:])
    hi = (*box.u[: d - 1], (m, b), *box.u[d:])
    return _Box(box.k, box.t, lo), _Box(box.k, box.t, hi)


def search_small_gain(decay: Sequence[sp.Expr], coupling: Sequence[Sequence[sp.Expr]], *,
                      s_range: tuple[float, float] = (1e-6, 1e6), max_boxes: int = 20000,
                      tol: float = 1e-9) -> GainSearchResult:
    """Branch and bound of Def. 4(iii)/6(iii) over every ``s ≥ 0`` with ``‖s‖∞`` in ``s_range``.

    ``decay``: ``(p,)`` gains ``ρ_i(s)`` (or ``η_k``); ``coupling``: ``p × p`` gains
    ``γ_ij(s)`` (``0`` where absent; the diagonal is folded into the decay).  Expressions
    in :data:`~certify.model.system.S` with parameters substituted.  See the module
    docstring for what *passed*, *falsified* and *inconclusive* state.
    """
    p = len(decay)
    if p == 0 or len(coupling) != p or any(len(row) != p for row in coupling):
        raise UsageError(f"need p={p} decay gains and a {p} x {p} coupling table (0 where absent)")
    s_lo, s_hi = float(s_range[0]), float(s_range[1])
    if not (0 < s_lo < s_hi < math.inf):
        raise UsageError(f"s_range={s_range!r} must satisfy 0 < lo < hi < inf")
    if max_boxes < 1:
        raise UsageError(f"max_boxes={max_boxes!r} must be positive")
    g = _Gains(decay, coupling)
    rng = (s_lo, s_hi)
    where = f"‖s‖∞ ∈ [{s_lo:g}, {s_hi:g}]"
    found = _range(g, s_lo, s_hi)
    if isinstance(found, str):
        return GainSearchResult("inconclusive", found, math.nan, (), 0, 0.0, rng)
    r_lo, r_hi = found
    g.tighten(r_lo * 1e-9, r_hi * 1.01)
    t0 = math.log(r_lo) - 1e-9  # e^t0 ≤ r_lo and e^t1 ≥ r_hi despite rounding of log
    t1 = math.log(r_hi) + 1e-9
    total = p * (t1 - t0)
    heap: list[tuple[float, int, _Box]] = []
    worst, worst_s = -math.inf, [math.nan] * p
    bound = -math.inf
    covered = 0.0
    n = 0

    def evaluate(box: _Box) -> tuple[_Box, bool, float]:
        nonlocal n
        n += 1
        return (box, *_score(g, _r_intervals(box, p)))

    order = itertools.count()
    pending = [evaluate(_Box(k, (t0, t1), tuple((0.0, 1.0) for _ in range(p - 1))))
               for k in range(p)]
    while pending:
        for box, decided, score in pending:
            if decided:
                covered += box.volume()
                bound = max(bound, score)
                continue
            mid_r = _midpoint(box, p)
            screen = g.float_ratio(mid_r)
            # arb at the midpoint only when floats see (nearly) a violation or fail
            pt = _point_ratio(g, mid_r) if not screen < 1 - 1e-6 else None
            if pt is None and screen > worst:
                worst, worst_s = screen, [g.a[j].float(x) for j, x in enumerate(mid_r)]
            if pt is not None:
                lo, mid, s = pt
                if mid > worst:
                    worst, worst_s = mid, s
                if lo >= 1 + tol:
                    again = _reevaluate(g, s, tol)
                    if again is not None and again >= 1 + tol:
                        return GainSearchResult(
                            "falsified",
                            f"at s = {s} every component has Γ_i(A⁻¹(s)) ≥ s_i (min ratio "
                            f"{again:.9g}; certain in arb at r = A⁻¹(s) = {_midpoint(box, p)}, and "
                            "re-evaluated by a 50-digit inverse), so ζᵀΓ(A⁻¹(s)) ≥ ζᵀs for every "
                            f"ζ > 0; found by branch and bound after {n} boxes",
                            again, tuple(s), n, covered / total, rng)
            heapq.heappush(heap, (-score, next(order), box))
        pending = []
        if heap and n < max_boxes:
            parent = heapq.heappop(heap)[2]
            pending = [evaluate(kid) for kid in _split(parent, _widest(parent))]
    if worst == -math.inf:  # every box decided at once: report the ratio at r = (1, …, 1)
        ones = [1.0] * p
        worst = g.float_ratio(ones)
        if math.isfinite(worst):
            worst_s = [g.a[j].float(1.0) for j in range(p)]  # type: ignore[misc]
        else:
            worst, worst_s = math.nan, []
    if heap:
        frac = covered / total
        return GainSearchResult(
            "inconclusive",
            f"budget of {max_boxes} boxes exhausted: {100 * frac:.4g}% of the (direction, log "
            f"magnitude) volume of {where} bounded away from violation, no confirmed violation "
            f"found; largest ratio min_i Γ_i(A⁻¹(s))/s_i seen {worst:.9g} at s = {worst_s}",
            worst, tuple(worst_s), n, frac, rng)
    unproved = [i for i, a in enumerate(g.a) if a.mono is None]
    if unproved:
        # the bound is rigorous for the preimages searched, but A⁻¹ is the inverse of a class-K
        # A_i: without A_i increasing the condition's own terms are not what was bounded
        return GainSearchResult(
            "inconclusive",
            f"branch and bound over {n} boxes bounds min_i Γ_i(r)/A_i(r_i) ≤ {bound:.6g} < 1 on the "
            f"preimages of {where}, but A_i = ρ_i − γ_ii could not be proved increasing for "
            f"i = {', '.join(str(i) for i in unproved)} (class K is needed for A⁻¹ to exist), so "
            "nothing is concluded",
            worst, tuple(worst_s), n, 1.0, rng, bound)
    mono = "A_i = ρ_i − γ_ii proved increasing on the r searched, so the preimage is A⁻¹(s)"
    return GainSearchResult(
        "passed",
        f"branch and bound over {n} boxes of (direction on the simplex, log ‖s‖∞) bounds "
        f"min_i Γ_i(A⁻¹(s))/s_i ≤ {bound:.6g} < 1 for every s ≥ 0 with {where}, rigorously "
        f"(arb interval arithmetic; {mono}); "
        # the range only: the caller decides the tails (certify.conditions.gain_tails)
        f"largest ratio at an evaluated point {worst:.6g} at s = {worst_s}",
        worst, tuple(worst_s), n, 1.0, rng, bound)
