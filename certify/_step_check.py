"""The step-halving check of a closed-loop run: the same run with every step halved, node by node.

A fixed-step run of eq. (1) says nothing about its own error.  :func:`step_check` runs it again
with every step of its grid cut in two — the nodes of the first run are nodes of the second, bit
for bit, so the two are compared node against node — and says whether the step resolves the run:
per history, whether it stays safe, which subsystems reach their targets and how it ends are the
same in both runs, and the state moves by at most :data:`STATE_CHANGE` of its size.  For a smooth
closed loop the change is about 15/16 of the first run's error (RK4 is of fourth order:
``e_h − e_{h/2} ≈ (1 − 2⁻⁴) e_h``).  Where the loop is not smooth — a zero-order hold, the
universal formula (6) where it is discontinuous, the sliding law (15) — no order holds, and the
change only shows how much of the run is the step's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from certify.control import Controller
from certify.errors import UsageError
from certify.simulate import REACH_TOLERANCE, SimulationResult, _closed_loop, simulate

__all__ = ["DISTANCE_CHANGE", "STATE_CHANGE", "StepCheck", "step_check"]

#: a final distance counts as set by the step when it changes by more than this fraction at h/2
DISTANCE_CHANGE = 0.25
#: the step resolves a history only if its state moves by at most this fraction of its size
STATE_CHANGE = 0.1


def _kind(status: str) -> str:
    """How a history ended, without its time: ``"ok"``, ``"unsafe"``, ``"blow-up"``, …"""
    return status.split(";")[0].split(" at t=")[0].strip()


def _safe_per_history(sim: SimulationResult) -> list[bool | None]:
    """Each history's ``safe`` (:attr:`SimulationResult.safe`, history by history)."""
    hs = [v for k, v in sim.monitors.items() if k.startswith("h[")]
    B = sim.trajectory.x.shape[0]
    if not hs:
        return [None] * B
    vals = np.stack(hs, axis=1)  # (B, k, N)
    out: list[bool | None] = []
    for b in range(B):
        v = vals[b][np.isfinite(vals[b])]
        out.append(bool(v.size and v.min() >= 0 and "unsafe" not in sim.trajectory.status[b]))
    return out


def _reached_per_history(sim: SimulationResult) -> list[dict[str, bool]]:
    """Each history's subsystems within :data:`REACH_TOLERANCE` of their targets at the end."""
    ends = {name: d.tolist() for name, d in sim.end_distances().items()}
    return [{name: bool(math.isfinite(d[b]) and d[b] <= REACH_TOLERANCE) for name, d in ends.items()}
            for b in range(sim.trajectory.x.shape[0])]


