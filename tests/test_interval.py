"""Tests for the arb interval evaluator and the interval branch-and-bound prover (issue 8).

Known answers (closed-form ranges), true and false inequalities with their re-checked
counterexamples, a property test against mpmath at high precision, and tampered proof
files that the verifier must reject.
"""

from __future__ import annotations

import copy
import json
from fractions import Fraction as F

import mpmath
import pytest
import sympy as sp
from flint import arb, ctx, fmpq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from certify.errors import ProofFileError, UsageError
from certify.prove._arb_eval import compile_interval, exact_to_fmpq, rational_interval
from certify.prove.interval import (
    ExcludedBall,
    arb_evaluator,
    prove_positive,
    verify_interval,
)

x, y, z = sp.symbols("x y z", real=True)


def enclose(expr, box):
    """Exact-rational (lo, hi) of the enclosure of expr on box, or None."""
    syms = list(box)
    iv = compile_interval(expr, syms)([rational_interval(fmpq(*_pq(a)), fmpq(*_pq(b)))
                                       for a, b in box.values()])
    if iv is None:
        return None
    return F(str(exact_to_fmpq(iv[0]))), F(str(exact_to_fmpq(iv[1])))


def _pq(v):
    f = F(v)
    return f.numerator, f.denominator


def mp_value(expr, point, dps=60):
    """Independent re-evaluation with mpmath at `dps` digits (no arb involved)."""
    with mpmath.workdps(dps):
        f = sp.lambdify(list(point), expr, modules="mpmath")
        return f(*[mpmath.mpf(v.numerator) / v.denominator for v in map(F, point.values())])


# --------------------------------------------------------------------------- evaluator


class TestEvaluatorKnownAnswers:
    def test_even_power_is_tight_not_x_times_x(self):
        lo, hi = enclose(x**2, {x: (-1, 2)})
        assert (lo, hi) == (0, 4)  # x·x would give [-2, 4]
        lo, hi = enclose(x**4, {x: (-3, -2)})
        assert (lo, hi) == (16, 81)

    def test_odd_power_and_negative_power(self):
        assert enclose(x**3, {x: (-1, 2)}) == (-1, 8)
        assert enclose(x**-2, {x: (1, 2)}) == (F(1, 4), 1)

    def test_sqrt_at_domain_edge_keeps_lower_end_exactly_zero(self):
        assert enclose(sp.sqrt(x), {x: (0, 4)}) == (0, 2)
        assert enclose(sp.sqrt(x**2 + y**2), {x: (-3, 3), y: (-4, 4)}) == (0, 5)
        lo, hi = enclose(x ** sp.Rational(1, 3), {x: (0, 8)})
        assert lo == 0 and 2 <= hi < 2 + F(1, 10**14)

    def test_sqrt_and_log_outside_domain_are_undefined(self):
        assert enclose(sp.sqrt(x), {x: (F(-1, 10**30), 1)}) is None
        assert enclose(sp.log(x), {x: (0, 1)}) is None
        assert enclose(x ** sp.Rational(-1, 2), {x: (0, 1)}) is None
        assert enclose(sp.asin(x), {x: (0, 2)}) is None

    def test_division_by_interval_containing_zero_is_never_finite(self):
        for box in ({x: (-1, 1)}, {x: (0, 1)}, {x: (-1, 0)}):
            assert enclose(1 / x, box) is None
            assert enclose(1 + 1 / (x * x + x), box) is None
        f = arb_evaluator(3 / (x - 1), [x])
        assert not f(arb(1, 0.5)).is_finite()
        assert f(arb(3, 0.5)).is_finite()
        assert enclose(1 / x, {x: (1, 2)}) == (F(1, 2), 1)

    def test_trig_ranges_are_rigorous_and_reasonably_tight(self):
        lo, hi = enclose(sp.sin(x), {x: (0, 3)})
        assert lo <= 0 and hi == 1  # contains π/2
        lo, hi = enclose(sp.sin(x), {x: (0, 1)})
        assert lo <= 0 < hi and abs(hi - F(0.8414709848078965)) < F(1, 10**12)
        lo, hi = enclose(sp.cos(x), {x: (-1, 1)})
        assert hi == 1 and abs(lo - F(0.5403023058681398)) < F(1, 10**12)
        lo, hi = enclose(sp.sin(sp.pi * x), {x: (1, 1)})
        assert lo <= 0 <= hi and hi - lo < F(1, 10**14)
        assert enclose(sp.tan(x), {x: (1, 2)}) is None  # π/2 inside

    def test_atan2_origin_undefined_and_branch_cut_covered(self):
        assert enclose(sp.atan2(y, x), {x: (-1, 1), y: (-1, 1)}) is None
        lo, hi = enclose(sp.atan2(y, x), {x: (-2, -1), y: (-1, 1)})
        assert lo <= -F(314159, 100000) and hi >= F(314159, 100000)

    def test_abs_min_max(self):
        assert enclose(sp.Abs(x), {x: (-3, 2)}) == (0, 3)
        assert enclose(sp.Min(x, y), {x: (0, 2), y: (1, 3)}) == (0, 2)
        assert enclose(sp.Max(x, y, 1), {x: (0, 2), y: (-1, 0)}) == (1, 2)

    def test_float_constants_are_converted_exactly(self):
        # Float(0.1) is the dyadic 3602879701896397/2**55, not 1/10
        assert enclose(sp.Float(0.1) * x, {x: (1, 1)}) == (F(0.1), F(0.1))
        assert F(0.1) != F(1, 10)

    def test_nan_constant_never_gives_an_enclosure(self):
        assert enclose(x + sp.Float("nan"), {x: (0, 1)}) is None
        assert not arb_evaluator(sp.nan, [x])(arb(0)).is_finite()

    def test_unsupported_function_says_what_is_supported(self):
        with pytest.raises(UsageError, match="supported are"):
            compile_interval(sp.gamma(x), [x])
        with pytest.raises(UsageError):
            compile_interval(x + z, [x])  # z has no range


