"""The top of the report and its evidence: theorem verdicts, findings, the compact verdict
table and the counterexample cards.

* :func:`theorem_section` — one row per theorem of the paper
  (:mod:`certify.report.theorems`), the conditions that sink it linked to their cards;
* :func:`findings_section` — cause and fix per finding kind (:mod:`certify.report.findings`);
* :func:`verdict_rows` — one row of key figures per condition (samples, worst margin, where,
  method, proof size), the checker's long message folded in ``<details>``;
* :func:`counterexample_cards` — per falsified/inconclusive condition: the figures, the
  history of the failing subsystem's states only, its point values and features as tables;
* :func:`spectrum_section`, :func:`margin_section` (and their ``*_markdown``) — the
  linearization's spectrum and the ``[margin]`` bracket (:mod:`certify.report.spectrum_section`;
  empty for a model without a linearization or without a ``[margin]`` table).

One sign convention throughout, DSCP included: a margin < 0 means the paper's inequality is
violated.  DSCP's own quantity, the min-norm effort r_i, is labelled as an effort.
"""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from typing import Any

from certify.conditions.base import STATUSES
from certify.report import plots
from certify.report.figures import Draw, now
from certify.report.findings import Finding
from certify.report.fmt import num, tidy, vector
from certify.report.spectrum_section import (
    margin_markdown,
    margin_section,
    spectrum_markdown,
    spectrum_section,
)
from certify.report.theorems import TheoremVerdict

__all__ = [
    "VERDICT_CLASS",
    "counterexample_cards",
    "findings_markdown",
    "findings_section",
    "key_figures",
    "margin_markdown",
    "margin_section",
    "spectrum_markdown",
    "spectrum_section",
    "theorem_markdown",
    "theorem_section",
    "verdict_rows",
]

#: the CSS class of a theorem verdict (the colours of the condition verdicts)
VERDICT_CLASS = {"supported (proved)": "proved", "supported on samples": "passed",
                 "not supported": "falsified", "undecided": "inconclusive", "not applicable": "na"}
#: a card lists at most this many features in its table (result.json has all)
CARD_FEATURES = 24
#: a card draws at most this many states (those deviating most; a network-wide history can be long)
CEX_STATES = 24
_PROVERS = {"interval_emptiness": "arb cover: set empty", "interval_cover": "arb interval cover",
            "sos": "SOS Gram matrices", "lifted": "SOS, lifted"}


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _link(cid: str, linked: set[str]) -> str:
    return f'<a href="#c-{_e(cid)}">{_e(cid)}</a>' if cid in linked else _e(cid)


def _ids(ids: Sequence[str], linked: set[str], cap: int = 12) -> str:
    more = f" … and {len(ids) - cap} more" if len(ids) > cap else ""
    return ", ".join(_link(i, linked) for i in ids[:cap]) + more


# --------------------------------------------------------------------------- theorems
def theorem_section(verdicts: Sequence[TheoremVerdict], linked: set[str]) -> str:
    """The first section of the page: what each theorem gets from this model."""
    rows = []
    for v in verdicts:
        t = v.theorem
        counts = ", ".join(f"{v.counts[s]} {s}" for s in STATUSES if v.counts.get(s)) or "no condition"
        why = []
        if v.falsified:
            why.append(f"falsified: {_ids(v.falsified, linked)}")
        if v.inconclusive:
            why.append(f"inconclusive: {_ids(v.inconclusive, linked)}")
        if v.missing:
            why.append(f"no condition of: {_e(', '.join(v.missing))}")
        if v.from_assumed:
            why.append(f"(of these, {len(v.from_assumed)} are hypotheses {_e(t.name)} takes from the "
                       "MCLF/MCBF definitions)")
        rows.append(f'<tr id="{_e(t.key)}"><td><b>{_e(t.name)}</b><br><small>{_e(t.claim)}</small></td>'
                    f"<td><small>{_e(t.hypotheses)}</small></td>"
                    f'<td class="{VERDICT_CLASS[v.verdict]}"><b>{_e(v.verdict)}</b></td>'
                    f"<td>{_e(counts)}</td><td>{'<br>'.join(why) or '—'}</td></tr>")
    notes = "".join(f"<li>{_e(v.theorem.name)}: {_e(v.theorem.unchecked)}</li>" for v in verdicts
                    if v.theorem.unchecked and v.verdict != "not applicable")
    return ('<section class="top" id="theorems"><h2>What the paper\'s theorems get from this model</h2>'
            '<table id="theorem-table"><thead><tr><th>theorem</th><th>its hypotheses</th><th>verdict</th>'
            "<th>conditions</th><th>why</th></tr></thead><tbody>" + "".join(rows) + "</tbody></table>"
            "<p><small>supported (proved): every hypothesis has a re-checkable certificate; on samples: "
            "some rest on a stated sample and search; not supported: a hypothesis is falsified; "
            "undecided: none falsified, some inconclusive or missing. Not a condition here:</small></p>"
            f"<ul><small>{notes}</small></ul></section>")