@dataclass(frozen=True)
class StepCheck:
    """A run at step ``h`` and the same run with every step halved (:func:`step_check`).

    ``coarse`` is the run at ``h`` (its ``step_check`` field holds :meth:`summary`), ``fine`` the
    other.  ``state_change`` is the largest ``|x_h − x_{h/2}|`` over the coarse run's nodes, its
    histories and states (NaN when nothing was compared; ∞ where one run has a finite state and
    the other not), at time ``at_time`` in subsystem ``where`` of history ``at_history``;
    ``per_subsystem`` and ``barrier_change`` (``|Δh_k|``) the same per subsystem and per barrier.
    History ``b`` is compared up to the earlier of its two stops, ``until[b]``;
    ``relative_change[b]`` is its change over the size of its state.  ``disagreements`` lists,
    history by history, what the two runs say differently (safe, a subsystem reached, how it
    ended).
    """

    coarse: SimulationResult = field(repr=False)
    fine: SimulationResult = field(repr=False)
    step: float
    half_step: float
    state_change: float
    at_time: float
    where: str
    at_history: int
    per_subsystem: dict[str, float]
    barrier_change: dict[str, float]
    until: tuple[float, ...]
    relative_change: tuple[float, ...]
    disagreements: tuple[str, ...]

    @property
    def compared_until(self) -> float:
        """The earliest of the histories' ``until``."""
        return float(min(self.until))

    @property
    def same_verdict(self) -> bool:
        """Per history, safe, the subsystems that reach their targets and how it ended are the
        same in both runs, and some finite state was compared."""
        return not self.disagreements and math.isfinite(self.state_change)

    @property
    def resolved(self) -> bool:
        """The step resolves the run: :attr:`same_verdict`, and no history's state moves by
        more than :data:`STATE_CHANGE` of its size."""
        return self.same_verdict and all(r <= STATE_CHANGE for r in self.relative_change)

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
            why = list(self.disagreements) or ["no finite state could be compared"]
            out.append("the step does not resolve this run: " + "; ".join(why)
                       + (" — run it with a smaller step" if self.disagreements else ""))
        else:
            said = (["safe"] if self.coarse.safe is not None else []) + (
                ["which subsystems reach their targets"] if self.coarse.output_index else [])
            what = ", ".join(said) + (" and " if said else "") + "how the run ended"
            per = " (history by history)" if len(self.until) > 1 else ""
            out.append(f"{what} are the same{per} at h = {h} and at h = {h2} (every step halved)")
            worst = max(self.relative_change, default=0.0)
            if not self.resolved:
                out.append(f"the step does not resolve the trajectory: the state moves by {worst:.2g} of "
                           f"its size (more than {STATE_CHANGE:g}) — run it with a smaller step")
        if math.isfinite(self.state_change):
            upto, u = "", self.until[self.at_history]
            if u < float(self.coarse.t[-1]) - 1e-9 * max(1.0, abs(u)):
                upto = f", compared up to t = {u:.4g}, where a run stopped"
            who = f"history {self.at_history}, " if len(self.until) > 1 else ""
            out.append(f"the state differs by at most {self.state_change:.2g} between the two runs "
                       f"({who}{self.where}, t = {self.at_time:.4g}{upto}); if the closed loop is smooth (no "
                       "held input, no switching), that is about the error of the run at h, RK4 being "
                       "of fourth order; otherwise it is only an indication")
        for name, (a, b) in self.distances_set_by_step().items():
            halves = " (it halves with the step: first order)" if 1.7 <= a / max(b, 1e-300) <= 2.3 else ""
            out.append(f"{name}'s final distance is {a:.2g} at h = {h} and {b:.2g} at h = {h2}{halves}: "
                       f"the step does not resolve it below about {max(a, b):.1g}")
        finite = {k: v for k, v in self.barrier_change.items() if math.isfinite(v)}
        ma, mb = self.coarse.min_h, self.fine.min_h
        if finite and ma is not None and mb is not None:
            k, d = max(finite.items(), key=lambda kv: kv[1])
            out.append(f"min h is {ma:.4g} at h = {h} and {mb:.4g} at h = {h2}; "
                       f"the largest change of a barrier value is {d:.2g} ({k})")
        return out

    def summary(self) -> dict[str, Any]:
        """JSON-ready: both steps, the changes, both runs' headline figures and the findings."""
        dc, df = self.coarse.final_distance(), self.fine.final_distance()
        return {
            "step": self.step,
            "half_step": self.half_step,
            "resolved": self.resolved,
            "same_verdict": self.same_verdict,
            "disagreements": list(self.disagreements),
            "state_change": self.state_change,
            "relative_change": list(self.relative_change),
            "at_time": self.at_time,
            "where": self.where,
            "at_history": self.at_history,
            "per_subsystem": dict(self.per_subsystem),
            "barrier_change": dict(self.barrier_change),
            "compared_until": self.compared_until,
            "safe": [self.coarse.safe, self.fine.safe],
            "reached": [self.coarse.reached, self.fine.reached],
            "min_h": [self.coarse.min_h, self.fine.min_h],
            "status": [list(self.coarse.trajectory.status), list(self.fine.trajectory.status)],
            "final_distance": {k: [dc[k], df.get(k, math.nan)] for k in dc},
            "findings": self.findings(),
        }


