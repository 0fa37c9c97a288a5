"""Findings in words (certify.report.findings): every finding kind on planted evidence, the
generic fallback, and the robots' real findings read from the committed report's result.json."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from certify.conditions.catalogue import entry
from certify.model.loader import load_model
from certify.report.document import read_check
from certify.report.findings import RULES, facts, finding, findings

ROOT = Path(__file__).parent.parent


def _f(kind: str, status: str = "falsified", **kw):
    base = {"id": f"{kind}[s1]", "kind": kind, "status": status, "subject": "s1", "ref": entry(kind).ref,
            "statement": entry(kind).statement, "worst_margin": -1.0, "samples": 100, "message": "",
            "margin": -1.0, "history": True}
    return {**base, **kw}


DECREASE = dict(domain="{b_i = 0} (…)", b_zero=True, V1=1e-30, V2=1.627, LfV1=-1e-17, DV2=-4.6e-10,
                rho=1.627, gamma_sum=0.696, a=0.931, scale=2.32, integrals=1, weighted=False, rho_slope=1.0,
                at_target=["θ = 0", "θ = -1/2"])

PLANTED = [
    # (facts, expected key, words the cause must contain, words the fix must contain)
    (_f("mclf.decrease", **DECREASE), "decrease.unweighted_delay",
     ["θ = 0 and θ = -1/2", "V_i2 = 1.627", "= 0.931", "no weight in θ"], ["e^{λθ}", "λ ≥ ρ_i(V_i)/V_i = 1"]),
    (_f("mclf.decrease", **{**DECREASE, "weighted": True}), "decrease.uncontrolled",
     ["b_i = L_gV_i1 = 0", "ρ_i(V_i) = 1.627"], ["L_gV_i1 ≠ 0"]),
    (_f("mclf.decrease", domain="nonzero histories (b_i ≡ 0: …)", no_input=True, LfV1=2.3, DV2=2.4, rho=0.57,
        gamma_sum=0.0, a=5.3), "decrease.uncontrolled", ["b_i ≡ 0", "L_fV_i1 = 2.3"], ["cannot act"]),
    (_f("mcbf.decrease", h=0.0048, LfB1=8.57e4, DB2=0.0, rhs=0.0048, LgB1=0.0, point={"x": 1.002, "y": 0.0}),
     "barrier.uncontrolled", ["h_k = 0.0048", "8.57e+04", "L_gB1 = 0 there"], ["L_gB1 ≠ 0"]),
    (_f("mcbf.decrease", h=0.5, LfB1=3.0, DB2=0.0, rhs=0.5, LgB1=0.2, point={"x": 1.0}),
     "barrier.uncontrolled", ["|L_gB1| = 0.2"], ["η_k"]),
    (_f("dscp", deltas=[1.0, 1e-8], sup_r=[35.4, 7.1], drift=0.1159), "dscp.drift_at_target",
     ["|f_i(x*)| = 0.1159", "sup r_i = 7.1 at ‖φ‖ ≤ 1e-08"], ["f_i(x*) = 0"]),
    (_f("dscp", deltas=[1.0, 1e-8], sup_r=[math.inf, math.inf], drift=0.0), "dscp.bounded_away",
     ["+∞", "b_i = 0 where a_i > 0"], ["|b_i| is small"]),
    (_f("sliding.boundary", U=0.153, U_xi=3.504, on_boundary=["r2_o1"], boundary_owners=["r2"],
        own_on_boundary=False, subject="r1"), "boundary.other_subsystem",
     ["r2_o1 (of r2)", "U_i = 0.153", "|U_i(ξ)| = 3.504"], ["∂S_i"]),
    (_f("sliding.regularity", G_norm=3.8e-47, H_g_norm=1.5e-46, point={"px1": 0.7058, "py1": 1.368},
        critical_type="minimum"), "regularity.critical_point",
     ["minimum of U_i", "px1 = 0.7058"], ["higher-order sliding"]),
    (_f("sliding.regularity", G_norm=1e-40, H_g_norm=2.0, point={"x": 1.0}), "regularity.null_direction",
     ["orthogonal to every input direction"], ["g_i"]),
    (_f("sliding.manifold", "passed", message="… (17) holds vacuously on this evidence"), "manifold.vacuous",
     ["only vacuously"], ["zero set"]),
    (_f("sliding.manifold", "proved", message="proved: … {U_r1 = 0} ∩ S is empty and (17) holds vacuously"),
     "manifold.vacuous", ["proved only vacuously", "exact argument"], ["zero set"]),
    (_f("mclf.small_gain", violation="ρ_s1 ≡ 0", history=False), "small_gain.zero_decay",
     ["ρ_s1 ≡ 0", "not of class K"], ["positive slope"]),
    (_f("mclf.small_gain", self_gain=["a"], rho_tilde={"a": -0.2, "b": 0.5}, spectral_radius=None,
        history=False), "small_gain.self_gain", ["for a (a = -0.2)"], ["ρ̄_i > γ̄_ii"]),
    (_f("mcbf.small_gain", spectral_radius=1.25, self_gain=[], history=False), "barrier_small_gain.spectral",
     ["ρ(M) = 1.25"], ["ρ(M) < 1"]),
]


@pytest.mark.parametrize("f, key, cause, fix", PLANTED, ids=[p[1] + f"-{k}" for k, p in enumerate(PLANTED)])
def test_finding_kinds_on_planted_evidence(f, key, cause, fix):
    fd = finding(f)
    assert fd is not None and fd.key == key and fd.specific
    for w in cause:
        assert w in fd.cause, (w, fd.cause)
    for w in fix:
        assert w in fd.fix, (w, fd.fix)


def test_every_rule_is_planted():
    assert {r.key for r in RULES} - {p[1] for p in PLANTED} <= {
        "small_gain.spectral", "barrier_small_gain.zero_decay", "barrier_small_gain.self_gain"}


@pytest.mark.parametrize("kind", ["mclf.bounds", "mcbf.bounds", "mclf.decrease", "sliding.boundary"])
def test_no_applicable_rule_says_the_generic_thing(kind):
    fd = finding(_f(kind, margin=-0.25))
    assert fd is not None and not fd.specific and fd.key == f"{kind}.generic"
    assert "-0.25" in fd.cause and "does not single out a cause" in fd.cause
    assert "No specific fix" in fd.fix


def test_exact_argument_without_history_quotes_the_checker():
    fd = finding(_f("mcbf.small_gain", history=False, margin=None,
                    message="falsified at φ(0) = [ 0.5  1.25]"))
    assert not fd.specific and "(0.5, 1.25)" in fd.cause and "[" not in fd.cause


def test_holding_conditions_without_a_note_have_no_finding():
    assert finding(_f("sliding.manifold", "passed", message="a root of U found")) is None
    assert finding(_f("mclf.bounds", "proved")) is None


@pytest.fixture(scope="module")
def robots():
    model = load_model(str(ROOT / "models" / "robots.toml"), {})
    return model, read_check(ROOT / "reports" / "robots" / "result.json")


def test_robots_real_findings(robots):
    model, check = robots
    got = {fd.key: fd for fd in findings(check.conditions, model)}
    assert set(got) == {"decrease.unweighted_delay", "dscp.drift_at_target", "boundary.other_subsystem",
                        "regularity.critical_point", "manifold.vacuous"}
    for fd in got.values():
        assert [i.split("[")[1] for i in fd.ids] == ["r1]", "r2]", "r3]", "r4]"]
    # the figures come from the evidence: |f_i(x*)| of the printed coupling, ρ̄ = 1, a minimum of U_1
    assert "|f_i(x*)| = 0.1159" in got["dscp.drift_at_target"].cause
    assert "λ ≥ ρ_i(V_i)/V_i = 1 here" in got["decrease.unweighted_delay"].fix
    assert "minimum of U_i" in got["regularity.critical_point"].cause
    # every falsified kind of the robots has a specific finding
    falsified = {c.kind for c in check.conditions if c.status == "falsified"}
    assert falsified == {fd.kind for fd in got.values() if fd.status == "falsified"}


def test_robots_facts_are_numbers_from_the_model(robots):
    model, check = robots
    c = next(c for c in check.conditions if c.id == "mclf.decrease[r1]")
    f = facts(c, model)
    # a_i is the sum of its parts, and it is minus the re-evaluated margin
    assert f["a"] == pytest.approx(f["LfV1"] + f["DV2"] + f["rho"] - f["gamma_sum"], rel=1e-9)
    assert f["a"] == pytest.approx(-c.counterexample.reevaluated_margin, rel=1e-9)
