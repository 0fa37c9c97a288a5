"""``mcbf.decrease[k]`` with unbounded inputs: an exact proof that ``{L_gB1 = 0} ∩ Int(S)`` is empty.

Eq. (8) (Def. 6(ii)) with ``U_i = Rᵐ``: ``inf_u L_{g_i}B1 · u = −∞`` wherever
``L_{g_i}B1 ≠ 0``, so (8) only bites on ``{L_gB1 = 0} ∩ Int(S)`` (DESIGN.md §1, "what
inf_u means").  Sampling and projection can fail to find that set, never show it empty.
When it *is* empty, (8) holds trivially on the whole domain, and this module proves it:

1. **Symbolic reduction.**  Each entry of ``L_gB1`` — the derived term the condition itself
   uses (``model.derived.barriers[k].LgB1``, parameters substituted; nothing is
   re-derived another way) — is put over a common denominator, ``L_j = N_j / D_j``
   (sympy ``together`` + ``fraction``).  Each ``D_j`` is factored (``factor_list``, the
   product re-multiplied and compared exactly).  A factor is *guarded* — nonzero on Int(S)
   without proof — if it is a nonzero constant, or a constant multiple of an irreducible
   factor of some barrier's ``h_r`` (Int(S) ⊂ {h_r > 0} for every barrier r, DESIGN §1 item
   9, and a factor of ``h_r`` is nonzero where ``h_r`` is).  Every other factor ``F`` could
   vanish in Int(S); it is not assumed away but multiplied into the expression to prove,
   as ``F²``.  So, with ``E = Σ_j N_j² · Π F²``:

       E > 0 on region ∩ {h_k ≥ 0}  ⇒  on Int(S) ∩ region every D_j ≠ 0, L_j = N_j/D_j and
       some N_j ≠ 0  ⇒  {L_gB1 = 0} ∩ Int(S) ∩ region = ∅,

   since Int(S) ⊂ {h_k > 0} ⊂ {h_k ≥ 0} (the closure is used only to make the set closed;
   only the barrier's own ``h_k`` restricts it).  If ``L_gB1`` reads delayed values or
   integrals, ``region`` is the lifted feature box (:func:`certify.prove.lift.lift`), which
   contains every feature vector of a history with values in the region.
   Where ``sin a`` and ``cos a`` enter ``E`` polynomially, ``E`` is replaced by its remainder
   modulo ``sin² a + cos² a − 1`` (:func:`pythagorean`) when that reads fewer variables and is
   a form or a sum of exactly completed squares — an identity of functions in exact
   arithmetic.  The robots' ``Σ_j N_j²`` is ``c((p_x − c_x)² + (p_y − c_y)²)`` for every
   heading θ: a cover of the sum as written needs hundreds of boxes to see the cancellation,
   of the remainder about twenty (the heading, no longer read, is not split).
2. **Rigorous cover.**  :func:`certify.prove.interval.prove_positive` with the constraint
   ``h_k ≥ 0``: every leaf of an exact rational split tree of the box has an arb enclosure
   of ``E`` with lower bound > 0, or an arb enclosure of ``h_k`` with upper bound < 0
   (outside ``S_k``).  It stops at the first box that stays undecided at the minimum width:
   then ``L_gB1`` may vanish in Int(S), the claim is ``not_proved`` and the box is reported
   (candidate zero), since (8) then bites there and only sampling can judge it.
3. **Re-check** (:func:`check_claim`, the ``interval_emptiness`` branch of
   :func:`certify.prove.certificate.verify_proof`): the target is re-derived from the
   model — in ``certify verify`` from the stored model text — the stated region
   (numerators, denominators and their factor classification, constraint, box) must equal
   the re-derived one, and the tree is re-evaluated leaf by leaf with arb; exact rationals
   only for the split points, no float in any decision.

``certify prove`` writes the claim; ``certify check`` runs the same proof in-process when its
projection finds the set empty, and re-verifies the claim with :func:`check_claim` before
it reports the condition **proved** (:class:`certify.conditions.barrier.BarrierDecrease`).
"""

from __future__ import annotations

import copy
import json
import time
import weakref
from dataclasses import dataclass
from fractions import Fraction
from functools import cached_property
from typing import Any

import sympy as sp

