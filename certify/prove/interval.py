"""Rigorous interval branch-and-bound covers for non-polynomial margins (DESIGN.md §2).

A margin ``m`` (a sympy expression over lifted features, DESIGN §1) must be positive —
or non-negative — on a box of feature space, possibly minus a ball around the
equilibrium where margins vanish.  :func:`prove_positive` bisects the box until every
piece has an enclosure of ``m`` (python-flint ``arb``, see :mod:`._arb_eval`) with lower
bound > 0 (≥ 0 with ``nonneg``), or is inside the excluded ball, or is small and still
straddles zero.  The result is an :class:`IntervalProof`: verdict **proved** (a bisection
tree that :func:`verify_interval` re-checks from scratch), **falsified** (a rational point
where ``m`` is certainly negative, by an arb evaluation at high precision), or
**inconclusive** (the boxes left undecided, and why).

What a proof states (DESIGN §2, "the region it covers is stated"):

    for all x in root_box with ‖x − c‖ > r:   m(x) > 0      (m(x) ≥ 0 with nonneg)

where the ball ``‖x − c‖ ≤ r`` (max-norm ``"inf"`` or Euclidean ``"2"``) is the excluded
region, absent when no ball is given.  With a ``constraint`` ``g`` the claim is only for
the points of the box with ``g(x) ≥ 0``: a box on which the natural enclosure of ``g`` is
certainly negative (upper bound < 0) is a leaf ``outside`` — the verifier recomputes that
enclosure too.  (Used to prove that a set ``{N = 0} ∩ {g ≥ 0}`` is empty, by proving
``Σ N_j² > 0`` there: :mod:`certify.prove.emptiness`.)  The region is the box minus a ball
of stated radius.  The alternative, a *normalised* margin such as ``m/‖x‖²``, is a
different expression: the caller builds it, and the proof names the expression it proves
(``srepr``), so the proof states which one was used.

Decisions use only exact rationals (box edges, split points, the ball test) and arb
enclosures compared exactly with 0 — no floats.  Floats appear only in the search order
heuristic of the prover, never in a verdict or in the verifier.

Enclosure methods, per leaf (both rigorous):
- ``natural``: the interval extension of ``m`` (one pass of interval arithmetic);
- ``centered``: the mean-value form ``m(c) + Σ_i ∂_i m(X) · (X_i − c_i)`` with ``c`` the
  box midpoint and the gradient compiled the same way from ``sympy.diff``.  Used only when
  ``m`` is built from functions analytic on their open domains (no Abs/Min/Max/atan2) and
  both the natural enclosure and the gradient enclosure are finite on the box, so ``m`` is
  C¹ on the box and the mean-value theorem applies.
"""

from __future__ import annotations

import heapq
import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Literal

import sympy
from flint import ctx, fmpq

from certify.errors import ProofFileError, UsageError
from certify.prove._arb_eval import (
    Interval,
    arb_evaluator,
    exact_to_fmpq,
    hull_ball,
    to_fmpq,
)
from certify.prove.enclosure import (
    Encloser,
    ExcludedBall,
    box_inside_ball,
    certifies,
    enclosure_json,
    parse_q,
    point_outside_ball,
    q_str,
)

__all__ = [
    "ExcludedBall",
    "IntervalProof",
    "arb_evaluator",
    "prove_positive",
    "verify_interval",
]

PROOF_KIND = "certify.interval-cover"
PROOF_VERSION = 1
CEX_PREC = 256  # bits for re-evaluating a candidate counterexample

Verdict = Literal["proved", "falsified", "inconclusive"]


# --------------------------------------------------------------------------- the proof


