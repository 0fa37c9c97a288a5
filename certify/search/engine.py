"""One entry point for the adversarial searches of every checker: :func:`falsify`.

After sampling, each checker looks for a worse history than its samples by minimising the
condition's (normalised) margin from the worst samples (DESIGN.md §1: searches quantify
over the PC histories of the domain; what they find is re-evaluated like any sample).
The method is a swappable part passed in, each an engine object with a ``run`` method:

* :class:`Minimize` — :func:`certify.search.optimize.minimize_margin`: L-BFGS-B / Nelder–Mead
  in the history's coordinates (optionally holding the current state ``φ(0)``);
* :class:`Evolution` — :func:`certify.search.evolution.local_search`: a (1+λ) evolution
  strategy on history batches with a repair step (projection, shell rescaling);
* :class:`BatchedEvolution` — :func:`certify.search.batched.evolve`: the same strategy on
  raw arrays for thousands of instances at once (the local checker).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from certify.model.system import Model
from certify.numeric.history import History
from certify.search.batched import LAMBDA, evolve
from certify.search.evolution import local_search
from certify.search.optimize import minimize_margin

__all__ = ["BatchedEvolution", "Engine", "Evolution", "Minimize", "falsify"]


class Engine(Protocol):
    """``run(objective, starts, iterations, rng) -> (best starts, their objective values)``."""

    def run(self, objective: Callable[..., np.ndarray], starts: Any, iterations: int,
            rng: np.random.Generator | None) -> tuple[Any, np.ndarray]: ...


@dataclass(frozen=True)
class Minimize:
    """:func:`~certify.search.optimize.minimize_margin` over ``box`` (the model's region if ``None``)."""

    model: Model
    box: tuple[np.ndarray, np.ndarray] | None = None
    hold_current: bool = False
    #: the feature symbols the objective reads, if known (``minimize_margin``'s ``features``)
    features: tuple | None = None
    #: ``stop(start, end, value)``: end the search after this start (``minimize_margin``'s ``stop``)
    stop: Callable[[int, History, float], bool] | None = None

    def run(self, objective: Callable[[History], np.ndarray], starts: History, iterations: int,
            rng: np.random.Generator | None) -> tuple[History, np.ndarray]:
        return minimize_margin(self.model, objective, starts, self.box, iterations=iterations, rng=rng,
                               hold_current=self.hold_current, features=self.features, stop=self.stop)


@dataclass(frozen=True)
class Evolution:
    """:func:`~certify.search.evolution.local_search` clipped to ``box``, ``repair`` after each step."""

    box: tuple[np.ndarray, np.ndarray]
    repair: Callable[[History], History] | None = None

    def run(self, objective: Callable[[History], np.ndarray], starts: History, iterations: int,
            rng: np.random.Generator | None) -> tuple[History, np.ndarray]:
        assert rng is not None, "the evolution strategy draws its steps from rng"
        return local_search(objective, starts, rng, self.box, iterations, repair=self.repair)


@dataclass(frozen=True)
class BatchedEvolution:
    """:func:`~certify.search.batched.evolve` on arrays ``(L, R, P)``, one box ``[lo, hi]`` per row.

    ``streams`` are ``(generator, rows)`` per block of rows (their own random numbers), so
    the engine takes no ``rng``; ``centre`` enables the step towards the equilibrium."""

    lo: np.ndarray
    hi: np.ndarray
    streams: Sequence[tuple[np.random.Generator, int]]
    repair: Callable[..., Any] | None = None
    centre: np.ndarray | None = None
    lam: int = LAMBDA

    def run(self, objective: Callable[..., np.ndarray], starts: tuple[np.ndarray, np.ndarray, np.ndarray],
            iterations: int, rng: np.random.Generator | None = None
            ) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
        L, R, P = starts
        L, R, P, val = evolve(objective, L, R, P, self.lo, self.hi, self.streams, iterations, lam=self.lam,
                              repair=self.repair, centre=self.centre)
        return (L, R, P), val


def falsify(objective: Callable[..., np.ndarray], starts: Any, engine: Engine, *, iterations: int,
            rng: np.random.Generator | None = None) -> tuple[Any, np.ndarray]:
    """Minimise ``objective`` (lower is worse for the condition) from ``starts`` with ``engine``.

    Returns the best point found from each start and its objective value; the caller
    re-evaluates them like samples (nothing found here counts before re-evaluation).
    """
    return engine.run(objective, starts, iterations, rng)