from certify.conditions import catalogue
from certify.errors import ProofFileError, UsageError
from certify.prove.exact import format_fraction, parse_fraction
from certify.prove.interval import prove_positive, verify_interval
from certify.prove.lift import LiftedBox, constant_sign, lift
from certify.prove.proof_file import Claim, NotAttempted

__all__ = [
    "METHOD",
    "EmptinessTarget",
    "check_claim",
    "emptiness_target",
    "prove_barrier_decrease",
    "split_fractions",
]

METHOD = "interval_emptiness"
#: boxes one cover may process (the robots' covers need ≈ 1300)
MAX_BOXES = 50_000
#: smallest box side, relative to the root box, before a box counts as undecided
MIN_WIDTH = Fraction(1, 2**12)
_REF = catalogue.ref("mcbf.decrease")


@dataclass(frozen=True)
class EmptinessTarget:
    """What the cover of ``mcbf.decrease[barrier]`` must show (module docstring)."""

    barrier: str
    subsystem: str
    entries: tuple[sp.Expr, ...]  # L_gB1, parameters substituted (the condition's own terms)
    numerators: tuple[sp.Expr, ...]
    denominators: tuple[sp.Expr, ...]
    guarded: tuple[tuple[sp.Expr, str], ...]  # (factor, why it is nonzero on Int(S))
    unguarded: tuple[sp.Expr, ...]  # factors that must be proved nonzero (F² is in expr)
    expr: sp.Expr  # E = Σ N_j² · Π F²
    h: sp.Expr  # the barrier's own h_k (constraint h_k ≥ 0)
    lifted: LiftedBox

    @property
    def variables(self) -> tuple[sp.Symbol, ...]:
        return self.lifted.variables

    @property
    def box(self) -> tuple[tuple[Fraction, Fraction], ...]:
        return tuple((r.lo, r.hi) for r in self.lifted.ranges)

    def region_json(self) -> dict[str, Any]:
        """The claim's ``region`` (a fresh copy: printing the expressions is most of a target)."""
        return copy.deepcopy(self._region)

    @cached_property
    def _region(self) -> dict[str, Any]:
        return {
            "set": (f"region box of L_gB1's features where h_{self.barrier} >= 0 (contains "
                    "Int(S) ∩ region, since Int(S) ⊂ {h > 0})"),
            "variables": [str(v) for v in self.variables],
            "box": [[format_fraction(lo), format_fraction(hi)] for lo, hi in self.box],
            "constraint": sp.sstr(self.h) + " >= 0",
            "LgB1": [sp.sstr(e) for e in self.entries],
            "numerators": [sp.sstr(n) for n in self.numerators],
            "denominators": [sp.sstr(d) for d in self.denominators],
            "denominator_factors": [{"factor": sp.sstr(f), "nonzero_on_IntS": why}
                                    for f, why in self.guarded]
            + [{"factor": sp.sstr(f), "nonzero_on_IntS": "proved: its square is a factor of "
                "the expression the cover bounds away from 0"} for f in self.unguarded],
            "expression": sp.sstr(self.expr),
            **self.lifted.to_json(),
        }


def _factors(e: sp.Expr) -> tuple[sp.Expr, list[tuple[sp.Expr, int]]]:
    """``(c, [(f, k), ...])`` with ``e = c·Π f^k`` checked exactly; ``(1, [(e, 1)])`` when
    sympy cannot factor ``e`` (then ``e`` is one factor)."""
    try:
        c, fl = sp.factor_list(e)
    except (sp.PolynomialError, sp.GeneratorsNeeded, NotImplementedError, ValueError):
        return sp.Integer(1), [(e, 1)]
    if sp.expand(c * sp.Mul(*[f**k for f, k in fl]) - e) != 0:  # pragma: no cover - sympy bug
        return sp.Integer(1), [(e, 1)]
    return c, list(fl)


def _constant_multiple(f: sp.Expr, g: sp.Expr) -> bool:
    """``f = c·g`` for a nonzero constant ``c`` (exact rational-function arithmetic)."""
    if f.free_symbols != g.free_symbols:  # cheap necessary condition first
        return False
    r = sp.cancel(sp.together(f / g))
    return not r.free_symbols and r != 0


