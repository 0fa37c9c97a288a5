"""Every JSON document certify writes is strict RFC 8259: no bare ``Infinity``/``NaN`` tokens.

Non-finite numbers are the strings ``"Infinity"``, ``"-Infinity"``, ``"NaN"`` (README, "JSON
documents"); the readers take them back.  ``parse_constant`` is only called by ``json.loads``
for the non-standard tokens, so raising there is a strict parser.
"""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path

import numpy as np
import pytest

from certify import _json
from certify.cli import main
from certify.prove.proof_file import Claim, ProofFile, dumps_proof, read_proof, write_proof

ROOT = Path(__file__).resolve().parents[1]
MODELS = sorted((ROOT / "models").glob("*.toml")) + sorted((ROOT / "tests" / "data").glob("*.toml"))
#: fast models whose checks meet non-finite numbers (dscp's r = ∞, a NaN margin, r → ∞ at 0)
NONFINITE = {"delay_margin", "nan_margin", "dscp_fails"}


def strict_loads(text: str):
    def refuse(token: str):
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


def _nonfinite_strings(doc) -> int:
    if isinstance(doc, dict):
        return sum(_nonfinite_strings(v) for v in doc.values())
    if isinstance(doc, list):
        return sum(_nonfinite_strings(v) for v in doc)
    return int(isinstance(doc, str) and doc in _json.NONFINITE)


def test_the_helper_writes_nonfinite_numbers_as_strings_and_reads_them_back():
    doc = {"a": math.inf, "b": [-math.inf, math.nan, 1.5], "c": np.float64("inf"),
           "d": np.array([1.0, np.nan]), "e": np.int64(3), "f": (np.float32(2.5), None, True)}
    text = _json.dumps(doc)
    back = strict_loads(text)
    assert back == {"a": "Infinity", "b": ["-Infinity", "NaN", 1.5], "c": "Infinity",
                    "d": [1.0, "NaN"], "e": 3, "f": [2.5, None, True]}
    assert _json.number(back["a"]) == math.inf and _json.number(back["b"][0]) == -math.inf
    assert math.isnan(_json.number(back["b"][1])) and _json.number(1) == 1.0
    with pytest.raises(ValueError):
        _json.number("inf")  # not one of the documented spellings
    # the spellings are the ones float() reads
    assert all(float(k) == v or math.isnan(v) for k, v in _json.NONFINITE.items())


def test_finite_documents_are_byte_identical_to_json_dumps():
    doc = {"x": [1.0, 2.5e-300, -0.0, 1e300], "y": {"z": "∫", "n": None}, "t": (1, 2)}
    assert _json.dumps(doc, indent=2, ensure_ascii=False) == json.dumps(doc, indent=2, ensure_ascii=False)


def _writers_outside_the_helper() -> list[str]:
    """``json.dump``/``json.dumps`` calls in certify/ whose result is written somewhere."""
    # in-memory uses: canonical forms for comparison and hashing, a parse-back of what a file
    # would hold, and text inside an HTML page
    allowed = {("conditions/inprocess.py", "dumps"), ("conditions/registry.py", "dumps"),
               ("prove/certificate.py", "dumps"), ("prove/emptiness.py", "dumps"),
               ("report/html.py", "dumps"), ("prove/interval.py", "dumps"),
               ("prove/proof_file.py", "dumps")}  # a placeholder string only, see dumps_proof
    found = []
    for path in sorted((ROOT / "certify").rglob("*.py")):
        rel = path.relative_to(ROOT / "certify").as_posix()
        if rel == "_json.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and isinstance(node.func.value, ast.Name) and node.func.value.id == "json"
                    and node.func.attr in ("dump", "dumps") and (rel, node.func.attr) not in allowed):
                found.append(f"{rel}:{node.lineno} json.{node.func.attr}")
    return found


def test_every_writer_goes_through_the_strict_helper():
    assert _writers_outside_the_helper() == []


