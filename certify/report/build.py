"""The report: :func:`write_report` (``certify.write_report``, ``certify report``).

Checks the model with the checker ``certify check`` uses for it (:func:`certify.check`),
simulates the closed loop under every controller in the model's ``[simulation]
controllers`` and writes to a directory (``certify report``: ``./certify-report/<model name>/``):

* ``index.html`` — one self-contained page (inline SVG, no scripts, no fetches),
* ``result.json`` — the ``certify-result/1`` document plus a ``simulations`` list, the verdict
  per theorem (``theorems``, :mod:`certify.report.theorems`) and the findings (``findings``:
  cause and fix per failing kind, :mod:`certify.report.findings`),
* ``summary.md`` — the theorem verdicts, the findings, the verdict table and headline numbers.

Models with families (``count = N`` tables) are checked locally, as by ``certify check``
(:func:`certify.conditions.distributed.check_local_report`, ``--workers``/``--scheduler``
as there): same seed ⇒ the same conditions as ``certify check --json``.  Their pages
summarise the conditions per kind above :data:`~certify.report.limits.MAX_TABLE_ROWS`
conditions (result.json keeps every one) and have no margin histograms
(:func:`margin_samples`).  The reference simulator evaluates a family's alike subsystems
stacked, so its cost grows as N (ring, none + sontag, 1000 steps: ≈ 17 s at N = 1000,
≈ 2¼ min at N = 10⁴ on 2 cores, most of it deriving and integrating under sontag), and
``--simulate auto`` skips the simulations of family models with more than
:data:`SIMULATE_AUTO_MAX_SUBSYSTEMS` subsystems — beyond it they would take longer than the
local check — and the page and result.json (``simulations_skipped``) say so;
``--simulate yes`` runs them anyway.

With ``jobs ≥ 2`` the page's figures are drawn by forked worker processes while this process
writes the findings and the page around them (:class:`~certify.report.figures.FigurePool`), and
each simulation's figures by the check's worker that ran it, right after it
(:func:`~certify.report.closed_loop.simulate_and_draw`): the same bytes as ``jobs = 1``, where
everything is drawn here.

Without a model the paper's robots example shipped in the package (``certify/data/robots.toml``,
:func:`default_model_path`) is used.  Same seed ⇒ same ``result.json`` except the timing fields
(``wall_s``, and ``timing`` for family models).
"""

from __future__ import annotations

import importlib.metadata
import importlib.resources
import os
import platform
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from certify import __version__
from certify import _json as strict_json
from certify._api import check as run_check
from certify._public import need_instance, need_path
from certify.conditions.base import CheckReport, CheckSettings, _jsonable, histogram_margins
from certify.conditions.catalogue import model_condition_ids
from certify.conditions.distributed import _condition_ids
from certify.conditions.local import LOCAL_KINDS
from certify.conditions.registry import check_with_histograms, conditions_for
from certify.errors import UsageError
from certify.model.loader import load_model
from certify.model.system import Model
from certify.report.closed_loop import ControllerPart, run_checked, simulate_and_draw
from certify.report.compare import Comparison, compare, parameter_values
from certify.report.document import read_check
from certify.report.figures import FigurePool, rc_state
from certify.report.findings import Finding, findings
from certify.report.html import figures_ahead, render_html, render_markdown
from certify.report.theorems import TheoremVerdict, theorem_verdicts

__all__ = ["SIMULATE_AUTO_MAX_SUBSYSTEMS", "ReportData", "build_report", "check_for_report",
           "default_model_path", "margin_samples", "result_document", "simulation_skip_reason", "versions",
           "write_report"]

#: packages whose versions the page records
VERSION_PACKAGES = ("certify", "numpy", "scipy", "sympy", "cvxpy", "osqp", "clarabel", "scs",
                    "python-flint", "mpmath", "matplotlib")
