"""The planned delayed values of fixed-step RK4 (certify.numeric.dde._lookup.LookupPlan).

The plan is a speed device only: it must give the pointwise path's values bit for bit,
on uniform and non-uniform grids, several delays, declared history jumps (one-sided
values), sampled control, integral features, batches with stopped members, and when a
block or a classified chunk ends anywhere inside a delay window.
"""

from __future__ import annotations

import numpy as np
import pytest

from certify.errors import UsageError
from certify.numeric.dde import DDEProblem, IntegralSpec, SolverSettings, integrate
from certify.numeric.dde._lookup import LookupPlan
from certify.numeric.dde._run import _Run
from certify.numeric.dde._solution import Solution


def _hist2(th):
    return np.concatenate([np.cos(th)[None, None, :], np.sin(3 * th)[None, None, :]], axis=1) * (
        np.array([1.0, 2.0, -0.5])[:, None, None]
    )


def _jump_hist(th):
    v = np.where(th < -0.3, 1.0, -1.0 + 2.0 * th)
    v = np.where(th == 0.0, 2.0, v)
    return np.broadcast_to(v[None, None, :], (2, 2, th.size)) * np.array([1.0, -0.5])[:, None, None]


def _rhs2(t, x, xd, aux, u):
    return np.stack(
        [-xd[0][:, 0] + 0.3 * np.sin(xd[1][:, 1]), -0.5 * x[:, 1] + xd[0][:, 0] * xd[1][:, 0]], axis=1
    )


def _ctl(t, x, xd, aux):
    return -x - 0.5 * xd[0], np.where(x[:, 0] > 0.5, 0, 2)


def _blowup_hist(th):
    return np.array([1.0, 0.5, 3.0])[:, None, None] * np.ones((3, 2, th.size))


CASES = {
    "two delays, default step": (DDEProblem(n=2, rhs=_rhs2, history=_hist2, delays=(0.7, 0.3)), {}),
    "step not dividing the delays": (
        DDEProblem(n=2, rhs=_rhs2, history=_hist2, delays=(0.7, 0.3)), {"h": 0.045}),
    "step equal to the smallest delay": (
        DDEProblem(n=2, rhs=_rhs2, history=_hist2, delays=(0.7, 0.3)), {"h": 0.3}),
    "history jumps, also at 0": (
        DDEProblem(n=2, rhs=_rhs2, history=_jump_hist, delays=(1.0, 0.35),
                   history_jumps=(-0.3, 0.0)), {"h": 0.1}),
    "continuous control": (
        DDEProblem(n=2, rhs=lambda t, x, xd, aux, u: 0.2 * x + u, history=_hist2,
                   delays=(0.7, 0.3), m=2, control=_ctl), {}),
    "sampled control": (
        DDEProblem(n=2, rhs=lambda t, x, xd, aux, u: 0.2 * x + u, history=_hist2,
                   delays=(0.7, 0.3), m=2, control=_ctl), {"sample_period": 0.13}),
    "integral feature": (
        DDEProblem(n=2, rhs=lambda t, x, xd, aux, u: -0.3 * xd[0] - aux[:, :1], history=_hist2,
                   delays=(0.4,), integrals=(IntegralSpec(q=lambda xs, th: xs[:, 0, :] ** 2,
                                                          a=-1.0, b=0.0, theta_free=True),)),
        {}),
    "stopped members": (
        DDEProblem(n=2, rhs=lambda t, x, xd, aux, u: x * np.abs(xd[0]), history=_blowup_hist,
                   delays=(0.2,)), {"max_norm": 1e3}),
}


def _pointwise(monkeypatch):
    monkeypatch.setattr(_Run, "_make_plan", lambda self, grid: None)


def _equal(a, b):
    for f in ("t", "x", "dxdt", "u", "control_status", "aux", "stop_time"):
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), f
    assert a.status == b.status and a.n_rhs_evals == b.n_rhs_evals


@pytest.mark.parametrize(("block", "chunk"), [(None, None), (1, None), (37, None), (None, 7)])
@pytest.mark.parametrize("name", list(CASES))
def test_planned_values_are_the_pointwise_values(monkeypatch, name, block, chunk):
    problem, kw = CASES[name]
    t_final = 3.0
    if block is not None:  # a tiny block buffer: blocks end inside every delay window
        monkeypatch.setattr(LookupPlan, "BLOCK_ELEMENTS", block)
    if chunk is not None:  # classified a few events at a time, ends not at step ends
        monkeypatch.setattr(LookupPlan, "CHUNK", chunk)
    planned = integrate(problem, t_final, SolverSettings(**kw))
    with monkeypatch.context() as m:
        _pointwise(m)
        pointwise = integrate(problem, t_final, SolverSettings(**kw))
    _equal(planned, pointwise)
    if name == "stopped members":
        assert not planned.ok


def test_lean_stages_check_what_rhs_returns():
    """The lean stage path keeps _deriv's checks: a wrongly shaped ẋ is a UsageError."""
    calls = []

    def rhs(t, x, xd, aux, u):
        calls.append(t)
        return -xd[0] if len(calls) == 1 else -xd[0][:, :1]  # right at node 0, then wrong

    with pytest.raises(UsageError, match="rhs returned shape"):
        integrate(DDEProblem(n=2, rhs=rhs, history=_hist2, delays=(0.5,)), 1.0)
    assert len(calls) == 2  # the first stage already checks


def test_the_plan_serves_every_stage(monkeypatch):
    """One delay, default step: no delayed value is read pointwise, blocks of ~τ/h steps."""
    reads = []
    monkeypatch.setattr(Solution, "point", lambda self, *a: reads.append(a))
    problem, _ = CASES["two delays, default step"]
    tr = integrate(problem, 3.0)
    assert tr.ok and reads == []
