"""Findings in words: for each condition that fails, one sentence of cause and one of fix,
generated from the evidence the checker produced — never from the model file's comments.

Two steps, so each can be tested on its own:

1. :func:`facts` reads a :class:`~certify.conditions.base.ConditionResult` (and, where the
   evidence is a concrete history, evaluates the model's own terms there: the parts of
   ``a_i`` of eq. (5), ``U_i``, every ``h_k``, ``f_i`` at the equilibrium) into a flat dict
   of numbers and words.
2. :data:`RULES`, a table of finding kinds: the first rule of the condition's kind whose
   test holds on the facts writes the cause and the fix.  A kind with no specific rule that
   applies gets the generic finding of its kind (:func:`_generic`), which states what
   failed and where and does not guess why.

The kinds (``Rule.key``):

=============================  ===========================================================
``decrease.unweighted_delay``  (5) fails where φ_i(0) = x_i* (V_i1 = 0, b_i = 0) but V_i2 > 0,
                               and V_i2's integrand has no weight in θ
``decrease.uncontrolled``      (5) fails where the input cannot act (the positive terms of a_i named)
``barrier.uncontrolled``       (8) fails: L_fB1 + D⁺B2 exceeds η(h_k) − Σ_j χ_kj(h_j) (and L_gB1 = 0?)
``dscp.drift_at_target``       Def. 5 fails and f_i(x*) ≠ 0
``dscp.bounded_away``          Def. 5 fails: sup r_i(δ) tends to a positive value / ∞
``boundary.other_subsystem``   (16) fails on ∂S where only other subsystems' barriers vanish
``regularity.critical_point``  G_i = 0 where ∂U_i/∂x_i = 0 (a minimum, maximum or saddle)
``regularity.null_direction``  G_i = 0 where ∂U_i/∂x_i ≠ 0 is orthogonal to g_i
``manifold.vacuous``           (17) holds only because U_i has no root in S (none found, or proved; a note)
``small_gain.zero_decay``      a decay gain ρ_i ≡ 0 (not of class K)
``small_gain.self_gain``       ρ̃_i = ρ̄_i − γ̄_ii ≤ 0 for some i
``small_gain.spectral``        ρ(M) ≥ 1
=============================  ===========================================================
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import sympy as sp

from certify.conditions.catalogue import entry
from certify.model.features import THETA, DelayFeature, IntegralFeature, StateFeature
from certify.report.fmt import num, tidy, vector

__all__ = ["RULES", "Finding", "Rule", "facts", "finding", "findings"]

#: below this (relative to the size of the terms) a quantity counts as zero
ZERO = 1e-9
#: a point value this close (relative) to the equilibrium is "at the target" in the words
AT_TARGET = 1e-4


@dataclass(frozen=True)
class Finding:
    """Cause and fix of one condition kind's failure, for the conditions ``ids``."""

    #: the finding kind (``Rule.key``, or ``<condition kind>.generic``)
    key: str
    #: the condition kind of the catalogue
    kind: str
    ids: tuple[str, ...]
    #: one sentence each
    cause: str
    fix: str
    #: a rule of :data:`RULES` applied (False: the generic finding of the kind)
    specific: bool
    #: falsified, or a note on a condition that passed/proved (``manifold.vacuous``)
    status: str = "falsified"
    #: the cause in each condition's own numbers, parallel to ``ids`` (``cause`` is the first)
    causes: tuple[str, ...] = ()

    def cause_of(self, cid: str) -> str:
        """The cause with the numbers of condition ``cid``."""
        return dict(zip(self.ids, self.causes)).get(cid, self.cause)

    def to_json(self) -> dict[str, Any]:
        return {"key": self.key, "kind": self.kind, "ids": list(self.ids), "cause": self.cause,
                "fix": self.fix, "specific": self.specific, "status": self.status,
                "causes": dict(zip(self.ids, self.causes))}


