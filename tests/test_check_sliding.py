"""Sliding conditions of Theorem 3: (16), (17), regularity — known answers."""

from __future__ import annotations

import pytest

from certify.conditions.base import CheckSettings
from certify.conditions.sliding import conditions
from certify.model.loader import load_model

FAST = CheckSettings(samples=300, search_starts=6, search_iterations=60)


def _one_state(U: str, V1: str = "x**2", g: str = "1", barrier: str = "w"):
    """x' = −x + g u on [−2, 2] with the wall h = 1 − x, B1 = 1/(1 − x), and the sliding functional U."""
    from certify.model.system import (
        BarrierSpec,
        LyapunovSpec,
        ModelSpec,
        SlidingSpec,
        SubsystemSpec,
        build_model,
    )

    spec = ModelSpec("s", 1.0, [SubsystemSpec("s1", ["x"], ["-x"], ["u"], [[g]],
                                              region=[[-2, 2]], initial=["0.5"])],
                     lyapunov=[LyapunovSpec("s1", V1)],
                     barriers=[BarrierSpec(barrier, "s1", "1 - x", "1/(1 - x)")],
                     sliding=[SlidingSpec("s1", U)])
    return build_model(spec)


def _check(path, overrides=None):
    m = load_model(path, overrides=overrides or {})
    return {c.kind: c.check(FAST) for c in conditions(m)}


def test_good_model_holds_with_limit_argument():
    r = _check("tests/data/sliding_good.toml")
    assert r["sliding.boundary"].status == "passed"
    assert "+inf by the limit" in r["sliding.boundary"].message
    assert r["sliding.manifold"].status == "passed"
    assert r["sliding.manifold"].worst_margin == pytest.approx(1.0, abs=1e-4)  # root x = 0
    assert r["sliding.regularity"].status == "passed"


def test_bad_model_fails_at_known_points():
    r = _check("tests/data/sliding_bad.toml")
    b = r["sliding.boundary"]
    assert b.status == "falsified"
    assert b.counterexample.points["0.0"]["x"] == pytest.approx(1.0, abs=1e-12)
    assert b.counterexample.reevaluated_margin == pytest.approx(-0.5625, rel=1e-9)
    man = r["sliding.manifold"]
    assert man.status == "falsified" and "U = 0 on ∂S" in man.message
    assert man.counterexample.points["0.0"]["x"] == pytest.approx(1.0, abs=1e-12)
    reg = r["sliding.regularity"]
    assert reg.status == "falsified"
    assert reg.counterexample.points["0.0"]["x"] == pytest.approx(0.0, abs=1e-12)


def test_regularity_fails_where_g_vanishes():
    # g = x: G = x/h² = 0 at x = 0 although H ≠ 0.
    r = {c.kind: c.check(FAST) for c in conditions(_one_state("wall - 1", g="x", barrier="wall"))}
    assert r["sliding.regularity"].status == "falsified"
    assert r["sliding.regularity"].counterexample.points["0.0"]["x"] == pytest.approx(0, abs=1e-12)
    assert r["sliding.manifold"].status == "passed"


def test_empty_zero_set_is_stated():
    r = {c.kind: c.check(FAST) for c in conditions(_one_state("V + wall", barrier="wall"))}
    assert r["sliding.manifold"].status == "passed"
    assert "appears empty" in r["sliding.manifold"].message


def _manifold(model, settings=FAST):
    from certify.conditions.sliding import SlidingManifold

    return SlidingManifold(model, "s1").check(settings)


def test_probe_then_exact_argument_proves_an_empty_zero_set(monkeypatch):
    # U = x² + 1/(1 − x) > 0 on S: the probe finds no root, the termwise argument proves it
    from certify.conditions.sliding import SlidingManifold

    monkeypatch.setattr(SlidingManifold, "PROBE", 100)
    r = _manifold(_one_state("V + wall", barrier="wall"))
    assert r.status == "proved" and r.samples == 100
    pf = r.evidence["proof"]
    assert pf["method"] == "termwise_positive" and pf["reverified"] and pf["in_process"]
    assert r.evidence["projection"]["histories_projected"] == 100
    assert "(17) holds vacuously" in r.message and "re-verified in this run" in r.message


