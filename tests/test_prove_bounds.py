"""Provers of Def. 4(i), Def. 6(i) on the whole domain and of Theorem 3 (issue: proved, not passed).

Each new certificate kind gets a tampering table (every edit rejected by verify) and a
property test: random true claims proved, random false ones never proved.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from certify.errors import ProofFileError
from certify.model.loader import load_model, loads_model
from certify.prove import ProofFile, parse_proof, prove_condition, verify_proof

ROOT = Path(__file__).resolve().parents[1]
GOOD = ROOT / "tests" / "data" / "sliding_good.toml"
BAD = ROOT / "tests" / "data" / "sliding_bad.toml"


def _doc(model, claim) -> dict:
    return json.loads(json.dumps(ProofFile(model.name, model.source, model.digest, model.text, {},
                                           (claim,)).to_json()))


def _rejected(doc: dict) -> bool:
    try:
        return not verify_proof(parse_proof(doc)).ok
    except ProofFileError:
        return True


def _first_leaf(node: dict) -> dict:
    while "children" in node:
        node = node["children"][0]
    return node


@pytest.fixture(scope="module")
def good():
    return load_model(GOOD)


@pytest.fixture(scope="module")
def bad():
    return load_model(BAD)


def _c(doc):
    return doc["claims"][0]


# --------------------------------------------------------------------------- tampering tables
RECIPROCAL_EDITS = [
    lambda c: c["certificate"].update(c="2"),
    lambda c: c["region"].update(inverse_B="2*h"),
    lambda c: c["region"].update(s_range=["0", "100"]),
    lambda c: c.update(statement=c["statement"].replace("> 0", ">= 0")),
    lambda c: c["certificate"].update(alpha1={"identity": True}),
    lambda c: c.update(kind="mclf.bounds"),
]


@pytest.mark.parametrize("edit", RECIPROCAL_EDITS)
def test_reciprocal_identity_tampering(good, edit):
    claim = prove_condition(good, "mcbf.bounds[wall]")
    assert claim.verdict == "proved" and claim.method == "reciprocal_identity"
    doc = _doc(good, claim)
    assert not _rejected(doc)
    edit(_c(doc))
    assert _rejected(doc)


LYAP_EDITS = [
    lambda c: c["certificate"].update(epsilon="1"),
    lambda c: c["certificate"]["sos"].update(epsilon="1"),
    lambda c: c["certificate"]["sos"]["blocks"][0]["gram"][0].__setitem__(0, "1/1000"),
    lambda c: c["region"].update(equilibrium={"x": "1"}),
    lambda c: c.update(statement=c["statement"].replace(">=", ">")),
    lambda c: _first_leaf(c["certificate"]["V2_cover"]["tree"]).update(leaf="open"),
]


@pytest.mark.parametrize("edit", LYAP_EDITS)
def test_lyapunov_definite_tampering(edit):
    model = load_model(ROOT / "models" / "scalar_delay.toml")
    claim = prove_condition(model, "mclf.bounds[s1]")
    assert claim.verdict == "proved" and claim.method == "lyapunov_definite", claim.reason
    doc = _doc(model, claim)
    assert not _rejected(doc)
    edit(_c(doc))
    assert _rejected(doc)


NONVANISHING_EDITS = [
    lambda c: _first_leaf(c["certificate"]["cover"]["tree"]).update(leaf="excluded"),
    lambda c: c["certificate"]["cover"].update(constraint=None),
    lambda c: c["certificate"]["cover"]["box"][0].__setitem__(1, "1"),
    lambda c: c["region"].update(barriers=[]),
    lambda c: c.update(statement=c["statement"].replace("∂S", "S")),
    lambda c: c.update(kind="sliding.regularity", id="sliding.regularity[s1]"),
]


@pytest.mark.parametrize("edit", NONVANISHING_EDITS)
def test_interval_nonvanishing_tampering(good, edit):
    claim = prove_condition(good, "sliding.boundary[s1]")
    assert claim.verdict == "proved" and claim.method == "interval_nonvanishing", claim.reason
    doc = _doc(good, claim)
    assert not _rejected(doc)
    edit(_c(doc))
    assert _rejected(doc)


ZERO_EDITS = [
    lambda c: c["certificate"].update(center=["1/2"]),
    lambda c: c["certificate"].update(radius=["0"]),
    lambda c: c["certificate"].update(center=["1/1000"], radius=["1/1000000000000"]),
    lambda c: c["certificate"].update(preconditioner=[["-1/2"]]),
    lambda c: c["certificate"].update(system="G2"),
    lambda c: c["certificate"].update(unknowns=["y"]),
    lambda c: c["certificate"].update(center=["2"], radius=["1/1024"]),
]


@pytest.mark.parametrize("edit", ZERO_EDITS)
def test_certified_zero_tampering(bad, edit):
    claim = prove_condition(bad, "sliding.regularity[s1]")
    assert claim.verdict == "falsified" and claim.method == "certified_zero", claim.reason
    doc = _doc(bad, claim)
    assert not _rejected(doc)
    edit(_c(doc))
    assert _rejected(doc)


def test_termwise_manifold_on_the_robots_and_tampering():
    model = load_model(ROOT / "models" / "robots_repaired.toml")
    claim = prove_condition(model, "sliding.manifold[r1]")
    assert claim.verdict == "proved" and claim.method == "termwise_positive", claim.reason
    doc = _doc(model, claim)
    assert not _rejected(doc)
    for edit in (lambda c: c["region"]["reciprocal_terms"][0].update(power=2),
                 lambda c: c["certificate"]["terms"].pop(),
                 lambda c: _first_leaf(c["certificate"]["terms"][0]["cover"]["tree"]).update(leaf="open"),
                 lambda c: c.update(statement=c["statement"].replace("vacuously", "")),
                 lambda c: c["region"]["nonnegative_terms"].pop()):
        d = json.loads(json.dumps(doc))
        edit(_c(d))
        assert _rejected(d)
    # and the robots' barrier bounds are proved on all of Int(S), not minus a disc
    bb = prove_condition(model, "mcbf.bounds[r1_o1]")
    assert bb.verdict == "proved" and bb.method == "reciprocal_identity"
    assert verify_proof(parse_proof(_doc(model, bb))).ok


def test_regularity_of_the_good_model_is_proved_and_bad_manifold_is_not(good, bad):
    reg = prove_condition(good, "sliding.regularity[s1]")
    assert reg.verdict == "proved" and verify_proof(parse_proof(_doc(good, reg))).ok
    man = prove_condition(bad, "sliding.manifold[s1]")  # U = 0 at x = 1 ∈ ∂S: (17) is false
    assert man.verdict != "proved"


# --------------------------------------------------------------------------- properties
SCALAR = """
format = "certify/1"
[model]
name = "p"
delay_bound = 1.0
[[subsystem]]
name = "s1"
states = ["x"]
inputs = ["u"]
f = ["-x"]
g = [["1"]]
region = [[-2.0, 2.0]]
initial = ["1.5"]
[[lyapunov]]
subsystem = "s1"
V1 = "{v1}"
V2 = "{v2}"
[[barrier]]
name = "w"
subsystem = "s1"
h = "x**2 - 1/4"
B1 = "{b1}"
eta = "s"
"""


@settings(max_examples=12, deadline=None)
@given(a=st.integers(-3, 3), b=st.integers(-3, 3), c=st.integers(-3, 3), k=st.integers(-2, 2))
def test_random_bounds_claims(a, b, c, k):
    """V1 = a x² + b x⁴ is positive definite iff a > 0, b >= 0 (or a = 0 < b: definite, SOS
    with ε fails at 0 — never proved wrongly); V2 = c ∫x² >= 0 iff c >= 0; B = 1/(k h) > 0 on
    Int(S) iff k > 0.  Proved claims must be true, and must re-verify."""
    text = SCALAR.format(v1=f"{a}*x**2 + {b}*x**4", v2=f"{c}*integral(x**2, -1, 0)",
                         b1=f"1/({k}*(x**2 - 1/4))" if k else "1/(x**2 - 1/4) - 1")
    model = loads_model(text)
    ly = prove_condition(model, "mclf.bounds[s1]")
    if ly.verdict == "proved":
        assert a > 0 and b >= 0 and c >= 0
        assert verify_proof(parse_proof(_doc(model, ly))).ok
    elif a > 0 and b >= 0 and c >= 0:
        pytest.fail(f"a true bound was not proved: {ly.reason}")
    bb = prove_condition(model, "mcbf.bounds[w]")
    if getattr(bb, "method", "") == "reciprocal_identity":
        assert k > 0 and verify_proof(parse_proof(_doc(model, bb))).ok
    else:
        assert k <= 0
