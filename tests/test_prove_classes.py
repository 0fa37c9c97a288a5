"""One proof per structure class of a family (certify.prove.classes): prove once, verify once.

The ring (models/ring.toml) is one class per kind at any p; the heterogeneous ring of
tests/data/prove_classes/ring_hetero.toml (p = 50, three values of ρ̄_i and a planted
defect ρ̄_17 = 2 > λ) has as many classes as distinct values, and the defect is a class of
its own that is not proved.  The tampering table edits the file a member or a class at a
time; every edit must be rejected by ``certify verify`` (exit 1).
"""

from __future__ import annotations

import copy
import importlib
import json
import resource
import time
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from certify.cli import main
from certify.model.loader import load_model, loads_model
from certify.prove import prove, prove_condition, verify_claim, verify_proof
from certify.prove.classes import METHOD, family_classes
from certify.prove.proof_file import dumps_proof

ROOT = Path(__file__).resolve().parents[1]
RING = ROOT / "models" / "ring.toml"
HETERO = ROOT / "tests" / "data" / "prove_classes" / "ring_hetero.toml"
# the module (``certify.prove.lift`` as an attribute is the function it exports)
LIFT = importlib.import_module("certify.prove.lift")


@pytest.fixture(scope="module")
def hetero_doc() -> dict:
    return json.loads(dumps_proof(prove(load_model(HETERO))))


def _verify(tmp_path: Path, doc: dict, capsys) -> tuple[int, str]:
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(doc, ensure_ascii=False), encoding="utf-8")
    rc = main(["verify", str(path), "-q"])
    return rc, capsys.readouterr().out


def _class_of(doc: dict, cid: str) -> str:
    return next(c for c in doc["claims"] if c["id"] == cid)["certificate"]["class"]


def test_ring_one_class_per_kind_and_every_member_verified():
    model = load_model(RING)
    by_class = prove(model)
    assert len(by_class.classes) == 3  # bounds, decrease, dscp: one class each
    members = [c for c in by_class.claims if c.method == METHOD]
    assert len(members) == 24 and all(c.verdict == "proved" for c in members)
    # the same verdicts as proving every instance on its own
    alone = prove(load_model(RING), by_class=False)
    assert {c.id: c.verdict for c in alone.claims} == {c.id: c.verdict for c in by_class.claims}
    report = verify_proof(by_class)
    assert report.ok and report.complete
    assert sum(c.id.startswith("class ") for c in report.checks) == 3


def test_hetero_by_class_equals_instance_by_instance():
    """Small heterogeneous ring (ρ̄ = 1.25, 2, 1.25, 0.8, 2): the class verdicts are the
    per-instance ones, condition by condition, and both defects share one unproved class."""
    text = HETERO.read_text(encoding="utf-8")
    start = text.index("parameters = { r = [")
    end = text.index("] }", start)
    text = (text[:start] + "parameters = { r = [1.25, 2.0, 1.25, 0.8, 2.0" + text[end:]).replace(
        "\np = 50 ", "\np = 5 ")
    model = loads_model(text, "ring5_hetero")
    by_class = prove(model)
    alone = prove(loads_model(text, "ring5_hetero"), by_class=False)

    def verdicts(proof):
        return {**{c.id: c.verdict for c in proof.claims},
                **{n.id: "not_attempted" for n in proof.not_attempted}}

    assert verdicts(by_class) == verdicts(alone)
    assert verdicts(by_class)["mclf.decrease[n2]"] != "proved"
    defect = [e for e in by_class.classes if e["kind"] == "mclf.decrease" and e["first"] == "n2"]
    assert len(defect) == 1 and defect[0]["members"] == 2
    assert verify_proof(by_class).ok


