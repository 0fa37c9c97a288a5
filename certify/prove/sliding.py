"""Theorem 3 by interval covers: ``sliding.regularity``, ``sliding.manifold``, ``sliding.boundary``.

**Non-vanishing by a cover** (method ``interval_nonvanishing``).  An expression ``E`` (the
entries of ``G_i = H_i g_i`` for regularity, ``U_i`` for (17)/(16)) is put over common
denominators, ``E_j = N_j/D_j``, and the denominators' factors are classified exactly as for
``mcbf.decrease`` (:func:`certify.prove.emptiness.split_fractions`): a factor of a barrier's
``h`` is nonzero on ``Int(S)``; every other factor ``F`` enters the bounded expression as
``F²``.  The cover (:func:`certify.prove.interval.prove_positive`, arb) shows
``Σ_j N_j² · Π F² > 0`` on the lifted box (which contains every feature vector of a
history with values in the region, integral features by the achievable-set bound
``∫w·min q ≤ ∫w q ≤ ∫w·max q``, :mod:`certify.prove.lift`) where the constraint ``g ≥ 0``
holds, so no ``N_j`` vanishes together there and ``E`` has no zero where it is defined
(where a guarded denominator vanishes, on ``∂S``, ``|E|`` is not finite, and not 0):

* ``sliding.regularity[i]``: ``g = min_k h_k`` over the barriers whose ``h`` reads only the
  cover's variables — a superset of ``S`` in those variables — so ``G_i ≠ 0`` on ``S``;
* ``sliding.manifold[i]``, eq. (17): if every barrier's ``h`` reads only ``U_i``'s
  variables, ``g = −(min_k h_k)²``, whose set ``g ≥ 0`` is ``{min_k h_k = 0} ⊃ ∂S``: then
  ``U_i ≠ 0`` on ``∂S``, which is (17).  Otherwise ``∂S`` contains histories where another
  barrier's ``h`` vanishes and ``U_i``'s variables range over all of ``S``: ``g = min_k h_k``
  as for regularity (``{U_i = 0} ∩ S = ∅``, so (17) holds vacuously);
* ``sliding.boundary[i]``, eq. (16): when, in the first case of (17), every irreducible
  factor of every ``h_k`` is a denominator factor of ``U_i`` and ``ξ(0) ∈ Int(S)`` (exact),
  ``|U_i| → ∞`` at every point of ``∂S`` (``N ≠ 0`` there, by the same cover, and ``D = 0``)
  while ``U_i(ξ)`` is finite, so ``U_i(φ)² ≥ U_i(ξ)²`` holds on ``∂S`` in the limit reading
  the checker uses.  Otherwise (16) is a genuine inequality on ``∂S`` that is not attempted.

**A certified zero** (method ``certified_zero``, falsifies regularity).  A square system
``F(y) = 0`` — the nonzero entries of ``G_i`` in their state variables, or else those of
``H_i`` (a zero of ``H_i`` is one of ``G_i = H_i g_i``) — and a rational box ``Y`` with the
Krawczyk operator ``K(Y) = c − C F(c) + (I − C J(Y))(Y − c)`` (arb ball arithmetic, ``C`` a
stored rational matrix, ``J`` the exact symbolic Jacobian) inside the interior of ``Y``:
then ``F`` has a unique zero in ``Y`` (Krawczyk 1969, Moore 1977).  Every barrier's ``h`` is
certainly ``> 0`` on ``Y`` with the other states at the stated ``fill`` point, so that zero is
in ``Int(S)``.  :func:`check_certified_zero` recomputes all of it; no float decides.
"""

from __future__ import annotations

import functools
import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np
import sympy as sp
from flint import arb, ctx, fmpq

from certify._json import canonical
from certify.conditions import catalogue
from certify.errors import ProofFileError, UsageError
from certify.model.features import THETA
from certify.prove.emptiness import MIN_WIDTH, _constant_multiple, _factors, split_fractions
from certify.prove.enclosure import Encloser, parse_q, q_str
from certify.prove.exact import format_fraction, parse_fraction
from certify.prove.interval import prove_positive, verify_interval
from certify.prove.lift import LiftedBox, constant_sign, lift, state_box
from certify.prove.proof_file import Claim, NotAttempted

__all__ = [
    "NONVANISHING",
    "ZERO",
    "box_in_int_s",
    "check_certified_zero",
    "check_nonvanishing",
    "check_termwise",
    "nonvanishing_target",
    "prove_sliding",
    "zero_system",
]

