"""Progress of a check on stderr: a rich bar on a terminal, else a line every few seconds.

A checker reports ``progress(text, done, total)`` (``done`` of ``total`` conditions; the
local checker of families counts the members of its classes, see
:func:`certify.conditions.local.check_family_local`).  :class:`Reporter` turns that into

* on a terminal: a rich progress bar (description, bar, done/total, elapsed, remaining);
* otherwise (a log, a pipe, CI): one line on the stream at most every ``every`` seconds —
  conditions done, the checker's own words (chunks, classes), the rate and an ETA — and a
  last line when the check ends, so a long run is never silent;

``certify check --quiet`` makes no reporter at all.  The rate is conditions per second
since the first report and the ETA extrapolates it linearly: the local checker counts its
sampling and searches as 90 % of the conditions' progress (the rest is writing results),
so the ETA of a family is a rough one, and it says so (``≈``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import IO, Any

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

__all__ = ["Reporter", "duration_text"]

#: seconds between two lines when the stream is not a terminal
EVERY_S = 5.0


def duration_text(seconds: float) -> str:
    """``42 s``, ``3.5 min``, ``1.2 h``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


class Reporter:
    """``progress(text, done, total)`` for a check; use as a context manager.

    ``stream`` (default ``sys.stderr``) gets a rich bar when ``tty`` (default: the stream is
    a terminal), else a line every ``every`` seconds and one at the end.  ``clock`` is for
    tests."""

    def __init__(self, stream: IO[str] | None = None, *, tty: bool | None = None, every: float = EVERY_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if every <= 0:
            raise ValueError(f"every={every!r} must be positive")
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.every, self.clock = every, clock
        self.t0: float | None = None  # the first report (the rate counts from it)
        self.last = -float("inf")
        self.state = ("", 0, 0)
        self.bar: Progress | None = None
        self.task: Any = None

    def __enter__(self) -> Reporter:
        self.t0 = self.clock()
        if self.tty:
            cols = (TextColumn("{task.description}"), BarColumn(),
                    TextColumn("{task.completed}/{task.total}"), TimeElapsedColumn(), TimeRemainingColumn())
            # no refresh thread: the bar is redrawn at each report, and `--jobs` may fork
            # workers only from a process without threads (certify.conditions.parallel)
            self.bar = Progress(*cols, console=Console(file=self.stream), transient=True, auto_refresh=False)
            self.bar.__enter__()
            self.task = self.bar.add_task("checking", total=None)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None
        elif self.state[2] and exc[0] is None:
            self.line(final=True)

    def __call__(self, text: str, done: int, total: int) -> None:
        now = self.clock()
        if self.t0 is None:
            self.t0 = now
        # "" is a checker's last report: what follows (implied conditions, the report) is short
        self.state = (text or "finishing", int(done), int(total))
        if self.bar is not None:
            desc = escape(f"checking {text}") if text else "done"
            self.bar.update(self.task, total=total, completed=done, description=desc, refresh=True)
        elif now - self.last >= self.every:
            self.line()

    def line(self, final: bool = False) -> None:
        """One progress line on the stream (conditions, the checker's words, rate, ETA)."""
        now = self.clock()
        self.last = now
        text, done, total = self.state
        elapsed = now - (self.t0 if self.t0 is not None else now)
        if final:
            msg = f"certify: done, {total} conditions in {duration_text(elapsed)}"
        else:
            pct = f" ({100 * done / total:.0f} %)" if total else ""
            rate = done / elapsed if elapsed > 0 else 0.0
            eta = (f"ETA ≈ {duration_text((total - done) / rate)}" if rate > 0 and total >= done
                   and elapsed >= 1.0 else "ETA not yet known")
            msg = (f"certify: {done}/{total} conditions{pct}, {rate:.3g} conditions/s, {eta}, "
                   f"{duration_text(elapsed)} elapsed — {text}")
        print(msg, file=self.stream, flush=True)
