"""The proved end of ``certify margin``: LMI classes, exact decisions, ``lmi_stability`` certificates.

Reference figures (the classes of :mod:`certify.spectrum.lmi`):

* ẋ = A0 x + A1 x(t − h), A0 = [[−2, 0], [0, −0.9]], A1 = [[−1, 0], [−1, −1]] (Gu, Kharitonov
  & Chen 2003): the Jensen functional proves h ≤ 4.472 and the Wirtinger functional h ≤ 6.059
  (Seuret & Gouaisbaut, Automatica 49, 2013, Table 1); no delay-independent functional exists
  (the system is unstable for h > 6.1726).
* ẋ = −x(t − h): Jensen's LMI is [[q − r, r − p], [r − p, h²r − q − r]] ≺ 0, feasible iff
  h < √2 (derived here: q < r and q + r > h²r, with p = r optimal); the true margin is π/2.
* ẋ = −a x + b x(t − τ): stable iff a > b and (a ≥ |b| or τ < arccos(a/b)/√(b² − a²))
  (Hayes, J. London Math. Soc. 25, 1950); delay-independent iff a > |b|.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
from flint import fmpq
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from certify.cli import main
from certify.errors import ModelError
from certify.model import load_model, loads_model
from certify.model.loader import margin_spec
from certify.spectrum import characteristic_data, linearize, rightmost_roots
from certify.spectrum.enclose import data_to_json, encloses_unstable_root
from certify.spectrum.lmi import CLASSES, NotApplicable, is_positive_definite, prove, system_of
from certify.spectrum.lmi_cert import check_lmi_stability, lmi_certificate
from certify.spectrum.margin import margin

ROOT = Path(__file__).resolve().parent.parent
LIT = ROOT / "tests" / "data" / "literature"
GKC = ([[-2, 0], [0, -0.9]], [[-1, 0], [-1, -1]])


def _proved(A0, A1, h, cls) -> bool:
    return prove(cls, system_of(characteristic_data(A0, [(h, A1)]))) is not None


@pytest.mark.parametrize("cls,inside,outside", [("jensen", 4.47, 4.475), ("wirtinger", 6.058, 6.061)])
def test_gu_kharitonov_chen_class_figures(cls, inside, outside):
    # the published figures 4.472 (Jensen) and 6.059 (Wirtinger), within 3e-3
    assert _proved(*GKC, inside, cls)
    assert not _proved(*GKC, outside, cls)


def test_gu_kharitonov_chen_has_no_delay_independent_functional():
    assert not _proved(*GKC, 1.0, "krasovskii")


def test_jensen_on_pure_delay_is_sqrt2():
    assert _proved([[0]], [[-1]], 1.41, "jensen")
    assert not _proved([[0]], [[-1]], math.sqrt(2) + 1e-3, "jensen")
    assert _proved([[0]], [[-1]], 1.55, "wirtinger")       # closer to π/2
    assert not _proved([[0]], [[-1]], 1.58, "wirtinger")   # beyond π/2: unstable


def test_delay_independent_scalar():
    assert _proved([[-2]], [[1]], 100.0, "krasovskii")     # a > |b|
    assert not _proved([[-1]], [[1.2]], 0.1, "krasovskii")


def test_exact_definiteness():
    q = np.array([[fmpq(2), fmpq(1)], [fmpq(1), fmpq(1, 2) + fmpq(1, 10 ** 30)]], dtype=object)
    assert is_positive_definite(q)                      # det = 2·10⁻³⁰ > 0
    q[1, 1] = fmpq(1, 2)
    assert not is_positive_definite(q)                  # singular: a zero pivot
    q[0, 1] = fmpq(0)
    assert not is_positive_definite(q)                  # not symmetric


def test_distributed_kernel_only_wirtinger_applies():
    m = load_model(LIT / "uniform_distributed.toml", overrides={"tau": 2.0})
    sys = system_of(linearize(m))
    assert sys.distributed
    for cls in ("krasovskii", "jensen"):
        with pytest.raises(NotApplicable, match="distributed"):
            prove(cls, sys)
    cert = lmi_certificate(linearize(m), "wirtinger", model=m, parameter=("tau", 2.0))
    assert cert is not None and check_lmi_stability(json.loads(json.dumps(cert)))[0]


# --------------------------------------------------------------------------- tampering
@pytest.fixture(scope="module")
def jensen_cert():
    m = load_model(LIT / "hayes_delay.toml", overrides={"tau": 1.25})
    cert = lmi_certificate(linearize(m), "jensen", model=m, parameter=("tau", 1.25))
    assert cert is not None
    return json.loads(json.dumps(cert))


def _set(path, value):
    def edit(c):
        node = c
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value(node[path[-1]]) if callable(value) else value
    return edit


TAMPER = {
    "parameter": _set(("parameter", "value"), "1.3"),
    "matrix entry P": _set(("matrices", "P", 0, 0), "-1"),
    "matrix entry R": _set(("matrices", "R", 0, 0, 0), "0"),
    "class krasovskii": _set(("class",), "krasovskii"),
    "class wirtinger": _set(("class",), "wirtinger"),
    "unknown class": _set(("class",), "bessel"),
    "system data A0": _set(("characteristic", "A0", 0, 0), "1/2"),
    "system data delay": _set(("characteristic", "delays", 0, "tau"), "1"),
    "dropped block Q": _set(("matrices", "Q"), []),
    "dropped matrix R": lambda c: c["matrices"].pop("R"),
    "model text": _set(("model", "text"), lambda t: t.replace("-delay(x, tau)", "-2*delay(x, tau)")),
    "override of no parameter": _set(("model", "overrides"), {"k": "2"}),
    "no model": _set(("model",), None),
}


@pytest.mark.parametrize("edit", list(TAMPER), ids=list(TAMPER))
def test_tampered_lmi_certificate_is_rejected(jensen_cert, edit, tmp_path):
    assert check_lmi_stability(jensen_cert)[0]
    bad = copy.deepcopy(jensen_cert)
    TAMPER[edit](bad)
    ok, reason = check_lmi_stability(bad)
    assert not ok, (edit, reason)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps([bad]))
    assert main(["verify", str(path)]) == 1


def test_verify_accepts_a_mixed_certificate_file(jensen_cert, tmp_path, capsys):
    path = tmp_path / "ok.json"
    path.write_text(json.dumps([jensen_cert]))
    assert main(["verify", str(path)]) == 0
    assert "lmi_stability.jensen[tau=1.25]" in capsys.readouterr().out


# --------------------------------------------------------------------------- hypothesis
def _hayes_stable(a: float, b: float, tau: float) -> tuple[bool, float]:
    """Stability of ẋ = −a x + b x(t−τ) (Hayes) and the distance of τ (or a − b) to the boundary."""
    if a <= b:
        return False, b - a
    if a >= abs(b):
        return True, a - abs(b)
    # √(b² − a²) as √(|b| − a)·√(|b| + a): b² underflows to 0 for |b| < 1e-162
    star = math.acos(a / b) / (math.sqrt(abs(b) - a) * math.sqrt(abs(b) + a))
    return tau < star, abs(tau - star) / star


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.filter_too_much,
                                                                   HealthCheck.too_slow])
@given(a=st.floats(-1.0, 3.0), b=st.floats(-3.0, 3.0), tau=st.floats(0.05, 3.0))
def test_scalar_lmi_never_proves_an_unstable_system(a, b, tau):
    stable, gap = _hayes_stable(a, b, tau)
    assume(gap > 0.05)
    data = characteristic_data([[-a]], [(tau, [[b]])])
    for cls in CLASSES:
        cert = lmi_certificate(data, cls)
        if cert is not None:
            assert stable, (cls, a, b, tau)
            assert check_lmi_stability(json.loads(json.dumps(cert)))[0]
    if a > abs(b) + 0.05:  # delay-independent: the Krasovskii functional exists (a² > b² suffices)
        assert lmi_certificate(data, "krasovskii") is not None


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(entries=st.lists(st.floats(-2.0, 2.0), min_size=8, max_size=8), h=st.floats(0.1, 2.0))
def test_2x2_lmi_agrees_with_the_spectrum(entries, h):
    A0 = [[entries[0] - 1.5, entries[1]], [entries[2], entries[3] - 1.5]]
    A1 = [[entries[4] / 2, entries[5] / 2], [entries[6] / 2, entries[7] / 2]]
    data = characteristic_data(A0, [(h, A1)])
    roots = rightmost_roots(data, count=2)
    assume(roots and abs(roots[0].real) > 0.02)
    unstable = roots[0].real > 0 and encloses_unstable_root(data_to_json(data), roots[0].value)
    for cls in CLASSES:
        cert = lmi_certificate(data, cls)
        if cert is not None:
            assert not unstable and roots[0].real < 0
            assert check_lmi_stability(json.loads(json.dumps(cert)))[0]


# --------------------------------------------------------------------------- [margin] table
HAYES = (LIT / "hayes_delay.toml").read_text(encoding="utf-8")


def test_margin_table_is_read():
    m = loads_model(HAYES + '\n[margin]\nparam = "tau"\nlo = 0.5\nhi = 2.0\ntol = 1e-4\n')
    spec = margin_spec(m)
    assert (spec.param, spec.lo, spec.hi, spec.tol) == ("tau", 0.5, 2.0, 1e-4)
    assert margin_spec(loads_model(HAYES)) is None


@pytest.mark.parametrize("extra,match", [
    ('param = "tua"', "field param: 'tua' is not in \\[parameters\\] \\(did you mean 'tau'\\?\\)"),
    ('param = 3', "field param: missing or not a string"),
    ('lo = 0.5', "field param: missing"),
    ('param = "tau"\nlo = 2\nhi = 1', "field hi: lo = 2.0 must be below hi = 1.0"),
    ('param = "tau"\ntol = 0', "field tol: 0 must be positive"),
    ('param = "tau"\nstep = 1', "unknown key 'step'"),
])
def test_margin_table_errors(extra, match):
    with pytest.raises(ModelError, match=match):
        loads_model(HAYES + "\n[margin]\n" + extra + "\n", source="m.toml")


def test_margin_command_reads_the_margin_table(tmp_path, capsys):
    path = tmp_path / "hayes.toml"
    path.write_text(HAYES + '\n[margin]\nparam = "tau"\nlo = 1.0\nhi = 2.0\ntol = 1e-3\n')
    out = tmp_path / "c.json"
    assert main(["margin", str(path), "--scan", "3", "--classes", "jensen",
                 "--certificate", str(out)]) == 0
    text = capsys.readouterr().out
    assert "jensen" in text and "proved ends" in text
    kinds = [c["kind"] for c in json.loads(out.read_text())]
    assert kinds == ["unstable_root", "lmi_stability"]
    assert main(["verify", str(out)]) == 0


def test_matrices_that_depend_on_the_parameter_prove_that_value_only():
    # x' = -x + (2 - tau) x(t - tau) is unstable for every tau < 1; a certificate at tau ≈ 1 with
    # the matrices frozen there says nothing about smaller delays of the model
    path = ROOT / "tests" / "data" / "margin_review" / "taucoef.toml"
    res = margin(load_model(path), "tau", 0.5, 1.9, tol=1e-3, scan=15, classes=("krasovskii", "jensen"))
    ends = [p for p in res.proved if p.value is not None]
    assert ends
    for p in ends:
        assert p.frozen == "tau" and "only" in p.claim and "every" not in p.claim.split("(")[0]
        assert p.certificate["claim"] == p.claim