NONVANISHING = "interval_nonvanishing"
ZERO = "certified_zero"
TERMWISE = "termwise_positive"
MAX_BOXES = 20_000
KRAWCZYK_PREC = 128
KINDS = ("sliding.boundary", "sliding.manifold", "sliding.regularity")


def _used_barriers(model, variables) -> tuple[list[str], bool]:
    """Barriers whose ``h`` reads only ``variables``, and whether that is every barrier."""
    names, vs = [], set(variables)
    for b in model.barriers:
        fs = model.numeric(b.h).free_symbols
        if fs and fs <= vs:
            names.append(b.name)
    return names, len(names) == len(model.barriers)


# --------------------------------------------------------------------------- non-vanishing
@dataclass(frozen=True)
class NonvanishingTarget:
    """What the cover of one Theorem 3 condition must show (module docstring)."""

    kind: str
    subsystem: str
    entries: tuple[sp.Expr, ...]
    numerators: tuple[sp.Expr, ...]
    guarded: tuple[tuple[sp.Expr, str], ...]
    unguarded: tuple[sp.Expr, ...]
    expr: sp.Expr
    barriers: tuple[str, ...]  # the h's of the constraint
    on_boundary: bool  # g = −(min h)² (only ∂S) rather than min h (all of S)
    constraint: sp.Expr | None
    lifted: LiftedBox
    blow_up: bool = False  # (16): every factor of every h is a denominator factor of U_i

    def region_json(self) -> dict[str, Any]:
        where = ("{min_k h_k = 0}, which contains ∂S" if self.on_boundary else
                 "min_k h_k >= 0, which contains S" if self.barriers else "the whole box (no barriers)")
        return {"set": f"lifted region box where {where}",
                "variables": [str(v) for v in self.lifted.variables],
                "box": [[format_fraction(lo), format_fraction(hi)] for lo, hi in self.lifted.sides],
                "barriers": list(self.barriers),
                "constraint": None if self.constraint is None else sp.sstr(self.constraint) + " >= 0",
                "entries": [sp.sstr(e) for e in self.entries],
                "numerators": [sp.sstr(n) for n in self.numerators],
                "denominator_factors": [{"factor": sp.sstr(f), "nonzero_on_IntS": why}
                                        for f, why in self.guarded]
                + [{"factor": sp.sstr(f), "nonzero_on_IntS": "proved (its square is in the expression)"}
                   for f in self.unguarded],
                "expression": sp.sstr(self.expr), "blow_up_at_boundary": self.blow_up,
                **self.lifted.to_json()}

    def statement(self) -> str:
        i = self.subsystem
        core = ("with E_j = N_j/D_j (denominators nonzero on Int(S)), Σ_j N_j² · Π F² > 0 on the "
                "lifted region box")
        if self.kind == "sliding.regularity":
            return (f"G_{i} ≠ 0 on S ∩ region: {core} where min_k h_k >= 0 (⊇ S); where a guarded "
                    "denominator vanishes |G| is not finite, hence not 0; so (15) is defined")
        if self.kind == "sliding.manifold":
            if self.on_boundary:
                return (f"U_{i} ≠ 0 on ∂S ∩ region: {core} where min_k h_k = 0 (⊇ ∂S), so "
                        f"{{U_{i} = 0}} ∩ S ∩ region ⊂ Int(S), eq. (17) on the region")
            return (f"U_{i} ≠ 0 on S ∩ region: {core} where min_k h_k >= 0 (⊇ S), so "
                    f"{{U_{i} = 0}} ∩ S is empty and (17) holds vacuously")
        return (f"|U_{i}| → ∞ at every point of ∂S: {core} where min_k h_k = 0 (⊇ ∂S), and every "
                f"factor of every h_k divides the denominator of U_{i}; U_{i}(ξ) is finite (ξ(0) in "
                f"Int(S)), so U_{i}(φ)² >= U_{i}(ξ)² on ∂S in the limit reading, eq. (16)")


def _xi_inside(model) -> bool:
    """``ξ(0) ∈ Int(S)``: every ``h_k`` at the initial history's current value is > 0 (exact/arb)."""
    vals = {}
    for sub in model.subsystems:
        for sym, e in zip(sub.symbols, sub.initial):
            v = sp.sympify(model.numeric(e)).subs(THETA, 0)
            if v.free_symbols:
                return False
            vals[sym] = sp.nsimplify(v, rational=True)
    return all(constant_sign(model.numeric(b.h).xreplace(vals)) == 1 for b in model.barriers)