#: at most this many fresh histories per condition for the margin histograms
HISTOGRAM_SAMPLES = 2000
#: ``--simulate auto`` simulates a family model only up to this many subsystems.  The reference
#: simulator's cost grows as N (ring, 1000 steps, 2 cores: none 0.4 + 2.8 s, sontag 3.9 + 9.4 s
#: setup + integration at N = 1000; none 20 s, sontag 115 s in all at N = 10⁴): up to 2000 the
#: report's simulations take about as long as its local check
SIMULATE_AUTO_MAX_SUBSYSTEMS = 2000


@dataclass
class ReportData:
    """Everything the page is made of."""

    model: Any
    check: CheckReport
    simulations: list[Any]
    settings: CheckSettings
    command: str
    margins: dict[str, np.ndarray] = field(default_factory=dict)
    margin_notes: dict[str, str] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    #: why the model's controllers were not simulated (``None``: every one was)
    simulation_skipped: str | None = None
    #: wall seconds per stage (check, simulations, histograms, rendering): the page only
    timings: dict[str, float] = field(default_factory=dict)
    #: the verdict per theorem of the paper (:mod:`certify.report.theorems`)
    theorems: list[TheoremVerdict] = field(default_factory=list)
    #: causes and fixes generated from the evidence (:mod:`certify.report.findings`)
    findings: list[Finding] = field(default_factory=list)
    #: the check of the model this one was repaired from (:mod:`certify.report.compare`)
    before: Comparison | None = None
    #: the closed-loop section's part of each run, drawn where the run was (parallel to
    #: ``simulations``; empty: drawn with the page, :mod:`certify.report.closed_loop`)
    closed_loop: list[ControllerPart] = field(default_factory=list)


def default_model_path() -> Path:
    """The robots example shipped inside the package."""
    return Path(str(importlib.resources.files("certify") / "data" / "robots.toml"))


def versions() -> dict[str, str]:
    """Versions of certify, its solvers and plotting stack (``"not installed"`` if absent)."""
    out = {"python": platform.python_version()}
    for name in VERSION_PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            if name == "certify":
                out[name] = __version__
            else:
                out[name] = "not installed"
    return out


