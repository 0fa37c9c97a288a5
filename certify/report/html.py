"""The report page (``index.html``) and ``summary.md``.

The page is self-contained: plots are inline SVG, the style is inline, there is no
script and nothing is fetched.  Every model-derived string goes through
:func:`html.escape`.  Verdict words are DESIGN.md §2's (proved / passed / falsified /
inconclusive), shown exactly as the checker returned them.

In the order a reviewer reads it: the verdict per theorem of the paper and the findings
(cause and fix, from the evidence) first (:mod:`certify.report.sections`), then the key
figures of every condition, a card per falsified or inconclusive condition, the
small-gain certificates, the DSCP curves on one axes, margin histograms only where the
margins vary, and the closed-loop runs with the simulator's diagnosis per subsystem.
Long text (the checker's messages, features, the model file) is folded in ``<details>``.

Large models (families of thousands of subsystems) keep the page small and complete in
what matters: above :data:`~certify.report.limits.MAX_TABLE_ROWS` conditions the
verdict table summarises per condition kind (counts per verdict, worst margin and where)
and lists every condition not proved or passed individually, falsified first, up to
:data:`LIST_CAP` ("and K more" beyond, result.json has every one); above
:data:`MAX_CURVES` subsystems the closed-loop plots draw a band over all of them and the
:data:`WORST_SHOWN` worst individually, and say so.  Smaller models get the table and
plots they always had.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from certify.conditions.base import STATUSES
from certify.report import plots
from certify.report.closed_loop import MAX_CURVES, WORST_SHOWN, closed_loop
from certify.report.compare import before_after_markdown, before_after_section
from certify.report.figures import Draw, now
from certify.report.fmt import capped as _capped
from certify.report.fmt import esc as _e
from certify.report.fmt import fig as _fig
from certify.report.fmt import page_num as _num
from certify.report.fmt import tidy
from certify.report.limits import MAX_TABLE_ROWS
from certify.report.sections import (
    VERDICT_HEAD,
    counterexample_cards,
    findings_markdown,
    findings_section,
    margin_markdown,
    margin_section,
    spectrum_markdown,
    spectrum_section,
    theorem_markdown,
    theorem_section,
    verdict_rows,
)

__all__ = ["LIST_CAP", "MAX_CURVES", "SECTION_CAP", "WORST_SHOWN", "figures_ahead", "render_html",
           "render_markdown"]

#: above MAX_TABLE_ROWS conditions: at most this many conditions not proved or passed listed
#: individually (falsified first), and this many of them with a section of their own
LIST_CAP = 100
SECTION_CAP = 20
#: at most this many ids in the headline's falsified/inconclusive lines
HEADLINE_CAP = 20
#: above this many DSCP conditions, one envelope figure instead of one figure each
DSCP_FIGURES = 12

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
figcaption{font-size:85%;color:#444;max-width:600px}.na{background:#eee}
.cards{display:flex;flex-wrap:wrap;gap:.8em}.card{flex:1 1 520px;max-width:650px;border:1px solid #ddd;
padding:0 .5em}.card h3{margin:.3em 0;font-size:100%}table.small td,table.small th{font-size:80%}
.finding{border-left:5px solid #e07070;padding:0 .6em;margin:.5em 0}.finding.note{border-color:#d8b830}
.finding p{margin:.15em 0}details summary{cursor:pointer;color:#345}
#verdict-table td{white-space:nowrap}#verdict-table td:last-child{white-space:normal}
.card .row{align-items:flex-start;gap:.6em}.card figure{margin:.2em 0}
.card details{display:inline-block;vertical-align:top;margin:0 1.2em .3em 0}.card p{margin:.3em 0}
"""


def _many(check) -> bool:
    return len(check.conditions) > MAX_TABLE_ROWS


def _not_ok(check) -> list:
    """The conditions not proved or passed: falsified first, then inconclusive, in model order."""
    return _not_ok_of(check.conditions)


def _not_ok_of(conds) -> list:
    return ([c for c in conds if c.status == "falsified"]
            + [c for c in conds if c.status == "inconclusive"])


