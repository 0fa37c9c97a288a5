"""What one verdict implies for another: Def. 5 from a falsified eq. (5) on ``{b_i = 0}``.

With unbounded inputs (or none) a confirmed counterexample ``ψ`` of eq. (5) lies on
``{b_i = 0}`` with ``a_i(ψ) > 0``, where the min-norm effort ``r_i = max(a_i, 0)/|b_i|`` of
Def. 5 is ``+∞``.  If the ray ``φ_λ = x* + λ(ψ − x*)`` stays on ``{b_i = 0}`` with ``a_i > 0``
as ``λ → 0`` — it does whenever ``a_i`` and ``b_i`` are forms in the deviation, the common
case — then ``r_i(φ_λ)`` stays above every ``ε`` on histories as close to ``x*`` as one
likes, and Def. 5 fails: no ``δ`` works.  The shell sampling of Def. 5 rarely lands on that
thin set, so without this step the two verdicts can contradict each other (eq. (5)
falsified, Def. 5 passed on samples).

The limit of ``r_i`` along the ray is read off the leading orders of ``a_i`` and ``|b_i|``
(:func:`certify.conditions.asymptotics.ray_limit`) and must be ``+∞`` or positive — a finite
effort that merely stays positive on a few members proves nothing, it may still tend to 0, and
a float ``b_i = 0`` at ``λ = 10⁻⁸`` may be an underflow.  The family at ``λ = 10⁰ … 10⁻⁸`` is shown
in the message, and its smallest member is re-evaluated independently (finer quadrature, 40
digits), the evidence standard of Def. 5's own falsification; both checkers (full and local)
apply it to their results (:func:`dscp_from_decrease`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

from certify.conditions.base import (
    CheckSettings,
    ConditionResult,
    counterexample_history,
    history_counterexample,
)
from certify.conditions.lyapunov import DSCPCondition
from certify.conditions.reeval import reevaluate
from certify.conditions.rules import dscp_epsilon_margin, fmt
from certify.model.system import Model
from certify.numeric.history import scaled_about

__all__ = ["FAMILY", "MAX_IMPLIED", "dscp_from_decrease"]

#: the family's scales λ (the shells of Def. 5's own check reach 10⁻⁸ too)
FAMILY = tuple(10.0 ** -k for k in range(9))
#: Def. 5 conditions re-examined per check (each costs a few evaluations and one re-evaluation)
MAX_IMPLIED = 20


def _on_set(decrease: ConditionResult) -> bool:
    dom = str(decrease.evidence.get("domain", ""))
    return dom.startswith("{b_i = 0}") or "b_i ≡ 0" in dom


def _family(model: Model, dscp: ConditionResult, decrease: ConditionResult,
            settings: CheckSettings) -> ConditionResult | None:
    """Def. 5 falsified along the ray of the decrease counterexample, or ``None``."""
    cond = DSCPCondition(model, dscp.subject)
    c = cond.x_star
    psi = counterexample_history(model, decrease.counterexample, c)  # type: ignore[arg-type]
    family = [scaled_about(psi, c, lam) for lam in FAMILY]
    r = [float(cond.effort(h, settings)[0]) for h in family]
    # only r = +∞ (b_i = 0 < a_i) all along the family decides: a finite r that merely stays
    # positive may still tend to 0 (r ∝ λ for a form a of degree 2 over a b of degree 1)
    if not all(math.isinf(v) and v > 0 for v in r):
        return None
    eps = 1.0
    margin, scale = dscp_epsilon_margin(eps, cond.a, cond.bnorm, cond.terms.scale)
    # relative tolerance only, as Def. 5's own check: the terms are ~λ² ≪ abs_tol at λ = 1e-8
    re = reevaluate(model, margin, scale, family[-1], replace(settings, abs_tol=0.0))
    if not re.violated:
        return None
    txt = ", ".join(f"{lam:.0e}:{fmt(v)}" for lam, v in zip(FAMILY, r))
    extra = {"reevaluation": re.detail, "epsilon": eps, "family_r": txt, "from": decrease.id}
    if "neighbourhood" in decrease.counterexample.extra:  # type: ignore[union-attr]
        extra["neighbourhood"] = decrease.counterexample.extra["neighbourhood"]  # type: ignore[union-attr]
    cex = history_counterexample(model, re.history, -eps, re.hp_margin, re.features, extra)
    ev = {**dscp.evidence, "family": {"from": decrease.id, "lambda": list(FAMILY), "r": r, "epsilon": eps}}
    return replace(dscp, status="falsified", counterexample=cex, evidence=ev, worst_margin=re.hp_margin,
                   message=(f"falsified: along φ_λ = x* + λ(ψ − x*), ψ the re-evaluated counterexample of "
                            f"{decrease.id} (on {{b_i = 0}}, a_i > 0), the min-norm effort stays above "
                            f"ε = {eps:.3g} as λ → 0 (λ:r_i = {txt}; inf: b_i = 0 < a_i), so no δ works "
                            f"({re.detail}); the shells' samples said: {dscp.message}"))


def dscp_from_decrease(model: Model, results: Sequence[ConditionResult],
                       settings: CheckSettings) -> list[ConditionResult]:
    """``results`` with each Def. 5 verdict re-examined where eq. (5) of the same subsystem
    is falsified on ``{b_i = 0}`` (module docstring).  Where the family does not confirm (or
    past :data:`MAX_IMPLIED`) the verdict stays and the evidence says why: (5) is global and
    Def. 5 local, so a violation of (5) away from ``x*`` implies nothing about Def. 5."""
    by_id = {r.id: r for r in results}
    out: list[ConditionResult] = []
    done = 0
    for r in results:
        dec = by_id.get(f"mclf.decrease[{r.subject}]") if r.kind == "dscp" else None
        if (dec is None or r.status == "falsified" or dec.status != "falsified"
                or dec.counterexample is None or not _on_set(dec)):
            out.append(r)
            continue
        hit = None
        if done < MAX_IMPLIED:
            done += 1
            try:
                hit = _family(model, r, dec, settings)
            except (ValueError, KeyError, ArithmeticError) as exc:
                hit = None
                why = f"the family of {dec.id}'s counterexample could not be evaluated ({exc})"
            else:
                why = f"along the family of {dec.id}'s counterexample r_i was not confirmed above an ε"
        else:
            why = f"not re-examined (more than {MAX_IMPLIED} in one check)"
        if hit is not None:
            out.append(hit)
        else:
            # (5) is global and Def. 5 local: a violation of (5) far from x* says nothing here
            out.append(replace(r, evidence={**r.evidence, "implied_from": f"{dec.id}: {why}"}))
    return out