@dataclass(frozen=True)
class IntervalProof:
    """Outcome of :func:`prove_positive`; :meth:`to_json` is the proof file.

    ``tree`` is the bisection tree: a node is ``{"split": {"dim", "var", "at"},
    "children": [lower, upper]}`` or a leaf ``{"leaf": kind, ...}`` with kind
    ``certified`` (plus ``method`` and ``enclosure``: exact decimals lo/hi containing the arb
    enclosure), ``excluded``,
    ``outside`` (the constraint ``g`` is certainly < 0 there; plus ``constraint_enclosure``),
    ``undecided`` or ``open`` (budget ran out).  ``counterexample`` (falsified only) maps
    symbol names to rational strings, with the high-precision enclosure of ``m`` there.
    """

    expr: sympy.Expr
    symbols: tuple[sympy.Symbol, ...]
    box: tuple[tuple[fmpq, fmpq], ...]
    verdict: Verdict
    reason: str
    tree: dict[str, Any]
    parameters: dict[str, Any]
    exclude: dict[str, Any] | None
    counterexample: dict[str, Any] | None = None
    undecided: tuple[tuple[tuple[fmpq, fmpq], ...], ...] = ()
    stats: dict[str, Any] = field(default_factory=dict)
    constraint: sympy.Expr | None = None

    def __post_init__(self) -> None:
        if self.verdict not in ("proved", "falsified", "inconclusive"):
            raise ValueError(f"verdict={self.verdict!r} must be proved/falsified/inconclusive")
        if self.verdict == "falsified" and self.counterexample is None:
            raise ValueError("a falsified IntervalProof needs a counterexample")

    @property
    def proved(self) -> bool:
        return self.verdict == "proved"

    @property
    def statement(self) -> str:
        rel = "≥ 0" if self.parameters["nonneg"] else "> 0"
        box = " × ".join(f"[{q_str(lo)}, {q_str(hi)}]" for lo, hi in self.box)
        names = ", ".join(str(s) for s in self.symbols)
        s = f"m({names}) {rel} for all ({names}) in {box}"
        if self.exclude is not None:
            c = ", ".join(self.exclude["center"])
            s += (f" with ‖x − ({c})‖_{self.exclude['norm']} > {self.exclude['radius']}")
        if self.constraint is not None:
            s += f" with g({names}) ≥ 0"
        s += f", where m = {self.expr}"
        return s + (f" and g = {self.constraint}" if self.constraint is not None else "")

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": PROOF_KIND,
            "version": PROOF_VERSION,
            "verdict": self.verdict,
            "reason": self.reason,
            "statement": self.statement,
            "expr": sympy.srepr(self.expr),
            "expr_str": str(self.expr),
            "symbols": [str(s) for s in self.symbols],
            "box": [[q_str(lo), q_str(hi)] for lo, hi in self.box],
            "exclude": self.exclude,
            **({} if self.constraint is None else {"constraint": {
                "expr": sympy.srepr(self.constraint), "expr_str": str(self.constraint),
                "relation": ">= 0"}}),
            "parameters": self.parameters,
            "produced_by": ("certify.prove.interval.prove_positive: best-first bisection at "
                            "exact midpoints; leaves enclosed with python-flint arb"),
            "tree": self.tree,
            "counterexample": self.counterexample,
            "undecided": [[[q_str(lo), q_str(hi)] for lo, hi in b] for b in self.undecided],
            "stats": self.stats,
        }

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent)


# --------------------------------------------------------------------------- the prover


def _normalise_box(box: Mapping[sympy.Symbol, tuple[Any, Any]]
                   ) -> tuple[tuple[sympy.Symbol, ...], tuple[tuple[fmpq, fmpq], ...]]:
    if not isinstance(box, Mapping) or not box:
        raise UsageError(f"box={box!r} must be a non-empty dict symbol -> (lo, hi)")
    syms, edges = [], []
    for s, lohi in box.items():
        if not isinstance(s, sympy.Symbol):
            raise UsageError(f"box key {s!r} must be a sympy Symbol")
        try:
            lo, hi = lohi
            qlo, qhi = to_fmpq(lo), to_fmpq(hi)
        except (TypeError, ValueError) as exc:
            raise UsageError(f"box[{s}]={lohi!r} must be a pair of exact numbers "
                             f"(int, Fraction, sympy Rational, 'p/q'): {exc}") from None
        if not qlo <= qhi:
            raise UsageError(f"box[{s}]={lohi!r}: lower end exceeds upper end")
        syms.append(s)
        edges.append((qlo, qhi))
    return tuple(syms), tuple(edges)


