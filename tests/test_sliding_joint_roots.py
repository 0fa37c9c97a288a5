"""Eq. (17) of Thm. 3: joint roots of U = 0 = h_j that projecting φ(0) cannot reach.

Each false model has {φ ∈ S : U = 0} ⊄ Int(S) (derivations in the model files): a zero of
order 6, a zero that needs an integral at a given value, one that needs a delayed value, one
on a narrow window at the edge of the region.  They must be falsified with a counterexample
re-evaluated at 40 digits; the true ones must not be.
"""

from __future__ import annotations

import pytest

from certify.conditions.base import CheckSettings
from certify.conditions.sliding import SlidingBoundary, SlidingManifold, conditions
from certify.model.loader import load_model

FAST = CheckSettings(samples=2000, search_starts=8, search_iterations=60)
DIR = "tests/data/sliding_joint/"


def _manifold(name: str):
    m = load_model(DIR + name + ".toml")
    return m, SlidingManifold(m, m.sliding[0].subsystem).check(FAST)


@pytest.mark.parametrize("name", ["thin_point6", "int_inside", "int_edge", "delay_diff", "h_delay0",
                                  "h_delay_recip", "h_integral", "narrow_window", "thin_arc", "b_finite"])
def test_false_models_are_falsified_with_a_reevaluated_counterexample(name):
    m, r = _manifold(name)
    assert r.status == "falsified", r.message
    assert "U = 0 on ∂S" in r.message
    ce = r.counterexample
    assert ce is not None and abs(ce.reevaluated_margin) <= 1e-25
    # U and the barrier's h on the reported 40-digit features, evaluated here by sympy
    feats = {str(k): k for k in m.features.symbols()}
    subs = {feats[k]: v for k, v in ce.features.items() if k in feats}
    U = m.numeric(m.derived.sliding[m.sliding[0].subsystem].U)
    assert abs(float(U.xreplace(subs))) < 1e-12
    assert min(abs(float(m.numeric(b.h).xreplace(subs))) for b in m.barriers) < 1e-12


def test_integral_root_is_a_history_at_the_integral_value():
    _, r = _manifold("int_inside")
    ce = r.counterexample
    assert ce.points["0.0"]["x"] == pytest.approx(1.0, abs=1e-15)
    ints = {k: v for k, v in ce.features.items() if k.startswith("∫")}
    assert any(v == pytest.approx(1.5, abs=1e-15) for v in ints.values()), ce.features


@pytest.mark.parametrize("name", ["h_delay"])
def test_true_model_with_a_delayed_barrier_passes(name):
    _, r = _manifold(name)
    assert r.status in ("passed", "proved"), r.message


@pytest.mark.parametrize("name", ["h_delay", "h_delay0", "h_delay_recip", "h_integral"])
def test_a_barrier_reading_no_current_state_does_not_crash(name):
    m = load_model(DIR + name + ".toml")
    for c in conditions(m):
        res = c.check(FAST)
        assert res.status in ("passed", "proved", "falsified", "inconclusive")
        if isinstance(c, SlidingBoundary) and res.status != "falsified":
            # its piece of ∂S is not reached by moving φ(0): never a pass on the other pieces' word
            assert res.status == "inconclusive" and "not sampled" in res.message


def test_true_models_keep_their_verdicts():
    r = {c.kind: c.check(FAST) for c in conditions(load_model("tests/data/sliding_good.toml"))}
    assert r["sliding.manifold"].status == "passed"
    assert "feature-space search" in r["sliding.manifold"].message


def test_a_proved_set_runs_no_feature_space_search(monkeypatch):
    import certify.conditions.sliding as sliding

    def boom(*a, **k):
        raise AssertionError("the feature-space search ran although the exact argument settled (17)")

    monkeypatch.setattr(sliding, "guarded_search", boom)
    _, r = _manifold("vac_termwise")
    assert r.status == "proved"


def test_a_joint_root_no_float_history_meets_is_inconclusive_not_passed():
    # ∫x = √2 is reached by PC histories but by none with float values to 40 digits
    _, r = _manifold("int_irrational")
    assert r.status == "inconclusive", r.message
    assert "not confirmed by Newton at 40 digits" in r.message


@pytest.mark.parametrize("name", ["h_delay", "h_delay0", "h_delay_recip", "h_integral"])
def test_the_whole_check_of_a_barrier_reading_no_current_state_does_not_crash(name, tmp_path):
    # every condition kind, through the command line (the barrier and Lyapunov checkers used to
    # raise "the constraint does not depend on any current state")
    import json

    from certify.cli import main

    out = tmp_path / "r.json"
    code = main(["check", DIR + name + ".toml", "--samples", "600", "--quiet", "--jobs", "1",
                 "--json", str(out)])
    assert code in (0, 1)
    doc = {c["id"]: c for c in json.loads(out.read_text())["conditions"]}
    if name in ("h_delay0", "h_delay_recip"):  # V1 = x − 0.3, g = 1: b_i ≡ 1
        dec = doc["mclf.decrease[s1]"]
        assert dec["status"] == "inconclusive" and "nonzero constant" in dec["message"]
