"""What every condition is, and what a check returns (DESIGN.md §1–§2).

A :class:`Condition` is one row of DESIGN.md's table: an id such as
``mclf.decrease[s1]``, the paper reference, and a margin function on history
batches (positive or zero = holds, negative = violated, NaN = undefined there).
Checking a condition produces a :class:`ConditionResult` whose ``status`` means
exactly DESIGN.md §2:

* ``proved`` — a certificate that ``certify verify`` re-checks exactly,
* ``passed`` — ``samples`` histories and an adversarial search found no violation,
* ``falsified`` — a :class:`Counterexample` re-evaluated independently,
* ``inconclusive`` — anything else, with the reason (NaN is never a pass).

The ``certify-result/1`` JSON document is :meth:`CheckReport.to_json`.
"""

from __future__ import annotations

import hashlib
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from certify import _display
from certify.errors import UsageError
from certify.numeric.history import History

if TYPE_CHECKING:
    from certify.model.system import Model

__all__ = [
    "STATUSES",
    "CheckReport",
    "CheckSettings",
    "Condition",
    "ConditionResult",
    "Counterexample",
    "MarginCondition",
    "Progress",
    "Status",
    "combine_exit_code",
    "counterexample_history",
    "histogram_margins",
    "history_counterexample",
    "relative_margin",
    "relative_violation",
    "stream",
    "within_tolerance",
]

#: ``progress(fraction_done)`` — called by long checks; ``None`` = silent.
Progress = Callable[[float], None]

Status = Literal["proved", "passed", "falsified", "inconclusive"]
STATUSES: tuple[Status, ...] = ("proved", "passed", "falsified", "inconclusive")
RESULT_FORMAT = "certify-result/1"