def _per_model(fn):
    """``fn(model, *key)`` derived once per model: models are immutable, so the prover and the
    in-process re-check of ``certify check`` share one derivation (``certify verify`` derives its
    own from the stored model text)."""
    @functools.wraps(fn)
    def cached(model, *key):
        memo = model.__dict__.setdefault("_sliding_targets", {})
        k = (fn.__name__, *key)
        if k not in memo:
            memo[k] = fn(model, *key)
        return memo[k]
    return cached


@_per_model
def nonvanishing_target(model, kind: str, subsystem: str) -> NonvanishingTarget | str:
    """The cover target of ``kind[subsystem]`` (module docstring), or why it is not attempted."""
    terms = model.derived.sliding.get(subsystem)
    if terms is None:
        return f"subsystem {subsystem!r} has no sliding functional"
    if kind == "sliding.regularity":
        entries = tuple(model.numeric(e) for e in terms.G)
        if not entries:
            return "the subsystem has no inputs: G_i is empty"
    elif kind in ("sliding.manifold", "sliding.boundary"):
        if not model.barriers:
            return "no barriers: S is the whole space and ∂S is empty (the checker decides it exactly)"
        entries = (model.numeric(terms.U),)
    else:
        return f"no cover for {kind}"
    split = split_fractions(model, entries, [b.name for b in model.barriers])
    if isinstance(split, str):
        return split.replace("ENTRIES", "the expression")
    nums, _dens, guarded, unguarded = split
    nz = [n for n in nums if sp.expand(n) != 0]
    if not nz:
        return "the expression is identically 0"
    expr = sp.Add(*[n**2 for n in nz]) * sp.Mul(*[f**2 for f in unguarded])
    try:
        base = lift(model, [*nums, *unguarded])
        bars, every = _used_barriers(model, base.variables)
        hs = [model.numeric(model.barrier(b).h) for b in bars]
        lifted = lift(model, [*nums, *unguarded, *hs])
    except UsageError as exc:
        return f"the features cannot be lifted to a box: {exc}"
    on_boundary = kind != "sliding.regularity" and every
    if kind == "sliding.boundary" and not on_boundary:
        return ("∂S contains histories where a barrier that U_i does not read vanishes; there U_i is "
                "finite and (16) is a genuine inequality over S, not a blow-up (the checker samples it)")
    if kind == "sliding.boundary" and unguarded:
        return ("a denominator factor of U_i is not a factor of a barrier's h: it might vanish at ξ, "
                "where U_i(ξ) must be finite")
    gmin = None if not hs else (hs[0] if len(hs) == 1 else sp.Min(*hs))
    constraint = None if gmin is None else (-gmin**2 if on_boundary else gmin)
    blow = False
    if kind == "sliding.boundary":
        dfac = [f for f, _ in guarded]
        for b in model.barriers:
            _, fl = _factors(sp.expand(model.numeric(b.h)))
            if not all(any(_constant_multiple(f, g) for g in dfac) for f, _ in fl if f.free_symbols):
                return (f"h_{b.name} has a factor that is not a denominator factor of U_i: U_i need "
                        "not blow up on that part of ∂S, and (16) is not reduced to a cover")
        if not _xi_inside(model):
            return "ξ(0) is not certainly in Int(S) (or ξ is not constant in θ): U_i(ξ) may be infinite"
        blow = True
    return NonvanishingTarget(kind, subsystem, entries, tuple(nums), tuple(guarded), tuple(unguarded),
                              expr, tuple(bars), on_boundary, constraint, lifted, blow)


def _prove_nonvanishing(model, kind: str, subsystem: str) -> Claim | NotAttempted:
    cid = catalogue.condition_id(kind, subsystem)
    t0 = time.perf_counter()
    target = nonvanishing_target(model, kind, subsystem)
    if isinstance(target, str):
        return NotAttempted(cid, target)
    common = dict(id=cid, kind=kind, subject=subsystem, ref=catalogue.ref(kind),
                  statement=target.statement(), region=target.region_json())
    if not target.lifted.variables:  # a constant: its sign decides, exactly (arb for irrationals)
        if constant_sign(target.expr) == 1:
            return Claim(**common, method=NONVANISHING, verdict="proved",
                         certificate={"constant": sp.sstr(target.expr)},
                         reason="the expression is a positive constant", seconds=time.perf_counter() - t0)
        return Claim(**common, method="none", verdict="not_proved", certificate=None,
                     reason="the expression is a constant not certainly > 0",
                     seconds=time.perf_counter() - t0)
    box = dict(zip(target.lifted.variables, target.lifted.sides))
    proof = prove_positive(target.expr, box, constraint=target.constraint, nonneg=False,
                           max_boxes=MAX_BOXES, min_width=MIN_WIDTH, centered=False, split="widest",
                           stop_at_undecided=True, dive=True)
    st = proof.stats
    if not proof.proved:
        where = ""
        if proof.undecided:
            mid = ", ".join(f"{v}≈{float((lo + hi) / 2):.6g}" for v, (lo, hi) in
                            zip(target.lifted.variables, proof.undecided[0]))
            where = f"; first undecided box around ({mid})"
        return Claim(**common, method="none", verdict="not_proved", certificate=None,
                     reason=f"the cover is {proof.verdict}: {proof.reason}{where}",
                     seconds=time.perf_counter() - t0, notes=(f"cover stats: {st}",))
    return Claim(**common, method=NONVANISHING, verdict="proved", certificate={"cover": proof.to_dict()},
                 reason=(f"interval cover: {st['leaves_certified']} leaves with Σ N_j² > 0, "
                         f"{st.get('leaves_outside', 0)} outside the constraint"),
                 seconds=time.perf_counter() - t0, notes=(*target.lifted.notes, f"cover stats: {st}"))