# Random expression trees over x, y: every mpmath value at points of the box must lie in
# the enclosure, and a finite enclosure means the expression is defined on the whole box.
_UNARY = [sp.sin, sp.cos, sp.exp, sp.tanh, sp.atan, sp.Abs, sp.sqrt, sp.log,
          lambda e: e**2, lambda e: e**3, lambda e: 1 / e]
_BINARY = [sp.Add, sp.Mul, lambda a, b: a - b, lambda a, b: a / b, sp.Min, sp.Max]


@st.composite
def expr_trees(draw, depth=3):
    if depth == 0 or draw(st.integers(0, 3)) == 0:
        leaf = draw(st.integers(0, 2))
        if leaf == 0:
            return x
        if leaf == 1:
            return y
        return sp.Rational(draw(st.integers(-5, 5)), draw(st.integers(1, 4)))
    if draw(st.booleans()):
        op, args = draw(st.sampled_from(_UNARY)), (draw(expr_trees(depth=depth - 1)),)
    else:
        op = draw(st.sampled_from(_BINARY))
        args = (draw(expr_trees(depth=depth - 1)), draw(expr_trees(depth=depth - 1)))
    if any(a.has(sp.nan, sp.zoo, sp.oo, -sp.oo, sp.I) for a in args):
        return args[0]  # sympy refuses e.g. Min(nan, x); keep the tree well-formed
    return op(*args)


rationals = st.fractions(min_value=-3, max_value=3, max_denominator=64)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(expr=expr_trees(), a=rationals, b=rationals, c=rationals, d=rationals,
       ts=st.lists(st.tuples(st.fractions(0, 1, max_denominator=97),
                             st.fractions(0, 1, max_denominator=97)), min_size=1, max_size=8))
