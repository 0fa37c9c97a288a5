"""The tails of the nonlinear small gain, Def. 4(iii) / Def. 6(iii): ``‖s‖∞ → 0`` and ``→ ∞``.

:func:`certify.search.small_gain.search_small_gain` bounds the ratio
``R(s) = min_{i: s_i > 0} Γ_i(A⁻¹(s))/s_i`` below 1 rigorously for ``‖s‖∞ ∈ [s_lo, s_hi]``
(``A_i = ρ_i − γ_ii``, ``Γ_i(r) = Σ_{j≠i} γ_ij(r_j)``; item (iii) fails at ``s`` iff ``R(s) ≥ 1``).
Outside that range this module decides the condition by *linear bounds of the gains in their
leading regime*, enclosed with arb intervals (:func:`certify.prove._arb_eval.compile_interval`).

**Monotonicity.**  ``A_j`` is shown strictly increasing on all of ``[0, ∞)`` (so ``A_j⁻¹`` is
the unique preimage) by its elasticity ``E_j = s·A_j'(s)/A_j(s)``: an enclosure of ``E_j > 0``
on ``(0, R_j]`` and, in ``T = 1/s``, on ``[R_j, ∞)``, with ``A_j(R_j) > 0``.  A finite
enclosure of ``E_j`` excludes zeros of ``A_j`` (its log-derivative has a pole at each zero of an
analytic ``A_j``), so ``A_j > 0`` there by continuity and then ``A_j' > 0``.  Gains with
non-analytic heads (Abs, Min/Max, atan2, Heaviside, …) are not analysed: inconclusive.

**Lower tail**, ``0 < ‖s‖∞ < s_lo``.  Take ``r0_j`` with ``A_j(r0_j) ≥ s_lo`` (arb) and
``m_ij ≥ sup_{0 < r ≤ r0_j} γ_ij(r)/A_j(r)`` (a rigorous enclosure of the quotient, simplified
so that it is defined at ``r = 0``, maximised by bisection), ``γ_ij(0) = 0``.  For ``s`` in the
tail every ``r_j = A_j⁻¹(s_j) ≤ r0_j``, so ``γ_ij(r_j) ≤ m⁺_ij s_j`` (``m⁺ = max(m, 0)``).  A
violation on the support ``I = {i : s_i > 0}`` would give ``s_I ≤ m⁺_II s_I`` with ``s_I > 0``,
hence ``ρ(m⁺) ≥ ρ(m⁺_II) ≥ 1`` (Collatz–Wielandt).  So a rational ``w > 0`` with
``m⁺w < w`` (checked exactly) shows item (iii) on the whole lower tail.

**Upper tail**, ``‖s‖∞ > s_hi``.  Take ``R1_j`` with ``A_j(R1_j) ≤ s_hi/10³``,
``m_ij ≥ sup_{r ≥ R1_j} γ_ij(r)/A_j(r)`` (in ``T = 1/r`` on ``[0, 1/R1_j]``) and
``C_ij ≥ sup_{0 ≤ r ≤ R1_j} γ_ij(r)``; then ``γ_ij(r_j) ≤ C_ij + m⁺_ij s_j`` for every ``r_j``.
With ``w > 0`` and ``κ = max_i (m⁺w)_i/w_i < 1`` (exact), let ``y = max_i s_i/w_i`` be attained
at ``i``: a violation gives ``w_i y ≤ (m⁺w)_i y + C_i ≤ κ w_i y + C_i``, so ``y ≤ Y =
max_i C_i/((1 − κ) w_i)`` and ``‖s‖∞ ≤ Y·max_j w_j``.  When that is ``≤ s_hi`` every violation
lies in the range already searched: the upper tail is clean.

**When a bound fails** (the gains' leading ratios give ``ρ ≥ 1``, or an enclosure is
undefined), the branch and bound is run on the next window of 10 decades towards ``10⁻¹⁰⁰``
(resp. ``10¹⁰⁰``): a violation there is *falsified* (certain in arb, re-evaluated by the
search's 50-digit inverse); a clean window moves the bound's edge beyond it; a window the
budget does not decide, or no bound out to ``10^±100``, leaves the tail *inconclusive* with
the reason (never *passed*).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Literal

import numpy as np
import sympy as sp
from flint import arb

from certify.errors import UsageError
from certify.model.system import S
from certify.prove._arb_eval import Compiled, compile_interval
from certify.search.small_gain import search_small_gain

__all__ = ["TAIL_RANGES", "TailResult", "decide_tails"]

#: the extended ranges searched when the bound at ``s_lo`` / ``s_hi`` does not decide a tail
TAIL_RANGES = (1e-100, 1e100)
_T = sp.Dummy("T", positive=True)
#: bisection budget of one 1-D enclosure (sup of a quotient, inf of an elasticity)
_BUDGET = 3000
#: the upper tail's linear bounds start this factor below ``s_hi``
_UPPER_MARGIN = 1e-3
#: decades of ``‖s‖∞`` per window of the tail's branch and bound, and its box budget
_WINDOW, _WINDOW_BOXES = 10, 3000


@dataclass(frozen=True)
class TailResult:
    """Verdict on one tail (``"lower"``: ``‖s‖∞ < s_lo``; ``"upper"``: ``‖s‖∞ > s_hi``)."""

    status: Literal["passed", "falsified", "inconclusive"]
    message: str
    evidence: dict = field(default_factory=dict)
    worst_s: tuple[float, ...] = ()
    worst_ratio: float = math.nan


class _Undecided(Exception):
    """A bound could not be enclosed: the reason is the message."""


def _simplified(expr: sp.Expr) -> sp.Expr:
    e = sp.powsimp(sp.together(expr), force=False)
    try:
        return sp.cancel(e)
    except (sp.PolynomialError, TypeError, ValueError):  # transcendental heads: as written
        return e


def _compile(expr: sp.Expr, var: sp.Symbol, what: str) -> Compiled:
    try:
        f = compile_interval(expr, [var])
    except UsageError as exc:
        raise _Undecided(f"{what} has a head the interval evaluator lacks ({exc})") from exc
    if not f.smooth:
        raise _Undecided(f"{what} has a non-analytic head (Abs, Min/Max, atan2, …): its tails are "
                         "not analysed")
    return f


def _point(f: Compiled, x: float) -> tuple[arb, arb] | None:
    b = arb(x)
    return f([(b, b)])


def _sup(f: Compiled, lo: float, hi: float, what: str) -> arb:
    """A rigorous upper bound of ``f`` on ``[lo, hi]`` (``0 ≤ lo < hi``), tight to ~10⁻⁶
    relative, by bisection of the piece whose enclosure is largest (geometric where
    ``hi > 4·lo``, so a piece at 0 shrinks towards it)."""
    def enclose(a: float, b: float) -> tuple[float, arb]:
        v = f([(arb(a), arb(b))])
        if v is None:
            return math.inf, arb("inf")
        return float(v[1]), v[1]

    def below(x: float) -> float:  # a value f attains (lower end of a point enclosure)
        v = _point(f, x)
        return -math.inf if v is None else float(v[0])

    best = max(below(lo), below(hi))
    u, ub = enclose(lo, hi)
    heap = [(-u, lo, hi, ub)]
    for _ in range(_BUDGET):
        negu, a, b, ub = heap[0]
        if -negu <= best + 1e-6 * abs(best) + 1e-300:
            break
        m = math.sqrt(a * b) if a > 0 and b > 4 * a else (b / 16 if a == 0 else 0.5 * (a + b))
        if not a < m < b:  # the piece cannot be split in floats: its enclosure stands
            break
        heapq.heappop(heap)
        best = max(best, below(m))
        for x, y in ((a, m), (m, b)):
            u, ub = enclose(x, y)
            heapq.heappush(heap, (-u, x, y, ub))
    # the heap is ordered by floats of the arb upper ends: take the largest arb itself, an
    # exact point above every piece's enclosure
    top = heap[0][3]
    for entry in heap:
        if not entry[3].is_finite():
            raise _Undecided(f"{what} has no finite enclosure on [{lo:g}, {hi:g}]")
        top = top.union(entry[3])
    return top.upper()


def _at_infinity(expr: sp.Expr) -> sp.Expr:
    """``expr(1/T)`` simplified, so that ``T = 0`` is ``s = ∞``."""
    return _simplified(sp.sympify(expr).xreplace({S: 1 / _T}))


class _Tails:
    def __init__(self, a: Sequence[sp.Expr], g: Sequence[Sequence[sp.Expr]]):
        self.p = len(a)
        self.a = [sp.sympify(x) for x in a]
        self.g = [[sp.sympify(g[i][j]) if j != i else sp.Integer(0) for j in range(self.p)]
                  for i in range(self.p)]
        self.fa = [_compile(x, S, f"A_{j + 1} = {x}") for j, x in enumerate(self.a)]
        self.pairs = [(i, j) for i in range(self.p) for j in range(self.p) if self.g[i][j] != 0]

    def increasing(self, j: int, big: float) -> None:
        """``A_j`` strictly increasing on ``[0, ∞)`` (the elasticity argument of the module)."""
        a = self.a[j]
        what = f"the elasticity s·A_{j + 1}'/A_{j + 1} of A_{j + 1} = {a}"
        el = _simplified(S * sp.diff(a, S) / a)
        v = _point(self.fa[j], big)
        if v is None or not v[0] > 0:
            raise _Undecided(f"A_{j + 1}({big:g}) > 0 is not shown")
        lo0 = -_sup(_compile(-el, S, what), 0.0, big, what)
        lo1 = -_sup(_compile(-_simplified(el.xreplace({S: 1 / _T})), _T, what), 0.0, 1 / big, what)
        if not (lo0 > 0 and lo1 > 0):
            raise _Undecided(f"A_{j + 1} = {a} is not shown increasing on [0, ∞) ({what} is not "
                             "shown positive); item (iii) needs A_i of class K for A⁻¹")

    def radius(self, j: int, target: float, below: bool) -> float:
        """The least power of 2 ``r`` with ``A_j(r) ≥ target`` (``below=False``), or the largest
        with ``A_j(r) ≤ target`` (``below=True``), in arb."""
        r = 2.0 ** -1000
        last = None
        for _ in range(2100):
            v = _point(self.fa[j], r)
            if v is not None:
                if not below and v[0] >= target:
                    return r
                if below and v[1] <= target:
                    last = r
                elif below and last is not None:
                    return last
            r *= 2
            if r > 1e300:
                break
        if below and last is not None:
            return last
        raise _Undecided(f"A_{j + 1} = {self.a[j]} does not reach {target:g} (not of class K∞)")

    def lower_bounds(self, s_lo: float) -> tuple[list[list[Fraction]], dict]:
        r0 = [self.radius(j, s_lo, below=False) for j in range(self.p)]
        m = [[Fraction(0)] * self.p for _ in range(self.p)]
        for i, j in self.pairs:
            g = self.g[i][j]
            z = _point(_compile(g, S, f"γ_{i + 1}{j + 1}"), 0.0)
            if z is None or not (z[0] == 0 and z[1] == 0):
                raise _Undecided(f"γ_{i + 1}{j + 1}(0) = 0 is not shown")
            what = f"γ_{i + 1}{j + 1}/A_{j + 1} = {_simplified(g / self.a[j])}"
            m[i][j] = _upper_fraction(_sup(_compile(_simplified(g / self.a[j]), S, what), 0.0, r0[j], what))
        return m, {"r0": r0}

    def upper_bounds(self, s_hi: float) -> tuple[list[list[Fraction]], list[list[Fraction]], dict]:
        r1 = [self.radius(j, s_hi * _UPPER_MARGIN, below=True) for j in range(self.p)]
        m = [[Fraction(0)] * self.p for _ in range(self.p)]
        c = [[Fraction(0)] * self.p for _ in range(self.p)]
        for i, j in self.pairs:
            g = self.g[i][j]
            q = _at_infinity(g / self.a[j])
            what = f"γ_{i + 1}{j + 1}/A_{j + 1} at s = 1/T, {q}"
            m[i][j] = _upper_fraction(_sup(_compile(q, _T, what), 0.0, 1 / r1[j], what))
            what = f"γ_{i + 1}{j + 1} = {g}"
            c[i][j] = _upper_fraction(_sup(_compile(g, S, what), 0.0, r1[j], what))
        return m, c, {"r1": r1}


def _upper_fraction(x: arb) -> Fraction:
    """A rational ``≥ x`` (``x`` finite), at least 0."""
    x = x.upper()
    f = float(x)
    up = math.nextafter(f, math.inf) if math.isfinite(f) else f
    if not math.isfinite(up):
        raise _Undecided("a bound overflows")
    q = Fraction(up)
    while arb(q.numerator) / q.denominator < x:  # float() may round the arb's upper end down
        q = Fraction(math.nextafter(float(q), math.inf))
    return max(q, Fraction(0))


def _contraction(m: list[list[Fraction]]) -> tuple[list[Fraction], Fraction] | None:
    """A rational ``w > 0`` and ``κ = max_i (mw)_i/w_i < 1`` (exact), or None (``ρ(m) ≥ 1``
    numerically, or no such ``w`` found)."""
    p = len(m)
    M = np.array([[float(x) for x in row] for row in m])
    rad = float(max(abs(np.linalg.eigvals(M)))) if p else 0.0
    if not rad < 1:
        return None
    k = 0.5 * (1 + rad)
    try:
        w = np.linalg.solve(np.eye(p) - M / k, np.ones(p))
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(w)) or np.any(w <= 0):
        return None
    wq = [Fraction(float(x)).limit_denominator(10**12) or Fraction(1, 10**12) for x in w]
    kappa = max(sum((m[i][j] * wq[j] for j in range(p)), Fraction(0)) / wq[i] for i in range(p))
    return (wq, kappa) if kappa < 1 else None


def _spectral(m: list[list[Fraction]]) -> float:
    M = np.array([[float(x) for x in row] for row in m])
    return float(max(abs(np.linalg.eigvals(M)))) if len(m) else 0.0


def _contract_or_say(m: list[list[Fraction]], ev: dict, where: str
                     ) -> tuple[tuple[list[Fraction], Fraction] | None, str, dict]:
    """:func:`_contraction` of the tail's bounds ``m``, with the evidence and, when there is
    none, the reason (``where``: the tail's domain of the bounds)."""
    c = _contraction(m)
    ev = {**ev, "m": [[float(x) for x in row] for row in m], "spectral_radius": _spectral(m)}
    if c is None:
        return None, (f"the linear bounds m_ij ≥ γ_ij(r)/A_j(r) {where} have spectral radius ≈ "
                      f"{_spectral(m):.6g} ≥ 1 (or no exact w found)"), ev
    ev["w"] = [float(x) for x in c[0]]
    return c, "", ev


def _lower(t: _Tails, s_lo: float) -> tuple[bool, str, dict]:
    m, ev = t.lower_bounds(s_lo)
    c, why, ev = _contract_or_say(m, ev, f"on r ≤ A_j⁻¹({s_lo:g})")
    if c is None:
        return False, why, ev
    kappa = c[1]
    return True, (f"‖s‖∞ < {s_lo:g}: γ_ij(r) ≤ m_ij A_j(r) (arb) with an exact w > 0, m w ≤ "
                  f"{float(kappa):.6g}·w, so ρ(m) < 1 excludes every violation"), ev


def _upper(t: _Tails, s_hi: float) -> tuple[bool, str, dict]:
    m, cc, ev = t.upper_bounds(s_hi)
    c, why, ev = _contract_or_say(m, ev, f"for A_j(r) ≥ {s_hi * _UPPER_MARGIN:g}")
    if c is None:
        return False, why, ev
    w, kappa = c
    Y = max(sum(cc[i], Fraction(0)) / ((1 - kappa) * w[i]) for i in range(t.p))
    reach = Y * max(w)
    ev.update(kappa=float(kappa), reach=float(reach))
    if reach > Fraction(s_hi):
        return False, (f"‖s‖∞ > {s_hi:g}: the linear bounds (κ = {float(kappa):.6g}) confine "
                       f"violations to ‖s‖∞ ≤ {float(reach):.6g}, beyond the range searched"), ev
    return True, (f"‖s‖∞ > {s_hi:g}: γ_ij(r_j) ≤ C_ij + m_ij s_j (arb) with an exact w > 0, κ = "
                  f"{float(kappa):.6g} < 1, confine any violation to ‖s‖∞ ≤ {float(reach):.3g} ≤ "
                  f"{s_hi:g}, the range searched"), ev


def _one(t: _Tails, decay, coupling, which: str, edge: float, far: float) -> TailResult:
    """One tail: the linear bound at ``edge``; where it fails, the branch and bound on the next
    window of :data:`_WINDOW` decades towards ``far`` and the bound again beyond it."""
    bound = _lower if which == "lower" else _upper
    windows: list[dict] = []
    why = ""
    while True:
        try:
            ok, why, ev = bound(t, edge)
        except _Undecided as exc:
            ok, why, ev = False, str(exc), {}
        if ok:
            start = windows[0]["s_range"][0 if which == "upper" else 1] if windows else edge
            clean = (f"branch and bound clean on ‖s‖∞ between {start:g} and {edge:g} "
                     f"({sum(w['boxes'] for w in windows)} boxes), and " if windows else "")
            return TailResult("passed", clean + why, {"bound_at": edge, **ev, "windows": windows})
        if edge == far:
            return TailResult("inconclusive", f"the {which} tail is not decided: {why}; the branch "
                              f"and bound found no violation out to ‖s‖∞ = {far:g}, and beyond it "
                              "nothing is searched",
                              {"bound_at": edge, "bound": why, **ev, "windows": windows})
        nxt = max(far, edge * 10.0 ** -_WINDOW) if which == "lower" else min(far, edge * 10.0 ** _WINDOW)
        rng = (nxt, edge) if which == "lower" else (edge, nxt)
        r = search_small_gain(decay, coupling, s_range=rng, max_boxes=_WINDOW_BOXES, tol=1e-9)
        windows.append({"s_range": list(rng), "status": r.status, "boxes": r.boxes})
        ev2 = {"bound_at": edge, "bound": why, **ev, "windows": windows}
        if r.status == "falsified":
            return TailResult("falsified", f"‖s‖∞ ∈ [{rng[0]:g}, {rng[1]:g}] (the {which} tail): {r.message}",
                              ev2, r.worst_s, r.worst_ratio)
        if r.status != "passed":
            return TailResult("inconclusive", f"the {which} tail is not decided: at ‖s‖∞ = {edge:g} "
                              f"{why}; the branch and bound on ‖s‖∞ ∈ [{rng[0]:g}, {rng[1]:g}]: "
                              f"{r.message}", ev2)
        edge = nxt


def decide_tails(decay: Sequence[sp.Expr], coupling: Sequence[Sequence[sp.Expr]],
                 s_range: tuple[float, float]) -> list[TailResult]:
    """Item (iii) of Def. 4 / Def. 6 on ``‖s‖∞ < s_range[0]`` and ``‖s‖∞ > s_range[1]`` (the
    module docstring gives the argument); ``decay``/``coupling`` as for
    :func:`~certify.search.small_gain.search_small_gain`.  Returns the lower, then the upper tail."""
    p = len(decay)
    a = [sp.sympify(decay[i]) - sp.sympify(coupling[i][i]) for i in range(p)]
    try:
        t = _Tails(a, coupling)
        for j in range(p):
            t.increasing(j, max(1.0, t.radius(j, 1.0, below=False)))
    except _Undecided as exc:
        bad = TailResult("inconclusive", f"the tails are not analysed: {exc}")
        return [bad, bad]
    return [_one(t, decay, coupling, "lower", s_range[0], TAIL_RANGES[0]),
            _one(t, decay, coupling, "upper", s_range[1], TAIL_RANGES[1])]
