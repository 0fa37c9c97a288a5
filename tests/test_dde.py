"""Tests of the reference delay integrator (certify.numeric.dde).

Known answers are computed exactly: piecewise polynomials by the method of steps in
rational arithmetic, matrix exponentials, exponential solutions of distributed-delay
equations, and exact zero-order-hold recursions.
"""

from __future__ import annotations

import math
from fractions import Fraction as Fr
from itertools import pairwise

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from certify.errors import UsageError
from certify.numeric.dde import (
    DEFAULT_STEP,
    DDEProblem,
    IntegralSpec,
    SolverSettings,
    integrate,
)

# ----------------------------------------------------------------- exact solutions


def _pval(c: list[Fr], t: Fr) -> Fr:
    return sum((ci * t**i for i, ci in enumerate(c)), Fr(0))


def _pint(c: list[Fr]) -> list[Fr]:
    return [Fr(0)] + [ci / (i + 1) for i, ci in enumerate(c)]


def _pshift(c: list[Fr], d: Fr) -> list[Fr]:
    """Coefficients of p(s - d)."""
    out = [Fr(0)] * len(c)
    for i, ci in enumerate(c):
        for k in range(i + 1):
            out[k] += ci * math.comb(i, k) * (-d) ** (i - k)
    return out


def exact_neg_delay(hist_pieces, x0: Fr, t_end: int):
    """Exact solution of ẋ(t) = −x(t−1), method of steps, in rational arithmetic.

    ``hist_pieces`` are (lo, hi, coeffs) covering [−1, 0) with polynomial pieces of ξ
    in absolute time; ``x0 = x(0)`` (may differ from ξ(0⁻)).  Returns a function of t.
    """
    jumps = sorted({lo for lo, _, _ in hist_pieces if lo > -1})
    bps = sorted({Fr(k) for k in range(t_end + 1)} | {j + k for j in jumps for k in range(1, t_end + 1)})
    bps = [b for b in bps if 0 <= b <= t_end]
    pieces = list(hist_pieces)
    value = x0
    sol = []
    for lo, hi in pairwise(bps):
        src = next(c for a, b, c in pieces if a <= lo - 1 and hi - 1 <= b)
        integ = _pint(_pshift(src, Fr(1)))  # ∫ ξ(s-1) ds
        c = [-v for v in integ]
        c[0] += value + _pval(integ, lo)
        sol.append((lo, hi, c))
        pieces.append((lo, hi, c))
        value = _pval(c, hi)

    def x(t: float) -> float:
        tf = Fr(t).limit_denominator(10**12)
        for lo, hi, c in sol:
            if lo <= tf <= hi:
                return float(_pval(c, tf))
        raise ValueError(t)

    return x


def neg_delay_problem(history, jumps=(), batch_hist=None) -> DDEProblem:
    return DDEProblem(
        n=1,
        rhs=lambda t, x, xd, aux, u: -xd[0],
        history=history,
        delays=(1.0,),
        history_jumps=jumps,
    )


def ones_history(theta):
    return np.ones((1, 1, theta.size))


# A history with a jump at θ = −0.3 (irrational w.r.t. the step) and ξ(0⁻) ≠ x(0).
JUMP_PIECES = [(Fr(-1), Fr(-3, 10), [Fr(1)]), (Fr(-3, 10), Fr(0), [Fr(-1), Fr(2)])]  # −1 + 2s


def jump_history(theta):
    th = np.asarray(theta, dtype=float)
    v = np.where(th < -0.3, 1.0, -1.0 + 2.0 * th)
    v = np.where(th == 0.0, 2.0, v)  # x(0) = 2 while ξ(0⁻) = −1
    return v[None, None, :]


# ----------------------------------------------------------------- known answers


def test_method_of_steps_default_settings_error_at_5():
    """ẋ = −x(t−1), x ≡ 1 on [−1, 0]: error at t = 5 ≤ 1e-8 at the DEFAULT settings."""
    exact = exact_neg_delay([(Fr(-1), Fr(0), [Fr(1)])], Fr(1), 5)
    assert exact(5.0) == pytest.approx(19 / 120, rel=1e-15)  # Σ_k (−1)^k (5−(k−1))^k / k!
    tr = integrate(neg_delay_problem(ones_history), 5.0)
    assert tr.ok and tr.t[-1] == 5.0
    assert abs(tr.x[0, -1, 0] - exact(5.0)) <= 1e-8
    # and not just at the end: the maximum over the grid
    err = max(abs(tr.x[0, i, 0] - exact(t)) for i, t in enumerate(tr.t))
    assert err <= 2e-8
    # default step divides the delay
    h = np.diff(tr.t)
    assert np.allclose(h, 1.0 / math.ceil(1.0 / DEFAULT_STEP))