def split_fractions(model, entries, order) -> tuple[list, list, list, list] | str:
    """``(numerators, denominators, guarded, unguarded)`` of ``entries`` over common
    denominators (module docstring, step 1): a denominator factor is *guarded* if it is a
    nonzero constant or a constant multiple of an irreducible factor of a barrier's ``h``
    (barriers tried in ``order``); every other factor is *unguarded*.  A string says why
    the reduction fails ("ENTRIES" stands for the caller's name of the entries)."""
    bars = model.derived.barriers
    nums: list[sp.Expr] = []
    dens: list[sp.Expr] = []
    for e in entries:
        n, d = sp.fraction(sp.together(e))
        nums.append(n)
        dens.append(d)
    factored: dict[str, list[sp.Expr]] = {}

    def h_factors(bname: str) -> list[sp.Expr]:
        if bname not in factored:
            _, fl = _factors(sp.expand(model.numeric(bars[bname].h)))
            factored[bname] = [f for f, _ in fl if f.free_symbols]
        return factored[bname]

    guarded: list[tuple[sp.Expr, str]] = []
    unguarded: list[sp.Expr] = []
    for d in dens:
        c, fl = _factors(d)
        for f, _k in [(c, 1), *fl]:
            if any(f == g for g, _ in guarded) or f in unguarded:
                continue
            if not f.free_symbols:
                if constant_sign(f) in (1, -1):
                    guarded.append((f, "a nonzero constant"))
                else:
                    return f"a denominator of ENTRIES has the constant factor {f}, not certainly nonzero"
                continue
            match = next((b for b in order
                          if any(_constant_multiple(f, g) for g in h_factors(b))), None)
            if match is not None:
                guarded.append((f, f"a factor of h_{match}, and h_{match} > 0 on Int(S)"))
            else:
                unguarded.append(f)
    return nums, dens, guarded, unguarded


#: :func:`emptiness_target` results per (model, barrier): models are immutable, so the prover
#: and the in-process re-check of ``certify check`` share one derivation (``certify verify``
#: derives its own from the stored model text).  A weak reference tells a recycled id apart.
_TARGETS: dict[tuple[int, str], tuple[weakref.ref, EmptinessTarget | str]] = {}


def emptiness_target(model, name: str) -> EmptinessTarget | str:
    """The cover target of ``mcbf.decrease[name]``, or why the argument does not apply
    (derived once per model and barrier)."""
    key = (id(model), name)
    hit = _TARGETS.get(key)
    if hit is not None and hit[0]() is model:
        return hit[1]
    target = _derive_target(model, name)
    _TARGETS[key] = (weakref.ref(model), target)
    return target


def _derive_target(model, name: str) -> EmptinessTarget | str:
    bars = model.derived.barriers
    if name not in bars:
        return f"no barrier {name!r}"
    bt = bars[name]
    sub = model.subsystem(bt.subsystem)
    if sub.m == 0:
        return "the barrier's subsystem has no input: (8) bites on all of Int(S), nothing to show empty"
    if sub.input_bounds is not None:
        return ("inputs are bounded, so inf_u in (8) is finite and (8) bites on all of Int(S); "
                "no emptiness argument (the checker samples it)")
    entries = tuple(model.numeric(e) for e in bt.LgB1)
    split = split_fractions(model, entries, [name] + [b.name for b in model.barriers if b.name != name])
    if isinstance(split, str):
        return split.replace("ENTRIES", "L_gB1")
    nums, dens, guarded, unguarded = split
    if all(sp.expand(n) == 0 for n in nums):
        return "L_gB1 ≡ 0: (8) bites on all of Int(S), nothing to show empty"
    expr = sp.Add(*[n**2 for n in nums if sp.expand(n) != 0]) * sp.Mul(*[f**2 for f in unguarded])
    expr = pythagorean(expr)
    h = model.numeric(bt.h)
    try:
        lifted = lift(model, [*nums, h, *unguarded])
    except UsageError as exc:
        return f"the features of L_gB1 cannot be lifted to a box: {exc}"
    return EmptinessTarget(name, bt.subsystem, entries, tuple(nums), tuple(dens), tuple(guarded),
                           tuple(unguarded), expr, h, lifted)


