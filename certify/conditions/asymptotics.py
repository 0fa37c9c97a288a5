"""Def. 5 along a ray: the leading order of the min-norm effort as ``φ → x*``.

Def. 5 asks that ``r_i(φ) = max(a_i, 0)/|b_i|`` tend to 0 as ``‖φ − x*‖ → 0``.  Shell samples
down to ``‖φ − x*‖ = 10⁻⁸`` show a curve, not a limit: an effort that plateaus after a large fall
looks like one that vanishes, and one that vanishes like ``1/log(1/‖φ‖)`` looks bounded.  Along the
ray ``φ_λ = x* + λ(ψ − x*)`` of one history ``ψ`` the question is one-dimensional.  Where ``a_i``
and ``|b_i|`` are analytic in the deviation (polynomials, ``sqrt`` of a positive quantity,
``sin``, ``exp`` …), ``a_i(φ_λ) = A λ^p (1 + O(λ^{1/4}))`` and ``|b_i(φ_λ)| = B λ^q (…)``, and

* ``A < 0`` or ``a_i ≡ 0`` on the ray: ``r_i = 0`` near ``x*`` along it;
* ``A > 0`` and ``b_i ≡ 0`` on the ray, or ``p < q``: ``r_i → ∞``;
* ``A > 0``, ``p = q``: ``r_i → A/B > 0``; ``p > q``: ``r_i → 0``.

:func:`ray_limit` finds ``(A, p)`` and ``(B, q)`` from evaluations at ``λ = 10⁻¹⁶, 10⁻²⁴, 10⁻³²``
in 140-digit arithmetic (features by Gauss–Legendre quadrature on every linear piece of ``ψ``,
two rules): the order is read off the ratios of successive values and accepted only when both
ratios give the same rational ``p`` (denominator ≤ 4) to 10⁻⁶ and both rules give the same ``A`` to
10⁻⁶ (one rule, exact, where every integrand is a polynomial in θ and the states)
— a power law over 16 decades, not a trend.  A quantity is ``≡ 0`` on the ray when 40 more
digits shrink it by 10³⁰ (an exact cancellation), not when it is merely small.  Anything else
(``log``, a kink at ``x*``, a value that does not settle) is *unknown*: the caller does not
falsify on it, and does not pass on it either.

*Which method decides.*  Where ``a_i`` and ``|b_i|²`` are rational in point values the leading
terms are exact (:func:`_exact_limit`).  Otherwise, where the ray's features have a closed form
(point values, integrals of polynomial integrands), :func:`certify.conditions.ray_bound.ray_bound`
bounds ``r_i`` below by an ``ε > 0`` on a whole segment ``λ ∈ (0, λ0]`` of the ray (Taylor
coefficients and Lagrange remainders enclosed in arb): a rigorous family.  Only these two
methods can make a limit ``"positive"``/``"infinite"``, which is what falsifies.  The 140-digit
fit above is the fallback: a positive or infinite fitted limit is ``"indicated"`` — it blocks a
pass but never falsifies — and the messages say which of the three it was.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from fractions import Fraction

import mpmath
import sympy as sp

from certify.conditions.base import CheckSettings
from certify.conditions.ray_bound import ray_bound
from certify.conditions.reeval import Reevaluation, _point_mp, reevaluate
from certify.conditions.rules import dscp_epsilon_margin
from certify.model.features import THETA, DelayFeature, DoubleIntegralFeature, IntegralFeature, StateFeature
from certify.model.system import Model
from certify.numeric.history import History, integral_spec, scaled_about

__all__ = ["RAY_LAMBDAS", "FamilyVerdict", "Leading", "RayLimit", "dscp_family", "ray_limit"]

#: the ray's scales: corrections of relative order λ^{1/2} are ≤ 10⁻⁸ at the largest
RAY_LAMBDAS = (1e-16, 1e-24, 1e-32)
#: working precision (a_i ~ λ³ at λ = 10⁻³² leaves ~40 digits) and the extra digits of the
#: cancellation test
_DPS, _EXTRA = 140, 40
#: Gauss–Legendre rules (``3·2^(d−1)`` nodes: 24 and 48) per linear piece
_RULES = (4, 5)
#: a fitted order must be this close to a rational of denominator ≤ _MAX_DEN: corrections of an
#: analytic leading term are ~λ (10⁻¹⁶) here; an order 2 + 10⁻⁷ (r ~ ‖φ‖^{10⁻⁷}) is not a power law
_ORDER_TOL = 1e-12
_COEF_TOL = 1e-9
_MAX_DEN = 4


@dataclass(frozen=True)
class Leading:
    """``A λ^p`` (``kind = "power"``), ``≡ 0`` on the ray (``"zero"``) or ``"unknown"``."""

    kind: str
    coef: float | None = None
    order: Fraction | None = None
    detail: str = ""

    def text(self) -> str:
        if self.kind == "power" and self.coef is None:
            return f"c·λ^{self.order}"
        if self.kind == "power":
            return f"{self.coef:.6g}·λ^{self.order}"
        return "≡ 0" if self.kind == "zero" else f"unknown ({self.detail})"


@dataclass(frozen=True)
class RayLimit:
    """``lim_{λ→0⁺} r_i(x* + λ(ψ − x*))``: ``status`` ``"infinite"``, ``"positive"`` (``value``),
    ``"zero"``, ``"indicated"`` (a numerical fit says > 0 or +∞: blocks a pass, never falsifies)
    or ``"unknown"``; the leading orders of ``a_i`` and ``|b_i|``.  ``bound``/``lam0``: a
    rigorous ``r_i ≥ bound`` on ``λ ∈ (0, lam0]`` (:func:`certify.conditions.ray_bound.ray_bound`)."""

    status: str
    value: float | None
    a: Leading
    b: Leading
    bound: float | None = None
    lam0: float | None = None
    detail: str = ""

    def text(self) -> str:
        lim = {"infinite": "+∞", "positive": f"{self.value or 0.0:.6g}",
               "zero": "0", "indicated": "a positive limit or +∞ (not shown rigorously)"}.get(
                   self.status, "unknown")
        if self.a.detail == "exact":
            how = "exact leading terms"
        elif self.a.detail == "rigorous":
            how = "Taylor coefficients and remainders enclosed in arb"
        else:
            how = f"leading orders fitted to {_DPS}-digit values at λ = 1e-16, 1e-24, 1e-32"
        if self.a.detail == "rigorous" and self.status == "zero":
            return f"{self.detail} (orders shown exactly, coefficients in arb), so r_i → 0 along the ray"
        if self.a.detail == "rigorous":
            p = self.a.order
            bt = f"o(λ^{p})" if self.status == "infinite" else f"c'·λ^{p}"
            out = f"a_i ~ c·λ^{p} with c > 0, |b_i| = {bt} ({how}), so r_i → {lim} along the ray"
        else:
            out = f"a_i ~ {self.a.text()}, |b_i| ~ {self.b.text()} ({how}), so r_i → {lim} along the ray"
        if self.bound is not None:
            low = ("b_i ≡ 0 < a_i, r_i = +∞," if self.bound == float("inf") else
                   f"r_i ≥ {self.bound:.6g}")
            out += f"; rigorously {low} for every λ ∈ (0, {self.lam0:.3g}] ({self.detail})"
        return out


class _Ray:
    """The quantities ``exprs`` (features of ``model``) on ``x* + λ(ψ − x*)`` in mpmath."""

    def __init__(self, model: Model, exprs: Mapping[str, sp.Expr], hist: History):
        self.model = model
        feats = model.features
        num = {k: model.numeric(e) for k, e in exprs.items()}
        used = set().union(*(e.free_symbols for e in num.values()))
        self.syms = [s for s in feats.symbols() if s in used]
        self.fns = {k: sp.lambdify(self.syms, e, modules="mpmath") for k, e in num.items()}
        self.index = {s: j for j, s in enumerate(model.states)}
        self.hist = hist
        # the exact equilibrium: a float x* is off by ~10⁻¹⁶, and the ray must end at x* itself
        self.centre = [model.numeric(e) for sub in model.subsystems for e in sub.equilibrium]
        self._c: list[mpmath.mpf] = []
        self.integrals = {}
        #: every integrand polynomial in θ and the states: one Gauss–Legendre rule is exact
        self.polynomial, self.degree = True, 0
        for s in self.syms:
            f = feats.feature(s)
            if isinstance(f, IntegralFeature | DoubleIntegralFeature):
                q, a, b = integral_spec(f)
                q = model.numeric(q)
                st = [x for x in model.state_symbols if x in q.free_symbols]
                cols = [model.state_symbols.index(x) for x in st]
                self.integrals[s] = (sp.lambdify([*st, THETA], q, modules="mpmath"), cols, a, b)
                if self.polynomial and q.is_polynomial(THETA, *st):
                    self.degree = max(self.degree, int(sp.Poly(q, THETA, *st).total_degree()))
                else:
                    self.polynomial = False

    def _point(self, j: int, theta: float, lam) -> mpmath.mpf:
        c = self._c[j]
        return c + lam * (_point_mp(self.hist, theta, j) - c)

    def _integral(self, sym, lam, nodes) -> mpmath.mpf:
        fn, cols, a, b = self.integrals[sym]
        h = self.hist
        e = h.edges
        total = mpmath.mpf(0)
        cs = [self._c[j] for j in cols]
        for k in range(e.size - 1):
            lo, hi = max(float(e[k]), a), min(float(e[k + 1]), b)
            if hi <= lo:
                continue
            ek, ek1 = mpmath.mpf(float(e[k])), mpmath.mpf(float(e[k + 1]))
            L = [mpmath.mpf(float(h.left[0, j, k])) for j in cols]
            R = [mpmath.mpf(float(h.right[0, j, k])) for j in cols]
            mlo, mhi = mpmath.mpf(lo), mpmath.mpf(hi)
            half, mid = (mhi - mlo) / 2, (mhi + mlo) / 2
            acc = mpmath.mpf(0)
            for x, w in nodes:
                t = mid + half * x
                s = (t - ek) / (ek1 - ek)
                vals = [c + lam * (L[i] * (1 - s) + R[i] * s - c) for i, c in enumerate(cs)]
                acc += w * fn(*vals, t)
            total += half * acc
        return total

    def values(self, lam: float, dps: int, degree: int) -> dict[str, mpmath.mpf]:
        with mpmath.workdps(dps):
            self._c = [mpmath.mpf(sp.N(c, dps + 10)) for c in self.centre]
            lm = mpmath.mpf(lam)
            nodes = _nodes(degree, mpmath.mp.prec)
            vals = []
            for s in self.syms:
                f = self.model.features.feature(s)
                if isinstance(f, StateFeature):
                    vals.append(self._point(self.index[f.state], 0.0, lm))
                elif isinstance(f, DelayFeature):
                    vals.append(self._point(self.index[f.state], -float(f.tau), lm))
                else:
                    vals.append(self._integral(s, lm, nodes))
            return {k: mpmath.mpf(fn(*vals)) for k, fn in self.fns.items()}


_NODE_CACHE: dict[tuple[int, int], list] = {}


def _nodes(degree: int, prec: int) -> list:
    """Gauss–Legendre nodes and weights on [−1, 1] (``3·2^(degree−1)`` of them), cached."""
    key = (degree, prec)
    if key not in _NODE_CACHE:
        _NODE_CACHE[key] = mpmath.calculus.quadrature.GaussLegendre(mpmath.mp).calc_nodes(degree, prec)
    return _NODE_CACHE[key]


def _rule_for(total_degree: int) -> int:
    """The smallest rule of :func:`_nodes` exact for polynomials of ``total_degree``."""
    d = 1
    while 2 * 3 * 2 ** (d - 1) - 1 < total_degree:
        d += 1
    return d


def _order(ratio: mpmath.mpf, step: float) -> float:
    return float(mpmath.log(abs(ratio)) / mpmath.log(step))


def _power(lam: float, p: Fraction) -> mpmath.mpf:
    return mpmath.mpf(lam) ** (mpmath.mpf(p.numerator) / p.denominator)


def _leading(rules: Sequence[Sequence[mpmath.mpf]], precise: mpmath.mpf) -> Leading:
    """The leading order from values at :data:`RAY_LAMBDAS` (one row per quadrature rule of
    :data:`_RULES`) and the last value of the last rule in :data:`_EXTRA` more digits."""
    last = rules[-1][-1]
    tiny = mpmath.mpf(10) ** -30
    if last == 0 and precise == 0:
        return Leading("zero")
    if abs(precise) <= tiny * abs(last):  # 40 more digits took 30 off: an exact cancellation
        return Leading("zero")
    if last == 0 or abs(last - precise) > mpmath.mpf(10) ** -20 * abs(precise):
        return Leading("unknown", detail=f"not settled at {_DPS} digits")
    orders = []
    for row in rules:
        if any(x == 0 for x in row) or len({mpmath.sign(x) for x in row}) != 1:
            return Leading("unknown", detail="changes sign or vanishes along the ray")
        orders += [_order(row[k + 1] / row[k], RAY_LAMBDAS[k + 1] / RAY_LAMBDAS[k])
                   for k in range(len(row) - 1)]
    p = Fraction(orders[-1]).limit_denominator(_MAX_DEN)
    if any(abs(o - float(p)) > _ORDER_TOL for o in orders):
        return Leading("unknown", detail="not a power law: orders " + ", ".join(f"{o:.4g}" for o in orders))
    coefs = [row[-1] / _power(RAY_LAMBDAS[-1], p) for row in rules]
    if any(abs(c - coefs[-1]) > _COEF_TOL * abs(coefs[-1]) for c in coefs):
        return Leading("unknown", detail="the quadrature rules disagree on the coefficient")
    return Leading("power", float(coefs[-1]), p)


def _exact_leading(expr: sp.Expr, lam: sp.Symbol, half: bool = False) -> Leading:
    """The leading term of a rational function of ``λ`` with exact coefficients (``half``: of
    the square root of ``expr``)."""
    num, den = sp.fraction(sp.together(expr))
    pn, pd = sp.Poly(sp.expand(num), lam), sp.Poly(sp.expand(den), lam)
    if pn.is_zero:
        return Leading("zero", detail="exact")
    on = min(m[0] for m in pn.monoms())
    od = min(m[0] for m in pd.monoms())
    cn, cd = pn.coeff_monomial(lam ** on), pd.coeff_monomial(lam ** od)
    # The lowest monomial is the leading term only if its coefficient is provably nonzero: a
    # constant like log 6 − log 2 − log 3 is 0 but not structurally, and its float is noise
    # (a false positive limit).  strict evalf raises when 30 digits cannot separate it from 0.
    for coef in (cn, cd):
        if not coef.is_Rational:
            try:
                sp.N(coef, 30, strict=True)
            except sp.PrecisionExhausted as exc:
                raise ValueError("a leading coefficient is not shown nonzero") from exc
    c = cn / cd
    order = Fraction(on - od)
    if half:
        order, c = order / 2, sp.sqrt(c)
    return Leading("power", float(sp.N(c, 30, strict=True)), order, "exact")


def _exact_limit(model: Model, a: sp.Expr, bnorm: sp.Expr, hist: History) -> RayLimit | None:
    """The limit along the ray in exact arithmetic, where ``a_i`` and ``|b_i|²`` are rational
    functions of point values (no integral): the ray's point values are ``x* + λ(ψ − x*)`` with
    ``ψ``'s floats read as the rationals they are, so both are rational functions of ``λ``."""
    feats = model.features
    an, b2 = model.numeric(a), sp.expand(model.numeric(bnorm) ** 2)
    syms = [x for x in feats.symbols() if x in an.free_symbols | b2.free_symbols]
    if any(not isinstance(feats.feature(x), StateFeature | DelayFeature) for x in syms):
        return None
    if not (an.is_rational_function(*syms) and b2.is_rational_function(*syms)):
        return None
    centre = [model.numeric(e) for sub in model.subsystems for e in sub.equilibrium]
    index = {st: j for j, st in enumerate(model.states)}
    lam = sp.Symbol("lambda", positive=True)
    subs = {}
    for x in syms:
        f = feats.feature(x)
        theta = 0.0 if isinstance(f, StateFeature) else -float(f.tau)
        j = index[f.state]
        v = sp.Rational(float(hist.value_at(theta)[0, j]))
        subs[x] = centre[j] + lam * (v - centre[j])
    try:
        la = _exact_leading(an.xreplace(subs), lam)
        lb = _exact_leading(b2.xreplace(subs), lam, half=True)
    except (sp.PolynomialError, sp.GeneratorsNeeded, ValueError, TypeError):
        return None
    return _combine(la, lb)


