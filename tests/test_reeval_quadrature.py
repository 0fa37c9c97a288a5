"""The 40-digit feature integrals of the re-evaluation (:mod:`certify.conditions.reeval`).

A polynomial integrand is integrated piece by piece by the Gauss–Legendre rule exact for its
degree; anything else by tanh–sinh.  Both must give the integral to the working precision:
checked against each other and against closed forms.
"""

from __future__ import annotations

import mpmath
import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from certify.conditions import reeval
from certify.model.features import THETA
from certify.model.system import LyapunovSpec, ModelSpec, SubsystemSpec, build_model
from certify.numeric.history import sample_histories


def _model():
    sub = SubsystemSpec("s1", ["x", "y"], ["-x", "-y"], region=[[-2, 2], [-2, 2]])
    return build_model(ModelSpec("q", 1.0, [sub], lyapunov=[LyapunovSpec("s1", "x**2 + y**2")]))


def _both(model, hist, q, a, b, monkeypatch):
    with mpmath.workdps(40):
        fast = reeval._integral_mp(model, hist, q, a, b)
        monkeypatch.setattr(reeval, "_theta_degree", lambda q, syms: None)
        slow = reeval._integral_mp(model, hist, q, a, b)
        monkeypatch.undo()
    return fast, slow


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), px=st.integers(0, 4), py=st.integers(0, 3), pt=st.integers(0, 3),
       a=st.sampled_from([-1.0, -0.75, -0.3]), b=st.sampled_from([0.0, -0.1]))
def test_gauss_legendre_agrees_with_tanh_sinh(seed, px, py, pt, a, b):
    model = _model()
    x, y = model.state_symbols
    q = (x - sp.Rational(1, 3)) ** px * (y + 2) ** py * (THETA - sp.Rational(1, 7)) ** pt + x * y
    hist = sample_histories(model, 1, np.random.default_rng(seed))
    mp = pytest.MonkeyPatch()
    fast, slow = _both(model, hist, q, a, b, mp)
    assert reeval._theta_degree(q, [x, y]) == max(px + py + pt, 2)
    assert abs(fast - slow) <= mpmath.mpf(10) ** -34 * (1 + abs(slow))


def test_polynomial_degree_picks_an_exact_rule():
    model = _model()
    x, y = model.state_symbols
    assert reeval._theta_degree(x**2 + y**2, [x, y]) == 2
    assert reeval._theta_degree(THETA**3 * x**4, [x, y]) == 7
    assert reeval._theta_degree(sp.exp(THETA) * x, [x, y]) is None
    assert reeval._theta_degree(sp.sin(x), [x, y]) is None
    assert reeval._theta_degree(1 / (1 + x), [x, y]) is None and reeval._theta_degree(x**0.5, [x, y]) is None
    assert reeval._theta_degree((x + y + THETA + 1) ** 60, [x, y]) == 60  # a bound, not expanded
    with mpmath.workdps(40):
        assert [len(reeval._gl_rule(d)) for d in (5, 11, 23)] == [3, 6, 12]
        assert reeval._gl_rule(24) is None


def test_closed_form_on_a_constant_history():
    # φ ≡ (1/2, −1) on [−1, 0]: ∫_{−1}^0 (x θ² + y) dθ = 1/6 − 1 exactly
    model = _model()
    x, y = model.state_symbols
    hist = sample_histories(model, 1, np.random.default_rng(0))
    hist.left[...] = np.array([0.5, -1.0])[None, :, None]
    hist.right[...] = np.array([0.5, -1.0])[None, :, None]
    with mpmath.workdps(40):
        got = reeval._integral_mp(model, hist, x * THETA**2 + y, -1.0, 0.0)
        assert abs(got - (mpmath.mpf(1) / 6 - 1)) <= mpmath.mpf(10) ** -38
        got = reeval._integral_mp(model, hist, sp.exp(THETA) * x, -1.0, 0.0)  # tanh–sinh
        assert abs(got - (1 - mpmath.e ** -1) / 2) <= mpmath.mpf(10) ** -38
