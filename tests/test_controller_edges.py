"""Edges of the one-history paths: RK4's dense output on floats, the simulator's cached
``f``/``g``, the QP filter's all-feasible fast path, the QP controller where its nominal or
its barrier rows are undefined, the open loop's input box, and eq. (6) at φ = 0 — each
against the batch or general path it stands for.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from test_simulate_deferred import _same
from test_simulate_edges import CUSP, OFF_CUSP, WINDOWS

import certify.simulate as simulate_module
from certify.control.controllers import (
    NONFINITE,
    OK,
    SLIDING_SATURATED,
    Controller,
    QPModelController,
    SontagModelController,
    make_controller,
)
from certify.control.qp import QPSettings, SafetyFilter
from certify.control.sontag import SontagController, sontag_input, sontag_row
from certify.model.loader import loads_model
from certify.numeric.dde import _tableaux
from certify.numeric.dde._tableaux import dp5_dense, rk4_dense


# ------------------------------------------------------------ 1. rk4_dense(...).floats
def _dense_data(rng, B: int, nz: int):
    t0 = float(rng.uniform(0, 10))
    h = float(rng.choice([0.05, 0.01, 1e-3, 0.3]))
    z0 = rng.standard_normal((B, nz)) * 10.0 ** rng.uniform(-6, 6, (B, nz))
    ks = [rng.standard_normal((B, nz)) * 10.0 ** rng.uniform(-6, 6, (B, nz)) for _ in range(4)]
    # nodes inside the step, at its ends and (extrapolation) a little beyond
    s = (t0 + h * np.concatenate([rng.uniform(0, 1, 12), [0.0, 1.0, 0.5, 1.2, -0.1]])).tolist()
    return t0, h, z0, ks, s


@pytest.mark.parametrize("B", [1, 3])
def test_rk4_dense_floats_are_member_0_of_dense_bit_for_bit(B):
    rng = np.random.default_rng(15)
    for _ in range(200):
        t0, h, z0, ks, s = _dense_data(rng, B, int(rng.integers(1, 6)))
        dense = rk4_dense(t0, h, z0, ks)
        if not hasattr(dense, "floats"):
            pytest.skip("numpy's array power is not pow here: no float version")
        want = dense(np.array(s))[:, 0, :]
        got = np.array(dense.floats(s))
        assert got.tobytes() == want.tobytes()  # the signs of zeros and NaN payloads too


def test_rk4_dense_floats_with_nonfinite_stages():
    # inf·0, inf − inf: Python floats give NaN as numpy does (no exception to fall back on)
    z0 = np.array([[1.0, np.inf, 0.0]])
    ks = [np.array([[np.inf, -np.inf, np.nan]]), np.array([[1.0, 2.0, 3.0]]),
          np.array([[0.0, np.inf, 1.0]]), np.array([[1e308, 1e308, -1e308]])]
    dense = rk4_dense(0.5, 0.05, z0, ks)
    if not hasattr(dense, "floats"):
        pytest.skip("no float version here")
    s = [0.5, 0.52, 0.55, 0.56]
    with np.errstate(all="ignore"):
        want = dense(np.array(s))[:, 0, :]
    got = np.array(dense.floats(s))
    assert np.array_equal(got, want, equal_nan=True)


def test_rk4_dense_has_no_floats_where_array_powers_are_not_pow(monkeypatch):
    monkeypatch.setattr(_tableaux, "array_powers_are_pow", lambda: False)
    rng = np.random.default_rng(1)
    t0, h, z0, ks, _s = _dense_data(rng, 1, 2)
    assert not hasattr(rk4_dense(t0, h, z0, ks), "floats")
    # the adaptive step's dense output never has one: LeanWindows takes extrap's numpy path
    assert not hasattr(dp5_dense(t0, h, z0, z0, ks + ks[:3], z0), "floats")


# ------------------------------------------------------------ 2. rhs_one's cache
# test_simulate_edges' WINDOWS (three windows, one delay) under a zero-order hold
HOLD = dict(t_final=3.0, step=0.03, sample_period=0.09)


def _no_floats(monkeypatch):
    """``simulate``'s lean dynamics without their float version (flat's numpy path)."""
    real = simulate_module.single_stacked

    def wrapped(*a, **k):
        call = real(*a, **k)
        flat = getattr(call, "flat", None)
        if flat is not None:
            flat.floats = lambda src1: None
        return call

    monkeypatch.setattr(simulate_module, "single_stacked", wrapped)


@pytest.mark.parametrize("kw", [dict(method="rk4"), dict(method="adaptive"),
                                dict(method="rk4", sample_period=0)])
def test_rhs_one_floats_and_its_numpy_fallback_give_the_same_run(kw, monkeypatch):
    model = loads_model(WINDOWS)
    kw = {**HOLD, **kw}
    fast = simulate_module.simulate(model, controller="sontag", **kw).trajectory
    with monkeypatch.context() as m:
        _no_floats(m)
        slow = simulate_module.simulate(model, controller="sontag", **kw).trajectory
    _same(fast, slow)


def test_the_engine_never_rewrites_features_it_hands_over_again(monkeypatch):
    # rhs_one (and rhs) reuse f and g when xd and aux are the objects of the last call and x
    # compares equal: sound only if the engine never writes into an xd/aux it passes again.
    # Recorded at every call: an object passed again holds what it held.
    model = loads_model(WINDOWS)
    real = simulate_module.DDEProblem
    seen: dict = {}
    hits = [0, 0]  # xd, aux passed again

    def problem(*a, **k):
        rhs = k["rhs"]

        def watched(t, x, xd, aux, u):
            for j, arr in enumerate((xd, aux)):
                key = id(arr)
                if key in seen and seen[key][0] is arr:
                    hits[j] += 1
                    assert np.array_equal(seen[key][1], arr, equal_nan=True), t
                seen[key] = (arr, arr.copy())
            return rhs(t, x, xd, aux, u)

        k["rhs"] = watched
        return real(*a, **k)

    monkeypatch.setattr(simulate_module, "DDEProblem", problem)
    simulate_module.simulate(model, controller="sontag", **{**HOLD, "t_final": 1.5})
    assert hits[0] > 0, hits  # (the features a sample node's two derivatives share)


# ------------------------------------------------------------ 3. _solve_arrays' fast path
def _qp_batch(rng, n: int, m: int, k: int):
    u_nom = rng.standard_normal((n, m)) * 3
    A = rng.standard_normal((n, k, m))
    b = rng.uniform(0.0, 2.0, (n, k))  # u = 0 feasible: every problem is
    return u_nom, A, b


@pytest.mark.parametrize("duals", [True, False])
@pytest.mark.parametrize("box", [None, (-1.0, 1.0)])
def test_all_feasible_fast_path_equals_the_general_branch(duals, box):
    rng = np.random.default_rng(5)
    m, k, n = 2, 3, 40
    lo = None if box is None else [box[0]] * m
    hi = None if box is None else [box[1]] * m
    fast_f = SafetyFilter(m, k, lo, hi, QPSettings())
    gen_f = SafetyFilter(m, k, lo, hi, QPSettings())
    u_nom, A, b = _qp_batch(rng, n, m, k)
    prev = rng.standard_normal((n, m))
    fast = fast_f._solve_arrays(u_nom, A, b, prev, time.perf_counter(), duals=duals)
    assert (fast[1] == 0).all()  # all optimal: the fast path ran
    # one infeasible problem appended sends the whole batch through the general branch
    bad_A = np.concatenate([A, np.zeros((1, k, m))])
    bad_b = np.concatenate([b, -np.ones((1, k))])
    gen = gen_f._solve_arrays(np.concatenate([u_nom, u_nom[:1]]), bad_A, bad_b,
                              np.concatenate([prev, prev[:1]]), time.perf_counter(), duals=duals)
    assert gen[1][-1] != 0
    fields = range(7) if duals else (0, 1, 2, 3, 6)  # without duals λ, ν are left unset
    for j in fields:
        assert np.array_equal(fast[j], gen[j][:n]), j
    # and problem by problem what solve() gives
    for i in range(n):
        one = SafetyFilter(m, k, lo, hi, QPSettings()).solve(u_nom[i], A[i], b[i], prev[i])
        assert np.array_equal(one.u, fast[0][i]) and one.violation == fast[3][i]
        if duals:
            assert np.array_equal(one.multipliers, fast[4][i])
            assert np.array_equal(one.box_multipliers, fast[5][i])
    # the log: the same statuses, applied policies and violations
    for col in (0, 1, 2):
        assert fast_f.log._column(col) == gen_f.log._column(col)[:n]


# ------------------------------------------------------------ 4. QPModelController, open loop
# x = 0: B1 = 1/(0.5 − x) + sqrt(x² + x⁴) has ∂B1/∂x = NaN, so the barrier row is not
# finite; the input box [0.5, 1] excludes 0.
BOX = (CUSP.replace('V1 = "sqrt(x**2 + x**4)"', 'V1 = "x**2"')
       .replace('B1 = "1/(0.5 - x)"', 'B1 = "1/(0.5 - x) + sqrt(x**2 + x**4)"')
       .replace('g = [["1"]]', 'g = [["1"]]\ninput_bounds = [[0.5, 1.0]]'))


def test_qp_held_zero_is_clipped_to_the_box_where_the_barrier_rows_are_undefined():
    # With no previous input the held input is 0 clipped to the box, as every controller's
    # output is (status non-finite): never an input outside the actuator's limits.
    ctrl = make_controller(loads_model(BOX), "qp")
    with np.errstate(all="ignore"):
        vals = ctrl._ev(np.zeros((1, 1)))
        out = ctrl(np.zeros((1, 1)))
        out2 = ctrl(np.zeros((1, 2)))
    assert not np.isfinite(vals["LgB1[wall]"]).all()
    assert out.status.tolist() == [NONFINITE] and out2.status.tolist() == [NONFINITE] * 2
    assert 0.5 <= out.u[0, 0] <= 1.0, out
    assert (out2.u >= 0.5).all(), out2


def test_a_qp_run_starting_where_the_barrier_rows_are_undefined_stays_in_the_box():
    # the same finding through simulate: ξ = 0, the first call has no previous input, so
    # u = 0 is applied (and then held: x stays 0) for the whole run; max_input 0 outside [0.5, 1]
    model = loads_model(BOX)
    with np.errstate(all="ignore"):
        run = simulate_module.simulate(model, "qp", t_final=0.2, step=0.05, sample_period=0)
    assert run.trajectory.x[0, 0, 0] == 0.0 and run.trajectory.control_status[0, 0] == NONFINITE
    assert (run.trajectory.u >= 0.5).all(), run.trajectory.u


def test_qp_held_previous_input_is_applied_unfiltered_where_the_rows_are_undefined():
    # as before the change: the previous input held as it is, status non-finite
    ctrl = make_controller(loads_model(BOX), "qp")
    with np.errstate(all="ignore"):
        out = ctrl(np.zeros((1, 2)), np.array([[0.75], [0.6]]))
    assert out.u.tolist() == [[0.75], [0.6]] and out.status.tolist() == [NONFINITE] * 2


# 𝔟 = 2x·(1/x³) + 2y = 2/x² + 2y is inf at the origin, where V = 0; the barrier on y has
# finite rows there (LgB1 = 4, qp_b = 0.5).
SING = (CUSP.replace('states = ["x"]', 'states = ["x", "y"]').replace('f = ["-x"]', 'f = ["-x", "-y"]')
        .replace('g = [["1"]]', 'g = [["1/x**3"], ["1"]]')
        .replace('region = [[-2.0, 2.0]]', 'region = [[-2.0, 2.0], [-2.0, 2.0]]')
        .replace('initial = ["0"]', 'initial = ["0", "0"]')
        .replace('V1 = "sqrt(x**2 + x**4)"', 'V1 = "x**2 + y**2"')
        .replace('h = "0.5 - x"', 'h = "0.5 - y"').replace('B1 = "1/(0.5 - x)"', 'B1 = "1/(0.5 - y)"'))


@pytest.mark.parametrize("held", [None, 0.01, 100.0, np.nan])
def test_qp_undefined_nominal_filters_the_held_input(held):
    # finite rows: the applied input meets them (or is the least violation), finite, and the
    # status is non-finite whatever the QP said (the worst code of the two)
    ctrl = make_controller(loads_model(OFF_CUSP), "qp")
    F = np.full((1, 2), 0.2)
    prev = None if held is None else np.full((2, 1), held)
    with np.errstate(all="ignore"):
        vals = ctrl._ev(F)
        out = ctrl(F, prev)
        one = ctrl(F[:, :1], None if prev is None else prev[:1])
    assert not np.isfinite(vals["b[s1]"]).all() and np.isfinite(vals["LgB1[wall]"]).all()
    assert out.status.tolist() == [NONFINITE] * 2 and one.status.tolist() == [NONFINITE]
    assert np.isfinite(out.u).all() and np.array_equal(out.u[:1], one.u)
    lhs = vals["LgB1[wall]"][:, 0] * out.u[:, 0]
    assert (lhs <= vals["qp_b[wall]"] + 1e-9).all(), (out, vals)
    if held is not None and np.isfinite(held) and held * vals["LgB1[wall]"][0, 0] <= vals["qp_b[wall]"][0]:
        assert out.u[0, 0] == held  # a feasible held input is applied as it is


def test_open_loop_is_clipped_to_the_box_and_one_defers():
    ctrl = make_controller(loads_model(BOX), "none")
    assert type(ctrl) is Controller and ctrl.bounded
    assert ctrl.one([]) is None
    out = ctrl(np.zeros((0, 3)))
    assert out.u.tolist() == [[0.5]] * 3 and out.status.tolist() == [SLIDING_SATURATED] * 3
    run = simulate_module.simulate(loads_model(BOX), "none", t_final=0.2, step=0.05,
                                   sample_period=0).trajectory
    assert (run.u[:, 0, 0] == 0.5).all() and (run.control_status == SLIDING_SATURATED).all()


# ------------------------------------------------------------ 5. eq. (6) at φ = 0
def test_eq6_at_the_origin_with_an_infinite_b_is_zero():
    # At φ = 0 eq. (6) is u = 0 whatever the terms, an infinite component of 𝔟 included
    # (b/‖b‖ would be NaN there, and −0·NaN is NaN).
    with np.errstate(all="ignore"):
        u = sontag_input(np.array([1.0, 0.0]), np.array([[np.inf, 1.0], [-np.inf, 0.0]]),
                         at_origin=np.array([True, True]))
    assert sontag_row(1.0, [np.inf, 1.0], True) == [0.0, 0.0]
    assert np.array_equal(u, np.zeros((2, 2))), u


def test_eq6_at_the_origin_of_undefined_terms_is_the_bits_of_sontag_row():
    # With a NaN or infinite 𝔞 (𝔟 finite) at φ = 0, the batch formula and the row formula
    # give the same bits (+0, not −0).
    with np.errstate(all="ignore"):
        for a in (np.nan, np.inf):
            u = sontag_input(np.array([a]), np.array([[1.0, -2.0]]), at_origin=np.array([True]))
            assert u.tobytes() == np.array([sontag_row(a, [1.0, -2.0], True)]).tobytes(), (a, u)


def test_sontag_at_an_origin_with_infinite_b_does_not_depend_on_the_batch_size():
    # One history (the floats of sontag_row) and a batch (sontag_input) agree at such an
    # origin: the same input, the same status.
    ctrl = make_controller(loads_model(SING), "sontag")
    prev = np.array([[0.3], [0.3]])
    with np.errstate(all="ignore"):
        one = ctrl(np.zeros((2, 1)), prev[:1])
        two = ctrl(np.zeros((2, 2)), prev)
    assert one.u.tolist() == [[0.0]] and one.status.tolist() == [OK]
    assert np.array_equal(two.u[:1], one.u) and two.status[:1].tolist() == [OK], two


def test_a_run_at_an_origin_with_infinite_b_records_the_same_status_in_a_batch():
    # the same through simulate: the first node's status of one history and of a batch of two
    # copies of it (g u = inf·0 then stops both runs: non-finite state)
    model = loads_model(SING)
    kw = dict(t_final=0.2, step=0.05, sample_period=0)
    with np.errstate(all="ignore"):
        one = simulate_module.simulate(model, "sontag", **kw).trajectory
        two = simulate_module.simulate(model, "sontag", perturb=np.zeros((2, 2)), **kw).trajectory
    assert one.control_status[:, 0].tolist() == [OK]  # (members, nodes)
    assert two.control_status[:, 0].tolist() == [OK, OK], two.control_status


def test_qp_at_an_origin_with_infinite_b_does_not_depend_on_the_batch_size():
    # The QP's nominal at such an origin: the same for one history and a batch.
    ctrl = make_controller(loads_model(SING), "qp")
    prev = np.array([[0.1], [0.1]])
    with np.errstate(all="ignore"):
        one = ctrl(np.zeros((2, 1)), prev[:1])
        two = ctrl(np.zeros((2, 2)), prev)
    assert one.u.tolist() == [[0.0]] and one.status.tolist() == [OK]
    assert np.array_equal(two.u[:1], one.u) and two.status[:1].tolist() == [OK], two


class _OwnInputs(SontagController):
    """A user's formula: eq. (6) at a third of the gain (its own ``inputs``)."""

    def inputs(self, vals):
        return super().inputs(vals) / 3.0


