"""Functional calculus (certify.model.calculus): known answers and a numeric property.

Issue 2, Must show: D⁺ of ∫_{−τ}^0 e^{λθ} x² dθ is x² − e^{−λτ} x(t−τ)² − λ·(that
integral), symbolically; numerically, the D⁺ of every history term agrees with a
finite difference of the term along a solution (hypothesis over random solutions
and weights), and a planted wrong D⁺ fails the same check.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from certify.model.calculus import dplus
from certify.model.features import THETA, FeatureTable
from certify.model.loader import load_model, loads_model
from certify.numeric.compile import compile_quantities
from certify.numeric.history import History, evaluate_features

ROOT = Path(__file__).resolve().parents[1]


def _table() -> tuple[FeatureTable, sp.Symbol, sp.Symbol]:
    ft = FeatureTable()
    return ft, ft.add_state("x"), ft.add_state("y")


def _zero(e: sp.Expr) -> bool:
    return sp.simplify(sp.expand(e)) == 0


# --- symbolic known answers ----------------------------------------------------
def test_exponential_weight_known_answer() -> None:
    ft, x, _ = _table()
    lam, tau = sp.Symbol("lam", real=True), sp.Rational(3, 4)
    I = ft.integral(sp.exp(lam * THETA) * x**2, -tau, 0)
    expected = x**2 - sp.exp(-lam * tau) * ft.delay("x", tau) ** 2 - lam * I
    assert _zero(dplus(I, ft) - expected)
    # and -λ·I is the *same* feature, not a new integral of λ e^{λθ} x²
    assert len([s for s in ft.of(dplus(I, ft)) if not ft.feature(s).__class__.__name__
                .startswith(("State", "Delay"))]) == 1


def test_theta_polynomial_weight_and_upper_limit_below_zero() -> None:
    ft, x, y = _table()
    I = ft.integral((1 + 2 * THETA + THETA**2) * x * y, sp.Rational(-1), sp.Rational(-1, 2))
    xb, yb = ft.point("x", sp.Rational(-1, 2)), ft.point("y", sp.Rational(-1, 2))
    xa, ya = ft.point("x", -1), ft.point("y", -1)
    w = lambda th: 1 + 2 * th + th**2  # noqa: E731
    expected = (w(sp.Rational(-1, 2)) * xb * yb - w(-1) * xa * ya
                - ft.integral((2 + 2 * THETA) * x * y, -1, sp.Rational(-1, 2)))
    assert _zero(dplus(I, ft) - expected)
    assert w(-1) == 0  # the lower-limit term vanishes: θ-weights may vanish at an end


def test_double_integral_known_answer() -> None:
    ft, x, y = _table()
    tau = sp.Rational(1, 2)
    D = ft.double_integral(x**2 + y, tau)
    assert _zero(dplus(D, ft) - (tau * (x**2 + y) - ft.integral(x**2 + y, -tau, 0)))


@pytest.mark.parametrize("kind", ["product", "sqrt"])
def test_chain_rule(kind: str) -> None:
    ft, x, y = _table()
    I1 = ft.integral(x**2, -1, 0)
    I2 = ft.integral(THETA * y**2, -1, 0)
    d1 = x**2 - ft.delay("x", 1) ** 2
    d2 = 0 - (-1) * ft.delay("y", 1) ** 2 - ft.integral(y**2, -1, 0)
    assert _zero(dplus(I2, ft) - d2)
    if kind == "product":
        assert _zero(dplus(I1 * I2, ft) - (I2 * d1 + I1 * d2))
    else:
        assert _zero(dplus(sp.sqrt(1 + I1**2), ft) - I1 / sp.sqrt(1 + I1**2) * d1)


def test_point_values_have_no_invariant_derivative() -> None:
    ft, x, _ = _table()
    with pytest.raises(ValueError, match="no invariant derivative"):
        dplus(x * ft.integral(x**2, -1, 0), ft)


TWO = """
format = "certify/1"
[model]
name = "two"
delay_bound = 1.0
[parameters]
k = 3.0
[[subsystem]]
name = "p"
states = ["x1", "x2"]
inputs = ["u"]
f = ["x2", "-x1 + delay(x2, 0.5)"]
g = [["1"], ["x1"]]
[[subsystem]]
name = "q"
states = ["y"]
f = ["-y + x1"]
[[lyapunov]]
subsystem = "p"
V1 = "x1**2 + x1*x2 + 2*x2**2"
V2 = "integral(exp(theta)*x2**2, -0.5, 0)"
rho = "0.5*s"
gamma = { q = "k*s" }
[[lyapunov]]
subsystem = "q"
V1 = "y**2"
[[barrier]]
name = "wall"
subsystem = "p"
h = "1 - x1 - y"
B1 = "1/(1 - x1 - y)"
B2 = "integral(x2**2, -1, 0)"
eta = "2*s"
chi = { wall = "s/2" }
[[sliding]]
subsystem = "p"
U = "V + k*wall"
"""


def test_lie_derivatives_a_b_by_hand() -> None:
    m = loads_model(TWO, "two.toml")
    ft = m.features
    x1, x2, y = (ft.states[s] for s in ("x1", "x2", "y"))
    d2 = ft.delay("x2", sp.Rational(1, 2))
    lt = m.derived.lyapunov["p"]
    f1, f2 = x2, -x1 + d2
    assert _zero(lt.LfV1 - ((2 * x1 + x2) * f1 + (x1 + 4 * x2) * f2))
    assert _zero(lt.LgV1[0, 0] - ((2 * x1 + x2) * 1 + (x1 + 4 * x2) * x1))
    I = ft.integral(sp.exp(THETA) * x2**2, sp.Rational(-1, 2), 0)
    DV2 = x2**2 - sp.exp(sp.Rational(-1, 2)) * d2**2 - I
    assert _zero(lt.DV2 - DV2)
    V = x1**2 + x1 * x2 + 2 * x2**2 + I
    k = m.parameters["k"]
    assert _zero(lt.a - (lt.LfV1 + DV2 + V / 2 - k * y**2))


def test_scalar_delay_closed_form() -> None:
    """Krasovskii: a = −(2a−c)x² + 2bxy − cy² + ρ(V), b = 2kx (models/scalar_delay.toml)."""
    m = load_model(ROOT / "models" / "scalar_delay.toml", overrides={"k": 1, "r": 0.25})
    ft = m.features
    x, y = ft.states["x"], ft.delay("x", 1)
    I = ft.integral(x**2, -1, 0)
    a, b, c = 2, 1, 2
    lt = m.derived.lyapunov["s1"]
    expected = -(2 * a - c) * x**2 + 2 * b * x * y - c * y**2 + sp.Rational(1, 4) * (x**2 + c * I)
    assert _zero(m.numeric(lt.a) - expected)
    assert _zero(m.numeric(lt.b[0, 0]) - 2 * x)


def test_barrier_terms_and_corrected_qp_b() -> None:
    """DESIGN.md §1 item 5: b = η(h) − Σ χ(h_j) − L_f B1 − D⁺B2, A = L_g B1."""
    m = loads_model(TWO, "two.toml")
    ft = m.features
    x1, x2, y = (ft.states[s] for s in ("x1", "x2", "y"))
    bt = m.derived.barriers["wall"]
    h = 1 - x1 - y
    dB = 1 / h**2  # ∂B1/∂x1 = ∂B1/∂y
    LfB1 = dB * x2 + dB * (-y + x1)  # L_f includes the neighbour's drift (y' = −y + x1)
    assert _zero(bt.LfB1 - LfB1)
    assert _zero(bt.LgB1[0, 0] - dB * 1)  # g_p = [1, x1]ᵀ; ∂B1/∂x2 = 0
    DB2 = x2**2 - ft.delay("x2", 1) ** 2
    assert _zero(bt.DB2 - DB2)
    rhs = 2 * h - h / 2
    assert _zero(bt.rhs - rhs)
    assert _zero(bt.qp_b - (rhs - LfB1 - DB2))


def test_sliding_terms_by_hand() -> None:
    """Eqs. (12)–(13): U = ψ(V, B), H = ψ_V ∂V1 + ψ_B ∂B1, F = H f, G = H g, L = ψ_V D⁺V2 + ψ_B D⁺B2."""
    m = loads_model(TWO, "two.toml")
    ft = m.features
    x1, x2, y = (ft.states[s] for s in ("x1", "x2", "y"))
    st_ = m.derived.sliding["p"]
    lt, bt = m.derived.lyapunov["p"], m.derived.barriers["wall"]
    k = m.parameters["k"]
    h = 1 - x1 - y
    H = sp.Matrix([[2 * x1 + x2 + k / h**2, x1 + 4 * x2]])
    assert all(_zero(e) for e in (st_.H - H))
    f = sp.Matrix([x2, -x1 + ft.delay("x2", sp.Rational(1, 2))])
    g = sp.Matrix([1, x1])
    assert _zero(st_.F - (H * f)[0, 0])
    assert _zero(st_.G[0, 0] - (H * g)[0, 0])
    assert _zero(st_.L - (lt.DV2 + k * bt.DB2))
    assert _zero(st_.U - (lt.V + k * bt.B))
    assert st_.cross_coupled == ("wall",)  # B1 reads y, a state of q


# --- numeric property: D⁺ = d/dt along a solution ----------------------------------
# Histories are sampled on an absolute-time grid of width H; the finite-difference
# step is one grid width, so x_{t±h} are linear interpolants on the *same* knots and
# their interpolation errors nearly cancel in the difference quotient.
H = 1 / 400
DELTA = 1.0

NUM = """
format = "certify/1"
[model]
name = "num"
delay_bound = 1.0
[parameters]
lam = {lam}
p0 = {p0}
p1 = {p1}
p2 = {p2}
[[subsystem]]
name = "sub"
states = ["x", "y"]
f = ["0", "0"]
[[lyapunov]]
subsystem = "sub"
V1 = "x**2"
V2 = "integral(exp(lam*theta)*x**2, -{tau1}, 0)"
"""


def _solution(coef: np.ndarray):
    """x_j(t) = c_j0 + Σ_k c_jk sin(k t + c_jk') — a smooth solution, exact on any window."""
    k = np.arange(1, coef.shape[1])

    def x(t: np.ndarray) -> np.ndarray:  # (n, T)
        t = np.asarray(t, dtype=float)
        return coef[:, :1] + np.einsum("jk,jkt->jt", coef[:, 1:],
                                       np.sin(k[None, :, None] * t[None, None, :]
                                              + 0.7 * k[None, :, None]))
    return x


def _histories(x, times: list[float]) -> History:
    edges = -DELTA + H * np.arange(round(DELTA / H) + 1)
    edges[-1] = 0.0
    vals = np.stack([x(t + edges) for t in times])  # (B, n, P+1)
    return History(edges, vals[:, :, :-1], vals[:, :, 1:])


@st.composite
def _cases(draw: st.DrawFn) -> dict:
    grid = lambda lo, hi: draw(st.integers(lo, hi)) * H  # noqa: E731 - instants on knots
    a2 = -grid(100, 400)
    return {
        "lam": draw(st.sampled_from([-2.0, -1.0, -0.5, 0.5, 1.0, 2.0])),
        "p0": draw(st.floats(-2, 2).map(lambda v: round(v, 3))),
        "p1": draw(st.floats(-2, 2).map(lambda v: round(v, 3))),
        "p2": draw(st.floats(-2, 2).map(lambda v: round(v, 3))),
        "tau1": grid(40, 400),
        "a2": a2,
        "b2": a2 + grid(20, 100) if a2 + 100 * H <= 0 else 0.0,
        "tau3": grid(40, 400),
        "coef": np.array(draw(st.lists(st.floats(-1, 1), min_size=8, max_size=8))).reshape(2, 4),
        "t0": draw(st.integers(0, 400)) * H,
    }


def _terms(case: dict):
    text = NUM.format(**{k: case[k] for k in ("lam", "p0", "p1", "p2", "tau1")})
    m = loads_model(text, "num.toml")
    ft = m.features
    x, y = ft.states["x"], ft.states["y"]
    th = THETA
    p0, p1, p2, lam = (m.parameters[n] for n in ("p0", "p1", "p2", "lam"))
    a2, b2 = sp.Rational(repr(case["a2"])), sp.Rational(repr(case["b2"]))
    I1 = ft.integral(sp.exp(lam * th) * x**2, -sp.Rational(repr(case["tau1"])), 0)
    I2 = ft.integral((p0 + p1 * th + p2 * th**2) * sp.sin(x) * y, a2, b2)
    I3 = ft.double_integral(x * y + y**2, sp.Rational(repr(case["tau3"])))
    terms = {"I1": I1, "I2": I2, "I3": I3, "F": I1 * I2 + sp.sqrt(1 + I3**2)}
    d = {name: dplus(e, ft) for name, e in terms.items()}
    # Planted defect: D⁺I1 without its −λ·I1 term (the classic slip).
    d["I1_wrong"] = d["I1"] + lam * I1
    return m, terms, d


def _check(case: dict) -> dict[str, tuple[float, float]]:
    m, terms, d = _terms(case)
    names = list(terms)
    ev = compile_quantities({**{f"v_{n}": terms[n] for n in names}, **d}, m.values,
                            m.features.symbols())
    x = _solution(case["coef"])
    t0 = case["t0"]
    hist = _histories(x, [t0 - H, t0, t0 + H])
    F = evaluate_features(m, hist, ev.features, nodes=4)
    out = ev(F)
    res = {}
    for n in [*names, "I1_wrong"]:
        v = out[f"v_{n.removesuffix('_wrong')}"]
        fd = (v[2] - v[0]) / (2 * H)
        scale = 1 + abs(out[n][1])
        res[n] = (abs(out[n][1] - fd) / scale, abs(out["I1"][1] - out["I1_wrong"][1]) / scale)
    return res


# Measured (150 examples): max relative error 4.6e-5 (dominated by the
# O(h²) finite difference with |x'''| up to ~3·4³); tolerance ~10× that.
TOL = 5e-4


# ~0.3 s per example (a model and two lambdify compilations each): half the budget.
@settings(max_examples=max(10, settings().max_examples // 2))
@given(_cases())
def test_dplus_matches_finite_difference_along_solutions(case: dict) -> None:
    res = _check(case)
    for name in ("I1", "I2", "I3", "F"):
        assert res[name][0] < TOL, (name, res[name])
    # The planted wrong D⁺ must fail the same check whenever λ·I1 is not negligible.
    err_wrong, gap = res["I1_wrong"]
    if gap > 10 * TOL:
        assert err_wrong > TOL