def pythagorean(expr: sp.Expr) -> sp.Expr:
    """``expr`` with ``sin² a + cos² a = 1`` applied for every argument ``a`` of its sines and
    cosines, if that reads fewer variables and is a form or a sum of completed squares
    (:func:`_interval_friendly`); else ``expr`` unchanged.

    ``sin a``, ``cos a`` become symbols ``s_a``, ``c_a`` (``expr`` must then be a polynomial in
    them), and the remainder of the expansion modulo ``s_a² + c_a² − 1`` (lex order, ``s_a``
    first: no ``s_a²`` is left) is taken with exact coefficients; substituted back, it differs
    from ``expr`` by a multiple of ``sin² a + cos² a − 1 = 0``, so the two are the same
    function."""
    args = sorted({t.args[0] for t in expr.atoms(sp.sin, sp.cos)}, key=sp.default_sort_key)
    if not args:
        return expr
    rep: dict[sp.Expr, sp.Symbol] = {}
    back: dict[sp.Symbol, sp.Expr] = {}
    gens: list[sp.Symbol] = []
    ideal: list[sp.Expr] = []
    for a in args:
        sa, ca = sp.Dummy("s"), sp.Dummy("c")
        rep[sp.sin(a)], rep[sp.cos(a)] = sa, ca
        back[sa], back[ca] = sp.sin(a), sp.cos(a)
        gens += [sa, ca]
        ideal.append(sa**2 + ca**2 - 1)
    e = sp.expand(expr.xreplace(rep))
    if not e.is_polynomial(*gens):
        return expr
    try:
        _, r = sp.reduced(e, ideal, *gens)
    except (sp.PolynomialError, sp.GeneratorsNeeded):
        return expr
    out = sp.sympify(r).xreplace(back)
    if len(out.free_symbols) >= len(expr.free_symbols):
        return expr
    # an expanded polynomial encloses badly (x² and x vary independently on a box): kept only
    # as a form or a sum of squares with exactly completed centres, else the sum as written
    return _interval_friendly(out) or expr


def _interval_friendly(e: sp.Expr) -> sp.Expr | None:
    """``e`` as ``Σ_i a_i (x_i − c_i)² + d`` (exact: a quadratic without cross terms, each square
    completed) or as itself when it is a homogeneous polynomial; None otherwise."""
    xs = sorted(e.free_symbols, key=sp.default_sort_key)
    if not xs or not e.is_polynomial(*xs):
        return None
    p = sp.Poly(e, *xs)
    if p.is_homogeneous:
        return e
    if p.total_degree() != 2 or any(sum(1 for k in m if k) > 1 for m in p.monoms()):
        return None
    out, rest = sp.Integer(0), sp.expand(e)
    for x in xs:
        a, b = p.coeff_monomial(x**2), p.coeff_monomial(x)
        if a == 0:
            return None
        c = -b / (2 * a)
        out += a * (x - c) ** 2
        rest -= a * (x - c) ** 2
    rest = sp.expand(rest)
    return out + rest if not rest.free_symbols else None


def _statement(t: EmptinessTarget) -> str:
    vs = ", ".join(map(str, t.variables))
    extra = (f" · Π F² over the {len(t.unguarded)} denominator factor(s) not known to be nonzero"
             if t.unguarded else "")
    return (f"{{L_gB1 = 0}} ∩ Int(S) ∩ region = ∅ for barrier {t.barrier}: with L_gB1_j = N_j/D_j "
            f"(denominators nonzero on Int(S)), Σ_j N_j²{extra} > 0 for every ({vs}) in the region "
            f"box with h_{t.barrier} >= 0; so inf_u of (8) is −∞ at every history of the domain, and "
            "(8) holds trivially with U_i = R^m")


def _candidate_zero(t: EmptinessTarget, box) -> str:
    """Words for the first undecided box: where L_gB1 (or a denominator) may vanish in Int(S)."""
    mid = {v: sp.Rational(int(((lo + hi) / 2).p), int(((lo + hi) / 2).q))
           for v, (lo, hi) in zip(t.variables, box)}

    def val(e: sp.Expr) -> str:
        try:
            return f"{float(e.xreplace(mid).evalf(30)):.3g}"
        except (TypeError, ValueError):  # undefined at the midpoint
            return "undefined"

    at = ", ".join(f"{v}={float(q):.6g}" for v, q in mid.items())
    where = (f"a box around ({at}) stays undecided at the minimum width (there h_{t.barrier} ≈ "
             f"{val(t.h)}, L_gB1 ≈ [{', '.join(val(e) for e in t.entries)}]")
    if t.unguarded:
        where += (f", denominator factors not known to be nonzero ≈ "
                  f"[{', '.join(val(f) for f in t.unguarded)}]")
        return "L_gB1 may vanish, or a denominator of L_gB1 may vanish, in Int(S): " + where + ")"
    return "L_gB1 may vanish in Int(S): " + where + ")"