def _finite_or_none(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class CheckSettings:
    """How hard to look.  Validated at construction (errors echo the bad value).

    ``rel_tol``/``abs_tol``: the non-strict reading of DESIGN.md §1 item 11 — a margin
    counts as violated only when ``margin < −(abs_tol + rel_tol · scale)``, where
    ``scale`` is the size of the terms involved (``|L_fV1| + |D⁺V2| + ρ(V) + Σγ(V_j)``
    and likewise for barriers), so round-off neither passes nor fails a condition.
    """

    samples: int = 20_000
    seed: int = 0
    rel_tol: float = 1e-9
    abs_tol: float = 1e-12
    search: bool = True
    search_starts: int = 16
    search_iterations: int = 200
    nodes: int = 6

    def __post_init__(self) -> None:
        if not isinstance(self.samples, int) or self.samples < 1:
            raise UsageError(f"samples={self.samples!r} must be a positive integer")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise UsageError(f"seed={self.seed!r} must be a non-negative integer")
        for name in ("rel_tol", "abs_tol"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise UsageError(f"{name}={v!r} must be a finite non-negative number")
        if self.nodes < 2:
            raise UsageError(f"nodes={self.nodes!r} must be at least 2")

    def rng(self, salt: str) -> np.random.Generator:
        """A generator for one condition: same seed and id ⇒ same stream, whatever else runs."""
        return stream(self.seed, salt)


def _key_words(key: str) -> list[int]:
    # a cryptographic digest of the key's bytes: distinct keys get unrelated entropy words
    digest = hashlib.blake2b(key.encode("utf-8"), digest_size=16).digest()
    return [int.from_bytes(digest[k:k + 4], "little") for k in range(0, 16, 4)]


def stream(seed: int, key: str, *indices: int) -> np.random.Generator:
    """The random stream of ``key`` (a condition id, or a sampling unit's name) under ``seed``.

    ``numpy.random.SeedSequence`` over the seed, a BLAKE2b digest of the key's bytes and any
    block ``indices``: the same arguments give the same stream in every process, and distinct
    keys give independent streams.
    """
    return np.random.default_rng(np.random.SeedSequence([int(seed), *_key_words(key), *map(int, indices)]))


def relative_violation(margin: np.ndarray, scale: np.ndarray, settings: CheckSettings) -> np.ndarray:
    """``True`` where ``margin`` is violated beyond the tolerance of DESIGN.md §1 item 11."""
    return margin < -(settings.abs_tol + settings.rel_tol * np.abs(scale))


def within_tolerance(margin: np.ndarray, scale: np.ndarray, settings: CheckSettings) -> np.ndarray:
    """``True`` where ``|margin|`` is inside the tolerance: equality cases of DESIGN.md §1 item 11."""
    return np.abs(margin) <= settings.abs_tol + settings.rel_tol * np.abs(scale)


def relative_margin(m: np.ndarray, scale: np.ndarray, settings: CheckSettings) -> np.ndarray:
    """``m / (|scale| + abs_tol/rel_tol)``: a margin relative to its terms (ranking, search).

    The floor makes the ranking the verdict's own order (DESIGN.md §1 item 11): a finite
    margin is violated iff its relative margin is ``< −rel_tol``, so violations always rank
    ahead of equality cases.  Without it, where the terms cancel (``scale`` = 0, e.g. on the
    diagonal ``x = x(t−τ)`` of an indefinite quadratic form) the margin is round-off divided
    by ~0, ranks near −10²⁸⁴, and takes every candidate and search start from the true
    violations beside it.  A non-finite scale counts as 0, as in the verdict; with ``rel_tol = 0``
    the margin itself ranks (in units of ``abs_tol``)."""
    s = np.abs(np.asarray(scale, dtype=float))
    s = np.where(np.isfinite(s), s, 0.0)
    with np.errstate(all="ignore"):
        if settings.rel_tol > 0:
            return m / np.maximum(s + settings.abs_tol / settings.rel_tol, 1e-300)
        # no relative tolerance: violated iff m < −abs_tol, so the margin itself ranks
        return np.asarray(m, dtype=float) / max(settings.abs_tol, 1e-300)


@dataclass(frozen=True)
class Counterexample:
    """A concrete history violating a condition, re-evaluated independently.

    ``theta`` and ``states`` describe the history on a grid (jumps as repeated θ);
    ``points`` are point values at feature instants that differ from the pieces.
    ``margin`` is the margin as found, ``reevaluated_margin`` the one recomputed with
    finer quadrature and higher precision; ``features`` the feature values there.
    """

    theta: Sequence[float]
    states: Mapping[str, Sequence[float]]
    margin: float
    reevaluated_margin: float
    features: Mapping[str, float]
    points: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    extra: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "theta": [float(t) for t in self.theta],
            "states": {k: [float(v) for v in vs] for k, vs in self.states.items()},
            "points": {k: {s: float(v) for s, v in d.items()} for k, d in self.points.items()},
            "margin": float(self.margin),
            "reevaluated_margin": float(self.reevaluated_margin),
            "features": {k: float(v) for k, v in self.features.items()},
            **({"extra": dict(self.extra)} if self.extra else {}),
        }


@dataclass(frozen=True)
class ConditionResult:
    """The verdict on one condition, with its evidence."""

    id: str
    kind: str
    ref: str
    subject: str  # subsystem or barrier name ("" for network-wide conditions)
    status: Status
    samples: int
    worst_margin: float | None
    message: str
    counterexample: Counterexample | None = None
    evidence: Mapping[str, Any] = field(default_factory=dict)
    subject_kind: Literal["subsystem", "barrier", "network"] = "subsystem"

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status={self.status!r} must be one of {STATUSES}")
        if self.status == "falsified" and self.counterexample is None and not self.evidence.get(
            "violation"
        ):
            raise ValueError(f"{self.id}: a falsified result needs a counterexample or a violation")

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "id": self.id,
            "kind": self.kind,
            "ref": self.ref,
            self.subject_kind if self.subject_kind != "network" else "subject": self.subject or None,
            "status": self.status,
            "samples": int(self.samples),
            "worst_margin": _finite_or_none(self.worst_margin),
            "message": self.message,
            "counterexample": None if self.counterexample is None else self.counterexample.to_json(),
        }
        if self.evidence:
            out["evidence"] = _jsonable(self.evidence)
        return out

    def _repr_html_(self) -> str:  # Jupyter's rich display
        return _display.html(self)

    def _repr_markdown_(self) -> str:
        return _display.markdown(self)


def _jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.floating | float):
        return _finite_or_none(float(x))
    if isinstance(x, np.integer):
        return int(x)
    return x


class Condition(ABC):
    """One checkable hypothesis of the paper (a row of DESIGN.md §1's table)."""

    #: e.g. ``"mclf.decrease"``
    kind: str
    #: e.g. ``"Def. 4(ii), eq. (5)"``
    ref: str
    subject: str
    subject_kind: Literal["subsystem", "barrier", "network"] = "subsystem"

    @property
    def id(self) -> str:
        return f"{self.kind}[{self.subject}]" if self.subject else self.kind

    @abstractmethod
    def check(self, settings: CheckSettings) -> ConditionResult:
        """Decide the condition with evidence (see the module docstring for the words)."""


