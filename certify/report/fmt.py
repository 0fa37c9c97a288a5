"""Numbers and vectors as a reader sees them on the page and in ``summary.md``.

Numbers are formatted, never cut: a list of floats becomes ``(0.7058, 1.368, …)`` with
whole numbers, not a JSON dump truncated at a character count.  Messages from the checker
print numpy vectors (``[ 0.70582955  1.3684668 …\\n …]``); :func:`tidy` rewrites those
as formatted tuples so no Python repr reaches the page.
"""

from __future__ import annotations

import html
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["capped", "esc", "fig", "num", "page_num", "tidy", "vector"]

#: a numpy array printed inside a message: [ 1.2  -3.4e-05 …] over one or more lines
_NUM = r"-?(?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?"
_ARRAY = re.compile(rf"\[\s*({_NUM}(?:\s+{_NUM})+)\s*\]")


def num(x: Any, digits: int = 4) -> str:
    """``x`` to ``digits`` significant digits (``%g``); ``—`` for None; NaN and ±∞ spelled out."""
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    if math.isnan(v):
        return "NaN"
    if math.isinf(v):
        return "+∞" if v > 0 else "−∞"
    return f"{v:.{digits}g}"


def vector(values: Sequence[Any] | Mapping[str, Any], digits: int = 4, cap: int = 8) -> str:
    """``(a, b, …)`` or ``(name = a, …)``; beyond ``cap`` entries ``…, and K more``."""
    items = ([f"{k} = {num(v, digits)}" for k, v in values.items()] if isinstance(values, Mapping)
             else [num(v, digits) for v in values])
    more = f", … {len(items) - cap} more" if len(items) > cap else ""
    return "(" + ", ".join(items[:cap]) + more + ")"


def tidy(text: str, digits: int = 4) -> str:
    """``text`` with every printed numpy vector rewritten by :func:`vector`."""
    return _ARRAY.sub(lambda m: vector([float(s) for s in m.group(1).split()], digits, cap=12), text)


def esc(x: Any) -> str:
    """``str(x)`` escaped for HTML text and attribute values."""
    return html.escape(str(x), quote=True)


def page_num(x: Any) -> str:
    """:func:`num`, but a bool as ``True``/``False`` (the page's tables of simulation results)."""
    return str(x) if isinstance(x, bool) else num(x)


def fig(svg: str, caption: str) -> str:
    """A ``<figure>`` of an inline ``<svg>`` and its caption (escaped)."""
    return f"<figure>{svg}<figcaption>{esc(caption)}</figcaption></figure>"


def capped(ids: Sequence[str], cap: int) -> str:
    """The first ``cap`` of ``ids``, comma separated, and ``… and K more`` beyond."""
    more = f" … and {len(ids) - cap} more" if len(ids) > cap else ""
    return ", ".join(ids[:cap]) + more
