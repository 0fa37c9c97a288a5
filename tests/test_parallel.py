"""``certify check --jobs N``: worker processes change the wall time, never the result."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from certify.cli import main
from certify.conditions.base import CheckSettings
from certify.conditions.parallel import MIN_CONDITIONS_FOR_AUTO, auto_jobs
from certify.conditions.registry import check_model
from certify.model.loader import load_model
from certify.numeric.compile import evaluator
from certify.numeric.history import evaluate_features, sample_histories

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"


def _doc(report) -> dict:
    return report.to_json()


def test_two_workers_give_the_in_process_document(monkeypatch):
    # platoon: Lyapunov, DSCP and small-gain conditions, falsified ones among them
    # (each with a re-evaluated counterexample history that must survive the pickle)
    import certify.conditions.parallel as par

    calls: list[int] = []
    real = par.check_in_workers

    def spy(model, settings, jobs, progress=None, **kw):  # the workers really ran
        calls.append(jobs)
        return real(model, settings, jobs, progress, **kw)

    monkeypatch.setattr(par, "check_in_workers", spy)
    m = load_model(MODELS / "platoon.toml")
    s = CheckSettings(samples=400, seed=5)
    one = _doc(check_model(m, s))
    assert calls == []
    two = _doc(check_model(load_model(MODELS / "platoon.toml"), s, jobs=2))
    assert calls == [2]
    assert json.dumps(one, sort_keys=True) == json.dumps(two, sort_keys=True)


def test_progress_reports_every_condition_once():
    seen: list[tuple[str, int, int]] = []
    m = load_model(MODELS / "barrier_fails.toml")
    rep = check_model(m, CheckSettings(samples=300), progress=lambda *a: seen.append(a), jobs=2)
    n = len(rep.conditions)
    # one call per finished condition, then the final ("", n, n) of check_model
    assert [k for _, k, _ in seen] == [*range(1, n + 1), n]
    assert all(total == n for _, _, total in seen) and seen[-1][0] == ""


def test_model_pickles_without_its_compiled_caches():
    m = load_model(MODELS / "scalar_delay.toml")
    ev = evaluator(m)  # caches generated functions on the model, which do not pickle
    h = sample_histories(m, 8, np.random.default_rng(0))
    F = evaluate_features(m, h, ev.features)
    m2 = pickle.loads(pickle.dumps(m))
    assert "_evaluators" not in m2.__dict__ and m2.name == m.name
    ev2 = evaluator(m2)
    np.testing.assert_array_equal(ev2(F)["a[s1]"], ev(F)["a[s1]"])


@pytest.mark.parametrize("name, expected", [
    ("scalar_delay.toml", 1),   # 3 conditions: workers would cost more than they save
    ("ring.toml", 1),           # a family: its scaling path is local checking / dask
])
def test_auto_jobs_stays_in_process_where_workers_do_not_pay(name, expected):
    assert auto_jobs(load_model(MODELS / name)) == expected


def test_auto_jobs_uses_the_cores_on_a_large_model(monkeypatch):
    import os

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2}, raising=False)
    m = load_model(MODELS / "robots.toml")
    assert 3 * len(m.lyapunov) + 2 * len(m.barriers) + 3 * len(m.sliding) >= MIN_CONDITIONS_FOR_AUTO
    assert auto_jobs(m) == 3


@pytest.mark.parametrize("args, needle", [
    (["--jobs", "0"], "--jobs='0' must be a positive integer or 'auto'"),
    (["--jobs", "two"], "--jobs='two' must be a positive integer or 'auto'"),
    (["--jobs", "2", "--workers", "2"], "use one of them"),
])
def test_bad_jobs_exit_2(args, needle, capsys):
    model = MODELS / ("ring.toml" if "--workers" in args else "scalar_delay.toml")
    assert main(["check", str(model), "--quiet", "--samples", "50", *args]) == 2
    assert needle in capsys.readouterr().err


@pytest.mark.slow
def test_robots_two_workers_identical(tmp_path):
    outs = []
    for jobs in ("1", "2"):
        out = tmp_path / f"r{jobs}.json"
        main(["check", str(MODELS / "robots.toml"), "--samples", "2000", "--quiet", "--jobs", jobs,
              "--json", str(out)])
        outs.append(out.read_text())
    assert outs[0] == outs[1]


def test_tasks_beside_the_conditions_give_the_in_process_results():
    # the report's simulations run by the workers during the check: the same trajectories as
    # in this process, and the same check document
    from certify.conditions.registry import check_with_histograms
    from certify.simulate import simulate

    m = load_model(MODELS / "delay_margin.toml")
    s = CheckSettings(samples=300, seed=2)
    names = list(m.simulation.controllers)
    tasks = [(simulate, (name,)) for name in names]
    one = check_with_histograms(m, s, 50, tasks=tasks)
    two = check_with_histograms(load_model(MODELS / "delay_margin.toml"), s, 50, jobs=2, tasks=tasks)
    assert json.dumps(_doc(one[0]), sort_keys=True) == json.dumps(_doc(two[0]), sort_keys=True)
    assert len(two[3]) == len(names) > 0
    for (a, _), (b, wall) in zip(one[3], two[3]):
        assert a.controller == b.controller and wall > 0
        assert np.array_equal(a.trajectory.x, b.trajectory.x)
        assert np.array_equal(a.trajectory.u, b.trajectory.u)
        assert np.array_equal(a.trajectory.at([-0.25]), b.trajectory.at([-0.25]))  # the history pickled


def test_workers_are_forked_only_without_other_threads():
    import threading

    import certify.conditions.parallel as par

    assert par._start_method() == ("fork" if threading.active_count() == 1 else "spawn")
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        assert par._start_method() == "spawn"
    finally:
        stop.set()
        t.join()
