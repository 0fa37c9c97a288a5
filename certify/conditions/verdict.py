"""The verdict of a sampled condition: one rule for every checker (DESIGN.md §1 item 11, §2).

A condition is a margin ``m(φ)`` that must be ``≥ 0`` on its domain, up to the tolerance
``abs_tol + rel_tol·scale`` of the non-strict reading.  Whatever evaluated it — the full
checker on the whole model, the local checker on a neighbourhood, the fuzzer — decides by
:func:`decide`, in this order:

1. a float violation that :func:`certify.conditions.reeval.reevaluate` confirms (finer
   quadrature, 40 digits) makes it **falsified**, with that counterexample — also when
   other samples are NaN (a confirmed counterexample settles the condition);
2. a float violation that does not survive re-evaluation makes it **inconclusive**: it is
   neither confirmed nor explained, so it is not a pass;
3. a NaN/overflow margin on some sample makes it **inconclusive** (NaN is never a pass);
4. no sample in the domain makes it **inconclusive**;
5. otherwise **passed** on the stated sample, with the equality cases as a note.

A violation is ``m < −(abs_tol + rel_tol·|scale|)`` with a NaN margin never a violation
(it is counted as undefined instead) and a non-finite scale read as 0: an undefined scale
must not widen the tolerance to infinity (:func:`violations`).

The two groups word their messages differently (the Lyapunov side states the paper's
inequality, the barrier and sliding side the margin); :class:`Wording` holds the texts,
the rule is the same.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from certify.conditions.base import CheckSettings, relative_violation, within_tolerance

__all__ = [
    "LYAPUNOV_WORDS",
    "SAMPLED_WORDS",
    "Findings",
    "Wording",
    "confirm_first",
    "decide",
    "equality_cases",
    "finite_scale",
    "violations",
]

T = TypeVar("T")
R = TypeVar("R")


def finite_scale(scale: np.ndarray) -> np.ndarray:
    """The scale with non-finite entries read as 0 (an undefined scale widens no tolerance)."""
    return np.where(np.isfinite(scale), scale, 0.0)


def violations(margin: np.ndarray, scale: np.ndarray, settings: CheckSettings) -> np.ndarray:
    """``True`` where the margin is violated beyond the tolerance (module docstring)."""
    m = np.asarray(margin, dtype=float)
    return relative_violation(np.where(np.isnan(m), 0.0, m), finite_scale(np.asarray(scale, dtype=float)),
                              settings)


def equality_cases(margin: np.ndarray, scale: np.ndarray, settings: CheckSettings) -> np.ndarray:
    """``True`` where a finite margin is zero within the tolerance (reported as a note)."""
    m = np.asarray(margin, dtype=float)
    return np.isfinite(m) & within_tolerance(m, np.asarray(scale, dtype=float), settings)


def confirm_first(candidates: Iterable[T], attempt: Callable[[T], tuple[R | None, str]]
                  ) -> tuple[R | None, list[str]]:
    """Re-evaluate ``candidates`` in order until one is confirmed.

    ``attempt(c)`` re-evaluates one candidate and returns ``(result, detail)``: a result
    (the falsification) when confirmed, else ``None`` and what the re-evaluation found.
    Returns the first result (or ``None``) and the details of the candidates before it.
    """
    details: list[str] = []
    for c in candidates:
        res, detail = attempt(c)
        if res is not None:
            return res, details
        details.append(detail)
    return None, details


@dataclass(frozen=True)
class Wording:
    """The texts of the inconclusive and passed verdicts of one group of conditions."""

    #: ``unconfirmed(count, details)``: float violations re-evaluation did not confirm
    unconfirmed: Callable[[int, Sequence[str]], str]
    #: ``nan(count, total)``: samples whose margin is undefined
    nan: Callable[[int, int], str]
    #: ``equality(count)``: the note on equality cases (appended to a pass)
    equality: Callable[[int], str]


#: the Lyapunov side (eq. (5), Def. 4–5), full and local checkers alike
LYAPUNOV_WORDS = Wording(
    unconfirmed=lambda n, d: ("inconclusive: float violations not confirmed by independent "
                              f"re-evaluation: {'; '.join(d[:2])}"),
    nan=lambda n, total: (f"inconclusive: margin is NaN/inf on {n} of {total} histories "
                          "(NaN is never a pass)"),
    equality=lambda n: (f"; note: equality within tolerance on {n} nonzero histories — the non-strict "
                        "form of (5) is checked (DESIGN.md §1 item 11)"),
)

#: the barrier and sliding side (Def. 6, Thm. 3)
SAMPLED_WORDS = Wording(
    unconfirmed=lambda n, d: (f"{n} sampled violations did not survive independent re-evaluation "
                              "(finer quadrature, higher precision)"),
    nan=lambda n, total: (f"margin undefined (NaN/overflow) on {n} of {total} histories of the domain; "
                          "NaN is never a pass"),
    equality=lambda n: f"; note: equality (margin 0 within tolerance) on {n} histories",
)


@dataclass(frozen=True)
class Findings:
    """What sampling, search and re-evaluation found for one condition.

    ``samples``: histories of the domain decided on; ``nan``: those with an undefined
    margin; ``unconfirmed``: how many float violations re-evaluation did not confirm, and
    ``details`` what it said about them; ``equal``: equality cases within tolerance.
    """

    samples: int
    nan: int = 0
    unconfirmed: int = 0
    details: tuple[str, ...] = ()
    equal: int = 0


def decide(found: Findings, words: Wording, *, passed: str, empty: str) -> tuple[str, str]:
    """``(status, message)`` of a condition no re-evaluation confirmed a violation of (rules 2–5).

    A confirmed violation (rule 1) is the caller's falsified result, found by
    :func:`confirm_first`.  ``passed`` is the message of a pass (the equality note is
    appended here), ``empty`` the message when no sample reached the domain.
    """
    if found.unconfirmed:
        return "inconclusive", words.unconfirmed(found.unconfirmed, found.details)
    if found.nan:
        return "inconclusive", words.nan(found.nan, found.samples)
    if found.samples == 0:
        return "inconclusive", empty
    return "passed", passed + (words.equality(found.equal) if found.equal else "")