def check_guarded(cond: Condition, settings: CheckSettings) -> ConditionResult:
    """``cond.check(settings)``, or *inconclusive* with the reason if it runs out of memory: a
    term as sharp as ``exp(−1e8·…)`` can make a search's algebra (sympy's factoring) or arrays
    explode, and one such condition must not end the check of all the others."""
    try:
        return cond.check(settings)
    except MemoryError:
        return ConditionResult(
            cond.id, cond.kind, cond.ref, cond.subject, "inconclusive", 0, None,
            "inconclusive: the check of this condition ran out of memory (a very sharp term of the "
            "model, e.g. exp(-1e8*...), can make its search's algebra or arrays explode); nothing "
            "was decided", evidence={"error": "MemoryError"}, subject_kind=cond.subject_kind)


class MarginCondition(Condition):
    """A condition read as a margin ``m(φ) ≥ 0`` on a domain of histories (DESIGN.md §1).

    The pipeline every checker runs — sample the domain, evaluate the margin, search for a
    worse history, re-evaluate the worst independently, decide
    (:mod:`certify.conditions.verdict`) — and the fuzzer (:mod:`certify.search.fuzz`)
    drive these hooks; the full checker's groups (Lyapunov, barrier, sliding) implement
    them, and the local checker evaluates the same conditions' margins on neighbourhoods.

    * :meth:`domain_samples` — ``n`` histories of the domain (on any constraint set);
    * :meth:`prepare` — arbitrary histories moved into the domain (those that fail dropped);
    * :meth:`in_domain` — which histories of a batch lie in the domain;
    * :meth:`margin` — vectorised ``(margin, scale)`` on histories of the domain;
    * :meth:`margin_expr` — the same as sympy expressions, for re-evaluation;
    * :meth:`confirm` — the falsified result if re-evaluation confirms a violation at a
      history, else ``None``.
    """

    #: the constraint set the condition bites on (``{b_i = 0}``, ``{L_gB1 = 0}``; () if none)
    constraint_exprs: tuple[Any, ...] = ()

    def __init__(self, model: Model, subject: str):
        self.model = model
        self.subject = subject

    def domain_samples(self, n: int, rng: np.random.Generator) -> History:
        raise NotImplementedError

    def prepare(self, hist: History) -> History:
        return hist

    def in_domain(self, hist: History) -> np.ndarray:
        return np.ones(hist.batch, dtype=bool)

    def margin(self, hist: History, *, nodes: int = 6) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def margin_expr(self) -> tuple[Any, Any]:
        raise NotImplementedError

    def confirm(self, h: History, settings: CheckSettings, found: float) -> ConditionResult | None:
        raise NotImplementedError


@dataclass(frozen=True)
class CheckReport:
    """All results for one model: the ``certify-result/1`` document."""

    model: str
    seed: int
    conditions: tuple[ConditionResult, ...]
    certify_version: str
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def summary(self) -> dict[str, int]:
        return {s: sum(1 for c in self.conditions if c.status == s) for s in STATUSES}

    def to_json(self) -> dict[str, Any]:
        return {
            "format": RESULT_FORMAT,
            "model": self.model,
            "seed": self.seed,
            "certify_version": self.certify_version,
            "conditions": [c.to_json() for c in self.conditions],
            "summary": self.summary,
            **_jsonable(dict(self.extra)),
        }

    @property
    def exit_code(self) -> int:
        return combine_exit_code([c.status for c in self.conditions])

    def _repr_html_(self) -> str:  # Jupyter's rich display
        return _display.html(self)

    def _repr_markdown_(self) -> str:
        return _display.markdown(self)


def histogram_margins(cond: Condition, settings: CheckSettings, n: int,
                      result: ConditionResult | None = None) -> tuple[np.ndarray | None, str]:
    """Normalised margins ``m/(1+|scale|)`` of ``cond`` on ``n`` fresh histories of its domain,
    for the report's histograms; ``(None, why not)`` when there are none.

    ``result``, the condition's check: a condition whose ``histogram_note(result)`` says why
    there is nothing to draw (a domain its check proved empty) is not re-sampled.

    Only conditions that expose ``domain_samples``, ``prepare`` and ``margin`` (the margin
    protocol of :class:`MarginCondition`, implemented by the barrier and sliding groups) can be
    re-sampled.  The stream is ``settings.rng(id + "/report")``: deterministic and independent of
    the check's, so it does not matter whether the check ran first in the same process."""
    dom, mar, prep = (getattr(cond, k, None) for k in ("domain_samples", "margin", "prepare"))
    note = getattr(cond, "histogram_note", None)
    if result is not None and note is not None and (why := note(result)):
        return None, why
    try:
        if dom is None or mar is None or prep is None:
            raise NotImplementedError
        hist = prep(dom(n, settings.rng(cond.id + "/report")))
        if hist.batch == 0:
            # the margin hooks need at least one history; an empty draw is the finding
            onto = " projected onto its constraint set" if getattr(cond, "constraint_exprs", ()) else ""
            return None, f"no history of its domain was found in {n} draws{onto}: nothing to draw"
        m, s = mar(hist, nodes=settings.nodes)
        with np.errstate(all="ignore"):
            return np.asarray(m / (1.0 + np.abs(s)), dtype=float), ""
    except NotImplementedError:
        return None, ("no per-history margin hook for this condition (its evidence is the worst margin, "
                      "the search and the verdict above)")
    except Exception as exc:  # a sampling failure must not hide the rest of the report
        return None, f"re-sampling for the histogram failed: {type(exc).__name__}: {exc}"


