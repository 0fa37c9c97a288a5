"""SOS prover and exact re-checker (issue 8): known answers, planted defects, properties."""

from __future__ import annotations

import copy
import json
from fractions import Fraction

import numpy as np
import pytest
import sympy as S
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from certify.errors import ProofFileError, UsageError
from certify.prove.exact import is_psd_exact, parse_fraction, to_fraction
from certify.prove.sos import SOSCertificate, SOSFailure, prove_nonnegative, verify_sos

x, y, z = S.symbols("x y z")
R = S.Rational


def _proved(res, p, variables, **kw) -> SOSCertificate:
    assert isinstance(res, SOSCertificate), getattr(res, "reason", res)
    ok, why = verify_sos(res.to_json(), p, variables, **kw)
    assert ok, why
    return res


# ----------------------------------------------------------------------------- exact PSD
def test_psd_exact_known_matrices():
    F = Fraction
    assert is_psd_exact([[F(0), F(0)], [F(0), F(1)]])[0]  # PSD, singular, zero pivot first
    assert is_psd_exact([[F(1), F(1)], [F(1), F(1)]])[0]  # rank one
    assert is_psd_exact([])[0]
    assert not is_psd_exact([[F(0), F(1)], [F(1), F(0)]])[0]  # zero diagonal, nonzero off-diag
    assert not is_psd_exact([[F(1), F(2)], [F(2), F(1)]])[0]
    assert not is_psd_exact([[F(1), F(0)], [F(1), F(1)]])[0]  # not symmetric: refused
    # det = -1e-30: PSD to every float tolerance, indefinite exactly
    d = F(1, 10**30)
    assert not is_psd_exact([[F(1), F(1)], [F(1), F(1) - d]])[0]
    # zero pivot after elimination: [[1,1,1],[1,1,1],[1,1,2]] is PSD; [[1,1,1],[1,1,2],[1,2,1]] not
    assert is_psd_exact([[F(1), F(1), F(1)], [F(1), F(1), F(1)], [F(1), F(1), F(2)]])[0]
    assert not is_psd_exact([[F(1), F(1), F(1)], [F(1), F(1), F(2)], [F(1), F(2), F(1)]])[0]


@settings(max_examples=80, deadline=None)
@given(st.integers(1, 4), st.integers(0, 4), st.data())
def test_psd_exact_matches_sympy_oracle(n, r, data):
    # B Bᵀ + k·E_ij-perturbations: many singular PSD and barely-indefinite matrices
    ent = st.integers(-3, 3)
    B = [[data.draw(ent) for _ in range(r)] for _ in range(n)]
    G = [[Fraction(sum(B[i][k] * B[j][k] for k in range(r))) for j in range(n)] for i in range(n)]
    i, j = data.draw(st.integers(0, n - 1)), data.draw(st.integers(0, n - 1))
    dv = data.draw(st.fractions(min_value=-1, max_value=1, max_denominator=4))
    G[i][j] += dv
    if i != j:
        G[j][i] += dv
    oracle = S.Matrix([[R(v.numerator, v.denominator) for v in row] for row in G]).is_positive_semidefinite
    assert is_psd_exact(G)[0] == bool(oracle)


def test_to_fraction_reads_decimals_exactly():
    assert to_fraction(0.1) == Fraction(1, 10)
    assert to_fraction(np.float64(0.2)) == Fraction(1, 5)
    assert to_fraction(S.Float(0.3)) == Fraction(3, 10)
    assert to_fraction("3/4") == Fraction(3, 4)
    with pytest.raises(UsageError):
        to_fraction(float("nan"))
    with pytest.raises(ProofFileError):
        parse_fraction("0.5")  # proof files hold exact p/q only


