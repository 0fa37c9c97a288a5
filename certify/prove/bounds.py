"""Def. 4(i) and Def. 6(i) on the condition's whole domain: ``mclf.bounds`` and ``mcbf.bounds``.

**``mcbf.bounds[k]`` by the reciprocal identity** (method ``reciprocal_identity``).  When
``B_k = B_k1`` (``B_k2 = 0``) and ``1/B_k = c·h_k`` exactly for a rational ``c > 0`` (sympy
``cancel``, rational-function arithmetic), then on ``Int(S) ⊂ {h_k > 0}`` (DESIGN §1 item 9)
``B_k = 1/(c h_k) > 0``, and ``1/B_k = c h_k → 0`` at ``∂S_k`` — the no-α reading of
Def. 6(i) on all of ``Int(S)``, the strip next to ``∂S`` included.  With α's given, the
bounds ``α_1(h) ≤ 1/B ≤ α_2(h)`` become ``α_1(s) ≤ c s ≤ α_2(s)`` for ``s = h_k`` in
``[0, h_max]``, ``h_max`` an arb upper bound of ``h_k`` over the region box (so the interval
contains ``h_k(φ)`` for every ``φ ∈ Int(S) ∩ region``): each side is an exact identity or
a one-dimensional interval cover (:func:`certify.prove.interval.prove_positive`).

**``mclf.bounds[i]`` without α's** (method ``lyapunov_definite``), the checker's reading
(``V_i ≥ 0`` and ``V_i2 ≥ 0``, ``V_i(x*) = 0``, ``V_i1`` positive definite and radially
unbounded in the output coordinates ``y``):

1. ``V_i1(y) − ε|y − y*|² `` is a sum of squares (exact Gram certificate,
   :mod:`certify.prove.sos`; global, so positive definiteness *and* radial unboundedness);
2. ``V_i1(x*) = 0`` and ``V_i2`` at the constant history ``x*`` is ``0``, exactly (sympy);
3. ``V_i2 ≥ 0`` on the lifted box of the region (interval cover, ``nonneg``), which contains
   every feature vector of a history with values in the region (:mod:`certify.prove.lift`).

With α's given, ``α_2(‖φ_i − x*‖)`` reads the sup norm of the history, which is not a
feature: not attempted.

``certify verify`` re-derives each target from the model text and re-checks every part
(:func:`check_reciprocal`, :func:`check_lyapunov_bounds`): exact identities, exact SOS,
arb covers; the stated region and statement must equal the re-derived ones.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import sympy as sp

from certify._json import canonical
from certify.conditions import catalogue
from certify.errors import ProofFileError, UsageError
from certify.model.parts import S
from certify.prove.exact import format_fraction, parse_fraction, poly_from_sympy
from certify.prove.interval import prove_positive, verify_interval
from certify.prove.lift import LiftedBox, constant_history_features, enclose, lift, state_box
from certify.prove.proof_file import Claim, NotAttempted
from certify.prove.sos import SOSCertificate, prove_nonnegative, verify_sos

__all__ = [
    "LYAPUNOV_METHOD",
    "RECIPROCAL_METHOD",
    "check_lyapunov_bounds",
    "check_reciprocal",
    "lyapunov_bounds_target",
    "prove_lyapunov_bounds",
    "prove_reciprocal_bounds",
    "reciprocal_target",
]

RECIPROCAL_METHOD = "reciprocal_identity"
LYAPUNOV_METHOD = "lyapunov_definite"
#: ε of ``V_i1 ≥ ε|y − y*|²`` (tried in turn, largest first)
EPSILONS = (Fraction(1, 10), Fraction(1, 1000), Fraction(1, 10**6))
MAX_BOXES = 20_000


def _rational(e: sp.Expr) -> Fraction | None:
    e = sp.nsimplify(e, rational=True) if isinstance(e, sp.Float) else e
    return Fraction(int(e.p), int(e.q)) if e.is_Rational else None


# --------------------------------------------------------------------------- barriers
@dataclass(frozen=True)
class ReciprocalTarget:
    """``mcbf.bounds[k]`` when ``1/B_k = c·h_k`` (module docstring)."""

    barrier: str
    B: sp.Expr
    h: sp.Expr
    c: Fraction
    hmax: Fraction
    sides: tuple[tuple[str, sp.Expr], ...]  # (alpha1/alpha2, expression in s that must be >= 0)

    def region_json(self) -> dict[str, Any]:
        return {"set": "Int(S) ∩ region: the condition's whole domain (Int(S) ⊂ {h > 0})",
                "B": sp.sstr(self.B), "h": sp.sstr(self.h),
                "inverse_B": f"{format_fraction(self.c)}*h",
                "s_range": ["0", format_fraction(self.hmax)],
                "sides": {k: sp.sstr(e) for k, e in self.sides}}

    def statement(self) -> str:
        c = format_fraction(self.c)
        s = (f"1/B_{self.barrier} = {c}*h_{self.barrier} exactly, so B_{self.barrier} > 0 on "
             f"Int(S) (where h_{self.barrier} > 0) and 1/B_{self.barrier} -> 0 at the boundary "
             f"h_{self.barrier} = 0")
        if self.sides:
            s += ("; " + " and ".join(
                f"{'alpha1(s) <= ' + c + '*s' if k == 'alpha1' else c + '*s <= alpha2(s)'}"
                for k, _ in self.sides)
                + f" for s in [0, {format_fraction(self.hmax)}], which contains h on the region")
        return s


def reciprocal_target(model, name: str) -> ReciprocalTarget | str:
    """The target of ``mcbf.bounds[name]`` by the reciprocal identity, or why it does not apply."""
    bars = model.derived.barriers
    if name not in bars:
        return f"no barrier {name!r}"
    bt = bars[name]
    if sp.expand(model.numeric(bt.B2)) != 0:
        return "B2 is not 0"
    B = model.numeric(bt.B1)
    h = model.numeric(bt.h)
    ratio = sp.cancel(sp.together(1 / (B * h)))
    c = _rational(ratio) if not ratio.free_symbols else None
    if c is None or c <= 0:
        return "1/B is not a positive rational multiple of h"
    states = state_box(model)
    syms = sorted(h.free_symbols, key=str)
    if any(str(v) not in states for v in syms):
        return "h reads non-state features"
    try:
        hmax = enclose(h, [(v, *states[str(v)]) for v in syms])[1]
    except UsageError as exc:
        return f"h cannot be enclosed on the region: {exc}"
    if hmax <= 0:
        return "h <= 0 on the whole region: Int(S) ∩ region is empty"
    bar = model.barrier(name)
    sides = []
    for side, alpha in (("alpha1", bar.alpha1), ("alpha2", bar.alpha2)):
        if alpha is None:
            continue
        a = model.numeric(alpha)
        cs = sp.Rational(c.numerator, c.denominator) * S
        # not expanded: exp(a + b) → exp(a)·exp(b) overflows arb
        sides.append((side, cs - a if side == "alpha1" else a - cs))
    return ReciprocalTarget(name, B, h, c, hmax, tuple(sides))


def _identity(e: sp.Expr) -> bool:
    return sp.cancel(sp.together(e)) == 0


def prove_reciprocal_bounds(model, name: str) -> Claim | str:
    """The ``reciprocal_identity`` claim of ``mcbf.bounds[name]``, or why it does not apply
    (then the caller falls back to the cover of the region minus a disc)."""
    t0 = time.perf_counter()
    target = reciprocal_target(model, name)
    if isinstance(target, str):
        return target
    cert: dict[str, Any] = {"c": format_fraction(target.c)}
    for key, expr in target.sides:
        if _identity(expr):
            cert[key] = {"identity": True}
            continue
        proof = prove_positive(expr, {S: (Fraction(0), target.hmax)}, nonneg=True, max_boxes=MAX_BOXES)
        if not proof.proved:
            return f"{key}: the one-dimensional cover in s = h is {proof.verdict}: {proof.reason}"
        cert[key] = {"cover": proof.to_dict()}
    kind = "mcbf.bounds"
    return Claim(id=catalogue.condition_id(kind, name), kind=kind, subject=name, ref=catalogue.ref(kind),
                 method=RECIPROCAL_METHOD, verdict="proved", statement=target.statement(),
                 region=target.region_json(), certificate=cert,
                 reason="exact identity 1/B = c·h" + "".join(
                     f"; {k}: {'identity' if 'identity' in cert[k] else 'interval cover in s'}"
                     for k, _ in target.sides),
                 seconds=time.perf_counter() - t0)


def check_reciprocal(model, claim: Claim) -> tuple[bool, str]:
    """Re-check a ``reciprocal_identity`` claim against ``model``."""
    if claim.kind != "mcbf.bounds":
        return False, f"method {RECIPROCAL_METHOD} is not defined for {claim.kind}"
    target = reciprocal_target(model, claim.subject)
    if isinstance(target, str):
        return False, f"the identity 1/B = c·h does not hold for the model: {target}"
    if canonical(dict(claim.region)) != canonical(target.region_json()):
        return False, "the stated region differs from the re-derived one"
    if claim.statement != target.statement():
        return False, "the statement differs from the re-derived one"
    cert = dict(claim.certificate or {})
    if parse_fraction(cert.get("c"), "certificate.c") != target.c:
        return False, "the stated constant c differs from the re-derived 1/(B h)"
    if set(cert) != {"c", *(k for k, _ in target.sides)}:
        return False, f"certificate parts {sorted(cert)} are not c and the α sides"
    why = [f"1/B = {format_fraction(target.c)}·h (exact)"]
    for key, expr in target.sides:
        part = cert[key]
        if not isinstance(part, dict):
            raise ProofFileError(f"claim {claim.id}: certificate.{key} must be an object")
        if part.get("identity") is True:
            if not _identity(expr):
                return False, f"{key}: {expr} is not identically 0"
            why.append(f"{key}: identity")
            continue
        cover = part.get("cover")
        if not isinstance(cover, dict):
            raise ProofFileError(f"claim {claim.id}: certificate.{key}.cover must be an object")
        box = cover.get("box")
        if (not isinstance(box, list) or len(box) != 1 or parse_fraction(box[0][0], "box") > 0
                or parse_fraction(box[0][1], "box") < target.hmax):
            return False, f"{key}: the cover's box {box} does not contain [0, h_max]"
        if cover.get("exclude") is not None:
            return False, f"{key}: the cover excludes a ball"
        ok, w = verify_interval(cover, expr, (S,))
        if not ok:
            return False, f"{key}: {w}"
        why.append(f"{key}: {w}")
    return True, "; ".join(why)


# --------------------------------------------------------------------------- Lyapunov
@dataclass(frozen=True)
class LyapunovBoundsTarget:
    """``mclf.bounds[i]`` without α's (module docstring)."""

    subsystem: str
    V1: sp.Expr
    V2: sp.Expr
    deviations: tuple[sp.Symbol, ...]  # e_j = y_j − y_j* (fresh symbols)
    V1_shifted: sp.Expr  # V1 at y = y* + e
    xstar: dict[str, Fraction]
    lifted: LiftedBox | None  # of V2 (None when V2 = 0)

    def region_json(self) -> dict[str, Any]:
        return {"set": ("V_i1: all of R^n (global SOS); V_i2 >= 0: every history with values in "
                        "the region (lifted box)"),
                "V1": sp.sstr(self.V1), "V2": sp.sstr(self.V2),
                "equilibrium": {k: format_fraction(v) for k, v in self.xstar.items()},
                "deviation": [str(e) for e in self.deviations],
                **({"V2_box": self.lifted.to_json()} if self.lifted is not None else {})}

    def statement(self, eps: Fraction) -> str:
        ys = ", ".join(str(e) for e in self.deviations)
        return (f"V_{self.subsystem}1 >= {format_fraction(eps)}*|y - y*|^2 for every state "
                f"(deviation ({ys}); positive definite and radially unbounded), "
                f"V_{self.subsystem}(x*) = 0 at the constant history x*, and V_{self.subsystem}2 >= 0 "
                "for every history with values in the region; hence V_i >= 0 there")