def test_enclosure_contains_every_high_precision_value(expr, a, b, c, d, ts):
    (xlo, xhi), (ylo, yhi) = sorted((a, b)), sorted((c, d))
    if not expr.free_symbols <= {x, y} or expr.has(sp.zoo, sp.nan, sp.oo):
        return
    enc = enclose(expr, {x: (xlo, xhi), y: (ylo, yhi)})
    if enc is None:
        return
    lo, hi = enc
    f = sp.lambdify([x, y], expr, modules="mpmath")
    with mpmath.workdps(50):
        for tx, ty in ts:
            px, py = xlo + tx * (xhi - xlo), ylo + ty * (yhi - ylo)
            # unary + turns mpmath's lazy constants (exp(1) is sympy's E) into an mpf
            v = +mpmath.mpmathify(f(mpmath.mpf(px.numerator) / px.denominator,
                                    mpmath.mpf(py.numerator) / py.denominator))
            # finite enclosure ⇒ defined: mpmath must give a finite real number
            assert isinstance(v, mpmath.mpf) and mpmath.isfinite(v), (expr, px, py, v)
            slack = mpmath.mpf(10) ** -40 * (1 + abs(v))
            lo_m = mpmath.mpf(lo.numerator) / lo.denominator
            hi_m = mpmath.mpf(hi.numerator) / hi.denominator
            assert lo_m - slack <= v <= hi_m + slack, (expr, (px, py), v, (lo, hi))


_FUNCS = [sp.sin, sp.cos, sp.tan, sp.exp, sp.tanh, sp.atan, sp.sinh, sp.cosh, sp.Abs,
          sp.asinh, lambda e: e**2, lambda e: e**3, lambda e: e**-2, lambda e: 1 / (e - 1)]


@settings(max_examples=200, deadline=None)
@given(i=st.integers(0, len(_FUNCS) - 1),
       a=st.fractions(-8, 8, max_denominator=1000), b=st.fractions(-8, 8, max_denominator=1000))
def test_unary_enclosure_contains_values_on_a_grid(i, a, b):
    lo_x, hi_x = sorted((a, b))
    expr = _FUNCS[i](x)
    enc = enclose(expr, {x: (lo_x, hi_x)})
    if enc is None:
        return
    f = sp.lambdify([x], expr, modules="mpmath")
    with mpmath.workdps(40):
        lo_m = mpmath.mpf(enc[0].numerator) / enc[0].denominator
        hi_m = mpmath.mpf(enc[1].numerator) / enc[1].denominator
        for k in range(41):  # a grid catches interior extrema (sin/cos peaks, cosh at 0)
            px = lo_x + (hi_x - lo_x) * F(k, 40)
            v = mpmath.mpmathify(f(mpmath.mpf(px.numerator) / px.denominator))
            slack = mpmath.mpf(10) ** -30 * (1 + abs(v))
            assert lo_m - slack <= v <= hi_m + slack, (expr, px, v, enc)


# --------------------------------------------------------------------------- prover: true


def check_proved(expr, box, **kw):
    proof = prove_positive(expr, box, **kw)
    assert proof.verdict == "proved", (proof.reason, proof.stats)
    ok, why = verify_interval(proof.to_json(), expr, list(box))
    assert ok, why
    return proof


def test_two_plus_sin_positive():
    check_proved(2 + sp.sin(x), {x: (-10, 10)})


def test_reciprocal_minus_constant_positive():
    check_proved(1 / (x**2 + 1) - sp.Rational(1, 100), {x: (-9, 9)})  # 1/82 > 1/100


def test_quadratic_form_on_box_minus_ball():
    m = x**2 + y**2 - x * y
    for norm in ("inf", "2"):
        ball = ExcludedBall({x: 0, y: 0}, F(1, 10), norm=norm)
        proof = check_proved(m, {x: (-1, 1), y: (-1, 1)}, exclude_ball=ball)
        assert proof.stats["leaves_excluded"] > 0
        assert "> 1/10" in proof.statement
    # the tuple form (max-norm) is accepted as well
    check_proved(m, {x: (-1, 1), y: (-1, 1)}, exclude_ball=({x: 0, y: 0}, F(1, 10)))