def _kinds(check) -> dict[str, dict[str, Any]]:
    """Per condition kind: ref, count, counts per verdict, worst margin and the id where it is."""
    kinds: dict[str, dict[str, Any]] = {}
    for c in check.conditions:
        k = kinds.setdefault(c.kind, {"ref": c.ref, "n": 0, "worst": None, "where": None,
                                      **{s: 0 for s in STATUSES}})
        k["n"] += 1
        k[c.status] += 1
        w = c.worst_margin
        if w is not None and not math.isnan(w) and (k["worst"] is None or w < k["worst"]):
            k["worst"], k["where"] = w, c.id
    return kinds


def _kind_table(check) -> str:
    rows = []
    for kind, k in _kinds(check).items():
        cells = "".join(f'<td class="{s}">{k[s]}</td>' if k[s] else "<td>0</td>" for s in STATUSES)
        where = _e(k["where"]) if k["where"] else "—"
        rows.append(f"<tr><td>{_e(kind)}</td><td>{_e(k['ref'])}</td><td>{k['n']}</td>{cells}"
                    f"<td>{_e(_num(k['worst']))}</td><td>{where}</td></tr>")
    head = "".join(f"<th>{s}</th>" for s in STATUSES)
    return (f'<table id="kind-table"><thead><tr><th>kind</th><th>paper reference</th><th>conditions</th>'
            f"{head}<th>worst margin</th><th>where</th></tr></thead><tbody>\n" + "\n".join(rows)
            + "\n</tbody></table>")


def _checker_note(check) -> str:
    """Which checker decided what (models with families: ``check_local_report``'s block)."""
    ch = dict(check.extra).get("checker")
    if not isinstance(ch, dict) or not ch.get("local"):
        return ""
    local = [k for k in ch["local"] if k != "mclf.small_gain"]
    note = (f"<p>Checked as <code>certify check</code> checks a model with families, locally "
            f"({_e(ch.get('local_conditions'))} conditions): {_e(', '.join(local))} from each "
            "subsystem's neighbourhood (<code>--samples</code> histories per neighbourhood and "
            "condition)" + (", mclf.small_gain exactly on the sparse gain matrix"
                            if "mclf.small_gain" in ch["local"] else ""))
    if ch.get("delegated_conditions"):
        note += f", {_e(ch['delegated_conditions'])} by the full checker"
    if ch.get("not_checked"):
        note += f"; not checked: {_e(_capped(list(ch['not_checked']), HEADLINE_CAP))}"
    return note + ".</p>\n"


def _shown(check) -> list:
    """The conditions that get a card: every one not proved or passed, or (many conditions) the
    first :data:`SECTION_CAP` of them, falsified first."""
    if _many(check):
        return _not_ok(check)[:SECTION_CAP]
    return [c for c in check.conditions if c.status in ("falsified", "inconclusive")]


def _linked(check) -> set[str]:
    return {c.id for c in _shown(check)}


def _verdicts(data) -> str:
    """The verdict table: every condition, or (many conditions) a summary per kind and the rest."""
    check, model = data.check, data.model
    linked = _linked(check)
    note = _checker_note(check)
    if not _many(check):
        return note + (f'<table id="verdict-table">{VERDICT_HEAD}<tbody>\n'
                       f"{verdict_rows(check.conditions, model, linked)}\n</tbody></table>")
    n = len(check.conditions)
    bad = _not_ok(check)
    out = [note + f"<p>{n} conditions, summarised per condition kind (more than {MAX_TABLE_ROWS}); the "
           "worst margin is the smallest over the kind's conditions. <code>result.json</code> has "
           "every condition with its evidence.</p>", _kind_table(check)]
    if not bad:
        out.append(f"<p>Every one of the {n} conditions is proved or passed.</p>")
        return "\n".join(out)
    nf = sum(1 for c in bad if c.status == "falsified")
    out.append(f"<h3>The {len(bad)} conditions not proved or passed ({nf} falsified, {len(bad) - nf} "
               "inconclusive)</h3>")
    out.append(f'<table id="verdict-table">{VERDICT_HEAD}<tbody>\n'
               f"{verdict_rows(bad[:LIST_CAP], model, linked)}\n</tbody></table>")
    if len(bad) > LIST_CAP:
        rest = bad[LIST_CAP:]
        rf = sum(1 for c in rest if c.status == "falsified")
        out.append(f'<p class="{"falsified" if rf else "inconclusive"}">… and {len(rest)} more not '
                   f"listed here ({rf} falsified, {len(rest) - rf} inconclusive; the first: "
                   f"{_e(_capped([c.id for c in rest], 5))}): <code>result.json</code> has them "
                   "with their evidence.</p>")
    return "\n".join(out)