@pytest.mark.parametrize("outcome", ["not_proved", "not_reverified"])
def test_without_a_reverified_proof_the_check_is_the_plain_one(monkeypatch, outcome):
    # the probe's exact argument fails (or does not re-verify): the document is the one the
    # check writes without the probe, byte for byte
    from certify.conditions import sliding
    from certify.conditions.inprocess import InProcessProof

    model = _one_state("V + wall", barrier="wall")
    monkeypatch.setattr(sliding.SlidingManifold, "PROBE", 10**9)
    plain = _manifold(model)
    monkeypatch.setattr(sliding.SlidingManifold, "PROBE", 100)
    fake = InProcessProof(None, outcome == "not_reverified", False, "planted")
    monkeypatch.setattr(sliding.SlidingManifold, "_nonvanishing", lambda self: fake)
    assert _manifold(model) == plain
    assert plain.status == "passed" and "appears empty" in plain.message


def test_probe_that_finds_roots_leaves_the_document_alone(monkeypatch):
    # sliding_good has roots of U in Int(S): the probe reaches them, nothing is proved, and the
    # document is the one without the probe
    from certify.conditions.sliding import SlidingManifold

    m = load_model("tests/data/sliding_good.toml")
    monkeypatch.setattr(SlidingManifold, "PROBE", 10**9)
    plain = SlidingManifold(m, "s1").check(FAST)
    monkeypatch.setattr(SlidingManifold, "PROBE", 100)
    called = []
    monkeypatch.setattr(SlidingManifold, "_nonvanishing", lambda self: called.append(1))
    assert SlidingManifold(m, "s1").check(FAST) == plain and not called


def test_regularity_zero_found_among_the_first_starts_settles_it(monkeypatch):
    from certify.conditions.sliding import SlidingRegularity

    monkeypatch.setattr(SlidingRegularity, "PROBE", 50)
    r = SlidingRegularity(_one_state("wall - 1", g="x", barrier="wall"), "s1").check(FAST)
    assert r.status == "falsified" and r.samples == 50
    assert r.counterexample.points["0.0"]["x"] == pytest.approx(0, abs=1e-12)


def test_regularity_zero_the_first_starts_miss_is_found_by_all(monkeypatch):
    # the probe's starts never converge (planted): the whole sample still finds G = 0 at x = 0,
    # with the document of the check without the probe
    from certify.conditions import sliding

    model = _one_state("wall - 1", g="x", barrier="wall")
    monkeypatch.setattr(sliding.SlidingRegularity, "PROBE", 10**9)
    plain = sliding.SlidingRegularity(model, "s1").check(FAST)
    monkeypatch.setattr(sliding.SlidingRegularity, "PROBE", 50)
    real = sliding.SlidingRegularity._confirmed_zero
    calls = []

    def planted(self, starts, *a):
        calls.append(starts.batch)
        return None if len(calls) == 1 else real(self, starts, *a)

    monkeypatch.setattr(sliding.SlidingRegularity, "_confirmed_zero", planted)
    r = sliding.SlidingRegularity(model, "s1").check(FAST)
    assert calls[0] == 50 and calls[1] > 50
    assert r.status == "falsified" and r == plain


def test_a_prover_that_cannot_run_leaves_the_plain_check(monkeypatch):
    # real_root has no arb enclosure: the prover raises; the check must not (review finding)
    from certify.conditions.sliding import SlidingManifold

    model = _one_state("V", V1="real_root(x, 3)**2 + 1")
    monkeypatch.setattr(SlidingManifold, "PROBE", 10**9)
    plain = SlidingManifold(model, "s1").check(FAST)
    monkeypatch.setattr(SlidingManifold, "PROBE", 100)
    assert SlidingManifold(model, "s1").check(FAST) == plain and plain.status == "passed"


def test_a_proof_on_the_boundary_only_still_says_whether_the_set_is_empty(monkeypatch):
    # U = x² + 0.05/(1 − x) − 0.01 > 0.039 on S: the cover proves U ≠ 0 on ∂S (the constant
    # defeats the termwise form), which is (17) — but Theorem 3 is vacuous, and the report's
    # note needs the sample's word on {U = 0} ∩ S
    from certify.conditions.sliding import SlidingManifold
    from certify.report.findings import facts, finding

    model = _one_state("V + 0.05*w - 0.01")
    monkeypatch.setattr(SlidingManifold, "PROBE", 100)
    r = SlidingManifold(model, "s1").check(FAST)
    assert r.status == "proved" and r.evidence["proof"]["method"] == "interval_nonvanishing"
    assert "≠ 0 on ∂S ∩ region" in r.message and "appears empty" in r.message
    assert finding(facts(r, model)).key == "manifold.vacuous"