def test_linear_ode_matches_expm():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 4)) - 2 * np.eye(4)
    x0 = rng.normal(size=4)
    P = DDEProblem(
        n=4,
        rhs=lambda t, x, xd, aux, u: x @ A.T,
        history=lambda th: np.broadcast_to(x0[None, :, None], (1, 4, th.size)).copy(),
    )
    # eigenvalues up to |λ| ≈ 4: the scale-blind default step (0.05) gives only ~2e-6
    # here, so the step is chosen for the time scale, as a user must for fixed-step RK4
    tr = integrate(P, 2.0, SolverSettings(h=0.01))
    exact = np.stack([scipy.linalg.expm(A * t) @ x0 for t in tr.t])
    assert np.max(np.abs(tr.x[0] - exact)) <= 1e-8 * np.max(np.abs(exact))
    ad = integrate(P, 2.0, SolverSettings(method="adaptive", rtol=1e-10, atol=1e-12))
    assert np.max(np.abs(ad.x[0, -1] - exact[-1])) <= 1e-9
    # halving the step: fourth order
    e1 = np.abs(integrate(P, 2.0, SolverSettings(h=0.1)).x[0, -1] - exact[-1]).max()
    e2 = np.abs(integrate(P, 2.0, SolverSettings(h=0.05)).x[0, -1] - exact[-1]).max()
    assert 13 < e1 / e2 < 19


@pytest.mark.parametrize("h", [0.1, 0.05])
def test_fourth_order_convergence_smooth_history(h):
    exact = exact_neg_delay([(Fr(-1), Fr(0), [Fr(1)])], Fr(1), 5)
    P = neg_delay_problem(ones_history)
    e1 = abs(integrate(P, 5.0, SolverSettings(h=h)).x[0, -1, 0] - exact(5.0))
    e2 = abs(integrate(P, 5.0, SolverSettings(h=h / 2)).x[0, -1, 0] - exact(5.0))
    assert 14 < e1 / e2 < 18, (e1, e2)


def _max_err(tr, exact):
    return max(abs(tr.x[0, i, 0] - exact(t)) for i, t in enumerate(tr.t))


def test_jump_in_history_keeps_fourth_order():
    """ξ jumps at θ = −0.3 and at 0: declared jumps ⇒ breakpoints ⇒ order 4 kept."""
    exact = exact_neg_delay(JUMP_PIECES, Fr(2), 4)
    P = neg_delay_problem(jump_history, jumps=(-0.3, 0.0))
    tr1 = integrate(P, 4.0, SolverSettings(h=0.1))
    tr2 = integrate(P, 4.0, SolverSettings(h=0.05))
    # the propagated discontinuities are nodes
    for b in (0.7, 1.0, 1.7, 2.0, 2.7, 3.0, 3.7):
        assert np.min(np.abs(tr1.t - b)) < 1e-12
    e1, e2 = _max_err(tr1, exact), _max_err(tr2, exact)
    assert e2 < 1e-7
    assert 12 < e1 / e2 < 20, (e1, e2)


def test_undeclared_jump_is_a_planted_defect():
    """Same history without declaring its jumps: the error is far larger (order lost)."""
    exact = exact_neg_delay(JUMP_PIECES, Fr(2), 4)
    good = integrate(neg_delay_problem(jump_history, jumps=(-0.3, 0.0)), 4.0)
    bad = integrate(neg_delay_problem(jump_history), 4.0)
    assert _max_err(bad, exact) > 100 * _max_err(good, exact)


def test_adaptive_error_tracks_tolerance():
    exact = exact_neg_delay(JUMP_PIECES, Fr(2), 4)
    P = neg_delay_problem(jump_history, jumps=(-0.3, 0.0))
    errs = []
    for tol in (1e-6, 1e-9):
        tr = integrate(P, 4.0, SolverSettings(method="adaptive", rtol=tol, atol=tol))
        assert tr.ok
        errs.append(_max_err(tr, exact))
        assert errs[-1] < 50 * tol
    assert errs[1] < errs[0] / 100


# ----------------------------------------------------------------- distributed delays

LAM = -0.5
A_COEF = LAM - (1 - math.exp(-LAM)) / LAM  # makes e^{λt} solve ẋ = a x + ∫_{-1}^0 x(t+θ) dθ


