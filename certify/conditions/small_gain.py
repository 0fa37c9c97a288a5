"""Small-gain conditions: ``mclf.small_gain`` (Def. 4(iii)) and ``mcbf.small_gain`` (Def. 6(iii)).

The gains come from the model: ``ρ_i, γ_ij`` of the ``[[lyapunov]]`` tables (indexed by
subsystem) and ``η_k, χ_kj`` of the ``[[barrier]]`` tables (indexed by barrier name;
DESIGN.md correction 4: Def. 6(iii)'s ``ω_i(ρ_i(s))`` reads ``ω_i(η_i(s))``).

* **Linear gains** (every gain is ``c·s`` after substituting parameters): decided
  exactly by :func:`certify.prove.small_gain.solve_small_gain` (LP with cvxpy, ζ rounded
  to rationals and re-checked exactly; a violating ``s`` checked exactly) — *proved* with
  the rational ζ and the spectral radius, or *falsified* with the violating ``s``.
* **Nonlinear gains**: :func:`certify.search.small_gain.search_small_gain`, a branch and
  bound with arb interval bounds over every direction of the positive orthant and the
  magnitudes ``‖s‖∞ ∈ S_RANGE``: *falsified* with a violating ``s`` (certain in arb,
  re-evaluated by a 50-digit inverse), or *inconclusive* with the fraction covered when the
  box budget runs out.  When every box is bounded away from violation the tails
  ``‖s‖∞ → 0`` and ``→ ∞`` are decided by :func:`certify.conditions.gain_tails.decide_tails`
  (linear bounds of the gains' leading regime in arb; the branch and bound on
  ``[10⁻¹⁰⁰, 10¹⁰⁰]`` where they do not decide): *passed* only when both tails are shown
  clean too (rigorous, but no certificate ``certify verify`` re-checks, so never *proved*),
  *falsified* with a violating ``s`` found in a tail, otherwise *inconclusive* with the reason.
* A decay gain that is identically zero (``ρ_i ≡ 0``) is not of class K, and item (iii)'s
  ``∫_0^∞ ζ_i(ρ_i(s)) ds = ∞`` cannot hold for a positive definite ``ζ_i`` (``ζ_i(0) = 0``):
  that is an exact falsification.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial

import numpy as np
import sympy as sp

from certify.conditions import catalogue
from certify.conditions.base import CheckSettings, Condition, ConditionResult
from certify.conditions.gain_tails import decide_tails
from certify.errors import UsageError
from certify.model.system import Model, S
from certify.prove.small_gain import solve_small_gain
from certify.search.small_gain import search_small_gain

__all__ = ["S_RANGE", "BarrierSmallGain", "LyapunovSmallGain", "conditions", "linear_coefficient"]

#: magnitudes ‖s‖∞ the branch and bound covers; the tails beyond are decided by gain_tails
S_RANGE = (1e-6, 1e6)


def factories(model: Model) -> list[tuple[str, Callable[[], Condition]]]:
    """``(id, build)`` of ``mclf.small_gain`` (models with ``[[lyapunov]]`` tables) and
    ``mcbf.small_gain`` (models with barriers), without building them."""
    out: list[tuple[str, Callable[[], Condition]]] = []
    if model.lyapunov:
        out.append((LyapunovSmallGain.kind, partial(LyapunovSmallGain, model)))
    if model.barriers:
        out.append((BarrierSmallGain.kind, partial(BarrierSmallGain, model)))
    return out


def conditions(model: Model) -> list[Condition]:
    """``mclf.small_gain`` when the model has ``[[lyapunov]]`` tables, ``mcbf.small_gain`` for barriers."""
    return [build() for _, build in factories(model)]


def linear_coefficient(expr: sp.Expr) -> sp.Rational | None:
    """``c`` if ``expr ≡ c·s`` with ``c`` rational (parameters already substituted), else ``None``."""
    e = sp.expand(sp.sympify(expr))
    if e == 0:
        return sp.Integer(0)
    if e.free_symbols - {S}:
        return None
    c = sp.simplify(e / S)
    if c.free_symbols or not c.is_Rational:
        return None
    return c


class _SmallGain(Condition):
    subject = ""
    subject_kind = "network"
    #: label of the decay gain and of the coupling gains in messages
    names: tuple[str, str]

    def __init__(self, model: Model, labels: Sequence[str], decay: Sequence[sp.Expr],
                 coupling: Sequence[Sequence[sp.Expr]]):
        self.model = model
        self.labels = tuple(labels)
        self.decay = tuple(model.numeric(sp.sympify(d)) for d in decay)
        self.coupling = tuple(tuple(model.numeric(sp.sympify(g)) for g in row) for row in coupling)

    def _result(self, status, samples, worst, message, evidence=None) -> ConditionResult:
        return ConditionResult(self.id, self.kind, self.ref, "", status, samples, worst, message, None,
                               evidence or {}, "network")

    def check(self, settings: CheckSettings) -> ConditionResult:
        dn = self.names[0]
        for lab, d in zip(self.labels, self.decay):
            if sp.simplify(d) == 0:
                return self._result(
                    "falsified", 0, None,
                    f"falsified: {dn}_{lab}(s) ≡ 0 is not of class K, and ∫₀^∞ ζ({dn}_{lab}(s)) ds = 0 "
                    "for every positive definite ζ, so item (iii) fails exactly; give a positive "
                    f"decay gain (e.g. {dn} = r*s with r > 0)",
                    {"violation": f"{dn}_{lab} ≡ 0"})
        lin_d = [linear_coefficient(d) for d in self.decay]
        lin_g = [[linear_coefficient(g) for g in row] for row in self.coupling]
        if all(c is not None for c in lin_d) and all(c is not None for row in lin_g for c in row):
            return self._linear(lin_d, lin_g)
        return self._nonlinear(settings)

    def _linear(self, rho, gamma) -> ConditionResult:
        try:
            r = solve_small_gain(rho, gamma)
        except UsageError as exc:  # e.g. a negative gain: not of class K, so (iii) cannot be read
            return self._result("inconclusive", 0, None, f"inconclusive: {exc}",
                                {"gains": "linear", "order": list(self.labels)})
        ev = {"certificate": r.to_dict(), "spectral_radius": r.spectral_radius, "gains": "linear",
              "order": list(self.labels)}
        if r.status == "proved":
            z = ", ".join(f"{lab}:{v}" for lab, v in zip(self.labels, r.zeta or ()))
            return self._result("proved", 0, r.min_slack,
                                f"proved: exact rational ζ = ({z}) with ζᵀ(I − M) > 0; spectral radius "
                                f"ρ(M) ≈ {r.spectral_radius:.6g} < 1. {r.message}", ev)
        if r.status == "falsified":
            s = ", ".join(f"{lab}:{v}" for lab, v in zip(self.labels, r.violating_s or ()))
            ev["violation"] = {"s": list(r.violating_s or ())}
            return self._result("falsified", 0, None,
                                f"falsified: at s = ({s}) Γ(A⁻¹(s)) ≥ s holds exactly, so ζᵀΓ(A⁻¹(s)) ≥ ζᵀs "
                                f"for every ζ > 0; spectral radius ρ(M) ≈ {r.spectral_radius:.6g} ≥ 1. "
                                f"{r.message}", ev)
        return self._result("inconclusive", 0, None, f"inconclusive: {r.message}", ev)

    def _nonlinear(self, settings: CheckSettings) -> ConditionResult:
        try:
            r = search_small_gain(self.decay, self.coupling, s_range=S_RANGE, tol=1e-9)
        except (UsageError, ValueError, ArithmeticError, OverflowError) as exc:
            return self._result("inconclusive", 0, None, f"inconclusive: gain evaluation failed: {exc}")
        ev = {"gains": "nonlinear", "worst_ratio": r.worst_ratio, "worst_s": list(r.worst_s),
              "order": list(self.labels),
              "search": {"method": "branch and bound, arb intervals", "s_range": list(r.s_range),
                         "boxes": r.boxes, "covered": r.covered, "bound": r.bound}}
        if r.status == "passed" and r.bound is not None:
            worst = 1.0 - r.bound
        else:
            worst = 1.0 - r.worst_ratio if np.isfinite(r.worst_ratio) else None
        if r.status == "falsified":
            ev["violation"] = {"s": list(r.worst_s)}
        if r.status != "passed":
            return self._result(r.status, r.boxes, worst, f"{r.status}: {r.message}", ev)
        # the range is clean: item (iii) quantifies over every s ≠ 0, so the tails decide
        on_range = r.message
        tails = decide_tails(self.decay, self.coupling, S_RANGE)
        ev["tails"] = {which: {"status": t.status, "message": t.message, **t.evidence}
                       for which, t in zip(("lower", "upper"), tails)}
        text = "; ".join(f"{which} tail {t.status}: {t.message}"
                         for which, t in zip(("lower", "upper"), tails))
        bad = [t for t in tails if t.status == "falsified"]
        if bad:
            ev["violation"] = {"s": list(bad[0].worst_s)}
            ev["worst_s"], ev["worst_ratio"] = list(bad[0].worst_s), bad[0].worst_ratio
            return self._result("falsified", r.boxes, 1.0 - bad[0].worst_ratio,
                                f"falsified: {bad[0].message} (the range ‖s‖∞ ∈ [{S_RANGE[0]:g}, "
                                f"{S_RANGE[1]:g}] is clean: {on_range})", ev)
        if any(t.status != "passed" for t in tails):
            return self._result("inconclusive", r.boxes, worst,
                                f"inconclusive: on the range, {on_range}; but {text}", ev)
        return self._result("passed", r.boxes, worst,
                            f"passed: {on_range}; and beyond it, {text}",
                            ev)


class LyapunovSmallGain(_SmallGain):
    """Def. 4(iii) on ``ρ_i, γ_ij`` (DESIGN.md correction 2: ``γ_ii`` folded into ``ρ_i``)."""

    kind = "mclf.small_gain"
    ref = catalogue.ref(kind)
    names = ("ρ", "γ")

    def __init__(self, model: Model):
        subs = [ly.subsystem for ly in model.lyapunov]
        gamma = [[ly.gamma.get(j, sp.Integer(0)) for j in subs] for ly in model.lyapunov]
        super().__init__(model, subs, [ly.rho for ly in model.lyapunov], gamma)


class BarrierSmallGain(_SmallGain):
    """Def. 6(iii) on ``η_k, χ_kj`` (DESIGN.md correction 4: ``ω_i(η_i(s))``)."""

    kind = "mcbf.small_gain"
    ref = catalogue.ref(kind)
    names = ("η", "χ")

    def __init__(self, model: Model):
        names = [b.name for b in model.barriers]
        chi = [[b.chi.get(j, sp.Integer(0)) for j in names] for b in model.barriers]
        super().__init__(model, names, [b.eta for b in model.barriers], chi)
