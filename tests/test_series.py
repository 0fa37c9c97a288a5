"""Rigorous Taylor series (certify.prove._series) against sympy's exact derivatives, and the ray
bound's polynomial composition against sympy's substitution."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from flint import arb, arb_series, ctx
from hypothesis import given, settings
from hypothesis import strategies as st

from certify.conditions.ray_bound import _MU, _compose, ray_bound
from certify.conditions.registry import conditions_for
from certify.model.features import THETA
from certify.model.loader import loads_model
from certify.numeric.history import History
from certify.prove._series import SeriesUnsupported, compile_series

x, y = sp.symbols("x y")

#: analytic expressions of x and y on the box the strategies draw from (x, y in [0.2, 0.8])
EXPRS = [
    sp.sin(x) * sp.exp(y) - x ** 3 / (1 + y ** 2),
    sp.sqrt(x ** 2 + y) + sp.log(1 + x * y),
    sp.tanh(x - y) + sp.asinh(2 * x) + sp.atan(y),
    x ** sp.Rational(3, 2) * sp.cos(y) + (x + y) ** sp.Rational(-1, 2),
    sp.asin(x / 2) + sp.acos(y / 2) + sp.tan(x * y) + sp.cosh(x) * sp.sinh(y),
    x ** y + sp.pi * sp.E * x,
]

rationals = st.fractions(min_value=sp.Rational(1, 5), max_value=sp.Rational(4, 5), max_denominator=64)


def _ball(v) -> arb:
    return arb(sp.Rational(v).p) / sp.Rational(v).q


@settings(max_examples=25, deadline=None)
@given(k=st.integers(0, len(EXPRS) - 1), x0=rationals, y0=rationals, dx=rationals, dy=rationals)
def test_point_coefficients_enclose_the_exact_derivatives(k, x0, y0, dx, dy):
    """Along x = x0 + t·dx, y = y0 + t·dy, coefficient j at t = 0 encloses f^{(j)}(0)/j!."""
    e = EXPRS[k]
    t = sp.Symbol("t")
    along = e.xreplace({x: x0 + t * dx, y: y0 + t * dy})
    n = 4
    with ctx.workprec(200):
        inputs = [arb_series([_ball(x0), _ball(dx)], prec=n), arb_series([_ball(y0), _ball(dy)], prec=n)]
        got = compile_series(e, [x, y]).coefficients(inputs)
        assert got is not None
        d = along
        for j in range(n):
            exact = sp.N(d.xreplace({t: 0}) / math.factorial(j), 60)
            assert got[j].contains(arb(str(exact))) or abs(got[j] - arb(str(exact))) < arb(10) ** -55, (e, j)
            d = sp.diff(d, t)


@settings(max_examples=15, deadline=None)
@given(k=st.integers(0, len(EXPRS) - 1), x0=rationals, y0=rationals, s=st.floats(0.0, 1.0))
def test_ball_coefficients_enclose_the_derivatives_everywhere_on_the_ball(k, x0, y0, s):
    """Expanded at the ball t ∈ [0, 1/8], coefficient j holds f^{(j)}(ξ)/j! at every ξ there."""
    e = EXPRS[k]
    t = sp.Symbol("t")
    along = e.xreplace({x: x0 + t / 2, y: y0 - t / 3})
    n = 3
    with ctx.workprec(120):
        ball = arb(1 / 16, 1 / 16)
        inputs = [arb_series([_ball(x0) + ball / 2, arb(1) / 2], prec=n),
                  arb_series([_ball(y0) - ball / 3, -arb(1) / 3], prec=n)]
        got = compile_series(e, [x, y]).coefficients(inputs)
        assert got is not None
        xi = sp.Rational(s).limit_denominator(1000) / 8
        d = along
        for j in range(n):
            exact = sp.N(d.xreplace({t: xi}) / math.factorial(j), 40)
            assert got[j].lower() <= arb(str(exact)) + arb(10) ** -35
            assert arb(str(exact)) - arb(10) ** -35 <= got[j].upper()
            d = sp.diff(d, t)


def test_not_analytic_on_the_ball_is_none_and_non_analytic_heads_are_refused():
    f = compile_series(sp.sqrt(x), [x])
    assert f([arb_series([arb(0), arb(1)], prec=3)]) is None  # sqrt at 0: no Taylor series
    assert f([arb_series([arb("0.5 +/- 0.6"), arb(1)], prec=3)]) is None
    assert compile_series(sp.log(x), [x])([arb_series([arb(-1), arb(1)], prec=2)]) is None
    assert compile_series(1 / x, [x])([arb_series([arb("0 +/- 0.1"), arb(1)], prec=2)]) is None
    for bad in (sp.Abs(x), sp.Max(x, 1), sp.atan2(x, 1), sp.Symbol("z") * x):
        with pytest.raises(SeriesUnsupported):
            compile_series(bad, [x])


def test_a_polynomial_has_exact_zero_coefficients_past_its_degree():
    c = compile_series(3 * x ** 2 + 1, [x]).coefficients([arb_series([arb(2), arb(1)], prec=6)])
    assert c is not None and [float(v) for v in c] == [13.0, 12.0, 3.0, 0.0, 0.0, 0.0]


affine = st.tuples(*(st.fractions(-3, 3, max_denominator=16) for _ in range(3)))


@settings(max_examples=40, deadline=None)
@given(coeffs=st.lists(st.integers(-5, 5), min_size=6, max_size=6), l1=affine, l2=affine)
def test_compose_is_the_substitution(coeffs, l1, l2):
    """P(l_1, l_2, θ) by arithmetic over ℚ equals sympy's substitution and expansion."""
    a, b = sp.symbols("a b")
    monos = [a ** 2, a * b, b * THETA, THETA ** 2 * a, b ** 3, sp.Integer(1)]
    P = sp.Poly(sum(c * m for c, m in zip(coeffs, monos)), a, b, THETA)
    lin = [tuple(sp.Rational(v) for v in l) for l in (l1, l2)]
    rep = {s: c + al * _MU + be * THETA * _MU for s, (c, al, be) in zip((a, b), lin)}
    want = sp.Poly(sp.expand(P.as_expr().xreplace(rep)), THETA, _MU)
    assert sp.expand(_compose(P, lin).as_expr() - want.as_expr()) == 0
    irrational = [(sp.sqrt(2), lin[0][1], lin[0][2]), lin[1]]  # the sympy fallback
    rep[a] = sp.sqrt(2) + lin[0][1] * _MU + lin[0][2] * THETA * _MU
    assert sp.expand(_compose(P, irrational).as_expr() - P.as_expr().xreplace(rep)) == 0