def test_hetero_ring_classes_and_the_planted_defect(hetero_doc):
    classes = {(e["kind"], e["first"]): e for e in hetero_doc["classes"]}
    kinds = [e["kind"] for e in hetero_doc["classes"]]
    assert kinds.count("mclf.bounds") == 1  # V_i reads no ρ̄_i
    assert kinds.count("mclf.decrease") == kinds.count("dscp") == 4  # three values and the defect
    defect = classes[("mclf.decrease", "n17")]
    assert defect["members"] == 1 and defect["claim"]["verdict"] == "not_proved"
    assert next(iter(defect["key"]["parameters"].values())) == 2.0
    assert "not_attempted" in classes[("dscp", "n17")]
    verdict = {c["id"]: c["verdict"] for c in hetero_doc["claims"]}
    assert verdict["mclf.decrease[n17]"] == "not_proved"
    assert "dscp[n17]" in {n["id"] for n in hetero_doc["not_attempted"]}
    others = [v for cid, v in verdict.items() if "[n17]" not in cid or cid.startswith("mclf.bounds")]
    assert others and set(others) == {"proved"}
    assert sum(e["members"] for e in hetero_doc["classes"]) == 3 * 50


def test_hetero_ring_verifies(hetero_doc, tmp_path, capsys):
    rc, out = _verify(tmp_path, hetero_doc, capsys)
    assert rc == 0, out


def _move_member(doc):  # n2 has ρ̄ = 1.025, n1 has 1.25: a different class of (5)
    c = next(c for c in doc["claims"] if c["id"] == "mclf.decrease[n2]")
    c["certificate"]["class"] = c["region"]["class"] = _class_of(doc, "mclf.decrease[n1]")


def _edit_certificate(doc):
    e = next(e for e in doc["classes"] if e["kind"] == "mclf.bounds")
    e["claim"]["certificate"]["sos"]["blocks"][0]["gram"][0][0] = "2"


def _drop_member(doc):
    doc["claims"] = [c for c in doc["claims"] if c["id"] != "dscp[n3]"]


def _defect_in_homogeneous_class(doc):
    c = next(c for c in doc["claims"] if c["id"] == "mclf.decrease[n17]")
    name = _class_of(doc, "mclf.decrease[n1]")
    c.update(method=METHOD, verdict="proved", certificate={"class": name}, region={"class": name})


def _edit_parameters(doc):
    e = next(e for e in doc["classes"] if e["kind"] == "mclf.decrease" and e["first"] == "n17")
    for k in e["key"]["parameters"]:
        e["key"]["parameters"][k] = 1.25  # as if ρ̄_17 were the homogeneous value
    e["claim"] = copy.deepcopy(next(x for x in doc["classes"]
                                    if x["kind"] == "mclf.decrease" and x["first"] == "n1")["claim"])
    for c in doc["claims"]:
        if c["id"] == "mclf.decrease[n17]":
            c.update(method=METHOD, verdict="proved", certificate={"class": e["name"]},
                     region={"class": e["name"]})


def _edit_member_count(doc):
    doc["classes"][1]["members"] += 1


def _class_subject(doc):
    e = next(e for e in doc["classes"] if e["kind"] == "mclf.bounds")
    e["subject"] = "n1"


def _drop_class(doc):
    doc["classes"] = [e for e in doc["classes"] if e["kind"] != "dscp" or e["first"] != "n1"]


def _member_statement(doc):  # a member's statement says more than its class proves
    c = next(c for c in doc["claims"] if c["id"] == "mclf.decrease[n3]")
    c["statement"] = "(5) holds strictly for every history in R^n, for every gbar"


TAMPER = {
    "a member moved to a wrong class": _move_member,
    "a class certificate edited": _edit_certificate,
    "a member dropped": _drop_member,
    "the defect claimed in the homogeneous class": _defect_in_homogeneous_class,
    "the class's parameters edited (and a proved certificate put in)": _edit_parameters,
    "the class's member count edited": _edit_member_count,
    "the class certificate stated for another subject": _class_subject,
    "a class entry dropped": _drop_class,
    "a member's statement edited": _member_statement,
}


@pytest.mark.parametrize("edit", list(TAMPER), ids=list(TAMPER))
def test_tampering_is_rejected(hetero_doc, edit, tmp_path, capsys):
    doc = copy.deepcopy(hetero_doc)
    TAMPER[edit](doc)
    rc, out = _verify(tmp_path, doc, capsys)
    assert rc == 1, out
    assert "FAIL" in out


def test_a_member_alone_is_not_verified():
    model = load_model(RING)
    proof = prove(model)
    member = next(c for c in proof.claims if c.method == METHOD)
    assert verify_claim(model, member).ok is False


