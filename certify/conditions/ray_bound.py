"""A rigorous lower bound of the min-norm effort along a ray, for Def. 5 (``dscp[i]``).

Along ``φ_μ = x* + (μ/κ)(ψ − x*)`` (``κ`` a power of 2 near ``‖ψ − x*‖``, so that the
direction ``d = (ψ − x*)/κ`` is of size 1) every feature of a piecewise-linear history ``ψ`` is
a closed-form function of ``μ``: a point value is ``x*_j + μ d_j`` (``ψ``'s floats read as the
rationals they are, ``x*`` exact), and an integral ``∫ q(φ(θ), θ) dθ`` whose integrand is a
polynomial in the states (with coefficients sympy integrates in closed form over θ: polynomials,
``e^{cθ}`` …) is, piece by piece, an exact polynomial in ``μ``.  So
``a_i(μ)`` and ``|b_i|²(μ)`` are sympy expressions in one variable, analytic at ``μ = 0`` for
the heads the series evaluator expands (``sqrt`` of a positive quantity, ``sin``, ``exp`` …).

*Taylor with remainder.*  Let ``p`` be the order of ``a_i`` at ``0``: its Taylor coefficients
``c_0 … c_{p−1}`` are exactly ``0`` and ``c_p`` is enclosed by arb away from 0.  The
coefficients come from truncated Taylor arithmetic in arb (:mod:`certify.prove._series`) on the
features' exact polynomials in ``μ``: a ball that excludes 0 settles a sign, and only a ball
that holds 0 asks sympy whether the coefficient is exactly 0 (at ``μ = 0`` the ray is the
equilibrium history, the same for every ray).  With ``M_a ≥ sup_{[0, μ0]} |a_i^{(p+1)}|/(p+1)!``
(coefficient ``p + 1`` of the series expanded at the ball ``[0, μ0]``, which encloses it at
every point of the interval), Lagrange's remainder gives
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

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import sympy as sp
from flint import arb, arb_series, ctx

from certify.model.features import THETA, DelayFeature, DoubleIntegralFeature, IntegralFeature, StateFeature
from certify.model.system import Model
from certify.numeric.history import History, integral_spec
from certify.prove._series import SeriesUnsupported, compile_series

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


class _Ray:
    """The features read by ``exprs`` along ``x* + (μ/κ)(ψ − x*)`` (module docstring): each an
    exact sympy polynomial in :data:`_MU`, expanded as Taylor series in arb on demand."""

    def __init__(self, model: Model, exprs: list[sp.Expr], hist: History, kappa: sp.Rational):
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
            cols = [model.state_symbols.index(sym) for sym in st]
            polys = {c: sp.Poly(poly, *st, THETA) for c, poly in weights.items()}
            total = sp.Integer(0)
            for k in range(len(e) - 1):
                lo, hi = max(e[k], _rational(a)), min(e[k + 1], _rational(b))
                if hi <= lo:
                    continue
                # on the piece ψ_j = L + (R − L)(θ − e_k)/w, so the ray's value is
                # c + μ(L − (R − L)e_k/w − c)/κ + θμ(R − L)/(wκ)
                w = e[k + 1] - e[k]
                lin = []
                for j in cols:
                    L, R = _rational(hist.left[0, j, k]), _rational(hist.right[0, j, k])
                    lin.append((centre[j], (L - (R - L) * e[k] / w - centre[j]) / kappa,
                                (R - L) / (w * kappa)))
                for c, P in polys.items():
                    total += _integral(_compose(P, lin), c, lo, hi)
            subs[x] = total
        self.subs = subs
        self.symbols = list(subs)
        #: the features at μ = 0 (the equilibrium history), exactly
        self.at_zero = {x: v.xreplace({_MU: sp.Integer(0)}) for x, v in subs.items()}
        self._series = [compile_series(v, [_MU]) for v in subs.values()]
        self._closed: dict[sp.Expr, list[sp.Expr]] = {}

    def inputs(self, at: arb, n: int) -> list[arb_series]:
        """Each feature's Taylor series of length ``n`` at ``μ`` (any ``μ`` in the ball ``at``)."""
        mu = arb_series([at, arb(1)], prec=n)
        out = []
        for f in self._series:
            s = f([mu])
            if s is None:
                raise _NotDecided("a feature along the ray has no finite enclosure")
            out.append(s)
        return out

    def taylor(self, expr: sp.Expr) -> Callable[[arb, int], list[arb] | None]:
        """``f(at, n)``: the first ``n`` Taylor coefficients of ``expr`` along the ray, each
        enclosing ``expr^{(k)}(μ)/k!`` at every ``μ`` of the ball ``at`` (``None``: not analytic
        there).  Compiled over the features, whose series are composed; where ``expr`` has a
        non-analytic head (``|·|``, min, max), which the ray may remove (``|μd| = μ|d|`` for
        ``μ ≥ 0``), over ``μ`` on its closed form instead (:class:`SeriesUnsupported` if it
        stays)."""
        closed: list = []

        def on_closed_form(at: arb, n: int) -> list[arb] | None:
            if not closed:  # SeriesUnsupported if a non-analytic head stays
                closed.append(compile_series(self._derivatives(expr)[0], [_MU]))
            return closed[0].coefficients([arb_series([at, arb(1)], prec=n)])

        try:
            f = compile_series(expr, self.symbols)
        except SeriesUnsupported:
            return on_closed_form

        def composed(at: arb, n: int) -> list[arb] | None:
            out = f.coefficients(self.inputs(at, n))
            if out is not None:
                return out
            # not analytic through the features (√ of a feature that is 0 at μ = 0, 0·0⁻¹) may
            # still be along the ray, where the closed form has cancelled μ
            try:
                return on_closed_form(at, n)
            except SeriesUnsupported:
                return None

        return composed

    def _derivatives(self, expr: sp.Expr) -> list[sp.Expr]:
        return self._closed.setdefault(expr, [expr.xreplace(self.subs)])

    def exactly_zero(self, expr: sp.Expr, k: int) -> bool:
        """Whether the ``k``-th Taylor coefficient of ``expr`` along the ray at ``μ = 0`` is
        exactly 0 (sympy, at the exact point)."""
        if k == 0:
            z = _zero_at(expr, frozenset(self.at_zero.items()))
            if z is not None:
                return z
        ds = self._derivatives(expr)
        while len(ds) <= k:
            ds.append(sp.diff(ds[-1], _MU))
        at0 = ds[k].xreplace({_MU: sp.Integer(0)})
        return at0 == 0 or sp.expand(at0) == 0


