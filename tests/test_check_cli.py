"""`certify check`: exit codes, JSON document, determinism."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from certify.cli import main

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"


def _run(tmp_path, *args):
    out = tmp_path / "r.json"
    code = main(["check", *map(str, args), "--samples", "600", "--quiet", "--json", str(out)])
    return code, (json.loads(out.read_text()) if out.exists() else None)


def test_passing_model_exit_0_and_json(tmp_path):
    code, doc = _run(tmp_path, DATA / "network_passes.toml", "--seed", "3")
    assert code == 0
    assert doc["format"] == "certify-result/1" and doc["model"] == "network_passes" and doc["seed"] == 3
    ids = {c["id"] for c in doc["conditions"]}
    assert {"mclf.decrease[s1]", "mclf.bounds[s2]", "dscp[s1]", "mclf.small_gain"} <= ids
    for c in doc["conditions"]:
        assert c["status"] in ("proved", "passed")
        keys = {"id", "kind", "ref", "status", "samples", "worst_margin", "message", "counterexample"}
        assert set(c) >= keys
    assert doc["summary"]["falsified"] == 0


def test_falsified_exit_1_with_counterexample(tmp_path):
    code, doc = _run(tmp_path, ROOT / "models" / "scalar_delay.toml", "--set", "b=3", "--set", "r=0.1")
    assert code == 1
    dec = next(c for c in doc["conditions"] if c["id"] == "mclf.decrease[s1]")
    assert dec["status"] == "falsified" and dec["subsystem"] == "s1"
    cex = dec["counterexample"]
    assert cex["theta"] and cex["states"]["x"] and cex["margin"] < 0 and cex["features"]


def test_same_seed_identical_json(tmp_path):
    a = tmp_path / "a"
    b = tmp_path / "b"
    a.mkdir()
    b.mkdir()
    _, d1 = _run(a, DATA / "dscp_fails.toml", "--seed", "7")
    _, d2 = _run(b, DATA / "dscp_fails.toml", "--seed", "7")
    assert d1 == d2


@pytest.mark.parametrize("args", [["nonexistent.toml"], [str(DATA / "dscp_holds.toml"), "--set", "nope=1"]])
def test_bad_input_exit_2(tmp_path, args):
    assert main(["check", *args, "--quiet"]) == 2


def test_bad_samples_exit_2():
    assert main(["check", str(DATA / "dscp_holds.toml"), "--samples", "0", "--quiet"]) == 2


def test_prove_on_a_large_family_is_refused_with_exit_2(tmp_path, capsys):
    """--prove would derive every condition over the whole network: a clear error, not a hang."""
    from certify._api import FAMILY_PROVE_MAX

    p = FAMILY_PROVE_MAX + 1
    code, doc = _run(tmp_path, ROOT / "models" / "ring.toml", "--set", f"p={p}", "--prove")
    err = capsys.readouterr().err
    assert code == 2 and doc is None
    assert f"{p} subsystems" in err and "Run without --prove" in err and "Traceback" not in err
