"""Falsification in feature space (search.feature_space): known answers and a property test.

The achievable set of one weighted integral ``I = ∫_{-1}^0 w(θ) x(θ)² dθ`` over PC histories
with values in ``[-1, 1]`` is the interval ``[∫ min(w, 0), ∫ max(w, 0)]`` (pointwise: ``x² ∈ [0, 1]``
times ``w``).  With ``w = 1 − (1 + c)·tri((θ − t0)/wd)`` — a triangle of half-width ``wd`` dipping to
``−c`` — ``w < 0`` on ``|θ − t0| < L = wd·c/(1 + c)``, so

    ∫ min(w, 0) = 2 ∫_0^L (−c + (1 + c) u / wd) du = −c L = −wd c² / (1 + c),
    ∫ max(w, 0) = ∫ w − ∫ min(w, 0) = 1 − (1 + c) wd + wd c² / (1 + c).

A margin ``m = f(x(0)) + g(I)`` separates, so its minimum over the achievable set is the sum of
two one-dimensional minima: the exact answer the search must reach.  Random histories of 16
linear pieces put almost no mass in a window of width ~10⁻³ and never reach ``I < 0``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import certify
from certify.numeric.history import evaluate_features
from certify.search.feature_space import FeatureSpace


def _window_model(c: float, wd: float, t0: float):
    return certify.loads_model(f'''
format = "certify/1"
[model]
name = "window"
delay_bound = 1.0
[parameters]
c = {c!r}
wd = {wd!r}
t0 = {t0!r}
[[subsystem]]
name = "s1"
states = ["x"]
inputs = []
f = ["-x"]
g = []
region = [[-1.0, 1.0]]
[[lyapunov]]
subsystem = "s1"
V1 = "x**2"
V2 = "integral((1 - (1 + c)*max(0, 1 - abs(theta - t0)/wd))*x**2, -1, 0)"
rho = "s"
''')


def _range(c: float, wd: float) -> tuple[float, float]:
    lo = -wd * c**2 / (1 + c)
    return lo, 1 - (1 + c) * wd - lo


def _min_quadratic(a2: float, a1: float, lo: float, hi: float) -> float:
    """min of a2 t² + a1 t on [lo, hi]."""
    ts = [lo, hi] + ([-a1 / (2 * a2)] if a2 > 0 and lo < -a1 / (2 * a2) < hi else [])
    return min(a2 * t * t + a1 * t for t in ts)


def test_support_function_of_a_narrow_window_is_the_closed_form():
    c, wd = 3.0, 1e-3
    fs = FeatureSpace(_window_model(c, wd, -0.37), None)
    lo, hi = _range(c, wd)
    e = np.ones(1)
    assert -fs.support(-e) == pytest.approx(lo, rel=1e-4)
    assert fs.support(e) == pytest.approx(hi, rel=1e-4)
    assert fs.finest < wd / 10  # the window was resolved, not averaged


@settings(max_examples=12, deadline=None)
@given(c=st.floats(0.5, 5.0), log_wd=st.floats(-3.3, -2.0), t0=st.floats(-0.9, -0.1),
       a=st.lists(st.floats(-3, 3), min_size=4, max_size=4), seed=st.integers(0, 2**16))
def test_search_reaches_the_minimum_over_the_achievable_set(c, log_wd, t0, a, seed):
    wd = 10.0**log_wd
    model = _window_model(c, wd, t0)
    fs = FeatureSpace(model, None)
    (px,), (ki,) = fs.point_rows, fs.integral_rows
    lo, hi = _range(c, wd)
    scale = 1.0 / (hi - lo)  # I's range is ~1: weigh its terms so both parts matter
    a2x, a1x, a2i, a1i = a

    def margin(F):
        x0, integral = F[px], F[ki] * scale
        return a2x * x0**2 + a1x * x0 + a2i * integral**2 + a1i * integral

    exact = _min_quadratic(a2x, a1x, -1.0, 1.0) + _min_quadratic(a2i, a1i, lo * scale, hi * scale)
    res = fs.minimise(margin, np.random.default_rng(seed))
    tol = 1e-4 * (1 + sum(abs(v) for v in a))
    assert res.margin == pytest.approx(exact, abs=tol)
    # the minimiser is realised by a concrete PC history with (nearly) those features
    hist = fs.realize(res)
    got = margin(evaluate_features(model, hist, fs.symbols, nodes=8))[0]
    assert got == pytest.approx(exact, abs=10 * tol)