def lyapunov_bounds_target(model, subsystem: str) -> LyapunovBoundsTarget | str:
    """The target of ``mclf.bounds[subsystem]``, or why it is not attempted."""
    ly = model.lyapunov_of(subsystem)
    if ly is None:
        return f"subsystem {subsystem!r} has no Lyapunov functional"
    if ly.alpha1 is not None or ly.alpha2 is not None:
        return ("alpha-bounds given: alpha2(‖φ_i − x*‖) reads the sup norm of the history, which is not "
                "a feature, so it cannot be lifted to a box (the checker samples it)")
    sub = model.subsystem(subsystem)
    lt = model.derived.lyapunov[subsystem]
    V1, V2 = sp.expand(model.numeric(lt.V1)), model.numeric(lt.V2)
    xstar: dict[str, Fraction] = {}
    for name, e in zip(sub.states, sub.equilibrium):
        q = _rational(sp.sympify(model.numeric(e)))
        if q is None:
            return f"the equilibrium value of {name} is not rational"
        xstar[name] = q
    ft = model.features
    outs = [ft.states[n] for n in sub.output]
    if V1.free_symbols - set(outs):
        return ("V_i1 reads states outside the output coordinates; positive definiteness in the output "
                "coordinates is not reduced to a polynomial inequality here")
    devs = tuple(sp.Symbol(f"e_{n}") for n in sub.output)
    shifted = sp.expand(V1.xreplace({y: d + sp.Rational(xstar[n].numerator, xstar[n].denominator)
                                     for y, d, n in zip(outs, devs, sub.output)}))
    try:
        poly_from_sympy(shifted, devs)
    except UsageError:
        return "V_i1 is not a polynomial with rational coefficients in the output states"
    try:
        lifted = lift(model, [V2]) if V2 != 0 else None
    except UsageError as exc:
        return f"V_i2 cannot be lifted to a box: {exc}"
    return LyapunovBoundsTarget(subsystem, V1, V2, devs, shifted, xstar, lifted)


