"""The simulator's fast paths change no number: each against the path it replaces.

* monitors (and, when only they read them, the integral features) computed after a
  fixed-step run (``DDEProblem.deferred_monitor``) against monitors at every node;
* one history's integral features from kept interval products and batched integrands
  (``Quadrature.lean_integrals``) against the general quadrature;
* the one-history calls of compiled code on Python floats (``scalar_function``) against
  the same code on numpy scalars, integrands on floats (``elementwise_function``,
  ``IntegralSpec.node_q``) against numpy arrays, and a controller's one-history call
  (``Controller.one``) against its batch call.

Every comparison is ``np.array_equal`` (bit for bit), on the robots (``none``, ``sontag``
stopped when unsafe and not, zero-order hold, a perturbed batch) and on small problems
with θ-dependent integrands, history jumps and a monitor that turns non-finite.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import certify.numeric.dde._run as run_module
import certify.simulate as simulate_module
from certify.control._single import _OneHistory
from certify.control.controllers import SontagModelController, make_controller
from certify.model.loader import load_model
from certify.numeric.compile import elementwise_function, evaluator, lambdify_numpy, scalar_function
from certify.numeric.dde import DDEProblem, IntegralSpec, SolverSettings, integrate
from certify.numeric.dde._quadrature import Quadrature

ROBOTS = Path(__file__).resolve().parents[1] / "models" / "robots.toml"


@pytest.fixture(scope="module")
def robots():
    return load_model(ROBOTS)


def _same(a, b) -> None:
    """Two trajectories, every array and the statuses, bit for bit."""
    assert a.status == b.status
    for name in ("t", "x", "dxdt", "u", "control_status", "aux", "stop_time"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert a.monitors.keys() == b.monitors.keys()
    for k in a.monitors:
        assert np.array_equal(a.monitors[k], b.monitors[k], equal_nan=True), k


def _reference(problem: DDEProblem, t_final, settings, monkeypatch):
    """The same problem through the paths the fast ones replace."""
    plain = dataclasses.replace(problem, deferred_monitor=False, integral_batches=())
    with monkeypatch.context() as m:
        m.setattr(Quadrature, "LEAN", False)
        return integrate(plain, t_final, settings)


RUNS = {
    "none": dict(controller="none", t_final=6.0, step=0.05, sample_period=0),
    "sontag, not stopped": dict(controller="sontag", t_final=4.0, step=0.05, sample_period=0,
                                stop_on_unsafe=False),
    "sontag, stopped when unsafe": dict(controller="sontag", t_final=4.0, step=0.05,
                                        sample_period=0),
    "sontag, zero-order hold": dict(controller="sontag", t_final=1.5, step=0.01, sample_period=0.02),
    "none, batch of 3": dict(controller="none", t_final=2.0, step=0.05,
                             perturb=np.linspace(-0.05, 0.05, 36).reshape(3, 12)),
}


@pytest.mark.parametrize("run", list(RUNS))
def test_robots_fast_paths_are_bit_for_bit(robots, run, monkeypatch):
    seen = []

    def both(problem, t_final, settings=None):
        fast = integrate(problem, t_final, settings)
        _same(fast, _reference(problem, t_final, settings, monkeypatch))
        seen.append(problem)
        return fast

    monkeypatch.setattr(simulate_module, "integrate", both)
    res = simulate_module.simulate(robots, **RUNS[run])
    assert seen and seen[0].deferred_monitor
    assert seen[0].integral_batches  # the robots' four V_i2 integrands: one call
    if "stopped" in run and "not" not in run:
        assert any("unsafe" in s for s in res.trajectory.status)


def _problem(monitor, *, batch: int = 1, jump: bool = False, stop=None) -> DDEProblem:
    """ẋ = −x(t−0.4) + 0.1 sin(∫ e^θ x² dθ) − 0.3 u, u = x; monitored: the integrals."""
    specs = (IntegralSpec(lambda xs, th: np.exp(th)[None, :] * xs[:, 0, :] ** 2, -0.7, 0.0),
             IntegralSpec(lambda xs, th: xs[:, 1, :] ** 2, -0.7, 0.0, theta_free=True),
             IntegralSpec(lambda xs, th: xs[:, 0, :] * xs[:, 1, :], -0.3, -0.1, theta_free=True))
    x0 = np.linspace(0.5, 1.5, 2 * batch).reshape(batch, 2)

    def history(th):
        h = x0[:, :, None] * np.cos(th)[None, None, :]
        return np.where(th[None, None, :] < -0.25, 0.5 * h, h) if jump else h

    return DDEProblem(
        n=2, history=history, delays=(0.4,), integrals=specs, m=2,
        history_jumps=(-0.25,) if jump else (),
        rhs=lambda t, x, xd, aux, u: -xd[0] - 0.3 * u,
        control=lambda t, x, xd, aux: (x.copy(), 0),
        monitor=monitor, stop=stop, integrals_in_rhs=False, integrals_in_control=False,
        integrals_in_stop=False, deferred_monitor=True)


def _monitor(t, x, xd, aux, u):
    return {("I0", "I1", "I2"): aux.copy(), "x0": x[:, 0] + 0.0 * t}


@pytest.mark.parametrize("batch", [1, 2])
@pytest.mark.parametrize("jump", [False, True])
def test_deferred_integrals_match_the_run(batch, jump, monkeypatch):
    problem = _problem(_monitor, batch=batch, jump=jump)
    settings = SolverSettings(h=0.05)
    fast = integrate(problem, 2.0, settings)
    _same(fast, _reference(problem, 2.0, settings, monkeypatch))
    assert np.isfinite(fast.aux).all()


@pytest.mark.parametrize("sample_period", [None, 0.1])
def test_lean_integrals_match_the_general_quadrature(sample_period, monkeypatch):
    # θ-free integrals read by the controller: computed at every stage (or sample), one history
    base = _problem(_monitor)
    problem = dataclasses.replace(base, integrals=base.integrals[1:], integrals_in_control=True,
                                  monitor=lambda t, x, xd, aux, u: {("I1", "I2"): aux.copy()},
                                  control=lambda t, x, xd, aux: (x + aux, 0))
    settings = SolverSettings(h=0.05, sample_period=sample_period)
    lean = Quadrature.lean_integrals
    used = []

    def counted(self, t, z):
        out = lean(self, t, z)
        used.append(out is not None)
        return out

    monkeypatch.setattr(Quadrature, "lean_integrals", counted)
    fast = integrate(problem, 4.0, settings)
    assert sum(used) > 0.75 * len(used)  # all but the stages whose window reaches before 0
    _same(fast, _reference(problem, 4.0, settings, monkeypatch))


def test_a_deferred_monitor_that_is_not_finite_stops_the_member_as_before(monkeypatch):
    def monitor(t, x, xd, aux, u):
        return {"m": np.where(t >= 0.8, np.nan, x[:, 0])}

    problem = _problem(monitor, batch=2)
    settings = SolverSettings(h=0.05)
    fast = integrate(problem, 2.0, settings)
    assert all("monitor 'm' is not finite at t=0.8" in s for s in fast.status)
    _same(fast, _reference(problem, 2.0, settings, monkeypatch))


def test_stop_rule_during_a_deferred_run(monkeypatch):
    problem = _problem(_monitor, batch=2, stop=lambda t, x, xd, aux, u: x[:, 0] < 0.2 + 0 * t)
    settings = SolverSettings(h=0.05)
    fast = integrate(problem, 3.0, settings)
    assert any(s.startswith("unsafe") for s in fast.status)
    _same(fast, _reference(problem, 3.0, settings, monkeypatch))


def test_scalar_code_equals_numpy_scalars(robots):
    subs = [s.name for s in robots.subsystems]
    bars = [b.name for b in robots.barriers]
    names = ([f"{q}[{s}]" for s in subs for q in ("f", "g", "a", "b", "V", "U", "G")]
             + [f"{q}[{b}]" for b in bars for q in ("B", "h", "LgB1", "qp_b")])
    ev = evaluator(robots, names)
    floats = scalar_function(ev.compiled)
    assert floats is not None
    rng = np.random.default_rng(0)
    for _ in range(300):
        F = rng.uniform(-3, 3, len(ev.features)) * 10.0 ** rng.integers(-3, 2)
        with np.errstate(all="ignore"):
            want = np.array([float(np.asarray(v).reshape(-1)[0]) for v in ev.compiled(*F)])
        assert np.array_equal(np.array(floats(*F.tolist()), dtype=float), want)


def test_scalar_code_where_numpy_gives_inf_or_nan():
    x, y = (lambdify_numpy.__globals__["sp"].Symbol(s) for s in "xy")
    fn = lambdify_numpy([x, y], [1 / x, x ** 2 * y, (-x) ** 0.5 + y])
    assert scalar_function(fn) is None  # a non-integer power: complex for floats, NaN for numpy
    fn = lambdify_numpy([x, y], [1 / x + y, x ** 3 - 2 * y ** (-2)])
    one = _OneHistory(fn, 2)
    assert one.floats is not None
    with np.errstate(all="ignore"):
        for F in ([0.0, 1.0], [2.0, 0.0], [1e300, 1e-300], [math.inf, 1.0], [math.nan, 2.0]):
            got = one(np.array(F))
            want = np.array([float(v) for v in fn(*np.array(F))])
            assert np.array_equal(got, want, equal_nan=True), F


def test_a_run_too_large_to_keep_is_monitored_node_by_node(monkeypatch):
    problem = _problem(_monitor, batch=2)
    settings = SolverSettings(h=0.05)
    evals, seen = [0], []

    def rhs(t, x, xd, aux, u):
        evals[0] += 1
        return problem.rhs(t, x, xd, aux, u)

    def monitor(t, x, xd, aux, u):
        seen.append(evals[0])
        return _monitor(t, x, xd, aux, u)

    monkeypatch.setattr(run_module._Run, "DEFER_MAX_VALUES", 0)
    big = integrate(dataclasses.replace(problem, rhs=rhs, monitor=monitor), 2.0, settings)
    assert len(set(seen)) == len(seen)  # called during the run, between right-hand sides
    _same(big, _reference(problem, 2.0, settings, monkeypatch))
    seen.clear()
    monkeypatch.setattr(run_module._Run, "DEFER_MAX_VALUES", 1 << 23)
    integrate(dataclasses.replace(problem, rhs=rhs, monitor=monitor), 2.0, settings)
    assert len(set(seen)) == 1  # after the run


@pytest.mark.parametrize("m", [1, 2, 3, 4])
def test_sontag_row_in_floats_equals_sontag_input(m):
    from certify.control.sontag import sontag_input, sontag_row, sontag_row_exact

    assert sontag_row_exact(m)  # on this numpy: the float row is used for the robots (m = 3)
    rng = np.random.default_rng(m)
    a = rng.standard_normal(3000) * 10.0 ** rng.integers(-8, 8, 3000)
    b = rng.standard_normal((3000, m)) * 10.0 ** rng.integers(-8, 8, (3000, m))
    b[::11] = 0.0
    b[::5, -1] = 0.0
    org = rng.random(3000) < 0.05
    with np.errstate(all="ignore"):
        want = sontag_input(a, b, at_origin=org)
    got = np.array([sontag_row(float(a[i]), b[i].tolist(), bool(org[i])) for i in range(3000)])
    assert np.array_equal(got.reshape(want.shape), want)


# ------------------------------------------------------------------ integrands on floats
def _expressions():
    """Random integrands of x, y: + − × ÷, integer powers (numpy's fast paths 2 and −1
    among them), sqrt and abs."""
    sp = lambdify_numpy.__globals__["sp"]
    x, y = sp.symbols("x y")
    leaf = st.sampled_from([x, y, x - sp.Float(0.75), y + sp.Float(1.299), sp.Float(3 / 7)])
    return st.recursive(leaf, lambda e: st.one_of(
        st.tuples(e, e).map(lambda p: p[0] + p[1]),
        st.tuples(e, e).map(lambda p: p[0] * p[1]),
        st.tuples(e, e).map(lambda p: p[0] - p[1]),
        st.tuples(e, e).map(lambda p: p[0] / p[1]),
        st.tuples(e, st.sampled_from([2, 3, -1, -2, 4])).map(lambda p: p[0] ** p[1]),
        e.map(sp.sqrt), e.map(sp.Abs)), max_leaves=8), (x, y)


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_elementwise_code_equals_numpy_arrays(data):
    exprs, (x, y) = _expressions()
    body = data.draw(st.lists(exprs, min_size=1, max_size=3))
    fn = lambdify_numpy([x, y], body)
    twin = elementwise_function(fn)
    # sympy folds sqrt(e)**3 into e**1.5, which has no float version (None: numpy runs it)
    assume(twin is not None)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**16)))
    xs = rng.standard_normal(200) * 10.0 ** rng.integers(-3, 4, 200)
    ys = rng.standard_normal(200) * 10.0 ** rng.integers(-3, 4, 200)
    with np.errstate(all="ignore"):
        want = [np.broadcast_to(np.asarray(v, dtype=float), xs.shape) for v in fn(xs, ys)]
    for k in range(xs.size):
        try:
            got = twin(float(xs[k]), float(ys[k]))
        except (ArithmeticError, ValueError, TypeError):
            continue  # numpy's inf or NaN: the caller takes the numpy path
        for r, v in enumerate(got):
            assert np.array_equal(float(v), want[r][k], equal_nan=True), (body[r], xs[k], ys[k])


def test_elementwise_code_squares_as_numpy_arrays_do():
    sp = lambdify_numpy.__globals__["sp"]
    x = sp.Symbol("x")
    fn = lambdify_numpy([x], [(x - sp.Float(0.75)) ** 2, x ** (-1)])
    rng = np.random.default_rng(5)
    v = rng.standard_normal(100_000) * 10.0 ** rng.uniform(-5, 5, 100_000)
    want = np.array(fn(v))
    pow_ = np.array([scalar_function(fn)(w) for w in v.tolist()]).T  # pow(), as numpy scalars
    twin = np.array([elementwise_function(fn)(w) for w in v.tolist()]).T
    assert np.array_equal(twin, want)
    assert not np.array_equal(pow_, want)  # pow(v, 2) is not always v*v: the rewrite matters
    assert elementwise_function(lambdify_numpy([x], [sp.sin(x)])) is None  # SIMD sin may differ


def _theta_free_problem(node_q) -> DDEProblem:
    specs = (IntegralSpec(lambda xs, th: xs[:, 1, :] ** 2, -0.7, 0.0, theta_free=True,
                          node_q=node_q[0]),
             IntegralSpec(lambda xs, th: xs[:, 0, :] * xs[:, 1, :], -0.3, -0.1, theta_free=True,
                          node_q=node_q[1]))
    x0 = np.array([[0.5, 1.5]])
    return DDEProblem(
        n=2, history=lambda th: x0[:, :, None] * np.cos(th)[None, None, :], delays=(0.4,),
        integrals=specs, m=2, rhs=lambda t, x, xd, aux, u: -xd[0] - 0.3 * u,
        control=lambda t, x, xd, aux: (x + aux, 0),
        monitor=lambda t, x, xd, aux, u: {("I0", "I1"): aux.copy()},
        integrals_in_control=True, deferred_monitor=True)


def test_integrands_on_floats_are_used_and_change_no_number(monkeypatch):
    settings = SolverSettings(h=0.05)
    exact = (lambda x, th: x[1] * x[1], lambda x, th: x[0] * x[1])
    fast = integrate(_theta_free_problem(exact), 3.0, settings)
    _same(fast, _reference(_theta_free_problem(exact), 3.0, settings, monkeypatch))
    _same(fast, integrate(_theta_free_problem((None, None)), 3.0, settings))  # numpy integrands
    # a float version that is wrong shows up: the floats are what the run used
    wrong = integrate(_theta_free_problem((exact[0], lambda x, th: 2 * x[0] * x[1])), 3.0, settings)
    assert not np.array_equal(wrong.x, fast.x)


# ------------------------------------------------------------------ controllers on floats
@pytest.mark.parametrize("name", ["none", "sontag"])
def test_controller_for_one_history_equals_the_batch_call(robots, name):
    ctrl = make_controller(robots, name)
    rng = np.random.default_rng(1)
    for _ in range(200):
        F = rng.uniform(-2, 2, len(ctrl.features))
        one = ctrl.one(F.tolist())
        assert one is not None
        batch = ctrl(F[:, None])
        assert np.array_equal(one[0], batch.u) and one[1] == int(batch.status[0])
    if ctrl.features:
        F[0] = math.nan  # numpy's NaN: the batch call holds the input and says so
        assert ctrl.one(F.tolist()) is None


def test_robots_sontag_for_one_history_is_bit_for_bit(robots, monkeypatch):
    kw = dict(controller="sontag", t_final=3.0, step=0.05, sample_period=0, stop_on_unsafe=False)
    fast = simulate_module.simulate(robots, **kw).trajectory
    monkeypatch.setattr(SontagModelController, "one", lambda self, F1, u_prev=None: None)
    _same(fast, simulate_module.simulate(robots, **kw).trajectory)


def test_rk4_dense_output_on_floats_equals_the_arrays():
    from certify.numeric.dde._tableaux import rk4_dense

    rng = np.random.default_rng(4)
    for _ in range(200):
        t0, h = float(rng.uniform(0, 50)), float(10.0 ** rng.uniform(-4, -0.5))
        z0 = rng.standard_normal((1, 7)) * 10.0 ** rng.integers(-3, 3)
        ks = [rng.standard_normal((1, 7)) * 10.0 ** rng.integers(-3, 3) for _ in range(4)]
        dense = rk4_dense(t0, h, z0, ks)
        s = t0 + h * rng.random(5)
        assert np.array_equal(np.array(dense.floats(s.tolist())), dense(s)[:, 0, :])
