"""The step-halving check of a closed-loop run: the same run at half the step, node by node.

A fixed-step run of eq. (1) says nothing about its own error.  :func:`step_check` runs it
again at ``h/2`` and compares the two.  For a smooth closed loop the difference is about
15/16 of the coarse run's error (RK4 is of fourth order: ``e_h − e_{h/2} ≈ (1 − 2⁻⁴) e_h``).
Where the loop is not smooth — a zero-order hold, the universal formula (6) near a target
where ``𝔟_i → 0`` while ``𝔞_i > 0``, the sliding law (15) — no order holds, and the
difference shows how much of what the run says depends on the step: whether it stays safe,
reaches its targets, how it ends, and how close to the targets it gets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from certify.control import Controller
from certify.errors import UsageError
from certify.simulate import SimulationResult, simulate

__all__ = ["StepCheck", "step_check"]

#: a final distance counts as set by the step when it changes by more than this fraction at h/2
DISTANCE_CHANGE = 0.25


def _kind(status: str) -> str:
    """How a history ended, without its time: ``"ok"``, ``"unsafe"``, ``"blow-up"``, …"""
    return status.split(";")[0].split(" at t=")[0].strip()


@dataclass(frozen=True)
class StepCheck:
    """A run at step ``h`` and the same run at ``h/2`` (:func:`step_check`).

    ``coarse`` is the run at ``h`` (its ``step_check`` field holds :meth:`summary`), ``fine`` the
    run at ``h/2``.  ``state_change`` is the largest ``|x_h − x_{h/2}|`` over the coarse run's nodes, its
    histories and states (NaN when no node of the two runs could be compared), at time
    ``at_time`` in subsystem ``where``; ``per_subsystem`` and ``barrier_change`` (``|Δh_k|``)
    the same per subsystem and per barrier.  Nodes are compared up to ``compared_until``,
    where the earlier of the two runs stopped.
    """

    coarse: SimulationResult = field(repr=False)
    fine: SimulationResult = field(repr=False)
    step: float
    half_step: float
    state_change: float
    at_time: float
    where: str
    per_subsystem: dict[str, float]
    barrier_change: dict[str, float]
    compared_until: float

    @property
    def ended_alike(self) -> bool:
        """Every history ended the same way (ok, unsafe, blow-up, …) at both steps."""
        return ([_kind(s) for s in self.coarse.trajectory.status]
                == [_kind(s) for s in self.fine.trajectory.status])

    @property
    def same_verdict(self) -> bool:
        """Safe, reached and how each history ended are the same at both steps, and both
        compared states are finite: the step resolves what the run says."""
        return (self.coarse.safe == self.fine.safe and self.coarse.reached == self.fine.reached
                and self.ended_alike and math.isfinite(self.state_change))

    def distances_set_by_step(self) -> dict[str, tuple[float, float]]:
        """Subsystem -> (final distance at h, at h/2) where it changes by more than
        :data:`DISTANCE_CHANGE` of itself: the step does not resolve it."""
        out = {}
        dc, df = self.coarse.final_distance(), self.fine.final_distance()
        for name, a in dc.items():
            b = df.get(name, math.nan)
            if not (math.isfinite(a) and math.isfinite(b)):
                continue
            big = max(a, b)
            if big > 1e-12 and abs(a - b) > DISTANCE_CHANGE * big:
                out[name] = (a, b)
        return out

    def findings(self) -> list[str]:
        """The check in sentences, the most important first."""
        h, h2 = f"{self.step:.3g}", f"{self.half_step:.3g}"
        out = []
        if not self.same_verdict:
            diffs = []
            for what, a, b in (("safe", self.coarse.safe, self.fine.safe),
                               ("reached", self.coarse.reached, self.fine.reached)):
                if a != b:
                    diffs.append(f"{what} {a} at h = {h}, {b} at h = {h2}")
            if not self.ended_alike:
                diffs.append(f"ended {', '.join(self.coarse.trajectory.status)} at h = {h}, "
                             f"{', '.join(self.fine.trajectory.status)} at h = {h2}")
            if not math.isfinite(self.state_change):
                diffs.append("no finite state to compare")
            out.append("the step does not resolve this run: " + "; ".join(diffs)
                       + " — run it with a smaller step")
        else:
            out.append(f"safe, reached and how the run ended are the same at h = {h} and h = {h2}")
        if math.isfinite(self.state_change):
            upto = ""
            if self.compared_until < float(self.coarse.t[-1]) - 1e-9 * max(1.0, abs(self.compared_until)):
                upto = f", compared up to t = {self.compared_until:.4g}, where the earlier run stopped"
            out.append(f"the state differs by at most {self.state_change:.2g} between the two runs "
                       f"({self.where}, t = {self.at_time:.4g}{upto}); for a smooth closed loop that "
                       "is about the coarse run's error (RK4, fourth order)")
        for name, (a, b) in self.distances_set_by_step().items():
            halves = " (it halves with the step: first order)" if 1.7 <= a / max(b, 1e-300) <= 2.3 else ""
            out.append(f"{name}'s final distance is {a:.2g} at h = {h} and {b:.2g} at h = {h2}{halves}: "
                       f"the step does not resolve it below about {max(a, b):.1g}")
        if self.barrier_change:
            k, d = max(self.barrier_change.items(), key=lambda kv: kv[1] if math.isfinite(kv[1]) else -1.0)
            ma, mb = self.coarse.min_h, self.fine.min_h
            if ma is not None and mb is not None:
                out.append(f"min h is {ma:.4g} at h = {h} and {mb:.4g} at h = {h2}; "
                           f"the largest change of a barrier value is {d:.2g} ({k})")
        return out

    def summary(self) -> dict[str, Any]:
        """JSON-ready: both steps, the changes, both runs' headline figures and the findings."""
        def pair(a, b):
            return [a, b]

        dc, df = self.coarse.final_distance(), self.fine.final_distance()
        return {
            "step": self.step,
            "half_step": self.half_step,
            "same_verdict": self.same_verdict,
            "state_change": self.state_change,
            "at_time": self.at_time,
            "where": self.where,
            "per_subsystem": dict(self.per_subsystem),
            "barrier_change": dict(self.barrier_change),
            "compared_until": self.compared_until,
            "safe": pair(self.coarse.safe, self.fine.safe),
            "reached": pair(self.coarse.reached, self.fine.reached),
            "min_h": pair(self.coarse.min_h, self.fine.min_h),
            "status": pair(list(self.coarse.trajectory.status), list(self.fine.trajectory.status)),
            "final_distance": {k: pair(dc[k], df.get(k, math.nan)) for k in dc},
            "findings": self.findings(),
        }