def _condition_sections(data, draw: Draw = now) -> str:
    out = []
    bad = _not_ok(data.check) if _many(data.check) else _shown(data.check)
    shown = _shown(data.check)
    if shown:
        out.append(counterexample_cards(shown, data.model, data.findings, draw))
    if len(bad) > len(shown):
        rest = bad[len(shown):]
        rf = sum(1 for c in rest if c.status == "falsified")
        out.append(f'<p class="{"falsified" if rf else "inconclusive"}">… and {len(rest)} more '
                   f"({rf} falsified, {len(rest) - rf} inconclusive) without a section here: "
                   f"{_e(_capped([c.id for c in rest], LIST_CAP - len(shown)))}. "
                   "<code>result.json</code> has each with its counterexample.</p>")
    return "\n".join(out) or "<p>No condition is falsified or inconclusive.</p>"


def _small_gain(check) -> str:
    """Def. 4(iii) and Def. 6(iii): ρ(M), the exact vector ζ and the folded gains, as a table."""
    out = []
    for c in check.conditions:
        if "small_gain" not in c.kind:
            continue
        ev = dict(c.evidence)
        cert = ev.get("certificate") if isinstance(ev.get("certificate"), dict) else {}
        order = list(ev.get("order", []))

        def named(vals, order=order) -> str:
            vals = list(vals)
            return _e(", ".join(f"{k}: {v}" for k, v in zip(order, vals)) if len(order) == len(vals)
                      else ", ".join(map(str, vals)))

        rows = [("spectral radius ρ(M)", _e(_num(ev.get("spectral_radius", cert.get("spectral_radius")))))]
        if cert.get("zeta"):
            rows.append(("ζ (exact, rational)", named(cert["zeta"])))
        if cert.get("rho_tilde"):
            rows.append(("ρ̃_i = ρ̄_i − γ̄_ii", named(cert["rho_tilde"])))
        for key, label in (("min_slack", "min slack of ζᵀ(I − M)"), ("method", "method"),
                           ("reading", "reading")):
            if cert.get(key) is not None:
                rows.append((label, _e(_num(cert[key]) if key == "min_slack" else cert[key])))
        if isinstance(ev.get("violation"), str):
            rows.append(("violation", _e(ev["violation"])))
        if ev.get("gains"):
            rows.append(("gains", _e(ev["gains"])))
        table = "".join(f"<tr><th>{a}</th><td>{b}</td></tr>" for a, b in rows)
        out.append(f'<div class="card"><h3 id="sg-{_e(c.id)}" class="{_e(c.status)}">{_e(c.id)}: '
                   f"{_e(c.status)} <small>({_e(c.ref)})</small></h3><table class=\"small\">{table}</table>"
                   f"<details><summary>the checker's words</summary><p>{_e(tidy(c.message))}</p></details>")
        if cert:
            out.append(f"<details><summary>the certificate (JSON)</summary><pre>"
                       f"{_e(json.dumps(cert, indent=1, default=str, ensure_ascii=False))}</pre></details>")
        out.append("</div>")
    if not out:
        return "<p>The model has no small-gain condition.</p>"
    return f'<div class="cards">{"".join(out)}</div>'


def _curve(c) -> tuple[list, list] | None:
    ev = c.evidence
    return (list(ev["deltas"]), list(ev["sup_r"])) if "deltas" in ev and "sup_r" in ev else None