def _dist_problem(theta_free=True) -> DDEProblem:
    spec = IntegralSpec(q=lambda xs, th: xs[:, 0, :], a=-1.0, b=0.0, name="I", theta_free=theta_free)
    return DDEProblem(
        n=1,
        rhs=lambda t, x, xd, aux, u: A_COEF * x + aux[:, :1],
        history=lambda th: np.exp(LAM * th)[None, None, :],
        integrals=(spec,),
    )


@pytest.mark.parametrize("method", ["quadrature", "augmented"])
def test_distributed_delay_exponential_solution(method):
    """ẋ = a x + ∫_{-1}^0 x(t+θ)dθ with ξ(θ) = e^{λθ}: exact solution e^{λt}."""
    P = _dist_problem()
    errs = []
    for h in (0.1, 0.05):
        tr = integrate(P, 5.0, SolverSettings(h=h, integral_method=method))
        errs.append(np.max(np.abs(tr.x[0, :, 0] - np.exp(LAM * tr.t))))
        # the recorded feature is the integral itself: (1 − e^{−λ})/λ · e^{λt}
        I_exact = (1 - math.exp(-LAM)) / LAM * np.exp(LAM * tr.t)
        # measured: quadrature 2.9e-7 / 1.6e-8, augmented 1.6e-6 / 9.3e-8 at h = 0.1 / 0.05
        assert np.max(np.abs(tr.aux[0, :, 0] - I_exact)) < 2e-6 * (h / 0.1) ** 4
    assert errs[1] < 1e-7
    assert 10 < errs[0] / errs[1] < 24, errs


def test_theta_dependent_integrand_by_quadrature():
    """∫_{-1}^0 θ x(t+θ) dθ along x = e^{−t} equals −e^{−t} (closed form)."""
    spec = IntegralSpec(q=lambda xs, th: th[None, :] * xs[:, 0, :], a=-1.0, b=0.0)
    P = DDEProblem(
        n=1,
        rhs=lambda t, x, xd, aux, u: -x,
        history=lambda th: np.exp(-th)[None, None, :],
        integrals=(spec,),
    )
    tr = integrate(P, 3.0)
    assert np.max(np.abs(tr.aux[0, :, 0] + np.exp(-tr.t))) < 1e-8
    with pytest.raises(UsageError, match="theta_free"):
        integrate(P, 3.0, SolverSettings(integral_method="augmented"))


def test_augmented_vs_quadrature_accuracy_is_measured():
    """Which integral method is more accurate (closed form e^{λt}, h = 0.1)?

    Measured: on the state both are O(h⁴) and within 25% of each other (augmented
    7.0e-7, quadrature 8.6e-7); on the integral feature itself quadrature is ≈5× more
    accurate (2.9e-7 vs 1.6e-6); augmented costs ≈4× less time.  The test pins the
    ordering of the feature errors, which is what a monitor of V₂ reads.
    """
    P = _dist_problem()
    ex, ea = {}, {}
    I_fac = (1 - math.exp(-LAM)) / LAM
    for method in ("quadrature", "augmented"):
        tr = integrate(P, 5.0, SolverSettings(h=0.1, integral_method=method))
        ex[method] = float(np.max(np.abs(tr.x[0, :, 0] - np.exp(LAM * tr.t))))
        ea[method] = float(np.max(np.abs(tr.aux[0, :, 0] - I_fac * np.exp(LAM * tr.t))))
    assert all(v < 1e-6 for v in ex.values())
    assert 0.5 < ex["quadrature"] / ex["augmented"] < 2
    assert ea["quadrature"] < ea["augmented"] / 2


# ----------------------------------------------------------------- batch, control


def _nonlinear_problem(x0s: np.ndarray, **kw) -> DDEProblem:
    """Scalar-pair system with two delays and a continuous feedback."""

    def rhs(t, x, xd, aux, u):
        return np.stack(
            [x[:, 1], -np.sin(xd[0][:, 0]) - 0.3 * xd[1][:, 1] + u[:, 0]], axis=1
        )

    def control(t, x, xd, aux):
        return -0.5 * x[:, :1] - 0.1 * xd[0][:, 1:2], np.zeros(x.shape[0], dtype=int)

    def history(th):
        return x0s[:, :, None] * np.cos(th)[None, None, :]

    return DDEProblem(n=2, rhs=rhs, history=history, delays=(0.7, 0.3), m=1, control=control, **kw)