@functools.lru_cache(maxsize=64)
def _zero_at(expr: sp.Expr, point: frozenset) -> bool | None:
    """``expr`` at the features' exact values ``point`` is exactly 0 (the same for every ray:
    at ``μ = 0`` each ray is the equilibrium history); None where it is undefined there (0/0:
    the closed form along the ray decides)."""
    v = expr.xreplace(dict(point))
    if v.has(sp.nan, sp.zoo, sp.oo, -sp.oo):
        return None
    return v == 0 or sp.expand(v) == 0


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


_RING, _TH, _RMU = sp.ring("theta, mu", sp.QQ)


def _compose(P: sp.Poly, lin: list[tuple[sp.Expr, sp.Expr, sp.Expr]]) -> sp.Poly:
    """``P(l_1, …, l_m, θ)`` as a polynomial in ``(θ, μ)``, ``P`` over the states and θ and
    ``l_j = c_j + α_j μ + β_j θμ`` given as ``(c_j, α_j, β_j)`` — by polynomial arithmetic over
    ℚ where every coefficient is rational (a sympy substitution and expansion costs a hundred
    times more), else by sympy."""
    gens = (THETA, _MU)
    if (P.domain.is_QQ or P.domain.is_ZZ) and all(v.is_Rational for t in lin for v in t):
        q = sp.QQ.from_sympy
        L = [q(c) + q(al) * _RMU + q(be) * _TH * _RMU for c, al, be in lin] + [_TH]
        powers: dict[tuple[int, int], object] = {}

        def power(i: int, m: int):
            if (i, m) not in powers:
                powers[(i, m)] = L[i] if m == 1 else power(i, m - 1) * L[i]
            return powers[(i, m)]

        out = _RING.zero
        for monom, coeff in P.rep.to_dict().items():
            term = _RING(sp.QQ.convert_from(coeff, P.domain))
            for i, m in enumerate(monom):
                if m:
                    term = term * power(i, m)
            out += term
        return sp.Poly.from_dict(dict(out), *gens, domain=sp.QQ)
    rep = {sym: c + al * _MU + be * THETA * _MU for sym, (c, al, be) in zip(P.gens[:-1], lin)}
    return sp.Poly(P.as_expr().xreplace(rep), *gens)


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


