"""The report page (``index.html``) and ``summary.md``.

The page is self-contained: plots are inline SVG, the style is inline, there is no
script and nothing is fetched.  Every model-derived string goes through
:func:`html.escape`.  Verdict words are DESIGN.md §2's (proved / passed / falsified /
inconclusive), shown exactly as the checker returned them.
"""

from __future__ import annotations

import html
import json
import math
from typing import Any

import numpy as np

from certify.report import plots

__all__ = ["render_html", "render_markdown"]

_MEANING = {
    "proved": "a certificate re-checkable in exact or rigorous arithmetic",
    "passed": "no violation on the stated sample and adversarial search (not a proof)",
    "falsified": "a concrete counterexample, re-evaluated independently",
    "inconclusive": "neither shown nor refuted (see the reason)",
}
_CSS = """
body{font-family:sans-serif;max-width:1300px;margin:1em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #bbb;padding:3px 6px;
vertical-align:top;font-size:90%}th{background:#eee}.proved{background:#b7e4b7}
.passed{background:#dcf3dc}.falsified{background:#f6b8b8}.inconclusive{background:#fbe9a6}
.row{display:flex;flex-wrap:wrap;gap:1em}.row figure{margin:0}svg{max-width:100%;height:auto}
pre{background:#f6f6f6;padding:.5em;overflow:auto;font-size:85%}code{background:#f3f3f3}
figcaption{font-size:85%;color:#444;max-width:600px}
"""


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _num(x: Any) -> str:
    if x is None:
        return "—"
    if isinstance(x, bool):
        return str(x)
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    return f"{v:.4g}" if math.isfinite(v) else str(v)


def _evidence_text(c) -> str:
    ev = dict(c.evidence)
    ev.pop("certificate", None)
    parts = [f"{k} = {json.dumps(v, default=str, ensure_ascii=False)[:160]}" for k, v in ev.items()]
    return "; ".join(parts)


def _fig(svg: str, caption: str) -> str:
    return f"<figure>{svg}<figcaption>{_e(caption)}</figcaption></figure>"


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


def _verdict_rows(check) -> str:
    rows = []
    for c in check.conditions:
        rows.append(
            f'<tr class="{_e(c.status)}"><td><a href="#c-{_e(c.id)}">{_e(c.id)}</a></td>'
            f"<td>{_e(c.ref)}</td><td><b>{_e(c.status)}</b></td>"
            f"<td>{_e(c.samples)} samples. {_e(c.message)}<br><small>{_e(_evidence_text(c))}</small></td>"
            f"<td>{_e(_num(c.worst_margin))}</td></tr>")
    return "\n".join(rows)


def _condition_sections(data) -> str:
    out = []
    for c in data.check.conditions:
        if c.status not in ("falsified", "inconclusive"):
            continue
        s = [f'<section id="c-{_e(c.id)}"><h3 class="{_e(c.status)}">{_e(c.id)} — {_e(c.status)} '
             f"({_e(c.ref)})</h3><p>{_e(c.message)}</p>"]
        ce = c.counterexample
        if ce is not None:
            s.append(f"<p>Margin as found: <b>{_e(_num(ce.margin))}</b>; re-evaluated independently "
                     f"(finer quadrature, higher precision): <b>{_e(_num(ce.reevaluated_margin))}</b>. "
                     "A negative margin means the paper's inequality is violated on this history.</p>")
            s.append(_fig(plots.counterexample_plot(ce.theta, ce.states, f"counterexample history: {c.id}"),
                          "The history φ(θ), θ ∈ [−Δ, 0], on which the condition fails."))
            if ce.points:
                s.append(f"<p>Point values differing from the pieces: <code>{_e(dict(ce.points))}</code></p>")
            feats = "".join(f"<tr><td>{_e(k)}</td><td>{_e(_num(v))}</td></tr>"
                            for k, v in ce.features.items())
            s.append(f"<table><tr><th>feature</th><th>value</th></tr>{feats}</table>")
        elif c.status == "falsified":
            s.append(f"<p>No history counterexample (an exact argument); evidence: "
                     f"<code>{_e(_evidence_text(c))}</code></p>")
        s.append("</section>")
        out.append("".join(s))
    return "\n".join(out) or "<p>No condition is falsified or inconclusive.</p>"