def test_batch_equals_stacked_single_runs_exactly():
    rng = np.random.default_rng(11)
    x0s = rng.normal(size=(5, 2))
    batch = integrate(_nonlinear_problem(x0s), 6.0)
    for b in range(5):
        single = integrate(_nonlinear_problem(x0s[b : b + 1]), 6.0)
        assert np.array_equal(single.t, batch.t)
        assert np.array_equal(single.x[0], batch.x[b])
        assert np.array_equal(single.u[0], batch.u[b])


def test_zero_order_hold_matches_exact_recursion():
    """ẋ = a x + u, u = −k x(t_k) held on [t_k, t_k + T): exact discrete recursion."""
    a, k, T = 0.3, 2.0, 0.25

    def control(t, x, xd, aux):
        return -k * x, np.zeros(x.shape[0], dtype=int)

    P = DDEProblem(
        n=1,
        rhs=lambda t, x, xd, aux, u: a * x + u,
        history=lambda th: np.ones((1, 1, th.size)),
        m=1,
        control=control,
    )
    tr = integrate(P, 3.0, SolverSettings(sample_period=T, h=0.05))
    ea = math.exp(a * T)
    xk = 1.0
    for i in range(12):
        ti = i * T
        j = int(np.argmin(np.abs(tr.t - ti)))
        assert abs(tr.t[j] - ti) < 1e-12
        assert tr.x[0, j, 0] == pytest.approx(xk, rel=1e-7)
        xk = ea * xk + (ea - 1) / a * (-k * xk)
    # the input is constant between samples and equals −k x(t_k)
    u = tr.u[0, :-1, 0]
    samples = np.floor(tr.t[:-1] / T + 1e-9).astype(int)
    for s in range(12):
        seg = u[samples == s]
        assert np.all(seg == seg[0])
    # continuous feedback differs (sanity: the hold is really applied)
    cont = integrate(P, 3.0, SolverSettings(h=0.05))
    assert abs(cont.x[0, -1, 0] - tr.x[0, -1, 0]) > 1e-3


def test_sample_period_not_dividing_step_makes_samples_nodes():
    def control(t, x, xd, aux):
        return -x, np.zeros(x.shape[0], dtype=int)

    P = DDEProblem(
        n=1,
        rhs=lambda t, x, xd, aux, u: -xd[0] + u,
        history=ones_history,
        delays=(1.0,),
        m=1,
        control=control,
    )
    tr = integrate(P, 2.0, SolverSettings(sample_period=0.13))
    for i in range(16):
        assert np.min(np.abs(tr.t - 0.13 * i)) < 1e-12


# ----------------------------------------------------------------- failures are loud


def test_blow_up_detected_with_its_time():
    """ẋ = x², x(0) = 1 blows up at t = 1."""
    P = DDEProblem(n=1, rhs=lambda t, x, xd, aux, u: x * x, history=ones_history)
    tr = integrate(P, 2.0, SolverSettings(h=0.01, max_norm=1e4))
    assert not tr.ok
    assert tr.status[0].startswith(("blow-up at t=", "non-finite state at t="))
    assert 0.99 <= tr.stop_time[0] <= 1.01
    after = tr.t > tr.stop_time[0]
    assert np.all(np.isnan(tr.x[0, after]))
    assert np.all(np.isfinite(tr.x[0, tr.t < tr.stop_time[0]]))


def test_nan_never_silently_continues():
    def rhs(t, x, xd, aux, u):
        return np.where(t > 0.32, np.nan, -x)

    P = DDEProblem(n=1, rhs=rhs, history=ones_history)
    tr = integrate(P, 1.0, SolverSettings(h=0.1))
    assert tr.status[0] == "non-finite state at t=0.4"
    assert tr.stop_time[0] == pytest.approx(0.4)
    assert np.all(np.isnan(tr.x[0, tr.t >= 0.4 - 1e-12]))
    assert np.all(np.isnan(tr.at([0.35])))  # inside the last step: no solution


def test_nan_monitor_stops_member():
    P = DDEProblem(
        n=1,
        rhs=lambda t, x, xd, aux, u: -x,
        history=ones_history,
        monitor=lambda t, x, xd, aux, u: {"V": np.log(x[:, 0] - 0.5)},
    )
    tr = integrate(P, 2.0)
    assert "monitor 'V' is not finite" in tr.status[0]
    assert tr.stop_time[0] == pytest.approx(math.log(2), abs=0.06)