@dataclass(frozen=True)
class Rule:
    """One finding kind: applies to ``kind`` when ``test(facts)``; writes cause and fix."""

    key: str
    kind: str
    test: Callable[[Mapping[str, Any]], bool]
    cause: Callable[[Mapping[str, Any]], str]
    #: a sentence, or a function of the facts writing it
    fix: str | Callable[[Mapping[str, Any]], str]
    #: the status it applies to (a note rule reads a condition that holds)
    status: str = "falsified"


# --------------------------------------------------------------------------- facts
def _small(x: float | None, scale: float) -> bool:
    return x is not None and abs(x) <= ZERO * (1.0 + abs(scale))


def _value(expr: sp.Expr, model, values: Mapping[str, float]) -> float | None:
    """``expr`` (parameters substituted) at feature values given by symbol name; None if unbound."""
    e = model.numeric(expr)
    subs = {}
    for s in e.free_symbols:
        if s.name not in values:
            return None
        subs[s] = sp.Float(values[s.name], 30)
    try:
        v = complex(sp.N(e.xreplace(subs), 20))
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return v.real if abs(v.imag) <= 1e-12 * (1 + abs(v.real)) and math.isfinite(v.real) else None


def _equilibrium(model) -> dict[str, float]:
    return {s: float(model.numeric(e)) for sub in model.subsystems
            for s, e in zip(sub.states, sub.equilibrium)}


def _base(c) -> dict[str, Any]:
    ce = c.counterexample
    return {"id": c.id, "kind": c.kind, "status": c.status, "subject": c.subject, "ref": c.ref,
            "statement": entry(c.kind).statement, "worst_margin": c.worst_margin, "samples": c.samples,
            "message": c.message, "margin": None if ce is None else ce.reevaluated_margin,
            "history": ce is not None}


def _decrease(c, model, f: dict[str, Any]) -> None:
    ce = c.counterexample
    f["domain"] = str(dict(c.evidence).get("domain", ""))
    f["b_zero"] = "b_i = 0" in f["domain"]
    f["no_input"] = "b_i ≡ 0" in f["domain"]
    lt = model.derived.lyapunov.get(c.subject)
    if ce is None or lt is None:
        return
    vals = dict(ce.features)
    for name in ("V1", "V2", "LfV1", "DV2", "rho", "gamma_sum", "a"):
        f[name] = _value(getattr(lt, name), model, vals)
    f["scale"] = sum(abs(f[k]) for k in ("LfV1", "DV2", "rho", "gamma_sum") if f.get(k) is not None)
    table = model.features
    ints = [table.feature(s) for s in table.of(lt.V2) if isinstance(table.feature(s), IntegralFeature)]
    f["integrals"] = len(ints)
    f["weighted"] = any(THETA in q.integrand.free_symbols for q in ints)
    V = (f.get("V1") or 0.0) + (f.get("V2") or 0.0)
    f["rho_slope"] = f["rho"] / V if f.get("rho") is not None and V > 0 else None
    # the instants where the subsystem's certified coordinates sit at the equilibrium
    sub = model.subsystem(c.subject)
    eq = _equilibrium(model)
    by_instant: dict[sp.Expr, list[bool]] = {}
    for s in table.symbols():
        feat = table.feature(s)
        if isinstance(feat, StateFeature | DelayFeature) and feat.state in sub.output and s.name in vals:
            x = eq[feat.state]
            by_instant.setdefault(feat.instant, []).append(abs(vals[s.name] - x) <= AT_TARGET * (1 + abs(x)))
    at = [("θ = 0" if t == 0 else f"θ = {sp.sstr(t)}")
          for t, ok in sorted(by_instant.items(), key=lambda kv: -float(kv[0]))
          if len(ok) == len(sub.output) and all(ok)]
    f["at_target"] = at


def _barrier(c, model, f: dict[str, Any]) -> None:
    ce = c.counterexample
    bt = model.derived.barriers.get(c.subject)
    if ce is None or bt is None:
        return
    vals = dict(ce.features)
    for name in ("h", "LfB1", "DB2", "rhs"):
        f[name] = _value(getattr(bt, name), model, vals)
    lg = [_value(e, model, vals) for e in bt.LgB1]
    f["LgB1"] = None if any(v is None for v in lg) else float(np.linalg.norm(lg))
    f["point"] = {k: v for k, v in vals.items() if k in model.subsystem(bt.subsystem).states}