def test_no_classes_without_a_family():
    assert family_classes(load_model(ROOT / "models" / "platoon.toml")) == {}


def test_small_gain_of_a_large_family_lists_its_nonzero_gains(monkeypatch):
    """Above DENSE_GAINS_MAX functionals the region lists the nonzero gains (the threshold is
    lowered here, so that a ring of 8 stands for one of 10⁴)."""
    monkeypatch.setattr(LIFT, "DENSE_GAINS_MAX", 4)
    model = load_model(RING)
    claim = prove_condition(model, "mclf.small_gain")
    assert claim.verdict == "proved"
    region = dict(claim.region)
    assert "gamma" not in region and len(region["gamma_nonzero"]) == 2 * 8
    assert verify_claim(model, claim).ok
    edited = copy.deepcopy(region)
    edited["gamma_nonzero"][0][2] = "1/10"
    assert verify_claim(model, replace(claim, region=edited)).ok is False
    monkeypatch.setattr(LIFT, "DENSE_GAINS_MAX", 8)  # the dense form is not accepted for it
    assert verify_claim(model, claim).ok is False


@pytest.mark.slow
def test_ring_p_10000_prove_and_verify(tmp_path, capsys):
    """Issue 15 item 6: every one of the 30,001 claims proved; CPU time of each step stated."""
    out = tmp_path / "ring10k.json"
    cpu = resource.getrusage(resource.RUSAGE_SELF)
    t0 = cpu.ru_utime + cpu.ru_stime
    assert main(["prove", str(RING), "--set", "p=10000", "--out", str(out)]) == 0
    cpu = resource.getrusage(resource.RUSAGE_SELF)
    t1 = cpu.ru_utime + cpu.ru_stime
    doc = json.loads(out.read_text())
    assert doc["summary"]["proved"] == 30001 and len(doc["classes"]) == 3
    capsys.readouterr()
    start = time.process_time()
    assert main(["verify", str(out), "--model", str(RING), "-q"]) == 0
    assert "30004/30004" in capsys.readouterr().out
    assert t1 - t0 < 60 and time.process_time() - start < 60


@pytest.mark.parametrize("name, odd", [("nbr_form", "a1"), ("nbr_form2", "a4")])
def test_a_neighbour_functional_of_another_form_is_not_proved_by_class(name, odd):
    # V_b{odd} = -y² while the representative's neighbour has y²: (5) of a{odd} is false
    model = load_model(HETERO.parent / f"{name}.toml")
    assert f"mclf.decrease[{odd}]" not in family_classes(model)
    proof = prove(model)
    got = {c.id: c for c in proof.claims}
    assert got[f"mclf.decrease[{odd}]"].verdict == "falsified"
    assert f"dscp[{odd}]" not in got or got[f"dscp[{odd}]"].verdict != "proved"
    assert verify_proof(proof).ok


def test_a_false_class_proof_of_a_neighbour_of_another_form_is_rejected(capsys):
    # the proof file the prover wrote when it read V_b1 as the representative's V_b3, renamed
    rc = main(["verify", str(HETERO.parent / "nbr_form_false.proof.json"), "-q"])
    out = capsys.readouterr().out
    assert rc == 1 and "FAIL  mclf.decrease[a1]" in out, out


@pytest.mark.parametrize("name, false_kind", [("region_sliver", "mclf.decrease"),
                                              ("xstar_sliver", "mclf.bounds")])
def test_a_region_or_equilibrium_below_float_resolution_is_a_class_of_its_own(name, false_kind, capsys):
    # n1's region bound 2 + 1e-20 (resp. y1* = 1 + 1e-20) is the float of the others' 2 (1):
    # the checker's classes may merge them, a proof must not
    model = load_model(HETERO.parent / f"{name}.toml")
    classes = family_classes(model)
    for kind in ("mclf.bounds", "mclf.decrease", "dscp"):
        fc, _k = classes[f"{kind}[n1]"]
        assert fc.members == (0,) and "exact" in fc.key_json()
        assert classes[f"{kind}[n2]"][0].members == (1, 2, 3)
    proof = prove(model)
    got = {c.id: c.verdict for c in proof.claims}
    assert got[f"{false_kind}[n1]"] != "proved" and got[f"{false_kind}[n2]"] == "proved"
    assert verify_proof(proof).ok
    rc = main(["verify", str(HETERO.parent / f"{name}_false.proof.json"), "-q"])
    out = capsys.readouterr().out
    assert rc == 1 and f"FAIL  {false_kind}[n1]" in out, out


