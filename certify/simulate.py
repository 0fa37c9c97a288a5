"""The reference simulator: a model's closed loop, eq. (1), under one of its controllers.

:func:`simulate` turns a :class:`~certify.model.system.Model` into a feature-form
problem for the integrator of :mod:`certify.numeric.dde` — delayed point values,
integral terms and current states are exactly the features the compiled evaluators
read — and records, per step, states, inputs, every ``V_i``, ``B_k`` and ``h_k`` and the
controller's status.  It stops a history when a state blows up or when some
``h_k < 0`` (safety violated), and says when.

Nothing here re-derives an expression: ``f``, ``g``, the controllers and the monitors
all come from the one compiled evaluator per quantity set of the model.

The module can be called: ``certify.simulate(model, "qp")`` is :func:`simulate`.
"""

from __future__ import annotations

import operator
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import sympy as sp

from certify import _display
from certify._public import callable_module
from certify.control._single import single_stacked
from certify.control.controllers import STATUS_NAMES, Controller, make_controller
from certify.errors import UsageError
from certify.model.features import (
    THETA,
    DelayFeature,
    DoubleIntegralFeature,
    IntegralFeature,
    StateFeature,
)
from certify.model.system import Model
from certify.numeric.compile import StackedEvaluator, elementwise_function, lambdify_numpy, structure
from certify.numeric.dde import (
    DDEProblem,
    IntegralGroup,
    IntegralSpec,
    SolverSettings,
    Trajectory,
    integrate,
)
from certify.numeric.history import integral_spec

__all__ = ["REACH_TOLERANCE", "SimulationResult", "initial_history", "simulate"]

#: A robot "reached" its target when its output is within this distance.
REACH_TOLERANCE = 0.05


def initial_history(model: Model, perturb: np.ndarray | None = None) -> Callable:
    """ξ of the model (``Subsystem.initial``, expressions in θ) as ``history(θ) → (B, n, K)``.

    ``perturb`` (B, n) adds a constant offset per history (Monte-Carlo batches).
    """
    exprs = [sp.sympify(e) for sub in model.subsystems for e in sub.initial]
    return _InitialHistory(exprs, None if perturb is None else np.asarray(perturb, dtype=float))


class _InitialHistory:
    """The callable of :func:`initial_history`; it pickles (a simulation's result travels from
    a worker process of ``certify report`` with its trajectory's history), the compiled
    functions are rebuilt after unpickling."""

    def __init__(self, exprs: list[sp.Expr], perturb: np.ndarray | None):
        # one compiled function per distinct expression (a family's ξ is a handful of them)
        distinct: dict[sp.Expr, int] = {}
        self.which = np.array([distinct.setdefault(e, len(distinct)) for e in exprs], dtype=np.intp)
        self.distinct = list(distinct)
        self.off = np.zeros((1, len(exprs))) if perturb is None else perturb
        self._fns: list | None = None

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_fns": None}

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        if self._fns is None:
            self._fns = [sp.lambdify([THETA], e.evalf(17), modules="numpy") for e in self.distinct]
        theta = np.asarray(theta, dtype=float)
        base = np.stack([np.broadcast_to(np.asarray(f(theta), dtype=float), theta.shape)
                         for f in self._fns])[self.which]  # (n, K)
        return base[None, :, :] + self.off[:, :, None]