def _to_exclude(exclude_ball: Any) -> ExcludedBall | None:
    if exclude_ball is None or isinstance(exclude_ball, ExcludedBall):
        return exclude_ball
    try:
        center, radius = exclude_ball
    except (TypeError, ValueError):
        raise UsageError(f"exclude_ball={exclude_ball!r} must be (center dict, radius), an "
                         "ExcludedBall, or None") from None
    return ExcludedBall(center, radius)


def prove_positive(
    expr: sympy.Expr,
    box: Mapping[sympy.Symbol, tuple[Any, Any]],
    *,
    exclude_ball: ExcludedBall | tuple[Mapping[Any, Any], Any] | None = None,
    nonneg: bool = False,
    max_boxes: int = 200_000,
    min_width: Any = Fraction(1, 2**20),
    time_limit: float | None = None,
    centered: bool = True,
    split: Literal["widest", "smear"] = "widest",
    prec: int = 53,
    constraint: sympy.Expr | None = None,
    stop_at_undecided: bool = False,
    dive: bool = False,
) -> IntervalProof:
    """Branch-and-bound proof that ``expr > 0`` (``≥ 0`` with ``nonneg``) on ``box``,
    minus ``exclude_ball`` — the margin conditions of DESIGN §1 (Def. 4–6, eqs. (5), (8))
    once lifted to feature space, for margins SOS cannot handle (sin, 1/h, sqrt …).

    ``box`` maps each symbol to ``(lo, hi)`` exact rationals (floats are taken exactly).
    ``min_width`` is *relative*: a box is small when each side is at most ``min_width``
    times the root box's side (features live on different scales).  ``max_boxes`` bounds
    the boxes processed; ``time_limit`` (seconds) makes the outcome depend on machine
    speed, so it is off by default.  ``split="widest"`` bisects the relatively widest side;
    ``"smear"`` the side with the largest ``|∂m/∂x_i|·width_i`` (falls back to widest when
    no gradient enclosure is available, e.g. for Abs/Min/Max/atan2 or where ``m`` is
    undefined).  ``prec`` is arb's working precision in bits.

    ``constraint`` ``g`` restricts the claim to ``{x in box : g(x) ≥ 0}`` (boxes where
    ``g`` is certainly negative become ``outside`` leaves).  ``stop_at_undecided`` ends the
    search at the first small box that still straddles zero (no proof is possible then, so
    the rest of the work is wasted); ``dive`` examines, among boxes whose enclosures reach
    equally low, the newest first (depth-first), so such a box surfaces after about
    ``depth`` steps instead of a breadth-first sweep.  Neither changes a proof: whether a
    box is certified, excluded or split depends on the box alone, so the tree of a proved
    search is the same in any order.

    The search is deterministic (no randomness): same arguments ⇒ same proof.
    """
    if not isinstance(expr, sympy.Basic):
        raise UsageError(f"expr={expr!r} must be a sympy expression")
    symbols, root = _normalise_box(box)
    extra = expr.free_symbols - set(symbols)
    if constraint is not None:
        if not isinstance(constraint, sympy.Basic):
            raise UsageError(f"constraint={constraint!r} must be a sympy expression")
        extra |= constraint.free_symbols - set(symbols)
    if extra:
        raise UsageError(f"expression has symbols {sorted(map(str, extra))} not in the box "
                         f"{[str(s) for s in symbols]}; give them a range")
    if not isinstance(max_boxes, int) or max_boxes < 1:
        raise UsageError(f"max_boxes={max_boxes!r} must be a positive integer")
    try:
        mw = to_fmpq(min_width)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"min_width={min_width!r} must be an exact number: {exc}") from None
    if not mw > 0:
        raise UsageError(f"min_width={min_width!r} must be positive")
    if time_limit is not None and not time_limit > 0:
        raise UsageError(f"time_limit={time_limit!r} must be positive seconds or None")
    if split not in ("widest", "smear"):
        raise UsageError(f"split={split!r} must be 'widest' or 'smear'")
    if not isinstance(prec, int) or not 16 <= prec <= 100_000:
        raise UsageError(f"prec={prec!r} must be an integer number of bits in [16, 100000]")

    excl = _to_exclude(exclude_ball)
    ball = excl.resolved(symbols) if excl is not None else None
    exclude_json = None
    if excl is not None and ball is not None:
        exclude_json = {"center": {str(s): q_str(c) for s, c in zip(symbols, ball[0])},
                        "radius": q_str(ball[1]), "norm": excl.norm}
    parameters = {"nonneg": bool(nonneg), "prec": prec, "max_boxes": max_boxes,
                  "min_width": q_str(mw), "min_width_is_relative": True,
                  "time_limit": time_limit, "centered": bool(centered), "split": split}
    if constraint is not None or stop_at_undecided or dive:
        parameters.update(stop_at_undecided=bool(stop_at_undecided), dive=bool(dive))

    with ctx.workprec(prec):
        # the gradient serves the centred form and the smear rule; compile it for either
        enc = Encloser(expr, symbols, centered or split == "smear")
        genc = None if constraint is None else Encloser(constraint, symbols, centered=False)
        return _search(expr, symbols, root, enc, ball, exclude_json, excl, bool(nonneg),
                       max_boxes, mw, time_limit, split, parameters, bool(centered),
                       genc, constraint, bool(stop_at_undecided), bool(dive))