def _dscp_curve(c, f: dict[str, Any]) -> None:
    """The DSCP curve of the evidence (undefined shells, ``None``, read as ∞)."""
    ev = dict(c.evidence)
    r = [math.inf if v is None else float(v) for v in ev.get("sup_r", [])]
    f["deltas"], f["sup_r"] = list(ev.get("deltas", [])), r
    f["limit"] = r[-1] if r else None


def _dscp(c, model, f: dict[str, Any]) -> None:
    _dscp_curve(c, f)
    if c.counterexample is not None:
        f["epsilon"] = dict(c.counterexample.extra).get("epsilon")
    sub = model.subsystem(c.subject)
    eq = _equilibrium(model)
    table = model.features
    vals: dict[str, float] = {}
    for s in set().union(*(sp.sympify(e).free_symbols for e in sub.f)):
        if table.is_feature(s) and isinstance(table.feature(s), StateFeature | DelayFeature):
            vals[s.name] = eq[table.feature(s).state]
    drift = [_value(e, model, vals) for e in sub.f]
    f["drift"] = None if any(d is None for d in drift) else float(np.linalg.norm(drift))


def _boundary(c, model, f: dict[str, Any]) -> None:
    ce = c.counterexample
    sl = model.derived.sliding.get(c.subject)
    if ce is None or sl is None:
        return
    U = _value(sl.U, model, dict(ce.features))
    f["U"] = U
    m = ce.reevaluated_margin
    f["U_xi"] = math.sqrt(U * U - m) if U is not None and U * U - m >= 0 else None
    now = dict(ce.points.get("0.0", {}))
    hs = []
    for b in model.barriers:
        h = _value(model.derived.barriers[b.name].h, model, now)
        if h is not None:
            hs.append((b.name, b.subsystem, h))
    hmin = min((abs(h) for _, _, h in hs), default=None)
    on = [(n, s) for n, s, h in hs if hmin is not None and abs(h) <= max(1e-6, 10 * hmin)]
    f["on_boundary"] = [n for n, _ in on]
    f["boundary_owners"] = sorted({s for _, s in on})
    f["own_on_boundary"] = any(s == c.subject for _, s in on)


def _regularity(c, model, f: dict[str, Any]) -> None:
    ce = c.counterexample
    if ce is None:
        return
    extra = dict(ce.extra)
    f["G_norm"], f["H_g_norm"] = extra.get("G_norm"), extra.get("H_norm_g_norm")
    sub = model.subsystem(c.subject)
    f["point"] = {s: ce.features[s] for s in sub.states if s in ce.features}
    sl = model.derived.sliding.get(c.subject)
    if sl is None:
        return
    U = model.numeric(sl.U)
    own = [s for s in sub.symbols if s in U.free_symbols]
    H = sp.hessian(U, own)
    try:
        Hv = np.array(H.xreplace({s: sp.Float(ce.features[s.name], 30) for s in H.free_symbols
                                  if s.name in ce.features}).evalf(20), dtype=float)
        w = np.linalg.eigvalsh(Hv)
    except (TypeError, ValueError, KeyError, np.linalg.LinAlgError):
        return
    tol = 1e-9 * float(np.max(np.abs(w))) if w.size else 0.0
    f["critical_type"] = ("degenerate" if np.any(np.abs(w) <= tol) else "minimum" if np.all(w > 0)
                          else "maximum" if np.all(w < 0) else "saddle")
    f["critical_in"] = [s.name for s in own]
    f["point"] = {k: v for k, v in f["point"].items() if k in f["critical_in"]}


def _small_gain(c, model, f: dict[str, Any]) -> None:
    ev = dict(c.evidence)
    cert = ev.get("certificate") if isinstance(ev.get("certificate"), Mapping) else {}
    f["spectral_radius"] = ev.get("spectral_radius", cert.get("spectral_radius"))
    order = list(ev.get("order", []))
    rt = [float(sp.Rational(v)) for v in cert.get("rho_tilde", []) or []]
    f["rho_tilde"] = dict(zip(order, rt)) if len(order) == len(rt) else {}
    f["self_gain"] = [k for k, v in f["rho_tilde"].items() if v <= 0]
    f["violating_s"] = cert.get("violating_s")
    v = ev.get("violation")
    f["violation"] = v if isinstance(v, str) else None