@dataclass(frozen=True)
class SimulationResult:
    """A closed-loop run: the trajectory and the headline numbers (safe, reached, min h, max |u|)."""

    model: str
    controller: str
    trajectory: Trajectory = field(repr=False)
    monitors: dict[str, np.ndarray] = field(repr=False)
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    wall_s: float
    targets: dict[str, np.ndarray] = field(repr=False)
    output_index: dict[str, list[int]] = field(repr=False)
    #: subsystem -> its columns of ``trajectory.u``
    input_index: dict[str, slice] = field(default_factory=dict, repr=False)
    #: subsystem -> (lower, upper, norm limit) of its input (``Controller.input_limits``)
    input_limits: dict[str, tuple] = field(default_factory=dict, repr=False)
    #: barrier -> the subsystem it belongs to (for naming who entered which unsafe set)
    barrier_owner: dict[str, str] = field(default_factory=dict, repr=False)
    #: the same run at half the step, when one was made (:meth:`certify.StepCheck.summary`)
    step_check: dict[str, Any] | None = field(default=None, repr=False)

    @property
    def t(self) -> np.ndarray:
        return self.trajectory.t

    @property
    def min_h(self) -> float | None:
        hs = [v for k, v in self.monitors.items() if k.startswith("h[")]
        if not hs:
            return None
        vals = np.stack(hs)
        return float(np.nanmin(vals)) if np.any(np.isfinite(vals)) else float("nan")

    @property
    def safe(self) -> bool | None:
        """No ``h_k`` went negative and no history stopped as unsafe (None: no barriers)."""
        if self.min_h is None:
            return None
        return bool(self.min_h >= 0 and not any("unsafe" in s for s in self.trajectory.status))

    def end_distances(self) -> dict[str, np.ndarray]:
        """Distance of each subsystem's output to its equilibrium at t_final, per history (B,)."""
        x = self.trajectory.x[:, -1, :]
        return {name: np.linalg.norm(x[:, idx] - self.targets[name][None, :], axis=1)
                for name, idx in self.output_index.items()}

    def final_distance(self) -> dict[str, float]:
        """Distance of each subsystem's output to its equilibrium at t_final (worst over the batch)."""
        return {name: float(np.max(d)) if np.all(np.isfinite(d)) else float("nan")
                for name, d in self.end_distances().items()}

    @property
    def reached(self) -> bool:
        d = self.final_distance()
        return bool(d) and all(np.isfinite(v) and v <= REACH_TOLERANCE for v in d.values())

    @property
    def max_input(self) -> float:
        u = self.trajectory.u
        return float(np.nanmax(np.abs(u))) if u.size and np.any(np.isfinite(u)) else 0.0

    def status_counts(self) -> dict[str, int]:
        cs = self.trajectory.control_status
        vals, counts = np.unique(cs[cs >= 0], return_counts=True)
        return {STATUS_NAMES.get(int(v), str(v)): int(c) for v, c in zip(vals, counts)}

    def summary(self) -> dict[str, Any]:
        st = self.trajectory.status
        return {
            "controller": self.controller,
            "safe": self.safe,
            "min_h": self.min_h,
            "reached": self.reached,
            "final_distance": self.final_distance(),
            "max_input": self.max_input,
            "steps": int(self.trajectory.n_steps),
            "wall_s": self.wall_s,
            "status": st[0] if len(st) == 1 else list(st),
            "controller_status": self.status_counts(),
            "diagnosis": self.diagnosis(),
            **({} if self.step_check is None else {"step_check": self.step_check}),
        }

    def diagnosis(self) -> dict[str, dict[str, Any]]:
        """Per subsystem with a target: did it reach it, and if not, why (from the record).

        Computed from the recorded trajectory, inputs, controller statuses and monitors
        of the history whose distance at t_final is worst; see :func:`_diagnose`.
        """
        return {name: _diagnose(self, name) for name in self.output_index}

    def write(self, path: str) -> None:
        """``.csv`` (t, states, inputs, V_i, h_k; first history) or ``.npz`` (everything)."""
        tr = self.trajectory
        if path.endswith(".npz"):
            arrays: dict[str, Any] = {"t": tr.t, "x": tr.x, "u": tr.u, "control_status": tr.control_status,
                                      "states": np.array(self.states), "inputs": np.array(self.inputs),
                                      **self.monitors}
            np.savez_compressed(path, **arrays)
            return
        if not path.endswith(".csv"):
            raise UsageError(f"--out {path!r}: use a .csv or .npz file name")
        mon = {k: v for k, v in self.monitors.items() if k.startswith(("V[", "h["))}
        cols = ["t", *self.states, *self.inputs, *mon]
        data = np.column_stack([tr.t, tr.x[0], tr.u[0], *(v[0] for v in mon.values())])
        np.savetxt(path, data, delimiter=",", header=",".join(cols), comments="")

    def _repr_html_(self) -> str:  # Jupyter's rich display
        return _display.html(self)

    def _repr_markdown_(self) -> str:
        return _display.markdown(self)


#: The final stretch a diagnosis reads: this fraction of the horizon before t_final.
DIAGNOSIS_WINDOW = 0.2


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def _motion(v: np.ndarray, scale: float) -> str:
    """How a recorded quantity moves over a stretch: settled, chattering (sign of the
    step-to-step change alternating), oscillating, approaching or receding."""
    rng = float(v.max() - v.min())
    if rng <= 0.01 * abs(scale) + 1e-9:
        return "settled"
    dv = np.diff(v)
    net = float(v[-1] - v[0])
    if np.abs(dv).sum() > 5 * abs(net):
        flips = float(np.mean(dv[1:] * dv[:-1] < 0)) if dv.size > 1 else 0.0
        return "chattering" if flips > 0.5 else "oscillating"
    return "approaching" if net < 0 else "receding"


#: controllers that do not use the barrier functionals at all
_BARRIER_BLIND = {"none": "u = 0", "sontag": "the universal formula (6) is built from the MCLF alone"}


def _unsafe_findings(res: SimulationResult, name: str, b: int, ev: dict[str, Any]) -> list[str]:
    """Which of ``name``'s barriers went negative in history ``b``, when, and whether the
    controller could have prevented it."""
    out: list[str] = []
    t = res.trajectory.t
    for k, owner in res.barrier_owner.items():
        h = res.monitors.get(f"h[{k}]")
        if owner != name or h is None:
            continue
        row = np.asarray(h)[b] if np.ndim(h) > 1 else np.asarray(h)
        bad = np.nonzero(np.isfinite(row) & (row < 0))[0]
        if bad.size:
            j = int(bad[0])
            out.append(f"{name} entered the unsafe set of barrier {k}: h[{k}] = {row[j]:.3g} < 0 "
                       f"at t = {t[j]:.4g}")
            ev.setdefault("unsafe", {})[k] = {"t": float(t[j]), "h": float(row[j])}
    if not out and res.barrier_owner:
        out.append(f"none of {name}'s barriers went negative: another subsystem's did")
    elif out and res.controller in _BARRIER_BLIND:
        out.append(f"controller {res.controller!r} does not use the barrier functionals "
                   f"({_BARRIER_BLIND[res.controller]}), so nothing keeps h_k > 0")
    return out