def test_quadratic_form_without_the_ball_is_not_proved_strictly():
    # m(0) = 0: the strict claim is false at the origin but not *violated* (m ≥ 0), so
    # the honest answer is inconclusive, with the undecided box at the origin.
    proof = prove_positive(x**2 + y**2 - x * y, {x: (-1, 1), y: (-1, 1)}, max_boxes=3000)
    assert proof.verdict == "inconclusive"
    assert any(lo <= 0 <= hi and lo2 <= 0 <= hi2 for (lo, hi), (lo2, hi2) in proof.undecided)
    assert not verify_interval(proof.to_json(), x**2 + y**2 - x * y, [x, y])[0]


def test_nonneg_even_power():
    check_proved(x**2, {x: (-1, 1)}, nonneg=True)
    assert prove_positive(x**2, {x: (-1, 1)}, max_boxes=500).verdict == "inconclusive"


def test_robot_barrier_outside_obstacle_disc():
    h = (x - 1) ** 2 + (y - 2) ** 2 - sp.Rational(1, 4)  # DESIGN correction 7
    ball = ExcludedBall({x: 1, y: 2}, F(3, 5), norm="2")
    check_proved(h, {x: (-1, 3), y: (0, 4)}, exclude_ball=ball)
    # the reciprocal barrier B = 1/h (Def. 6) is positive there too
    check_proved(1 / h, {x: (-1, 3), y: (0, 4)}, exclude_ball=ball)
    # and 1/h − 2 > 0 is false far from the obstacle
    proof = prove_positive(1 / h - 2, {x: (-1, 3), y: (0, 4)}, exclude_ball=ball)
    assert proof.verdict == "falsified"


def test_sqrt_margin_at_domain_edge_is_proved():
    check_proved(sp.sqrt(x) + sp.Rational(1, 10), {x: (0, 1)})
    check_proved(sp.sqrt(x * y), {x: (0, 1), y: (0, 2)}, nonneg=True)


@pytest.mark.parametrize("split", ["widest", "smear"])
@pytest.mark.parametrize("centered", [True, False])
def test_every_configuration_proves_and_verifies(split, centered):
    m = sp.cos(x) + sp.cos(y) + sp.cos(x + y) + sp.Rational(31, 20)  # min 1/20 at ±2π/3
    check_proved(m, {x: (-3, 3), y: (-3, 3)}, split=split, centered=centered)


def test_centered_form_shrinks_the_cover():
    m = x**2 + y**2 - x * y
    kw = dict(exclude_ball=({x: 0, y: 0}, F(1, 10)))
    with_cf = check_proved(m, {x: (-1, 1), y: (-1, 1)}, centered=True, **kw)
    without = check_proved(m, {x: (-1, 1), y: (-1, 1)}, centered=False, **kw)
    assert with_cf.stats["by_method"]["centered"] > 0
    assert without.stats["by_method"]["centered"] == 0
    assert with_cf.stats["boxes_processed"] < without.stats["boxes_processed"]


def test_deterministic():
    m = sp.sin(x) * sp.cos(y) + sp.Rational(11, 10)
    a = prove_positive(m, {x: (-2, 2), y: (-2, 2)}).to_dict()
    b = prove_positive(m, {x: (-2, 2), y: (-2, 2)}).to_dict()
    a["stats"].pop("seconds")
    b["stats"].pop("seconds")
    assert a == b


# --------------------------------------------------------------------------- prover: false


def check_falsified(expr, box, **kw):
    proof = prove_positive(expr, box, **kw)
    assert proof.verdict == "falsified", (proof.reason, proof.stats)
    pt = {s: F(proof.counterexample["point"][str(s)]) for s in box}
    assert all(box[s][0] <= pt[s] <= box[s][1] for s in box)
    assert mp_value(expr, pt) < 0  # independent re-evaluation: mpmath, 60 digits
    ok, why = verify_interval(proof.to_json(), expr, list(box))
    assert ok, why
    return proof, pt


