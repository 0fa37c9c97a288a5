"""``certify report [MODEL] [--out DIR] [--samples N] [--seed S]``: check, simulate, write a report.

Runs :func:`certify.conditions.registry.check_model`, simulates the closed loop under
every controller in the model's ``[simulation] controllers`` and writes to ``DIR``
(default ``./certify-report/<model name>/``):

* ``index.html`` — one self-contained page (inline SVG, no scripts, no fetches),
* ``result.json`` — the ``certify-result/1`` document plus a ``simulations`` list,
* ``summary.md`` — the verdict table and headline numbers.

Without MODEL the paper's robots example shipped in the package (``certify/data/robots.toml``)
is used.  Same seed ⇒ same ``result.json`` except the timing fields (``wall_s``).
Exit code: that of ``certify check`` (0 all proved/passed, 1 falsified, 3 inconclusive).
"""

from __future__ import annotations

import argparse
import importlib.metadata
import importlib.resources
import json
import platform
import shlex
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from certify.conditions.base import CheckReport, CheckSettings
from certify.errors import UsageError

__all__ = ["ReportData", "add_arguments", "build_report", "default_model_path", "margin_samples",
           "result_document", "run", "versions"]

#: packages whose versions the page records
VERSION_PACKAGES = ("certify", "numpy", "scipy", "sympy", "cvxpy", "osqp", "clarabel", "scs",
                    "python-flint", "mpmath", "matplotlib")
#: at most this many fresh histories per condition for the margin histograms
HISTOGRAM_SAMPLES = 2000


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
                from certify import __version__

                out[name] = __version__
            else:
                out[name] = "not installed"
    return out


def margin_samples(model, settings: CheckSettings) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Normalised margins ``m/(1+|scale|)`` on a fresh sample per sampled condition.

    Only conditions that expose ``domain_samples`` and ``margin`` (the barrier and sliding
    groups) can be re-sampled; the others get a note saying why there is no histogram.
    The stream is ``settings.rng(id + "/report")``: deterministic, independent of the check's.
    """
    from certify.conditions.registry import conditions_for

    n = min(settings.samples, HISTOGRAM_SAMPLES)
    margins: dict[str, np.ndarray] = {}
    notes: dict[str, str] = {}
    for cond in conditions_for(model):
        dom, mar = getattr(cond, "domain_samples", None), getattr(cond, "margin", None)
        try:
            if dom is None or mar is None:
                raise NotImplementedError
            hist = cond.prepare(dom(n, settings.rng(cond.id + "/report")))
            m, s = mar(hist, nodes=settings.nodes)
            with np.errstate(all="ignore"):
                margins[cond.id] = np.asarray(m / (1.0 + np.abs(s)), dtype=float)
        except NotImplementedError:
            notes[cond.id] = ("no per-history margin hook for this condition (its evidence is the "
                              "worst margin, the search and the verdict above)")
        except Exception as exc:  # a sampling failure must not hide the rest of the report
            notes[cond.id] = f"re-sampling for the histogram failed: {type(exc).__name__}: {exc}"
    return margins, notes


def result_document(check: CheckReport, simulations: Sequence[Any]) -> dict[str, Any]:
    """``certify-result/1`` plus ``simulations`` (the issue-7 fields of each summary)."""
    from certify.conditions.base import _jsonable

    doc = check.to_json()
    keys = ("controller", "safe", "min_h", "reached", "final_distance", "max_input", "steps", "wall_s")
    doc["simulations"] = []
    for sim in simulations:
        s = sim.summary()
        entry = {k: s[k] for k in keys}
        entry["controller_status"] = s.get("controller_status", {})
        entry["status"] = s.get("status")
        doc["simulations"].append(_jsonable(entry))
    return doc


def build_report(model, out: Path, settings: CheckSettings, command: str,
                 check: CheckReport | None = None, simulations: Sequence[Any] | None = None,
                 jobs: int = 1) -> ReportData:
    """Check (unless ``check`` is given; in ``jobs`` processes), simulate (unless given) and
    write the three files."""
    from certify.report.html import render_html, render_markdown

    if check is None:
        from certify.conditions.registry import check_model

        check = check_model(model, settings, jobs=jobs)
    if simulations is None:
        from certify.simulate import simulate

        simulations = [simulate(model, name) for name in model.simulation.controllers]
    margins, notes = margin_samples(model, settings)
    data = ReportData(model, check, list(simulations), settings, command, margins, notes, versions())
    out.mkdir(parents=True, exist_ok=True)
    (out / "result.json").write_text(
        json.dumps(result_document(check, data.simulations), indent=2, ensure_ascii=False,
                   allow_nan=False) + "\n", encoding="utf-8")
    (out / "index.html").write_text(render_html(data), encoding="utf-8")
    (out / "summary.md").write_text(render_markdown(data), encoding="utf-8")
    return data


def add_arguments(p: argparse.ArgumentParser) -> None:
    from certify.cli import add_model_arguments

    add_model_arguments(p, optional=True)
    p.add_argument("--out", metavar="DIR", help="output directory (default ./certify-report/<model name>/)")
    p.add_argument("--samples", type=int, default=CheckSettings.samples,
                   help=f"histories per condition (default {CheckSettings.samples})")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0); same seed ⇒ same result")
    from certify.conditions.parallel import add_jobs_argument

    add_jobs_argument(p)


def _command(args: argparse.Namespace) -> str:
    parts = ["certify", "report"]
    if args.model:
        parts.append(args.model)
    for o in args.overrides:
        parts += ["--set", o]
    if args.out:
        parts += ["--out", args.out]
    parts += ["--samples", str(args.samples), "--seed", str(args.seed)]
    return shlex.join(parts)


def run(args: argparse.Namespace) -> int:
    from certify.model.loader import load_model, parse_overrides

    if args.samples is None or args.samples < 1:
        raise UsageError(f"--samples={args.samples!r} must be a positive integer")
    if args.seed < 0:
        raise UsageError(f"--seed={args.seed!r} must be a non-negative integer")
    path = args.model or str(default_model_path())
    model = load_model(path, overrides=parse_overrides(args.overrides))
    out = Path(args.out) if args.out else Path("certify-report") / model.name
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {str(out)!r} exists and is not a directory")
    settings = CheckSettings(samples=args.samples, seed=args.seed)
    from certify.conditions.parallel import parse_jobs

    data = build_report(model, out, settings, _command(args), jobs=parse_jobs(args.jobs, model))
    s = data.check.summary
    print(f"certify report: {out}/index.html, result.json, summary.md — "
          + ", ".join(f"{k}: {v}" for k, v in s.items()))
    return data.check.exit_code