class _OwnStacked(SontagController):
    def stacked(self, F):
        return 2.0 * super().stacked(F)


@pytest.mark.parametrize("cls", [_OwnInputs, _OwnStacked])
def test_sontag_subclass_formula_is_never_bypassed(cls):
    model = loads_model(WINDOWS)
    inner = cls(model)
    F = np.random.default_rng(2).uniform(-1, 1, len(inner.features))
    assert inner.one(F.tolist()) is None
    ctrl = SontagModelController(model)
    ctrl.inner = inner
    got = ctrl.one(F.tolist())
    assert got is None  # the model controller hands over to its batch call: the subclass's
    plain = SontagController(model)
    assert np.array_equal(ctrl(F[:, None]).u, inner.stacked(F[:, None]))
    assert plain.one(F.tolist()) is not None


def test_sontag_model_controller_subclass_call_is_never_bypassed():
    class Doubled(SontagModelController):
        def __call__(self, F, u_prev=None):
            out = super().__call__(F, u_prev)
            return type(out)(2.0 * out.u, out.status)

    model = loads_model(WINDOWS)
    F = np.random.default_rng(4).uniform(-1, 1, len(SontagController(model).features))
    assert Doubled(model).one(F.tolist()) is None
    assert SontagModelController(model).one(F.tolist()) is not None