def test_false_reciprocal_inequality_gives_verified_counterexample():
    check_falsified(1 / (x**2 + 1) - sp.Rational(1, 100), {x: (-10, 10)})  # 1/101 < 1/100


def test_false_trig_inequality():
    check_falsified(sp.sin(x) * sp.cos(y) + sp.Rational(1, 2), {x: (-2, 2), y: (-2, 2)})


def test_unbounded_reciprocal_falsified_not_proved():
    check_falsified(1 / x + 100, {x: (-1, 1)})


def test_counterexample_respects_the_excluded_ball():
    # m < 0 only where ‖(x, y)‖₂ < 1/10; points inside the ball are no counterexample.
    m = x**2 + y**2 - sp.Rational(1, 100)
    _, pt = check_falsified(m, {x: (-1, 1), y: (-1, 1)},
                            exclude_ball=({x: 0, y: 0}, F(1, 20)))
    assert max(abs(pt[x]), abs(pt[y])) > F(1, 20)


def test_atan2_across_the_cut_is_not_wrongly_proved():
    # Planted defect: a mean-value form with atan2's finite gradient would "prove" this
    # (m(c) = π + 3.1 at the centre), but atan2 jumps to −π below the cut.
    m = sp.atan2(y, x) + sp.Rational(31, 10)
    check_falsified(m, {x: (-2, -1), y: (-1, 1)})


# --------------------------------------------------------------------------- never proves


def test_nan_never_proves():
    assert prove_positive(x + sp.Float("nan"), {x: (0, 1)}, max_boxes=50).verdict \
        == "inconclusive"
    proof = prove_positive(sp.sqrt(x) + 1, {x: (-1, 1)}, max_boxes=2000)
    assert proof.verdict == "inconclusive"  # undefined for x < 0: no proof, no fake cex


def test_budget_exhaustion_is_inconclusive():
    proof = prove_positive(x**2 + y**2 - x * y, {x: (-1, 1), y: (-1, 1)},
                           exclude_ball=({x: 0, y: 0}, F(1, 10)), max_boxes=10)
    assert proof.verdict == "inconclusive" and "max_boxes" in proof.reason
    assert not verify_interval(proof.to_json(), x**2 + y**2 - x * y, [x, y])[0]


@pytest.mark.parametrize("kw, match", [
    (dict(max_boxes=0), "max_boxes"),
    (dict(min_width=0), "min_width"),
    (dict(exclude_ball=({x: 0}, -1)), "radius"),
    (dict(exclude_ball=({z: 0}, 1)), "centre"),
    (dict(split="random"), "split"),
])
def test_arguments_are_validated(kw, match):
    with pytest.raises(UsageError, match=match):
        prove_positive(x + 2, {x: (0, 1)}, **kw)


def test_box_is_validated():
    with pytest.raises(UsageError, match="lower end"):
        prove_positive(x + 2, {x: (1, 0)})
    with pytest.raises(UsageError, match="not in the box"):
        prove_positive(x + y, {x: (0, 1)})


# --------------------------------------------------------------------------- tampering


@pytest.fixture(scope="module")
def ball_proof():
    m = x**2 + y**2 - x * y
    p = prove_positive(m, {x: (-1, 1), y: (-1, 1)}, exclude_ball=({x: 0, y: 0}, F(1, 10)))
    assert p.verdict == "proved"
    return m, p.to_dict()


def _splits(node, out):
    if "split" in node:
        out.append(node)
        for c in node["children"]:
            _splits(c, out)
    return out


def test_untampered_proof_verifies_from_json_text(ball_proof):
    m, d = ball_proof
    ok, why = verify_interval(json.dumps(d), m, [x, y])
    assert ok and "tile" in why


def test_removing_a_leaf_is_rejected(ball_proof):
    m, d = ball_proof
    t = copy.deepcopy(d)
    node = _splits(t["tree"], [])[-1]
    node["children"].pop()
    ok, why = verify_interval(t, m, [x, y])
    assert not ok and "two children" in why