def _dscp_envelope(conds, draw: Draw = now) -> str:
    """Many DSCP conditions: per δ the largest sup r_i over all of them, and the others not passed."""
    out = []
    groups: dict[tuple[float, ...], list] = {}
    lacking = []
    for c in conds:
        if _curve(c) is not None:
            groups.setdefault(tuple(float(d) for d in c.evidence["deltas"]), []).append(c)
        else:
            lacking.append(c)
    for deltas, cs in groups.items():
        r = np.array([[np.nan if v is None else float(v) for v in c.evidence["sup_r"]] for c in cs])
        # an undefined or infinite sup r anywhere makes the envelope undefined there
        bad = ~np.isfinite(r)
        with np.errstate(invalid="ignore"):
            env = np.where(bad.any(axis=0), np.nan, np.max(np.where(bad, -np.inf, r), axis=0))
        last = r[:, -1]
        worst = cs[int(np.nanargmax(np.where(np.isfinite(last), last, np.inf)))] if len(cs) else None
        counts = ", ".join(f"{s}: {sum(1 for c in cs if c.status == s)}" for s in STATUSES)
        curve = (list(deltas), [None if np.isnan(v) else float(v) for v in env])
        title = f"dscp: max over {len(cs)} subsystems"
        out.append(_fig(draw(plots.dscp_plot, {f"max over {len(cs)}": curve}, title),
                        f"{len(cs)} DSCP conditions ({counts}): for each δ the largest sup r_i over all "
                        f"of them (undefined if any is); at the smallest δ the worst is {worst.id}. "
                        "Conditions not passed are drawn one by one below."))
    extra = [c for c in _not_ok_of(conds) if _curve(c) is not None]
    if extra:
        shown = extra[:WORST_SHOWN]
        svg = draw(plots.dscp_plot, {c.id: _curve(c) for c in shown}, "dscp: conditions not passed")
        out.append(_fig(svg,
                        f"{len(shown)} DSCP conditions not passed: {', '.join(c.id for c in shown)}."))
    if len(extra) > WORST_SHOWN:
        out.append(f"<p>… and {len(extra) - WORST_SHOWN} more DSCP conditions not passed (verdict table, "
                   "result.json).</p>")
    if lacking:
        out.append(f"<p>{len(lacking)} DSCP conditions have no curve in the evidence: "
                   f"{_e(_capped([c.id for c in lacking], 10))}</p>")
    return f'<div class="row">{"".join(out)}</div>'


def _dscp(check, draw: Draw = now) -> str:
    """Every DSCP curve on one axes (Def. 5 asks each to tend to 0 as δ → 0)."""
    conds = [c for c in check.conditions if c.kind == "dscp"]
    if len(conds) > DSCP_FIGURES:
        return _dscp_envelope(conds, draw)
    curves = {c.id: _curve(c) for c in conds if _curve(c) is not None}
    out = []
    if curves:
        verdicts = ", ".join(f"{c.id} {c.status}" for c in conds if c.id in curves)
        out.append(_fig(draw(plots.dscp_plot, curves, "DSCP: sup r_i over the shell of radius δ"),
                        f"Def. 5 needs each curve to tend to 0 as δ → 0 ({verdicts}). r_i is an effort "
                        "(≥ 0), not a margin: the verdict table shows it as such."))
    for c in conds:
        if c.id not in curves:
            out.append(f"<p>{_e(c.id)}: no DSCP curve in the evidence ({_e(tidy(c.message))})</p>")
    return f'<div class="row">{"".join(out)}</div>' if out else "<p>No DSCP condition.</p>"


#: histograms of one kind share a figure, at most this many outlines in it
HISTOGRAM_CURVES = 8


def _histograms(data, draw: Draw = now) -> str:
    """One figure per condition kind whose margins vary; constant margins and notes in words."""
    figs, constant = [], {}
    by_kind: dict[str, list] = {}
    for c in data.check.conditions:
        if c.id not in data.margins:
            continue
        v = np.asarray(data.margins[c.id], dtype=float)
        f = v[np.isfinite(v)]
        if f.size and float(f.max() - f.min()) <= 1e-12 * (1.0 + abs(float(f.max()))):
            constant.setdefault((c.kind, _num(float(f.max()))), []).append((c.id, v.size))
        else:
            by_kind.setdefault(c.kind, []).append(c)
    for kind, cs in by_kind.items():
        drawn = cs[:HISTOGRAM_CURVES]
        series = {c.id: data.margins[c.id] for c in drawn}
        counts = []
        for c in drawn:
            v = np.asarray(data.margins[c.id], dtype=float)
            counts.append(f"{c.id}: {v.size} histories, NaN {int(np.sum(np.isnan(v)))}, "
                          f"+∞ {int(np.sum(np.isinf(v)))} (holds by argument), verdict {c.status}")
        more = f" … and {len(cs) - len(drawn)} more (not drawn)." if len(cs) > len(drawn) else ""
        figs.append(_fig(draw(plots.histogram_plot, series, f"{kind}: normalised margins"),
                         "; ".join(counts) + "." + more))
    lines = [f"<li>{_e(kind)} ({len(ids)}: {_e(_capped([i for i, _ in ids], 6))}): the margin is {_e(val)} "
             f"on every one of the {ids[0][1]} histories drawn — no spread to show</li>"
             for (kind, val), ids in constant.items()]
    grouped: dict[str, list[str]] = {}
    for k, v in data.margin_notes.items():
        grouped.setdefault(v, []).append(k)
    lines += [f"<li>{_e(_capped(ks, 6))}: {_e(v)}</li>" for v, ks in grouped.items()]
    return (f'<div class="row">{"".join(figs)}</div>' if figs else "") + (
        f"<p>No histogram for:</p><ul>{''.join(lines)}</ul>" if lines else "")


