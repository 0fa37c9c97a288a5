"""The registry: every condition a model gives the ingredients for, and checking them all.

Group modules each expose ``conditions(model) -> list[Condition]``; the Lyapunov-side and
small-gain groups always exist, the barrier and sliding groups (another workstream) are
used as soon as their modules exist.  Only a missing *group module* is skipped — an
import error inside one (a bug) propagates.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from certify.conditions.base import CheckReport, CheckSettings, Condition, ConditionResult
from certify.model.system import Model

__all__ = ["GROUPS", "check_model", "conditions_for"]

#: group modules, in report order
GROUPS = (
    "certify.conditions.lyapunov",
    "certify.conditions.small_gain",
    "certify.conditions.barrier",
    "certify.conditions.sliding",
)

#: ``progress(condition_id, index, total)`` before each condition; ``index == total`` at the end
ProgressFn = Callable[[str, int, int], None]


def conditions_for(model: Model) -> list[Condition]:
    """Every checkable condition of ``model`` (DESIGN.md §1 table), in a stable order."""
    out: list[Condition] = []
    for name in GROUPS:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        out.extend(mod.conditions(model))
    ids = [c.id for c in out]
    dup = {i for i in ids if ids.count(i) > 1}
    if dup:  # pragma: no cover - a group bug
        raise RuntimeError(f"duplicate condition ids {sorted(dup)}")
    return out


def check_model(model: Model, settings: CheckSettings, progress: ProgressFn | None = None) -> CheckReport:
    """Check every condition; same ``settings.seed`` ⇒ identical report.

    Each condition draws from its own stream ``settings.rng(condition.id)``, so results
    do not depend on which other conditions run or in which order.
    """
    from certify import __version__

    conds = conditions_for(model)
    results: list[ConditionResult] = []
    for k, cond in enumerate(conds):
        if progress is not None:
            progress(cond.id, k, len(conds))
        results.append(cond.check(settings))
    if progress is not None:
        progress("", len(conds), len(conds))
    return CheckReport(model=model.name, seed=settings.seed, conditions=tuple(results),
                       certify_version=__version__,
                       extra={"settings": {"samples": settings.samples, "rel_tol": settings.rel_tol,
                                           "abs_tol": settings.abs_tol, "search": settings.search}})
