"""Conditions checked in worker processes (``certify check --jobs N``).

The conditions of DESIGN.md §1 are independent given the seed: each draws from its own
stream ``settings.rng(condition.id)``, and the samples several conditions share (``Int(S)``,
``S``) come from streams named after the set, not after the condition that asks first.  So
checking them in any order, in any process, gives the same results — ``--jobs`` changes the
wall time only (tests/test_parallel.py compares the documents).

Workers are *spawned* (not forked: the parent may run a progress-bar thread, and forking a
threaded process can deadlock), receive the model by pickle (sympy expressions pickle; the
compiled caches are dropped), build the conditions once, and check the ones they are sent.
The parent does not build them at all unless it needs them (``--prove`` merges proofs into
them).
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from certify.conditions import catalogue
from certify.conditions.base import CheckSettings, ConditionResult
from certify.conditions.groups import conditions_for
from certify.errors import UsageError
from certify.model.system import Model

__all__ = ["auto_jobs", "check_in_workers"]

#: below this many conditions, starting workers (imports + derivation) costs more than it saves
MIN_CONDITIONS_FOR_AUTO = 12

_WORKER: dict = {}


def auto_jobs(model: Model) -> int:
    """``--jobs auto``: every core the process may use, for models with enough conditions.

    The count comes from the model's tables and the catalogue, without deriving anything.
    Models with families (``count = N``) keep 1: their scaling path is local checking and dask
    (:mod:`certify.conditions.distributed`), and pickling a network of thousands of
    subsystems to every worker would cost more than it saves."""
    if model.families:
        return 1
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    n = len(catalogue.model_condition_ids(model))
    return 1 if n < MIN_CONDITIONS_FOR_AUTO else max(1, min(cores, n))


def _init(blob: bytes, settings: CheckSettings) -> None:
    _WORKER["model"] = pickle.loads(blob)
    _WORKER["settings"] = settings
    _WORKER["conds"] = None


def _conditions():
    if _WORKER["conds"] is None:
        _WORKER["conds"] = conditions_for(_WORKER["model"])
    return _WORKER["conds"]


def _ids() -> list[str]:
    return [c.id for c in _conditions()]


def _check(k: int) -> ConditionResult:
    return _conditions()[k].check(_WORKER["settings"])


def check_in_workers(
    model: Model,
    settings: CheckSettings,
    jobs: int,
    progress: Callable[[str, int, int], None] | None = None,
) -> list[ConditionResult]:
    """Every condition of ``model`` checked by ``jobs`` spawned processes, in registry order."""
    if jobs < 2:
        raise UsageError(f"jobs={jobs!r}: worker processes need jobs ≥ 2")
    blob = pickle.dumps(model)
    ctx = multiprocessing.get_context("spawn")
    try:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_init,
                                 initargs=(blob, settings)) as pool:
            # each worker derives and compiles every condition once; the first to finish
            # tells the parent what there is to check
            ids = pool.submit(_ids).result()
            results: list[ConditionResult | None] = [None] * len(ids)
            pending = {pool.submit(_check, k): k for k in range(len(ids))}
            done_n = 0
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    k = pending.pop(fut)
                    results[k] = fut.result()
                    done_n += 1
                    if progress is not None:
                        running = next(iter(sorted(pending.values())), None)
                        progress(ids[running] if running is not None else ids[k], done_n, len(ids))
    except BrokenProcessPool as exc:
        raise RuntimeError(
            f"a worker process of `--jobs {jobs}` died (out of memory or killed): {exc}; "
            "run with --jobs 1 to check in this process") from exc
    return [r for r in results if r is not None]