def combine_exit_code(statuses: Sequence[str]) -> int:
    """0: all proved/passed; 1: some falsified; 3: none falsified, some inconclusive."""
    if any(s == "falsified" for s in statuses):
        return 1
    if any(s == "inconclusive" for s in statuses):
        return 3
    return 0


def history_counterexample(
    model: Model,
    hist: History,
    margin: float,
    reevaluated_margin: float,
    features: Mapping[str, float],
    extra: Mapping[str, Any] | None = None,
    *,
    per_piece: int | None = None,
) -> Counterexample:
    """A :class:`Counterexample` from a single-history batch.

    ``theta``/``states`` list the ends of every linear piece (a jump shows as a
    repeated θ), which determines the history exactly; point values that differ from
    the pieces (PC histories may differ on a null set) go to ``points`` keyed by θ.
    With ``per_piece``, ``theta``/``states`` are instead ``per_piece`` evenly spaced
    values on every piece (ends included, :meth:`History.grid`, the layout a plot reads)
    and ``points`` holds every point value.
    """
    if hist.batch != 1:
        raise UsageError(f"a counterexample is one history; got a batch of {hist.batch}")
    if per_piece is not None:
        grid, gv = hist.grid(per_piece)
        pts = {repr(float(t)): {s: float(v[0, j]) for j, s in enumerate(model.states)}
               for t, v in hist.points.items()}
        return Counterexample(grid.tolist(), {s: gv[0, j].tolist() for j, s in enumerate(model.states)},
                              margin, reevaluated_margin, features, pts, dict(extra or {}))
    theta: list[float] = []
    vals: list[np.ndarray] = []
    for k in range(hist.edges.size - 1):
        theta += [float(hist.edges[k]), float(hist.edges[k + 1])]
        vals += [hist.left[0, :, k], hist.right[0, :, k]]
    arr = np.array(vals)  # (2P, n)
    states = {name: arr[:, j].tolist() for j, name in enumerate(model.states)}
    points: dict[str, dict[str, float]] = {}
    for t, v in sorted(hist.points.items()):
        piece = History(hist.edges, hist.left, hist.right).value_at(t)[0]
        diff = {name: float(v[0, j]) for j, name in enumerate(model.states) if v[0, j] != piece[j]}
        if diff:
            points[repr(float(t))] = diff
    return Counterexample(theta, states, float(margin), float(reevaluated_margin), dict(features),
                          points, dict(extra or {}))


def counterexample_history(model: Model, cex: Counterexample, fill: np.ndarray) -> History:
    """The history a piece-end :class:`Counterexample` describes (the inverse of
    :func:`~certify.conditions.base.history_counterexample`); states it does not list take
    the values ``fill`` (e.g. ``x*``)."""
    theta = np.asarray(cex.theta, dtype=float)
    if theta.size < 2 or theta.size % 2:
        raise ValueError("a counterexample lists the two ends of every piece")
    edges = np.append(theta[0::2], theta[-1])
    P = theta.size // 2
    left = np.repeat(np.asarray(fill, dtype=float)[:, None], P, axis=1)[None].copy()
    right = left.copy()
    for j, name in enumerate(model.states):
        v = cex.states.get(name)
        if v is not None:
            v = np.asarray(v, dtype=float)
            left[0, j], right[0, j] = v[0::2], v[1::2]
    hist = History(edges, left, right)
    points = {}
    for t, vals in cex.points.items():
        p = hist.value_at(float(t)).copy()
        for name, v in vals.items():
            p[0, model.states.index(name)] = float(v)
        points[float(t)] = p
    return History(edges, left, right, points) if points else hist