def _combine(la: Leading, lb: Leading) -> RayLimit:
    if la.kind == "zero" or (la.kind == "power" and la.coef is not None and la.coef < 0):
        return RayLimit("zero", 0.0, la, lb)
    if la.kind == "unknown" or lb.kind == "unknown":
        return RayLimit("unknown", None, la, lb)
    if lb.kind == "zero":
        return RayLimit("infinite", float("inf"), la, lb)
    assert la.order is not None and lb.order is not None and la.coef is not None and lb.coef is not None
    if la.order < lb.order:
        return RayLimit("infinite", float("inf"), la, lb)
    if la.order == lb.order:
        return RayLimit("positive", la.coef / abs(lb.coef), la, lb)
    return RayLimit("zero", 0.0, la, lb)


def ray_limit(model: Model, a: sp.Expr, bnorm: sp.Expr, hist: History) -> RayLimit:
    """``lim_{λ→0⁺} r_i`` along ``x* + λ(ψ − x*)``, ``ψ = hist`` (one history; module docstring;
    ``x*`` the model's exact equilibrium): exact where :func:`_exact_limit` applies, else from
    the leading orders of 140-digit evaluations."""
    exact = _exact_limit(model, a, bnorm, hist)
    if exact is not None:
        return exact
    rb = ray_bound(model, a, bnorm, hist)
    if rb is not None:
        la = Leading("power", None, Fraction(rb.order_a), "rigorous")
        if rb.status == "zero":  # shown by exact orders: r_i → 0 along this ray
            return RayLimit("zero", 0.0, la, Leading("unknown", detail=rb.detail), detail=rb.detail)
        # |b_i| is read at a_i's order (RayLimit.text states it as c'·λ^p or o(λ^p))
        lim = rb.limit if rb.limit is not None else float("inf")
        return RayLimit("infinite" if lim == float("inf") else "positive", lim, la, la,
                        rb.epsilon, rb.lam0, rb.detail)
    fitted = _fitted_limit(model, a, bnorm, hist)
    if fitted.status in ("infinite", "positive"):  # a fit is evidence, not a proof
        return replace(fitted, status="indicated")
    return fitted