def _coefficients(f: Callable[[arb, int], list[arb] | None], at: arb, n: int) -> list[arb]:
    """``f(at, n)`` (:meth:`_Ray.taylor`); :class:`_NotDecided` where it is not analytic."""
    out = f(at, n)
    if out is None:
        raise _NotDecided(f"no finite Taylor enclosure on μ ∈ [{float(at.lower()):g}, {float(at.upper()):g}]")
    return out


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
    old, cap = ctx.prec, ctx.cap
    # the series must be as long as asked: arb_series stops at flint's global cap
    ctx.prec, ctx.cap = _PREC, max(cap, 2 * _MAX_ORDER + 4)
    try:
        an, b2 = model.numeric(a), sp.expand(model.numeric(bnorm) ** 2)
        ray = _Ray(model, [an, b2], hist, kappa)
        return _bound(ray, an, b2, float(kappa))
    except (_NotDecided, SeriesUnsupported, sp.PolynomialError, TypeError, ValueError, ZeroDivisionError):
        return None
    finally:
        ctx.prec, ctx.cap = old, cap


def _bound(ray: _Ray, an: sp.Expr, b2: sp.Expr, kappa: float) -> RayBound | None:
    fa, fb = ray.taylor(an), ray.taylor(b2)
    origin = arb(0)
    ca = _coefficients(fa, origin, _MAX_ORDER + 1)
    p = None
    for k, c in enumerate(ca):
        if c < 0:
            return RayBound("zero", k, None, detail=f"a_i ~ c·λ^{k} with c < 0 (arb): r_i = 0 near x*")
        if c > 0:
            p, cp = k, c.lower()
            break
        # the ball holds 0: only an exact 0 lets the search go on to the next order
        if not ray.exactly_zero(an, k):
            raise _NotDecided(f"the sign of a_i's coefficient of μ^{k} is not shown")
    if p is None:
        raise _NotDecided(f"a_i has no nonzero Taylor coefficient up to μ^{_MAX_ORDER}")
    cb = _coefficients(fb, origin, 2 * p + 1)
    for k in range(2 * p):
        if cb[k] > 0:  # |b_i|² ~ μ^k with k < 2p: |b_i| ≫ a_i
            return RayBound("zero", p, k, detail=f"a_i ~ λ^{p} and |b_i|² ~ λ^{k}, below λ^{2 * p} (arb)")
        if not ray.exactly_zero(b2, k):
            raise _NotDecided(f"|b_i|²'s coefficient of μ^{k} is not shown to be 0")
    cb_hi = max(cb[2 * p].upper(), arb(0))  # exact points: a certain comparison
    mu0 = kappa
    for _ in range(_HALVINGS):
        # the ball [0, μ0]: its coefficients p+1 (of a_i) and 2p+1 (of |b_i|²) bound the
        # Lagrange remainders on the whole interval
        at = arb(mu0 / 2, mu0 / 2)
        try:
            ra = _coefficients(fa, at, p + 2)[p + 1]
            rb = _coefficients(fb, at, 2 * p + 2)[2 * p + 1]
        except _NotDecided:
            mu0 /= 2
            continue
        # exact points (``upper()``/``lower()`` of the balls) compare with certainty
        ma, mb = abs(ra).upper(), abs(rb).upper()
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