# ----------------------------------------------------------------------------- delay margin
# xdot = -a x + b x(t - tau), V = x^2 + c int_{-tau}^0 x^2: -D+V = (2a - c) x^2 - 2 b x y + c y^2
# with y = x(t - tau) (DESIGN.md §1, Leibniz rule). With c = a the margin is a x^2 - 2bxy + a y^2.
@pytest.mark.parametrize(
    ("a", "b"), [(1, 0), (2, 1), (R(3, 2), R(-7, 5)), (10, R(99, 10)), (R(1, 100), R(1, 200))]
)
def test_delay_margin_proved(a, b):
    m = a * x**2 - 2 * b * x * y + a * y**2
    c = _proved(prove_nonnegative(m, [x, y]), m, [x, y])
    assert c.epsilon == 0
    # strict: p - eps|x|^2 >= 0 for every eps <= a - |b|; eps = a - |b| is the singular edge
    eps = Fraction(a) - abs(Fraction(b))
    cs = _proved(prove_nonnegative(m, [x, y], strict_ball=str(eps)), m, [x, y], require_strict=True)
    assert cs.epsilon == eps
    assert isinstance(prove_nonnegative(m, [x, y], strict_ball=str(eps * Fraction(101, 100))), SOSFailure)


@pytest.mark.parametrize(("a", "b"), [(1, 2), (R(1, 2), R(-3, 5)), (1, R(1000001, 1000000))])
def test_delay_margin_indefinite_never_proved(a, b):
    m = a * x**2 - 2 * b * x * y + a * y**2
    assert isinstance(prove_nonnegative(m, [x, y]), SOSFailure)


def test_solver_garbage_is_never_a_proof(monkeypatch):
    import certify.prove.sos as sos

    m = x**2 + 2 * x * y + (1 - R(1, 10**20)) * y**2  # exactly indefinite
    # a "solver" claiming the float-PSD Gram [[1, 1], [1, 1]]: must still fail exactly
    monkeypatch.setattr(sos, "_solve_sdp", lambda prob, solver, notes: (np.ones(prob.n_unknowns), 0.0))
    assert isinstance(prove_nonnegative(m, [x, y]), SOSFailure)
    nan = (np.full(3, np.nan), 1.0)
    monkeypatch.setattr(sos, "_solve_sdp", lambda prob, solver, notes: nan)
    assert isinstance(prove_nonnegative(x**2 + y**2, [x, y]), SOSFailure)
    monkeypatch.setattr(sos, "_solve_sdp", lambda prob, solver, notes: None)
    assert isinstance(prove_nonnegative(x**2 + y**2, [x, y]), SOSFailure)


def test_float_psd_but_exactly_indefinite_is_not_proved():
    # (x + y)^2 - 1e-20 y^2: the Gram matrix is unique and has det -1e-20 < 0.
    m = x**2 + 2 * x * y + (1 - R(1, 10**20)) * y**2
    assert isinstance(prove_nonnegative(m, [x, y]), SOSFailure)
    # while the exact square (singular Gram) is proved
    _proved(prove_nonnegative((x + y) ** 2, [x, y]), (x + y) ** 2, [x, y])


# ----------------------------------------------------------------------------- quadratic forms
@st.composite
def quadratic_forms(draw, definite: bool):
    n = draw(st.integers(2, 4))
    frac = st.fractions(min_value=-2, max_value=2, max_denominator=7)
    L = [[draw(frac) if j < i else Fraction(int(i == j)) for j in range(n)] for i in range(n)]
    d = [draw(st.fractions(min_value=Fraction(1, 2), max_value=3, max_denominator=5)) for _ in range(n)]
    if not definite:
        k = draw(st.integers(0, n - 1))
        d[k] = -draw(st.fractions(min_value=Fraction(1, 5), max_value=3, max_denominator=5))
    A = [[sum(L[i][k] * d[k] * L[j][k] for k in range(n)) for j in range(n)] for i in range(n)]
    return n, A


def _form(n, A):
    v = (x, y, z, S.Symbol("w"))[:n]
    return sum(
        R(A[i][j].numerator, A[i][j].denominator) * v[i] * v[j] for i in range(n) for j in range(n)
    ), list(v)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(quadratic_forms(definite=True))
def test_property_positive_definite_forms_are_proved(form):
    n, A = form
    p, v = _form(n, A)
    _proved(prove_nonnegative(p, v), p, v)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(quadratic_forms(definite=False))
def test_property_indefinite_forms_are_never_proved(form):
    n, A = form
    p, v = _form(n, A)
    assert isinstance(prove_nonnegative(p, v), SOSFailure)


