"""Simulating families: stacked evaluation equals the per-subsystem one, and scales.

A family's alike subsystems are evaluated stacked (``StackedEvaluator``, integral groups,
monitor blocks, :func:`sontag_inputs`); groups smaller than ``MIN_GROUP`` use the per-name
evaluator, so small models are simulated bit for bit as before.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import certify.simulate as simulate_module
from certify.control.controllers import StackedEvaluator
from certify.control.sontag import sontag_input, sontag_inputs
from certify.model.loader import load_model
from certify.numeric.compile import evaluator
from certify.numeric.dde import DDEProblem, IntegralGroup, IntegralSpec, SolverSettings, integrate
from certify.numeric.dde._quadrature import Quadrature
from certify.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
RING = ROOT / "models" / "ring.toml"
RING_EXPLICIT = ROOT / "tests" / "data" / "ring_explicit.toml"


def _same(a, b) -> None:
    assert np.array_equal(a.trajectory.x, b.trajectory.x, equal_nan=True)
    assert np.array_equal(a.trajectory.u, b.trajectory.u, equal_nan=True)
    assert np.array_equal(a.trajectory.control_status, b.trajectory.control_status)
    assert a.monitors.keys() == b.monitors.keys()
    for k in a.monitors:
        assert np.array_equal(a.monitors[k], b.monitors[k], equal_nan=True), k
    assert a.trajectory.status == b.trajectory.status
    assert a.diagnosis() == b.diagnosis()


def _close(a, b, rtol: float = 1e-12) -> None:
    for x, y in ((a.trajectory.x, b.trajectory.x), (a.trajectory.u, b.trajectory.u),
                 *((a.monitors[k], b.monitors[k]) for k in a.monitors)):
        scale = float(np.max(np.abs(y)))
        np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol * scale)
    assert np.array_equal(a.trajectory.control_status, b.trajectory.control_status)
    assert a.trajectory.status == b.trajectory.status


@pytest.mark.parametrize("controller", ["none", "sontag"])
def test_ring_family_p8_is_the_explicit_ring_bit_for_bit(controller):
    fam = simulate(load_model(RING, overrides={"p": 8}), controller, t_final=3.0)
    explicit = simulate(load_model(RING_EXPLICIT), controller, t_final=3.0)
    _same(fam, explicit)


@pytest.mark.parametrize("controller", ["none", "sontag"])
def test_stacked_ring_p8_is_the_explicit_ring_stacked_and_the_per_name_one_to_1e12(controller):
    """Forced stacking (every group, however small): the family and the written-out ring
    still agree bit for bit; against the per-name evaluator (cse shares terms across
    subsystems there, which reorders some sums) to 1e-12."""
    fam = simulate(load_model(RING, overrides={"p": 8}), controller, t_final=3.0, stack_min=1)
    explicit = simulate(load_model(RING_EXPLICIT), controller, t_final=3.0, stack_min=1)
    _same(fam, explicit)
    per_name = simulate(load_model(RING_EXPLICIT), controller, t_final=3.0)
    _close(fam, per_name)
    assert np.max(np.abs(per_name.trajectory.u)) > 0.1 or controller == "none"


def test_ring_p40_default_stacking_equals_per_name_to_1e12():
    m = load_model(RING, overrides={"p": 40})
    stacked = simulate(m, "sontag", t_final=1.0)
    per_name = simulate(load_model(RING, overrides={"p": 40}), "sontag", t_final=1.0,
                        stack_min=10**9)
    _close(stacked, per_name)


def test_stacked_evaluator_groups_a_family_and_matches_the_evaluator():
    m = load_model(RING, overrides={"p": 60})
    subs = [s.name for s in m.subsystems]
    se = StackedEvaluator(m, [(("f", "g"), subs), (("a", "b", "V"), subs)])
    assert len(se.groups) >= 1 and sum(g.idx.shape[1] for g in se.groups) >= 100
    names = [f"{q}[{s}]" for s in subs for q in ("f", "g")] + [f"{q}[{s}]" for s in subs
                                                                 for q in ("a", "b", "V")]
    ev = evaluator(m, names)
    rng = np.random.default_rng(0)
    F = rng.normal(size=(len(se.features), 3))
    pos = {s: k for k, s in enumerate(se.features)}
    ref = ev(F[[pos[s] for s in ev.features]])
    out = se(F)
    for q in ("f", "g", "a", "b", "V"):
        for o, sl in se.columns[q].items():
            np.testing.assert_allclose(out[q][:, sl], ref[f"{q}[{o}]"].reshape(3, -1),
                                       rtol=1e-13, atol=1e-13)


def test_none_controller_does_not_derive_the_family():
    """A run without a controller needs f, g and V_i only: nothing is differentiated."""
    m = load_model(RING, overrides={"p": 50})
    res = simulate(m, "none", t_final=0.5)
    assert res.trajectory.ok
    assert m.derived.lyapunov._deriver.done is None
    assert "V[n50]" in res.monitors
    # and the terms, once asked for, are those of the eager derivation
    from certify.model.calculus import derive_all
    assert m.derived.lyapunov["n3"] == derive_all(load_model(RING, overrides={"p": 50})).lyapunov["n3"]


_values = st.one_of(
    st.floats(-1e300, 1e300, allow_nan=False),
    st.sampled_from([0.0, -0.0, 1e-300, -1e-300, 1e-160, -1e-160, 5e-324, 1e150, -1e150, 1e300]),
)


@given(st.integers(1, 4), st.integers(1, 5), st.integers(0, 3), st.data())
def test_sontag_inputs_equal_the_per_subsystem_formula(B, S, m, data):
    a = np.array(data.draw(st.lists(_values, min_size=B * S, max_size=B * S))).reshape(B, S)
    b = np.array(data.draw(st.lists(_values, min_size=B * S * m, max_size=B * S * m)),
                 dtype=float).reshape(B, S, m)
    # b = 0 rows and a ≤ 0 entries on purpose
    zero = np.array(data.draw(st.lists(st.booleans(), min_size=B * S, max_size=B * S))).reshape(B, S)
    b[zero] = 0.0
    org = np.array(data.draw(st.lists(st.booleans(), min_size=B * S, max_size=B * S))).reshape(B, S)
    got = sontag_inputs(a, b, at_origin=org)
    for s in range(S):
        want = sontag_input(a[:, s], b[:, s], at_origin=org[:, s])
        assert np.array_equal(got[:, s], want, equal_nan=True)
    assert np.array_equal(sontag_inputs(a, b)[:, 0], sontag_input(a[:, 0], b[:, 0]),
                          equal_nan=True)


def _hist(theta):
    th = np.asarray(theta)
    return np.stack([np.cos(th + k) for k in range(6)])[None] * np.array([1.0, 0.5])[:, None, None]


def _problem(grouped: bool, blocks: bool, lam: float):
    """Six integrals ∫ e^{λθ} x_k² (θ-free for λ = 0), four of them as one group."""
    specs = [IntegralSpec(q=lambda xs, th, k=k: np.exp(lam * th)[None, :] * xs[:, k, :] ** 2,
                          a=-0.6, b=0.0, theta_free=lam == 0) for k in range(6)]

    def gq(xs, th):
        return np.exp(lam * th)[None, None, :] * xs[:, [1, 2, 3, 4], :] ** 2

    def rows(xs, th, sl):
        return gq(xs, th)[:, sl]

    groups = (IntegralGroup(gq, -0.6, 0.0, (1, 2, 3, 4), q_rows=rows),) if grouped else ()

    def rhs(t, x, xd, aux, u):
        return -x + 0.3 * np.roll(xd[0], 1, axis=1) - 0.1 * aux

    def monitor(t, x, xd, aux, u):
        v = x ** 2 + aux
        if blocks:
            return {tuple(f"V{k}" for k in range(6)): v}
        return {f"V{k}": v[:, k] for k in range(6)}

    return DDEProblem(n=6, rhs=rhs, history=_hist, delays=(0.6,), integrals=tuple(specs),
                      integral_groups=groups, monitor=monitor)


@pytest.mark.parametrize("chunk", [None, 1])
@pytest.mark.parametrize("method", ["quadrature", "augmented"])
def test_engine_integral_groups_and_monitor_blocks_are_the_per_item_paths(method, chunk, monkeypatch):
    """Grouped (in one piece, or chunk by chunk through ``q_rows``) = one by one, bit for bit."""
    if chunk is not None:
        monkeypatch.setattr(Quadrature, "GROUP_CHUNK", chunk)
    s = SolverSettings(h=0.05, integral_method=method)
    lam = 0.7 if method == "quadrature" else 0.0
    ref = integrate(_problem(False, False, lam), 3.0, s)
    new = integrate(_problem(True, True, lam), 3.0, s)
    assert np.array_equal(ref.x, new.x) and np.array_equal(ref.aux, new.aux)
    assert ref.monitors.keys() == new.monitors.keys()
    for k in ref.monitors:
        assert np.array_equal(ref.monitors[k], new.monitors[k])


def _python_calls_during_integrate(p: int, monkeypatch) -> int:
    counts = [0]
    real = simulate_module.integrate

    def counted(*args, **kw):
        def prof(frame, event, arg):
            if event in ("call", "c_call"):
                counts[0] += 1

        sys.setprofile(prof)
        try:
            return real(*args, **kw)
        finally:
            sys.setprofile(None)

    monkeypatch.setattr(simulate_module, "integrate", counted)
    simulate(load_model(RING, overrides={"p": p}), "sontag", t_final=0.6)
    return counts[0]


def test_per_step_python_work_does_not_grow_with_the_network(monkeypatch):
    """Python-level calls during the run (setup excluded) at p = 200 and 800: the same
    up to a few groups more (the per-step work is numpy's, O(N) in C)."""
    small = _python_calls_during_integrate(200, monkeypatch)
    large = _python_calls_during_integrate(800, monkeypatch)
    assert large <= 1.25 * small, (small, large)


@pytest.mark.parametrize("controller", ["none", "sontag"])
def test_kept_quadrature_nodes_and_chunks_change_no_bit(controller, monkeypatch):
    """The engine keeps the Hermite values at the Gauss nodes of whole stored intervals for
    large networks (``NODE_CACHE_MIN``) and evaluates integral groups in chunks
    (``GROUP_CHUNK``); forced on for the stacked p = 20 ring, nothing changes."""
    ref = simulate(load_model(RING, overrides={"p": 20}), controller, t_final=2.0, stack_min=1)
    monkeypatch.setattr(Quadrature, "NODE_CACHE_MIN", 1)
    monkeypatch.setattr(Quadrature, "GROUP_CHUNK", 300)  # a few members per chunk
    kept = simulate(load_model(RING, overrides={"p": 20}), controller, t_final=2.0, stack_min=1)
    _same(kept, ref)
