"""The benchmark's hand-written Sontag closed loop (benchmarks/_robots_sontag.py).

It must be the same computation as the model file's ``sontag`` run, or the benchmark's
comparison means nothing: Theorem 1's 𝔞_i, 𝔟_i (and V_i) against certify's compiled
terms of models/robots.toml, and the integrated closed loop against ``certify.simulate``.

How close the two trajectories can be is set by the closed loop itself.  Until the
robots come within a few millimetres of their targets (t ≈ 9 s) they agree to rounding
(measured 3.3e-16).  There (6) keeps |u_i| ≈ 10 rad/s while |e_i| ≈ 1e-3 m — the
``dscp`` falsification of the model: f_i does not vanish at the targets — so the
feedback gain ∂u/∂x is ~10⁴ and any rounding-level difference per evaluation is
amplified: injecting a half-ulp relative noise into the standalone loop's own input at
every evaluation moves its trajectory by 2e-12 to 1e-11 at h = 0.05 (2e-4 at h = 0.01).
The model-file run differs from the standalone one by 3.2e-12: the same amplified
rounding (certify's compiled 𝔞_i is the expanded polynomial form of L_fV_i1, ~1e-13
relative near the targets, the hand-written one ~1e-16), not a different computation.
The test measures that noise response in the same run and asserts against it.
"""

from __future__ import annotations

import dataclasses
import os
import sys

import numpy as np
import pytest

from certify import load_model, simulate
from certify.control.sontag import SontagController
from certify.model.features import DelayFeature, IntegralFeature, StateFeature
from certify.numeric.dde import SolverSettings, integrate

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import _robots_reference as R  # noqa: E402
import _robots_sontag as S  # noqa: E402

H, T_FINAL = 0.05, 20.0
#: before this time no robot is within 2 cm of its target: the loop is well conditioned
T_CALM = 8.5


@pytest.fixture(scope="module")
def model():
    return load_model(os.path.join(ROOT, "models", "robots.toml"))


def _feature_map(model, symbols, x, xd, I):
    """certify's feature symbols → columns of current states, delayed states, integrals."""
    index = {s: k for k, s in enumerate(model.states)}
    out = {}
    for sym in symbols:
        feat = model.features.feature(sym)
        if isinstance(feat, StateFeature):
            out[sym] = x[:, index[feat.state]]
        elif isinstance(feat, DelayFeature):
            assert float(feat.tau) == S.TAU
            out[sym] = xd[:, index[feat.state]]
        else:
            assert isinstance(feat, IntegralFeature) and float(feat.a) == -S.TAU and feat.b == 0
            # robot i's integrand reads exactly its own px_i, py_i
            (robot,) = {str(v)[-1] for v in feat.integrand.free_symbols}
            out[sym] = I[:, int(robot) - 1]
    return out


def test_input_map_and_parameters_are_the_model_files(model):
    assert np.allclose(S.J_INV_T, np.linalg.inv(R.J).T, rtol=0, atol=1e-15)
    par = {name: float(model.values[sym]) for name, sym in model.parameters.items()}
    assert (par["k"], par["eps"], par["tau"], par["Rw"], par["L"]) == (S.K, S.EPS, S.TAU, S.RW, S.L_BODY)
    assert [par[f"sigma{i}"] for i in range(1, 5)] == S.SIGMA.tolist()
    assert (par["rhobar"], par["gbar"]) == (S.RHOBAR, S.GBAR)
    assert [[par[f"qx{i}"], par[f"qy{i}"]] for i in range(1, 5)] == S.TARGETS.tolist()


def test_a_b_equal_certify_compiled_terms(model):
    """𝔞_i, V_i elementwise and 𝔟_i relative to its row (a component of the rotated
    error can cancel to ~0) within 1e-12 on 200 random feature points of the region."""
    ctrl = SontagController(model)
    rng = np.random.default_rng(2026)
    B = 200
    x = rng.uniform(-3.0, 3.0, (B, 12))
    xd = rng.uniform(-3.0, 3.0, (B, 12))
    x[:, 2::3] = rng.uniform(-np.pi, np.pi, (B, 4))
    xd[:, 2::3] = rng.uniform(-np.pi, np.pi, (B, 4))
    I = rng.uniform(0.0, 0.5 * 36.0, (B, 4))  # ∫ over a window of 0.5 of |e|² ≤ 36 in the box
    vals = ctrl.terms(_feature_map(model, model.features.symbols(), x, xd, I))
    a, b, V = S.a_b(x, xd, I)
    for i in range(4):
        r = f"r{i + 1}"
        assert np.all(np.abs(vals[f"a[{r}]"] - a[:, i]) <= 1e-12 * np.abs(a[:, i]))
        assert np.all(np.abs(vals[f"V[{r}]"] - V[:, i]) <= 1e-12 * np.abs(V[:, i]))
        scale = np.abs(b[:, i]).max(axis=1, keepdims=True)
        assert np.all(np.abs(vals[f"b[{r}]"] - b[:, i]) <= 1e-12 * scale)


def test_closed_loop_equals_the_model_file_run(model):
    res = simulate(model, "sontag", t_final=T_FINAL, step=H, sample_period=0, stop_on_unsafe=False)
    ref = res.trajectory
    tr = S.run(T_FINAL, H)
    assert tr.ok and tr.n_steps == ref.n_steps == round(T_FINAL / H)
    assert np.array_equal(tr.t, ref.t)
    # the same initial history ξ
    assert np.array_equal(tr.x[:, 0], ref.x[:, 0])
    calm = tr.t <= T_CALM
    dx = np.abs(tr.x - ref.x)[0]
    assert dx[calm].max() <= 1e-14  # rounding (measured 3.3e-16)
    assert np.abs(tr.u - ref.u)[0, calm].max() <= 1e-12 * np.abs(ref.u[0, calm]).max()
    assert np.abs(tr.aux - ref.aux)[0, calm].max() <= 1e-14

    # the loop's own response to rounding: half-ulp relative noise on its input at every
    # evaluation (three seeds), then the two runs must differ by no more than that (× 10)
    noise = 0.0
    for seed in range(3):
        rng = np.random.default_rng(seed)

        def noisy(t, x, xd, aux, rng=rng):
            u, st = S.control(t, x, xd, aux)
            return u * (1.0 + 2.0 ** -53 * rng.standard_normal(u.shape)), st

        pert = integrate(dataclasses.replace(S.problem(), control=noisy), T_FINAL, SolverSettings(h=H))
        noise = max(noise, float(np.abs(pert.x - tr.x).max()))
    assert 1e-13 < noise < 1e-10  # measured 1.7e-12 to 9.8e-12: the amplification is real
    assert dx.max() <= 10 * noise
    assert dx.max() <= 1e-10