def _diagnose(res: SimulationResult, name: str) -> dict[str, Any]:
    """Why subsystem ``name`` is (not) within :data:`REACH_TOLERANCE` of its target.

    Read off the record of one history (the one farthest from the target at t_final;
    a history that stopped counts as farthest): ``cause`` is the leading explanation,
    ``findings`` every observation (hypotheses ruled out too), ``evidence`` the numbers.
    Checks: the run stopped early; how the distance moves over the final stretch (the
    last :data:`DIAGNOSIS_WINDOW` of the run) — still approaching (t_final too short),
    settled away from the target, chattering/oscillating, moving away; ``V_i`` still
    decreasing or not; the subsystem's input at its limits (box, ``‖u_i‖``); the
    controller's status codes there (QP infeasible, held, singular); under the sliding
    law ``U_i`` and ``‖G_i‖`` — ``U_i`` stationary at a positive value means (15) did not
    bring it to the manifold ``U_i = 0``; ``U_i − V_i > 0`` (the barrier terms) means it
    cannot; ``‖G_i‖ ≈ 0`` there means (15), which divides by ``‖G_i‖²``, has no authority.
    """
    tr = res.trajectory
    t = tr.t
    d_all = np.linalg.norm(tr.x[:, :, res.output_index[name]] - res.targets[name][None, None, :],
                           axis=2)  # (B, N)
    d_fin = d_all[:, -1]
    b = int(np.argmax(np.where(np.isfinite(d_fin), d_fin, np.inf)))
    stopped = bool(np.isfinite(tr.stop_time[b]))
    out: dict[str, Any] = {"reached": bool(not stopped and d_fin[b] <= REACH_TOLERANCE),
                           "distance": float(d_fin[b])}
    if len(tr.status) > 1:
        out["history"] = b
    if out["reached"]:
        return out
    good = np.isfinite(d_all[b])
    if not good.any():
        out.update(cause="no finite state was recorded", findings=[], evidence={})
        return out
    last = int(np.nonzero(good)[0][-1])
    t_end, d_end = float(t[last]), float(d_all[b, last])
    findings: list[str] = []
    causes: list[str] = []
    ev: dict[str, Any] = {"t_end": t_end, "distance_at_t_end": d_end, "tolerance": REACH_TOLERANCE}
    if stopped:
        causes.append(f"the run stopped early: {tr.status[b]}")
    elif "unsafe" in tr.status[b]:
        findings.append(f"safety was violated on the way ({tr.status[b]})")
    if "unsafe" in tr.status[b]:
        findings.extend(_unsafe_findings(res, name, b, ev))
    w = np.nonzero(good & (t >= t_end - DIAGNOSIS_WINDOW * t_end))[0]
    if w.size < 2:
        out.update(cause=causes[0] if causes else "too few recorded steps to diagnose",
                   findings=findings, evidence=ev)
        return out
    t0 = float(t[w[0]])
    stretch = f"the last {t_end - t0:.3g} s"
    d_w = d_all[b, w]
    lo_d, hi_d = float(d_w.min()), float(d_w.max())
    ev.update(window=[t0, t_end], distance_range_in_window=[lo_d, hi_d])
    # a run that stopped did not finish: how it was moving says nothing about reaching
    motion = "stopped" if stopped else _motion(d_w, d_end)
    ev["distance_motion"] = motion
    if motion == "settled":
        findings.append(f"distance settled at {_fmt(d_end)} (varied by {hi_d - lo_d:.1e} over "
                        f"{stretch})")
    elif motion in ("chattering", "oscillating"):
        how = "from step to step" if motion == "chattering" else "without settling"
        findings.append(f"distance oscillating {how} between {_fmt(lo_d)} and {_fmt(hi_d)} over "
                        f"{stretch}")
        inside = float(np.mean(d_w <= REACH_TOLERANCE))
        ev["fraction_within_tolerance_in_window"] = inside
        causes.append(f"{motion} {_fmt(lo_d)}-{_fmt(hi_d)} from its target"
                      + (f" (within {REACH_TOLERANCE} at {100 * inside:.0f}% of the steps of {stretch})"
                         if inside > 0 else f", never within {REACH_TOLERANCE} in {stretch}"))
    elif motion == "approaching" and d_end > REACH_TOLERANCE:
        rate = (float(d_w[0]) - d_end) / (t_end - t0)
        more = (d_end - REACH_TOLERANCE) / rate
        ev.update(approach_rate=rate, time_still_needed=more)
        findings.append(f"still approaching at {rate:.2g}/s ({_fmt(float(d_w[0]))} -> {_fmt(d_end)} "
                        f"over {stretch}): about {more:.2g} s more at that rate")
        causes.append(f"t_final too short: still approaching, about {more:.2g} s more needed")
    elif motion == "receding":
        findings.append(f"moving away from its target ({_fmt(float(d_w[0]))} -> {_fmt(d_end)} over "
                        f"{stretch})")
        causes.append("moving away from its target at the end of the run")
    V = res.monitors.get(f"V[{name}]")
    if V is not None and not stopped:
        v0, v1 = float(V[b, w[0]]), float(V[b, last])
        ev.update(V_at_window_start=v0, V_at_t_end=v1)
        trend = ("still decreasing" if v1 < v0 * (1 - 1e-3) - 1e-12
                 else "growing" if v1 > v0 * (1 + 1e-3) + 1e-12 else "no longer decreasing")
        findings.append(f"V_{name} {trend} ({_fmt(v0)} -> {_fmt(v1)} over {stretch})")
    frac = _saturation(res, name, b, w, stretch, findings, ev)
    # the controller's own status codes there (per history: the worst over its subsystems)
    cs = tr.control_status[b, w]
    bad = {STATUS_NAMES.get(int(c), str(c)): int(k)
           for c, k in zip(*np.unique(cs[cs > 0], return_counts=True))}
    bad.pop("saturated", None)  # read per subsystem above
    if bad:
        ev["controller_status_in_window"] = bad
        what = ", ".join(f"{k} at {v} of {w.size} steps" for k, v in bad.items())
        findings.append(f"controller status in {stretch} (this history, any subsystem): {what}")
        if stopped:
            causes[0] += f", after controller trouble ({what} in {stretch})"
        else:
            causes.append(f"controller trouble in {stretch}: {what}")
    # the sliding law: the manifold U_i = 0 and the authority ‖G_i‖
    U, Gn = res.monitors.get(f"U[{name}]"), res.monitors.get(f"|G|[{name}]")
    if U is not None and Gn is not None:
        u_w = U[b, w]
        u1 = float(U[b, last])
        g1 = float(np.max(Gn[b, w]))  # the most authority (15) had in the final stretch
        gmax = float(np.nanmax(Gn[b]))
        spread = float(u_w.max() - u_w.min())
        still = spread <= 1e-2 * abs(u1) + 1e-12  # going nowhere (chattering included)
        weak = g1 <= 1e-2 * gmax
        ev.update(U_at_t_end=u1, U_range_in_window=[float(u_w.min()), float(u_w.max())],
                  G_norm_max_in_window=g1, G_norm_max=gmax)
        rest = u1 - float(V[b, last]) if V is not None else float("nan")  # NaN > 0 is False
        if V is not None:
            ev["U_minus_V_at_t_end"] = rest
        if u1 > 0:
            findings.append(f"U_{name} = {_fmt(u1)} > 0 at the end: the sliding manifold "
                            f"U_{name} = 0 is not reached")
        if rest > 0:
            findings.append(f"U_{name} - V_{name} = {_fmt(rest)} > 0 (the rest of U_{name}, e.g. its "
                            f"barrier terms): U_{name} = 0 would need V_{name} < 0")
        if still:
            findings.append(f"U_{name} stationary (varied by {spread:.1e} over {stretch})")
        if weak:
            findings.append(f"‖G_{name}‖ <= {g1:.2g} in {stretch} (max over the run {_fmt(gmax)}): "
                            "(15) divides by ‖G‖², so it has no authority left there")
        if u1 > 0 and still and not stopped:
            text = f"the sliding law stalled with U_{name} = {_fmt(u1)} > 0, off the manifold U_{name} = 0"
            if rest > 0:
                text += f", which it cannot reach (U_{name} - V_{name} = {_fmt(rest)} > 0)"
            if weak:
                text += f"; at a critical point of U_{name} (‖G_{name}‖ <= {g1:.2g}: no authority)"
            if frac >= 0.5:
                text += f"; input saturated at {100 * frac:.0f}% of the steps of {stretch}"
            causes.insert(0, text)
    if frac >= 0.5 and not any("saturated" in c for c in causes):
        causes.append(f"input saturated at {100 * frac:.0f}% of the steps of {stretch}")
    if not causes:
        causes.append(f"settled {_fmt(d_end)} from its target: the closed loop rests elsewhere"
                      if motion == "settled" else
                      f"{motion} {_fmt(lo_d)}-{_fmt(hi_d)} from its target at the end of the run")
    out.update(cause="; ".join(causes), findings=findings, evidence=ev)
    return out