def test_unsafe_detected_with_its_time_per_member():
    def stop(t, x, xd, aux, u):
        return x[:, 0] < 0.26  # h = x − 0.26 < 0

    def hist(th):
        return np.array([1.0, 2.0])[:, None, None] * np.ones((2, 1, th.size))

    P = DDEProblem(
        n=1,
        rhs=lambda t, x, xd, aux, u: -np.ones_like(x),
        history=hist,
        stop=stop,
        monitor=lambda t, x, xd, aux, u: {"h": x[:, 0] - 0.26},
    )
    tr = integrate(P, 3.0)
    assert tr.status[0] == "unsafe at t=0.75 (safe at t=0.7)"
    assert tr.stop_time[0] == pytest.approx(0.75, abs=1e-12)
    assert tr.status[1].startswith("unsafe at t=1.75")
    j = int(np.argmin(np.abs(tr.t - 0.75)))
    assert tr.monitors["h"][0, j] < 0 and np.isnan(tr.monitors["h"][0, j + 1])
    assert np.isfinite(tr.monitors["h"][1, j + 1])


def test_controller_status_recorded():
    def control(t, x, xd, aux):
        return -x, np.where(x[:, 0] < 0.5, 3, 0)

    P = DDEProblem(
        n=1, rhs=lambda t, x, xd, aux, u: u, history=ones_history, m=1, control=control
    )
    tr = integrate(P, 2.0)
    cs = tr.control_status[0]
    assert np.all(cs[tr.x[0, :, 0] < 0.5] == 3) and np.all(cs[tr.x[0, :, 0] >= 0.5] == 0)
    assert tr.x[0, -1, 0] == pytest.approx(math.exp(-2), rel=1e-6)


# ----------------------------------------------------------------- properties, API


@settings(max_examples=25, deadline=None)
@given(
    a=st.floats(-2, 1),
    b=st.floats(-2, 2),
    tau=st.floats(0.2, 1.5),
    c=st.floats(-5, 5).filter(lambda v: abs(v) > 1e-3),
)
def test_linear_dde_is_linear_in_history(a, b, tau, c):
    """x' = a x + b x(t−τ) is linear: scaling ξ by c scales the computed solution."""

    def prob(scale):
        return DDEProblem(
            n=1,
            rhs=lambda t, x, xd, aux, u: a * x + b * xd[0],
            history=lambda th: scale * (1.0 + np.sin(3 * th))[None, None, :],
            delays=(tau,),
        )

    x1 = integrate(prob(1.0), 3.0).x
    xc = integrate(prob(c), 3.0).x
    assert np.allclose(xc, c * x1, rtol=1e-12, atol=1e-12 * np.max(np.abs(xc)))


def test_dense_output_and_history():
    tr = integrate(neg_delay_problem(ones_history), 3.0)
    assert np.all(tr.at([-0.5, -1.0]) == 1.0)
    assert np.allclose(tr.at(tr.t[5:8])[0, 0], tr.x[0, 5:8, 0], rtol=0, atol=1e-15)
    exact = exact_neg_delay([(Fr(-1), Fr(0), [Fr(1)])], Fr(1), 3)
    assert abs(tr.at([2.013])[0, 0, 0] - exact(2.013)) < 1e-8
    with pytest.raises(UsageError):
        tr.at([3.5])


def test_validation_errors_say_what_to_do():
    with pytest.raises(UsageError, match="smallest delay"):
        integrate(neg_delay_problem(ones_history), 1.0, SolverSettings(h=2.0))
    with pytest.raises(UsageError, match="a < b <= 0"):
        IntegralSpec(q=lambda xs, th: xs[:, 0], a=0.0, b=-1.0)
    with pytest.raises(UsageError, match="delay"):
        DDEProblem(n=1, rhs=lambda *a: a, history=ones_history, delays=(-1.0,))
    with pytest.raises(UsageError, match="control"):
        DDEProblem(n=1, rhs=lambda *a: a, history=ones_history, m=2)
    bad = DDEProblem(n=2, rhs=lambda t, x, xd, aux, u: x, history=ones_history)
    with pytest.raises(UsageError, match="history"):
        integrate(bad, 1.0)
    with pytest.raises(UsageError, match="t_final"):
        integrate(neg_delay_problem(ones_history), float("nan"))
    with pytest.raises(UsageError, match="method"):
        SolverSettings(method="euler")  # type: ignore[arg-type]