_RAY_MODEL = '''format = "certify/1"
[model]
name = "ray"
delay_bound = 1.0
[[subsystem]]
name = "s1"
states = ["x"]
inputs = ["u"]
f = ["{f}"]
g = [["x"]]
region = [[-1.0, 1.0]]
[[lyapunov]]
subsystem = "s1"
V1 = "x**2"
rho = "s"
'''


@pytest.mark.parametrize("f", ["x + x*sqrt(x**2 + delay(x, 0.5)**2)",  # √ of a feature sum that is 0 at x*
                               "x + x**2*sin(x)/(x + delay(x, 0.5))"])  # 0·0⁻¹ through the features
def test_ray_bound_falls_back_to_the_closed_form_where_the_features_are_not_analytic(f):
    """Composed through the features these are not analytic at μ = 0; along the ray μ cancels
    (√(μ²d²) = μ|d|, x²/(x + y) = μ·c): the bound must still be found, and hold."""
    m = loads_model(_RAY_MODEL.format(f=f))
    c = next(c for c in conditions_for(m) if c.id.startswith("dscp"))
    v = np.array([[0.3, 0.5, 0.7]])
    h = History(np.linspace(-1.0, 0.0, 3), v[None, :, :-1], v[None, :, 1:])
    rb = ray_bound(m, c.a, c.bnorm, h)
    assert rb is not None and rb.status == "bounded" and rb.order_a == 2
    assert 0 < rb.epsilon <= rb.limit == pytest.approx(1.5)
