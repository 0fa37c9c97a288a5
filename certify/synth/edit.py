"""Writing the synthesized values into the model text, everything else byte-identical.

A line edit of ``[parameters]``: each ``NAME = NUMBER  # comment`` line keeps its indentation,
spacing and comment and gets the new number.  The result is read back with ``tomllib``: the
edited parameters must read as the new values and every other key of the document as before,
or the edit is refused (a parameter written as an inline table or on a continued line).
"""

from __future__ import annotations

import re
import sys
from collections.abc import Mapping, Sequence

from certify.errors import UsageError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["format_value", "substitute_parameters", "with_header"]

_SECTION = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_NUMBER = r"[-+]?(?:inf|nan|[0-9][0-9_]*(?:\.[0-9_]*)?(?:[eE][-+]?[0-9_]+)?|\.[0-9]+(?:[eE][-+]?[0-9]+)?)"


def format_value(v: float) -> str:
    """A short TOML float that reads back as exactly ``v`` (``repr``, which round-trips)."""
    s = repr(float(v))
    return s if any(c in s for c in ".en") else s + ".0"


def substitute_parameters(text: str, values: Mapping[str, float]) -> str:
    """``text`` with ``[parameters]`` entries ``values`` replaced (module docstring)."""
    lines = text.splitlines(keepends=True)
    section = None
    done: set[str] = set()
    out = []
    for line in lines:
        m = _SECTION.match(line.rstrip("\r\n"))
        if m:
            section = m.group(1)
        elif section == "parameters":
            for name, v in values.items():
                key = re.escape(name)
                pat = re.compile(rf"^(\s*(?:{key}|\"{key}\")\s*=\s*)({_NUMBER})(?=\s|#|$)")
                hit = pat.match(line)
                if hit:
                    if name in done:
                        raise UsageError(f"parameter {name!r} is set twice in [parameters]")
                    line = hit.group(1) + format_value(v) + line[hit.end():]
                    done.add(name)
                    break
        out.append(line)
    missing = [n for n in values if n not in done]
    if missing:
        raise UsageError(f"cannot find {missing} as NAME = NUMBER lines in the model's [parameters] "
                         "table (only top-level numeric parameters can be synthesized)")
    new = "".join(out)
    before, after = tomllib.loads(text), tomllib.loads(new)
    expect = dict(before)
    expect["parameters"] = {**before.get("parameters", {}), **{k: float(v) for k, v in values.items()}}
    if after != expect:  # pragma: no cover - guarded by the patterns above
        raise UsageError("the parameter edit changed more than the synthesized values; refusing to write")
    return new


def with_header(text: str, header: Sequence[str]) -> str:
    """``text`` with comment lines ``header`` (each prefixed ``# ``) and a blank line in front."""
    return "".join(f"# {h}\n".replace("# \n", "#\n") for h in header) + "#\n" + text
