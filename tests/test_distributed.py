"""Local checking on dask (issue 9): same seed ⇒ the same result.json for any number of workers.

Every cluster is a LocalCluster bound to 127.0.0.1 without a dashboard, opened and closed
by a context manager inside the test.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from certify.conditions.base import CheckSettings
from certify.conditions.distributed import check_local_report, dask_map
from certify.conditions.local import LOCAL_KINDS, check_family_local
from certify.errors import UsageError
from certify.model.loader import load_model

ROOT = Path(__file__).resolve().parents[1]
RING = ROOT / "models" / "ring.toml"
MIXED = ROOT / "tests" / "data" / "family_mixed.toml"

try:
    import dask.distributed  # noqa: F401

    HAVE_DASK = True
except ImportError:  # pragma: no cover - depends on the environment
    HAVE_DASK = False

needs_dask = pytest.mark.skipif(not HAVE_DASK, reason="dask.distributed is not installed "
                                "(pip install 'certify[dask]')")


def _doc(report) -> str:
    """The result.json document without its timing block (the only run-dependent part)."""
    d = report.to_json()
    assert "timing" in d
    d.pop("timing")
    return json.dumps(d, sort_keys=True, ensure_ascii=False)


@pytest.mark.slow  # ~1 min; test_parallel keeps a two-worker identity in the default run
@needs_dask
def test_one_and_two_workers_give_identical_result_documents():
    # p = 65: two instance blocks of UNIT_INSTANCES = 64; 1100 samples: two sample units per
    # block, and chunk = 1 puts each unit in its own chunk, so the two workers really do split
    # the work and every block's search runs as a task of its own (after its partials merge)
    m = load_model(RING, overrides={"p": 65})
    s = CheckSettings(samples=1100, seed=3, search_iterations=8)
    # per instance: one class would leave no blocks for the workers to split
    here = check_local_report(m, s, delegate=False, chunk=1, by_class=False)
    one = check_local_report(m, s, workers=1, delegate=False, chunk=1, by_class=False)
    two = check_local_report(m, s, workers=2, delegate=False, chunk=1, by_class=False)
    assert _doc(one) == _doc(two) == _doc(here)
    # a chunk size that keeps whole blocks together (search inside the reducing task): the same
    assert _doc(check_local_report(m, s, delegate=False, chunk=1 << 22, by_class=False)) == _doc(here)
    assert "2 worker" in two.to_json()["timing"]["executor"]
    doc = here.to_json()
    assert doc["format"] == "certify-result/1"
    assert doc["summary"] == {"proved": 1, "passed": 195, "falsified": 0, "inconclusive": 0}
    by_kind: dict[str, list[int]] = {}
    for c in doc["conditions"][:-1]:
        by_kind.setdefault(c["kind"], []).append(c["samples"])
    # the full checker's sample counts per condition: bounds 550 + 3·183, dscp 9·max(64, 1100//9)
    assert by_kind == {"mclf.bounds": [1099] * 65, "mclf.decrease": [1100] * 65, "dscp": [1098] * 65}
    # every condition of the ring is local: nothing left out, nothing delegated
    assert "not_checked" not in doc["checker"] and doc["checker"]["delegated_conditions"] == 0
    # another seed gives another document: the comparison above can fail
    other = check_local_report(m, CheckSettings(samples=1100, seed=4, search_iterations=8), delegate=False,
                               by_class=False)
    assert _doc(other) != _doc(here)


@pytest.mark.slow
@needs_dask
def test_workers_find_the_same_counterexamples():
    # λ < ρ̄ falsifies every mclf.decrease[i] (and dscp[i]: a_i > 0 = b_i near 0)
    m = load_model(RING, overrides={"lam": 0.5, "p": 5})
    s = CheckSettings(samples=256, seed=0)
    here = check_local_report(m, s)
    two = check_local_report(m, s, workers=2)
    assert _doc(here) == _doc(two)
    ids = [c.id for c in here.conditions]
    assert ids[:3] == ["mclf.bounds[n1]", "mclf.decrease[n1]", "dscp[n1]"] and ids[-1] == "mclf.small_gain"
    by = {c.id: c for c in here.conditions}
    for i in range(1, 6):
        assert by[f"mclf.decrease[n{i}]"].status == "falsified"
        assert by[f"mclf.decrease[n{i}]"].counterexample.reevaluated_margin < 0
        assert by[f"mclf.bounds[n{i}]"].status == "passed"
    assert all(c.evidence["checker"] == "local" for c in here.conditions[:-1])
    assert here.exit_code == 1


def test_barrier_and_sliding_conditions_are_delegated_in_the_full_checkers_order():
    from certify.conditions.distributed import delegated_conditions
    from certify.conditions.registry import conditions_for

    m = load_model(MIXED)
    s = CheckSettings(samples=256, seed=0)
    rep = check_local_report(m, s)
    full_ids = [c.id for c in conditions_for(m)]
    assert [c.id for c in rep.conditions] == full_ids
    local = [c for c in rep.conditions if c.evidence.get("checker") == "local"]
    assert {c.kind for c in local} == {"mclf.bounds", "mclf.decrease", "dscp"}
    # only the delegated conditions are built (the Lyapunov group and the dense mclf.small_gain
    # matrix are not): mcbf.small_gain, 4 barriers × 2, 4 sliding functionals × 3
    dele = delegated_conditions(m)
    assert [c.id for c in dele] == [i for i in full_ids if i.startswith(("mcbf", "sliding"))]
    assert rep.to_json()["checker"]["delegated_conditions"] == len(dele) == 21
    only = check_local_report(m, s, delegate=False)
    assert only.to_json()["checker"]["not_checked"] == [c.id for c in dele]


@needs_dask
def test_dask_map_returns_results_in_submission_order():
    with dask_map(workers=2) as mapper:
        assert list(mapper(_square, list(range(7)))) == [0, 1, 4, 9, 16, 25, 36]
        assert list(mapper(_square, [])) == []


def _square(x: int) -> int:
    return x * x


def test_bad_arguments_say_what_to_do():
    m = load_model(RING, overrides={"p": 4})
    s = CheckSettings(samples=16)
    with pytest.raises(UsageError, match="not both"):
        check_local_report(m, s, workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(UsageError, match="positive integer"):
        check_local_report(m, s, workers=0)
    with pytest.raises(UsageError, match="tcp://"):
        check_local_report(m, s, scheduler="127.0.0.1:8786")
    with pytest.raises(UsageError, match="workers=N"), dask_map():
        pass


@needs_dask
def test_unreachable_scheduler_is_a_usage_error(monkeypatch):
    import certify.conditions.distributed as dist

    monkeypatch.setattr(dist, "CONNECT_TIMEOUT", 2)
    # port 9 (discard) on loopback: nothing listens there
    with pytest.raises(UsageError, match="could not connect"), dask_map(scheduler="tcp://127.0.0.1:9"):
        pass


def test_in_process_default_equals_explicit_map():
    m = load_model(RING, overrides={"p": 6})
    s = CheckSettings(samples=300, seed=2, search_iterations=3)
    a = check_family_local(m, s, kinds=LOCAL_KINDS)
    b = check_family_local(m, s, kinds=LOCAL_KINDS, map_chunks=lambda fn, xs: [fn(x) for x in xs])
    assert [r.to_json() for r in a] == [r.to_json() for r in b]
