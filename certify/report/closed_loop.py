"""The report's closed-loop section: one part per simulated controller (:func:`controller_part`),
put together by :func:`closed_loop`.

Per controller run (eq. (6), (11) or (15) in the loop, :func:`certify.simulate.simulate`): the
paths in the plane with the obstacles read from the barriers, ``V_i(t)``, ``min_k h_k(t)``, the
input size and the controller's status against time, the simulator's diagnosis per subsystem,
what the same run at half the step says of it (:func:`certify.step_check`), and a row of the
summary table.  A part depends only on its run and the model, so it can be
drawn in the worker process that ran the simulation, right after it (:func:`simulate_and_draw`,
the report's task beside the check) — the same bytes as drawn with the page.

Above :data:`MAX_CURVES` subsystems the plots draw a band over all of them and the
:data:`WORST_SHOWN` worst individually, and say so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from certify._step_check import step_check
from certify.control.controllers import STATUS_NAMES
from certify.report import plots
from certify.report.figures import Draw, draw_with, now
from certify.report.fmt import capped as _capped
from certify.report.fmt import esc as _e
from certify.report.fmt import fig as _fig
from certify.report.fmt import page_num as _num
from certify.simulate import simulate

__all__ = ["DIAGNOSIS_ROWS", "MAX_CURVES", "WORST_SHOWN", "ControllerPart", "closed_loop", "controller_part",
           "simulate_and_draw"]

#: above this many subsystems a closed-loop plot is a band over all plus the worst few
MAX_CURVES = 12
WORST_SHOWN = 5


def _per_sub(sim, model) -> dict[str, Any]:
    """Per-subsystem paths, input norms, path length, turning and per-step input change."""
    # Samples after a stopped history are NaN by design; nan-aware reductions handle them.
    with np.errstate(invalid="ignore"):
        return _per_sub_values(sim, model)


def _per_sub_values(sim, model) -> dict[str, Any]:
    x = sim.trajectory.x[0]
    u = sim.trajectory.u[0]
    st = {s: k for k, s in enumerate(sim.states)}
    ip = {s: k for k, s in enumerate(sim.inputs)}
    out: dict[str, Any] = {}
    for sub in model.subsystems:
        d: dict[str, Any] = {}
        # SimulationResult names inputs "<subsystem>.<input>"; a missing name is a bug, not zero input.
        cols = [ip[f"{sub.name}.{n}"] for n in sub.inputs]
        un = np.linalg.norm(u[:, cols], axis=1) if cols else np.zeros(len(x))
        d["unorm"] = un
        d["du"] = float(np.nanmean(np.abs(np.diff(u[:, cols], axis=0)))) if cols and len(u) > 1 else 0.0
        if len(sub.output) == 2:
            xy = x[:, [st[sub.output[0]], st[sub.output[1]]]]
            xy_f = xy[np.all(np.isfinite(xy), axis=1)]
            seg = np.diff(xy_f, axis=0)
            lens = np.linalg.norm(seg, axis=1)
            d["xy"] = xy
            d["length"] = float(lens.sum())
            seg = seg[lens > 1e-9]
            ang = np.arctan2(seg[:, 1], seg[:, 0])
            turn = np.abs(np.angle(np.exp(1j * np.diff(ang)))) if len(ang) > 1 else np.zeros(0)
            d["turning"] = float(turn.sum())
        out[sub.name] = d
    return out


def _targets(model) -> dict[str, tuple[float, float]]:
    out = {}
    for sub in model.subsystems:
        if len(sub.output) != 2:
            continue
        idx = [sub.states.index(o) for o in sub.output if o in sub.states]
        if len(idx) == 2:
            eq = [float(model.numeric(e)) for e in sub.equilibrium]
            out[sub.name] = (eq[idx[0]], eq[idx[1]])
    return out


def _worst_final(sim, names) -> list[str]:
    """``names`` ordered worst first by final distance to the equilibrium (NaN = stopped: worst)."""
    fd = sim.final_distance()
    order = {k: i for i, k in enumerate(names)}

    def key(k):
        v = fd.get(k)
        if v is None:
            return (2, 0.0, order[k])  # no equilibrium to reach (no MCLF): last
        return (0, 0.0, order[k]) if math.isnan(v) else (1, -v, order[k])

    return sorted(names, key=key)


def _lowest(series) -> list[str]:
    """Series names ordered by their minimum over time (NaN-only last)."""
    def low(k):
        y = np.asarray(series[k], dtype=float)
        return float(np.nanmin(y)) if np.any(np.isfinite(y)) else math.inf

    return sorted(series, key=low)


def _series_fig(draw: Draw, t, series, ylabel: str, title: str, caption: str, worst: list[str], why: str,
                logy: bool = False, zero_line: bool = False) -> str:
    """One curve per subsystem, or above MAX_CURVES a band over all and the worst few."""
    if len(series) <= MAX_CURVES:
        return _fig(draw(plots.time_plot, t, series, ylabel, title, logy=logy, zero_line=zero_line), caption)
    shown = {k: series[k] for k in worst[:WORST_SHOWN]}
    svg = draw(plots.band_plot, t, np.stack([np.asarray(v, dtype=float) for v in series.values()]), shown,
                          ylabel, title, logy=logy, zero_line=zero_line)
    return _fig(svg, f"{caption} {len(series)} subsystems: light grey = min–max over all of them, "
                     f"grey = 5–95 %, dashed = median; drawn one by one: the {len(shown)} {why} "
                     f"({', '.join(shown)}).")


def _final_distances(fd: dict[str, float], worst: list[str]) -> str:
    if len(fd) <= MAX_CURVES:
        return ", ".join(f"{k}: {_num(v)}" for k, v in fd.items())
    vals = np.array(list(fd.values()), dtype=float)
    top = ", ".join(f"{k}: {_num(fd[k])}" for k in worst[:WORST_SHOWN] if k in fd)
    nan = int(np.sum(np.isnan(vals)))
    med = _num(float(np.nanmedian(vals))) if nan < vals.size else "—"
    return (f"{len(fd)} subsystems, median {med}" + (f", {nan} NaN (stopped)" if nan else "")
            + f"; the largest: {top} (all in result.json)")


#: a closed-loop diagnosis lists at most this many subsystems (those farthest from their target)
DIAGNOSIS_ROWS = 12


def _diagnosis(sim) -> str:
    """The simulator's diagnosis per subsystem (:meth:`SimulationResult.diagnosis`): reached or
    not, the distance, the leading cause and every observation, folded."""
    diag = sim.diagnosis()
    if not diag:
        return ""
    names = sorted(diag, key=lambda k: -float(diag[k].get("distance") or 0.0))
    reached = [k for k in names if diag[k].get("reached")]
    rows = []
    for k in [k for k in names if not diag[k].get("reached")][:DIAGNOSIS_ROWS]:
        d = diag[k]
        obs = "".join(f"<li>{_e(x)}</li>" for x in d.get("findings", []))
        n_obs = len(d.get("findings", []))
        more = f"<details><summary>{n_obs} observations</summary><ul>{obs}</ul></details>"
        rows.append(f'<tr class="falsified"><td>{_e(k)}</td><td>no</td><td>{_e(_num(d.get("distance")))}</td>'
                    f"<td>{_e(d.get('cause', '—'))}{more if obs else ''}</td></tr>")
    if reached:
        dist = ", ".join(f"{k} {_num(diag[k].get('distance'))}" for k in reached[:DIAGNOSIS_ROWS])
        rows.append(f'<tr class="passed"><td>{_e(_capped(reached, DIAGNOSIS_ROWS))}</td><td>yes</td>'
                    f"<td>{_e(dist)}</td><td>within the reach tolerance at t_final</td></tr>")
    hidden = len(names) - len(reached) - min(len(names) - len(reached), DIAGNOSIS_ROWS)
    tail = f"<p><small>… and {hidden} more not reached (result.json).</small></p>" if hidden > 0 else ""
    return ('<table class="small diagnosis"><tr><th>subsystem</th><th>reached</th><th>final distance</th>'
            "<th>the simulator's diagnosis</th></tr>" + "".join(rows) + "</table>" + tail)


def _step_words(sim) -> tuple[str, str, bool]:
    """The summary cell, the section's paragraph and whether the step resolved the run, from
    the run's half-step check (its ``step_check``; ("not made", "", True) without one)."""
    sc = getattr(sim, "step_check", None)
    if not sc:
        return "not made", "", True
    if not sc.get("made", True):
        return "not made", f'<p class="step-check">{_e(sc["why"])}</p>', True
    ok = bool(sc["resolved"])
    cell = (f"resolved at h = {_num(sc['half_step'])}; state change ≤ {_num(sc['state_change'])}" if ok
            else f"NOT resolved at h = {_num(sc['half_step'])}: {sc['findings'][0]}")
    items = "".join(f"<li>{_e(f)}</li>" for f in sc["findings"])
    para = (f'<p class="step-check"><b>The same run with every step halved</b> (h = '
            f'{_e(_num(sc["step"]))} → {_e(_num(sc["half_step"]))}):</p><ul>{items}</ul>')
    return cell, para, ok


