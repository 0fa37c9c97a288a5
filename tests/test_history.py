"""History batches, samplers and feature evaluation (certify.numeric.history)."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import integrate

from certify.errors import UsageError
from certify.model.features import THETA, IntegralFeature
from certify.model.loader import loads_model
from certify.numeric.history import (
    FAMILIES,
    History,
    default_edges,
    evaluate_features,
    region_box,
    sample_histories,
)

MODEL = """
format = "certify/1"
[model]
name = "h"
delay_bound = 1.0
[[subsystem]]
name = "p"
states = ["x", "y"]
f = ["-x + delay(y, 0.3)", "-y"]
region = [[-1, 2], [-3, 0.5]]
[[lyapunov]]
subsystem = "p"
V1 = "x**2 + y**2"
V2 = "integral(theta*x**3, -1, -0.25) + integral(sin(x)*y, -0.6, 0) + double_integral(x**2 + sin(y), 0.8)"
"""


@pytest.fixture(scope="module")
def model():
    return loads_model(MODEL, "h.toml")


def _hist() -> History:
    edges = np.array([-1.0, -0.5, 0.0])
    left = np.array([[[1.0, 3.0]], [[0.0, 0.0]]])  # (B=2, n=1, P=2)
    right = np.array([[[2.0, 5.0]], [[1.0, -1.0]]])
    return History(edges, left, right, {-0.25: np.array([[7.0], [8.0]])})


def test_history_validation() -> None:
    e, L = np.array([-1.0, 0.0]), np.zeros((1, 1, 1))
    with pytest.raises(UsageError, match="end at 0"):
        History(np.array([-1.0, -0.1]), L, L)
    with pytest.raises(UsageError, match="strictly increasing"):
        History(np.array([-1.0, -1.0, 0.0]), np.zeros((1, 1, 2)), np.zeros((1, 1, 2)))
    with pytest.raises(UsageError, match="shape"):
        History(e, L, np.zeros((1, 1, 2)))
    with pytest.raises(UsageError, match="shape"):
        History(e, np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(UsageError, match="point values"):
        History(e, L, L, {-2.0: np.zeros((1, 1))})
    with pytest.raises(UsageError, match="point values"):
        History(e, L, L, {-0.5: np.zeros((2, 1))})


def test_value_at_edges_jumps_and_points() -> None:
    h = _hist()
    assert h.value_at(-0.75)[:, 0].tolist() == [1.5, 0.5]  # inside piece 0
    # At the jump θ = -0.5 the value is right-continuous (start of piece 1): the
    # convention the D⁺ of an integral limit needs (its right derivative reads φ(b+)).
    assert h.value_at(-0.5)[:, 0].tolist() == [3.0, 0.0]
    assert h.value_at(-1.0)[:, 0].tolist() == [1.0, 0.0]
    assert h.value_at(0.0)[:, 0].tolist() == [5.0, -1.0]  # φ(0): end of the last piece
    assert h.value_at(-0.25)[:, 0].tolist() == [7.0, 8.0]  # point value overrides the piece
    assert h[1].value_at(-0.25)[:, 0].tolist() == [8.0]


def test_sup_norm() -> None:
    h = _hist()
    assert h.sup_norm().tolist() == [7.0, 8.0]  # the point values dominate
    h2 = History(h.edges, h.left, h.right)
    assert h2.sup_norm().tolist() == [5.0, 1.0]
    assert h2.sup_norm(np.array([1.0])).tolist() == [4.0, 2.0]


@pytest.mark.parametrize("family", [*FAMILIES, "mixed"])
def test_samplers_stay_in_the_box_and_are_reproducible(model, family: str) -> None:
    lo, hi = region_box(model)
    h = sample_histories(model, 300, np.random.default_rng(7), family=family)
    assert h.batch == 300
    for arr in (h.left, h.right, *h.points.values()):
        axis = (slice(None), slice(None)) + (None,) * (arr.ndim - 2)
        assert np.all(arr >= lo[axis[1:]] if arr.ndim == 2 else arr >= lo[None, :, None])
        assert np.all(arr <= hi[None, :] if arr.ndim == 2 else arr <= hi[None, :, None])
    _, vals = h.grid(5)
    assert np.all(vals >= lo[None, :, None] - 1e-12) and np.all(vals <= hi[None, :, None] + 1e-12)
    h2 = sample_histories(model, 300, np.random.default_rng(7), family=family)
    assert np.array_equal(h.left, h2.left) and np.array_equal(h.right, h2.right)
    assert h.points.keys() == h2.points.keys()
    h3 = sample_histories(model, 300, np.random.default_rng(8), family=family)
    assert not np.array_equal(h.left, h3.left)
    with pytest.raises(UsageError, match="family"):
        sample_histories(model, 3, np.random.default_rng(0), family="bogus")


def test_default_edges_contain_every_feature_instant(model) -> None:
    e = default_edges(model)
    for t in model.features.instants():
        assert np.min(np.abs(e - float(t))) < 1e-12


def _exact_integral(h: History, b_idx: int, q, a: float, b: float) -> float:
    """∫_a^b q(x(θ), y(θ), θ) dθ for polynomial q, exactly, piece by piece (numpy polynomials)."""
    P = np.polynomial.Polynomial
    total = 0.0
    for k in range(h.edges.size - 1):
        lo, hi = max(h.edges[k], a), min(h.edges[k + 1], b)
        if hi <= lo:
            continue
        ek, ek1 = h.edges[k], h.edges[k + 1]
        th = P([0.0, 1.0])
        lin = [P([h.left[b_idx, j, k] - (h.right[b_idx, j, k] - h.left[b_idx, j, k]) * ek / (ek1 - ek),
                  (h.right[b_idx, j, k] - h.left[b_idx, j, k]) / (ek1 - ek)]) for j in range(h.n)]
        anti = q(*lin, th).integ()
        total += anti(hi) - anti(lo)
    return total


def test_quadrature_is_exact_for_polynomials_on_piecewise_linear_histories(model) -> None:
    ft = model.features
    x, y = ft.states["x"], ft.states["y"]
    h = sample_histories(model, 20, np.random.default_rng(3), family="piecewise-linear")
    # degree 5 = 2·3 − 1: exact with 3 nodes; also with the default 6
    I = ft.integral(THETA**2 * x**2 * y, sp.Rational(-7, 10), sp.Rational(-1, 10))
    for nodes in (3, 6):
        got = evaluate_features(model, h, [I], nodes=nodes)[0]
        want = [_exact_integral(h, b, lambda x, y, t: t**2 * x**2 * y, -0.7, -0.1) for b in range(20)]
        # 1e-10: the reference's monomial-basis rounding is ~1e-12; a non-exact rule is ~1e-4
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)
    one = evaluate_features(model, h, [I], nodes=1)[0]  # degree 1 only: must be visibly off
    assert np.max(np.abs(one - want)) > 1e-6
    # The V2 term θ·x³ on [-1, -0.25] (degree 4)
    I2 = next(s for s in ft.symbols() if "theta*x**3" in str(s))
    got = evaluate_features(model, h, [I2], nodes=3)[0]
    want = [_exact_integral(h, b, lambda x, y, t: t * x**3, -1, -0.25) for b in range(20)]
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)


def test_non_polynomial_integrand_converges_under_refinement(model) -> None:
    ft = model.features
    I = next(s for s in ft.symbols() if "y*sin(x)" in str(s))
    h = sample_histories(model, 10, np.random.default_rng(4), family="smooth")
    coarse = evaluate_features(model, h, [I], nodes=2)[0]
    fine = evaluate_features(model, h, [I], nodes=8, subdivide=8)[0]
    finer = evaluate_features(model, h, [I], nodes=10, subdivide=16)[0]
    assert np.max(np.abs(fine - finer)) < 1e-12
    assert np.max(np.abs(coarse - finer)) > 1e-9  # nodes=2 is genuinely not exact here


def test_double_integral_fubini_vs_nested_quadrature(model) -> None:
    ft = model.features
    D = next(s for s in ft.symbols() if str(s).startswith("∫∫"))
    tau = float(ft.feature(D).tau)
    h = sample_histories(model, 2, np.random.default_rng(5), family="piecewise-linear")
    got = evaluate_features(model, h, [D], nodes=8, subdivide=4)[0]
    pts = [e for e in h.edges if -tau < e < 0]
    for b in range(1):  # one history: the nested quad costs seconds per history
        hb = History(h.edges, h.left[b:b + 1], h.right[b:b + 1])

        def q(th: float, hb=hb) -> float:
            xv, yv = hb.value_at(th)[0]
            return xv**2 + np.sin(yv)

        def inner(s: float, q=q) -> float:
            return integrate.quad(q, s, 0.0, points=[p for p in pts if p > s] or None,
                                  epsabs=1e-12, epsrel=1e-12)[0]

        want = integrate.quad(inner, -tau, 0.0, points=pts, epsabs=1e-11, epsrel=1e-11)[0]
        assert abs(got[b] - want) < 1e-9, (got[b], want)


def test_point_features_read_point_values_and_edges(model) -> None:
    ft = model.features
    d = ft.delay("y", sp.Rational(3, 10))
    h = sample_histories(model, 50, np.random.default_rng(6), family="spikes")
    got = evaluate_features(model, h, [d, ft.states["x"]])
    np.testing.assert_array_equal(got[0], h.points[-0.3][:, 1])
    assert -0.3 in h.points
    np.testing.assert_array_equal(got[1], h.value_at(0.0)[:, 0])
    # piecewise-linear histories: -0.3 is an edge, and the value there is the start of
    # the piece to its right
    h2 = sample_histories(model, 5, np.random.default_rng(6), family="piecewise-linear")
    k = int(np.argmin(np.abs(h2.edges + 0.3)))
    np.testing.assert_array_equal(evaluate_features(model, h2, [d])[0], h2.left[:, 1, k])


# ---------------------------------------------------------------- moment quadrature
_COEFFS = (sp.Integer(1), sp.Rational(-3, 2), THETA, THETA**2 - 1, sp.exp(sp.Rational(3, 2) * THETA),
           sp.cos(2 * THETA), 1 / (2 - THETA))


@st.composite
def _poly_integrands(draw):
    x, y = sp.symbols("x y", real=True)
    d = draw(st.integers(1, 4))  # a form of one degree (mixed degrees keep the node rule)
    terms = draw(st.lists(st.tuples(st.integers(0, d), st.sampled_from(_COEFFS)), min_size=1, max_size=4))
    q = sum((c * x**i * y**(d - i) for i, c in terms), sp.Integer(0))
    return q if q.free_symbols & {x, y} else x * y**(d - 1)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(q=_poly_integrands(), nodes=st.integers(2, 8), subdivide=st.integers(1, 3),
       a=st.sampled_from([-1.0, -0.7, -0.25]), b=st.sampled_from([-0.1, 0.0]),
       seed=st.integers(0, 2**32 - 1))
def test_moment_quadrature_is_the_gauss_rule_on_state_polynomials(q, nodes, subdivide, a, b, seed) -> None:
    """A form in the states with θ coefficients is integrated by moments of the same Gauss rule:
    the same number as interpolating every state at every node, up to rounding."""
    from certify.numeric.compile import integrand_function
    from certify.numeric.history import _gauss, _PolyIntegrand, _quadrature

    m = loads_model(MODEL.replace("integral(theta*x**3, -1, -0.25)", f"integral({sp.sstr(q)}, {a}, {b})"))
    fq = next(f for f in m.features._by_symbol.values()
              if isinstance(f, IntegralFeature) and (float(f.a), float(f.b)) == (a, b))
    hist = sample_histories(m, 300, np.random.default_rng(seed))
    fn = integrand_function(m, fq.integrand)
    poly = _PolyIntegrand.of(m, fq.integrand, fn.states)
    assert poly is not None
    x, w = _gauss(nodes)
    idx = [m.states.index(s) for s in fn.states]
    by_nodes = _quadrature(fn, hist, float(fq.a), float(fq.b), x, w, subdivide, idx)
    by_moments = poly.integrate(hist, float(fq.a), float(fq.b), x, w, subdivide, idx)
    # |values| ≤ 3 on the region, degree ≤ 4, ≤ 4 terms: rounding of either sum is ≪ 1e-11
    np.testing.assert_allclose(by_moments, by_nodes, rtol=1e-13, atol=1e-11)


def test_non_polynomial_integrands_keep_the_node_quadrature(model) -> None:
    """sin(x)·y is not a state polynomial: no moment plan, and the value is still the Gauss rule."""
    from certify.numeric.history import _PolyIntegrand

    x, y = model.state_symbols
    assert _PolyIntegrand.of(model, sp.sin(x) * y, ("x", "y")) is None
    assert _PolyIntegrand.of(model, x**5, ("x",)) is None  # above POLY_DEGREE: nodes are cheaper
    assert _PolyIntegrand.of(model, THETA * x**3, ("x",)) is not None
    assert _PolyIntegrand.of(model, (x - sp.Rational(3, 4)) ** 2, ("x",)) is None  # mixed degrees


def test_integrals_next_to_an_offset_centre_keep_their_digits() -> None:
    """∫ (x − c)² on histories within 1e-8 of c ≠ 0 (the robots' V_i2 next to x*): expanded into
    x² − 2cx + c² by moments it lost every digit; the value must match the exact integral."""
    m = loads_model(MODEL.replace("integral(theta*x**3, -1, -0.25)", "integral((x - 0.75)**2, -1, 0)"))
    fsym = next(s for s, f in m.features._by_symbol.items()
                if isinstance(f, IntegralFeature) and float(f.a) == -1.0 and float(f.b) == 0.0)
    e = default_edges(m)
    rng = np.random.default_rng(0)
    dev = 1e-8 * rng.uniform(-1, 1, (50, 2, e.size))
    L = np.empty((50, 2, e.size - 1))
    L[:] = 0.0
    L[:, 0] = 0.75 + dev[:, 0, :-1]
    R = L.copy()
    R[:, 0] = 0.75 + dev[:, 0, 1:]
    hist = History(e, L, R)
    got = evaluate_features(m, hist, [fsym])[0]
    # exact: ∫ over each piece of the square of a linear function of the stored deviations
    # (x − 0.75 is exact in floating point next to 0.75: Sterbenz)
    d0, d1 = L[:, 0] - 0.75, R[:, 0] - 0.75
    exact = (np.diff(e) * (d0**2 + d0 * d1 + d1**2) / 3).sum(axis=1)
    # the node rule interpolates absolute values next to 0.75: ulp(0.75)/1e-8 ≈ 1e-8 relative
    # is its own floor (4e-9 here); the expanded moments were off by a factor ~8
    np.testing.assert_allclose(got, exact, rtol=1e-6)
