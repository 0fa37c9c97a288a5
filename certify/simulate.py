"""The reference simulator: a model's closed loop, eq. (1), under one of its controllers.

:func:`simulate` turns a :class:`~certify.model.system.Model` into a feature-form
problem for the integrator of :mod:`certify.numeric.dde` — delayed point values,
integral terms and current states are exactly the features the compiled evaluators
read — and records, per step, states, inputs, every ``V_i``, ``B_k`` and ``h_k`` and the
controller's status.  It stops a history when a state blows up or when some
``h_k < 0`` (safety violated), and says when.

Nothing here re-derives an expression: ``f``, ``g``, the controllers and the monitors
all come from the one compiled evaluator per quantity set of the model.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy as sp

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
from certify.numeric.compile import evaluator, integrand_function
from certify.numeric.dde import DDEProblem, IntegralSpec, SolverSettings, Trajectory, integrate

__all__ = ["REACH_TOLERANCE", "SimulationResult", "initial_history", "simulate"]

#: A robot "reached" its target when its output is within this distance (issue 5).
REACH_TOLERANCE = 0.05


def initial_history(model: Model, perturb: np.ndarray | None = None) -> Callable:
    """ξ of the model (``Subsystem.initial``, expressions in θ) as ``history(θ) → (B, n, K)``.

    ``perturb`` (B, n) adds a constant offset per history (Monte-Carlo batches).
    """
    exprs = [sp.sympify(e) for sub in model.subsystems for e in sub.initial]
    fns = [sp.lambdify([THETA], e.evalf(17), modules="numpy") for e in exprs]
    off = np.zeros((1, len(exprs))) if perturb is None else np.asarray(perturb, dtype=float)

    def history(theta: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta, dtype=float)
        base = np.stack([np.broadcast_to(np.asarray(f(theta), dtype=float), theta.shape)
                         for f in fns])  # (n, K)
        return base[None, :, :] + off[:, :, None]

    return history


@dataclass(frozen=True)
class SimulationResult:
    """A closed-loop run: the trajectory and the headline numbers of issue 5/7."""

    model: str
    controller: str
    trajectory: Trajectory = field(repr=False)
    monitors: dict[str, np.ndarray] = field(repr=False)
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    wall_s: float
    targets: dict[str, np.ndarray] = field(repr=False)
    output_index: dict[str, list[int]] = field(repr=False)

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

    def final_distance(self) -> dict[str, float]:
        """Distance of each subsystem's output to its equilibrium at t_final (worst over the batch)."""
        x = self.trajectory.x[:, -1, :]
        out = {}
        for name, idx in self.output_index.items():
            d = np.linalg.norm(x[:, idx] - self.targets[name][None, :], axis=1)
            out[name] = float(np.max(d)) if np.all(np.isfinite(d)) else float("nan")
        return out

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
        }

    def write(self, path: str) -> None:
        """``.csv`` (t, states, inputs, V_i, h_k; first history) or ``.npz`` (everything)."""
        tr = self.trajectory
        if path.endswith(".npz"):
            np.savez_compressed(path, t=tr.t, x=tr.x, u=tr.u, control_status=tr.control_status,
                                states=np.array(self.states), inputs=np.array(self.inputs),
                                **{k: v for k, v in self.monitors.items()})
            return
        if not path.endswith(".csv"):
            raise UsageError(f"--out {path!r}: use a .csv or .npz file name")
        mon = {k: v for k, v in self.monitors.items() if k.startswith(("V[", "h["))}
        cols = ["t", *self.states, *self.inputs, *mon]
        data = np.column_stack([tr.t, tr.x[0], tr.u[0], *(v[0] for v in mon.values())])
        np.savetxt(path, data, delimiter=",", header=",".join(cols), comments="")


