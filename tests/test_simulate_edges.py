"""Edge cases of the simulator's one-history fast paths, against the paths they replace.

Constant bases of squares, a user's controller subclass, eq. (6) where 𝔞 or 𝔟 is not a
number (at and off φ = 0), the QP filter with an undefined nominal, and the integral
caches under adaptive steps, holds, jumps and several windows: the same numbers
(``np.array_equal``) and statuses as the general path, and the paper's eq. (6).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from test_simulate_deferred import _problem, _reference, _same

import certify.simulate as simulate_module
from certify.control.controllers import (
    NONFINITE,
    OK,
    ControlOutput,
    SontagModelController,
    make_controller,
)
from certify.control.sontag import sontag_input, sontag_row
from certify.model.loader import load_model, loads_model
from certify.numeric.compile import elementwise_function, lambdify_numpy
from certify.numeric.dde import DDEProblem, IntegralSpec, SolverSettings, integrate
from certify.numeric.dde._quadrature import Quadrature

ROOT = Path(__file__).resolve().parents[1]
sp = lambdify_numpy.__globals__["sp"]


@pytest.fixture(scope="module")
def robots():
    return load_model(ROOT / "models" / "robots.toml")


def _both(monkeypatch, seen: list):
    """``simulate``'s integrate, run on both paths (the fast result is returned)."""

    def both(problem, t_final, settings=None):
        fast = integrate(problem, t_final, settings)
        seen.append((fast, _reference(problem, t_final, settings, monkeypatch)))
        return fast

    monkeypatch.setattr(simulate_module, "integrate", both)


# ------------------------------------------------------------ 1. elementwise_function
# (28 + √129)² is a constant sympy leaves unevaluated.  On arrays numpy evaluates such an
# argument-free subexpression on *scalars* (np.float64 ** 2 calls pow()), not with the
# array fast path v*v; pow(c, 2) and c*c differ in the last bit (c = 39.35781669160055:
# c**2 = 1549.0377347296308, c*c = 1549.0377347296305), so only a base that reads an
# argument may become a product.
CONST = (28 + sp.sqrt(129)) ** 2


def test_elementwise_constant_square_is_what_numpy_arrays_give():
    x = sp.Symbol("x")
    fn = lambdify_numpy([x], [x * CONST, x / (1 + x ** 2 * CONST)])
    twin = elementwise_function(fn)
    assert twin is not None
    v = np.array([1.0, 0.5, 3.0, -7.25])
    want = [np.asarray(r, dtype=float) for r in fn(v)]
    got = [np.array([twin(float(w))[r] for w in v]) for r in range(2)]
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


SCALAR_DELAY = open(ROOT / "models" / "scalar_delay.toml", encoding="utf-8").read()


def _scalar_delay(integrand: str) -> str:
    """scalar_delay with input (k = 1), ρ(V) = V/2 (so 𝔞 reads the integral) and ``integrand``."""
    text = SCALAR_DELAY.replace('V2 = "c*integral(x**2, -tau, 0)"',
                                  f'V2 = "c*integral({integrand}, -tau, 0)"')
    return text.replace("r = 0.0", "r = 0.5").replace("k = 0.0", "k = 1.0")


def test_lean_integrals_of_a_constant_square_match_the_general_path(monkeypatch):
    # the same through the simulator: the one-history integrals on floats (node_q) differ
    # from the general quadrature on numpy arrays in the recorded integral features
    model = loads_model(_scalar_delay("x**2/(1 + (28 + sqrt(129))**2*x**2)"))
    kw = dict(controller="sontag", t_final=3.0, step=0.05, sample_period=0)
    seen: list = []
    _both(monkeypatch, seen)
    with monkeypatch.context() as m:  # without the float integrands: the same bits
        m.setattr(simulate_module, "_node_q", lambda fn, cols: None)
        simulate_module.simulate(model, **kw)
    _same(*seen.pop())
    simulate_module.simulate(model, **kw)
    _same(*seen.pop())


# ------------------------------------------------------------ 3. Controller.one
# A subclass's own __call__ is the controller the simulator must run, not the floats of (6).
class _Halved(SontagModelController):
    """A user's controller: eq. (6) at half gain (its own ``__call__``)."""

    def __call__(self, F, u_prev=None):
        out = super().__call__(F, u_prev)
        return ControlOutput(0.5 * out.u, out.status)