def _at_equilibrium(model, t: LyapunovBoundsTarget) -> tuple[bool, str]:
    """``V_i1(x*) = 0`` and ``V_i2 = 0`` at the constant history ``x*``, exactly."""
    vals = {n: sp.Rational(q.numerator, q.denominator) for n, q in t.xstar.items()}
    for sub in model.subsystems:  # the neighbours' states at their equilibria too
        for n, e in zip(sub.states, sub.equilibrium):
            vals.setdefault(n, sp.nsimplify(model.numeric(e), rational=True))
    v1 = t.V1.xreplace({model.features.states[n]: v for n, v in vals.items()})
    if sp.simplify(v1) != 0:
        return False, f"V_i1(x*) = {v1}, not 0"
    if t.V2 != 0:
        feats = constant_history_features(model, model.features.of(t.V2), vals)
        v2 = sp.simplify(t.V2.xreplace(feats))
        if v2 != 0:
            return False, f"V_i2 at the constant history x* is {v2}, not 0"
    return True, "V_i(x*) = 0 exactly"


def prove_lyapunov_bounds(model, subsystem: str) -> Claim | NotAttempted:
    """The ``lyapunov_definite`` claim of ``mclf.bounds[subsystem]`` (module docstring)."""
    kind = "mclf.bounds"
    cid = catalogue.condition_id(kind, subsystem)
    t0 = time.perf_counter()
    target = lyapunov_bounds_target(model, subsystem)
    if isinstance(target, str):
        return NotAttempted(cid, target)

    def not_proved(why: str) -> Claim:
        return Claim(id=cid, kind=kind, subject=subsystem, ref=catalogue.ref(kind), method="none",
                     verdict="not_proved", statement=target.statement(EPSILONS[-1]),
                     region=target.region_json(), certificate=None, reason=why,
                     seconds=time.perf_counter() - t0)

    ok, why = _at_equilibrium(model, target)
    if not ok:
        return not_proved(why)
    sos = None
    for eps in EPSILONS:
        res = prove_nonnegative(target.V1_shifted, target.deviations, strict_ball=eps)
        if isinstance(res, SOSCertificate):
            sos = (eps, res)
            break
    if sos is None:
        return not_proved(f"no SOS certificate of V_i1 >= eps|y - y*|^2 for eps in "
                          f"{[format_fraction(e) for e in EPSILONS]}")
    cert: dict[str, Any] = {"epsilon": format_fraction(sos[0]), "sos": sos[1].to_json()}
    if target.lifted is not None:
        cover = prove_positive(target.V2, target.lifted.box, nonneg=True, max_boxes=MAX_BOXES)
        if not cover.proved:
            return not_proved(f"V_i2 >= 0 on the lifted box: cover {cover.verdict}: {cover.reason}")
        cert["V2_cover"] = cover.to_dict()
    return Claim(id=cid, kind=kind, subject=subsystem, ref=catalogue.ref(kind), method=LYAPUNOV_METHOD,
                 verdict="proved", statement=target.statement(sos[0]), region=target.region_json(),
                 certificate=cert, reason=f"global SOS (eps = {format_fraction(sos[0])}), exact value "
                 "at x*, arb cover of V_i2 >= 0", seconds=time.perf_counter() - t0,
                 notes=target.lifted.notes if target.lifted is not None else ())


