"""A rigorous lower bound of the min-norm effort along a ray, for Def. 5 (``dscp[i]``).

Along ``φ_μ = x* + (μ/κ)(ψ − x*)`` (``κ`` a power of 2 near ``‖ψ − x*‖``, so that the
direction ``d = (ψ − x*)/κ`` is of size 1) every feature of a piecewise-linear history ``ψ`` is
a closed-form function of ``μ``: a point value is ``x*_j + μ d_j`` (``ψ``'s floats read as the
rationals they are, ``x*`` exact), and an integral ``∫ q(φ(θ), θ) dθ`` whose integrand is a
polynomial in the states (with coefficients sympy integrates in closed form over θ: polynomials,
``e^{cθ}`` …) is, piece by piece, an exact polynomial in ``μ``.  So
``a_i(μ)`` and ``|b_i|²(μ)`` are sympy expressions in one variable, analytic at ``μ = 0`` for
the heads the interval evaluator knows (``sqrt`` of a positive quantity, ``sin``, ``exp`` …).

*Taylor with remainder.*  Let ``p`` be the order of ``a_i`` at ``0``: its Taylor coefficients
``c_0 … c_{p−1}`` are exactly ``0`` (sympy, at the exact point) and ``c_p`` is enclosed by arb
away from 0.  With ``M_a ≥ sup_{[0, μ0]} |a_i^{(p+1)}|/(p+1)!`` (an arb enclosure of the
derivative over the whole interval), Lagrange's remainder gives
``a_i(μ) ≥ μ^p (c_p − M_a μ0)`` on ``(0, μ0]``.  If ``|b_i|²``'s coefficients below ``2p`` are
exactly 0 and ``M_b ≥ sup |(|b_i|²)^{(2p+1)}|/(2p+1)!``, then
``|b_i|²(μ) ≤ μ^{2p} (c^b_{2p} + M_b μ0)``, so

    r_i(φ_μ) = max(a_i, 0)/|b_i| ≥ ε := (c_p − M_a μ0)/√(c^b_{2p} + M_b μ0) > 0

for *every* ``μ ∈ (0, μ0]`` (``+∞`` where ``b_i = 0``): a family ``φ_μ → x*`` on which the
effort stays above ``ε`` — Def. 5 fails, with ``ε`` shown rigorously.  ``μ0`` is halved from
``κ`` (the ray's end at ``ψ``) until ``c_p − M_a μ0 ≥ c_p/2``.  Conversely ``c_p < 0`` shows
``r_i = 0`` near ``x*`` along the ray, and a nonzero coefficient of ``|b_i|²`` below ``2p``
shows ``r_i → 0`` (both exact orders).  Anything else — an integrand that is not polynomial,
a coefficient sympy cannot show to be zero, an enclosure that is not finite — is ``None``:
the caller falls back to a numerical fit that never falsifies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import sympy as sp
from flint import arb, ctx

from certify.errors import UsageError
from certify.model.features import THETA, DelayFeature, DoubleIntegralFeature, IntegralFeature, StateFeature
from certify.model.system import Model
from certify.numeric.history import History, integral_spec
from certify.prove._arb_eval import compile_interval

__all__ = ["RayBound", "ray_bound"]

#: highest order of ``a_i`` looked for at ``μ = 0``
_MAX_ORDER = 4
#: working precision of the enclosures (bits): the ray's terms cancel to ``μ^p``
_PREC = 320
_HALVINGS = 200
_MU = sp.Symbol("mu", positive=True)


@dataclass(frozen=True)
class RayBound:
    """``status``: ``"bounded"`` (``r_i ≥ epsilon`` on ``μ ∈ (0, mu0]``, i.e. on
    ``x* + λ(ψ − x*)`` for ``λ ∈ (0, lam0]``), ``"zero"`` (``r_i → 0`` along the ray, exact
    orders); ``order_a``/``order_b2`` the orders shown, ``limit`` ``c_p/√c^b_{2p}`` (``inf``
    when ``|b_i|²`` vanishes to higher order)."""

    status: str
    order_a: int
    order_b2: int | None
    epsilon: float | None = None
    lam0: float | None = None
    limit: float | None = None
    detail: str = ""


class _NotDecided(Exception):
    pass


def _rational(x: float) -> sp.Rational:
    return sp.Rational(float(x))


def _closed_form(model: Model, exprs: list[sp.Expr], hist: History, kappa: sp.Rational) -> list[sp.Expr]:
    """``exprs`` on ``x* + (μ/κ)(ψ − x*)`` as functions of :data:`_MU` (module docstring)."""
    feats = model.features
    centre = [model.numeric(e) for sub in model.subsystems for e in sub.equilibrium]
    index = {st: j for j, st in enumerate(model.states)}
    used = set().union(*(e.free_symbols for e in exprs))
    subs: dict[sp.Symbol, sp.Expr] = {}
    e = [_rational(v) for v in hist.edges]
    for x in (s for s in feats.symbols() if s in used):
        f = feats.feature(x)
        if isinstance(f, StateFeature | DelayFeature):
            theta = 0.0 if isinstance(f, StateFeature) else -float(f.tau)
            j = index[f.state]
            v = _rational(hist.value_at(theta)[0, j])
            subs[x] = centre[j] + _MU * (v - centre[j]) / kappa
            continue
        if not isinstance(f, IntegralFeature | DoubleIntegralFeature):
            raise _NotDecided(f"feature {x} is neither a point value nor an integral")
        q, a, b = integral_spec(f)
        q = model.numeric(q)
        st = [s for s in model.state_symbols if s in q.free_symbols]
        weights = _weights(q, st)
        if weights is None:
            raise _NotDecided(f"the integrand of {x} is not Σ e^(cθ)·(polynomial in θ and the states)")
        total = sp.Integer(0)
        for k in range(len(e) - 1):
            lo, hi = max(e[k], _rational(a)), min(e[k + 1], _rational(b))
            if hi <= lo:
                continue
            s = (THETA - e[k]) / (e[k + 1] - e[k])
            rep = {}
            for sym in st:
                j = model.state_symbols.index(sym)
                L, R = _rational(hist.left[0, j, k]), _rational(hist.right[0, j, k])
                rep[sym] = centre[j] + _MU * (L * (1 - s) + R * s - centre[j]) / kappa
            for c, poly in weights.items():
                total += _integral(sp.Poly(poly.xreplace(rep), THETA, _MU), c, lo, hi)
        subs[x] = total
    return [sp.sympify(ex).xreplace(subs) for ex in exprs]


def _weights(q: sp.Expr, states: list[sp.Symbol]) -> dict[sp.Expr, sp.Expr] | None:
    """``q = Σ_c e^{cθ} P_c(θ, states)`` with ``P_c`` polynomial, as ``{c: P_c}``, or None."""
    out: dict[sp.Expr, sp.Expr] = {}
    for term in sp.Add.make_args(sp.expand(q)):
        c, rest = sp.Integer(0), sp.Integer(1)
        for f in sp.Mul.make_args(term):
            if isinstance(f, sp.exp) and f.args[0].is_polynomial(THETA) and sp.degree(f.args[0], THETA) <= 1:
                arg = sp.expand(f.args[0])
                slope = arg.coeff(THETA, 1)
                c += sp.Rational(slope) if isinstance(slope, sp.Float) else slope
                rest *= sp.exp(arg - slope * THETA)
            elif f.is_polynomial(THETA, *states):
                rest *= f
            else:
                return None
        out[c] = out.get(c, sp.Integer(0)) + rest
    return out


def _integral(P: sp.Poly, c: sp.Expr, lo: sp.Expr, hi: sp.Expr) -> sp.Expr:
    """``∫_lo^hi e^{cθ} P(θ, μ) dθ`` as a polynomial in ``μ``: for ``c ≠ 0`` the antiderivative
    is ``e^{cθ} Σ_j (−1)^j ∂_θ^j P/c^{j+1}``."""
    if c == 0:
        A = P.integrate(THETA)
        return (A.eval(THETA, hi) - A.eval(THETA, lo)).as_expr()
    acc, d, sign = None, P, 1
    for j in range(P.degree(THETA) + 1):
        term = d * (sp.Integer(sign) / c ** (j + 1))
        acc = term if acc is None else acc + term
        d, sign = d.diff(THETA), -sign
    assert acc is not None
    return (sp.exp(c * hi) * acc.eval(THETA, hi).as_expr()
            - sp.exp(c * lo) * acc.eval(THETA, lo).as_expr())


def _enclose(expr: sp.Expr, lo: float, hi: float) -> tuple[arb, arb]:
    try:
        f = compile_interval(expr, [_MU])
    except UsageError as exc:
        raise _NotDecided(f"a head the interval evaluator lacks ({exc})") from exc
    if not f.smooth:
        raise _NotDecided("a non-analytic head (Abs, Min/Max, atan2, …) along the ray")
    v = f([(arb(lo), arb(hi))])
    if v is None:
        raise _NotDecided(f"no finite enclosure on μ ∈ [{lo:g}, {hi:g}]")
    return v


def _coefficient(d: sp.Expr, k: int) -> tuple[bool, arb, arb]:
    """(exactly zero, lower, upper) of the Taylor coefficient ``d(0)/k!`` (``d`` the k-th
    derivative)."""
    at0 = d.xreplace({_MU: sp.Integer(0)})
    if at0 == 0 or sp.expand(at0) == 0:
        return True, arb(0), arb(0)
    lo, hi = _enclose(d, 0.0, 0.0)
    f = arb(math.factorial(k))
    return False, (lo / f).lower(), (hi / f).upper()


def ray_bound(model: Model, a: sp.Expr, bnorm: sp.Expr, hist: History) -> RayBound | None:
    """The rigorous bound of the module docstring along ``x* + λ(ψ − x*)``, ``ψ = hist`` (one
    history), or ``None`` where it does not apply."""
    centre = [float(model.numeric(e)) for sub in model.subsystems for e in sub.equilibrium]
    dev = max(max(abs(float(v) - c) for v, c in zip(hist.value_at(0.0)[0], centre)),
              float(max((abs(hist.left[0] - [[c] for c in centre])).max(),
                        (abs(hist.right[0] - [[c] for c in centre])).max())))
    if not (dev > 0 and math.isfinite(dev)):
        return None
    kappa = sp.Rational(2) ** math.frexp(dev)[1]
    old = ctx.prec
    ctx.prec = _PREC
    try:
        an, b2 = _closed_form(model, [model.numeric(a), sp.expand(model.numeric(bnorm) ** 2)], hist, kappa)
        return _bound(an, b2, float(kappa))
    except (_NotDecided, sp.PolynomialError, TypeError, ValueError, ZeroDivisionError):
        return None
    finally:
        ctx.prec = old


def _bound(an: sp.Expr, b2: sp.Expr, kappa: float) -> RayBound | None:
    da = [an]
    p = None
    for k in range(_MAX_ORDER + 1):
        if k:
            da.append(sp.diff(da[-1], _MU))
        zero, lo, hi = _coefficient(da[k], k)
        if zero:
            continue
        if hi < 0:
            return RayBound("zero", k, None, detail=f"a_i ~ c·λ^{k} with c < 0 (arb): r_i = 0 near x*")
        if not lo > 0:
            raise _NotDecided(f"the sign of a_i's coefficient of μ^{k} is not shown")
        p, cp = k, lo
        break
    if p is None:
        raise _NotDecided(f"a_i has no nonzero Taylor coefficient up to μ^{_MAX_ORDER}")
    db = [b2]
    for k in range(2 * p + 1):
        if k:
            db.append(sp.diff(db[-1], _MU))
        if k < 2 * p:
            zero, lo, hi = _coefficient(db[k], k)
            if zero:
                continue
            if lo > 0:  # |b_i|² ~ μ^k with k < 2p: |b_i| ≫ a_i
                return RayBound("zero", p, k, detail=f"a_i ~ λ^{p} and |b_i|² ~ λ^{k}, below λ^{2 * p} (arb)")
            raise _NotDecided(f"|b_i|²'s coefficient of μ^{k} is not shown to be 0")
    _, _, cb_hi = _coefficient(db[2 * p], 2 * p)
    cb_hi = max(cb_hi, arb(0))  # exact points: a certain comparison
    ra = sp.diff(da[p], _MU)  # a^{(p+1)}
    rb = sp.diff(db[2 * p], _MU)  # (|b|²)^{(2p+1)}
    fa, fb = arb(math.factorial(p + 1)), arb(math.factorial(2 * p + 1))
    mu0 = kappa
    for _ in range(_HALVINGS):
        try:
            lo, hi = _enclose(ra, 0.0, mu0)
            blo, bhi = _enclose(rb, 0.0, mu0)
        except _NotDecided:
            mu0 /= 2
            continue
        # exact points (``upper()``/``lower()`` of the balls) compare with certainty
        ma = (max(abs(lo.lower()), abs(hi.upper())) / fa).upper()
        mb = (max(abs(blo.lower()), abs(bhi.upper())) / fb).upper()
        num = (cp - ma * arb(mu0)).lower()
        if num >= cp / 2:
            den = (cb_hi + mb * arb(mu0)).upper()
            eps = (num / den.sqrt()).lower() if den > 0 else None
            lim = float(cp / cb_hi.sqrt()) if cb_hi > 0 else math.inf
            return RayBound("bounded", p, 2 * p, float(eps) if eps is not None else math.inf,
                            mu0 / kappa, lim,
                            f"a_i ≥ λ^{p}(c − Mλ) and |b_i|² ≤ λ^{2 * p}(c_b + M_b λ) there, c > 0, "
                            "with Lagrange remainders M, M_b enclosed in arb")
        mu0 /= 2
    raise _NotDecided("the remainder does not shrink below the leading coefficient")