def check_nonvanishing(model, claim: Claim) -> tuple[bool, str]:
    """Re-check an ``interval_nonvanishing`` claim against ``model`` (re-derived target)."""
    if claim.kind not in KINDS:
        return False, f"method {NONVANISHING} is not defined for {claim.kind}"
    target = nonvanishing_target(model, claim.kind, claim.subject)
    if isinstance(target, str):
        return False, f"the condition cannot be re-derived as a cover target: {target}"
    if canonical(dict(claim.region)) != canonical(target.region_json()):
        return False, "the stated region differs from the one re-derived from the model"
    if claim.statement != target.statement():
        return False, "the statement differs from the re-derived one"
    if not target.lifted.variables:
        ok = constant_sign(target.expr) == 1
        return ok, f"the expression is the constant {target.expr}" + (" > 0" if ok else ", not certainly > 0")
    cover = (claim.certificate or {}).get("cover")
    if not isinstance(cover, dict):
        raise ProofFileError(f"claim {claim.id}: certificate.cover must be an object")
    box = cover.get("box")
    if not isinstance(box, list) or len(box) != len(target.lifted.sides):
        return False, "the cover's box has the wrong dimension"
    for side, (tlo, thi) in zip(box, target.lifted.sides):
        if not (parse_fraction(side[0], "box") <= tlo and thi <= parse_fraction(side[1], "box")):
            return False, f"the cover's box {box} does not contain the region"
    if cover.get("exclude") is not None:
        return False, "the cover excludes a ball: it does not cover the region"
    return verify_interval(cover, target.expr, target.lifted.variables, nonneg=False,
                           constraint=target.constraint)


# --------------------------------------------------------------------------- termwise U > 0
@dataclass(frozen=True)
class TermwiseTarget:
    """``sliding.manifold[i]`` by signs of the additive terms of ``U_i`` (module docstring)."""

    subsystem: str
    reciprocal: tuple[tuple[sp.Expr, str, int], ...]  # (term, barrier k, m): term·h_k^m is a constant > 0
    others: tuple[tuple[sp.Expr, LiftedBox | None], ...]  # terms >= 0 on their lifted box

    def region_json(self) -> dict[str, Any]:
        return {"set": "S ∩ region (reciprocal terms on Int(S), the others on the lifted region box)",
                "reciprocal_terms": [{"term": sp.sstr(t), "barrier": k, "power": m}
                                     for t, k, m in self.reciprocal],
                "nonnegative_terms": [{"term": sp.sstr(t), **({} if lb is None else lb.to_json())}
                                      for t, lb in self.others]}

    def statement(self) -> str:
        i = self.subsystem
        return (f"U_{i} is a sum of {len(self.reciprocal)} terms c/h_k^m with c > 0 (> 0 on Int(S), not "
                f"finite where h_k = 0) and {len(self.others)} terms >= 0 on the lifted region box, so "
                f"U_{i} > 0 wherever it is finite on S ∩ region: {{U_{i} = 0}} ∩ S is empty and (17) holds "
                "vacuously")


def _times_power(t: sp.Expr, h: sp.Expr, m: int) -> sp.Expr:
    """``t·h^m``, simplified: exactly the other factors when ``t`` is written ``c·h^(−m)``
    (the usual ``κ/h``; sympy builds the product that way), else by ``cancel``."""
    c, factors = t.as_coeff_mul()
    if sp.Pow(h, -m) in factors:
        rest = list(factors)
        rest.remove(sp.Pow(h, -m))
        return sp.Mul(c, *rest)
    return sp.cancel(sp.together(t * h**m))