def test_a_subclass_call_is_what_one_gives(robots):
    ctrl = _Halved(robots)
    F = np.random.default_rng(3).uniform(-2, 2, len(ctrl.features))
    one = ctrl.one(F.tolist())
    batch = ctrl(F[:, None])
    assert one is None or (np.array_equal(one[0], batch.u) and one[1] == int(batch.status[0]))


def test_simulate_runs_a_subclass_call(robots):
    model = robots
    kw = dict(t_final=0.5, step=0.05, sample_period=0, stop_on_unsafe=False)
    run = simulate_module.simulate(model, controller=_Halved(model), **kw).trajectory
    plain = simulate_module.simulate(model, controller="sontag", **kw).trajectory
    # the recorded input is the subclass's: half of eq. (6) at the first node
    assert np.array_equal(run.u[0, 0], 0.5 * plain.u[0, 0])


# ------------------------------------------------------------ 4. (6) of non-finite terms
# V1 = sqrt(x² + x⁴) ~ |x| at 0: 𝔟 = ∂V1/∂x = (x + 2x³)/sqrt(x² + x⁴) is 0/0 = NaN at x = 0,
# where V = 0.  Eq. (6) gives u = 0 there ("otherwise": φ = 0) whatever 𝔞, 𝔟 are.
# Off φ = 0 such terms make u NaN (the run holds its input and says so); at φ = 0 the
# "otherwise" branch gives u = 0 and the run is ok.  The QP filter enforces finite barrier
# rows even where its nominal is undefined (the held input is filtered instead).
CUSP = """
format = "certify/1"
[model]
name = "cusp"
delay_bound = 1.0
[[subsystem]]
name = "s1"
states = ["x"]
inputs = ["u"]
f = ["-x"]
g = [["1"]]
region = [[-2.0, 2.0]]
initial = ["0"]
[[lyapunov]]
subsystem = "s1"
V1 = "sqrt(x**2 + x**4)"
[[barrier]]
name = "wall"
subsystem = "s1"
h = "0.5 - x"
B1 = "1/(0.5 - x)"
eta = "s"
"""


def test_eq6_at_the_origin_is_zero_whatever_the_terms():
    with np.errstate(all="ignore"):
        u = sontag_input(np.array([np.nan, 1.0]), np.array([[np.nan], [np.nan]]),
                         at_origin=np.array([True, True]))
    assert np.array_equal(u, np.zeros((2, 1)))
    assert sontag_row(np.nan, [np.nan], True) == [0.0]


def test_sontag_at_the_origin_of_a_cusp_is_zero_and_ok():
    ctrl = make_controller(loads_model(CUSP), "sontag")
    with np.errstate(all="ignore"):
        out = ctrl(np.zeros((1, 1)), np.array([[100.0]]))
    assert out.status.tolist() == [OK] and out.u.tolist() == [[0.0]]


@pytest.mark.parametrize("x", [0.0, 0.2])
def test_qp_filter_still_enforces_the_barrier_when_the_nominal_is_undefined(x):
    # at x = 0: LgB1 = 4, qp_b = 0.5, so the filter must apply u ≤ 1/8 even though (6) is
    # undefined there: the held input 100 (from the previous call) is filtered, not applied.
    # Off the origin (x = 0.2) the same: the barrier rows are finite, only (6) is not.
    ctrl = make_controller(loads_model(CUSP if x == 0 else OFF_CUSP), "qp")
    F = np.full((1, 1), x)
    with np.errstate(all="ignore"):
        out = ctrl(F, np.array([[100.0]]))
        vals = ctrl._ev(F)
    lhs = float(vals["LgB1[wall]"][0, 0] * out.u[0, 0])
    assert lhs <= float(vals["qp_b[wall]"][0]) + 1e-9, (out, vals)


@pytest.mark.parametrize("controller", ["sontag", "qp"])
def test_a_run_resting_at_the_equilibrium_of_a_cusp_is_ok(controller):
    # ξ = 0 = x*: (6) is u = 0 at every step; recorded now as "non-finite" at every step
    run = simulate_module.simulate(loads_model(CUSP), controller=controller, t_final=1.0,
                                   step=0.05, sample_period=0)
    assert run.summary()["controller_status"] == {"ok": 21}


# the same cusp away from the origin: 𝔟 is NaN at x = 0.2, where V = 0.04 > 0
OFF_CUSP = CUSP.replace('V1 = "sqrt(x**2 + x**4)"', 'V1 = "x**2 + sqrt((x - 0.2)**2 + (x - 0.2)**4)"')