def _fitted_limit(model: Model, a: sp.Expr, bnorm: sp.Expr, hist: History) -> RayLimit:
    """The limit from the leading orders of 140-digit evaluations (module docstring)."""
    ray = _Ray(model, {"a": a, "b": bnorm}, hist)
    rows: dict[str, list[list[mpmath.mpf]]] = {"a": [], "b": []}
    rules = (_rule_for(ray.degree),) if ray.polynomial else _RULES
    for degree in rules:
        got = [ray.values(lam, _DPS, degree) for lam in RAY_LAMBDAS]
        for k, row in rows.items():
            row.append([g[k] for g in got])
    precise = ray.values(RAY_LAMBDAS[-1], _DPS + _EXTRA, rules[-1])
    with mpmath.workdps(_DPS + _EXTRA):
        la, lb = _leading(rows["a"], precise["a"]), _leading(rows["b"], precise["b"])
    return _combine(la, lb)


@dataclass(frozen=True)
class FamilyVerdict:
    """What the rays of a few shell histories say about Def. 5 (:func:`dscp_family`).

    ``falsified``: along the ray of ``candidates[index]`` the effort tends to ``limit`` (> 0 or
    +∞) and that history re-evaluates with ``r_i > epsilon`` (``reevaluation``), so for this ε no
    δ works; otherwise ``reason`` says what each ray showed."""

    falsified: bool
    reason: str
    #: some ray's limit is > 0 or +∞, not confirmed on its history: never a pass either
    blocked: bool = False
    limit: RayLimit | None = None
    epsilon: float | None = None
    index: int | None = None
    reevaluation: Reevaluation | None = None