#: the report step-checks runs of at most this many subsystems: the half-step run costs twice
#: the run itself, and a network's runs are what its report waits for
STEP_CHECK_MAX_SUBSYSTEMS = 200


def run_checked(model, controller: str):
    """The report's run of ``controller``: :func:`certify.simulate` at the model's step, with the
    same run at half the step compared (:func:`certify.step_check`) and carried in its record —
    up to :data:`STEP_CHECK_MAX_SUBSYSTEMS` subsystems; above, the record says why not."""
    n = len(model.subsystems)
    if n > STEP_CHECK_MAX_SUBSYSTEMS:
        why = (f"The same run at half the step was not made: {n} subsystem{'s' * (n != 1)} (the report "
               "makes it up "
               f"to {STEP_CHECK_MAX_SUBSYSTEMS}, as it doubles the run's cost); "
               "certify simulate --step-check makes it.")
        return replace(simulate(model, controller), step_check={"made": False, "why": why})
    return step_check(model, controller).coarse


def _status_words(status: Any) -> str:
    """A run's stop status: one word, or one per history of a batch (counted)."""
    if isinstance(status, list | tuple):
        counts: dict[str, int] = {}
        for x in status:
            counts[str(x)] = counts.get(str(x), 0) + 1
        return ", ".join(f"{k} ×{n}" if n > 1 else k for k, n in counts.items())
    return str(status)