def margin_samples(model, settings: CheckSettings, check: CheckReport | None = None
                   ) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Normalised margins ``m/(1+|scale|)`` on a fresh sample per sampled condition (``check``:
    its results, so that a domain the check proved empty is not re-sampled either).

    Only conditions that expose ``domain_samples`` and ``margin`` (the barrier and sliding
    groups) can be re-sampled; the others get a note saying why there is no histogram.
    The stream is ``settings.rng(id + "/report")``: deterministic, independent of the check's.
    A condition whose domain yields no history (``{L_gB1 = 0} ∩ Int(S)`` when it is empty)
    gets a note saying so instead of a histogram.

    :func:`build_report` draws the same margins during the check instead
    (:func:`certify.conditions.registry.check_with_histograms`), each with the condition the
    check built; this function builds every condition again, for a check run elsewhere.

    Models with families get no histograms, one note per condition kind instead: their
    Lyapunov-side conditions are checked per subsystem neighbourhood, and like the full
    checker's they have no per-history margin hook; the others (barrier, sliding) are the
    full checker's whole-network conditions, which building again here would derive and
    compile a second time over the whole network (as costly as their check).
    """
    if model.families:
        return {}, _family_margin_notes(model)
    n = min(settings.samples, HISTOGRAM_SAMPLES)
    margins: dict[str, np.ndarray] = {}
    notes: dict[str, str] = {}
    results = {} if check is None else {c.id: c for c in check.conditions}
    for cond in conditions_for(model):
        m, why = histogram_margins(cond, settings, n, results.get(cond.id))
        if m is not None:
            margins[cond.id] = m
        else:
            notes[cond.id] = why
    return margins, notes


def _family_margin_notes(model) -> dict[str, str]:
    counts: dict[str, int] = {}
    for cid in _condition_ids(model):
        kind = cid.split("[", 1)[0]
        counts[kind] = counts.get(kind, 0) + 1
    notes = {}
    for kind, n in counts.items():
        label = f"{kind} ({n} condition{'s' if n != 1 else ''})"
        if kind == "mclf.small_gain":
            notes[label] = ("network-wide, decided exactly on the sparse gain matrix (no histories, "
                            "so no histogram; its evidence is in the small-gain section)")
        elif kind in LOCAL_KINDS:
            notes[label] = ("checked locally per subsystem neighbourhood; no per-history margin hook "
                            "(its evidence is the worst margin, the search and the verdict above)")
        else:
            notes[label] = ("a whole-network condition of the full checker: re-sampling it here would "
                            "derive and compile it over the whole network a second time, so a family "
                            "model's report leaves it out (its evidence is the verdict above)")
    return notes


def check_for_report(model, settings: CheckSettings, jobs: int = 1, workers: int | None = None,
                     scheduler: str | None = None) -> CheckReport:
    """The check ``certify check`` runs on ``model`` (without ``--prove``): :func:`certify.check`
    (families locally per neighbourhood)."""
    return run_check(model, settings, jobs=jobs, workers=workers, scheduler=scheduler)


def simulation_skip_reason(model, mode: str = "auto") -> str | None:
    """Why ``--simulate MODE`` does not simulate ``model`` (``None``: it does)."""
    if mode not in ("auto", "yes", "no"):
        raise UsageError(f"--simulate={mode!r} must be auto, yes or no")
    if not model.simulation.controllers or mode == "yes":
        return None
    if mode == "no":
        return "--simulate no was given"
    n = len(model.subsystems)
    if model.families and n > SIMULATE_AUTO_MAX_SUBSYSTEMS:
        return (f"the model is a family of {n} subsystems, above the "
                f"{SIMULATE_AUTO_MAX_SUBSYSTEMS} that --simulate auto simulates. The reference "
                "simulator (certify.simulate) costs O(N) per step, but at this size its runs "
                "(about 2 min per controller at N = 10⁴ under sontag) would outlast the local "
                "check; --simulate yes runs it anyway")
    return None


def result_document(check: CheckReport, simulations: Sequence[Any],
                    skipped: str | None = None, controllers: Sequence[str] = ()) -> dict[str, Any]:
    """``certify-result/1`` plus ``simulations`` (the headline fields of each run's summary).

    ``skipped``: why the ``controllers`` were not simulated (recorded as
    ``simulations_skipped``; absent when nothing was skipped).
    """
    doc = check.to_json()
    keys = ("controller", "safe", "min_h", "reached", "final_distance", "max_input", "steps", "wall_s")
    doc["simulations"] = []
    for sim in simulations:
        s = sim.summary()
        entry = {k: s[k] for k in keys}
        entry["controller_status"] = s.get("controller_status", {})
        entry["status"] = s.get("status")
        if "step_check" in s:
            sc = s["step_check"]
            entry["step_check"] = dict(sc) if not sc.get("made", True) else {
                k: sc[k] for k in ("step", "half_step", "resolved", "same_verdict", "disagreements",
                                   "state_change", "relative_change", "at_time", "where", "compared_until",
                                   "findings")}
        doc["simulations"].append(_jsonable(entry))
    if skipped is not None:
        doc["simulations_skipped"] = {"controllers": list(controllers), "reason": skipped}
    return doc


def build_report(model, out: Path, settings: CheckSettings, command: str,
                 check: CheckReport | None = None, simulations: Sequence[Any] | None = None,
                 jobs: int = 1, *, simulate: str = "auto", workers: int | None = None,
                 scheduler: str | None = None, histograms: bool = True,
                 before: tuple[str, CheckReport, Mapping[str, float] | None] | None = None) -> ReportData:
    """Check (unless ``check`` is given; :func:`check_for_report`), simulate (unless given;
    ``simulate`` as ``--simulate``, see :func:`simulation_skip_reason`) and write the three files.

    ``histograms=False`` leaves out the margin histograms (:func:`margin_samples` re-samples every
    barrier and sliding condition: a third of a report's time for the robots), and the page says so.
    ``before = (label, check, parameter values or None)``: the check of the model this one was
    repaired from, shown beside this one (:mod:`certify.report.compare`).
    """
    # (before the check: a bad --simulate must not wait for it)
    skipped = simulation_skip_reason(model, simulate) if simulations is None else None
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    fused: tuple[dict[str, np.ndarray], dict[str, str]] | None = None
    drawn: list[ControllerPart] = []
    if check is None and histograms and not model.families and workers is None and scheduler is None:
        # the check certify check runs on a model without families (certify.check's choice),
        # with each condition's histogram drawn where it was checked and, with workers, the
        # simulations run by them beside the conditions, each run's figures drawn right after it
        beside = simulations is None and skipped is None and jobs >= 2
        tasks = ([(simulate_and_draw, (name, rc_state())) for name in model.simulation.controllers]
                 if beside else [])
        check, margins_, notes_, ran = check_with_histograms(
            model, settings, min(settings.samples, HISTOGRAM_SAMPLES), jobs=jobs, tasks=tasks)
        fused = (margins_, notes_)
        if beside:
            timings["check + histograms + simulations"] = time.perf_counter() - t0
            simulations = [sim for (sim, _), _ in ran]
            drawn = [part for (_, part), _ in ran]
            for name, (_, wall) in zip(model.simulation.controllers, ran):
                timings[f"simulation {name} and its figures (in a worker, during the check)"] = wall
        else:
            timings["check + histograms"] = time.perf_counter() - t0
    elif check is None:
        check = check_for_report(model, settings, jobs=jobs, workers=workers, scheduler=scheduler)
        timings["check"] = time.perf_counter() - t0
    if simulations is None:
        simulations = []
        if skipped is None:
            for name in model.simulation.controllers:
                t1 = time.perf_counter()
                simulations.append(run_checked(model, name))
                timings[f"simulation {name}"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    if fused is not None:
        margins, notes = fused
    elif histograms:
        margins, notes = margin_samples(model, settings, check)
        timings["histograms"] = time.perf_counter() - t1
    else:
        margins, notes = {}, {"every condition": "histograms were not requested (histograms=False)"}
    out.mkdir(parents=True, exist_ok=True)
    data = ReportData(model, check, list(simulations), settings, command, margins, notes, versions(),
                      simulation_skipped=skipped, timings=timings, closed_loop=drawn)
    with FigurePool(jobs) as figures:
        t1 = time.perf_counter()
        # the workers start on the page's figures (none needs the findings) while this
        # process writes the findings
        figures.ahead(lambda draw: figures_ahead(data, draw))
        data.theorems = theorem_verdicts(check.conditions)
        data.findings = findings(check.conditions, model)
        if before is not None:
            data.before = compare(before[1], check, before[0], before[2], parameter_values(model))
        timings["findings"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        # result.json: the check's document with the theorem verdicts and findings beside it
        check = replace(check, extra={**dict(check.extra), "theorems": [v.to_json() for v in data.theorems],
                                      "findings": [f.to_json() for f in data.findings]})
        (out / "result.json").write_text(
            strict_json.dumps(result_document(check, data.simulations, skipped, model.simulation.controllers),
                              indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
        page = figures.fill(render_html(data, figures.draw))
    (out / "index.html").write_text(page, encoding="utf-8")
    (out / "summary.md").write_text(render_markdown(data), encoding="utf-8")
    # (after the page: it lists the stages before it, `run` prints them all)
    timings["rendering"] = time.perf_counter() - t1
    return data


def write_report(
    model: Model | str | os.PathLike[str] | None,
    out_dir: str | os.PathLike[str],
    settings: CheckSettings | None = None,
    *,
    overrides: Mapping[str, float] | None = None,
    jobs: int = 1,
    simulate: str = "auto",
    workers: int | None = None,
    scheduler: str | None = None,
    command: str | None = None,
    check: CheckReport | None = None,
    before: Model | CheckReport | str | os.PathLike[str] | None = None,
) -> ReportData:
    """Check, simulate and write ``index.html``, ``result.json`` and ``summary.md`` to ``out_dir``.

    The check is :func:`certify.check`'s (every condition of DESIGN.md §1, Def. 4–6 and
    Thm. 3); the closed loop is simulated under each of the model's ``[simulation]
    controllers`` (eq. (6), (11), (15)).

    Parameters
    ----------
    model : Model, path or None
        A model, or a model file (loaded with ``overrides``); ``None``: the paper's robots
        example shipped in the package (:func:`default_model_path`).
    out_dir : path
        Created if missing.
    settings : CheckSettings, optional
        Samples and seed of the check (default ``CheckSettings()``).
    jobs, workers, scheduler
        As in :func:`certify.check`.
    simulate : {"auto", "yes", "no"}
        ``auto`` skips the simulations of families above :data:`SIMULATE_AUTO_MAX_SUBSYSTEMS`
        subsystems (the page says so).
    command : str, optional
        The command line recorded on the page (default: this call, spelled in Python).
    check : CheckReport, optional
        A check already run on this model (e.g. :func:`certify.report.document.read_check` of a
        saved ``certify check --json``): rendered instead of checking again.  It must be this
        model's: its model name and condition ids are compared.
    before : Model, CheckReport, path or None
        The model this one was repaired from (e.g. the input of ``certify synthesize``): a model
        or model file (``.toml``, checked with the same ``settings``), or a check of it (a
        :class:`CheckReport`, or a ``certify check --json`` document, ``.json``).  The page and
        ``summary.md`` then show both checks' verdicts side by side, with the parameters that
        differ (:mod:`certify.report.compare`).

    Returns
    -------
    ReportData
        ``.check`` (the :class:`CheckReport`), ``.simulations``, ``.timings``, …

    Examples
    --------
    >>> import certify
    >>> data = certify.write_report("models/scalar_delay.toml", "certify-report/scalar_delay",
    ...                             certify.CheckSettings(samples=2000))
    >>> data.check.exit_code  # scalar_delay's ρ ≡ 0 fails Def. 4(iii)
    1
    """
    settings = CheckSettings() if settings is None else settings
    need_instance("settings", settings, CheckSettings, "a CheckSettings or None")
    out = need_path("out_dir", out_dir)
    if out.exists() and not out.is_dir():
        raise UsageError(f"out_dir={str(out)!r} exists and is not a directory")
    if isinstance(model, Model):
        if overrides:
            raise UsageError(f"overrides={dict(overrides)!r} apply to a model file; this model is "
                             "loaded already")
        spelled = repr(model.source)
    else:
        path = default_model_path() if model is None else need_path("model", model)
        model = load_model(path, overrides=overrides)
        spelled = repr(str(path))
    if command is None:
        command = f"certify.write_report({spelled}, {str(out)!r}, {settings!r})"
    if check is not None:
        need_instance("check", check, CheckReport, "a CheckReport or None")
        ids = {c.id for c in check.conditions}
        # (a family's local checker may leave kinds to the full checker: its ids are not compared)
        if check.model != model.name or (not model.families and ids != set(model_condition_ids(model))):
            raise UsageError(f"check={check.model!r}: this check is not of model {model.name!r} (its "
                             "name or its condition ids differ)")
    return build_report(model, out, settings, command, check=check, jobs=jobs, simulate=simulate,
                        workers=workers, scheduler=scheduler,
                        before=_before(before, settings, jobs, workers, scheduler))


def _before(before: Model | CheckReport | str | os.PathLike[str] | None, settings: CheckSettings, jobs: int,
            workers: int | None, scheduler: str | None
            ) -> tuple[str, CheckReport, Mapping[str, float] | None] | None:
    """``write_report``'s ``before=``, checked (a model) or read (a document), with its label."""
    if before is None:
        return None
    if isinstance(before, CheckReport):
        return f"a check of {before.model}", before, None
    if not isinstance(before, Model):
        path = need_path("before", before)
        if path.suffix == ".json":
            return str(path), read_check(path), None
        label = str(path)
        before = load_model(path)
    else:
        label = repr(before.source)
    ck = check_for_report(before, settings, jobs=jobs, workers=workers, scheduler=scheduler)
    return label, ck, parameter_values(before)