def _saturation(res: SimulationResult, name: str, b: int, w: np.ndarray, stretch: str,
                findings: list[str], ev: dict[str, Any]) -> float:
    """Fraction of the steps ``w`` at which the subsystem's input sat at its limits."""
    sl = res.input_index.get(name)
    if sl is None or sl.stop <= sl.start:
        return 0.0
    lo, hi, norm = res.input_limits.get(name, (None, None, None))
    u = res.trajectory.u[b, w, sl]
    u = u[np.all(np.isfinite(u), axis=1)]
    nrm = np.linalg.norm(u, axis=1)
    at = np.zeros(len(u), dtype=bool)
    limits = []
    if lo is not None and (np.isfinite(lo).any() or np.isfinite(hi).any()):
        limits.append("its box")
        for bound in (lo, hi):
            fin = np.isfinite(bound)
            if fin.any():
                tol = 1e-9 * np.maximum(1.0, np.abs(bound[fin]))
                at |= np.any(np.abs(u[:, fin] - bound[fin]) <= tol, axis=1)
    if norm is not None:
        limits.append(f"‖u‖ = {_fmt(norm)}")
        at |= nrm >= norm * (1 - 1e-9)
    frac = float(at.mean()) if len(u) else 0.0
    ev.update(input_saturated_fraction=frac, max_input_norm=float(nrm.max(initial=0.0)))
    if frac > 0:
        findings.append(f"input saturated ({' or '.join(limits)}) at {100 * frac:.0f}% of the "
                        f"steps of {stretch}")
    elif limits:
        findings.append(f"input not saturated in {stretch} (max ‖u‖ {_fmt(float(nrm.max(initial=0)))})")
    else:
        findings.append(f"no input limits (max ‖u‖ {_fmt(float(nrm.max(initial=0)))} in {stretch})")
    return frac