def _misname_member(doc):  # the id stays, its kind and subject name another condition
    c = next(c for c in doc["claims"] if c["id"] == "mclf.decrease[n3]")
    c["kind"], c["subject"] = "dscp", "n4"


def _also_not_attempted(doc):
    doc["not_attempted"] = [*doc.get("not_attempted", []), {"id": "dscp[n3]", "reason": "x"}]


@pytest.mark.parametrize("edit, why", [
    (_misname_member, "the id does not name the claim's kind and subject"),
    (_also_not_attempted, "also lists this condition as not attempted")])
def test_a_member_misnamed_or_also_not_attempted_is_rejected(hetero_doc, edit, why, tmp_path, capsys):
    doc = copy.deepcopy(hetero_doc)
    edit(doc)
    rc, out = _verify(tmp_path, doc, capsys)
    assert rc == 1 and why in out, out


def test_verify_with_model_names_the_files_overrides(tmp_path, capsys):
    # a proof made with --set gbar=0.3 of a file whose gbar is 0.6: the claims are about gbar = 0.3
    text = RING.read_text(encoding="utf-8").replace("gbar = 0.3 ", "gbar = 0.6 ")
    assert "gbar = 0.6 " in text
    model = tmp_path / "ring_bad.toml"
    model.write_text(text, encoding="utf-8")
    out = tmp_path / "p.json"
    assert main(["prove", str(model), "--set", "gbar=0.3", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["verify", str(out), "--model", str(model), "-q"]) == 0
    said = capsys.readouterr().out
    assert f"the claims are about {model} with --set gbar=0.3" in said, said
    assert main(["verify", str(out)]) == 0
    said = capsys.readouterr().out
    assert "ok    model: model text matches its sha256 and re-parses with the proof's overrides " \
           "--set gbar=0.3" in said
    assert "note" not in said


@settings(max_examples=4, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(r=st.lists(st.sampled_from([0.8, 1.25, 1.5, 2.0]), min_size=4, max_size=5),
       beta=st.sampled_from([0.5, -0.5]))
def test_property_class_proofs_equal_instance_proofs(r, beta):
    """Random per-index ρ̄_i (ρ̄_i ≥ λ = 1.5 makes (5) false at i: on {x_i = 0},
    a_i = (ρ̄_i − λ)V_i2 − … can be > 0) and a sign of β (β < 0 makes V_i2 ≤ 0, so Def. 4(i)
    false at every index): proving by class gives every condition the verdict of proving it on
    its own — true claims proved either way, false ones never — and the file verifies."""
    text = HETERO.read_text(encoding="utf-8")
    start = text.index("parameters = { r = [")
    end = text.index("] }", start)
    text = (text[:start] + "parameters = { r = [" + ", ".join(map(str, r)) + text[end:]).replace(
        "\np = 50 ", f"\np = {len(r)} ").replace("\nbeta = 0.5", f"\nbeta = {beta}")
    by_class = prove(loads_model(text, "ring_random"))
    alone = prove(loads_model(text, "ring_random"), by_class=False)

    def verdicts(proof):
        return {**{c.id: c.verdict for c in proof.claims},
                **{n.id: "not_attempted" for n in proof.not_attempted}}

    assert verdicts(by_class) == verdicts(alone)
    if beta < 0:
        assert all(verdicts(by_class)[f"mclf.bounds[n{i}]"] != "proved" for i in range(1, len(r) + 1))
    else:  # ρ̄_i = 2 > λ: (5) is false at i (ρ̄_i = λ = 1.5 is the non-strict boundary, true)
        assert all(verdicts(by_class)[f"mclf.decrease[n{i + 1}]"] != "proved"
                   for i, ri in enumerate(r) if ri == 2.0)
    assert verify_proof(by_class).ok