def _check_json(model: Path, tmp_path: Path, capsys) -> dict:
    out = tmp_path / f"{model.stem}.json"
    code = main(["check", str(model), "--samples", "50", "--no-search", "--quiet", "--jobs", "1",
                 "--json", str(out)])
    capsys.readouterr()
    assert code in (0, 1, 3)
    return strict_loads(out.read_text(encoding="utf-8"))


@pytest.mark.parametrize("model", [m for m in MODELS if m.stem in NONFINITE], ids=lambda m: m.stem)
def test_check_json_is_strict_where_numbers_are_not_finite(model, tmp_path, capsys):
    doc = _check_json(model, tmp_path, capsys)
    assert doc["format"] == "certify-result/1" and doc["conditions"]


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS, ids=lambda m: f"{m.parent.name}/{m.stem}")
def test_check_json_of_every_model_is_strict(model, tmp_path, capsys):
    """(about 3 min for all of them, the robots the longest: behind -m slow)"""
    doc = _check_json(model, tmp_path, capsys)
    assert doc["format"] == "certify-result/1"


def test_the_dscp_infinity_is_the_string_and_the_counterexample_is_intact(tmp_path, capsys):
    doc = _check_json(ROOT / "models" / "delay_margin.toml", tmp_path, capsys)
    dscp = next(c for c in doc["conditions"] if c["id"] == "dscp[s1]")
    assert dscp["status"] == "falsified"
    assert "Infinity" in dscp["counterexample"]["extra"]["sup_r"]


def test_report_of_delay_margin_writes_strict_json(tmp_path, capsys):
    out = tmp_path / "rep"
    code = main(["report", str(ROOT / "models" / "delay_margin.toml"), "--samples", "200",
                 "--simulate", "no", "--jobs", "1", "--out", str(out)])
    capsys.readouterr()
    assert code == 1  # decrease and dscp are falsified (models/README.md)
    doc = strict_loads((out / "result.json").read_text(encoding="utf-8"))
    assert _nonfinite_strings(doc) > 0
    assert (out / "index.html").is_file() and (out / "summary.md").is_file()


def test_proof_files_are_strict_and_verify_reads_them_back(tmp_path):
    claim = Claim(id="mclf.small_gain", kind="mclf.small_gain", subject="network", ref="Def. 4(iii)",
                  method="none", verdict="not_proved", statement="ρ(M) < 1", region={"box": []},
                  certificate={"spectral_radius": math.inf, "tree": {"leaf": [math.nan]}},
                  reason="overflow", seconds=math.inf)
    proof = ProofFile("m", "m.toml", "0" * 64, "", {}, (claim,))
    text = dumps_proof(proof)
    doc = strict_loads(text)
    assert doc["claims"][0]["certificate"] == {"spectral_radius": "Infinity", "tree": {"leaf": ["NaN"]}}
    back = read_proof(write_proof(proof, tmp_path / "p.json"))
    assert back.claims[0].seconds == math.inf
    # a file with the bare token (written before) still reads
    (tmp_path / "old.json").write_text(text.replace('"seconds": "Infinity"', '"seconds": Infinity'))
    assert read_proof(tmp_path / "old.json").claims[0].seconds == math.inf


def test_committed_proofs_verify_after_a_strict_rewrite(tmp_path, capsys):
    """What verify re-checks does not change when a proof file is written by the strict writer."""
    src = ROOT / "proofs" / "scalar_delay.json"
    rewritten = write_proof(read_proof(src), tmp_path / "scalar_delay.json")
    strict_loads(rewritten.read_text(encoding="utf-8"))
    assert main(["verify", str(src), "-q"]) == main(["verify", str(rewritten), "-q"]) == 0
    capsys.readouterr()


def test_simulate_json_is_strict(tmp_path, capsys):
    out = tmp_path / "s.json"
    main(["simulate", str(ROOT / "models" / "delay_margin.toml"), "--t-final", "2", "--json", str(out)])
    capsys.readouterr()
    doc = strict_loads(out.read_text(encoding="utf-8"))
    assert doc["steps"] > 0