def _search(expr, symbols, root, enc: Encloser, ball, exclude_json, excl, nonneg,
            max_boxes, mw, time_limit, split, parameters, use_centered,
            genc: Encloser | None = None, constraint: sympy.Expr | None = None,
            stop_at_undecided: bool = False, dive: bool = False) -> IntervalProof:
    t0 = time.perf_counter()
    # a variable neither the margin nor the constraint reads never changes an enclosure:
    # it is not split, and "small" is judged on the others
    read = expr.free_symbols | (constraint.free_symbols if constraint is not None else set())
    live = [i for i, s in enumerate(symbols) if s in read] or list(range(len(symbols)))
    root_w = [hi - lo if i in live else fmpq(0) for i, (lo, hi) in enumerate(root)]
    min_w = [w * mw for w in root_w]
    norm = excl.norm if excl is not None else "inf"
    tree: dict[str, Any] = {}
    heap: list[tuple[float, int, tuple[tuple[fmpq, fmpq], ...], dict[str, Any]]] = []
    counter = 0
    heapq.heappush(heap, (0.0, counter, root, tree))
    processed = certified = excluded = outside = 0
    methods = {"natural": 0, "centered": 0}
    undecided: list[tuple[tuple[fmpq, fmpq], ...]] = []
    cex: dict[str, Any] | None = None
    budget_reason = ""

    def finish(verdict: Verdict, reason: str) -> IntervalProof:
        for _k, _c, _b, node in heap:
            node.clear()
            node["leaf"] = "open"
        stats = {"boxes_processed": processed, "leaves_certified": certified,
                 "leaves_excluded": excluded,
                 **({"leaves_outside": outside} if genc is not None else {}),
                 "leaves_undecided": len(undecided),
                 "leaves_open": len(heap), "by_method": dict(methods),
                 "seconds": round(time.perf_counter() - t0, 6)}
        return IntervalProof(expr=expr, symbols=symbols, box=root, verdict=verdict,
                             reason=reason, tree=tree, parameters=parameters,
                             exclude=exclude_json, counterexample=cex,
                             undecided=tuple(undecided), stats=stats, constraint=constraint)

    while heap:
        if processed >= max_boxes:
            budget_reason = f"budget exhausted: max_boxes={max_boxes} boxes processed"
            break
        if time_limit is not None and time.perf_counter() - t0 > time_limit:
            budget_reason = f"budget exhausted: time_limit={time_limit}s"
            break
        _key, _c, bx, node = heapq.heappop(heap)
        processed += 1
        if ball is not None and box_inside_ball(bx, ball[0], ball[1], norm):
            node["leaf"] = "excluded"
            excluded += 1
            continue
        if genc is not None:
            gv = genc.natural(bx)
            if gv is not None and gv[1] < 0:
                node.update(leaf="outside", constraint_enclosure=enclosure_json(gv))
                outside += 1
                continue
        nat = enc.natural(bx)
        if certifies(nat, nonneg):
            node.update(leaf="certified", method="natural", enclosure=enclosure_json(nat))
            certified += 1
            methods["natural"] += 1
            continue
        # the gradient only where the natural form failed (it costs n more evaluations),
        # and only where m is defined on the box (the mean-value theorem needs C¹)
        grad = enc.gradient(bx) if nat is not None and enc.grad is not None else None
        best = nat
        if nat is not None and grad is not None and use_centered:
            cen = enc.centered(bx, grad)
            if certifies(cen, nonneg):
                node.update(leaf="certified", method="centered", enclosure=enclosure_json(cen))
                certified += 1
                methods["centered"] += 1
                continue
            if cen is not None:
                best = (max(nat[0], cen[0]), min(nat[1], cen[1]))
        small = all(hi - lo <= w for i, ((lo, hi), w) in enumerate(zip(bx, min_w)) if i in live)
        if (best is not None and best[1] < 0) or small:
            found = _find_counterexample(enc, bx, ball, norm, genc)
            if found is not None:
                cex = found
                node["leaf"] = "undecided"
                undecided.append(bx)
                return finish("falsified", "margin certainly negative at the "
                              f"counterexample (arb, {CEX_PREC} bits)")
        if small:
            node["leaf"] = "undecided"
            undecided.append(bx)
            if stop_at_undecided:
                return finish("inconclusive", "a box below min_width still straddles zero "
                              "(or the margin may be undefined there) and no point in it "
                              "violates; search stopped there (stop_at_undecided)")
            continue
        d = _split_dim(bx, root_w, grad if split == "smear" else None)
        lo, hi = bx[d]
        at = (lo + hi) / 2
        left = (*bx[:d], (lo, at), *bx[d + 1:])
        right = (*bx[:d], (at, hi), *bx[d + 1:])
        lchild: dict[str, Any] = {}
        rchild: dict[str, Any] = {}
        node["split"] = {"dim": d, "var": str(symbols[d]), "at": q_str(at)}
        node["children"] = [lchild, rchild]
        # best-first: the box whose enclosure reaches lowest is examined first, so a
        # counterexample surfaces early; the float is an ordering heuristic only.
        key = float(best[0]) if best is not None else float("-inf")
        for child_box, child in ((right, rchild), (left, lchild)) if dive else \
                ((left, lchild), (right, rchild)):
            counter += 1
            heapq.heappush(heap, (key, -counter if dive else counter, child_box, child))
    if undecided:
        return finish("inconclusive",
                      f"{len(undecided)} box(es) below min_width still straddle zero (or "
                      "the margin may be undefined there) and no point in them violates")
    if budget_reason:
        return finish("inconclusive", budget_reason)
    return finish("proved", "every leaf has a certified enclosure or lies in the excluded "
                  "ball" + (" or outside the constraint set" if genc is not None else ""))