def _margins_intro(data) -> str:
    if data.model.families:
        return ("<p>This model has families (<code>count = N</code> tables): its report draws no margin "
                "histograms; why, per condition kind:</p>")
    return (f"<p>Fresh histories drawn for this page (stream <code>seed, id/report</code>), at most\n"
            f"{min(data.settings.samples, 2000)} per condition; margins normalised by the size of the "
            "terms involved.</p>")


def figures_ahead(data, draw: Draw) -> None:
    """Ask ``draw`` for every figure of the page (none depends on the findings: the closed-loop
    runs, the DSCP curves, the counterexample histories, the margin histograms), without
    writing the page (:meth:`certify.report.figures.FigurePool.ahead`)."""
    closed_loop(data, draw)
    _dscp(data.check, draw)
    _condition_sections(data, draw)
    _histograms(data, draw)


def render_html(data, draw: Draw = now) -> str:
    """The full page; its figures drawn by ``draw`` (:mod:`certify.report.figures`)."""
    m, check = data.model, data.check
    summ = check.summary
    counts = ", ".join(f"{k}: {v}" for k, v in summ.items())
    failing = [c.id for c in check.conditions if c.status == "falsified"]
    inconc = [c.id for c in check.conditions if c.status == "inconclusive"]
    headline = (f"<p><b>{len(check.conditions)} conditions</b> — {_e(counts)}; "
                f"exit code {check.exit_code}.</p>"
                + (f"<p class=\"falsified\">Falsified: {_e(_capped(failing, HEADLINE_CAP))}</p>"
                   if failing else "")
                + (f"<p class=\"inconclusive\">Inconclusive: {_e(_capped(inconc, HEADLINE_CAP))}</p>"
                   if inconc else ""))
    legend = " ".join(f'<span class="{k}" title="{_e(v)}">&nbsp;{k}&nbsp;</span> {_e(v)}.'
                      for k, v in _MEANING.items())
    ctable, cbody = closed_loop(data, draw)
    vers = "".join(f"<tr><td>{_e(k)}</td><td>{_e(v)}</td></tr>" for k, v in data.versions.items())
    linked = _linked(check)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>certify report: {_e(m.name)}</title>