def _reciprocal_candidates(t: sp.Expr, hs: dict[str, sp.Expr]) -> list[tuple[str, sp.Expr, int]]:
    """The ``(barrier, h, m)`` for which ``t·h^m`` may be a constant: those ``t`` is written
    ``c·h^(−m)`` with (the usual ``κ/h``), else every barrier whose variables ``t`` reads — unless
    ``t``'s numerator in lowest terms reads a variable (``t = c/h^m`` has a constant one: the
    quadratic terms of V are no candidates, and sympy's ``cancel`` of each is not run)."""
    factors = t.as_coeff_mul()[1]
    direct = [(name, h, m) for name, h in hs.items() for m in range(1, 5) if sp.Pow(h, -m) in factors]
    if direct:
        return direct
    if sp.fraction(sp.cancel(sp.together(t)))[0].free_symbols:
        return []
    return [(name, h, m) for name, h in hs.items() if h.free_symbols and h.free_symbols <= t.free_symbols
            for m in range(1, 5)]


@_per_model
def termwise_target(model, subsystem: str) -> TermwiseTarget | str:
    """The termwise target of ``sliding.manifold[subsystem]``, or why it does not apply."""
    terms = model.derived.sliding.get(subsystem)
    if terms is None:
        return f"subsystem {subsystem!r} has no sliding functional"
    hs = {b.name: model.numeric(b.h) for b in model.barriers}
    recip, others = [], []
    for t in sp.Add.make_args(model.numeric(terms.U)):
        hit = None
        for name, h, m in _reciprocal_candidates(t, hs):
            c = _times_power(t, h, m)
            if not c.free_symbols and constant_sign(c) == 1:
                hit = (t, name, m)
                break
        if hit:
            recip.append(hit)
            continue
        if not t.free_symbols:
            if constant_sign(t) not in (0, 1):
                return f"the constant term {t} of U_i is not certainly >= 0"
            others.append((t, None))
            continue
        try:
            others.append((t, lift(model, [t])))
        except UsageError as exc:
            return f"a term of U_i cannot be lifted to a box: {exc}"
    if not recip:
        return "U_i has no term c/h_k^m (c > 0): positivity on S is not shown termwise"
    return TermwiseTarget(subsystem, tuple(recip), tuple(others))


def _prove_termwise(model, subsystem: str) -> Claim | str:
    t0 = time.perf_counter()
    target = termwise_target(model, subsystem)
    if isinstance(target, str):
        return target
    covers = []
    for t, lb in target.others:
        if lb is None:
            covers.append({"constant": sp.sstr(t)})
            continue
        proof = prove_positive(t, lb.box, nonneg=True, max_boxes=MAX_BOXES)
        if not proof.proved:
            return f"the term {t} is not shown >= 0: {proof.reason}"
        covers.append({"cover": proof.to_dict()})
    kind = "sliding.manifold"
    return Claim(id=catalogue.condition_id(kind, subsystem), kind=kind, subject=subsystem,
                 ref=catalogue.ref(kind), method=TERMWISE, verdict="proved", statement=target.statement(),
                 region=target.region_json(), certificate={"terms": covers},
                 reason=(f"{len(target.reciprocal)} reciprocal terms (exact), {len(covers)} terms >= 0 "
                         "(arb covers)"), seconds=time.perf_counter() - t0)


def check_termwise(model, claim: Claim) -> tuple[bool, str]:
    """Re-check a ``termwise_positive`` claim against ``model`` (re-derived terms)."""
    if claim.kind != "sliding.manifold":
        return False, f"method {TERMWISE} is not defined for {claim.kind}"
    target = termwise_target(model, claim.subject)
    if isinstance(target, str):
        return False, f"the condition cannot be re-derived termwise: {target}"
    if canonical(dict(claim.region)) != canonical(target.region_json()):
        return False, "the stated region (terms) differs from the one re-derived from the model"
    if claim.statement != target.statement():
        return False, "the statement differs from the re-derived one"
    covers = (claim.certificate or {}).get("terms")
    if not isinstance(covers, list) or len(covers) != len(target.others):
        raise ProofFileError(f"claim {claim.id}: certificate.terms must list one entry per term")
    for (t, lb), part in zip(target.others, covers):
        if lb is None:
            if constant_sign(t) not in (0, 1):
                return False, f"the constant term {t} is not >= 0"
            continue
        cover = part.get("cover") if isinstance(part, dict) else None
        if not isinstance(cover, dict):
            raise ProofFileError(f"claim {claim.id}: a term's cover must be an object")
        box = cover.get("box")
        if not isinstance(box, list) or len(box) != len(lb.ranges) or cover.get("exclude") is not None:
            return False, f"the cover of {t} is not over its lifted box"
        for side, r in zip(box, lb.ranges):
            if not (parse_fraction(side[0], "box") <= r.lo and r.hi <= parse_fraction(side[1], "box")):
                return False, f"the cover of {t} does not contain its lifted box"
        ok, why = verify_interval(cover, t, lb.variables)
        if not ok:
            return False, f"{t}: {why}"
    return True, (f"{len(target.reciprocal)} terms c/h_k^m with c > 0 (exact), {len(target.others)} terms "
                  ">= 0 (arb covers re-checked)")