@pytest.mark.parametrize("method", ["quadrature", "augmented"])
def test_batch_with_short_lag_integral_equals_single_runs(method):
    """A window end inside the current step (b = −0.02 > −h) is read by extrapolation."""
    spec = IntegralSpec(q=lambda xs, th: xs[:, 0, :] ** 2, a=-0.6, b=-0.02, theta_free=True)
    x0s = np.array([[0.5], [-1.0], [2.0]])

    def prob(x0):
        return DDEProblem(
            n=1,
            rhs=lambda t, x, xd, aux, u: -x + 0.3 * aux[:, :1] * np.tanh(xd[0]),
            history=lambda th: x0[:, :, None] * (1 + 0.5 * th)[None, None, :],
            delays=(0.3,),
            integrals=(spec,),
        )

    cfg = SolverSettings(integral_method=method)
    batch = integrate(prob(x0s), 3.0, cfg)
    for b in range(3):
        single = integrate(prob(x0s[b : b + 1]), 3.0, cfg)
        # quadrature row sums may differ in the last bit with the batch size (numpy's
        # reduction order), hence allclose rather than array_equal here
        assert np.allclose(single.x[0], batch.x[b], rtol=1e-13, atol=1e-15)
        assert np.allclose(single.aux[0], batch.aux[b], rtol=1e-13, atol=1e-15)
    fine = integrate(prob(x0s), 3.0, SolverSettings(h=0.005, integral_method=method))
    assert np.max(np.abs(fine.at(batch.t) - batch.x.transpose(0, 2, 1))) < 1e-6


def test_integrals_nobody_reads_at_a_stage_are_skipped_and_nan_there():
    """integrals_in_rhs/_in_control=False: the trajectory and the recorded integrals are
    unchanged, the quadrature runs at nodes only, and a stage sees NaN, never a stale value."""
    calls = {"q": 0}

    def q(xs, th):
        calls["q"] += 1
        return xs[:, 0, :] ** 2

    seen = []

    def control(t, x, xd, aux):
        return -x - 0.5 * xd[0], np.zeros(x.shape[0], dtype=int)

    def rhs(t, x, xd, aux, u):
        seen.append(bool(np.isnan(aux).all()))
        return -0.2 * xd[0] + u

    runs = {}
    for lazy in (False, True):
        calls["q"] = 0
        seen.clear()
        P = DDEProblem(n=1, rhs=rhs, history=lambda th: np.cos(th)[None, None, :], delays=(0.5,),
                       integrals=(IntegralSpec(q, -0.5, 0.0),), m=1, control=control,
                       integrals_in_rhs=not lazy, integrals_in_control=not lazy)
        tr = integrate(P, 2.0, SolverSettings(h=0.05, sample_period=0.1))
        runs[lazy] = (tr, calls["q"], list(seen))
    (full, n_full, seen_full), (lazy, n_lazy, seen_lazy) = runs[False], runs[True]
    assert np.array_equal(full.x, lazy.x) and np.array_equal(full.u, lazy.u)
    assert np.array_equal(full.aux, lazy.aux) and np.all(np.isfinite(lazy.aux))
    assert not any(seen_full)
    # 3 stages per step skipped; nodes (and their left derivative at samples) keep them
    assert any(seen_lazy) and n_lazy < n_full / 2
    with pytest.raises(UsageError, match="integrals_in_rhs"):
        DDEProblem(n=1, rhs=rhs, history=lambda th: np.ones((1, 1, th.size)), integrals_in_rhs=1)


def test_integrals_on_one_window_share_its_interpolation():
    """Integrands sharing a window (interpolated once) and one on its own window, all
    against closed forms along x = e^{−t} (ξ(θ) = e^{−θ}, ẋ = −x)."""
    specs = (IntegralSpec(lambda xs, th: xs[:, 0, :] ** 2, -1.0, 0.0),
             IntegralSpec(lambda xs, th: th[None, :] * xs[:, 0, :], -1.0, 0.0),
             IntegralSpec(lambda xs, th: xs[:, 0, :], -0.5, -0.1))
    P = DDEProblem(n=1, rhs=lambda t, x, xd, aux, u: -x,
                   history=lambda th: np.exp(-th)[None, None, :], integrals=specs)
    tr = integrate(P, 2.0)
    e = np.exp(-tr.t)
    exact = np.stack([e**2 * (math.e**2 - 1) / 2, -e, e * (math.exp(0.5) - math.exp(0.1))], axis=1)
    # measured 1.2e-8: the RK4 solution's own error at the default step
    assert np.max(np.abs(tr.aux[0] - exact)) < 3e-8
