"""Conditions checked in worker processes (``certify check --jobs N``).

The conditions of DESIGN.md §1 are independent given the seed: each draws from its own
stream ``settings.rng(condition.id)``, and the samples several conditions share (``Int(S)``,
``S``) come from streams named after the set, not after the condition that asks first.  So
checking them in any order, in any process, gives the same results — ``--jobs`` changes the
wall time only (tests/test_parallel.py compares the documents).

Workers are *forked* when the parent runs no other thread (the progress bar has none): they
start at once with the parent's imports and its model, caches included — spawning them cost
each worker ≈ 2 s of imports and the model's derivation again.  With another thread alive (a
library caller's, say) forking could deadlock, so they are *spawned* and receive the model by
pickle (sympy expressions pickle; the compiled caches are dropped).  Either way a worker
builds only the conditions it is sent, each once (the generated code is shared through
:mod:`certify.numeric.codecache`).  The parent knows the
condition ids without building anything (:func:`~certify.conditions.groups.condition_factories`)
and does not build the conditions at all unless it needs them (``--prove`` merges proofs into
them).
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import numpy as np

from certify.conditions import catalogue
from certify.conditions.base import (
    CheckSettings,
    Condition,
    ConditionResult,
    check_guarded,
    histogram_margins,
)
from certify.conditions.groups import condition_factories
from certify.errors import ResourceError, UsageError
from certify.model.system import Model

__all__ = ["auto_jobs", "check_in_workers"]

#: below this many conditions, starting workers (imports + derivation) costs more than it saves
MIN_CONDITIONS_FOR_AUTO = 12

_WORKER: dict = {}

#: ``(fn, args)``: ``fn(model, *args)`` run by a worker beside the conditions (:func:`check_in_workers`)
Task = tuple[Callable[..., Any], tuple]

#: rough relative cost of checking one condition of a kind (the robots, 2026-12): the pool is
#: fed the dearest first, so that no long condition starts last while the other worker idles
_COST = {"mclf.decrease": 13, "dscp": 11, "sliding.regularity": 5, "mcbf.decrease": 4,
         "sliding.manifold": 3, "mclf.bounds": 2, "sliding.boundary": 2}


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


def _init(blob: bytes | None, settings: CheckSettings) -> None:
    if blob is not None:  # spawned; a forked worker has the parent's model already
        _WORKER["model"] = pickle.loads(blob)
    _WORKER["settings"] = settings
    _WORKER["builds"] = None


def _start_method() -> str:
    """``fork`` from a process without other threads (module docstring), else ``spawn``."""
    if "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1:
        return "fork"
    return "spawn"


def _condition(k: int) -> Condition:
    """Condition ``k`` of the registry order, built in this worker (each is sent once)."""
    if _WORKER["builds"] is None:
        _WORKER["builds"] = [build for _, build in condition_factories(_WORKER["model"])]
    return _WORKER["builds"][k]()


def _check(k: int, histogram: int | None) -> tuple[ConditionResult, tuple[np.ndarray | None, str] | None]:
    cond = _condition(k)
    res = check_guarded(cond, _WORKER["settings"])
    hist = None if histogram is None else histogram_margins(cond, _WORKER["settings"], histogram, res)
    return res, hist


def run_task(model: Model, task: Task) -> tuple[Any, float]:
    """``fn(model, *args)`` of ``task = (fn, args)``, and its wall seconds."""
    fn, args = task
    t0 = time.perf_counter()
    out = fn(model, *args)
    return out, time.perf_counter() - t0


def _task(task: Task) -> tuple[Any, float]:
    return run_task(_WORKER["model"], task)


def check_in_workers(
    model: Model,
    settings: CheckSettings,
    jobs: int,
    progress: Callable[[str, int, int], None] | None = None,
    histogram: int | None = None,
    tasks: Sequence[Task] = (),
) -> tuple[list[ConditionResult], list[tuple[np.ndarray | None, str] | None], list[tuple[Any, float]]]:
    """Every condition of ``model`` checked by ``jobs`` worker processes, in registry order.

    Each condition is built (derived, compiled) only in the worker that checks it.
    ``histogram = n``: each worker also draws the report's ``n`` histogram margins of the
    condition it just checked (:func:`~certify.conditions.base.histogram_margins`), with the
    condition it built; returned beside the results (``None`` entries without it).
    ``tasks``: other work on the same model, ``fn(model, *args)`` (module-level ``fn``, picklable
    result) — the report's simulations — fed to the pool first, so the workers' cores are
    busy while the parent would otherwise run them alone after the check; returned third, as
    ``(result, wall seconds)`` in the order given."""
    if jobs < 2:
        raise UsageError(f"jobs={jobs!r}: worker processes need jobs ≥ 2")
    ids = [i for i, _ in condition_factories(model)]
    method = _start_method()
    blob = None if method == "fork" else pickle.dumps(model)
    ctx = multiprocessing.get_context(method)
    _WORKER.clear()
    _WORKER["model"] = model  # what a forked worker inherits
    results: list[ConditionResult | None] = [None] * len(ids)
    hists: list[tuple[np.ndarray | None, str] | None] = [None] * len(ids)
    order = sorted(range(len(ids)), key=lambda k: -_COST.get(ids[k].split("[", 1)[0], 1))
    try:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_init,
                                 initargs=(blob, settings)) as pool:
            side = [pool.submit(_task, task) for task in tasks]
            pending = {pool.submit(_check, k, histogram): k for k in order}
            done_n = 0
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    k = pending.pop(fut)
                    results[k], hists[k] = fut.result()
                    done_n += 1
                    if progress is not None:
                        running = next(iter(sorted(pending.values())), None)
                        progress(ids[running] if running is not None else ids[k], done_n, len(ids))
            extra = [fut.result() for fut in side]
    except BrokenProcessPool as exc:
        raise ResourceError(
            f"a worker process of `--jobs {jobs}` died (out of memory or killed): {exc}; "
            "run with --jobs 1 to check in this process") from exc
    finally:
        _WORKER.clear()
    return [r for r in results if r is not None], hists, extra
