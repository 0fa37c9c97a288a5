"""The benchmark's hand-written Sontag closed loop (benchmarks/_robots_sontag.py).

It must be the same computation as the model file's ``sontag`` run, or the benchmark's
comparison means nothing: Theorem 1's 𝔞_i, 𝔟_i (and V_i) against certify's compiled
terms of models/robots.toml, and the integrated closed loop against ``certify.simulate``.

How close the two trajectories can be is set by the closed loop itself.  Until the
robots come within 2 cm of their targets (t ≈ 8.9 s) they agree to rounding (measured
4e-16).  Near the targets (6) keeps |u_i| ≈ 11.6 rad/s while |e_i| → 0 (the model's
``dscp`` falsification: f_i does not vanish there), so the feedback gain grows like
1/|e_i|, and RK4 holds each robot at the distance where the closed loop's stiffest
eigenvalue (delays frozen) has λh ≈ −7 — beyond RK4's real stability interval [−2.79, 0]
— whatever the step (λ ≈ −140 s⁻¹ at h = 0.05, −700 s⁻¹ at h = 0.01): the residual
distance is the step's, ≈ 0.033 h (1.6e-3 at h = 0.05, 3.4e-4 at h = 0.01).
There any rounding-level difference is amplified: half-ulp relative noise on the
standalone loop's own input at every evaluation moves its trajectory by 2e-12 to 1e-11
at h = 0.05 (2e-4 at h = 0.01).  The model-file run differs from the standalone one by
3.2e-12, the same amplified rounding of the same formulas evaluated in another order
(certify's compiled 𝔞_i is the expanded form of L_fV_i1, ~1e-13 relative near the
targets against ~1e-16 for the hand-written one; with certify's own 𝔞_i, 𝔟_i in the
standalone loop the difference is still 5e-12).  The test measures that noise response
in the same run and asserts against it.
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
#: while every robot is farther than this from its target the loop is well conditioned
CALM_DISTANCE = 0.02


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


def _calm(tr) -> np.ndarray:
    """The nodes before any robot of any member first comes within :data:`CALM_DISTANCE`
    of its target (t < 8.9 s on the model's ξ)."""
    x = tr.x.reshape(tr.x.shape[0], tr.x.shape[1], S.P, 3)[..., :2]
    near = (np.linalg.norm(x - S.TARGETS, axis=-1) < CALM_DISTANCE).any(axis=(0, 2))
    calm = np.ones(tr.t.shape, dtype=bool) if not near.any() else tr.t < tr.t[np.argmax(near)]
    assert calm.sum() > 100  # the comparison below must cover a real stretch
    return calm


def _close_while_calm(tr, ref) -> None:
    """States, inputs and integral features equal to rounding before the targets' vicinity."""
    calm = _calm(tr)
    assert np.array_equal(tr.t, ref.t) and np.array_equal(tr.x[:, 0], ref.x[:, 0])  # same ξ
    assert np.abs(tr.x - ref.x)[:, calm].max() <= 1e-14  # measured 4e-16 to 7e-16
    assert np.abs(tr.u - ref.u)[:, calm].max() <= 1e-12 * np.abs(ref.u[:, calm]).max()
    assert np.abs(tr.aux - ref.aux)[:, calm].max() <= 1e-14


def test_input_map_and_parameters_are_the_model_files(model):
    assert np.allclose(S.J_INV_T, np.linalg.inv(R.J).T, rtol=0, atol=1e-15)
    assert (R.RHO_W, R.L_BODY) == (S.RW, S.L_BODY)  # the reference's input map, used for ẋ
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
    _close_while_calm(tr, ref)
    dx = np.abs(tr.x - ref.x)

    # the loop's own response to rounding: half-ulp relative noise on its input at every
    # evaluation (two seeds), then the two runs must differ by no more than that (× 10)
    noise = 0.0
    for seed in range(2):
        rng = np.random.default_rng(seed)

        def noisy(t, x, xd, aux, rng=rng):
            u, st = S.control(t, x, xd, aux)
            return u * (1.0 + 2.0 ** -53 * rng.standard_normal(u.shape)), st

        pert = integrate(dataclasses.replace(S.problem(), control=noisy), T_FINAL, SolverSettings(h=H))
        noise = max(noise, float(np.abs(pert.x - tr.x).max()))
    assert 1e-13 < noise < 1e-10  # measured 1.7e-12 and 9.8e-12: the amplification is real
    assert dx.max() <= 10 * noise
    assert dx.max() <= 1e-10


def test_batch_closed_loop_equals_the_model_file_run(model):
    """Three perturbed constant histories: certify's batch (numpy) path, not its one-history
    one, up to t = 10 (the comparison covers the calm stretch only, t < 8.9 s here)."""
    pert = np.random.default_rng(7).normal(scale=0.05, size=(3, 12))
    res = simulate(model, "sontag", t_final=10.0, step=H, sample_period=0, stop_on_unsafe=False,
                   perturb=pert)
    tr = S.run(10.0, H, x0=S.START + pert)
    assert tr.ok
    _close_while_calm(tr, res.trajectory)