# --------------------------------------------------------------------------- certified zero
def zero_system(model, subsystem: str, name: str
                ) -> tuple[tuple[sp.Expr, ...], tuple[sp.Symbol, ...]] | str:
    """``(F, y)``: the nonzero entries of ``G_i`` (``name="G"``) or of ``H_i`` (``"H"``; a
    zero of ``H_i`` is a zero of ``G_i = H_i g_i``) and the states they read, when that is
    a square system (module docstring); else why not."""
    terms = model.derived.sliding.get(subsystem)
    if terms is None:
        return f"subsystem {subsystem!r} has no sliding functional"
    if name not in ("G", "H"):
        return f"system {name!r} is not G or H"
    mat = terms.G if name == "G" else terms.H
    # structural zeros only: an exact cancel of these rational functions takes minutes
    F = tuple(e for e in (model.numeric(x) for x in mat) if e != 0)
    ys = tuple(sorted(set().union(*(e.free_symbols for e in F)) if F else set(), key=str))
    if not F or len(F) != len(ys) or not set(ys) <= set(model.state_symbols):
        return f"the nonzero entries of {name}_i are not a square system in the states they read"
    if name == "H" and sp.ImmutableMatrix(terms.H) * terms.g != terms.G:
        return "G_i is not H_i g_i structurally"
    return F, ys


def _ball(iv) -> arb:
    lo, hi = iv
    return lo.union(hi)


def _krawczyk(F, ys, c: Sequence[fmpq], r: Sequence[fmpq], C: Sequence[Sequence[fmpq]],
              fill: dict[sp.Symbol, sp.Expr]) -> tuple[bool, str]:
    """``K(Y) ⊂ int(Y)`` for ``Y = [c − r, c + r]`` (arb ball arithmetic, exact comparisons)."""
    k = len(ys)
    F = [e.xreplace(fill) for e in F]
    with ctx.workprec(KRAWCZYK_PREC):
        Y = [(ci - ri, ci + ri) for ci, ri in zip(c, r)]
        Fc = []
        for e in F:
            v = Encloser(e, ys, centered=False).at_point(tuple(c))
            if v is None:
                return False, "F is undefined at the centre"
            Fc.append(_ball(v))
        J = []
        for e in F:
            row = []
            for y in ys:
                v = Encloser(sp.diff(e, y), ys, centered=False).natural(Y)
                if v is None:
                    return False, "the Jacobian is undefined or unbounded on the box"
                row.append(_ball(v))
            J.append(row)
        Cb = [[arb(x) for x in row] for row in C]
        for i in range(k):
            ki = arb(c[i]) - sum((Cb[i][j] * Fc[j] for j in range(k)), arb(0))
            for j in range(k):
                m = (arb(1) if i == j else arb(0)) - sum((Cb[i][m_] * J[m_][j] for m_ in range(k)), arb(0))
                ki += m * arb(0, arb(r[j]).upper())
            lo, hi = ki.lower(), ki.upper()
            if not (lo > arb(c[i] - r[i]) and hi < arb(c[i] + r[i])):
                return False, f"K(Y)_{i} = {ki} is not inside the interior of Y_{i}"
    return True, "K(Y) ⊂ int(Y): a unique zero of F in Y (Krawczyk)"