def _split_dim(bx, root_w, grad: list[Interval] | None) -> int:
    if grad is not None:
        # smear heuristic: largest |∂m/∂x_i| · width_i
        scores = []
        for (lo, hi), g in zip(bx, grad):
            mag = max(abs(float(g[0])), abs(float(g[1])))
            scores.append(mag * float(hi - lo))
        if max(scores) > 0:
            return max(range(len(scores)), key=lambda i: (scores[i], -i))
    rel = [(hi - lo) / w if w > 0 else fmpq(0) for (lo, hi), w in zip(bx, root_w)]
    best = 0
    for i in range(1, len(rel)):
        if rel[i] > rel[best]:
            best = i
    return best


def _find_counterexample(enc: Encloser, bx, ball, norm,
                         genc: Encloser | None = None) -> dict[str, Any] | None:
    """A rational point of ``bx`` outside the excluded ball (and with the constraint
    certainly ≥ 0) where ``m`` is certainly < 0 at high precision: the midpoint first, then
    (for up to 8 dimensions) the corners."""
    mids = tuple((lo + hi) / 2 for lo, hi in bx)
    candidates = [mids]
    if len(bx) <= 8:
        for mask in range(2 ** len(bx)):
            candidates.append(tuple(hi if mask >> i & 1 else lo
                                    for i, (lo, hi) in enumerate(bx)))
    with ctx.workprec(CEX_PREC):
        for p in candidates:
            if ball is not None and not point_outside_ball(p, ball[0], ball[1], norm):
                continue
            if genc is not None:
                gv = genc.at_point(p)
                if gv is None or not gv[0] >= 0:
                    continue
            v = enc.at_point(p)
            if v is not None and v[1] < 0:
                return {"point": {str(s): q_str(x) for s, x in zip(enc.symbols, p)},
                        "value": enclosure_json(v), "prec": CEX_PREC}
    return None