<style>{_CSS}</style></head><body>
<h1>certify report: {_e(m.name)}</h1><p>{_e(m.title)}</p>
{theorem_section(data.theorems, linked)}
{findings_section(data.findings, linked)}
{"" if data.before is None else before_after_section(data.before, linked)}
<h2 id="verdicts">Conditions</h2>
{headline}<p><small>{legend}</small></p>
{_verdicts(data)}
<h2 id="counterexamples">Falsified and inconclusive conditions</h2>
{_condition_sections(data, draw)}
<h2 id="small-gain">Small-gain certificate</h2>
{_small_gain(check)}
<h2 id="dscp">DSCP curve r(δ)</h2>
{_dscp(check, draw)}{spectrum_section(m)}{margin_section(m)}
<h2 id="margins">Margins over the samples</h2>
{_margins_intro(data)}
{_histograms(data, draw)}
<h2 id="closed-loop">Closed loop</h2>
{ctable}
{cbody}
<h2 id="reproduce">Reproduce</h2>
<p>Seed: <b>{data.settings.seed}</b>; samples per condition: <b>{data.settings.samples}</b>.</p>
<pre>{_e(data.command)}</pre>
<details><summary>package versions</summary><table><tr><th>package</th><th>version</th></tr>{vers}</table>
</details>
<h2 id="model-file">Model file</h2>
<details><summary>{_e(m.name)}: the model file as checked</summary><pre>{_e(m.text)}</pre></details>
</body></html>
"""


def render_markdown(data) -> str:
    """``summary.md``: the theorem verdicts, the findings, the verdict table and headline numbers."""
    check = data.check

    def cell(x: Any) -> str:
        return str(x).replace("|", "\\|").replace("\n", " ")

    lines = [f"# certify report: {data.model.name}", "", cell(data.model.title), "",
             "## What the paper's theorems get from this model", "", *theorem_markdown(data.theorems), "",
             "## Findings: causes and fixes", "", *findings_markdown(data.findings), "",
             *([] if data.before is None else before_after_markdown(data.before)),
             *spectrum_markdown(data.model), *margin_markdown(data.model),
             "## Conditions", "",
             "Conditions: " + ", ".join(f"{k} {v}" for k, v in check.summary.items())
             + f" (exit code {check.exit_code}); seed {data.settings.seed}, samples {data.settings.samples}.",
             ""]
    rows = list(check.conditions)
    if _many(check):
        lines += [f"{len(rows)} conditions, summarised per condition kind (more than {MAX_TABLE_ROWS}); "
                  "result.json has every condition with its evidence.", "",
                  "| kind | paper reference | conditions | " + " | ".join(STATUSES)
                  + " | worst margin | where |", "|---" * (5 + len(STATUSES)) + "|"]
        for kind, k in _kinds(check).items():
            lines.append(f"| {cell(kind)} | {cell(k['ref'])} | {k['n']} | "
                         + " | ".join(f"**{k[s]}**" if k[s] and s in ("falsified", "inconclusive")
                                      else str(k[s]) for s in STATUSES)
                         + f" | {_num(k['worst'])} | {cell(k['where'] or '—')} |")
        rows = _not_ok(check)
        lines += ["", f"The {len(rows)} conditions not proved or passed"
                  + (f" (the first {LIST_CAP} listed, falsified first):" if len(rows) > LIST_CAP else ":")
                  if rows else "Every condition is proved or passed.", ""]
    if rows or not _many(check):
        lines += ["| condition | paper reference | status | worst margin | message |",
                  "|---|---|---|---|---|"]
    for c in rows[:LIST_CAP] if _many(check) else rows:
        lines.append(f"| {cell(c.id)} | {cell(c.ref)} | **{c.status}** | {_num(c.worst_margin)} | "
                     f"{cell(tidy(c.message))} |")
    if _many(check) and len(rows) > LIST_CAP:
        rest = rows[LIST_CAP:]
        rf = sum(1 for c in rest if c.status == "falsified")
        lines += ["", f"… and {len(rest)} more not listed ({rf} falsified, {len(rest) - rf} inconclusive; "
                  f"the first: {cell(_capped([c.id for c in rest], 5))}): result.json has them."]
    if data.simulation_skipped:
        lines += ["", f"Closed loop not simulated: {cell(data.simulation_skipped)}."]
    if data.simulations:
        lines += ["", "| controller | safe | min h | reached | max input | steps | wall [s] | ms/step "
                  "| at half the step |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for sim in data.simulations:
            s = sim.summary()
            ms = 1e3 * float(s["wall_s"]) / max(int(s["steps"]), 1)
            sc = s.get("step_check")
            half = ("not made" if not sc or not sc.get("made", True) else
                    f"resolved, state change ≤ {_num(sc['state_change'])}" if sc["resolved"]
                    else "**not resolved**: " + cell(sc["findings"][0]))
            lines.append(f"| {s['controller']} | {s['safe']} | {_num(s['min_h'])} | {s['reached']} | "
                         f"{_num(s['max_input'])} | {s['steps']} | {_num(s['wall_s'])} | {_num(ms)} "
                         f"| {half} |")
    lines += ["", "Reproduce:", "", "```", data.command, "```", ""]
    return "\n".join(lines)