def box_in_int_s(model, ys, Y, fill: dict[sp.Symbol, sp.Expr]) -> tuple[bool, str]:
    """The states ``ys`` in the rational box ``Y`` and every other state at ``fill`` lie in
    the region, and every barrier's ``h`` is certainly ``> 0`` there (arb): in ``Int(S)``."""
    box = state_box(model)
    for y, (lo, hi) in zip(ys, Y):
        blo, bhi = box[str(y)]
        if not (fmpq(blo.numerator, blo.denominator) <= lo and hi <= fmpq(bhi.numerator, bhi.denominator)):
            return False, f"the box leaves the region in {y}"
    for sym, v in fill.items():
        blo, bhi = box[str(sym)]
        if not blo <= Fraction(str(v)) <= bhi:
            return False, f"the fill value {sym} = {v} is outside the region"
    with ctx.workprec(KRAWCZYK_PREC):
        for b in model.barriers:
            h = model.numeric(b.h).xreplace(fill)
            if h.free_symbols - set(ys):
                return False, f"h_{b.name} reads states the fill does not fix"
            v = Encloser(h, ys, centered=False).natural(Y) if ys else None
            if not ys:
                v = None if constant_sign(h) != 1 else (arb(1), arb(1))
            if v is None or not v[0] > 0:
                return False, f"h_{b.name} is not certainly > 0 there"
    return True, "in Int(S) ∩ region"


def _dyadic(x: float, bits: int = 48) -> fmpq:
    return fmpq(round(x * 2**bits), 2**bits)


def _fill(model, ys) -> dict[str, str]:
    fixed = {str(y) for y in ys}
    return {n: sp.sstr(sp.nsimplify(model.numeric(e), rational=True))
            for sub in model.subsystems for n, e in zip(sub.states, sub.equilibrium) if n not in fixed}


def _fill_subs(model, fill: dict[str, str]) -> dict[sp.Symbol, sp.Expr]:
    return {model.features.states[n]: sp.Rational(str(parse_fraction(v, "fill"))) for n, v in fill.items()}


def _starts(model, ys, n: int = 3) -> list[np.ndarray]:
    box = state_box(model)
    eq = {n_: float(model.numeric(e)) for sub in model.subsystems
          for n_, e in zip(sub.states, sub.equilibrium)}
    out = [np.array([eq[str(y)] for y in ys])]
    axes = [np.linspace(float(box[str(y)][0]), float(box[str(y)][1]), n + 2)[1:-1] for y in ys]
    if len(ys) <= 3:
        out += [np.array(p) for p in itertools.product(*axes)]
    return out


def _newton(F, ys, x0: np.ndarray) -> np.ndarray | None:
    """Float Newton (the search only: the box it suggests is checked in arb)."""
    f = sp.lambdify(ys, list(F), "numpy")
    jac = sp.lambdify(ys, [[sp.diff(e, y) for y in ys] for e in F], "numpy")
    x = x0.astype(float)
    with np.errstate(all="ignore"):
        for _ in range(60):
            fx = np.array(f(*x), dtype=float)
            J = np.array(jac(*x), dtype=float)
            if not (np.all(np.isfinite(fx)) and np.all(np.isfinite(J))):
                return None
            try:
                dx = np.linalg.solve(J, fx)
            except np.linalg.LinAlgError:
                return None
            x = x - dx
            if np.linalg.norm(dx) < 1e-14 * (1 + np.linalg.norm(x)):
                return x
    return None


def _prove_zero(model, subsystem: str) -> Claim | str:
    t0 = time.perf_counter()
    why = []
    # H first: where g_i is invertible, G_i = H_i g_i is singular at its zeros (Newton and
    # Krawczyk need a regular zero), H_i's zeros are regular
    for name in ("H", "G"):
        sysm = zero_system(model, subsystem, name)
        if isinstance(sysm, str):
            why.append(sysm)
            continue
        found = _zero_of(model, subsystem, name, *sysm, t0)
        if isinstance(found, Claim):
            return found
        why.append(found)
    return "; ".join(why)