def _feature_plan(model: Model, symbols: Sequence[sp.Symbol]):
    """Delays and integral specs the engine must supply, and how to assemble features."""
    index = {s: k for k, s in enumerate(model.states)}
    delays: list[float] = []
    integrals: list[IntegralSpec] = []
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
            if isinstance(feat, IntegralFeature):
                q, a, b = feat.integrand, float(feat.a), float(feat.b)
            else:
                assert isinstance(feat, DoubleIntegralFeature)
                q = (THETA + feat.tau) * feat.integrand  # Fubini, as in evaluate_features
                a, b = -float(feat.tau), 0.0
            fn = integrand_function(model, q)
            states = model.states

            def qf(xs, theta, fn=fn, states=states):
                vals = {s: xs[:, j, :] for j, s in enumerate(states)}
                return np.broadcast_to(fn(vals, theta[None, :]), (xs.shape[0], theta.size))

            integrals.append(IntegralSpec(qf, a, b, name=str(sym),
                                          theta_free=THETA not in q.free_symbols))
            plan.append(("i", len(integrals) - 1, 0))
    return tuple(delays), tuple(integrals), plan


def _assemble(plan, x, xd, aux) -> np.ndarray:
    rows = []
    for kind, i, j in plan:
        if kind == "x":
            rows.append(x[:, j])
        elif kind == "d":
            rows.append(xd[i][:, j])
        else:
            rows.append(aux[:, i])
    return np.stack(rows) if rows else np.zeros((0, x.shape[0]))


def simulate(
    model: Model,
    controller: str | Controller = "none",
    *,
    t_final: float | None = None,
    step: float | None = None,
    sample_period: float | None = None,
    method: str = "rk4",
    perturb: np.ndarray | None = None,
    history: Callable | None = None,
    stop_on_unsafe: bool = True,
) -> SimulationResult:
    """Simulate the closed loop of ``model`` under ``controller``.

    Defaults come from the model's ``[simulation]`` table.  ``sample_period=0`` asks for
    continuous feedback even when the model sets a sample period.  ``perturb`` (B, n)
    simulates a batch of initial histories ξ + offset at once; ``history`` replaces ξ
    entirely (``history(θ) → (B, n, K)``).
    """
    sim = model.simulation
    t_final = sim.t_final if t_final is None else t_final
    step = sim.step if step is None else step
    sample_period = sim.sample_period if sample_period is None else sample_period
    if sample_period == 0:
        sample_period = None  # continuous feedback, whatever the model says
    ctrl = make_controller(model, controller) if isinstance(controller, str) else controller
    dyn_names = [f"{q}[{s.name}]" for s in model.subsystems for q in ("f", "g")]
    mon_names = ([f"V[{n}]" for n in model.derived.lyapunov]
                 + [f"B[{b.name}]" for b in model.barriers] + [f"h[{b.name}]" for b in model.barriers])
    dyn = evaluator(model, dyn_names)
    mon = evaluator(model, mon_names) if mon_names else None
    order = model.features.symbols()
    need = set(dyn.features) | set(ctrl.features) | (set(mon.features) if mon else set())
    symbols = [s for s in order if s in need]
    delays, integrals, plan = _feature_plan(model, symbols)
    pos = {s: k for k, s in enumerate(symbols)}
    # one assembly plan per consumer: each builds exactly the feature rows it reads
    plan_dyn = [plan[pos[s]] for s in dyn.features]
    plan_ctrl = [plan[pos[s]] for s in ctrl.features]
    plan_mon = [plan[pos[s]] for s in mon.features] if mon else []
    subs = model.subsystems
    n = len(model.states)
    terms = []  # (f key, g key, state slice, input slice, n_i, m_i) per subsystem
    kx = ku = 0
    for sub in subs:
        terms.append((f"f[{sub.name}]", f"g[{sub.name}]", slice(kx, kx + sub.n),
                      slice(ku, ku + sub.m), sub.n, sub.m))
        kx += sub.n
        ku += sub.m
    m = ku

    last_dyn: list = [None, None, None, None]  # (x, xd, aux, values) of the last call

    def rhs(t, x, xd, aux, u):
        # At a sample node the engine asks for ẋ from both sides with the same features
        # and only u differs (the held input, then the new one): f and g are reused.
        if xd is last_dyn[1] and aux is last_dyn[2] and np.array_equal(x, last_dyn[0]):
            vals = last_dyn[3]
        else:
            vals = dyn(_assemble(plan_dyn, x, xd, aux))
            last_dyn[:] = [x.copy(), xd, aux, vals]
        out = np.empty_like(x)
        B = x.shape[0]
        for fk, gk, sx, su, ni, mi in terms:
            fx = vals[fk]
            if mi:
                g = vals[gk].reshape(B, ni, mi)
                fx = fx + np.einsum("bnm,bm->bn", g, u[:, su])
            out[:, sx] = fx
        return out

    last_u: dict[str, np.ndarray] = {}

    def control(t, x, xd, aux):
        res = ctrl(_assemble(plan_ctrl, x, xd, aux), last_u.get("u"))
        last_u["u"] = res.u
        return res.u, res.status.astype(np.int64)

    last_mon: list = [None, None]  # (x it was computed for, values): stop() reuses monitor()'s

    def monitor(t, x, xd, aux, u):
        if mon is None:
            return {}
        if last_mon[0] is x:
            return last_mon[1]
        vals = mon(_assemble(plan_mon, x, xd, aux))
        last_mon[0], last_mon[1] = x, vals
        return vals

    barrier_h = [f"h[{b.name}]" for b in model.barriers]

    def stop(t, x, xd, aux, u):
        if not barrier_h:
            return np.zeros(x.shape[0], dtype=bool)
        vals = monitor(t, x, xd, aux, u)
        return np.any(np.stack([vals[h] for h in barrier_h]) < 0, axis=0)

    hist = history if history is not None else initial_history(model, perturb)
    problem = DDEProblem(
        n=n, rhs=rhs, history=hist, delays=delays, integrals=integrals, m=m,
        control=control if m else None, monitor=monitor if mon else None,
        stop=stop if barrier_h else None,
        integrals_in_rhs=any(kind == "i" for kind, _, _ in plan_dyn),
        integrals_in_control=any(kind == "i" for kind, _, _ in plan_ctrl),
    )
    settings = SolverSettings(method=method, h=step, sample_period=sample_period,
                              stop_on_unsafe=stop_on_unsafe)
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
                            wall, targets, out_idx)