def _integrand_groups(model: Model, specs: Sequence[tuple[sp.Expr, float, float]]):
    """Integrands ``q`` over equal windows and of equal :func:`structure`, grouped.

    Returns ``[(a, b, fn, cols, positions)]``: ``fn(*states, θ)`` is the group's one
    compiled integrand (its first member's, compiled as ``integrand_function`` compiles
    it), ``cols`` ``(g, k)`` the states behind its arguments per member, ``positions`` the
    members' places in ``specs``.  A ring's ``∫ e^{λθ} x_i²`` are one group: one integrand
    call per window instead of one per subsystem, and one compilation instead of 10⁴.
    """
    index = {s: k for k, s in enumerate(model.state_symbols)}
    groups: dict[tuple, list] = {}
    for k, (q, a, b) in enumerate(specs):
        q = sp.sympify(q)
        sig, leaves = structure([q], index.__contains__)
        entry = groups.setdefault((a, b, sig), [q, leaves, [], []])
        entry[2].append([index[s] for s in leaves])
        entry[3].append(k)
    out = []
    for (a, b, _), (q, leaves, cols, positions) in groups.items():
        fn = lambdify_numpy([*leaves, THETA], q.xreplace(model.values), dummify=True)
        out.append((a, b, fn, np.array(cols, dtype=np.intp).reshape(len(cols), len(leaves)),
                    positions))
    return out


def _group_q(fn, cols: np.ndarray, sl: slice | None = None):
    """``q(xs (B, n, K), θ (K,)) → (B, g, K)`` of one integrand group (members: ``cols`` rows)."""

    def q(xs, theta, sl=sl):
        c = cols if sl is None else cols[sl]
        with np.errstate(all="ignore"):
            v = fn(*(xs[:, c[:, j], :] for j in range(c.shape[1])), theta[None, None, :])
        return np.broadcast_to(v, (xs.shape[0], c.shape[0], theta.size))

    return q


def _node_q(fn, cols: Sequence[int]):
    """``fn``'s integrand(s) at one node ``(x (n,) Python floats, θ)``, bit for bit as on
    arrays (:func:`elementwise_function`), or None where it has no float version."""
    twin = elementwise_function(fn)
    if twin is None:
        return None
    if len(cols) < 2:  # (itemgetter of one index returns the item, not a tuple)
        return lambda x, th: twin(*(x[c] for c in cols), th)
    get = operator.itemgetter(*cols)
    return lambda x, th: twin(*get(x), th)


def _batch_q(model: Model, exprs: Sequence[sp.Expr]):
    """``q(xs (B, n, K), θ (K,)) → (B, len(exprs), K)``: several integrands compiled together,
    and the same at one node on floats (:func:`_node_q`): ``(q, node_q)``.

    Each output is its integrand's expression with the parameters substituted, compiled by
    :func:`lambdify_numpy` as :func:`_integrand_groups` compiles it alone (the same
    elementwise operations on the same values: the same numbers).
    """
    index = {s: k for k, s in enumerate(model.state_symbols)}
    body = [sp.sympify(q).xreplace(model.values) for q in exprs]
    free = set().union(*(q.free_symbols for q in body))
    leaves = [s for s in model.state_symbols if s in free]
    fn = lambdify_numpy([*leaves, THETA], body, dummify=True)
    cols = [index[s] for s in leaves]
    k = len(body)

    def q(xs, theta):
        B, K = xs.shape[0], theta.size
        with np.errstate(all="ignore"):
            vals = fn(*(xs[:, c, :] for c in cols), theta[None, :])
        out = np.empty((B, k, K))
        for r, v in enumerate(vals):
            out[:, r, :] = v
        return out

    return q, _node_q(fn, cols)


def _feature_plan(model: Model, symbols: Sequence[sp.Symbol], min_group: int):
    """Delays and integrals the engine must supply, and each feature's source row.

    The features are read from one *source* array ``(n + len(delays)·n + k, B)``: the
    current states, every delayed state, the integrals (:func:`_source`); ``rows[j]`` is
    feature ``symbols[j]``'s row in it, so a consumer's features are one gather.
    """
    index = {s: k for k, s in enumerate(model.states)}
    n = len(model.states)
    delays: list[float] = []
    specs: list[tuple[sp.Expr, float, float]] = []
    names: list[str] = []
    plan: list[tuple[str, int, int]] = []
    for sym in symbols:
        feat = model.features.feature(sym)
        if isinstance(feat, StateFeature):
            plan.append(("x", 0, index[feat.state]))
        elif isinstance(feat, DelayFeature):
            tau = float(feat.tau)
            if tau not in delays:
                delays.append(tau)
            plan.append(("d", delays.index(tau), index[feat.state]))
        else:
            assert isinstance(feat, IntegralFeature | DoubleIntegralFeature)
            specs.append(integral_spec(feat))
            names.append(str(sym))
            plan.append(("i", len(specs) - 1, 0))
    integrals: list[IntegralSpec | None] = [None] * len(specs)
    groups: list[IntegralGroup] = []
    lone: dict[tuple[float, float], list[int]] = {}
    for a, b, fn, cols, positions in _integrand_groups(model, specs):
        if len(positions) >= min_group:
            gq = _group_q(fn, cols)
            groups.append(IntegralGroup(gq, a, b, tuple(positions), q_rows=gq))
        else:
            lone.setdefault((a, b), []).extend(positions)
        for r, k in enumerate(positions):
            # the member alone (the engine's reference path, and the augmented method)
            one = _group_q(fn, cols[r:r + 1])
            integrals[k] = IntegralSpec(lambda xs, th, one=one: one(xs, th)[:, 0], a, b,
                                        name=names[k], theta_free=THETA not in specs[k][0].free_symbols,
                                        node_q=_node_q(fn, cols[r].tolist()))
    # the other integrals of a window: one compiled function of all their integrands, to
    # evaluate them together for one history (each keeps its own sum: no number changes)
    batches = []
    for (a, b), pos in lone.items():
        if len(pos) > 1:
            bq, node_q = _batch_q(model, [specs[k][0] for k in pos])
            batches.append(IntegralGroup(bq, a, b, tuple(pos), node_q=node_q))
    nd = len(delays)
    base = {"x": 0, "d": n, "i": n + nd * n}
    rows = np.array([base[kind] + (i * n + j if kind == "d" else i if kind == "i" else j)
                     for kind, i, j in plan], dtype=np.intp)
    return tuple(delays), tuple(integrals), tuple(groups), tuple(batches), plan, rows