# --------------------------------------------------------------------------- the verifier


def verify_interval(proof_json: str | Mapping[str, Any], expr: sympy.Expr,
                    symbols: Sequence[sympy.Symbol], *,
                    nonneg: bool | None = None,
                    constraint: sympy.Expr | None = None) -> tuple[bool, str]:
    """Re-check an interval proof from scratch, with no solver and no float in the decision.

    For a **proved** file: the tree's split points lie strictly inside their boxes (exact
    rationals), so its leaves tile the root box exactly; each ``excluded`` leaf lies inside
    the excluded ball (exact test); each ``certified`` leaf's enclosure of ``expr`` is
    recomputed with arb by its stated method and must have lower bound > 0 (≥ 0 if the
    file says ``nonneg``), and the enclosure the leaf stores must contain the recomputed
    one (so every bound the file states is a true bound; a stored interval is a claim, not
    an input).  ``outside`` leaves likewise: the recomputed enclosure of the constraint has
    upper bound < 0 and lies in the stored one.  For a **falsified** file: the point is in
    the root box, outside the ball (inside ``g ≥ 0``), and ``expr`` there is certainly
    negative (arb at the recorded precision).
    ``ok`` is True when the file's verdict is confirmed; an inconclusive file confirms
    nothing and gives ``(False, reason)``.  ``expr`` and ``symbols`` come from the caller
    (the model), and must match the file's ``srepr`` and symbol names; pass ``nonneg`` to
    insist on the strict claim (``False``: a file proving only ``m ≥ 0`` is rejected).  The caller should also
    compare the file's ``box`` and ``exclude`` with the region it needs proved.
    ``constraint`` is the ``g`` of a claim on ``{g ≥ 0}`` (from the caller, compared with
    the file's ``srepr``): each ``outside`` leaf must have a recomputed natural enclosure of
    ``g`` with upper bound < 0.  A file with a constraint is rejected when the caller gives
    none (it proves less than the whole box), and the other way round.

    Raises ``ProofFileError`` if the file is not an interval proof at all; any defect in
    a well-formed file (a missing leaf, a moved split, another expression) is ``False``.
    """
    if isinstance(proof_json, (str, bytes)):
        try:
            data = json.loads(proof_json)
        except json.JSONDecodeError as exc:
            raise ProofFileError(f"interval proof is not JSON: {exc}") from None
    else:
        data = proof_json
    if not isinstance(data, Mapping) or data.get("kind") != PROOF_KIND:
        raise ProofFileError(f"not an interval proof: expected kind={PROOF_KIND!r}")
    if data.get("version") != PROOF_VERSION:
        raise ProofFileError(f"interval proof version {data.get('version')!r} is not "
                             f"supported (this certify reads version {PROOF_VERSION})")
    for key in ("verdict", "expr", "symbols", "box", "parameters", "tree"):
        if key not in data:
            raise ProofFileError(f"interval proof lacks the field {key!r}")
    symbols = tuple(symbols)
    if [str(s) for s in symbols] != list(data["symbols"]):
        return False, (f"symbols {[str(s) for s in symbols]} differ from the file's "
                       f"{data['symbols']}")
    if sympy.srepr(expr) != data["expr"]:
        return False, "the expression differs from the one the file proves"
    fc = data.get("constraint")
    if constraint is None and fc is not None:
        return False, ("the file proves the claim only where its constraint g ≥ 0 holds, but "
                       "the whole box was asked for")
    if constraint is not None:
        if not isinstance(fc, Mapping) or fc.get("relation") != ">= 0":
            return False, "the file has no constraint g ≥ 0, but one was asked for"
        if sympy.srepr(constraint) != fc.get("expr"):
            return False, "the constraint differs from the one the file states"
    box = data["box"]
    if not isinstance(box, list) or len(box) != len(symbols):
        return False, "root box has the wrong number of sides"
    root = tuple((parse_q(a, "box"), parse_q(b, "box")) for a, b in box)
    if any(not lo <= hi for lo, hi in root):
        return False, "root box has a side with lo > hi"
    params = data["parameters"]
    file_nonneg = params.get("nonneg")
    prec = params.get("prec")
    if (not isinstance(file_nonneg, bool) or not isinstance(prec, int)
            or isinstance(prec, bool) or not 16 <= prec <= 100_000):
        return False, "parameters.nonneg must be a bool and parameters.prec bits in [16, 1e5]"
    # a strict proof also proves the non-strict claim; the converse does not hold
    if nonneg is False and file_nonneg:
        return False, "the file proves only m ≥ 0, but m > 0 was asked for"
    ball = None
    norm = "inf"
    ex = data.get("exclude")
    if ex is not None:
        try:
            norm = ex["norm"]
            center = ex["center"]
            if norm not in ("inf", "2") or set(center) != {str(s) for s in symbols}:
                return False, "excluded ball must name every symbol and norm 'inf' or '2'"
            ball = (tuple(parse_q(center[str(s)], "exclude.center") for s in symbols),
                    parse_q(ex["radius"], "exclude.radius"))
        except (KeyError, TypeError):
            return False, "excluded ball is malformed"
        if ball[1] < 0:
            return False, "excluded ball has negative radius"

    verdict = data["verdict"]
    try:
        with ctx.workprec(prec):
            if verdict == "proved":
                return _verify_tree(data["tree"], expr, symbols, root, ball, norm, file_nonneg,
                                    constraint)
            if verdict == "falsified":
                return _verify_cex(data.get("counterexample"), expr, symbols, root, ball,
                                   norm, constraint)
    except ProofFileError as exc:
        return False, f"rejected: {exc}"
    return False, f"verdict is {verdict!r}: nothing to confirm ({data.get('reason', '')})"


