"""Strict JSON (RFC 8259) for every document certify writes.

RFC 8259 has no infinities and no NaN, yet certify's numbers can be both: a DSCP effort
``r_i = ∞`` where ``b_i = 0 < a_i`` (Def. 5), a margin that overflowed, a NaN that made
a condition inconclusive.  Python's ``json`` would write the non-standard tokens
``Infinity``/``NaN`` (which strict parsers — browsers' ``JSON.parse``, ``jq``, Go, Rust —
reject), or raise with ``allow_nan=False``.  certify writes them as the **strings**
``"Infinity"``, ``"-Infinity"`` and ``"NaN"`` wherever a number is expected: nothing is
lost, and the spellings are the ones ``float()`` in Python, ``Number()`` in JavaScript,
``Double.parseDouble`` in Java and ``strconv.ParseFloat`` in Go read back.  :func:`number`
is the reader's side.

Every writer goes through :func:`dumps` (or :func:`dump` / :func:`write`); the encoder
runs with ``allow_nan=False``, so a non-finite float that escaped the conversion is an
error, not a non-standard document.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = ["NONFINITE", "canonical", "dump", "dumps", "number", "strict", "write"]

#: the strings that stand for the floats JSON cannot hold
NONFINITE: dict[str, float] = {"Infinity": math.inf, "-Infinity": -math.inf, "NaN": math.nan}


def _word(x: float) -> str:
    if math.isnan(x):
        return "NaN"
    return "Infinity" if x > 0 else "-Infinity"


def strict(obj: Any, default: Callable[[Any], Any] | None = None) -> Any:
    """A copy of ``obj`` in which every non-finite float (Python or numpy) is its string of
    :data:`NONFINITE`; numpy scalars and arrays become Python numbers and lists.  Other
    objects pass through ``default`` (as ``json.dumps(default=...)``) when given."""
    if isinstance(obj, bool | str | int) or obj is None:
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else _word(obj)
    if isinstance(obj, dict):
        return {k: strict(v, default) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict(v, default) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict(obj.tolist(), default)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return strict(float(obj))
    if default is not None:
        return strict(default(obj), None)
    return obj  # json.dumps raises its own TypeError for it


def dumps(obj: Any, *, default: Callable[[Any], Any] | None = None, **kw: Any) -> str:
    """``json.dumps`` of :func:`strict` ``(obj)`` with ``allow_nan=False`` (other keywords as
    ``json.dumps``): an RFC 8259 document."""
    return json.dumps(strict(obj, default), allow_nan=False, **kw)


def canonical(obj: Any) -> str:
    """One text per value (sorted keys): what certificates compare regions and targets by."""
    return dumps(obj, sort_keys=True, ensure_ascii=False)


def dump(obj: Any, fh: IO[str], **kw: Any) -> None:
    """:func:`dumps` into an open text file."""
    fh.write(dumps(obj, **kw))


def write(path: str | Path, obj: Any, **kw: Any) -> Path:
    """Write :func:`dumps` ``(obj)`` and a final newline to ``path`` as UTF-8; returns the path."""
    path = Path(path)
    path.write_text(dumps(obj, **kw) + "\n", encoding="utf-8")
    return path


def number(value: Any) -> float:
    """A number field read back: a JSON number, or one of the strings of :data:`NONFINITE`
    (``ValueError`` for anything else)."""
    if isinstance(value, bool):
        raise ValueError(f"{value!r} is not a number")
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str) and value in NONFINITE:
        return NONFINITE[value]
    raise ValueError(f"{value!r} is not a number (nor one of {sorted(NONFINITE)})")