def _source(x: np.ndarray, xd: np.ndarray, aux: np.ndarray) -> np.ndarray:
    """States, delayed states and integrals as one ``(rows, B)`` array (see :func:`_feature_plan`)."""
    B = x.shape[0]
    if B == 1:  # the same rows, from three flat copies
        return np.concatenate((x.ravel(), xd.ravel(), aux.ravel()))[:, None]
    return np.concatenate([x.T, xd.transpose(0, 2, 1).reshape(-1, B), aux.T], axis=0)


def _source_list(x: np.ndarray, xd: np.ndarray, aux: np.ndarray) -> list:
    """:func:`_source` of one history as a list of Python floats (its rows, in order)."""
    return x.ravel().tolist() + xd.ravel().tolist() + aux.ravel().tolist()


def _check_arguments(model: Model, controller: object, t_final: object, step: object,
                     sample_period: object, method: object, perturb: object = None,
                     stack_min: object = None) -> None:
    """:func:`simulate`'s arguments, each named with its value when it is wrong."""
    if not isinstance(model, Model):
        raise UsageError(f"model={model!r} must be a Model (certify.load_model or certify.loads_model)")
    if not isinstance(controller, str | Controller):
        raise UsageError(f"controller={controller!r} must be a controller name or a Controller")
    for name, v, zero_ok in (("t_final", t_final, False), ("step", step, False),
                             ("sample_period", sample_period, True)):
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) \
                or v < 0 or (v == 0 and not zero_ok):
            raise UsageError(f"{name}={v!r} must be a {'non-negative' if zero_ok else 'positive'} number")
    if method not in ("rk4", "adaptive"):
        raise UsageError(f"method={method!r} must be 'rk4' or 'adaptive'")
    if perturb is not None:
        try:
            arr = np.asarray(perturb, dtype=float)
        except (TypeError, ValueError):
            raise UsageError(f"perturb={perturb!r} must be a (B, n) array of numbers") from None
        n = len(model.states)
        if arr.ndim != 2 or arr.shape[1] != n or arr.shape[0] < 1:
            raise UsageError(f"perturb has shape {arr.shape}; it must be (B, {n}): one offset of the "
                             f"{n} states per history")
        if not np.all(np.isfinite(arr)):
            raise UsageError("perturb has non-finite entries: every offset must be a finite number")
    if stack_min is not None and (isinstance(stack_min, bool) or not isinstance(stack_min, int | np.integer)
                                  or stack_min < 1):
        raise UsageError(f"stack_min={stack_min!r} must be a positive integer")


def simulate(
    model: Model,
    controller: str | Controller = "none",
    *,
    t_final: float | None = None,
    step: float | None = None,
    sample_period: float | None = None,
    method: Literal["rk4", "adaptive"] = "rk4",
    perturb: np.ndarray | None = None,
    history: Callable | None = None,
    stop_on_unsafe: bool = True,
    stack_min: int | None = None,
) -> SimulationResult:
    """Simulate the closed loop of ``model`` under ``controller``.

    Defaults come from the model's ``[simulation]`` table.  ``sample_period=0`` asks for
    continuous feedback even when the model sets a sample period.  ``perturb`` (B, n)
    simulates a batch of initial histories ξ + offset at once; ``history`` replaces ξ
    entirely (``history(θ) → (B, n, K)``).

    Subsystems alike at least ``stack_min`` others (default
    :attr:`StackedEvaluator.MIN_GROUP`; a family's instances) are evaluated stacked —
    ``f``, ``g``, monitors, integrands: one call per group — so a step costs O(N)
    numpy work.  That reorders a few floating-point sums relative to the per-name
    evaluator (≈ 1e-15 relative per evaluation); smaller groups use the per-name
    evaluator and are bit for bit what they were.  ``stack_min`` applies to a
    controller made here from its name too.

    Parameters
    ----------
    model : Model
        The network of eq. (1), from :func:`certify.load_model`.
    controller : {"none", "sontag", "qp", "sliding"} or Controller
        Theorem 1's universal formula (6), the QP filter (11), the sliding-mode law (15).
    t_final, step, sample_period : float, optional
        Horizon, integration step (positive) and zero-order-hold period (non-negative).
    method : {"rk4", "adaptive"}
        The integrator of :mod:`certify.numeric.dde`.

    Returns
    -------
    SimulationResult
        The trajectory with the monitors; ``.summary()`` (safe, reached, ``min_h``, …),
        ``.write(path)`` (``.csv`` or ``.npz``).

    Examples
    --------
    >>> import certify
    >>> run = certify.simulate(certify.load_model("models/scalar_delay.toml"), "sontag")
    >>> run.summary()["reached"]
    True
    """
    return _closed_loop(model, controller, t_final=t_final, step=step, sample_period=sample_period,
                        method=method, perturb=perturb, history=history, stop_on_unsafe=stop_on_unsafe,
                        stack_min=stack_min)


