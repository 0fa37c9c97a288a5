"""mclf.small_gain / mcbf.small_gain from model gains (Def. 4(iii), Def. 6(iii))."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import pytest
import sympy as sp

from certify.conditions.base import CheckSettings
from certify.conditions.small_gain import S_RANGE, LyapunovSmallGain, linear_coefficient
from certify.model.loader import load_model
from certify.model.system import S
from certify.prove.small_gain import verify_small_gain_counterexample
from certify.search.small_gain import search_small_gain

NET = Path(__file__).resolve().parent / "data" / "network_passes.toml"
ST = CheckSettings(samples=200)


@pytest.mark.parametrize("g", ["0.9", "0.5"])
def test_linear_radius_below_one_proved_with_exact_zeta(g):
    m = load_model(NET, overrides={"g": float(g)})
    r = LyapunovSmallGain(m).check(ST)
    assert r.status == "proved", r.message
    cert = r.evidence["certificate"]
    assert abs(r.evidence["spectral_radius"] - float(g)) < 1e-9
    zeta = [Fraction(z) for z in cert["zeta"]]
    # exact re-check: ρ̃_j ζ_j − Σ_i ζ_i γ_ij > 0 with ρ = 1, γ_12 = γ_21 = g
    gq = Fraction(g)
    assert zeta[0] - zeta[1] * gq > 0 and zeta[1] - zeta[0] * gq > 0


def test_linear_radius_above_one_falsified_with_s():
    m = load_model(NET, overrides={"g": 1.1})
    r = LyapunovSmallGain(m).check(ST)
    assert r.status == "falsified", r.message
    s = r.evidence["violation"]["s"]
    ok, _ = verify_small_gain_counterexample(s, [1, 1], [[0, Fraction(11, 10)], [Fraction(11, 10), 0]])
    assert ok
    assert abs(r.evidence["spectral_radius"] - 1.1) < 1e-9


def test_zero_decay_gain_is_not_class_k():
    m = load_model(Path(__file__).resolve().parents[1] / "models" / "scalar_delay.toml")
    r = LyapunovSmallGain(m).check(ST)
    assert r.status == "falsified" and "class K" in r.message


def test_nonlinear_gains_never_proved():
    m = load_model(NET)
    cond = LyapunovSmallGain(m)
    # replace the gains by a nonlinear coupling s**2/(1+s)
    cond.coupling = ((0, S**2 / (1 + S)), (S / 2, 0))
    r = cond.check(ST)
    assert r.status in ("passed", "falsified", "inconclusive") and r.status != "proved"
    assert r.evidence["gains"] == "nonlinear"


def test_linear_coefficient():
    assert linear_coefficient(3 * S / 4) == Fraction(3, 4)
    assert linear_coefficient(S**2) is None
    assert linear_coefficient(S + 1) is None


# ----------------------------------------------------------------------------- nonlinear search
_C = sp.Rational(998, 1000)
_THIN_TRUE = ([S, S], [[0, S], [_C * 2 * S**2 / (1 + S**2), 0]])


def test_nonlinear_passed_states_the_range_and_box_count():
    m = load_model(NET)
    cond = LyapunovSmallGain(m)
    cond.decay, cond.coupling = (S, S), ((0, S**2 / (1 + S)), (S / 2, 0))
    r = cond.check(ST)
    assert r.status == "passed", r.message
    search = r.evidence["search"]
    assert search["s_range"] == list(S_RANGE) and search["boxes"] == r.samples > 0
    assert search["covered"] == 1.0 and search["bound"] < 1
    assert "rigorously" in r.message and "nothing is claimed" not in r.message
    # beyond the range the tails are decided, each with its own evidence
    assert "lower tail passed" in r.message and "upper tail passed" in r.message
    assert {t["status"] for t in r.evidence["tails"].values()} == {"passed"}


def test_nonlinear_budget_exhausted_is_inconclusive_not_passed():
    r = search_small_gain(*_THIN_TRUE, max_boxes=50)
    assert r.status == "inconclusive" and r.covered < 1
    assert "budget of 50 boxes exhausted" in r.message and "%" in r.message


def test_nonlinear_bounded_decay_is_inconclusive():
    # ρ = s/(1+s) < 1: A⁻¹(s) does not exist for s ≥ 1, so item (iii) cannot be read there
    r = search_small_gain([S / (1 + S), S], [[0, S / 4], [S / 4, 0]])
    assert r.status == "inconclusive" and "stays below" in r.message


def test_nonlinear_violation_at_large_magnitude_found():
    # γ_12 = s²: Γ(A⁻¹(s)) ≥ s once s_2² ≥ s_1 and s_1/2 ≥ s_2, i.e. only for |s| ≳ 4
    r = search_small_gain([S, S], [[0, S**2], [S / 2, 0]])
    assert r.status == "falsified"
    s1, s2 = r.worst_s
    assert s2**2 >= s1 and s1 / 2 >= s2