def theorem_markdown(verdicts: Sequence[TheoremVerdict]) -> list[str]:
    """The theorem table of ``summary.md``."""
    lines = ["| theorem | hypotheses | verdict | failing conditions |", "|---|---|---|---|"]
    for v in verdicts:
        bad = ", ".join(list(v.falsified[:12]) + list(v.inconclusive[:12])) or "—"
        lines.append(f"| {v.theorem.name}: {v.theorem.claim} | {v.theorem.hypotheses} | **{v.verdict}** | "
                     f"{bad} |")
    return lines


# --------------------------------------------------------------------------- findings
def findings_section(found: Sequence[Finding], linked: set[str]) -> str:
    """Cause and fix per finding kind, generated from the evidence."""
    if not found:
        return ('<section class="top" id="findings"><h2>Findings</h2><p>No condition is falsified, and '
                "no passed condition carries a note.</p></section>")
    items = []
    for f in found:
        tag = "" if f.specific else " <small>(generic: no specific cause follows from the evidence)</small>"
        note = " <small>(a note on a condition that holds)</small>" if f.status != "falsified" else ""
        cls = "finding" if f.status == "falsified" else "finding note"
        items.append(f'<div class="{cls}" id="f-{_e(f.key)}"><p><b>{_e(f.kind)}</b>'
                     f"{note}{tag}: {_ids(f.ids, linked)}</p><p><b>Cause.</b> {_e(f.cause)}</p>"
                     f"<p><b>Fix.</b> {_e(f.fix)}</p></div>")
    return ('<section class="top" id="findings"><h2>Findings: causes and fixes</h2><p><small>Written from '
            "the evidence the checker produced (the model's terms evaluated at each counterexample), not "
            "from the model file's comments.</small></p>" + "".join(items) + "</section>")


def findings_markdown(found: Sequence[Finding]) -> list[str]:
    """The findings of ``summary.md``: one item per finding kind."""
    out = []
    for f in found:
        ids = ", ".join(f.ids[:12]) + (f" … and {len(f.ids) - 12} more" if len(f.ids) > 12 else "")
        out += [f"- **{f.kind}** ({ids}): {f.cause}", f"  *Fix:* {f.fix}"]
    return out or ["No condition is falsified."]


# --------------------------------------------------------------------------- key figures
def _own_states(c, model) -> tuple[str, ...]:
    """The states of the subsystem a condition is about (all states for network conditions)."""
    if model is None:
        return ()
    try:
        if c.subject_kind == "barrier":
            return model.subsystem(model.barrier(c.subject).subsystem).states
        if c.subject_kind == "subsystem" and c.subject:
            return model.subsystem(c.subject).states
    except (KeyError, ValueError):
        return ()
    return tuple(model.states)


