"""The verdict per theorem (certify.report.theorems): the rules, table-driven, and the catalogue."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from certify.conditions.catalogue import CATALOGUE
from certify.report.theorems import THEOREMS, theorem_verdict, theorem_verdicts, verdict_of


@pytest.mark.parametrize("statuses, missing, expected", [
    (["proved", "proved"], False, "supported (proved)"),
    (["proved", "passed"], False, "supported on samples"),
    (["passed", "passed"], False, "supported on samples"),
    (["proved", "falsified", "passed"], False, "not supported"),
    (["falsified", "inconclusive"], False, "not supported"),
    (["proved", "inconclusive"], False, "undecided"),
    (["passed", "inconclusive"], False, "undecided"),
    (["proved", "proved"], True, "undecided"),
    (["falsified"], True, "not supported"),
    ([], False, "not applicable"),
])
def test_rules(statuses, missing, expected):
    assert verdict_of(statuses, missing) == expected


def _c(cid: str, status: str):
    return SimpleNamespace(id=cid, kind=cid.split("[", 1)[0], status=status)


def _model(statuses: dict[str, str], subjects=("a",), barriers=("b",)):
    """Conditions of a model with one subsystem and one barrier, statuses by kind (default passed)."""
    out = []
    for c in CATALOGUE:
        names = ([""] if c.subject == "network" else barriers if c.subject == "barrier" else subjects)
        for n in names:
            out.append(_c(f"{c.kind}[{n}]" if n else c.kind, statuses.get(c.kind, "passed")))
    return out


def test_theorems_read_the_catalogue():
    t1, t2, t3 = THEOREMS
    assert set(t1.kinds) == {"mclf.bounds", "mclf.decrease", "mclf.small_gain", "dscp"}
    assert set(t2.kinds) == {"mcbf.bounds", "mcbf.decrease", "mcbf.small_gain"}
    assert set(t3.kinds) == {"sliding.boundary", "sliding.manifold", "sliding.regularity"}
    assert set(t3.assumes) == set(t1.kinds + t2.kinds) - {"dscp"}
    assert "Def. 5" in t1.hypotheses and "eq. (16)" in t3.hypotheses


@pytest.mark.parametrize("statuses, expected", [
    ({}, ("supported on samples",) * 3),
    ({k.kind: "proved" for k in CATALOGUE}, ("supported (proved)",) * 3),
    # a falsified DSCP sinks Theorem 1 only: Theorem 3 does not use (6)
    ({"dscp": "falsified"}, ("not supported", "supported on samples", "supported on samples")),
    # Theorem 3 takes Def. 4 and Def. 6 from the others
    ({"mclf.decrease": "falsified"}, ("not supported", "supported on samples", "not supported")),
    ({"mcbf.bounds": "inconclusive"}, ("supported on samples", "undecided", "undecided")),
    ({"sliding.regularity": "falsified", "mcbf.bounds": "inconclusive"},
     ("supported on samples", "undecided", "not supported")),
])
def test_theorems_on_a_model(statuses, expected):
    got = theorem_verdicts(_model(statuses))
    assert tuple(v.verdict for v in got) == expected


def test_failing_conditions_and_their_origin():
    conds = _model({"mclf.decrease": "falsified", "sliding.manifold": "inconclusive"}, subjects=("a", "b"))
    v3 = theorem_verdicts(conds)[2]
    assert v3.falsified == ("mclf.decrease[a]", "mclf.decrease[b]")
    assert v3.inconclusive == ("sliding.manifold[a]", "sliding.manifold[b]")
    assert v3.from_assumed == v3.falsified
    assert v3.to_json()["verdict"] == "not supported"


def test_not_applicable_and_missing_kinds():
    only_lyapunov = [c for c in _model({}) if c.kind.startswith(("mclf", "dscp"))]
    v1, v2, v3 = theorem_verdicts(only_lyapunov)
    assert [v.verdict for v in (v1, v2, v3)] == ["supported on samples", "not applicable", "not applicable"]
    # sliding functionals without barriers: Theorem 3 lacks its MCBFs
    no_barriers = [c for c in _model({}) if not c.kind.startswith("mcbf")]
    v3 = theorem_verdict(THEOREMS[2], no_barriers)
    assert v3.verdict == "undecided"
    assert set(v3.missing) == {"mcbf.bounds", "mcbf.decrease", "mcbf.small_gain"}