def check_lyapunov_bounds(model, claim: Claim) -> tuple[bool, str]:
    """Re-check a ``lyapunov_definite`` claim against ``model``."""
    if claim.kind != "mclf.bounds":
        return False, f"method {LYAPUNOV_METHOD} is not defined for {claim.kind}"
    target = lyapunov_bounds_target(model, claim.subject)
    if isinstance(target, str):
        return False, f"the condition cannot be re-derived: {target}"
    if canonical(dict(claim.region)) != canonical(target.region_json()):
        return False, "the stated region differs from the re-derived one"
    cert = dict(claim.certificate or {})
    eps = parse_fraction(cert.get("epsilon"), "certificate.epsilon")
    if not eps > 0:
        return False, "epsilon must be positive"
    if claim.statement != target.statement(eps):
        return False, "the statement differs from the re-derived one"
    ok, why0 = _at_equilibrium(model, target)
    if not ok:
        return False, why0
    sos = cert.get("sos")
    if not isinstance(sos, dict):
        raise ProofFileError(f"claim {claim.id}: certificate.sos must be an object")
    if parse_fraction(sos.get("epsilon", "0"), "sos.epsilon") != eps:
        return False, "the SOS certificate's epsilon differs from the stated one"
    ok, why1 = verify_sos(sos, target.V1_shifted, target.deviations, require_strict=True)
    if not ok:
        return False, f"SOS: {why1}"
    why = [why0, f"SOS: {why1}"]
    if target.lifted is not None:
        cover = cert.get("V2_cover")
        if not isinstance(cover, dict):
            raise ProofFileError(f"claim {claim.id}: certificate.V2_cover must be an object")
        box = cover.get("box")
        if not isinstance(box, list) or len(box) != len(target.lifted.ranges):
            return False, "the V2 cover's box has the wrong dimension"
        for (lo, hi), r in zip(box, target.lifted.ranges):
            if not (parse_fraction(lo, "box") <= r.lo and r.hi <= parse_fraction(hi, "box")):
                return False, "the V2 cover's box does not contain the lifted box"
        if cover.get("exclude") is not None:
            return False, "the V2 cover excludes a ball"
        ok, w = verify_interval(cover, target.V2, target.lifted.variables)
        if not ok:
            return False, f"V2 >= 0: {w}"
        why.append(f"V2 >= 0: {w}")
    return True, "; ".join(why)