@dataclass(frozen=True)
class ControllerPart:
    """One controller run's share of the closed-loop section."""

    controller: str
    #: the paths in the plane (a ``<figure>``), or None when not every subsystem has two outputs
    plane: str | None
    #: the barriers the plane does not draw (h is not a circle in the output plane)
    not_drawn: tuple[str, ...]
    #: its heading, the diagnosis and its figures against time
    body: str
    #: its row of the summary table
    row: str


def controller_part(sim, model, draw: Draw = now) -> ControllerPart:
    """The closed-loop part of one run ``sim`` of ``model`` (module docstring)."""
    per = _per_sub(sim, model)
    s = sim.summary()
    t = sim.t
    name = sim.controller
    worst = _worst_final(sim, list(per))
    paths = {k: d["xy"] for k, d in per.items() if "xy" in d}
    plane, skipped = None, []
    if paths and len(paths) == len(per):
        # (obstacles and targets only when there is a plane to draw: O(N) sympy work)
        discs, skipped = plots.disc_obstacles(model)
        targets = _targets(model)
        labels = ("p_x", "p_y")
        caption = f"{name}: paths (dots = start, crosses = target, grey discs = obstacles)."
        if len(paths) > MAX_CURVES:
            keep = worst[:WORST_SHOWN]
            paths = {k: paths[k] for k in keep}
            caption += (f" Drawn: the {len(keep)} of {len(per)} subsystems farthest from their "
                        f"target at the end ({', '.join(keep)}).")
        plane = _fig(draw(plots.plane_plot, paths, targets, discs, f"controller {name}", labels), caption)
    V = {k[2:-1]: v[0] for k, v in sim.monitors.items() if k.startswith("V[")}
    hs = {b.name: sim.monitors[f"h[{b.name}]"][0] for b in model.barriers
          if f"h[{b.name}]" in sim.monitors}
    minh: dict[str, np.ndarray] = {}
    for sub in model.subsystems:
        mine = [hs[b.name] for b in model.barriers if b.subsystem == sub.name and b.name in hs]
        if mine:
            minh[sub.name] = np.min(np.stack(mine), axis=0)
    far = "farthest from their equilibrium at the end"
    figs = []
    if V:
        figs.append(_series_fig(draw, t, V, "V_i", f"{name}: V_i(t)", "Lyapunov functionals.",
                                [k for k in worst if k in V], far, logy=True))
    if minh and len(minh) <= MAX_CURVES:
        # one panel per subsystem: in a symmetric scene the curves coincide on one axes
        svg = draw(plots.multiples_plot, t, minh, "min_k h_k", f"{name}: min_k h_k(t)", zero_line=True)
        figs.append(_fig(svg, "Safety, one panel per subsystem: below the red line = inside an "
                              "obstacle."))
    elif minh:
        figs.append(_series_fig(draw, t, minh, "min_k h_k", f"{name}: min_k h_k(t)",
                                "Safety: below the red line = inside an obstacle.", _lowest(minh),
                                "closest to an obstacle (lowest min_k h_k over time)", zero_line=True))
    figs.append(_series_fig(draw, t, {k: d["unorm"] for k, d in per.items()}, "‖u_i‖",
                            f"{name}: ‖u_i(t)‖", "Input size per subsystem.", worst, far))
    figs.append(_fig(draw(plots.status_plot, t, sim.trajectory.control_status[0], STATUS_NAMES,
                          f"{name}: controller/QP status"),
                     "steps per status: " + (", ".join(f"{k} {v}" for k, v in
                                                      dict(s.get("controller_status") or {}).items())
                                             or "none recorded")))
    step_cell, step_para, step_ok = _step_words(sim)
    step_class = "" if step_ok else ' class="falsified"'
    body = (f"<h3>controller {_e(name)}</h3>{_diagnosis(sim)}{step_para}"
            f"<div class=\"row\">{''.join(figs)}</div>")
    steps = max(int(s["steps"]), 1)
    fd = _final_distances(s["final_distance"], worst)
    length = sum(d.get("length", 0.0) for d in per.values())
    turning = sum(d.get("turning", 0.0) for d in per.values())
    du = float(np.mean([d["du"] for d in per.values()]))
    row = (f"<tr><td>{_e(name)}</td><td>{_e(s['safe'])}</td><td>{_e(_num(s['min_h']))}</td>"
           f"<td>{_e(s['reached'])}</td><td>{_e(fd)}</td>"
           f"<td>{_e(_num(s['max_input']))}</td><td>{_e(_num(du))}</td><td>{_e(_num(length))}</td>"
           f"<td>{_e(_num(turning))}</td><td>{_e(s['steps'])}</td><td>{_e(_num(s['wall_s']))}</td>"
           f"<td>{_e(_num(1e3 * float(s['wall_s']) / steps))}</td>"
           f"<td>{_e(_status_words(s.get('status')))}</td>"
           f"<td{step_class}>{_e(step_cell)}</td></tr>")
    return ControllerPart(name, plane, tuple(skipped), body, row)