_FACTS: dict[str, Callable[[Any, Any, dict[str, Any]], None]] = {
    "mclf.decrease": _decrease, "mcbf.decrease": _barrier, "dscp": _dscp, "sliding.boundary": _boundary,
    "sliding.regularity": _regularity, "mclf.small_gain": _small_gain, "mcbf.small_gain": _small_gain,
}


def facts(c, model) -> dict[str, Any]:
    """The flat evidence of one condition the rules read (module docstring, step 1).

    A model evaluation that fails leaves its facts out: the rules then fall back to the
    generic finding, which needs only what the checker reported.
    """
    f = _base(c)
    fill = _FACTS.get(c.kind)
    if fill is not None and model is not None and not model.families:
        try:
            fill(c, model, f)
        except (KeyError, ValueError, TypeError, ZeroDivisionError, AttributeError):
            pass
    elif fill is not None and c.kind in ("dscp", "mclf.small_gain", "mcbf.small_gain"):
        # their evidence alone carries what the rules read (no model evaluation needed)
        if c.kind == "dscp":
            _dscp_curve(c, f)
        else:
            _small_gain(c, None, f)
    return f


# --------------------------------------------------------------------------- rules
def _terms(f: Mapping[str, Any]) -> str:
    names = (("L_fV_i1", "LfV1"), ("D⁺V_i2", "DV2"), ("ρ_i(V_i)", "rho"), ("Σ_j γ_ij(V_j)", "gamma_sum"))
    parts = []
    for label, k in names:
        if f.get(k) is not None:
            sign = "− " if k == "gamma_sum" else "+ " if parts else ""
            parts.append(f"{sign}{label} ({num(f[k])})")
    return " ".join(parts) + (f" = {num(f['a'])}" if f.get("a") is not None else "")


def _at(f: Mapping[str, Any]) -> str:
    at = f.get("at_target") or []
    return " and ".join(at) if at else "θ = 0"


def _where_b(f: Mapping[str, Any]) -> str:
    if f.get("b_zero"):
        return "where b_i = L_gV_i1 = 0, so no input can help"
    if f.get("no_input"):
        return "with no input acting on V_i1 (b_i ≡ 0)"
    return "even with the best input of the bounded U_i"


def _positive_terms(f: Mapping[str, Any]) -> str:
    pos = [(label, f[k]) for label, k in (("L_fV_i1", "LfV1"), ("D⁺V_i2", "DV2"), ("ρ_i(V_i)", "rho"))
           if f.get(k) is not None and f[k] > 0]
    return ", ".join(f"{lbl} = {num(v)}" for lbl, v in pos) or "no single term"


def _lim(f: Mapping[str, Any]) -> str:
    d, r = f.get("deltas") or [], f.get("sup_r") or []
    if not r:
        return "sup r_i(δ) stays away from 0"
    first, last = (num(d[0]), num(d[-1])) if d else ("?", "?")
    return f"sup r_i = {num(r[-1])} at ‖φ‖ ≤ {last} (from {num(r[0])} at δ = {first})"


# decrease.unweighted_delay
def _unweighted(f: Mapping[str, Any]) -> bool:
    return (f.get("b_zero", False) and _small(f.get("V1"), f.get("scale", 0.0)) and (f.get("V2") or 0) > 0
            and f.get("integrals", 0) > 0 and not f.get("weighted", True)
            and (f.get("rho") or 0) > 0 and (f.get("a") or 0) > 0)


def _unweighted_cause(f: Mapping[str, Any]) -> str:
    return (f"(5) fails on histories with φ_i at the target at {_at(f)} (V_i1 = 0, so b_i = 0 and no input "
            f"acts) but V_i2 = {num(f['V2'])} > 0 from the stretch between: there a_i = {_terms(f)} > 0, "
            "and since V_i2's integrand carries no weight in θ, D⁺V_i2 has no −λ·V_i2 part that could "
            "dominate ρ_i(V_i2).")


