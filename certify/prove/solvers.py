"""Running a cvxpy problem through the installed solvers in turn.

The float step of the provers (the LP for a small-gain vector, Def. 4(iii)/6(iii); the SDP
for SOS Gram matrices): a solver's answer is only a candidate that the exact rational
step then certifies or rejects, so trying the next solver after a failure is safe.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator, Sequence
from typing import Any

__all__ = ["solve_in_turn"]


def solve_in_turn(problem: Any, solvers: Sequence[str], notes: list[str], what: str) -> Iterator[str]:
    """Solve ``problem`` with each installed solver of ``solvers`` in order, warnings
    silenced; yields the solver's name after each solve that did not raise (the caller
    reads ``problem.status`` and stops when it has an answer).  A solver error is noted
    in ``notes`` as ``"{what} solver NAME failed: ..."`` and the next solver is tried."""
    # cvxpy takes about a second to import: only a command that solves a problem loads it
    import cvxpy as cp

    for name in solvers:
        if name not in cp.installed_solvers():
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                problem.solve(solver=name)
        except cp.error.SolverError as exc:
            notes.append(f"{what} solver {name} failed: {exc}")
            continue
        yield name