def _small_gain(check) -> str:
    out = []
    for c in check.conditions:
        if "small_gain" not in c.kind:
            continue
        ev = dict(c.evidence)
        cert = ev.get("certificate")
        out.append(f'<h3 id="c-{_e(c.id)}" class="{_e(c.status)}">{_e(c.id)}: {_e(c.status)}</h3>'
                   f"<p>{_e(c.message)}</p><table><tr><th>spectral radius ρ(M)</th><td>"
                   f"{_e(_num(ev.get('spectral_radius')))}</td></tr>")
        if isinstance(cert, dict):
            for k in ("zeta", "p", "status", "reading"):
                if k in cert:
                    out.append(f"<tr><th>{_e(k if k != 'zeta' else 'ζ')}</th><td>{_e(cert[k])}</td></tr>")
        for k, v in ev.items():
            if k not in ("certificate", "spectral_radius"):
                out.append(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>")
        out.append("</table>")
        if isinstance(cert, dict):
            out.append(f"<details><summary>full certificate</summary><pre>"
                       f"{_e(json.dumps(cert, indent=1, default=str, ensure_ascii=False))}</pre></details>")
    return "".join(out) or "<p>The model has no small-gain condition.</p>"


def _dscp(check) -> str:
    out = []
    for c in check.conditions:
        if c.kind != "dscp":
            continue
        ev = c.evidence
        if "deltas" in ev and "sup_r" in ev:
            out.append(_fig(plots.dscp_plot(ev["deltas"], ev["sup_r"], f"{c.id}: {c.status}"),
                            f"{c.id} ({c.status}): {c.message}"))
        else:
            out.append(f"<p>{_e(c.id)}: no DSCP curve in the evidence ({_e(c.message)})</p>")
    return f'<div class="row">{"".join(out)}</div>' if out else "<p>No DSCP condition.</p>"


def _histograms(data) -> str:
    out = []
    for c in data.check.conditions:
        if c.id in data.margins:
            v = data.margins[c.id]
            nan = int(np.sum(np.isnan(v)))
            inf = int(np.sum(np.isinf(v)))
            out.append(_fig(plots.histogram_plot(v, c.id),
                            f"{c.id}: {v.size} fresh histories from its domain "
                            f"(NaN: {nan}, +∞ = holds by argument: {inf}); verdict {c.status}."))
    notes = "".join(f"<li>{_e(k)}: {_e(v)}</li>" for k, v in data.margin_notes.items())
    return (f'<div class="row">{"".join(out)}</div>' if out else "") + (
        f"<p>No histogram for:</p><ul>{notes}</ul>" if notes else "")


def _controllers(data) -> tuple[str, str]:
    model = data.model
    discs, skipped = plots.disc_obstacles(model)
    targets = _targets(model)
    planes, rest, rows = [], [], []
    from certify.control.controllers import STATUS_NAMES

    for sim in data.simulations:
        per = _per_sub(sim, model)
        s = sim.summary()
        t = sim.t
        name = sim.controller
        paths = {k: d["xy"] for k, d in per.items() if "xy" in d}
        if paths and len(paths) == len(per):
            labels = ("p_x", "p_y")
            planes.append(_fig(plots.plane_plot(paths, targets, discs, f"controller {name}", labels),
                               f"{name}: paths (dots = start, crosses = target, grey discs = obstacles)."))
        V = {k[2:-1]: v[0] for k, v in sim.monitors.items() if k.startswith("V[")}
        hs = {b.name: sim.monitors[f"h[{b.name}]"][0] for b in model.barriers
              if f"h[{b.name}]" in sim.monitors}
        minh: dict[str, np.ndarray] = {}
        for sub in model.subsystems:
            mine = [hs[b.name] for b in model.barriers if b.subsystem == sub.name and b.name in hs]
            if mine:
                minh[sub.name] = np.min(np.stack(mine), axis=0)
        figs = []
        if V:
            figs.append(_fig(plots.time_plot(t, V, "V_i", f"{name}: V_i(t)", logy=True),
                             "Lyapunov functionals."))
        if minh:
            figs.append(_fig(plots.time_plot(t, minh, "min_k h_k", f"{name}: min_k h_k(t)", zero_line=True),
                             "Safety: below the red line = inside an obstacle."))
        figs.append(_fig(plots.time_plot(t, {k: d["unorm"] for k, d in per.items()}, "‖u_i‖",
                                         f"{name}: ‖u_i(t)‖"), "Input size per subsystem."))
        figs.append(_fig(plots.status_plot(t, sim.trajectory.control_status[0], STATUS_NAMES,
                                           f"{name}: controller/QP status"),
                         f"status counts: {s.get('controller_status')}"))
        rest.append(f"<h3>controller {_e(name)}</h3><div class=\"row\">{''.join(figs)}</div>")
        steps = max(int(s["steps"]), 1)
        fd = ", ".join(f"{k}: {_num(v)}" for k, v in s["final_distance"].items())
        length = sum(d.get("length", 0.0) for d in per.values())
        turning = sum(d.get("turning", 0.0) for d in per.values())
        du = float(np.mean([d["du"] for d in per.values()]))
        rows.append(
            f"<tr><td>{_e(name)}</td><td>{_e(s['safe'])}</td><td>{_e(_num(s['min_h']))}</td>"
            f"<td>{_e(s['reached'])}</td><td>{_e(fd)}</td>"
            f"<td>{_e(_num(s['max_input']))}</td><td>{_e(_num(du))}</td><td>{_e(_num(length))}</td>"
            f"<td>{_e(_num(turning))}</td><td>{_e(s['steps'])}</td><td>{_e(_num(s['wall_s']))}</td>"
            f"<td>{_e(_num(1e3 * float(s['wall_s']) / steps))}</td><td>{_e(s.get('status'))}</td></tr>")
    table = ("<table><tr><th>controller</th><th>safe</th><th>min h</th><th>reached</th>"
             "<th>final distance</th>"
             "<th>max |u|</th><th>mean |Δu| per step (smoothness of input)</th><th>total path length</th>"
             "<th>total turning [rad] (smoothness of path)</th><th>steps</th><th>wall [s]</th>"
             "<th>ms per step</th><th>stop status</th></tr>" + "".join(rows) + "</table>") if rows else (
        "<p>The model names no controllers in [simulation] controllers: nothing simulated.</p>")
    body = ""
    if planes:
        body += f'<div class="row">{"".join(planes)}</div>'
        if skipped:
            body += ("<p>Barriers not drawn (h is not a circle in the output plane): "
                     f"{_e(', '.join(skipped))}</p>")
    elif data.simulations:
        body += "<p>No plane plot: the subsystems do not all have two output coordinates.</p>"
    body += "".join(rest)
    return table, body


def render_html(data) -> str:
    """The full page."""
    m, check = data.model, data.check
    summ = check.summary
    counts = ", ".join(f"{k}: {v}" for k, v in summ.items())
    failing = [c.id for c in check.conditions if c.status == "falsified"]
    inconc = [c.id for c in check.conditions if c.status == "inconclusive"]
    headline = (f"<p><b>{len(check.conditions)} conditions</b> — {_e(counts)}; "
                f"exit code {check.exit_code}.</p>"
                + (f"<p class=\"falsified\">Falsified: {_e(', '.join(failing))}</p>" if failing else "")
                + (f"<p class=\"inconclusive\">Inconclusive: {_e(', '.join(inconc))}</p>" if inconc else ""))
    legend = "".join(f'<li><span class="{k}">{k}</span>: {_e(v)}</li>' for k, v in _MEANING.items())
    ctable, cbody = _controllers(data)
    vers = "".join(f"<tr><td>{_e(k)}</td><td>{_e(v)}</td></tr>" for k, v in data.versions.items())
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>certify report: {_e(m.name)}</title>
<style>{_CSS}</style></head><body>
<h1>certify report: {_e(m.name)}</h1><p>{_e(m.title)}</p>
{headline}<ul>{legend}</ul>
<h2 id="verdicts">Verdicts</h2>
<table id="verdict-table"><thead><tr><th>condition</th><th>paper reference</th><th>status</th>
<th>evidence</th><th>worst margin</th></tr></thead><tbody>
{_verdict_rows(check)}
</tbody></table>
<h2>Falsified and inconclusive conditions</h2>
{_condition_sections(data)}
<h2>Small-gain certificate</h2>
{_small_gain(check)}
<h2>DSCP curve r(δ)</h2>
{_dscp(check)}
<h2>Margins over the samples</h2>
<p>Fresh histories drawn for this page (stream <code>seed, id/report</code>), at most
{min(data.settings.samples, 2000)} per condition; margins normalised by the size of the terms involved.</p>
{_histograms(data)}
<h2>Closed loop</h2>
{ctable}
{cbody}
<h2>Reproduce</h2>
<p>Seed: <b>{data.settings.seed}</b>; samples per condition: <b>{data.settings.samples}</b>.</p>
<pre>{_e(data.command)}</pre>
<table><tr><th>package</th><th>version</th></tr>{vers}</table>
<h2>Model file</h2>
<pre>{_e(m.text)}</pre>
</body></html>
"""


def render_markdown(data) -> str:
    """``summary.md``: verdict table and headline numbers."""
    check = data.check

    def cell(x: Any) -> str:
        return str(x).replace("|", "\\|").replace("\n", " ")

    lines = [f"# certify report: {data.model.name}", "", cell(data.model.title), "",
             "Conditions: " + ", ".join(f"{k} {v}" for k, v in check.summary.items())
             + f" (exit code {check.exit_code}); seed {data.settings.seed}, samples {data.settings.samples}.",
             "", "| condition | paper reference | status | worst margin | message |", "|---|---|---|---|---|"]
    for c in check.conditions:
        lines.append(f"| {cell(c.id)} | {cell(c.ref)} | **{c.status}** | {_num(c.worst_margin)} | "
                     f"{cell(c.message)} |")
    if data.simulations:
        lines += ["", "| controller | safe | min h | reached | max input | steps | wall [s] | ms/step |",
                  "|---|---|---|---|---|---|---|---|"]
        for sim in data.simulations:
            s = sim.summary()
            ms = 1e3 * float(s["wall_s"]) / max(int(s["steps"]), 1)
            lines.append(f"| {s['controller']} | {s['safe']} | {_num(s['min_h'])} | {s['reached']} | "
                         f"{_num(s['max_input'])} | {s['steps']} | {_num(s['wall_s'])} | {_num(ms)} |")
    lines += ["", "Reproduce:", "", "```", data.command, "```", ""]
    return "\n".join(lines)
