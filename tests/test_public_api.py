"""The public API: ``certify.__all__``, the README's example run as written, types, argument errors."""

from __future__ import annotations

import ast
import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import certify
from certify.cli import main

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
TYPED = ROOT / "tests" / "data" / "api_typing.py"


def readme_example() -> str:
    """The ```python block of the README's "Python API" section."""
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## Python API"):]
    m = re.search(r"```python\n(.*?)```", section, re.S)
    assert m is not None, "README: no ```python block under ## Python API"
    return m.group(1)


def test_every_public_name_exists_and_the_example_imports_only_certify_and_numpy() -> None:
    for name in certify.__all__:
        assert hasattr(certify, name), name
    assert set(dir(certify)) == set(certify.__all__)  # no stray imports shown as API
    for name in ("check", "prove", "verify", "simulate", "write_report", "load_model", "Model",
                 "CheckSettings", "CheckReport", "ConditionResult", "SimulationResult", "strategies",
                 "CertifyError", "ModelError", "UsageError", "ProofFileError"):
        assert name in certify.__all__, name
    assert certify.strategies.__name__ == "certify.strategies"
    tree = ast.parse(readme_example())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not any(isinstance(n, ast.ImportFrom) for n in ast.walk(tree))
    assert imported <= {"certify", "numpy"}, imported
    # certify.X.Y in the example: only top-level names
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                and node.value.id == "certify":
            assert node.attr in certify.__all__, node.attr


def test_readme_example_runs_as_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "models").symlink_to(ROOT / "models")
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {"__name__": "readme"}
    exec(compile(readme_example(), str(README), "exec"), namespace)
    report = namespace["report"]
    assert isinstance(report, certify.CheckReport)
    assert namespace["document"] == report.to_json()
    assert isinstance(namespace["run"], certify.SimulationResult)
    assert (tmp_path / "certify-report" / "scalar_delay" / "index.html").is_file()


def test_check_is_what_certify_check_writes(tmp_path: Path) -> None:
    model_path = str(ROOT / "tests" / "data" / "sliding_good.toml")
    out = tmp_path / "r.json"
    assert main(["check", model_path, "--samples", "300", "--seed", "3", "--json", str(out),
                 "--quiet", "--jobs", "1"]) == 0
    report = certify.check(certify.load_model(model_path), certify.CheckSettings(samples=300, seed=3))
    cli_doc, api_doc = json.loads(out.read_text()), report.to_json()
    for doc in (cli_doc, api_doc):
        doc.pop("timing", None)
    assert cli_doc == api_doc


@pytest.mark.parametrize(("call", "message"), [
    (lambda m: certify.check("models/x.toml"), "model='models/x.toml' must be a Model"),
    (lambda m: certify.check(m, {"samples": 5}), "settings={'samples': 5} must be a CheckSettings"),
    (lambda m: certify.check(m, jobs=0), "jobs=0 must be a positive integer"),
    (lambda m: certify.check(m, jobs=True), "jobs=True must be a positive integer"),
    (lambda m: certify.check(m, prove="yes"), "prove='yes' must be True or False"),
    (lambda m: certify.check(m, workers=-1), "workers=-1 must be a positive integer"),
    (lambda m: certify.check(m, proof_out="p.json"), "proof_out='p.json' needs prove=True"),
    (lambda m: certify.check(m, workers=2), "apply to models with families"),
    (lambda m: certify.simulate(m, "sontag", t_final=-1.0), "t_final=-1.0 must be a positive number"),
    (lambda m: certify.simulate(m, "sontag", step=float("nan")), "step=nan must be a positive number"),
    (lambda m: certify.simulate(m, 3), "controller=3 must be a controller name"),
    (lambda m: certify.prove(m, barriers=None), "barriers=None must be True or False"),
    (lambda m: certify.verify(3), "proof=3 must be a path"),
    (lambda m: certify.write_report(m, 5), "out_dir=5 must be a path"),
])
def test_bad_arguments_are_named_with_their_value(call, message) -> None:
    model = certify.load_model(ROOT / "models" / "scalar_delay.toml")
    with pytest.raises(certify.UsageError, match=re.escape(message)):
        call(model)


def test_prove_and_simulate_are_callable_and_still_the_package_and_module() -> None:
    import certify.prove.sos as sos
    import certify.simulate as simulate_module
    from certify.prove import prove_model
    from certify.simulate import simulate

    assert callable(certify.prove) and callable(certify.simulate)
    assert certify.prove.prove_model is prove_model and sos.__name__ == "certify.prove.sos"
    assert simulate_module.simulate is simulate and certify.simulate.simulate is simulate
    with pytest.raises(certify.ProofFileError, match="no such file"):
        certify.verify("does/not/exist.json")


def test_import_certify_stays_light() -> None:
    """``certify --help`` imports the package: the checkers, provers and plots load on first use."""
    code = ("import sys, certify; certify.load_model; "
            "print(sorted(m for m in ('certify._api', 'certify.prove', 'certify.report.build', "
            "'certify.simulate', 'matplotlib', 'cvxpy') if m in sys.modules))")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "[]"


#: the snippet is checked against certify's own annotations; the big untyped dependencies
#: are not followed (they would cost a minute of a cold mypy run and check nothing of ours)
MYPY_INI = """\
[mypy]
follow_imports = silent
ignore_missing_imports = True

[mypy-sympy.*,scipy.*,matplotlib.*,cvxpy.*,hypothesis.*,rich.*,flint.*,dask.*,distributed.*,mpmath.*]
follow_imports = skip
"""


@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy is not installed")
def test_public_api_typechecks(tmp_path: Path) -> None:
    ini = tmp_path / "mypy.ini"
    ini.write_text(MYPY_INI)
    bad = tmp_path / "bad.py"
    bad.write_text("import certify\nn: int = certify.check(certify.load_model('m.toml'))\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-m", "mypy", "--config-file", str(ini), "--cache-dir",
                          str(tmp_path / "cache"), str(TYPED), str(bad)],
                         capture_output=True, text=True, env=env, cwd=ROOT)
    errors = [line for line in out.stdout.splitlines() if ": error:" in line]
    # the typed use passes; a wrong use fails, so mypy does see the public types
    assert not [e for e in errors if TYPED.name in e], out.stdout + out.stderr
    assert len(errors) == 1 and '"CheckReport"' in errors[0], out.stdout + out.stderr