# --------------------------------------------------------------------------- CLI
def add_arguments(p) -> None:
    from certify.cli import add_model_arguments

    add_model_arguments(p)
    p.add_argument("--controller", choices=("none", "sontag", "qp", "sliding"), default=None,
                   help="default: the first of the model's [simulation] controllers, else none")
    p.add_argument("--t-final", type=float, default=None)
    p.add_argument("--step", type=float, default=None)
    p.add_argument("--sample-period", type=float, default=None,
                   help="zero-order-hold control at this period (default: the model's "
                        "[simulation] sample_period, else continuous; 0: continuous)")
    p.add_argument("--method", choices=("rk4", "adaptive"), default="rk4")
    p.add_argument("--out", default=None, help="write the trajectory (.csv or .npz)")
    p.add_argument("--json", default=None, help="write the summary as JSON")


def run(args) -> int:
    from rich.console import Console

    from certify.cli import load_from_args

    model = load_from_args(args)
    name = args.controller or (model.simulation.controllers[0] if model.simulation.controllers
                               else "none")
    for what in ("t_final", "step", "sample_period"):
        v = getattr(args, what)
        if what == "sample_period" and v == 0:
            continue  # continuous feedback
        if v is not None and not (v > 0 and np.isfinite(v)):
            raise UsageError(f"--{what.replace('_', '-')}={v!r} must be a positive number")
    res = simulate(model, name, t_final=args.t_final, step=args.step,
                   sample_period=args.sample_period, method=args.method)
    summ = res.summary()
    con = Console()
    con.print(f"[bold]{model.name}[/bold] under [bold]{name}[/bold]: status {summ['status']}, "
              f"{summ['steps']} steps in {summ['wall_s']:.2f} s")
    if summ["safe"] is not None:
        con.print(f"safe: {summ['safe']}  (min h = {summ['min_h']:.4g})")
    con.print(f"reached (within {REACH_TOLERANCE}): {summ['reached']}  final distance: "
              + ", ".join(f"{k} {v:.3g}" for k, v in summ["final_distance"].items()))
    con.print(f"max |u| = {summ['max_input']:.4g}; controller status: {summ['controller_status']}")
    if args.out:
        res.write(args.out)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(summ, fh, indent=2, default=float)
    ok = res.trajectory.ok and (summ["safe"] is not False)
    return 0 if ok else 1