def key_figures(c, model=None) -> dict[str, str]:
    """Samples, worst margin, where, method and proof size of one condition, as short words."""
    ev = dict(c.evidence)
    proof = ev.get("proof") if isinstance(ev.get("proof"), Mapping) else None
    cert = ev.get("certificate") if isinstance(ev.get("certificate"), Mapping) else None
    where, method, size = "—", "—", "—"
    if c.counterexample is not None:
        where = f'<a href="#c-{_e(c.id)}">its history ↓</a>'
    elif isinstance(ev.get("worst_current_state"), list) and model is not None:
        own = set(_own_states(c, model))
        vals = {s: v for s, v in zip(model.states, ev["worst_current_state"]) if s in own}
        where = _e(vector(vals, digits=3))
    if proof is not None:
        method = _PROVERS.get(str(proof.get("method")), str(proof.get("method", "proof")))
        method += ", re-verified" if proof.get("reverified") else ""
        cover = proof.get("cover") if isinstance(proof.get("cover"), Mapping) else {}
        if cover:
            leaves = int(cover.get("leaves_certified", 0)) + int(cover.get("leaves_outside", 0))
            size = f"{leaves} leaves"
    elif cert is not None:
        method = f"exact rational ζ ({cert.get('method', 'exact')})" if cert.get("zeta") else str(
            cert.get("kind", "certificate"))
        size = f"ζ ∈ ℚ^{cert['p']}" if cert.get("p") and cert.get("zeta") else "—"
    elif c.status == "falsified":
        method = "re-evaluated history" if c.counterexample is not None else "exact argument"
    elif c.status == "passed":
        parts = [f"{num(ev.get('samples', c.samples))} samples"]
        searches = ev.get("search_results", ev.get("search_starts"))
        if searches:
            parts.append(f"{num(searches)} searches")
        if ev.get("samples_per_shell"):
            parts = [f"{num(ev['samples_per_shell'])} per shell × {len(ev.get('deltas', []))} shells"]
        method = " + ".join(parts)
    # DSCP's worst margin is −sup r_i at the smallest shell, ≤ 0 even when it passes: shown as the
    # effort it is, so that a negative number on the page always means a violation
    worst = (f"effort {num(-c.worst_margin)}" if c.kind == "dscp" and c.worst_margin is not None
             else num(c.worst_margin))
    return {"samples": num(c.samples) if c.samples else "—", "worst": _e(worst), "where": where,
            "method": _e(method), "size": _e(size)}


def _message(c) -> str:
    """The checker's message, vectors formatted; a proof's superseded sampling remark apart."""
    msg = tidy(c.message)
    if c.status == "proved" and "; sampling: " in msg:
        main, rest = msg.split("; sampling: ", 1)
        return (f"{_e(main)}<br><small>What sampling alone found, before the proof settled it: "
                f"{_e(rest)}</small>")
    return _e(msg)


def verdict_rows(conditions: Sequence[Any], model, linked: set[str]) -> str:
    """One row of key figures per condition; the message folded."""
    rows = []
    for c in conditions:
        k = key_figures(c, model)
        rows.append(f'<tr class="{_e(c.status)}"><td>{_link(c.id, linked)}</td><td>{_e(c.ref)}</td>'
                    f"<td><b>{_e(c.status)}</b></td><td>{k['samples']}</td><td>{k['worst']}</td>"
                    f"<td>{k['where']}</td><td>{k['method']}</td><td>{k['size']}</td>"
                    f"<td><details><summary>why</summary>{_message(c)}</details></td></tr>")
    return "\n".join(rows)


VERDICT_HEAD = ("<thead><tr><th>condition</th><th>paper</th><th>status</th><th>samples</th>"
                "<th>worst margin (&lt; 0 = violated)</th><th>where: φ(0)</th><th>method</th>"
                "<th>proof size</th>"
                "<th>checker's words</th></tr></thead>")


# --------------------------------------------------------------------------- counterexamples
def _points_table(ce, own: Sequence[str]) -> str:
    """Point values at the feature instants, the failing subsystem's states as rows."""
    instants = sorted(ce.points, key=lambda k: float(k))
    if not instants:
        return ""
    names = [s for s in own if any(s in ce.points[i] for i in instants)]
    if not names:
        return ""
    head = "".join(f"<th>φ({_e(num(float(i)))})</th>" for i in instants)
    body = "".join(f"<tr><td>{_e(s)}</td>"
                   + "".join(f"<td>{_e(num(ce.points[i].get(s)))}</td>" for i in instants) + "</tr>"
                   for s in names)
    return f'<table class="small"><tr><th>state</th>{head}</tr>{body}</table>'


def _features_table(ce) -> str:
    items = list(ce.features.items())
    rows = "".join(f"<tr><td>{_e(k)}</td><td>{_e(num(v))}</td></tr>" for k, v in items[:CARD_FEATURES])
    more = (f"<p><small>… and {len(items) - CARD_FEATURES} more features (result.json).</small></p>"
            if len(items) > CARD_FEATURES else "")
    return (f'<details><summary>its {len(items)} features</summary><table class="small"><tr><th>feature</th>'
            f"<th>value</th></tr>{rows}</table>{more}</details>")


