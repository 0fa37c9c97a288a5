"""Lyapunov-side conditions against known answers (issue 3, part A).

Krasovskii, scalar: ẋ = −a x + b x(t−τ), V = x² + c∫_{−τ}^0 x², no input (g = 0):
(5) holds iff c > 0 and c(2a − c) > b² (Fridman 2014 §3.3; Gu, Kharitonov & Chen 2003 §5.1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from certify.conditions.base import CheckSettings
from certify.conditions.lyapunov import BoundsCondition, DecreaseCondition, DSCPCondition
from certify.conditions.reeval import reevaluate
from certify.model.loader import load_model
from certify.numeric.history import History, default_edges, sample_histories
from certify.search.project import Constraint, project

ROOT = Path(__file__).resolve().parents[1]
SCALAR = ROOT / "models" / "scalar_delay.toml"
DATA = Path(__file__).resolve().parent / "data"
FAST = CheckSettings(samples=1500, search_iterations=60)

# (a, b, c) on both sides of the boundary c(2a − c) = b².
GRID = [
    (2, 1, 2, True), (2, 1, 0.2, False), (2, 1.8, 2, True), (2, 2.1, 2, False),
    (1, 0.5, 1, True), (1, 0.5, 0.1, False), (3, -2, 3, True), (3, -2, 0.6, False),
    (1, 0, 1.7, True), (1, 1.2, 1, False),
]


@pytest.mark.parametrize(("a", "b", "c", "holds"), GRID)
def test_krasovskii_known_answer(a, b, c, holds):
    assert (c > 0 and c * (2 * a - c) > b * b) == holds  # the grid itself is right
    m = load_model(SCALAR, overrides={"a": a, "b": b, "c": c})
    r = DecreaseCondition(m, "s1").check(FAST)
    if holds:
        assert r.status == "passed", r.message
        assert r.worst_margin is not None and r.worst_margin >= 0
    else:
        assert r.status == "falsified", r.message
        cex = r.counterexample
        assert cex is not None and cex.reevaluated_margin < 0
        # the counterexample is a concrete history: rebuild it and re-check it once more
        th = np.array(cex.theta)
        x = np.array(cex.states["x"])
        e = np.unique(th)
        L, R = x[0::2], x[1::2]
        pts = {float(t): np.array([[v["x"]]]) for t, v in cex.points.items()}
        h = History(e, L[None, None, :], R[None, None, :], pts)
        lt = m.derived.lyapunov["s1"]
        re = reevaluate(m, -lt.a, lt.scale, h, FAST)
        assert re.violated and re.hp_margin < -1e-6


def test_same_seed_same_result():
    m = load_model(SCALAR, overrides={"b": 3})
    r1 = DecreaseCondition(m, "s1").check(FAST)
    r2 = DecreaseCondition(load_model(SCALAR, overrides={"b": 3}), "s1").check(FAST)
    assert r1.to_json() == r2.to_json()


def test_unbounded_input_projects_onto_b_zero():
    # k = 1: b = 2x, so (5) bites only at x(0) = 0 where a = −c x(t−τ)² ≤ 0: passes even for b > a
    m = load_model(SCALAR, overrides={"k": 1, "b": 3})
    r = DecreaseCondition(m, "s1").check(FAST)
    assert r.status == "passed", r.message
    assert "{b_i = 0}" in r.message


def test_bounded_input_support_function():
    # |u| ≤ 0.1 cannot rescue b = 3 (a ~ 6x·x(t−1) dominates): falsified with a box
    m = load_model(SCALAR, overrides={"k": 1, "b": 3})
    from dataclasses import replace

    sub = replace(m.subsystems[0], input_bounds=((sp.Rational(-1, 10), sp.Rational(1, 10)),))
    m2 = replace(m, subsystems=(sub,))
    m2.__dict__.pop("_evaluators", None)
    r = DecreaseCondition(m2, "s1").check(FAST)
    assert r.status == "falsified", r.message
    assert "Min(" in str(DecreaseCondition(m2, "s1").margin_expr()[0])


def test_projection_generic():
    m = load_model(SCALAR, overrides={"k": 1})
    rng = np.random.default_rng(1)
    h = sample_histories(m, 50, rng)
    x = sp.Symbol("x", real=True)
    con = Constraint.build(m, [x**2 + x - 1])  # roots (−1 ± √5)/2
    pr = project(m, con, h)
    assert pr.converged.all()
    x0 = pr.history.value_at(0.0)[:, 0]
    assert np.allclose(x0**2 + x0 - 1, 0, atol=1e-12)
    # the rest of the history is untouched
    assert np.array_equal(pr.history.left, h.left) and np.array_equal(pr.history.right, h.right)


def test_dscp_fails_with_curve():
    m = load_model(DATA / "dscp_fails.toml")
    r = DSCPCondition(m, "s1").check(FAST)
    assert r.status == "falsified", r.message
    curve = r.evidence["sup_r"]
    assert len(curve) == 9 and min(curve[-3:]) > 1.0
    assert r.counterexample is not None and r.counterexample.reevaluated_margin < 0


def test_dscp_holds():
    m = load_model(DATA / "dscp_holds.toml")
    r = DSCPCondition(m, "s1").check(FAST)
    assert r.status == "passed", r.message
    curve = r.evidence["sup_r"]
    assert curve[-1] <= 1e-7 and curve[0] > 0.1  # r = |x| ≤ δ


def test_dscp_fails_when_no_input_and_decrease_fails():
    m = load_model(SCALAR, overrides={"b": 3})
    assert DSCPCondition(m, "s1").check(FAST).status == "falsified"


def test_bounds_pass_and_fail():
    m = load_model(SCALAR)
    assert BoundsCondition(m, "s1").check(FAST).status == "passed"
    bad = load_model(SCALAR, overrides={"c": -1})  # V2 = −∫x² < 0
    r = BoundsCondition(bad, "s1").check(FAST)
    assert r.status == "falsified" and r.counterexample is not None
    assert r.counterexample.reevaluated_margin < 0


def test_equality_cases_are_notes():
    m = load_model(DATA / "dscp_holds.toml")  # on {b = 0}: a = 0 exactly
    r = DecreaseCondition(m, "s1").check(FAST)
    assert r.status == "passed" and "equality" in r.message and r.evidence["equality_cases"] > 0


def test_default_edges_sane():
    assert default_edges(load_model(SCALAR))[-1] == 0.0


# --- Def. 4(i) with given α1, α2 --------------------------------------------------------
# V = x² + 2∫_{−1}^0 x²: |φ(0)|² ≤ V ≤ 3‖φ‖², both tight (tests/data/bounds_alpha.toml).
@pytest.mark.parametrize("ov, status, side", [
    ({}, "passed", None),                      # q1 = 1, q2 = 3: tight on both sides, still passes
    ({"q2": 2.5}, "falsified", "α2"),         # a constant history has V = 3‖φ‖² > 2.5‖φ‖²
    ({"q1": 1.5}, "falsified", "α1"),         # ∫x² ≈ 0, φ(0) ≠ 0: V ≈ x² < 1.5x²
])
def test_bounds_with_given_alphas(ov, status, side):
    m = load_model(DATA / "bounds_alpha.toml", overrides=ov)
    r = BoundsCondition(m, "s1").check(CheckSettings(samples=900))
    assert r.status == status, r.message
    if status == "passed":
        assert "α1 ≤ V_i ≤ α2" in r.message
    else:
        assert side in r.message and r.counterexample is not None
        assert r.counterexample.reevaluated_margin < 0


def test_reevaluation_keeps_features_that_cancel_in_margin_plus_scale():
    # α2(N) − V with scale |V1| + |V2|: in the sum, −x² + |x²| cancels; x is still needed
    m = load_model(DATA / "bounds_alpha.toml")
    x = m.features.states["x"]
    lt = m.derived.lyapunov["s1"]
    h = History(default_edges(m), np.full((1, 1, default_edges(m).size - 1), 1.5),
                np.full((1, 1, default_edges(m).size - 1), 1.5))
    re = reevaluate(m, 2 * x**2 - lt.V, sp.Abs(lt.V1) + sp.Abs(lt.V2), h, CheckSettings())
    assert np.isfinite(re.hp_margin) and re.violated  # 2·2.25 − 3·2.25 < 0
    assert abs(re.hp_margin + 2.25) < 1e-12


# --- exit code 3: inconclusive, nothing falsified ----------------------------------------
def test_nan_margin_on_positive_measure_is_inconclusive_exit_3(tmp_path):
    import json

    from certify.cli import main

    out = tmp_path / "r.json"
    code = main(["check", str(DATA / "nan_margin.toml"), "--samples", "600", "--quiet", "--json", str(out)])
    doc = json.loads(out.read_text())
    st = {c["id"]: c["status"] for c in doc["conditions"]}
    # √x is undefined for x < 0 (half the region): NaN is never a pass, and nothing fails
    assert st["mclf.decrease[s1]"] == "inconclusive" and st["dscp[s1]"] == "inconclusive"
    assert "NaN" in next(c["message"] for c in doc["conditions"] if c["id"] == "mclf.decrease[s1]")
    assert st["mclf.bounds[s1]"] == "passed" and st["mclf.small_gain"] == "proved"
    assert doc["summary"]["falsified"] == 0 and code == 3


def test_robots_decrease_is_confirmed_on_its_rank_deficient_set():
    """The robots' {b_i = 0} is p_i = q_i (3 equations of rank 2): the 40-digit Newton onto it
    ends at residuals ~1e-50, which the re-evaluation must read as the tiny numbers they are —
    a nan there leaves (5) inconclusive instead of falsified."""
    from certify.conditions.groups import condition_factories

    m = load_model("models/robots.toml")
    res = dict(condition_factories(m))["mclf.decrease[r1]"]().check(CheckSettings())
    assert res.status == "falsified", res.message
    assert "moved onto the constraint set at 40 digits" in res.message
    assert res.counterexample is not None
