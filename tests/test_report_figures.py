"""The page's figures are the same bytes whichever process draws them: this one, the forked
figure workers (:class:`certify.report.figures.FigurePool`), or the check's worker that ran
the simulation (:func:`certify.report.closed_loop.simulate_and_draw`)."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from test_report import TINY

from certify.conditions.base import CheckSettings
from certify.model.loader import load_model, loads_model
from certify.report import plots
from certify.report.build import build_report
from certify.report.closed_loop import controller_part, simulate_and_draw
from certify.report.document import read_check
from certify.report.figures import FigurePool, draw_with, rc_state
from certify.report.fmt import page_num
from certify.simulate import simulate

ROOT = Path(__file__).parent.parent


@pytest.fixture
def in_workers(request) -> bool:
    """Whether this test already ran, and passed, in a fresh process: a process with another
    thread alive (the suite's dask tests leave some) never forks figure workers, so a test of
    the workers' bytes is re-run where they are forked; ``True`` tells the body to stop."""
    if threading.active_count() == 1 or os.environ.get("CERTIFY_FIGURES_FRESH"):
        return False
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", request.node.nodeid],
                       cwd=ROOT, env={**os.environ, "CERTIFY_FIGURES_FRESH": "1"}, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    return True


def _docs(out: Path) -> dict[str, str]:
    """The three files, the simulations' wall times blanked (as benchmarks/main_job.py does)."""
    res = json.loads((out / "result.json").read_text())
    page, md = (out / "index.html").read_text(), (out / "summary.md").read_text()
    for s in res["simulations"]:
        w, steps = float(s.pop("wall_s")), max(int(s["steps"]), 1)
        wall, ms = page_num(w), page_num(1e3 * w / steps)
        page = page.replace(f"<td>{wall}</td><td>{ms}</td>", "<td>W</td><td>M</td>")
        md = md.replace(f"| {wall} | {ms} |", "| W | M |")
    return {"result.json": json.dumps(res, sort_keys=True), "index.html": page, "summary.md": md}


def test_robots_page_drawn_by_workers_is_the_page_drawn_here(tmp_path, in_workers):
    """Every counterexample card and the DSCP curves of the robots, drawn by two forked workers
    while the findings are written, against the same page drawn in this process."""
    if in_workers:
        return
    model = load_model(str(ROOT / "models" / "robots.toml"), {})
    check = read_check(ROOT / "reports" / "robots" / "result.json")
    pages = []
    for jobs in (1, 2):
        out = tmp_path / f"jobs{jobs}"
        build_report(model, out, CheckSettings(samples=2000, seed=0), "certify report (test)", check=check,
                     simulations=[], histograms=False, jobs=jobs)
        pages.append(_docs(out))
    assert pages[0]["index.html"].count("<svg") >= 10
    assert "\x00" not in pages[1]["index.html"]  # every token filled
    assert pages[0] == pages[1]


@pytest.fixture(scope="module")
def tiny_run():
    model = loads_model(TINY)
    return model, simulate(model, "qp")


def test_closed_loop_part_drawn_in_workers_or_beside_the_check(tiny_run, in_workers):
    if in_workers:
        return
    model, sim = tiny_run
    here = controller_part(sim, model)
    with FigurePool(2) as pool:
        assert pool.parallel
        part = controller_part(sim, model, pool.draw)
        assert "\x00" in part.body
        filled = [pool.fill(x) for x in (part.plane, part.body)]
    assert filled == [here.plane, here.body] and part.row == here.row
    # the check's worker: simulates and draws under the asker's settings (the run's own wall
    # time aside, the same part)
    again, drawn = simulate_and_draw(model, "qp", rc_state())
    assert drawn.plane == here.plane
    assert drawn.body == controller_part(again, model).body


def test_a_figure_is_drawn_with_the_settings_of_the_process_that_asked():
    """A process whose matplotlib settings differ (a spawned worker starts from the defaults; a
    library caller may have set a style) still draws the asker's bytes."""
    args = ({"a": ([1.0, 0.1, 0.01], [1.0, 0.01, 0.001])}, "dscp")
    mine, rc = plots.dscp_plot(*args), rc_state()
    with matplotlib.rc_context({"font.size": 13.0, "axes.edgecolor": "red"}):
        assert plots.dscp_plot(*args) != mine  # (the settings do change the bytes)
        assert draw_with(rc, plots.dscp_plot, args, {}) == mine
    assert draw_with(rc, plots.dscp_plot, args, {}) == mine


def test_report_with_workers_is_the_report_with_jobs_1(tmp_path, in_workers):
    """The whole report: check, histograms and the simulation with its figures in the check's
    workers, the other figures in the figure workers — against ``jobs = 1`` (all in this
    process)."""
    if in_workers:
        return
    src = tmp_path / "tiny.toml"
    src.write_text(TINY)
    model = load_model(str(src), {})
    docs = []
    for jobs in (2, 1):
        out = tmp_path / f"jobs{jobs}"
        data = build_report(model, out, CheckSettings(samples=20, seed=3, search_iterations=20),
                            "certify report (test)", jobs=jobs)
        assert bool(data.closed_loop) == (jobs == 2)  # drawn beside the check, or with the page
        docs.append(_docs(out))
    assert docs[0] == docs[1]


def _thin_by_bucket(t, y, n):
    """:func:`plots.thin` bucket by bucket, as its docstring reads."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    if t.size <= n:
        return t, y
    edges = np.linspace(0, t.size, n // 2 + 1).astype(int)
    keep: list[int] = []
    for a, b in itertools.pairwise(edges):
        seg = y[a:b]
        if not np.any(np.isfinite(seg)):
            keep.append(a)
            continue
        keep.extend(sorted({a + int(np.nanargmin(seg)), a + int(np.nanargmax(seg))}))
    idx = np.array(keep)
    return t[idx], y[idx]


def test_thin_keeps_each_buckets_extremes():
    rng = np.random.default_rng(0)
    for trial in range(200):
        size, n = int(rng.integers(1, 4000)), int(rng.integers(3, 1000))
        y = rng.normal(size=size)
        if trial % 3 == 0:
            y = np.round(y)  # ties: the first of equal extremes
        if trial % 4 == 0:
            y[rng.random(size) < 0.3] = np.nan
        if trial % 5 == 0:
            y[rng.random(size) < 0.1] = np.inf
            y[rng.random(size) < 0.1] = -np.inf
        if trial % 7 == 0:
            y[: size // 2] = np.nan  # buckets without a finite value
        t = 0.1 * np.arange(size)
        for got, want in zip(plots.thin(t, y, n), _thin_by_bucket(t, y, n)):
            assert got.dtype == want.dtype and np.array_equal(got, want, equal_nan=True)


def test_figures_are_drawn_here_while_another_thread_runs():
    """Forking beside a running thread can deadlock: the pool then draws in this process."""
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        with FigurePool(2) as pool:
            assert not pool.parallel
            svg = pool.draw(plots.dscp_plot, {"a": ([1.0, 0.1], [1.0, 0.01])}, "dscp")
    finally:
        stop.set()
        t.join()
    assert svg.startswith("<svg") and pool.fill(svg) == svg