def _verify_tree(tree, expr, symbols, root, ball, norm, nonneg,
                 constraint=None) -> tuple[bool, str]:
    # the gradient (n more compiled expressions) is built only if a leaf uses the centred form
    enc = Encloser(expr, symbols, centered=False)
    cenc: Encloser | None = None
    genc = None if constraint is None else Encloser(constraint, symbols, centered=False)
    n = len(symbols)
    stack = [(tree, root, "root")]
    leaves = excluded = outside = 0
    while stack:
        node, bx, path = stack.pop()
        if not isinstance(node, Mapping):
            return False, f"node {path} is not an object"
        if "split" in node:
            sp, ch = node.get("split"), node.get("children")
            if not isinstance(sp, Mapping) or not isinstance(ch, list) or len(ch) != 2:
                return False, f"node {path}: a split needs exactly two children"
            d = sp.get("dim")
            if not isinstance(d, int) or isinstance(d, bool) or not 0 <= d < n:
                return False, f"node {path}: split dimension {d!r} out of range"
            at = parse_q(sp.get("at"), f"node {path}")
            lo, hi = bx[d]
            if not lo < at < hi:
                return False, (f"node {path}: split point {q_str(at)} is not strictly "
                               f"inside [{q_str(lo)}, {q_str(hi)}]")
            stack.append((ch[1], (*bx[:d], (at, hi), *bx[d + 1:]), path + ".1"))
            stack.append((ch[0], (*bx[:d], (lo, at), *bx[d + 1:]), path + ".0"))
            continue
        kind = node.get("leaf")
        leaves += 1
        if kind == "excluded":
            if ball is None or not box_inside_ball(bx, ball[0], ball[1], norm):
                return False, f"leaf {path} is marked excluded but is not inside the ball"
            excluded += 1
        elif kind == "outside":
            gv = None if genc is None else genc.natural(bx)
            if gv is None or not gv[1] < 0:
                got = ("no constraint was given" if genc is None else
                       "undefined/non-finite" if gv is None else f"upper bound {gv[1]}")
                return False, (f"leaf {path} is marked outside the constraint set, but the "
                               f"recomputed enclosure of g is not < 0 ({got})")
            bad = _stored_enclosure(node, "constraint_enclosure", gv, path)
            if bad is None and not parse_q(node["constraint_enclosure"]["hi"], path) < 0:
                bad = f"leaf {path}: the stored enclosure of g does not show g < 0"
            if bad is not None:
                return False, bad
            outside += 1
        elif kind == "certified":
            method = node.get("method")
            if method == "natural":
                iv = enc.natural(bx)
            elif method == "centered":
                if cenc is None:
                    cenc = Encloser(expr, symbols, centered=True)
                if cenc.grad is None:
                    return False, (f"leaf {path}: the centred form is not valid for this "
                                   "expression (non-smooth heads)")
                # the mean-value form is only valid where m is C¹: require it as the prover does
                iv = cenc.centered(bx) if cenc.natural(bx) is not None else None
            else:
                return False, f"leaf {path}: unknown enclosure method {method!r}"
            if not certifies(iv, nonneg):
                rel = "≥ 0" if nonneg else "> 0"
                got = "undefined/non-finite" if iv is None else f"lower bound {iv[0]}"
                return False, f"leaf {path}: recomputed enclosure is not {rel} ({got})"
            bad = _stored_enclosure(node, "enclosure", iv, path)
            if bad is None:
                slo = parse_q(node["enclosure"]["lo"], path)
                if not (slo >= 0 if nonneg else slo > 0):
                    bad = f"leaf {path}: the stored enclosure does not certify the leaf"
            if bad is not None:
                return False, bad
        else:
            return False, f"leaf {path} is {kind!r}: the cover is incomplete"
    parts = [f"{leaves - excluded - outside} certified by arb"]
    if ball is not None:
        parts.append(f"{excluded} inside the excluded ball")
    if genc is not None:
        parts.append(f"{outside} outside g ≥ 0 (arb)")
    return True, (f"cover checks: {leaves} leaves tile the root box exactly, "
                  + ", ".join(parts) + "; every stored enclosure contains the recomputed one")