def dscp_family(model: Model, a: sp.Expr, bnorm: sp.Expr, scale: sp.Expr, candidates: Sequence[History],
                settings: CheckSettings) -> FamilyVerdict:
    """Def. 5 falsified only along a family ``φ_λ → x*`` on which ``r_i ≥ ε`` is shown: the ray
    of a candidate whose leading orders give ``lim r_i > 0`` (:func:`ray_limit`), with the
    candidate itself re-evaluated independently (40 digits) above ``ε = lim/2`` (1 for +∞)."""
    said, blocked = [], False
    for i, h in enumerate(candidates):
        try:
            lim = ray_limit(model, a, bnorm, h)
        except (ArithmeticError, ValueError, TypeError) as exc:
            said.append(f"ray {i + 1}: not evaluated ({type(exc).__name__}: {exc})"[:200])
            continue
        if lim.status == "indicated":
            blocked = True
            said.append(f"ray {i + 1}: {lim.text()}; a numerical fit neither falsifies nor passes")
            continue
        if lim.status not in ("infinite", "positive"):
            said.append(f"ray {i + 1}: {lim.text()}")
            continue
        if lim.bound is not None:  # rigorous on λ ∈ (0, lam0]: its end member is re-evaluated
            # the ε of the exact path where the bound allows it (lim/2, or 1 for +∞)
            half = 1.0 if lim.status == "infinite" else 0.5 * float(lim.value or 0.0)
            eps = min(half, lim.bound)
            centre = [float(model.numeric(e)) for sub in model.subsystems for e in sub.equilibrium]
            if lim.lam0 is not None and lim.lam0 != 1.0:  # λ0 = 1 is ψ itself, as it was read
                h = scaled_about(h, centre, float(lim.lam0))
        else:
            eps = 1.0 if lim.status == "infinite" else 0.5 * float(lim.value or 0.0)
        margin, sc = dscp_epsilon_margin(eps, a, bnorm, scale)
        # relative tolerance only: the terms are ~‖φ − x*‖² ≪ abs_tol in the small shells
        re = reevaluate(model, margin, sc, h, replace(settings, abs_tol=0.0))
        if re.violated:
            return FamilyVerdict(True, lim.text(), limit=lim, epsilon=eps, index=i, reevaluation=re)
        blocked = True
        said.append(f"ray {i + 1}: {lim.text()}, but its history was not confirmed above ε = {eps:.3g} "
                    f"({re.detail})")
    return FamilyVerdict(False, "; ".join(said) or "no history to follow", blocked)
