"""`certify check --prove`: a prover's counterexample is re-evaluated and, if confirmed, falsifies.

The planted models in tests/data/prove_cex/ (each derived by hand in its header) violate
Def. 6(i) on a window of width ~10⁻⁶ inside Int(S) that 20 000 uniform samples miss; the
interval prover's dyadic bisection lands on it.  The merge (registry.merge_proof) must hand
the prover's point to the checker's own re-evaluation (40 digits) and only then falsify,
naming the prover; a point the re-evaluation does not confirm leaves the sampling verdict.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from certify.conditions.base import CheckSettings
from certify.conditions.registry import conditions_for, merge_proof, prove_and_verify
from certify.model.loader import load_model
from certify.prove import ProofFile, parse_proof, prove_condition, verify_proof

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "prove_cex"
ST = CheckSettings(samples=1000, seed=0)


def _bounds(model):
    return next(c for c in conditions_for(model) if c.id == "mcbf.bounds[wall]")


@pytest.mark.parametrize("name,part", [("dip_barrier", "B"), ("dip_alpha", "alpha2")])
@pytest.mark.parametrize("seed", [0, 1])
def test_sampler_misses_prover_finds_and_merge_falsifies(name, part, seed):
    model = load_model(DATA / f"{name}.toml")
    cond = _bounds(model)
    st = replace(ST, seed=seed)
    res = cond.check(st)
    assert res.status == "passed", res.message  # the window is too narrow for the sampler
    proof, checks, _ = prove_and_verify(model)
    claim = proof.claim(cond.id)
    assert claim.verdict == "falsified" and claim.method == "interval_counterexample"
    assert claim.certificate["part"] == part and checks[cond.id].ok, checks[cond.id].reason
    (merged,) = merge_proof(model, [cond], [res], proof, checks, st)
    assert merged.status == "falsified", merged.message
    cex = merged.counterexample
    assert cex is not None and cex.reevaluated_margin < 0
    assert abs(abs(cex.features["x"]) - 21 / 16) < 1e-12
    assert cex.extra["prover"] == "interval_counterexample"
    assert merged.evidence["proof"]["method"] == "interval_counterexample"
    assert "interval_counterexample" in merged.message and "sampling said" in merged.message


def test_check_prove_end_to_end_reports_the_prover(tmp_path):
    from certify.cli import main

    out = tmp_path / "r.json"
    main(["check", str(DATA / "dip_barrier.toml"), "--prove", "--samples", "1000", "--quiet",
          "--json", str(out)])
    doc = json.loads(out.read_text())
    c = next(c for c in doc["conditions"] if c["id"] == "mcbf.bounds[wall]")
    assert c["status"] == "falsified"
    assert c["evidence"]["proof"]["method"] == "interval_counterexample"
    assert c["counterexample"]["extra"]["prover"] == "interval_counterexample"


def _proof_with(model, claim):
    return ProofFile(model.name, model.source, model.digest, model.text, {}, (claim,))


def test_unconfirmed_counterexample_keeps_the_sampling_verdict():
    """A wrong counterexample that (by a bug) passed verify is re-evaluated and rejected."""
    model = load_model(DATA / "dip_barrier.toml")
    cond = _bounds(model)
    res = cond.check(ST)
    claim = prove_condition(model, cond.id)
    cert = json.loads(json.dumps(claim.certificate))
    cert["cover"]["counterexample"]["point"] = {"x": "2"}  # B(2) = 1/3.75 > 0: no violation
    bad = replace(claim, certificate=cert)
    proof = _proof_with(model, bad)
    (check,) = verify_proof(proof).checks
    assert check.ok is False  # verify rejects it ...
    forged = {cond.id: replace(check, ok=True)}  # ... and if it did not, the merge still would
    (merged,) = merge_proof(model, [cond], [res], proof, forged, ST)
    assert merged.status == "passed"
    assert "sampling verdict stands" in merged.message
    assert merged.evidence["proof"]["confirmed"] is False


def test_counterexample_outside_int_s_is_not_a_falsification():
    model = load_model(DATA / "dip_barrier.toml")
    cond = _bounds(model)
    res = cond.check(ST)
    claim = prove_condition(model, cond.id)
    cert = json.loads(json.dumps(claim.certificate))
    cert["cover"]["counterexample"]["point"] = {"x": "0"}  # inside the unsafe set: B(0) = −4 < 0
    bad = replace(claim, certificate=cert)
    proof = _proof_with(model, bad)
    assert verify_proof(proof).checks[0].ok is False  # in the excluded disc
    forged = {cond.id: replace(verify_proof(proof).checks[0], ok=True)}
    (merged,) = merge_proof(model, [cond], [res], proof, forged, ST)
    assert merged.status == "passed" and "outside the condition's domain" in merged.message


@pytest.mark.parametrize("edit", [
    lambda c: c["certificate"]["cover"]["counterexample"]["point"].update(x="2"),
    lambda c: c["certificate"]["cover"]["counterexample"]["point"].update(x="1/4"),
    lambda c: c["certificate"]["cover"]["box"][0].__setitem__(0, "-1"),
    lambda c: c["certificate"]["cover"].update(exclude=None),
    lambda c: c["certificate"].update(part="alpha1"),
    lambda c: c["region"].update(box=[["-1", "1"]]),
])
def test_tampered_interval_counterexample_is_rejected(edit):
    model = load_model(DATA / "dip_barrier.toml")
    claim = prove_condition(model, "mcbf.bounds[wall]")
    doc = json.loads(json.dumps(_proof_with(model, claim).to_json()))
    assert verify_proof(parse_proof(doc)).ok
    edit(doc["claims"][0])
    try:
        rep = verify_proof(parse_proof(doc))
    except Exception as exc:  # malformed is a rejection too (exit 2)
        assert type(exc).__name__ == "ProofFileError"
        return
    assert not rep.ok


def test_certified_zero_of_regularity_is_reevaluated_before_it_falsifies():
    from certify.conditions.base import ConditionResult

    model = load_model(ROOT / "tests" / "data" / "sliding_bad.toml")
    cond = next(c for c in conditions_for(model) if c.id == "sliding.regularity[s1]")
    claim = prove_condition(model, cond.id)
    assert claim.verdict == "falsified" and claim.method == "certified_zero"
    proof = _proof_with(model, claim)
    checks = {c.id: c for c in verify_proof(proof).checks}
    assert checks[cond.id].ok, checks[cond.id].reason
    missed = ConditionResult(cond.id, cond.kind, cond.ref, cond.subject, "passed", 10, 0.5, "passed: (fake)")
    (merged,) = merge_proof(model, [cond], [missed], proof, checks, ST)
    assert merged.status == "falsified" and "certified zero" in merged.message
    assert merged.counterexample is not None and merged.counterexample.extra["prover"] == "certified_zero"
