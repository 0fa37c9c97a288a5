"""Small-gain condition, Def. 4(iii) / Def. 6(iii): known answers, exact re-check, properties."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
import scipy.sparse as sp
import sympy
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from certify.errors import ProofFileError, UsageError
from certify.model.parts import S
from certify.prove.exact import parse_fraction
from certify.prove.small_gain import (
    solve_small_gain,
    verify_small_gain,
    verify_small_gain_counterexample,
)
from certify.search.small_gain import search_small_gain


def _radius(rho, gamma) -> float:
    rho = np.asarray(rho, dtype=float)
    g = np.asarray(gamma, dtype=float)
    rt = rho - np.diag(g)
    M = (g - np.diag(np.diag(g))) / rt[None, :]
    return float(np.max(np.abs(np.linalg.eigvals(M))))


# ----------------------------------------------------------------------------- known answers
def test_radius_09_proved_with_exact_zeta():
    # M = [[0, 81/100], [1, 0]] has eigenvalues ±9/10 (not symmetric, so zeta is not 1).
    rho = [1, 1]
    gamma = [[0, "81/100"], [1, 0]]
    r = solve_small_gain(rho, gamma)
    assert r.status == "proved"
    assert r.spectral_radius == pytest.approx(0.9, abs=1e-12)
    zeta = [parse_fraction(z) for z in r.zeta]
    # the exact column conditions, by hand
    assert zeta[0] > 0 and zeta[1] > 0
    assert zeta[0] - zeta[1] * 1 > 0  # column 0: zeta_0 - zeta_1 * M_10
    assert zeta[1] - zeta[0] * Fraction(81, 100) > 0
    ok, why = verify_small_gain(r.to_dict(), rho, gamma)
    assert ok, why
    assert r.min_slack is not None and 0 < r.min_slack <= 1 - 0.9 + 1e-12


def test_radius_11_falsified_with_exact_s():
    rho = [1, 1]
    gamma = [[0, "121/100"], [1, 0]]  # eigenvalues ±11/10
    r = solve_small_gain(rho, gamma)
    assert r.status == "falsified"
    assert r.zeta is None and r.violating_s is not None
    assert r.spectral_radius == pytest.approx(1.1, abs=1e-12)
    ok, why = verify_small_gain_counterexample(r.violating_s, rho, gamma)
    assert ok, why
    s = [parse_fraction(v) for v in r.violating_s]
    assert Fraction(121, 100) * s[1] >= s[0] and s[0] >= s[1]  # M s >= s by hand
    assert "no small-gain vector" in r.message
    # a falsified certificate does not verify as a proof
    assert verify_small_gain(r.to_dict(), rho, gamma)[0] is False


def test_boundary_radius_exactly_one_is_falsified():
    # rho(M) = 1: s = (1, 1) has M s = s, so zeta^T M < zeta^T is impossible (strict).
    r = solve_small_gain([1, 1], [[0, 1], [1, 0]])
    assert r.status == "falsified"
    assert r.violating_s == ("1", "1")


@pytest.mark.parametrize(("c", "status"), [(Fraction(19, 20), "proved"), (Fraction(21, 20), "falsified")])
def test_ring_p8_known_radius(c, status):
    # ring i -> i+1 with unequal gains whose product is c^8: rho(M) = c exactly.
    p = 8
    mults = [Fraction(2), Fraction(1, 2), Fraction(3), Fraction(1, 3)] * 2
    rho = [Fraction(k + 1, 2) for k in range(p)]  # non-uniform decay rates
    gamma = [[Fraction(0)] * p for _ in range(p)]
    for i in range(p):
        j = (i + 1) % p
        gamma[i][j] = c * mults[i] * rho[j]  # M_ij = gamma_ij / rho_j = c * mults[i]
    r = solve_small_gain(rho, gamma)
    assert r.status == status
    assert r.spectral_radius == pytest.approx(float(c), rel=1e-9)
    if status == "proved":
        assert verify_small_gain(r.to_dict(), rho, gamma)[0]
    else:
        assert verify_small_gain_counterexample(r.violating_s, rho, gamma)[0]


def test_robots_section_v_gains_proved():
    # Section V: 4 robots, rho_i = 1, gamma_ij = 0.2 for ALL i, j (eq. (5) sums over all j).
    # Folding gamma_ii: rho_tilde = 4/5, M_ij = 1/4 off-diagonal, rho(M) = 3/4.
    rho = [1.0] * 4
    gamma = [[0.2] * 4 for _ in range(4)]
    r = solve_small_gain(rho, gamma)
    assert r.status == "proved"
    assert r.rho_tilde == ("4/5",) * 4  # 0.2 read exactly as 1/5
    assert r.spectral_radius == pytest.approx(0.75)
    assert verify_small_gain(r.to_dict(), rho, gamma)[0]


def test_diagonal_fold_changes_the_verdict():
    # rho = 1, gamma_ii = 1/2, gamma_ij = 1/5: folded M_ij = 2/5, rho(M) = 6/5 > 1.
    # (Ignoring the diagonal would give 3/5 and a wrong "proved".)
    gamma = [[Fraction(1, 2) if i == j else Fraction(1, 5) for j in range(4)] for i in range(4)]
    r = solve_small_gain([1] * 4, gamma)
    assert r.status == "falsified"
    assert r.spectral_radius == pytest.approx(1.2)
    assert verify_small_gain_counterexample(r.violating_s, [1] * 4, gamma)[0]


def test_rho_tilde_nonpositive_is_falsified_with_reason():
    r = solve_small_gain([1, 1], [[1, 0], [0, 0]])
    assert r.status == "falsified"
    assert "rho_tilde[0]" in r.message and "<= 0" in r.message


def test_uncoupled_system_is_proved():
    r = solve_small_gain([2, 3, 5], [[0] * 3] * 3)
    assert r.status == "proved" and r.spectral_radius == 0.0


# ----------------------------------------------------------------------------- tampering
def test_tampered_zeta_rejected():
    # M = [[0, 81/100], [1, 0]]: a valid zeta needs 81/100 < zeta_1/zeta_0 < 1.
    rho, gamma = [1, 1], [[0, "81/100"], [1, 0]]
    cert = solve_small_gain(rho, gamma).to_dict()
    assert verify_small_gain(cert, rho, gamma)[0]
    bad = dict(cert, zeta=["1", "1"])  # zeta_1/zeta_0 = 1: column 0 slack is exactly 0
    ok, why = verify_small_gain(bad, rho, gamma)
    assert not ok and "column 0" in why
    assert not verify_small_gain(dict(cert, zeta=["1", "0"]), rho, gamma)[0]
    assert not verify_small_gain(dict(cert, zeta=["1", "-9/10"]), rho, gamma)[0]
    assert not verify_small_gain(dict(cert, zeta=["1"]), rho, gamma)[0]
    # the certificate speaks about the caller's gains, not its own
    assert not verify_small_gain(cert, rho, [[0, "99/100"], [1, 0]])[0]
    with pytest.raises(ProofFileError):
        verify_small_gain(dict(cert, zeta=["0.9", "1"]), rho, gamma)  # decimals refused
    with pytest.raises(ProofFileError):
        verify_small_gain({"nothing": 1}, rho, gamma)


def test_bad_inputs_raise_usage_errors():
    with pytest.raises(UsageError, match="must be positive"):
        solve_small_gain([0, 1], [[0, 0], [0, 0]])
    with pytest.raises(UsageError, match=">= 0"):
        solve_small_gain([1, 1], [[0, -1], [0, 0]])
    with pytest.raises(UsageError, match="2 x 2"):
        solve_small_gain([1, 1], [[0, 1, 0], [0, 0, 0]])
    with pytest.raises(UsageError, match="finite"):
        solve_small_gain([1, 1], [[0, math.nan], [0, 0]])


# ----------------------------------------------------------------------------- sparse path
def test_sparse_large_ring():
    p = 3000
    idx = np.arange(p)
    for c, status in ((0.9, "proved"), (1.1, "falsified")):
        G = sp.csr_matrix((np.full(p, c), (idx, (idx + 1) % p)), shape=(p, p))
        r = solve_small_gain(np.ones(p), G)
        assert r.status == status
        assert r.spectral_radius == pytest.approx(c, rel=1e-6)
        if status == "proved":
            assert verify_small_gain(r.to_dict(), np.ones(p), G)[0]
        else:
            assert verify_small_gain_counterexample(r.violating_s, np.ones(p), G)[0]


# ----------------------------------------------------------------------------- properties
@st.composite
def gain_problems(draw):
    p = draw(st.integers(2, 6))
    ent = st.fractions(min_value=0, max_value=1, max_denominator=20)
    gamma = [[draw(ent) for _ in range(p)] for _ in range(p)]
    # sparsify a little so reducible matrices occur
    for i in range(p):
        for j in range(p):
            if draw(st.booleans()) and draw(st.booleans()):
                gamma[i][j] = Fraction(0)
    rho = [
        draw(st.fractions(min_value=Fraction(1, 10), max_value=3, max_denominator=10)) + g[i]
        for i, g in enumerate(gamma)
    ]
    return rho, gamma


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(gain_problems())
def test_property_proved_iff_radius_below_one(problem):
    rho, gamma = problem
    rad = _radius([float(x) for x in rho], [[float(x) for x in r] for r in gamma])
    assume(abs(rad - 1) > 1e-6)
    r = solve_small_gain(rho, gamma)
    if rad < 1:
        assert r.status == "proved", r.message
        assert verify_small_gain(r.to_dict(), rho, gamma)[0]
    else:
        assert r.status == "falsified", r.message
        assert verify_small_gain_counterexample(r.violating_s, rho, gamma)[0]
        assert not verify_small_gain(r.to_dict(), rho, gamma)[0]


# ----------------------------------------------------------------------------- nonlinear
# Known answers for the branch and bound of certify.search.small_gain (gains in S = s).
def test_nonlinear_search_linear_gains_agree():
    for c, status in ((sympy.Rational(4, 5), "passed"), (sympy.Rational(6, 5), "falsified")):
        res = search_small_gain([S, S], [[0, c * S], [c * S, 0]])
        assert res.status == status, res.message
        if status == "passed":
            assert res.bound is not None and float(c) - 1e-6 <= res.bound < 1
        else:
            assert res.worst_ratio >= 1


def test_nonlinear_quadratic_gain_falsified_at_large_scale():
    # gamma(s) = s^2, rho(s) = s: Gamma(A^-1(s)) = (s_2^2, s_1^2) >= s for s = (c, c), c >= 1.
    res = search_small_gain([S, S], [[0, S**2], [S**2, 0]])
    assert res.status == "falsified", res.message
    assert min(res.worst_s) >= 1 - 1e-9


def test_nonlinear_saturating_gain_passes_with_the_sup_as_bound():
    # sup over s of min_i Gamma_i(s)/s_i is 2 * 0.4 = 0.8, approached as s -> 0 on the diagonal
    sat = sympy.Rational(2, 5) * S / (1 + S)
    res = search_small_gain([S] * 3, [[0 if i == j else sat for j in range(3)] for i in range(3)])
    assert res.status == "passed", res.message
    assert res.bound is not None and 0.79 < res.bound < 1
    assert res == search_small_gain([S] * 3, [[0 if i == j else sat for j in range(3)] for i in range(3)])