def prove_barrier_decrease(model, name: str, *, max_boxes: int = MAX_BOXES):
    """The ``certify-proof/1`` claim for ``mcbf.decrease[name]`` (a
    :class:`~certify.prove.proof_file.Claim`, or ``NotAttempted`` when the argument does
    not apply: bounded inputs, no input, ``L_gB1 ≡ 0``)."""
    cid = f"mcbf.decrease[{name}]"
    t0 = time.perf_counter()
    target = emptiness_target(model, name)
    if isinstance(target, str):
        return NotAttempted(cid, target)
    box = {v: lohi for v, lohi in zip(target.variables, target.box)}
    proof = prove_positive(target.expr, box, constraint=target.h, nonneg=False,
                           max_boxes=max_boxes, min_width=MIN_WIDTH, centered=False,
                           split="widest", stop_at_undecided=True, dive=True)
    stmt = _statement(target)
    region = target.region_json()
    st = proof.stats
    if not proof.proved:
        why = (_candidate_zero(target, proof.undecided[0]) if proof.undecided
               else proof.reason)
        return Claim(id=cid, kind="mcbf.decrease", subject=name, ref=_REF, method="none",
                     verdict="not_proved", statement=stmt, region=region, certificate=None,
                     reason=f"the set {{L_gB1 = 0}} ∩ Int(S) is not shown empty: {why}; (8) bites "
                            "there and the checker samples it",
                     seconds=time.perf_counter() - t0, notes=(f"cover stats: {st}",))
    leaves = st["leaves_certified"] + st.get("leaves_outside", 0)
    return Claim(id=cid, kind="mcbf.decrease", subject=name, ref=_REF, method=METHOD,
                 verdict="proved", statement=stmt, region=region,
                 certificate={"cover": proof.to_dict()},
                 reason=(f"interval cover: {leaves} leaves ({st['leaves_certified']} with Σ N_j² > 0, "
                         f"{st.get('leaves_outside', 0)} outside h >= 0), {st['boxes_processed']} boxes"),
                 seconds=time.perf_counter() - t0,
                 notes=(*target.lifted.notes, f"cover stats: {st}"))


def check_claim(model, claim) -> tuple[bool, str]:
    """Re-check an ``interval_emptiness`` claim against ``model`` (module docstring, step 3)."""
    if claim.kind != "mcbf.decrease":
        return False, f"method {METHOD} is not defined for {claim.kind}"
    target = emptiness_target(model, claim.subject)
    if isinstance(target, str):
        return False, f"the condition cannot be re-derived as an emptiness target: {target}"
    canon = lambda o: json.dumps(o, sort_keys=True, ensure_ascii=False)  # noqa: E731
    if canon(dict(claim.region)) != canon(target.region_json()):
        return False, ("the stated region (numerators, denominators, factors, constraint or box) "
                       "differs from the one re-derived from the model")
    if claim.statement != _statement(target):
        return False, "the statement differs from the re-derived one"
    cover = (claim.certificate or {}).get("cover")
    if not isinstance(cover, dict):
        raise ProofFileError(f"claim {claim.id}: certificate.cover must be an object")
    box = cover.get("box")
    if not isinstance(box, list) or len(box) != len(target.box):
        return False, "the cover's box has the wrong dimension"
    for side, (tlo, thi) in zip(box, target.box):
        if not isinstance(side, list) or len(side) != 2:
            return False, "the cover's box is malformed"
        if not (parse_fraction(side[0], "box") <= tlo and thi <= parse_fraction(side[1], "box")):
            return False, f"the cover's box {box} does not contain the region"
    if cover.get("exclude") is not None:
        return False, "the cover excludes a ball: it does not cover the region"
    ok, why = verify_interval(cover, target.expr, target.variables, nonneg=False,
                              constraint=target.h)
    return ok, why