def test_off_the_origin_undefined_terms_hold_the_input_on_both_paths():
    # the intended change: one() hands over, the batch call holds the input and says so
    ctrl = make_controller(loads_model(OFF_CUSP), "sontag")
    assert ctrl.one([0.2], np.array([[0.25]])) is None
    with np.errstate(all="ignore"):
        out = ctrl(np.full((1, 1), 0.2), np.array([[0.25]]))
    assert out.status.tolist() == [NONFINITE] and out.u.tolist() == [[0.25]]
    ok = ctrl.one([0.3], np.array([[0.25]]))
    assert ok is not None and ok[1] == OK and np.array_equal(ok[0], ctrl(np.full((1, 1), 0.3)).u)


# ------------------------------------------------------------ 2. LeanWindows (pins)
WINDOWS = """
format = "certify/1"
[model]
name = "windows"
delay_bound = 1.0
[parameters]
r = 0.5
[[subsystem]]
name = "s1"
states = ["x", "y"]
inputs = ["u"]
f = ["-x + 0.5*delay(y, 0.6)", "-y + 0.3*x"]
g = [["1"], ["0.2"]]
region = [[-2.0, 2.0], [-2.0, 2.0]]
initial = ["1 + 0.2*theta", "-0.5"]
[[lyapunov]]
subsystem = "s1"
V1 = "x**2 + y**2"
V2 = "{V2}"
rho = "r*s"
""".replace("{V2}", " + ".join((
    "integral(x**2 + y**2, -1, 0)", "0.5*integral((x - y)**2, -0.6, -0.2)",
    "0.3*integral(x*y/(1 + x**2), -0.35, -0.05)", "0.1*integral(abs(x)*sqrt(1 + y**2), -0.35, -0.05)")))


@pytest.mark.parametrize("kw", [
    dict(step=0.05, sample_period=0, method="rk4"),
    dict(step=0.03, sample_period=0.09, method="rk4"),
    dict(step=0.05, sample_period=0, method="adaptive"),
    dict(step=0.005, sample_period=0, method="adaptive"),
    dict(step=0.02, sample_period=0.1, method="adaptive"),
], ids=["rk4", "rk4 zero-order hold", "adaptive", "adaptive, Solution.alloc grows", "adaptive, hold"])
def test_lean_windows_on_several_windows_match_the_general_path(kw, monkeypatch):
    # windows [t−1, t], [t−0.6, t−0.2] and [t−0.35, t−0.05] (b < 0: partial last pieces),
    # one batch of two integrands, the controller reading all of them at every stage
    model = loads_model(WINDOWS)
    lean = Quadrature.lean_integrals
    used: list = []

    def counted(self, t, z):
        out = lean(self, t, z)
        used.append(out is not None)
        return out

    monkeypatch.setattr(Quadrature, "lean_integrals", counted)
    seen: list = []
    _both(monkeypatch, seen)
    run = simulate_module.simulate(model, controller="sontag", t_final=6.0, **kw)
    assert sum(used) > len(used) // 2
    fast, ref = seen[0]
    _same(fast, ref)
    if kw["step"] == 0.005:
        assert run.trajectory.n_steps > 1024  # past the adaptive run's first capacity
    if kw == dict(step=0.05, sample_period=0, method="adaptive"):
        assert run.trajectory.n_rejected > 0  # rejected steps' stages asked for windows too


def _jump_problem(node_q, *, jump: bool, batch: int = 1) -> DDEProblem:
    """test_simulate_deferred's problem (history jump at −0.25) with θ-free integrals over
    [−0.7, 0] and [−0.3, −0.1], their float versions ``node_q``, read by u = x + I."""
    specs = (IntegralSpec(lambda xs, th: xs[:, 1, :] ** 2, -0.7, 0.0, theta_free=True,
                          node_q=node_q[0]),
             IntegralSpec(lambda xs, th: xs[:, 0, :] / xs[:, 1, :], -0.3, -0.1, theta_free=True,
                          node_q=node_q[1]))
    return dataclasses.replace(
        _problem(lambda t, x, xd, aux, u: {("I0", "I1"): aux.copy()}, batch=batch, jump=jump),
        integrals=specs, integrals_in_control=True, control=lambda t, x, xd, aux: (x + aux, 0))


def _raising_ratio(x, th):
    """x0/x1 on floats, raising (as a float version may, where numpy gives inf) now and then."""
    if 0.4 < x[0] < 0.41:
        raise ZeroDivisionError
    return x[0] / x[1]


