"""Where the page's figures are drawn: in this process, or by forked worker processes.

A page draws its figures through a :data:`Draw` callable, ``draw(plot, *args, **kwargs)`` with
``plot`` one of :mod:`certify.report.plots`' functions.  :func:`now` draws at once and returns
the ``<svg>``; :class:`FigurePool` hands the figure to a worker process and returns a token,
which :meth:`FigurePool.fill` replaces by the figure's ``<svg>`` once the page's text is
written — the figures are independent of each other, and each costs ~0.1–0.5 s of matplotlib
(mostly the two draws of ``bbox_inches="tight"``), so the workers draw them side by side
while this process writes the rest of the page.

The bytes do not depend on the process that draws: every figure is drawn with the matplotlib
settings (``rcParams``) of the process that asked for it (:func:`rc_state`, applied by
:func:`draw_with`), with the fixed hash salt and no date (:func:`certify.report.plots.to_svg`);
the workers are forked, so they start with this process's fonts and caches.  Where forking is
unsafe (another thread is running) or there is one job, the figures are drawn here.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import threading
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

import matplotlib

__all__ = ["Draw", "FigurePool", "draw_with", "now", "rc_state"]

#: ``draw(plot, *args, **kwargs) -> str``: the ``<svg>`` of ``plot(*args, **kwargs)``, or a token
#: standing for it (:class:`FigurePool`)
Draw = Callable[..., str]


def now(plot: Callable[..., str], *args: Any, **kwargs: Any) -> str:
    """The figure, drawn in this process at once."""
    return plot(*args, **kwargs)


def rc_state() -> dict[str, Any]:
    """This process's matplotlib settings a figure depends on (the backend is not one: SVG is
    written by matplotlib's own SVG backend whichever is selected)."""
    return {k: v for k, v in matplotlib.rcParams.items() if k != "backend"}


def draw_with(rc: dict[str, Any], plot: Callable[..., str], args: tuple, kwargs: dict[str, Any]) -> str:
    """``plot(*args, **kwargs)`` under the settings ``rc`` (:func:`rc_state` of the process that
    asked), in whatever process this runs: the same ``<svg>`` bytes as drawn there."""
    if rc_state() == rc:  # a forked worker: the asker's settings already
        return plot(*args, **kwargs)
    with matplotlib.rc_context(rc):
        return plot(*args, **kwargs)


def _draw_job(job: bytes) -> str:
    return draw_with(*pickle.loads(job))


def _can_fork() -> bool:
    return "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1


class FigurePool:
    """Draws the figures of one page in ``jobs`` forked worker processes (``jobs < 2``, or where
    forking is unsafe: here, at once).  Use as a context manager; :meth:`draw` is a :data:`Draw`.
    """

    def __init__(self, jobs: int = 1):
        self._pool: ProcessPoolExecutor | None = None
        if jobs >= 2 and _can_fork():
            self._pool = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("fork"))
        self._futures: list[Future] = []
        self._jobs: dict[bytes, int] = {}
        # a token cannot occur in a page: NUL is escaped nowhere because no text of a page has
        # one, and the nonce makes a collision with model text impossible to arrange in advance
        self._nonce = os.urandom(8).hex()
        self._rc = rc_state()

    @property
    def parallel(self) -> bool:
        """Whether figures are drawn by workers (tokens) rather than here."""
        return self._pool is not None

    def draw(self, plot: Callable[..., str], *args: Any, **kwargs: Any) -> str:
        """The figure's ``<svg>`` (drawn here), or a token for it that :meth:`fill` replaces.

        With workers, asking for the same figure again (the same plot of equal arguments) gives
        the same token: a page's figures can be asked for ahead of its text (:meth:`ahead`)."""
        if self._pool is None:
            return plot(*args, **kwargs)
        job = pickle.dumps((self._rc, plot, args, kwargs), protocol=pickle.HIGHEST_PROTOCOL)
        k = self._jobs.get(job)
        if k is None:
            k = self._jobs[job] = len(self._futures)
            self._futures.append(self._pool.submit(_draw_job, job))
        return self._token(k)

    def ahead(self, sections: Callable[[Draw], object]) -> None:
        """With workers: ``sections(self.draw)`` now, its text thrown away — the workers start
        on its figures while this process does other work before writing the page.  Here
        (no workers): nothing, the figures are drawn with the page."""
        if self._pool is not None:
            sections(self.draw)

    def _token(self, k: int) -> str:
        return f"\x00figure {k} {self._nonce}\x00"

    def fill(self, text: str) -> str:
        """``text`` with every token replaced by its figure (waits for the workers)."""
        for k, fut in enumerate(self._futures):
            text = text.replace(self._token(k), fut.result())
        return text

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> FigurePool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