def _closed_loop(model, controller, *, t_final, step, sample_period, method, perturb, history,
                 stop_on_unsafe, stack_min, substeps: int = 1) -> SimulationResult:
    """:func:`simulate`, each step of its grid cut into ``substeps`` equal ones (the step check's
    twin run: its nodes contain the run's)."""
    _check_arguments(model, controller, t_final, step, sample_period, method, perturb, stack_min)
    sim = model.simulation
    t_final = sim.t_final if t_final is None else t_final
    step = sim.step if step is None else step
    sample_period = sim.sample_period if sample_period is None else sample_period
    if sample_period == 0:
        sample_period = None  # continuous feedback, whatever the model says
    ctrl = (make_controller(model, controller, **({} if stack_min is None or controller != "sontag"
                                                   else {"stack_min": stack_min}))
            if isinstance(controller, str) else controller)
    subs = model.subsystems
    lyap = list(model.derived.lyapunov)
    bars = [b.name for b in model.barriers]
    # under the sliding law also U_i and ‖G_i‖ (recorded as "U[i]", "|G|[i]"): why a
    # subsystem stalls is read off them (diagnosis)
    sliding = list(model.derived.sliding) if ctrl.name == "sliding" else []
    # f, g and the monitors of every subsystem, a family's instances stacked (one compiled
    # call per group of alike subsystems: a step costs O(N) numpy work, no Python per subsystem)
    min_group = StackedEvaluator.MIN_GROUP if stack_min is None else stack_min
    dyn_blocks = [(("f", "g"), [sub.name for sub in subs])]
    dyn = StackedEvaluator(model, dyn_blocks, min_group=min_group)
    # (in the order of the per-name evaluator the monitors had: V…, B…, h…, U, G per s)
    mon_blocks = [(("V",), lyap), (("B",), bars), (("h",), bars), (("U", "G"), sliding)]
    mon_blocks = [(qs, objs) for qs, objs in mon_blocks if objs]
    mon = StackedEvaluator(model, mon_blocks, min_group=min_group) if mon_blocks else None
    order = model.features.symbols()
    need = set(dyn.features) | set(ctrl.features) | (set(mon.features) if mon else set())
    symbols = [s for s in order if s in need]
    delays, integrals, groups, batches, plan, rows = _feature_plan(model, symbols, min_group)
    pos = {s: k for k, s in enumerate(symbols)}
    # one gather per consumer: each reads exactly its feature rows of the source array
    rows_ctrl = rows[[pos[s] for s in ctrl.features]] if ctrl.features else rows[:0]
    # (lean calls for one history: the same compiled code, bit for bit)
    dyn_call = single_stacked(model, dyn, dyn_blocks, rows[[pos[s] for s in dyn.features]])
    mon_call = (single_stacked(model, mon, mon_blocks, rows[[pos[s] for s in mon.features]])
                if mon else None)
    n = len(model.states)
    terms = []  # (state slice, input slice) per subsystem
    kx = ku = 0
    for sub in subs:
        terms.append((slice(kx, kx + sub.n), slice(ku, ku + sub.m)))
        kx += sub.n
        ku += sub.m
    m = ku
    # g u: per (n_i, m_i) the state, g and input columns of all such subsystems
    gu_groups: dict[tuple[int, int], list] = {}
    gcols = dyn.columns["g"]
    for sub, (sx, su) in zip(subs, terms):
        if sub.m:
            e = gu_groups.setdefault((sub.n, sub.m), [[], [], []])
            e[0].append(range(sx.start, sx.stop))
            e[1].append(range(gcols[sub.name].start, gcols[sub.name].stop))
            e[2].append(range(su.start, su.stop))
    gu = [(ni, mi, *(np.array(c, dtype=np.intp).reshape(len(c), -1) for c in cols))
          for (ni, mi), cols in gu_groups.items()]
    dyn_integrals = any(kind == "i" for kind, _, _ in (plan[pos[s]] for s in dyn.features))
    ctrl_integrals = any(kind == "i" for kind, _, _ in (plan[pos[s]] for s in ctrl.features))

    last_dyn: list = [None, None, None, None]  # (x, xd, aux, values) of the last call
    # one history: f and each g u group straight from the compiled function's flat outputs
    flat = getattr(dyn_call, "flat", None)
    if flat is not None:
        f_at = flat.columns["f"]
        gu_one = [(xc, flat.columns["g"][gc].reshape(1, len(xc), ni, mi), uc)
                  for ni, mi, xc, gc, uc in gu]
        whole = (len(gu_one) == 1 and np.array_equal(gu_one[0][0].ravel(), np.arange(n)))

    def rhs_one(t, x, xd, aux, u):
        xl = x.ravel().tolist()  # (a list compares as np.array_equal does: 0.0 == -0.0, NaN ≠ NaN)
        if xd is last_dyn[1] and aux is last_dyn[2] and xl == last_dyn[0]:
            arr = last_dyn[3]
        else:
            src1 = _source_list(x, xd, aux)
            got = flat.floats(src1)
            arr = flat(np.array(src1)) if got is None else np.array(got, dtype=float)
            last_dyn[:] = [xl, xd, aux, arr]
        f = arr[f_at][None, :]
        if whole:  # every state driven, in order: ẋ = f + g u in one piece
            xc, g_at, uc = gu_one[0]
            return f + np.einsum("bsnm,bsm->bsn", arr[g_at], u[:, uc]).reshape(1, n)
        out = f.copy()
        for xc, g_at, uc in gu_one:
            out[:, xc] = f[:, xc] + np.einsum("bsnm,bsm->bsn", arr[g_at], u[:, uc])
        return out

    def rhs(t, x, xd, aux, u):
        if flat is not None and x.shape[0] == 1:
            return rhs_one(t, x, xd, aux, u)
        # At a sample node the engine asks for ẋ from both sides with the same features
        # and only u differs (the held input, then the new one): f and g are reused.
        if (xd is last_dyn[1] and aux is last_dyn[2] and isinstance(last_dyn[0], np.ndarray)
                and np.array_equal(x, last_dyn[0])):
            vals = last_dyn[3]
        else:
            vals = dyn_call(_source(x, xd, aux))
            last_dyn[:] = [x.copy(), xd, aux, vals]
        f = vals["f"]
        out = f.copy()
        B = x.shape[0]
        for ni, mi, xc, gc, uc in gu:
            g = vals["g"][:, gc].reshape(B, len(xc), ni, mi)
            out[:, xc] = f[:, xc] + np.einsum("bsnm,bsm->bsn", g, u[:, uc])
        return out

    last_u: dict[str, np.ndarray] = {}

    pick_ctrl = rows_ctrl.tolist()

    def control(t, x, xd, aux):
        if x.shape[0] == 1:
            src1 = _source_list(x, xd, aux)
            one = ctrl.one([src1[i] for i in pick_ctrl], last_u.get("u"))
            if one is not None:
                last_u["u"] = one[0]
                return one
        src = _source(x, xd, aux)[rows_ctrl] if rows_ctrl.size else np.empty((0, x.shape[0]))
        res = ctrl(src, last_u.get("u"))
        last_u["u"] = res.u
        return res.u, res.status.astype(np.int64)

    # the monitors as blocks: V of every functional, B and h of every barrier, one
    # (B, k) array each (the engine records a block without a Python step per name)
    v_names = tuple(f"V[{name}]" for name in lyap)
    b_names = tuple(f"B[{name}]" for name in bars)
    h_names = tuple(f"h[{name}]" for name in bars)
    last_mon: list = [None, None]  # (x it was computed for, values): stop() reuses monitor()'s

    def monitor(t, x, xd, aux, u):
        if mon_call is None:
            return {}
        vals = mon_call(_source(x, xd, aux))
        out: dict = {}
        if v_names:
            out[v_names] = vals["V"]
        if bars:
            out[b_names] = vals["B"]
            out[h_names] = vals["h"]
        for s in sliding:
            out[f"U[{s}]"] = vals["U"][:, mon.columns["U"][s].start]
            G = vals["G"][:, mon.columns["G"][s]]
            out[f"|G|[{s}]"] = np.sqrt(np.einsum("bm,bm->b", G, G))
        last_mon[0], last_mon[1] = x, out
        return out

    def stop(t, x, xd, aux, u):
        # h_k reads the current states only: the monitors' own compiled function gives it
        # bit for bit as recorded, whether or not the integral features (aux) are known yet
        if last_mon[0] is x:
            h = last_mon[1][h_names]
        else:
            h = mon_call(_source(x, xd, aux))["h"]  # type: ignore[misc]
        return np.any(h < 0, axis=1)

    hist = history if history is not None else initial_history(model, perturb)
    problem = DDEProblem(
        n=n, rhs=rhs, history=hist, delays=delays, integrals=integrals,
        integral_groups=groups, integral_batches=batches, m=m,
        control=control if m else None, monitor=monitor if mon else None,
        stop=stop if bars else None,
        integrals_in_rhs=dyn_integrals, integrals_in_control=ctrl_integrals,
        integrals_in_stop=False, deferred_monitor=True,
    )
    settings = SolverSettings(method=method, h=step, sample_period=sample_period,
                              stop_on_unsafe=stop_on_unsafe, substeps=substeps)
    t0 = time.perf_counter()
    traj = integrate(problem, t_final, settings)
    wall = time.perf_counter() - t0
    targets, out_idx = {}, {}
    index = {s: k for k, s in enumerate(model.states)}
    for sub in subs:
        if sub.name in model.derived.lyapunov:
            idx = [index[o] for o in sub.output]
            out_idx[sub.name] = idx
            eq = dict(zip(sub.states, sub.equilibrium))
            targets[sub.name] = np.array([float(eq[o]) for o in sub.output])
    inputs = tuple(f"{sub.name}.{u}" for sub in subs for u in sub.inputs)
    return SimulationResult(model.name, ctrl.name, traj, dict(traj.monitors), model.states, inputs,
                            wall, targets, out_idx,
                            input_index={sub.name: t[1] for sub, t in zip(subs, terms)},
                            input_limits=ctrl.input_limits(),
                            barrier_owner={b.name: b.subsystem for b in model.barriers})


callable_module(__name__, simulate)