def _fine_at(fine: SimulationResult, t: np.ndarray, until: float) -> np.ndarray:
    """The fine run's state (B, N, n) at the coarse run's nodes ``t``: its own node where it
    has one (bit for bit), its dense (Hermite) solution elsewhere; NaN after ``until``."""
    tf = fine.t
    tol = 1e-9 * max(1.0, float(abs(tf[-1])))
    j = np.clip(np.searchsorted(tf, t), 0, tf.size - 1)
    j_lo = np.clip(j - 1, 0, tf.size - 1)
    pick = np.where(np.abs(tf[j_lo] - t) < np.abs(tf[j] - t), j_lo, j)
    exact = np.abs(tf[pick] - t) <= tol
    x = fine.trajectory.x
    out = np.full((x.shape[0], t.size, x.shape[2]), np.nan)
    out[:, exact, :] = x[:, pick[exact], :]
    rest = ~exact & (t <= until)
    if np.any(rest):
        out[:, rest, :] = fine.trajectory.at(t[rest]).transpose(0, 2, 1)
    return out


def step_check(
    model,
    controller: str | Controller = "none",
    *,
    t_final: float | None = None,
    step: float | None = None,
    sample_period: float | None = None,
    method: Literal["rk4", "adaptive"] = "rk4",
    perturb: np.ndarray | None = None,
    history=None,
    stop_on_unsafe: bool = True,
    stack_min: int | None = None,
) -> StepCheck:
    """Run :func:`certify.simulate` at its step ``h`` and again at ``h/2``; compare them.

    The arguments are :func:`certify.simulate`'s; the zero-order-hold period, the horizon and
    the histories stay the same (they belong to the closed loop, the step to the numerics).
    Only the fixed-step method is checked this way: the adaptive one controls its own error.

    Examples
    --------
    >>> import certify
    >>> sc = certify.step_check(certify.load_model("models/scalar_delay.toml"), "sontag")
    >>> sc.same_verdict
    True
    """
    if method != "rk4":
        raise UsageError(f"method={method!r}: the step check compares fixed-step runs (method='rk4'); "
                         "the adaptive method controls its own error")
    kw = dict(t_final=t_final, sample_period=sample_period, method=method, perturb=perturb,
              history=history, stop_on_unsafe=stop_on_unsafe, stack_min=stack_min)
    coarse = simulate(model, controller, step=step, **kw)
    h = coarse.trajectory.h
    fine = simulate(model, controller, step=h / 2, **kw)
    ends = [r.trajectory.stop_time for r in (coarse, fine)]
    stops = np.concatenate(ends)
    until = float(np.nanmin(stops)) if np.any(np.isfinite(stops)) else float(coarse.t[-1])
    until = min(until, float(coarse.t[-1]), float(fine.t[-1]))
    t = coarse.t
    keep = t <= until + 1e-9 * max(1.0, abs(until))
    xc = coarse.trajectory.x[:, keep, :]
    xf = _fine_at(fine, t[keep], until)
    d = np.abs(xc - xf)  # (B, N, n); NaN where either is not finite
    both = np.isfinite(xc) & np.isfinite(xf)
    # a node finite in one run and not in the other is the largest change there is
    d = np.where(both, d, np.where(np.isfinite(xc) | np.isfinite(xf), np.inf, np.nan))
    state_of = {s: k for k, s in enumerate(model.states)}
    per_sub, state_change, at_time, where = {}, math.nan, math.nan, ""
    for sub in model.subsystems:
        cols = [state_of[s] for s in sub.states]
        ds = d[:, :, cols]
        if ds.size == 0 or not np.any(~np.isnan(ds)):
            per_sub[sub.name] = math.nan
            continue
        val = float(np.nanmax(ds))
        per_sub[sub.name] = val
        if not val <= state_change:  # the first, or larger (NaN start)
            state_change, where = val, sub.name
            flat = np.nanargmax(np.nanmax(ds, axis=2), axis=None)
            at_time = float(t[keep][np.unravel_index(flat, ds.shape[:2])[1]])
    bar = {}
    for name, vc in coarse.monitors.items():
        if not name.startswith("h["):
            continue
        vf = fine.monitors[name]
        tf = fine.t
        j = np.clip(np.searchsorted(tf, t[keep]), 0, tf.size - 1)
        same = np.abs(tf[j] - t[keep]) <= 1e-9 * max(1.0, float(abs(tf[-1])))
        a, b = vc[:, keep][:, same], vf[:, j[same]]
        ok = np.isfinite(a) & np.isfinite(b)
        bar[name[2:-1]] = float(np.max(np.abs(a - b)[ok])) if np.any(ok) else math.nan
    sc = StepCheck(coarse, fine, h, h / 2, state_change, at_time, where, per_sub, bar, until)
    # the coarse run is the one reported; it carries what its half-step twin said of it
    return replace(sc, coarse=replace(coarse, step_check=sc.summary()))