def simulate_and_draw(model, controller: str, rc: dict[str, Any]) -> tuple[Any, ControllerPart]:
    """The run of ``controller`` (:func:`run_checked`) and its part, drawn here
    under the matplotlib settings ``rc`` of the process that asked
    (:func:`~certify.report.figures.rc_state`): a task for the check's workers."""
    sim = run_checked(model, controller)
    return sim, controller_part(sim, model, lambda plot, *a, **kw: draw_with(rc, plot, a, kw))


def closed_loop(data, draw: Draw = now) -> tuple[str, str]:
    """The summary table and the body of the closed-loop section: ``data.closed_loop`` where
    drawn already (one part per run, or empty), else each run's part drawn by ``draw``."""
    model = data.model
    parts = list(data.closed_loop) or [controller_part(sim, model, draw) for sim in data.simulations]
    if data.simulation_skipped:
        names = ", ".join(model.simulation.controllers)
        table = (f'<p id="simulation-skipped"><b>Closed loop not simulated.</b> '
                 f"{_e(data.simulation_skipped)}. Controllers named in [simulation] controllers: "
                 f"{_e(names)}.</p>")
    elif parts:
        table = ("<table><tr><th>controller</th><th>safe</th><th>min h</th><th>reached</th>"
                 "<th>final distance</th>"
                 "<th>max |u|</th><th>mean |Δu| per step (smoothness of input)</th><th>total path length</th>"
                 "<th>total turning [rad] (smoothness of path)</th><th>steps</th><th>wall [s]</th>"
                 "<th>ms per step</th><th>stop status</th><th>at half the step</th></tr>"
                 + "".join(p.row for p in parts) + "</table>")
    else:
        table = "<p>The model names no controllers in [simulation] controllers: nothing simulated.</p>"
    body = ""
    planes = [p for p in parts if p.plane is not None]
    if planes:
        body += f'<div class="row">{"".join(p.plane for p in planes)}</div>'
        skipped = planes[-1].not_drawn
        if skipped:
            body += ("<p>Barriers not drawn (h is not a circle in the output plane): "
                     f"{_e(', '.join(skipped))}</p>")
    elif data.simulations:
        body += "<p>No plane plot: the subsystems do not all have two output coordinates.</p>"
    body += "".join(p.body for p in parts)
    return table, body