@pytest.mark.parametrize("solver", ["daqp", "clarabel", "osqp"])
def test_qp_undefined_nominal_with_a_nonfinite_held_input_does_not_raise(solver):
    # A non-finite previous input is never passed on as the nominal (cvxpy's solvers raise
    # on it): 0 clipped to the box stands in for it.
    if solver != "daqp":
        pytest.importorskip("cvxpy")
    ctrl = QPModelController(loads_model(OFF_CUSP), QPSettings(solver=solver))
    F = np.full((1, 1), 0.2)
    with np.errstate(all="ignore"):
        out = ctrl(F, np.array([[np.nan]]))
        vals = ctrl._ev(F)
    assert out.status.tolist() == [NONFINITE]
    assert np.isfinite(out.u).all()
    assert vals["LgB1[wall]"][0, 0] * out.u[0, 0] <= vals["qp_b[wall]"][0] + 1e-7


def test_qp_undefined_nominal_and_an_infeasible_qp_is_non_finite_and_logged_infeasible():
    # the box [0.5, 1] against u ≤ qp_b/LgB1 ≈ 0.227 at x = 0.2: no input meets both.  The
    # history's one code is the worst, non-finite; the filter's log keeps "infeasible" and
    # the least-violation input (inside the box) is what is applied.
    model = loads_model(OFF_CUSP.replace('g = [["1"]]', 'g = [["1"]]\ninput_bounds = [[0.5, 1.0]]'))
    ctrl = make_controller(model, "qp")
    with np.errstate(all="ignore"):
        out = ctrl(np.full((1, 1), 0.2), np.array([[0.7]]))
    assert out.status.tolist() == [NONFINITE] and out.u.tolist() == [[0.5]]
    assert ctrl.log.statuses[-1] == "infeasible" and ctrl.log.applied[-1] == "least-violation"
