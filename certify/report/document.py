"""A ``certify-result/1`` document read back into a :class:`~certify.conditions.base.CheckReport`.

The inverse of :meth:`CheckReport.to_json` for what the report reads (ids, verdicts,
messages, evidence, counterexamples): a saved ``certify check --json`` document, or a
report's ``result.json``, can be rendered again without re-running the check.  Non-finite
numbers were written as ``null``; they come back as NaN where a number is required.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from certify.conditions.base import CheckReport, ConditionResult, Counterexample
from certify.errors import UsageError

__all__ = ["check_from_document", "read_check"]

_SUBJECT_KEYS = (("subsystem", "subsystem"), ("barrier", "barrier"), ("subject", "network"))
#: keys of a result document that are not CheckReport.extra
_TOP = frozenset({"format", "model", "seed", "certify_version", "conditions", "summary", "simulations",
                  "simulations_skipped", "theorems", "findings"})


def _num(x: Any) -> float:
    return math.nan if x is None else float(x)


def _counterexample(d: Mapping[str, Any] | None) -> Counterexample | None:
    if d is None:
        return None
    return Counterexample(theta=[_num(t) for t in d["theta"]],
                          states={k: [_num(v) for v in vs] for k, vs in d["states"].items()},
                          margin=_num(d["margin"]), reevaluated_margin=_num(d["reevaluated_margin"]),
                          features={k: _num(v) for k, v in d["features"].items()},
                          points={k: {s: _num(v) for s, v in p.items()}
                                  for k, p in d.get("points", {}).items()},
                          extra=dict(d.get("extra", {})))


def _condition(d: Mapping[str, Any]) -> ConditionResult:
    subject, kind = "", "subsystem"
    for key, k in _SUBJECT_KEYS:
        if key in d:
            subject, kind = d[key] or "", k
            break
    return ConditionResult(id=d["id"], kind=d["kind"], ref=d["ref"], subject=subject, status=d["status"],
                           samples=int(d["samples"]), worst_margin=d.get("worst_margin"),
                           message=d["message"], counterexample=_counterexample(d.get("counterexample")),
                           evidence=dict(d.get("evidence", {})), subject_kind=kind)  # type: ignore[arg-type]


def check_from_document(doc: Mapping[str, Any]) -> CheckReport:
    """The :class:`CheckReport` of a ``certify-result/1`` document (``certify check --json``)."""
    if doc.get("format") != "certify-result/1":
        raise UsageError(f"format={doc.get('format')!r}: expected a certify-result/1 document "
                         "(certify check --json, or a report's result.json)")
    extra = {k: v for k, v in doc.items() if k not in _TOP}
    return CheckReport(model=doc["model"], seed=int(doc["seed"]),
                       conditions=tuple(_condition(c) for c in doc["conditions"]),
                       certify_version=doc.get("certify_version", ""), extra=extra)


def read_check(path: str | os.PathLike[str]) -> CheckReport:
    """:func:`check_from_document` of a JSON file."""
    return check_from_document(json.loads(Path(path).read_text(encoding="utf-8")))