def _unweighted_fix(f: Mapping[str, Any]) -> str:
    s = f.get("rho_slope")
    lam = f"λ ≥ ρ_i(V_i)/V_i = {num(s)} here" if s else "λ at least the slope of ρ_i"
    return (f"Weight V_i2's integrand by e^{{λθ}} (θ ∈ [−Δ, 0]) with {lam}: D⁺V_i2 then contains "
            "−λ·V_i2, which makes a_i ≤ 0 where V_i1 = 0.")


# decrease.uncontrolled
def _uncontrolled_cause(f: Mapping[str, Any]) -> str:
    return (f"(5) fails {_where_b(f)}: a_i = {_terms(f)} > 0 at the counterexample "
            f"(positive: {_positive_terms(f)}).")


def _uncontrolled_fix(f: Mapping[str, Any]) -> str:
    more = "" if f.get("no_input") else ", or give the input authority there (L_gV_i1 ≠ 0)"
    return (f"Change V_i (or ρ_i, γ_ij) so that a_i ≤ 0 wherever the input cannot act on V_i1{more}; "
            "the history below is where it must hold.")


# barrier.uncontrolled
def _barrier_known(f: Mapping[str, Any]) -> bool:
    return all(f.get(k) is not None for k in ("LfB1", "DB2", "rhs", "LgB1"))


def _barrier_cause(f: Mapping[str, Any]) -> str:
    if f["LgB1"] <= 1e-9 * (1 + abs(f["LfB1"])):
        tail = ", and L_gB1 = 0 there, so no input can lower it."
    else:
        tail = f", and the inputs (|L_gB1| = {num(f['LgB1'])}) cannot close the gap."
    return (f"(8) fails at {vector(f.get('point', {}))}, where h_k = {num(f['h'])}: L_fB1 + D⁺B2 = "
            f"{num(f['LfB1'] + f['DB2'])} exceeds η(h_k) − Σ_j χ_kj(h_j) = {num(f['rhs'])}{tail}")


_BARRIER_FIX = (
    "The drift pushes B_k up faster than (8) allows where the input has no authority: a barrier whose "
    "L_gB1 ≠ 0 there, a larger η_k, or inputs that act on h_k.")


# dscp.*
def _bounded_away(f: Mapping[str, Any]) -> bool:
    r = f.get("sup_r") or []
    return bool(r) and not (r[-1] <= ZERO)


def _drift(f: Mapping[str, Any]) -> bool:
    return _bounded_away(f) and (f.get("drift") or 0.0) > 1e-9


def _drift_cause(f: Mapping[str, Any]) -> str:
    return (f"Def. 5 fails: f_i ≠ 0 at the equilibrium (|f_i(x*)| = {num(f['drift'])}), so an input must "
            f"cancel it arbitrarily close to x*, and the min-norm effort does not vanish: {_lim(f)}.")


_DRIFT_FIX = (
    "Def. 5 cannot hold while f_i(x*) ≠ 0: make x* an equilibrium of the unforced network (f_i(x*) = 0, "
    "the paper's standing assumption), e.g. by changing the coupling or the targets.")


def _away_cause(f: Mapping[str, Any]) -> str:
    inf = " (∞: b_i = 0 where a_i > 0)" if math.isinf(f["sup_r"][-1]) else ""
    return (f"Def. 5 fails: the min-norm effort r_i = max(a_i, 0)/|b_i| does not tend to 0 as ‖φ‖ → 0: "
            f"{_lim(f)}{inf}.")


_AWAY_FIX = (
    "Near the equilibrium a_i must be ≤ 0 wherever |b_i| is small (e.g. a V_i whose decrease needs no "
    "input near x*); the shells δ of the curve below show where it fails.")


# boundary.other_subsystem
def _other(f: Mapping[str, Any]) -> bool:
    return bool(f.get("on_boundary")) and not f.get("own_on_boundary", True) and f.get("U") is not None