# ----------------------------------------------------------------------------- known polynomials
def test_quartic_needs_newton_basis_and_motzkin_is_not_sos():
    _proved(prove_nonnegative(x**4 + y**4, [x, y]), x**4 + y**4, [x, y])
    p = x**4 - 2 * x**2 * y + y**2 + x**2  # (x^2 - y)^2 + x^2
    _proved(prove_nonnegative(p, [x, y]), p, [x, y])
    # Motzkin: non-negative but not a sum of squares (known answer) -> not proved
    motzkin = x**4 * y**2 + x**2 * y**4 - 3 * x**2 * y**2 + 1
    assert isinstance(prove_nonnegative(motzkin, [x, y]), SOSFailure)


# ----------------------------------------------------------------------------- box constraints
def test_box_multiplier_needed():
    p = 1 - x**2
    assert isinstance(prove_nonnegative(p, [x]), SOSFailure)  # false on R
    c = _proved(prove_nonnegative(p, [x], box={x: (-1, 1)}), p, [x], box={x: (-1, 1)})
    assert any(b.kind == "box" for b in c.blocks)
    cert = c.to_json()
    ok, why = verify_sos(cert, p, [x])  # the caller did not ask for a box
    assert not ok and "box" in why
    assert verify_sos(cert, p, [x], box={x: ("-1/2", "1/2")})[0]  # smaller box is covered
    assert not verify_sos(cert, p, [x], box={x: (-2, 2)})[0]  # larger box is not


def test_box_two_variables_and_linear():
    p = 2 - x**2 - y**2
    bx = {x: (-1, 1), y: (-1, 1)}
    _proved(prove_nonnegative(p, [x, y], box=bx), p, [x, y], box=bx)
    assert isinstance(prove_nonnegative(p, [x, y], box={x: (-1, 1), y: (-2, 2)}), SOSFailure)
    _proved(prove_nonnegative(1 + x, [x], box={x: (-1, 1)}), 1 + x, [x], box={x: (-1, 1)})
    assert isinstance(prove_nonnegative(1 + x, [x], box={x: (R(-11, 10), 1)}), SOSFailure)


def test_boundary_solution_facial_reduction_path():
    # Without Newton pruning (box present) the first SDP optimum has t ~ 0: monomials such
    # as x^3 must vanish from every square. The reduction drops them and the re-solve is
    # interior; the certificate still has to pass the exact check.
    p = x**4 * y**2 + y**2
    bx = {x: (-1, 1), y: (-1, 1)}
    c = _proved(prove_nonnegative(p, [x, y], box=bx), p, [x, y], box=bx)
    assert any("removed basis monomials" in n for n in c.notes)


# ----------------------------------------------------------------------------- equalities
def test_equality_constraint():
    p = x * y
    assert isinstance(prove_nonnegative(p, [x, y]), SOSFailure)  # indefinite on R^2
    c = _proved(prove_nonnegative(p, [x, y], equalities=[y]), p, [x, y], equalities=[y])
    cert = c.to_json()
    assert not verify_sos(cert, p, [x, y])[0]  # equality not granted by the caller
    assert verify_sos(cert, p, [x, y], equalities=[2 * y])[0]  # same set {y = 0}
    # (5)-style: margin a + b u with b = y; on {b = 0} need a >= 0; a = 1 - x^2 + x y on a box
    a = 1 - x**2 + x * y
    kw = dict(box={x: (-1, 1)}, equalities=[y])
    _proved(prove_nonnegative(a, [x, y], **kw), a, [x, y], **kw)


# ----------------------------------------------------------------------------- tampering
def _cert_quad():
    p = 2 * x**2 - 2 * x * y + y**2 + x  # not symmetric in x, y; degree-2 with linear term
    c = prove_nonnegative(p + 1, [x, y])
    return p + 1, _proved(c, p + 1, [x, y]).to_json()


def test_tampered_gram_entry_rejected():
    p, cert = _cert_quad()
    g = cert["blocks"][0]["gram"]
    for i in range(len(g)):
        for j in range(len(g)):
            bad = copy.deepcopy(cert)
            q = parse_fraction(bad["blocks"][0]["gram"][i][j]) + Fraction(1, 1000)
            bad["blocks"][0]["gram"][i][j] = f"{q.numerator}/{q.denominator}"
            assert not verify_sos(bad, p, [x, y])[0], (i, j)


