"""The 40-digit evaluation of the re-evaluation (certify.conditions.reeval._eval_mp): arb's
enclosure where it knows every head, sympy's Floats otherwise, against sympy's evalf."""

from __future__ import annotations

from types import SimpleNamespace

import mpmath
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from certify.conditions.reeval import _arb_function, _eval_mp

x, y, k = sp.symbols("x y k")
MODEL = SimpleNamespace(values={k: sp.Rational(7, 3)})

EXPRS = [
    k * x ** 2 - 2 * x * y + sp.sqrt(1 + y ** 2),
    sp.sin(x) * sp.cos(y) / (2 + x ** 2) + sp.exp(-k * y),
    sp.Abs(x - y) + sp.Max(x, y) - sp.Min(x, 0) + sp.atan2(y, 3 + x),
    sp.log(1 + x ** 2) * sp.tanh(y) + (1 + y ** 2) ** sp.Rational(-3, 2),
]

reals = st.floats(-3, 3, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(i=st.integers(0, len(EXPRS) - 1), a=reals, b=reals)
def test_agrees_with_sympy_to_the_digits_asked(i, a, b):
    e = EXPRS[i]
    assert _arb_function(e, frozenset(MODEL.values.items())) is not None  # the arb path
    with mpmath.workdps(40):
        vals = {x: mpmath.mpf(a) / 7, y: mpmath.mpf(b) / 3}
        got = _eval_mp(e, MODEL, vals, 40)
        ref = sp.N(e.xreplace(MODEL.values).xreplace({x: sp.Rational(a) / 7, y: sp.Rational(b) / 3}), 60)
        assert abs(got - mpmath.mpf(str(ref))) <= mpmath.mpf(10) ** -36 * (1 + abs(got))


def test_undefined_and_missing_values_are_nan():
    with mpmath.workdps(40):
        one = {x: mpmath.mpf(1), y: mpmath.mpf(-1)}
        assert mpmath.isnan(_eval_mp(sp.sqrt(y), MODEL, one, 40))  # not real
        assert mpmath.isnan(_eval_mp(1 / (x - 1), MODEL, one, 40))  # division by 0
        assert mpmath.isnan(_eval_mp(sp.log(x - 1), MODEL, one, 40))
        assert mpmath.isnan(_eval_mp(x + y + sp.Symbol("z"), MODEL, one, 40))  # no value for z
        assert mpmath.isnan(_eval_mp(x, MODEL, {x: mpmath.mpf("inf")}, 40))


def test_a_head_arb_lacks_goes_through_sympy():
    e = sp.Piecewise((x, x > 0), (-2 * x, True)) + sp.floor(y)
    assert _arb_function(e, frozenset(MODEL.values.items())) is None
    with mpmath.workdps(40):
        assert _eval_mp(e, MODEL, {x: mpmath.mpf(-1), y: mpmath.mpf("2.5")}, 40) == 4


def test_exact_zero_keeps_its_sign_digits():
    """On the constraint set a residual is ~0: reported as the tiny number it is, not as nan."""
    with mpmath.workdps(40):
        third = mpmath.mpf(1) / 3
        r = _eval_mp(3 * x - 1, MODEL, {x: third}, 40)
        assert abs(r) < mpmath.mpf(10) ** -38


def test_a_parameter_at_a_domain_edge_is_read_exactly():
    """k = 1/3 is no binary number: its enclosure makes 3k − 1 straddle 0, where the exact value
    is 0 and √(3k − 1)·x is defined — the sympy path, with k exact, says so."""
    edge = SimpleNamespace(values={k: sp.Rational(1, 3)})
    with mpmath.workdps(40):
        assert _eval_mp(sp.sqrt(3 * k - 1) * x + x, edge, {x: mpmath.mpf(2)}, 40) == 2


def test_cancellation_is_nan_not_digits_and_a_tiny_straddle_is_zero():
    """(x + B)² − B² − 2Bx is x² = 1e-24 here, lost in a 30-digit cancellation: the enclosure is
    wider than the value, so the sign is unknown — nan, never a number with the wrong sign."""
    B = sp.Integer(10) ** 15
    with mpmath.workdps(40):
        vals = {x: mpmath.mpf("1e-12")}
        assert mpmath.isnan(_eval_mp((x + B) ** 2 - B ** 2 - 2 * B * x, MODEL, vals, 40))
        # sin² + cos² − 1 encloses 0 within ~1e-50 either way: 0 to 40 digits (a residual)
        assert _eval_mp(sp.sin(x) ** 2 + sp.cos(x) ** 2 - 1, MODEL, {x: mpmath.mpf(1)}, 40) == 0
        third = mpmath.mpf(1) / 3  # 3x − 1 is the exact, tiny, positive 5.7e-42: reported as such
        assert 0 < _eval_mp(3 * x - 1, MODEL, {x: third}, 40) < mpmath.mpf(10) ** -41


def test_overflow_and_unbuildable_values_are_nan():
    huge = SimpleNamespace(values={k: sp.Rational(7, 3)})
    with mpmath.workdps(40):
        assert mpmath.isnan(_eval_mp(sp.exp(x), huge, {x: mpmath.mpf("1e257")}, 40))
        assert mpmath.isnan(_eval_mp(sp.Min(y, sp.asin(k)), huge, {y: mpmath.mpf(1)}, 40))


def test_a_tiny_residual_is_its_value_not_nan():
    """Newton onto a constraint set stops at residuals ~1e-45: sin at the 40-digit π is ~1e-41,
    known to ~1e-53 — far better than 10⁻⁴⁰ absolutely, if not to 20 digits relatively."""
    with mpmath.workdps(40):
        pi40 = +mpmath.pi
        v = _eval_mp(sp.sin(x), MODEL, {x: pi40}, 40)
        with mpmath.workdps(80):
            ref = mpmath.sin(pi40)
        assert mpmath.isfinite(v) and abs(v - ref) < mpmath.mpf(10) ** -50
