"""``certify show`` end to end (subprocess): output, exit codes, no tracebacks."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODEL = str(ROOT / "models" / "scalar_delay.toml")


def _run(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200"}
    return subprocess.run([sys.executable, "-m", "certify", "show", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=60)


def test_show_scalar_delay_prints_a_and_b() -> None:
    r = _run(MODEL)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "a_s1" in out and "b_s1" in out
    # a_1 = L_f V1 + D⁺V2 + ρ(V) with the Leibniz term c(x² − x(t−1)²); b_1 = 2 k x
    assert "c*(x**2 - x(t-1)**2)" in out
    assert "[2*k*x]" in out
    assert "Traceback" not in r.stderr


def test_show_numeric_with_set() -> None:
    r = _run(MODEL, "--numeric", "--set", "k=1", "--set", "a=3")
    assert r.returncode == 0, r.stderr
    assert "a = 3" in r.stdout and "k = 1" in r.stdout
    assert "[2*x]" in r.stdout  # b_s1 = 2 k x with k = 1
    assert "-4*x**2 + 2*x*x(t-1) - 2*x(t-1)**2" in r.stdout  # −(2a−c)x² + 2bxy − cy², a=3


def test_unknown_set_exits_2_without_traceback() -> None:
    r = _run(MODEL, "--set", "kk=1")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert "unknown parameter 'kk' (did you mean 'k'?)" in r.stderr
    r = _run(MODEL, "--set", "k=abc")
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_bad_file_exits_2_with_one_line_error(tmp_path: Path) -> None:
    bad = tmp_path / "x.toml"
    bad.write_text((ROOT / "models" / "scalar_delay.toml").read_text()
                   .replace('V1 = "x**2"', 'V1 = "x**2 + delay(x, 0.5)"'))
    r = _run(str(bad))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"certify: error: {bad}: [[lyapunov]] #1 field V1: uses x(t-1/2)")
    r = _run(str(tmp_path / "missing.toml"))
    assert r.returncode == 2 and "no such file" in r.stderr and "Traceback" not in r.stderr
    inj = tmp_path / "inj.toml"
    target = tmp_path / "pwned"
    inj.write_text((ROOT / "models" / "scalar_delay.toml").read_text()
                   .replace('V1 = "x**2"', f"V1 = \"__import__('os').system('touch {target}')\""))
    r = _run(str(inj))
    assert r.returncode == 2 and "Traceback" not in r.stderr and not target.exists()