def _stored_enclosure(node: Mapping[str, Any], key: str, iv: Interval, path: str) -> str | None:
    """The leaf's stored enclosure is a claim too: it must contain the recomputed (rigorous)
    one, so every bound the file states is true.  ``None`` if it does, else the reason."""
    st = node.get(key)
    if not isinstance(st, Mapping) or "lo" not in st or "hi" not in st:
        return f"leaf {path}: the stored {key} (lo/hi) is missing"
    lo, hi = parse_q(st["lo"], f"leaf {path}.{key}"), parse_q(st["hi"], f"leaf {path}.{key}")
    rlo, rhi = exact_to_fmpq(iv[0]), exact_to_fmpq(iv[1])
    if not (lo <= rlo and rhi <= hi):
        return (f"leaf {path}: the stored {key} [{q_str(lo)}, {q_str(hi)}] does not contain the "
                f"recomputed one [{q_str(rlo)}, {q_str(rhi)}]")
    return None


def _verify_cex(cex, expr, symbols, root, ball, norm, constraint=None) -> tuple[bool, str]:
    if not isinstance(cex, Mapping) or not isinstance(cex.get("point"), Mapping):
        return False, "falsified file has no counterexample point"
    pt = cex["point"]
    if set(pt) != {str(s) for s in symbols}:
        return False, "counterexample must give every symbol"
    p = tuple(parse_q(pt[str(s)], "counterexample") for s in symbols)
    if not all(lo <= x <= hi for x, (lo, hi) in zip(p, root)):
        return False, "counterexample lies outside the root box"
    if ball is not None and not point_outside_ball(p, ball[0], ball[1], norm):
        return False, "counterexample lies in the excluded ball"
    cprec = cex.get("prec", CEX_PREC)
    if not isinstance(cprec, int) or not 16 <= cprec <= 100_000:
        return False, "counterexample precision must be bits in [16, 1e5]"
    enc = Encloser(expr, symbols, centered=False)
    with ctx.workprec(cprec):
        if constraint is not None:
            gv = Encloser(constraint, symbols, centered=False).at_point(p)
            if gv is None or not gv[0] >= 0:
                return False, "the counterexample is not certainly in the constraint set g ≥ 0"
        v = enc.at_point(p)
        if v is None or not v[1] < 0:
            return False, "the margin is not certainly negative at the counterexample"
        return True, f"counterexample confirmed: m ∈ {hull_ball(v)} < 0 at {dict(pt)}"