def test_identity_preserving_but_indefinite_gram_rejected():
    # x^4 + 1 over basis (x^2, x, 1): Q = [[1,0,a],[0,-2a,0],[a,0,1]] matches for every a.
    def cert(a):
        g = [[1, 0, a], [0, -2 * a, 0], [a, 0, 1]]
        return {
            "kind": "sos_putinar_v1",
            "variables": ["x"],
            "epsilon": "0",
            "polynomial": [],
            "degree": 4,
            "equalities": [],
            "multipliers": [],
            "blocks": [
                {
                    "kind": "sigma0",
                    "basis": [[2], [1], [0]],
                    "gram": [[str(Fraction(v)) for v in r] for r in g],
                }
            ],
        }

    assert verify_sos(cert(-1), x**4 + 1, [x])[0]  # singular PSD (eigenvalues 0, 2, 2)
    ok, why = verify_sos(cert(1), x**4 + 1, [x])
    assert not ok and "not PSD" in why


def test_tampered_structure_rejected():
    p, cert = _cert_quad()
    swapped = dict(cert, variables=["y", "x"])
    assert not verify_sos(swapped, p, [x, y])[0]  # exponents now mean something else
    assert verify_sos(cert, p, [y, x])[0]  # matched by name, caller order irrelevant
    assert not verify_sos(cert, p, [x, z])[0]
    assert not verify_sos(cert, p + x**2 / 1000, [x, y])[0]  # a different p
    assert not verify_sos(dict(cert, epsilon="1/1000"), p, [x, y])[0]
    bad = copy.deepcopy(cert)
    bad["blocks"][0]["basis"][0] = [0, 3]
    assert not verify_sos(bad, p, [x, y])[0]
    bad = copy.deepcopy(cert)
    bad["blocks"][0]["gram"][0][0] = "0.5"
    with pytest.raises(ProofFileError):
        verify_sos(bad, p, [x, y])
    with pytest.raises(ProofFileError):
        verify_sos({"kind": "something"}, p, [x, y])
    # survives a JSON round trip
    assert verify_sos(json.loads(json.dumps(cert)), p, [x, y])[0]


def test_tampered_box_and_equality_rejected():
    p = 1 - x**2
    cert = prove_nonnegative(p, [x], box={x: (-1, 1)}).to_json()
    bad = copy.deepcopy(cert)
    bad["blocks"][1]["lo"] = "-1/2"  # g changes, the identity breaks
    assert not verify_sos(bad, p, [x], box={x: (R(-1, 2), 1)})[0]
    # an equality "p = 0" trivially certifies p >= 0 on {p = 0}: it must not pass for {y = 0}
    q = x**2 * y - 5 * x
    trick = {
        "kind": "sos_putinar_v1",
        "variables": ["x", "y"],
        "epsilon": "0",
        "polynomial": [],
        "degree": 3,
        "blocks": [],
        "equalities": [[[[2, 1], "1"], [[1, 0], "-5"]]],
        "multipliers": [[[[0, 0], "1"]]],
    }
    assert not verify_sos(trick, q, [x, y], equalities=[y])[0]
    assert verify_sos(trick, q, [x, y], equalities=[q])[0]  # true statement, if that is asked


# ----------------------------------------------------------------------------- misc
def test_inputs_validated_and_deterministic():
    with pytest.raises(UsageError, match="not among"):
        prove_nonnegative(x**2 + z, [x])
    with pytest.raises(UsageError, match="lo < hi"):
        prove_nonnegative(x**2, [x], box={x: (1, 1)})
    with pytest.raises(UsageError, match="positive"):
        prove_nonnegative(x**2, [x], strict_ball=0)
    p = 0.5 * x**2 + 0.1 * y**2  # floats read as 1/2 and 1/10
    a = prove_nonnegative(p, [x, y])
    b = prove_nonnegative(p, [x, y])
    assert a.to_json() == b.to_json()
    assert verify_sos(a.to_json(), R(1, 2) * x**2 + R(1, 10) * y**2, [x, y])[0]