def _other_cause(f: Mapping[str, Any]) -> str:
    return (f"(16) is required on all of ∂S = ∂(S_1 × … × S_p): at the counterexample the boundary is "
            f"reached by {', '.join(f['on_boundary'])} (of {', '.join(f['boundary_owners'])}), not by a "
            f"barrier of {f['subject']}, so U_i stays finite there: U_i = {num(f['U'])} while "
            f"|U_i(ξ)| = {num(f.get('U_xi'))}.")


_OTHER_FIX = (
    "U_i only grows at subsystem i's own barriers: either U_i must also grow where the other subsystems "
    "reach their boundaries, or (16) must be read on ∂S_i alone — which the paper does not state and "
    "certify does not assume.")


# regularity.*
def _critical(f: Mapping[str, Any]) -> bool:
    hg = f.get("H_g_norm")
    return hg is not None and hg <= 1e-20


def _critical_cause(f: Mapping[str, Any]) -> str:
    what = f"{f['critical_type']} of U_i" if f.get("critical_type") else "critical point of U_i"
    return (f"G_i = H_i g_i = 0 at a {what} (∂U_i/∂x_i = 0 at {vector(f.get('point', {}))}): the "
            "sliding-mode law (15) divides by ‖G_i‖² = 0 there.")


_CRITICAL_FIX = (
    "(15) needs ∂U_i/∂x_i ≠ 0 on S, which no U_i with a critical point in S gives — and a U_i that grows "
    "to +∞ at the boundary of a bounded S_i always has an interior minimum; the paper points to "
    "higher-order sliding surfaces for G_i = 0, which certify does not check.")


def _null_cause(f: Mapping[str, Any]) -> str:
    return (f"G_i = H_i g_i = 0 with ∂U_i/∂x_i ≠ 0 (‖H_i‖‖g_i‖ = {num(f['H_g_norm'])}) at "
            f"{vector(f.get('point', {}))}: the gradient of U_i is orthogonal to every input direction.")


_NULL_FIX = "The inputs must act along ∂U_i/∂x_i on all of S: change U_i or the input matrix g_i."


# manifold.vacuous
def _vacuous_cause(f: Mapping[str, Any]) -> str:
    return ("(17) holds only vacuously: no root of U_i was found in S, so the sliding surface U_i = 0 is "
            "empty and W_i = U_i²/2 cannot reach 0 — Theorem 3's convergence to it cannot happen as stated.")


def _vacuous_proved_cause(f: Mapping[str, Any]) -> str:
    return ("(17) is proved only vacuously: U_i has no zero on S (an exact argument), so the sliding "
            "surface U_i = 0 is empty and W_i = U_i²/2 cannot reach 0 — Theorem 3's convergence to it "
            "cannot happen as stated.")


_VACUOUS_FIX = (
    "Give U_i a zero set inside Int(S_i), for instance by offsetting the barrier terms of U_i by their "
    "value at the target.")


# small_gain.*
def _zero_cause(f: Mapping[str, Any]) -> str:
    return (f"{f['violation']}: a decay gain that vanishes is not of class K, so no vector ζ can make the "
            "small-gain sum negative and item (iii) fails exactly.")


_ZERO_FIX = "Give every decay gain a positive slope (e.g. ρ_i(s) = r·s with r > 0) and check again."


def _self_cause(f: Mapping[str, Any]) -> str:
    bad = vector({k: f["rho_tilde"][k] for k in f["self_gain"]})
    return (f"ρ̃_i = ρ̄_i − γ̄_ii ≤ 0 for {', '.join(f['self_gain'])} {bad}: the own decay does not exceed "
            "the self-coupling, so no small-gain vector exists.")


_SELF_FIX = "Make ρ̄_i > γ̄_ii for every subsystem (a faster decay in (5) or a smaller γ_ii)."


def _spectral_cause(f: Mapping[str, Any]) -> str:
    return f"The coupling is too strong: ρ(M) = {num(f['spectral_radius'])} ≥ 1 for M_ij = γ̄_ij/ρ̃_j."


_SPECTRAL_FIX = "Reduce the gains γ̄_ij or increase ρ̄_j until ρ(M) < 1."