def _zero_of(model, subsystem: str, name: str, F, ys, t0: float) -> Claim | str:
    """Newton from a few starts (floats: the search only), then a Krawczyk box in arb."""
    fill = _fill(model, ys)
    subs = _fill_subs(model, fill)
    Ff = [e.xreplace(subs) for e in F]
    if any(e.free_symbols - set(ys) for e in Ff):
        return f"{name}: the system reads states other than its unknowns"
    jac = sp.lambdify(ys, [[sp.diff(e, y) for y in ys] for e in Ff], "numpy")
    seen: list[np.ndarray] = []
    for x0 in _starts(model, ys):
        x = _newton(Ff, ys, x0)
        if x is None or any(np.allclose(x, s, atol=1e-9) for s in seen):
            continue
        seen.append(x)
        try:
            Cf = np.linalg.inv(np.array(jac(*x), dtype=float))
        except np.linalg.LinAlgError:
            continue
        c = [_dyadic(v) for v in x]
        C = [[_dyadic(v, 40) for v in row] for row in Cf]
        for rexp in (30, 24, 18, 12):
            r = [fmpq(int(abs(v)) + 1, 2**rexp) for v in x]
            Y = [(ci - ri, ci + ri) for ci, ri in zip(c, r)]
            ok, _why = box_in_int_s(model, ys, Y, subs)
            if not ok:
                break
            ok, why = _krawczyk(Ff, ys, c, r, C, {})
            if ok:
                kind = "sliding.regularity"
                at = ", ".join(f"{y} ∈ [{float(lo):.10g}, {float(hi):.10g}]" for y, (lo, hi) in zip(ys, Y))
                return Claim(
                    id=catalogue.condition_id(kind, subsystem), kind=kind, subject=subsystem,
                    ref=catalogue.ref(kind), method=ZERO, verdict="falsified",
                    statement=(f"{name}_{subsystem} (hence G_{subsystem} = H_{subsystem} g_{subsystem}) "
                               f"has a unique zero in the box {at}, inside Int(S) with the other states at "
                               "their equilibria: (15) is undefined there"),
                    region={"system": name, "unknowns": [str(y) for y in ys]},
                    certificate={"system": name, "unknowns": [str(y) for y in ys],
                                 "center": [q_str(v) for v in c], "radius": [q_str(v) for v in r],
                                 "preconditioner": [[q_str(v) for v in row] for row in C],
                                 "fill": fill, "prec": KRAWCZYK_PREC},
                    reason=f"Krawczyk: {why}", seconds=time.perf_counter() - t0)
    return f"{name}: no certified zero from {len(seen)} Newton solutions"


def check_certified_zero(model, claim: Claim) -> tuple[bool, str]:
    """Re-check a ``certified_zero`` claim: the system is re-derived from the model, the
    Krawczyk inclusion and ``Y ⊂ Int(S) ∩ region`` are recomputed in arb."""
    if claim.kind != "sliding.regularity":
        return False, f"method {ZERO} is not defined for {claim.kind}"
    cert = dict(claim.certificate or {})
    name = cert.get("system")
    sysm = zero_system(model, claim.subject, str(name))
    if isinstance(sysm, str):
        return False, sysm
    F, ys = sysm
    if cert.get("unknowns") != [str(y) for y in ys]:
        return False, f"the system is not the re-derived {name} in {[str(y) for y in ys]}"
    if dict(claim.region) != {"system": name, "unknowns": [str(y) for y in ys]}:
        return False, "the stated region differs from the re-derived one"
    k = len(ys)
    c = [parse_q(v, "center") for v in cert.get("center", [])]
    r = [parse_q(v, "radius") for v in cert.get("radius", [])]
    C = [[parse_q(v, "preconditioner") for v in row] for row in cert.get("preconditioner", [])]
    if len(c) != k or len(r) != k or len(C) != k or any(len(row) != k for row in C):
        raise ProofFileError(f"claim {claim.id}: centre, radius and preconditioner must be of size {k}")
    if any(not x > 0 for x in r):
        return False, "every radius must be positive"
    fill = cert.get("fill")
    if not isinstance(fill, dict) or set(fill) != {n for n in model.states if n not in {str(y) for y in ys}}:
        return False, "the fill must give exactly the states that are not unknowns"
    subs = _fill_subs(model, fill)
    Y = [(ci - ri, ci + ri) for ci, ri in zip(c, r)]
    ok, why = box_in_int_s(model, ys, Y, subs)
    if not ok:
        return False, why
    Ff = [e.xreplace(subs) for e in F]
    ok, why2 = _krawczyk(Ff, ys, c, r, C, {})
    if not ok:
        return False, why2
    return True, f"{why2}; {why}"


# --------------------------------------------------------------------------- entry point
def prove_sliding(model, subsystem: str, kinds: Sequence[str] = KINDS) -> list[Claim | NotAttempted]:
    """Claims for Theorem 3's conditions of ``subsystem`` (module docstring), in ``kinds`` order."""
    out: list[Claim | NotAttempted] = []
    for kind in kinds:
        if kind not in KINDS:
            out.append(NotAttempted(catalogue.condition_id(kind, subsystem), "no prover"))
            continue
        if kind == "sliding.regularity":
            z = _prove_zero(model, subsystem)
            if isinstance(z, Claim):
                out.append(z)
                continue
        if kind == "sliding.manifold":
            tw = _prove_termwise(model, subsystem)
            if isinstance(tw, Claim):
                out.append(tw)
                continue
        out.append(_prove_nonvanishing(model, kind, subsystem))
    return out
