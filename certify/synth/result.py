"""What a synthesis returns: :class:`SynthesisResult`, its :class:`Round` s, the final check."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from certify._api import check
from certify.conditions.base import CheckReport, CheckSettings, ConditionResult
from certify.model.loader import loads_model
from certify.synth.problem import FreeParameter

__all__ = ["ProgressFn", "Round", "Status", "SynthesisResult", "final_check", "rounded"]

Status = Literal["found", "infeasible", "not_found"]


@dataclass(frozen=True)
class Round:
    """One round: the candidate checked, what the falsifier found, the LP's next worst margin."""

    index: int
    values: Mapping[str, float]
    falsified: tuple[str, ...]
    counterexamples: int  # rows collected so far
    worst_margin: float | None  # the LP's t* for the next candidate (normalised); None if none solved
    check_margin: float | None  # the checker's worst margin over the selected conditions at values


@dataclass(frozen=True)
class SynthesisResult:
    """What :func:`synthesize` found: ``status``, the values, the new model text and the evidence.

    ``exit_code``: 0 found and checked, 1 shown infeasible, 3 not found within the budget.
    """

    status: Status
    values: Mapping[str, float] | None
    text: str | None
    message: str
    rounds: tuple[Round, ...]
    #: found: the final :func:`certify.check` report (every condition of the written model)
    report: CheckReport | None = None
    #: found: the checker's worst margin over the selected conditions; infeasible: the LP's t* < 0
    worst_margin: float | None = None
    #: the selected condition ids
    conditions: tuple[str, ...] = ()
    free: tuple[FreeParameter, ...] = field(default=())
    #: found: the worst normalised margin of the collected counterexample rows at ``values``
    row_margin: float | None = None
    #: the exact decisions behind the result (``--method sdp``: each matrix form, or the Farkas
    #: certificate of infeasibility)
    exact: tuple[str, ...] = ()

    @property
    def exit_code(self) -> int:
        return {"found": 0, "infeasible": 1, "not_found": 3}[self.status]

    def to_json(self) -> dict:
        return {
            "format": "certify-synthesis/1",
            "status": self.status,
            "values": None if self.values is None else dict(self.values),
            "free": [{"name": f.name, "lo": f.lo, "hi": f.hi} for f in self.free],
            "conditions": list(self.conditions),
            "message": self.message,
            "worst_margin": self.worst_margin,
            "row_margin": self.row_margin,
            "exact": list(self.exact),
            "rounds": [{"round": r.index, "values": dict(r.values), "falsified": list(r.falsified),
                        "counterexamples": r.counterexamples, "worst_margin": r.worst_margin,
                        "check_margin": r.check_margin} for r in self.rounds],
        }


ProgressFn = Callable[[Round], None]


def final_check(text: str, source: str | None, ids: Sequence[str], *, samples: int, seed: int,
                prove: bool) -> tuple[CheckReport, list[ConditionResult]]:
    """:func:`certify.check` on the written model text: the report and the selected results."""
    final = check(loads_model(text, source=source), CheckSettings(samples=samples, seed=seed), prove=prove)
    return final, [c for c in final.conditions if c.id in set(ids)]


def rounded(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """9 significant digits (a readable file), still inside the box."""
    return np.clip(np.array([float(f"{v:.9g}") for v in p]), lo, hi)
