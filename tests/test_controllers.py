"""Theorem 1's formula (6) and the sliding-mode law (15)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from certify.control.sliding_mode import (
    SINGULAR,
    SlidingModeController,
    j_matrices,
    sliding_input_j_form,
)
from certify.control.sontag import SontagController, sontag_gain, sontag_input
from certify.model.loader import loads_model
from certify.numeric.history import History, sample_histories

finite = st.floats(-1e100, 1e100, allow_nan=False, allow_infinity=False)


@given(arrays(float, 8, elements=finite), arrays(float, (8, 3), elements=finite))
def test_closed_loop_decrease_eq7(a, b):
    """Along (6): 𝔞 + 𝔟u = −sqrt(𝔞² + ‖𝔟‖⁴) ≤ 0 wherever 𝔟 ≠ 0, and u = 0 where 𝔟 = 0."""
    u = sontag_input(a, b)
    nb = np.array([np.linalg.norm(row / max(np.abs(row).max(), 1e-300)) * max(np.abs(row).max(), 1e-300)
                   for row in b])
    with np.errstate(all="ignore"):
        representable = 2 * np.abs(a) / nb + nb < 1e300  # |u| ≤ 2|𝔞|/‖𝔟‖ + ‖𝔟‖
    assert np.all(np.isfinite(u[representable | (nb == 0)]))
    beta = np.einsum("bm,bm->b", b, b)
    lhs = a + np.einsum("bm,bm->b", b, u)
    live = (beta > 1e-250) & (beta < 1e250)  # where the check itself is representable
    want = -np.hypot(a, beta)
    err = np.abs(lhs - want)
    assert np.all(err[live] <= 1e-9 * np.abs(want[live]) + 1e-12)
    assert np.all(u[np.all(b == 0, axis=1)] == 0)


def test_gain_has_no_cancellation_near_b_zero():
    a = np.array([-1.0, -1e-3, 1.0])
    beta = np.array([1e-12, 1e-12, 1e-12])
    c = sontag_gain(a, beta)
    # For a < 0 the exact value is β/(|a| + sqrt(a² + β²)) ≈ β/(2|a|).
    np.testing.assert_allclose(c[:2], beta[:2] / (2 * np.abs(a[:2])), rtol=1e-9)
    assert c[2] == pytest.approx(2.0 / 1e-12)


DSCP_MODEL = """
format = "certify/1"
[model]
name = "dscp_holds"
delay_bound = 0.5
[[subsystem]]
name = "s1"
states = ["x"]
inputs = ["u"]
f = ["x + 0.5*delay(x, 0.5)"]
g = [["1 + x**2"]]
[[lyapunov]]
subsystem = "s1"
V1 = "x**2/2"
V2 = "integral(x**2, -0.5, 0)"
rho = "s"
[controller.sontag]
"""


def test_formula_continuous_at_origin_with_dscp():
    """Thm 1: with the DSCP, |u| → 0 along histories shrinking to 0."""
    model = loads_model(DSCP_MODEL)
    ctrl = SontagController(model)
    rng = np.random.default_rng(1)
    base = sample_histories(model, 200, rng, family="mixed", box=(np.array([-1.0]), np.array([1.0])))
    sups = []
    for delta in (1.0, 1e-2, 1e-4, 1e-6):
        h = History(base.edges, base.left * delta, base.right * delta,
                    {k: v * delta for k, v in base.points.items()})
        u = ctrl.on_history(h)["s1"]
        assert np.all(np.isfinite(u))
        sups.append(np.abs(u).max())
    assert sups[-1] < 1e-4 and all(b < a for a, b in itertools.pairwise(sups))


SLIDING_MODEL = """
format = "certify/1"
[model]
name = "sliding_demo"
delay_bound = 0.5
[parameters]
kappa = 0.1
[[subsystem]]
name = "r"
states = ["px", "py"]
inputs = ["ux", "uy"]
f = ["0.1*(px - delay(px, 0.5))", "0.05*py"]
g = [["1", "0.2"], ["0", "1 + 0.1*px**2"]]
equilibrium = [0.0, 0.0]
region = [[-3, 3], [-3, 3]]
initial = ["2.0", "1.5"]
[[lyapunov]]
subsystem = "r"
V1 = "px**2 + py**2"
V2 = "0.1*integral(px**2 + py**2, -0.5, 0)"
rho = "s"
[[barrier]]
name = "o1"
subsystem = "r"
h = "(px - 1)**2 + (py - 1)**2 - 0.25"
B1 = "1/((px - 1)**2 + (py - 1)**2 - 0.25)"
[[sliding]]
subsystem = "r"
U = "V + kappa*o1"
[controller.sliding]
K = 2.0
varpi = 0.05
"""


def test_sliding_law_equals_j_matrix_form():
    model = loads_model(SLIDING_MODEL)
    ctrl = SlidingModeController(model)
    rng = np.random.default_rng(2)
    hist = sample_histories(model, 50, rng, box=(np.array([-3.0, -3.0]), np.array([0.0, 3.0])))
    out = ctrl.on_history(hist)
    from certify.numeric.compile import evaluator
    from certify.numeric.history import evaluate_features

    ev = evaluator(model, ["f[r]", "g[r]", "H[r]", "G[r]", "L[r]", "U[r]", "F[r]"])
    vals = ev(evaluate_features(model, hist, ev.features))
    for k in range(hist.batch):
        f, g, H, G = vals["f[r]"][k], vals["g[r]"][k], vals["H[r]"][k], vals["G[r]"][k]
        J1, J2 = j_matrices(f, g, G)
        scale = abs(vals["F[r]"][k]) + 1.0
        assert abs(H @ J1 @ H) <= 1e-10 * scale  # H J1 Hᵀ = 0
        assert H @ J2 @ H == pytest.approx(vals["F[r]"][k], rel=1e-10, abs=1e-12)  # H J2 Hᵀ = F
        u_j = sliding_input_j_form(f, g, H, G, vals["L[r]"][k], vals["U[r]"][k], 2.0, 0.05)
        np.testing.assert_allclose(out.u["r"][k], u_j, rtol=1e-9, atol=1e-12)
    # and the law makes D⁺W = U (F + G u + L) = −K U²/(|U| + ϖ) (proof of Thm 3)
    Gu = np.einsum("bm,bm->b", vals["G[r]"], out.u["r"])
    U = vals["U[r]"]
    np.testing.assert_allclose(U * (vals["F[r]"] + Gu + vals["L[r]"]), -2.0 * U**2 / (np.abs(U) + 0.05),
                               rtol=1e-8, atol=1e-10)


def test_sliding_reports_singular_G_instead_of_nan():
    model = loads_model(SLIDING_MODEL.replace('g = [["1", "0.2"], ["0", "1 + 0.1*px**2"]]',
                                              'g = [["px", "0"], ["0", "px"]]'))
    ctrl = SlidingModeController(model)
    z = np.zeros((1, 2, len(sample_histories(model, 1, np.random.default_rng(0)).edges) - 1))
    hist = History(sample_histories(model, 1, np.random.default_rng(0)).edges, z, z)  # px = 0 ⇒ G = 0
    out = ctrl.on_history(hist)
    assert out.status["r"][0] == SINGULAR
    assert np.all(np.isfinite(out.u["r"]))


@pytest.mark.parametrize("a, b", [(np.nan, [1.0, 2.0]), (1.0, [np.nan, 0.0]), (-np.inf, [1.0, 0.5]),
                                  (0.3, [np.inf, 1.0]), (np.nan, [0.0, 0.0])])
def test_formula_of_a_non_finite_term_is_not_a_number(a, b):
    # A NaN 𝔞 would otherwise give a finite input (the branch test a > 0 is False) and a NaN
    # 𝔟 the input 0 ("otherwise"): both would be recorded as a healthy controller.
    from certify.control.sontag import sontag_row

    with np.errstate(all="ignore"):
        u = sontag_input(np.array([a, 0.5]), np.array([b, [1.0, -1.0]]))
    assert np.isnan(u[0]).all() and np.isfinite(u[1]).all()
    assert all(np.isnan(sontag_row(a, list(b), False)))


def test_controller_holds_the_input_where_the_terms_are_not_finite():
    # a NaN position of robot 1: its 𝔟_1 is NaN (and 𝔞_1); eq. (6) gave u_1 = 0 "ok" before
    from pathlib import Path

    from certify.control.controllers import NONFINITE, make_controller
    from certify.model.loader import load_model

    ctrl = make_controller(load_model(Path(__file__).resolve().parents[1] / "models" / "robots.toml"),
                           "sontag")
    F = np.random.default_rng(0).uniform(-2, 2, (len(ctrl.features), 2))
    F[0, 0] = np.nan
    prev = np.full((2, ctrl.m), 0.25)
    with np.errstate(all="ignore"):
        out = ctrl(F, prev)
    assert out.status.tolist() == [NONFINITE, 0]
    assert np.array_equal(out.u[0], prev[0]) and np.isfinite(out.u[1]).all()
    assert ctrl.one(F[:, 0].tolist(), prev[:1]) is None  # the batch call decides