def _disagreements(coarse: SimulationResult, fine: SimulationResult, h: str, h2: str) -> list[str]:
    """What the two runs say differently, history by history."""
    out = []
    B = coarse.trajectory.x.shape[0]
    tag = (lambda b: f"history {b}: ") if B > 1 else (lambda b: "")
    sc, sf = _safe_per_history(coarse), _safe_per_history(fine)
    rc, rf = _reached_per_history(coarse), _reached_per_history(fine)
    for b in range(B):
        if sc[b] != sf[b]:
            out.append(f"{tag(b)}safe {sc[b]} at h = {h}, {sf[b]} at h = {h2}")
        for name in rc[b]:
            if rc[b][name] != rf[b][name]:
                out.append(f"{tag(b)}{name} reached {rc[b][name]} at h = {h}, {rf[b][name]} at h = {h2}")
        kc, kf = coarse.trajectory.status[b], fine.trajectory.status[b]
        if _kind(kc) != _kind(kf):
            out.append(f"{tag(b)}ended {kc} at h = {h}, {kf} at h = {h2}")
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
    """Run :func:`certify.simulate` at its step ``h``, again with every step halved; compare.

    The arguments are :func:`certify.simulate`'s; the zero-order-hold period, the horizon and
    the histories stay the same (they belong to the closed loop, the step to the numerics).  A
    :class:`~certify.control.Controller` given as an instance serves both runs (a QP filter's log
    then holds both).  Only the fixed-step method is checked this way: the adaptive one controls
    its own error.

    Examples
    --------
    >>> import certify
    >>> sc = certify.step_check(certify.load_model("models/scalar_delay.toml"), "sontag")
    >>> sc.resolved
    True
    """
    if method != "rk4":
        raise UsageError(f"method={method!r}: the step check compares fixed-step runs (method='rk4'); "
                         "the adaptive method controls its own error")
    kw = dict(t_final=t_final, sample_period=sample_period, method=method, perturb=perturb,
              history=history, stop_on_unsafe=stop_on_unsafe, stack_min=stack_min)
    coarse = simulate(model, controller, step=step, **kw)
    h = coarse.trajectory.h
    fine = _closed_loop(model, controller, step=h, substeps=2, **kw)
    t, tf = coarse.t, fine.t
    # every node of the coarse grid is a node of the fine one, bit for bit (segment_grid)
    j = np.searchsorted(tf, t)
    shared = j < tf.size
    shared[shared] = tf[j[shared]] == t[shared]
    if not np.all(shared[: int(np.sum(t <= tf[-1]))]):
        raise RuntimeError("the half-step grid does not contain the run's nodes")  # a bug, not input
    xc = coarse.trajectory.x
    B = xc.shape[0]
    stops = np.fmin(coarse.trajectory.stop_time, fine.trajectory.stop_time)
    end = min(float(t[-1]), float(tf[-1]))
    until = tuple(float(s) if math.isfinite(s) else end for s in np.minimum(stops, end))
    d = np.full(xc.shape, np.nan)
    scale = np.zeros(B)
    for b in range(B):
        tol = 1e-9 * max(1.0, abs(until[b]))
        before = shared & (t < until[b] - tol)  # both runs are under way: any mismatch counts
        at = shared & (np.abs(t - until[b]) <= tol)  # a stop node is NaN where the run blew up
        for mask, strict in ((before, True), (at, False)):
            idx = np.nonzero(mask)[0]
            if not idx.size:
                continue
            a, c = xc[b, idx, :], fine.trajectory.x[b, j[idx], :]
            ok = np.isfinite(a) & np.isfinite(c)
            val = np.where(ok, np.abs(a - c), np.inf if strict else np.nan)
            if strict:
                val = np.where(~np.isfinite(a) & ~np.isfinite(c), np.nan, val)
            d[b, idx, :] = val
            if np.any(ok):
                scale[b] = max(scale[b], float(np.max(np.abs(np.where(ok, a, 0.0)))),
                               float(np.max(np.abs(np.where(ok, c, 0.0)))))
    rel = []
    for b in range(B):
        db = d[b][~np.isnan(d[b])]
        worst = float(db.max()) if db.size else math.nan
        rel.append(worst / scale[b] if scale[b] > 0 else (0.0 if worst == 0 else math.inf))
    state_of = {s: k for k, s in enumerate(model.states)}
    per_sub, state_change, at_time, where, at_history = {}, math.nan, math.nan, "", 0
    for sub in model.subsystems:
        ds = d[:, :, [state_of[s] for s in sub.states]]
        known = ~np.isnan(ds)
        if not np.any(known):
            per_sub[sub.name] = math.nan
            continue
        filled = np.where(known, ds, -1.0)
        val = float(filled.max())
        per_sub[sub.name] = val
        if not val <= state_change:  # the first, or larger (NaN start)
            state_change, where = val, sub.name
            b_at, n_at = np.unravel_index(int(np.argmax(filled.max(axis=2))), filled.shape[:2])
            at_time, at_history = float(t[n_at]), int(b_at)
    bar = {}
    for name, vc in coarse.monitors.items():
        if not name.startswith("h["):
            continue
        a, c = vc[:, shared], fine.monitors[name][:, j[shared]]
        ok = np.isfinite(a) & np.isfinite(c)
        bar[name[2:-1]] = float(np.max(np.abs(a - c)[ok])) if np.any(ok) else math.nan
    hs, h2s = f"{h:.3g}", f"{h / 2:.3g}"
    sc = StepCheck(coarse, fine, h, h / 2, state_change, at_time, where, at_history, per_sub, bar, until,
                   tuple(rel), tuple(_disagreements(coarse, fine, hs, h2s)))
    # the coarse run is the one reported; it carries what its half-step twin said of it
    return replace(sc, coarse=replace(coarse, step_check=sc.summary()))
