"""A prover that cannot enclose an expression does not abort the check (red team, /tmp/redteam1).

Two models whose weights interval arithmetic cannot enclose:

* ``A_window_tanh``: the lifted bound needs the constant ``log(1 − tanh(4950))``; at 128 bits
  ``1 − tanh(4950)`` rounds to a ball containing 0, so its arb enclosure is undefined;
* ``A5_ramp``: ``w = … min(1, max(0, …))``; ``w'`` (Leibniz rule) has ``Heaviside``, which the
  interval compiler does not support.

Both used to end ``certify check --prove`` with exit 2 and lose every verdict.  Now the
condition whose prover gives up is ``not_proved`` with the reason (a claim without a
certificate, which verify never counts), and the check's other verdicts stand.  Genuine bad
input (an unbounded region) is still an error.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import sympy as sp

import certify
from certify.cli import main
from certify.errors import UsageError
from certify.prove import prove_condition, read_proof, verify_proof
from certify.prove._arb_eval import EnclosureError
from certify.prove.lift import enclose

TANH = """\
format = "certify/1"
[model]
name = "A_window_tanh"
delay_bound = 1.0
[parameters]
A = 0.1
K = 10000.0
[[subsystem]]
name = "s1"
states = ["x"]
inputs = ["u"]
f = ["0"]
g = [["1"]]
region = [[-1.0, 1.0]]
[[lyapunov]]
subsystem = "s1"
V1 = "x**2"
V2 = "integral((exp(2*theta) + A*(1 - tanh(K*(theta + 0.505)))/2)*x**2, -1, 0)"
rho = "0.1*s"
"""

RAMP = """\
format = "certify/1"
[model]
name = "A5_ramp_1e-8"
delay_bound = 1.0
[parameters]
A = 0.1
[[subsystem]]
name = "s1"
states = ["x"]
inputs = ["u"]
f = ["0"]
g = [["1"]]
region = [[-1.0, 1.0]]
[[lyapunov]]
subsystem = "s1"
V1 = "x**2"
V2 = "integral((exp(2*theta) + A*min(1, max(0, (-0.5037 - theta)/0.00000001)))*x**2, -1, 0)"
rho = "0.1*s"
"""

# model text, the conditions whose prover cannot enclose, what the reason must say
CASES = {
    "tanh": (TANH, ("mclf.decrease[s1]",),
             ("cannot enclose the constant", "interval arithmetic", "128 bits")),
    "ramp": (RAMP, ("mclf.decrease[s1]", "dscp[s1]"),
             ("not proved: cannot enclose Heaviside(", "in interval arithmetic", "Min/Max")),
}
IDS = ["mclf.bounds[s1]", "mclf.decrease[s1]", "dscp[s1]", "mclf.small_gain"]
FAST = ["--samples", "300", "--no-search", "--quiet", "--jobs", "1"]


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "model.toml"
    p.write_text(text, encoding="utf-8")
    return p


def _check(tmp_path: Path, model: Path, *args: str) -> tuple[int, dict]:
    out = tmp_path / f"r{len(args)}.json"
    code = main(["check", str(model), *FAST, "--json", str(out), *args])
    return code, json.loads(out.read_text(encoding="utf-8"))


def _exit_code(doc: dict) -> int:
    st = [c["status"] for c in doc["conditions"]]
    return 1 if "falsified" in st else 3 if "inconclusive" in st else 0


def _misleading(reason: str) -> None:
    assert "box []" not in reason and "shrink the model's region" not in reason


@pytest.mark.parametrize("case", sorted(CASES))
def test_check_prove_keeps_every_verdict(tmp_path, case):
    text, affected, says = CASES[case]
    model = _write(tmp_path, text)
    plain_code, plain = _check(tmp_path, model)
    code, doc = _check(tmp_path, model, "--prove")
    assert code != 2 and code == _exit_code(doc)
    assert [c["id"] for c in doc["conditions"]] == [c["id"] for c in plain["conditions"]] == IDS
    before = {c["id"]: c for c in plain["conditions"]}
    for c in doc["conditions"]:
        proof = c["evidence"].get("proof") or {}
        if c["status"] != before[c["id"]]["status"]:  # only a re-verified proof changes a verdict
            assert c["status"] == "proved" and proof.get("verdict") == "proved" and proof["reverified"]
    for cid in affected:
        c = next(c for c in doc["conditions"] if c["id"] == cid)
        # the sampled verdict survives; the proof evidence says why it is not proved
        assert c["status"] == before[cid]["status"] and c["status"] != "proved"
        proof = c["evidence"]["proof"]
        assert proof["verdict"] == "not_proved" and proof["method"] == "none"
        for s in says:
            assert s in proof["reason"], (s, proof["reason"])
        _misleading(proof["reason"])
        claim = doc["proof"]["claims"][cid]
        assert claim["verdict"] == "not_proved" and claim["reverified"] is None
    # small gain is proved exactly either way
    assert next(c for c in doc["conditions"] if c["id"] == "mclf.small_gain")["status"] == "proved"
    assert plain_code in (0, 1, 3)


@pytest.mark.parametrize("case", sorted(CASES))
def test_certify_prove_marks_unenclosable_claims_unproved(tmp_path, case, capsys):
    text, affected, says = CASES[case]
    model = _write(tmp_path, text)
    out = tmp_path / "p.json"
    assert main(["prove", str(model), "--out", str(out)]) == 0
    proof = read_proof(out)
    claims = {c.id: c for c in proof.claims}
    skipped = {n.id for n in proof.not_attempted}
    assert set(claims) | skipped == set(IDS)
    for cid in affected:
        c = claims[cid]
        assert c.verdict == "not_proved" and c.certificate is None and c.method == "none"
        assert all(s in c.reason for s in says if not s.startswith("not proved")), c.reason
        _misleading(c.reason)
    capsys.readouterr()
    # verify: the proved claims re-check as before, the unproved ones have nothing to check
    assert main(["verify", str(out), "--model", str(model)]) == 0
    printed = capsys.readouterr().out
    rep = verify_proof(proof)
    assert rep.ok and rep.complete
    checks = {c.id: c for c in rep.checks}
    for cid in affected:
        assert checks[cid].ok is None and f"{cid}: not_proved" in printed
    proved = [cid for cid, c in claims.items() if c.verdict == "proved"]
    assert "mclf.small_gain" in proved and all(checks[cid].ok for cid in proved)


def test_forged_proved_claim_that_cannot_be_enclosed_fails_verify(tmp_path):
    """The file stays strict: a claim marked proved whose re-check cannot enclose the margin
    fails (exit 1), it is not skipped and not an abort."""
    model = _write(tmp_path, RAMP)
    out = tmp_path / "p.json"
    assert main(["prove", str(model), "--out", str(out)]) == 0
    doc = json.loads(out.read_text(encoding="utf-8"))
    for c in doc["claims"]:
        if c["id"] == "dscp[s1]":
            c.update(verdict="proved", method="dscp_scaling", certificate={"C": "1", "kappa": "1"})
        if c["id"] == "mclf.decrease[s1]":
            c.update(verdict="proved", method="lifted_bound", certificate={"branches": []})
    bad = tmp_path / "forged.json"
    bad.write_text(json.dumps(doc), encoding="utf-8")
    assert main(["verify", str(bad)]) == 1
    rep = certify.verify(bad)
    assert not rep.ok
    checks = {c.id: c for c in rep.checks}
    for cid in ("dscp[s1]", "mclf.decrease[s1]"):
        assert checks[cid].ok is False and "cannot enclose Heaviside(" in checks[cid].reason


def test_python_api_prove_and_prove_condition():
    m = certify.loads_model(RAMP)
    proof = certify.prove(m)
    by_id = {c.id: c for c in proof.claims}
    assert by_id["dscp[s1]"].verdict == "not_proved"
    assert by_id["mclf.small_gain"].verdict == "proved"
    one = prove_condition(m, "dscp[s1]")
    assert one.verdict == "not_proved" and one.reason.startswith("not proved: cannot enclose Heaviside(")
    assert certify.verify(proof).ok


def test_enclose_message_names_the_box_and_gives_no_wrong_advice():
    x = sp.Symbol("x")
    c = sp.log(1 - sp.tanh(4950))  # well defined, but 1 - tanh(4950) ≈ 1e-4300 rounds to 0 at 128 bits
    with pytest.raises(EnclosureError) as e:
        enclose(c, [])
    assert isinstance(e.value, UsageError)  # callers catching UsageError keep working
    assert "the constant" in str(e.value) and "128 bits" in str(e.value)
    _misleading(str(e.value))
    with pytest.raises(EnclosureError) as e:
        enclose(sp.log(x), [(x, -1, 1)])
    assert "x in [-1, 1]" in str(e.value)
    _misleading(str(e.value))
    with pytest.raises(EnclosureError, match=r"Heaviside.*Min/Max"):
        enclose(sp.Heaviside(x), [(x, -1, 1)])


def test_bad_input_is_still_an_error(tmp_path, capsys):
    """An unbounded region is bad input (the loader refuses it): exit 2, one clear line."""
    model = _write(tmp_path, RAMP.replace("region = [[-1.0, 1.0]]", 'region = [["-1e400", "1e400"]]'))
    assert main(["check", str(model), *FAST, "--prove"]) == 2
    assert main(["prove", str(model), "--out", str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err
    assert "not a finite number" in err