def _figures(c) -> str:
    """The numbers of a card: the re-evaluated margin, DSCP's effort beside its ε."""
    ce = c.counterexample
    rows = [("re-evaluated margin (< 0 = violated)", num(ce.reevaluated_margin))]
    if c.kind == "dscp":
        eps = dict(ce.extra).get("epsilon")
        rows.insert(0, ("min-norm effort r_i at this history", num(ce.margin)))
        if eps is not None:
            rows.insert(1, ("ε it must stay below", num(eps)))
    cells = "".join(f"<tr><th>{_e(a)}</th><td>{_e(b)}</td></tr>" for a, b in rows)
    return f'<table class="small">{cells}</table>'


def _subject_subsystem(c, model) -> str:
    if c.subject_kind == "barrier" and model is not None:
        return f"subsystem {model.barrier(c.subject).subsystem}"
    return f"subsystem {c.subject}" if c.subject else "the network"


def _deviation(c, model, states: dict) -> tuple[dict, dict, str]:
    """DSCP's histories live in a shell ‖φ − x*‖ ≤ δ: drawn as the deviation from x*."""
    eq: dict[str, float] = {}
    if c.kind == "dscp" and model is not None:
        for sub in model.subsystems:
            eq.update({s: float(model.numeric(e)) for s, e in zip(sub.states, sub.equilibrium)})
    if not eq:
        return states, {}, "φ(θ)"
    shift = {k: eq.get(k, 0.0) for k in states}
    return ({k: [float(x) - shift[k] for x in v] for k, v in states.items()}, shift, "φ(θ) − x*")


def _card(c, model, units: Mapping[str, str], finding: Finding | None, first: bool, draw: Draw) -> str:
    ce = c.counterexample
    out = [f'<section id="c-{_e(c.id)}" class="card"><h3 class="{_e(c.status)}">{_e(c.id)} — {_e(c.status)} '
           f"<small>({_e(c.ref)})</small></h3>"]
    if finding is not None:
        cause = finding.cause_of(c.id)
        label = "Cause" if first or cause != finding.cause else "Same cause as"
        text = cause if label == "Cause" else finding.ids[0]
        out.append(f'<p><small><a href="#f-{_e(finding.key)}">{label}</a>: {_e(text)}</small></p>')
    if ce is not None:
        own = _own_states(c, model) or tuple(ce.states)
        states = {k: v for k, v in ce.states.items() if k in own} or dict(ce.states)
        if len(states) > CEX_STATES:
            keep = sorted(states, key=lambda k: -max((abs(float(x)) for x in states[k]), default=0.0))
            states = {k: states[k] for k in states if k in set(keep[:CEX_STATES])}
        states, shift, ylabel = _deviation(c, model, states)
        points = {float(t): {k: v - shift.get(k, 0.0) for k, v in p.items() if k in states}
                  for t, p in ce.points.items()}
        drawn = "" if len(states) == len(ce.states) else (
            f" The {len(states)} states of {_subject_subsystem(c, model)} (of {len(ce.states)}; all in "
            "result.json).")
        svg = draw(plots.counterexample_plot, ce.theta, states, c.id, units, points=points, ylabel=ylabel)
        out.append(f'<div class="row">{_figures(c)}{_points_table(ce, list(states))}</div>')
        out.append(f"<figure>{svg}<figcaption>{ylabel} on θ ∈ [−Δ, 0]; dots: the point values the "
                   f"features read.{_e(drawn)}</figcaption></figure>")
        out.append(_features_table(ce))
    elif c.status == "falsified":
        out.append("<p>No history: the checker decided it by an exact argument.</p>")
    out.append(f"<details><summary>the checker's words</summary><p>{_message(c)}</p></details></section>")
    return "".join(out)


def counterexample_cards(conditions: Sequence[Any], model, found: Sequence[Finding], draw: Draw = now) -> str:
    """Cards of the conditions given, side by side per condition kind (figures drawn by ``draw``)."""
    by_id = {i: f for f in found for i in f.ids}
    units = _units(model)
    groups: dict[str, list[str]] = {}
    seen: set[str] = set()
    for c in conditions:
        f = by_id.get(c.id)
        first = f is not None and f.key not in seen
        if f is not None:
            seen.add(f.key)
        groups.setdefault(c.kind, []).append(_card(c, model, units, f, first, draw))
    return "".join(f'<div class="cards">{"".join(cards)}</div>' for cards in groups.values())


def _units(model) -> dict[str, str]:
    """State → unit where the model gives one (an optional ``units`` mapping per subsystem)."""
    out: dict[str, str] = {}
    for sub in getattr(model, "subsystems", ()):
        out.update(dict(getattr(sub, "units", None) or {}))
    return out