def test_shifting_a_split_is_rejected(ball_proof):
    m, d = ball_proof
    t = copy.deepcopy(d)
    t["tree"]["split"]["at"] = "1/3"  # the excluded leaves no longer sit in the ball
    assert not verify_interval(t, m, [x, y])[0]
    t = copy.deepcopy(d)
    t["tree"]["split"]["at"] = "2"  # outside the box
    ok, why = verify_interval(t, m, [x, y])
    assert not ok and "strictly inside" in why


def test_marking_a_leaf_excluded_is_rejected(ball_proof):
    m, d = ball_proof
    t = copy.deepcopy(d)
    node = t["tree"]
    while "split" in node:
        node = node["children"][0]
    node.clear()
    node["leaf"] = "excluded"  # the corner box [-1, ...] is far from the ball
    ok, why = verify_interval(t, m, [x, y])
    assert not ok and "excluded" in why


def test_changing_the_expression_is_rejected(ball_proof):
    _, d = ball_proof
    other = x**2 + y**2 - 2 * x * y  # (x − y)² vanishes on the diagonal
    ok, why = verify_interval(d, other, [x, y])
    assert not ok and "expression differs" in why
    # even a file relabelled with the new expression fails: enclosures are recomputed
    t = copy.deepcopy(d)
    t["expr"] = sp.srepr(other)
    ok, why = verify_interval(t, other, [x, y])
    assert not ok and "recomputed enclosure" in why


def test_strictness_and_symbols_must_match(ball_proof):
    m, d = ball_proof
    assert verify_interval(d, m, [x, y], nonneg=False)[0]
    assert verify_interval(d, m, [x, y], nonneg=True)[0]  # strict implies non-strict
    weak = prove_positive(x**2, {x: (-1, 1)}, nonneg=True).to_dict()
    assert verify_interval(weak, x**2, [x])[0]
    assert not verify_interval(weak, x**2, [x], nonneg=False)[0]
    assert not verify_interval(d, m, [y, x])[0]
    t = copy.deepcopy(d)
    t["exclude"]["radius"] = "1/2"  # a bigger ball: the file would claim less... but
    assert verify_interval(t, m, [x, y])[0]  # ... every leaf is still in it: still valid
    t["exclude"]["radius"] = "1/20"  # a smaller ball: excluded leaves stick out
    assert not verify_interval(t, m, [x, y])[0]


def test_tampered_counterexample_is_rejected():
    m = 1 / (x**2 + 1) - sp.Rational(1, 100)
    d = prove_positive(m, {x: (-10, 10)}).to_dict()
    assert verify_interval(d, m, [x])[0]
    t = copy.deepcopy(d)
    t["counterexample"]["point"]["x"] = "0"  # m(0) = 99/100 > 0
    assert not verify_interval(t, m, [x])[0]
    t["counterexample"]["point"]["x"] = "11"  # outside the box
    ok, why = verify_interval(t, m, [x])
    assert not ok and "outside" in why


def test_not_a_proof_file_raises():
    with pytest.raises(ProofFileError):
        verify_interval("{not json", x, [x])
    with pytest.raises(ProofFileError, match="kind"):
        verify_interval({"kind": "sos"}, x, [x])


def test_verifier_does_not_depend_on_global_precision(ball_proof):
    m, d = ball_proof
    old = ctx.prec
    try:
        ctx.prec = 20
        assert verify_interval(d, m, [x, y])[0]
    finally:
        ctx.prec = old


# --------------------------------------------------------------------------- constraint g ≥ 0
# m = x² + y² is positive on the annulus-like set {x² + y² ≥ 1/4} of the box, 0 at the origin:
# with the constraint the cover may skip the disc (leaves "outside"), without it no proof.
ANNULUS = x**2 + y**2 - sp.Rational(1, 4)


@pytest.fixture(scope="module")
def constrained_proof():
    m = x**2 + y**2
    p = prove_positive(m, {x: (-1, 1), y: (-1, 1)}, constraint=ANNULUS, centered=False)
    assert p.proved and p.stats["leaves_outside"] > 0, (p.reason, p.stats)
    assert "g(x, y) ≥ 0" in p.statement
    return m, p.to_dict()