_SMALL_GAIN = (
    ("zero_decay", lambda f: "≡ 0" in (f.get("violation") or ""), _zero_cause, _ZERO_FIX),
    ("self_gain", lambda f: bool(f.get("self_gain")), _self_cause, _SELF_FIX),
    ("spectral", lambda f: f.get("spectral_radius") is not None, _spectral_cause, _SPECTRAL_FIX),
)

#: the finding kinds, first match wins within a condition kind (module docstring)
RULES: tuple[Rule, ...] = (
    Rule("decrease.unweighted_delay", "mclf.decrease", _unweighted, _unweighted_cause, _unweighted_fix),
    Rule("decrease.uncontrolled", "mclf.decrease", lambda f: f.get("a") is not None, _uncontrolled_cause,
         _uncontrolled_fix),
    Rule("barrier.uncontrolled", "mcbf.decrease", _barrier_known, _barrier_cause, _BARRIER_FIX),
    Rule("dscp.drift_at_target", "dscp", _drift, _drift_cause, _DRIFT_FIX),
    Rule("dscp.bounded_away", "dscp", _bounded_away, _away_cause, _AWAY_FIX),
    Rule("boundary.other_subsystem", "sliding.boundary", _other, _other_cause, _OTHER_FIX),
    Rule("regularity.critical_point", "sliding.regularity", _critical, _critical_cause, _CRITICAL_FIX),
    Rule("regularity.null_direction", "sliding.regularity", lambda f: f.get("H_g_norm") is not None,
         _null_cause, _NULL_FIX),
    *(Rule("manifold.vacuous", "sliding.manifold", lambda f: "vacuous" in f.get("message", ""), cause,
           _VACUOUS_FIX, status=status)
      for status, cause in (("passed", _vacuous_cause), ("proved", _vacuous_proved_cause))),
    # Def. 6(iii) reads the same small-gain evidence as Def. 4(iii), on η and χ
    *(Rule(f"{prefix}.{key}", kind, test, cause, fix) for prefix, kind in (
        ("small_gain", "mclf.small_gain"), ("barrier_small_gain", "mcbf.small_gain"))
      for key, test, cause, fix in _SMALL_GAIN),
)


def _generic(f: Mapping[str, Any]) -> tuple[str, str]:
    if f.get("history"):
        cause = (f"{f['ref']} fails on a concrete history (re-evaluated margin {num(f['margin'])}, negative "
                 f"= violated): {f['statement']} does not hold there; the evidence does not single out a "
                 "cause.")
    else:
        cause = f"{f['ref']} fails by an exact argument of the checker: {tidy(f['message'])}"
    return (cause, "No specific fix follows from the evidence: change the functional (or gains) so the "
                   "inequality holds at the counterexample shown, then check again.")


def finding(f: Mapping[str, Any]) -> Finding | None:
    """The finding of one condition's facts: the first applicable rule, else the generic one
    (falsified only); ``None`` for a condition with nothing to say."""
    for r in RULES:
        if r.kind == f["kind"] and r.status == f["status"] and r.test(f):
            cause = r.cause(f)
            fix = r.fix if isinstance(r.fix, str) else r.fix(f)
            return Finding(r.key, f["kind"], (f["id"],), cause, fix, True, f["status"], (cause,))
    if f["status"] != "falsified":
        return None
    cause, fix = _generic(f)
    return Finding(f"{f['kind']}.generic", f["kind"], (f["id"],), cause, fix, False, causes=(cause,))


def findings(conditions: Sequence[Any], model) -> list[Finding]:
    """One finding per (condition kind, finding kind), in model order, covering every condition
    it applies to; ``cause`` has the first condition's numbers, ``causes`` each one's."""
    out: dict[tuple[str, str], Finding] = {}
    for c in conditions:
        if c.status != "falsified" and not any(r.kind == c.kind and r.status == c.status for r in RULES):
            continue
        fd = finding(facts(c, model))
        if fd is None:
            continue
        key = (fd.kind, fd.key)
        if key in out:
            prev = out[key]
            out[key] = replace(prev, ids=prev.ids + fd.ids, causes=prev.causes + fd.causes)
        else:
            out[key] = fd
    return list(out.values())