@pytest.mark.parametrize("jump", [False, True])
@pytest.mark.parametrize("method", ["rk4", "adaptive"])
def test_lean_floats_with_jumps_and_fallbacks_match_the_general_path(jump, method, monkeypatch):
    settings = SolverSettings(h=0.05, method=method)
    exact = (lambda x, th: x[1] * x[1], _raising_ratio)
    fast = integrate(_jump_problem(exact, jump=jump), 3.0, settings)
    _same(fast, _reference(_jump_problem(exact, jump=jump), 3.0, settings, monkeypatch))


def test_batch_of_two_is_not_lean_and_matches(monkeypatch):
    settings = SolverSettings(h=0.05)
    wrong = (lambda x, th: 2.0 * x[1] * x[1], lambda x, th: 0.0)  # would show if used
    fast = integrate(_jump_problem(wrong, jump=True, batch=2), 2.0, settings)
    _same(fast, _reference(_jump_problem((None, None), jump=True, batch=2), 2.0, settings,
                           monkeypatch))


# ------------------------------------------------------------ 3. Controller.one (pins)
MIXED = """
format = "certify/1"
[model]
name = "mixed"
delay_bound = 0.5
[[subsystem]]
name = "s1"
states = ["x1", "x2"]
inputs = ["u1", "u2"]
f = ["-x1 + delay(x2, 0.5)", "x1*x2 - x2"]
g = [["1", "0"], ["0.5", "x1"]]
input_bounds = [[-0.04, 0.03], [-0.1, 0.1]]
region = [[-2.0, 2.0], [-2.0, 2.0]]
initial = ["0.9", "-0.7"]
[[subsystem]]
name = "s2"
states = ["y"]
inputs = ["v"]
f = ["-y + x1"]
g = [["1"]]
input_bounds = [[-0.1, 0.1]]
region = [[-2.0, 2.0]]
initial = ["0.3"]
[[subsystem]]
name = "s3"
states = ["z"]
f = ["-z + 0.1*y"]
region = [[-2.0, 2.0]]
initial = ["0.2"]
[[lyapunov]]
subsystem = "s1"
V1 = "x1**2 + x2**2/(1 + x1**2)"
V2 = "integral(x2**2, -0.5, 0)"
rho = "0.1*s"
[[lyapunov]]
subsystem = "s3"
V1 = "z**2"
"""


def test_sontag_one_equals_the_batch_call_with_bounds_and_undriven_subsystems():
    ctrl = make_controller(loads_model(MIXED), "sontag")
    assert ctrl.bounded and ctrl.m == 3
    rng = np.random.default_rng(7)
    prev = np.array([[0.01, -0.02, 0.03]])
    special = [0.0, -0.0, 1e-300, 1e300, np.inf, -np.inf, np.nan]
    n_one = n_sat = 0
    for k in range(600):
        F = rng.uniform(-2, 2, len(ctrl.features)) * 10.0 ** rng.integers(-4, 3)
        if k % 5 == 0:
            F[rng.integers(len(F))] = special[k // 5 % len(special)]
        one = ctrl.one(F.tolist(), prev)
        with np.errstate(all="ignore"):
            batch = ctrl(F[:, None], prev)
        if one is None:
            continue
        n_one += 1
        n_sat += one[1] != OK
        assert np.array_equal(one[0], batch.u) and one[1] == int(batch.status[0]), F
    assert n_one > 400 and n_sat > 50


def test_sontag_run_with_bounds_is_bit_for_bit_without_one(monkeypatch):
    model = loads_model(MIXED)
    kw = dict(controller="sontag", t_final=3.0, step=0.05, sample_period=0)
    fast = simulate_module.simulate(model, **kw).trajectory
    monkeypatch.setattr(SontagModelController, "one", lambda self, F1, u_prev=None: None)
    slow = simulate_module.simulate(model, **kw).trajectory
    _same(fast, slow)
    assert (fast.control_status == 4).any()  # saturated somewhere


@pytest.mark.parametrize("name", ["none", "qp", "sliding"])
def test_other_controllers_hand_one_history_to_their_call(name, robots):
    ctrl = make_controller(robots, name)
    F = np.random.default_rng(0).uniform(-2, 2, len(ctrl.features))
    one = ctrl.one(F.tolist())
    if name == "none":
        assert one is not None and np.array_equal(one[0], ctrl(F[:, None]).u) and one[1] == OK
    else:
        assert one is None