def test_constraint_cover_verifies_only_against_its_constraint(constrained_proof):
    m, d = constrained_proof
    ok, why = verify_interval(json.dumps(d), m, [x, y], constraint=ANNULUS)
    assert ok and "outside g ≥ 0" in why
    ok, why = verify_interval(d, m, [x, y])  # asked for the whole box: the file proves less
    assert not ok and "constraint" in why
    ok, why = verify_interval(d, m, [x, y], constraint=ANNULUS - sp.Rational(1, 8))
    assert not ok and "constraint differs" in why
    unconstrained = prove_positive(2 + sp.sin(x), {x: (-1, 1)}).to_dict()
    ok, why = verify_interval(unconstrained, 2 + sp.sin(x), [x], constraint=x)
    assert not ok and "no constraint" in why


def test_an_outside_leaf_inside_the_set_is_rejected(constrained_proof):
    m, d = constrained_proof
    t = copy.deepcopy(d)
    # the same tree checked against a constraint that holds everywhere (g = 1): no leaf is outside
    t["constraint"]["expr"] = sp.srepr(sp.Integer(1))
    ok, why = verify_interval(t, m, [x, y], constraint=sp.Integer(1))
    assert not ok and "marked outside" in why


def test_counterexample_lies_in_the_constraint_set():
    # x − 1/2 < 0 for x < 1/2; with g = x the counterexample must have x ≥ 0
    p = prove_positive(x - sp.Rational(1, 2), {x: (-1, 1)}, constraint=x)
    assert p.verdict == "falsified"
    px = F(p.counterexample["point"]["x"])
    assert 0 <= px < F(1, 2)
    d = p.to_dict()
    assert verify_interval(d, x - sp.Rational(1, 2), [x], constraint=x)[0]
    t = copy.deepcopy(d)
    t["counterexample"]["point"]["x"] = "-1/2"  # m < 0 there, but g < 0: not in the set
    ok, why = verify_interval(t, x - sp.Rational(1, 2), [x], constraint=x)
    assert not ok and "constraint set" in why


def test_dive_and_stop_do_not_change_a_proof_and_stop_early_on_failure():
    m = x**2 + y**2
    box = {x: (-1, 1), y: (-1, 1)}
    a = prove_positive(m, box, constraint=ANNULUS, centered=False)
    b = prove_positive(m, box, constraint=ANNULUS, centered=False, dive=True,
                       stop_at_undecided=True)
    assert a.proved and b.proved and a.tree == b.tree
    # no constraint: m = 0 at the origin, never provable; stopping at the first small
    # undecided box costs a few dozen boxes instead of a sweep
    full = prove_positive(m, box, centered=False, min_width=F(1, 2**8))
    fast = prove_positive(m, box, centered=False, min_width=F(1, 2**8), dive=True,
                          stop_at_undecided=True)
    assert full.verdict == fast.verdict == "inconclusive"
    assert len(fast.undecided) == 1 and "stop_at_undecided" in fast.reason
    assert fast.stats["boxes_processed"] < full.stats["boxes_processed"]


def test_a_stored_enclosure_must_contain_the_recomputed_one(ball_proof):
    m, d = ball_proof
    t = copy.deepcopy(d)
    node = t["tree"]
    while "split" in node:
        node = node["children"][-1]
    assert node["leaf"] == "certified"
    node["enclosure"]["lo"] = node["enclosure"]["hi"]  # a tighter bound than arb can show
    ok, why = verify_interval(t, m, [x, y])
    assert not ok and "does not contain the recomputed one" in why
    node["enclosure"]["lo"] = "-1"  # a true but useless bound: it does not certify the leaf
    ok, why = verify_interval(t, m, [x, y])
    assert not ok and "does not certify" in why
    del node["enclosure"]
    ok, why = verify_interval(t, m, [x, y])
    assert not ok and "missing" in why
