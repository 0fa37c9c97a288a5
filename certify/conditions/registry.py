"""The registry: every condition a model gives the ingredients for, and checking them all.

The conditions come from the group modules (:mod:`certify.conditions.groups`).

``check_model(..., prove=True)`` (``certify check --prove``) also runs the
provers (:func:`certify.prove.prove_model`), re-verifies the resulting proof document
exactly in the same run (:func:`certify.prove.verify_proof`, on the document as it would
be read back from disk) and merges the claims into the results, DESIGN.md §2:

* a ``proved`` claim counts only if it re-verifies.  It makes the condition **proved**
  only when the region it covers contains the condition's whole domain *as the checker
  reads it* — histories with values in the model's region (what sampling draws), on the
  condition's constraint set.  That holds for exact small gain (``s ≥ 0, s ≠ 0`` is the
  whole domain) and for SOS decrease certificates (the lifted box contains every
  feature vector of a history in the region; a global certificate covers more).  An
  interval cover of ``mcbf.bounds[k]`` excludes a closed disc strictly larger than the
  unsafe set ``h_k ≤ 0`` (``B → ∞`` at ``∂S``), so the annulus between them — part of
  ``Int(S)`` — is not covered, and neither is the limit ``1/B → 0`` at ``∂S``: the status
  stays what sampling says and the proof is reported as partial evidence ("proved on …");
  an ``interval_emptiness`` cover of ``mcbf.decrease[k]`` (unbounded inputs) shows that
  ``{L_gB1 = 0} ∩ Int(S) ∩ region`` is empty — the only set on which (8) bites — so it
  covers the whole domain: (8) holds trivially there, and the condition is **proved**; so do
  ``reciprocal_identity`` (``mcbf.bounds``: ``1/B = c·h`` on all of ``Int(S)``),
  ``lyapunov_definite`` (``mclf.bounds``), ``interval_nonvanishing`` and ``termwise_positive``
  (Theorem 3's conditions on ``S`` or ``∂S``; :mod:`certify.prove.sliding`);
* a ``falsified`` claim that re-verifies is still not a falsification by itself: a
  lifted counterexample is realised as a PC history
  (:func:`certify.prove.lift.counterexample_history`) and handed to the checker's own
  independent re-evaluation (:func:`certify.conditions.reeval.reevaluate`, with the
  condition's margin, tolerance and constraint set, and its domain ``φ ≠ x*``); only if
  that confirms it does the condition become **falsified**, with that counterexample; likewise
  a point where an interval cover found Def. 6(i) certainly violated (``interval_counterexample``,
  the other states at their equilibria) and a Krawczyk-certified zero of ``G_i``
  (``certified_zero``, refined by the checker's 40-digit Newton on ``G_i = 0``).  The evidence
  names the prover; an unconfirmed one leaves the sampling verdict and the message says so;
* a full proof contradicting a re-evaluated sampled counterexample is a bug somewhere:
  the condition becomes **inconclusive** with both pieces of evidence, never a silent pick.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

from certify.conditions import parallel
from certify.conditions.base import (
    CheckReport,
    CheckSettings,
    Condition,
    ConditionResult,
    MarginCondition,
    check_guarded,
    histogram_margins,
    history_counterexample,
)
from certify.conditions.groups import GROUPS, condition_factories, conditions_for
from certify.conditions.implied import dscp_from_decrease
from certify.conditions.reeval import reevaluate
from certify.model.system import Model

if TYPE_CHECKING:
    from certify.prove.certificate import Claim, ClaimCheck, ProofFile

__all__ = ["GROUPS", "check_model", "check_with_histograms", "conditions_for", "merge_proof",
           "prove_and_verify"]

#: ``progress(condition_id, index, total)`` before each condition; ``index == total`` at the end
ProgressFn = Callable[[str, int, int], None]


def check_model(
    model: Model,
    settings: CheckSettings,
    progress: ProgressFn | None = None,
    *,
    prove: bool = False,
    proof_out: str | Path | None = None,
    overrides: Mapping[str, int | float] | None = None,
    jobs: int = 1,
) -> CheckReport:
    """Check every condition; same ``settings.seed`` ⇒ identical report.

    ``jobs ≥ 2`` checks the conditions in that many spawned worker processes
    (:mod:`certify.conditions.parallel`); the report is the same for every ``jobs``.

    Each condition draws from its own stream ``settings.rng(condition.id)``, so results
    do not depend on which other conditions run or in which order.  ``prove=True`` also
    runs the provers and merges re-verified claims (module docstring); ``proof_out``
    writes the proof file there (default: not written); ``overrides`` are the ``--set``
    values the model was loaded with (stored in the proof so it can be re-verified).
    Conditions are built one at a time as they are checked (a condition's compiled
    evaluators can be freed once it is decided).
    """
    if proof_out is not None and not prove:
        raise ValueError("proof_out needs prove=True")
    if jobs < 1:
        raise ValueError(f"jobs={jobs!r} must be a positive integer")
    results, _, conds, _ = _check_all(model, settings, progress, jobs, None, keep=prove)
    if prove and not conds:
        conds = conditions_for(model)
    return _report(model, settings, progress, results, conds, prove, proof_out, overrides)


def check_with_histograms(
    model: Model, settings: CheckSettings, n: int, *, jobs: int = 1, progress: ProgressFn | None = None,
    tasks: Sequence[parallel.Task] = (),
) -> tuple[CheckReport, dict[str, np.ndarray], dict[str, str], list[tuple[Any, float]]]:
    """:func:`check_model` (without proofs) and the report's margin histograms in one pass.

    Each condition's ``n`` histogram margins (:func:`~certify.conditions.base.histogram_margins`)
    are drawn right after its check, in the process that checked it and with the condition it
    built — not by building every condition a second time.  The report is the same as
    :func:`check_model`'s.  ``tasks``, ``fn(model, *args)`` each (the report's simulations), run
    beside the conditions (:func:`~certify.conditions.parallel.check_in_workers`; after them
    with ``jobs = 1``).  Returns ``(report, margins per id, notes per id, [(task result, wall
    seconds)])``."""
    if jobs < 1:
        raise ValueError(f"jobs={jobs!r} must be a positive integer")
    results, hists, _, extra = _check_all(model, settings, progress, jobs, n, tasks=tasks)
    margins: dict[str, np.ndarray] = {}
    notes: dict[str, str] = {}
    for res, (m, why) in zip(results, hists):
        if m is not None:
            margins[res.id] = m
        else:
            notes[res.id] = why
    return _report(model, settings, progress, results, [], False, None, None), margins, notes, extra


def _check_all(model: Model, settings: CheckSettings, progress: ProgressFn | None, jobs: int,
               histogram: int | None, keep: bool = False, tasks: Sequence[parallel.Task] = ()
               ) -> tuple[list[ConditionResult], list, list[Condition], list[tuple[Any, float]]]:
    """Every condition's result, histogram margins when ``histogram`` is a count, (``keep``,
    in-process only) the conditions built, and the ``tasks``' results with their wall seconds."""
    if jobs >= 2:
        results, hists, extra = parallel.check_in_workers(model, settings, jobs, progress,
                                                          histogram=histogram, tasks=tasks)
        return results, hists, [], extra
    results: list[ConditionResult] = []
    hists: list = []
    kept: list[Condition] = []
    facts = condition_factories(model)
    for k, (cid, build) in enumerate(facts):
        if progress is not None:
            progress(cid, k, len(facts))
        cond = build()
        results.append(check_guarded(cond, settings))
        hists.append(None if histogram is None else histogram_margins(cond, settings, histogram, results[-1]))
        if keep:
            kept.append(cond)
    return results, hists, kept, [parallel.run_task(model, task) for task in tasks]


def _report(model: Model, settings: CheckSettings, progress: ProgressFn | None,
            results: list[ConditionResult], conds: Sequence[Condition], prove: bool,
            proof_out: str | Path | None, overrides: Mapping[str, int | float] | None) -> CheckReport:
    """The document of ``results``: proofs merged (``prove``), DSCP implied by decrease, settings."""
    from certify import __version__

    extra: dict[str, Any] = {"settings": {"samples": settings.samples, "rel_tol": settings.rel_tol,
                                          "abs_tol": settings.abs_tol, "search": settings.search}}
    if prove:
        if progress is not None:
            progress("proving (certify prove + verify)", len(results), len(results) + 1)
        proof, checks, path = prove_and_verify(model, overrides=overrides, out=proof_out)
        results = merge_proof(model, conds, results, proof, checks, settings, path)
        extra["proof"] = {"file": None if path is None else str(path),
                          "claims": {c.id: {"verdict": c.verdict, "reverified": c.ok,
                                            "reason": c.reason} for c in checks.values()}}
    if progress is not None:
        progress("", len(results), len(results))
    results = dscp_from_decrease(model, results, settings)
    return CheckReport(model=model.name, seed=settings.seed, conditions=tuple(results),
                       certify_version=__version__, extra=extra)


# --------------------------------------------------------------------------- --prove
def prove_and_verify(
    model: Model, *, overrides: Mapping[str, int | float] | None = None, out: str | Path | None = None
) -> tuple[ProofFile, dict[str, ClaimCheck], Path | None]:
    """Run the provers, write the file if ``out`` is given, and re-verify exactly.

    What is verified is the document as read back — from ``out`` when it is written,
    else from its JSON serialisation — so a claim counts only if the *file* re-checks.
    Returns ``(proof, {claim id: check}, path or None)``.
    """
    # the provers load flint: only when proving
    from certify.prove import parse_proof, prove_model, read_proof, verify_proof, write_proof

    proof = prove_model(model, overrides=dict(overrides or {}))
    path = None
    if out is not None:
        path = write_proof(proof, out)
        proof = read_proof(path)
    else:
        proof = parse_proof(json.loads(json.dumps(proof.to_json(), ensure_ascii=False)))
    rep = verify_proof(proof)
    return proof, {c.id: c for c in rep.checks}, path


def _region_text(claim: Claim) -> str:
    """A short statement of the region a claim covers (for messages)."""
    reg = dict(claim.region)
    if claim.method == "interval_cover":
        ex = reg.get("excluded") or {}
        box = " × ".join(f"[{lo}, {hi}]" for lo, hi in reg.get("box", []))
        vs = ", ".join(reg.get("variables", []))
        centre = ", ".join(f"{k}={v}" for k, v in (ex.get("center") or {}).items())
        return (f"the region box ({vs}) ∈ {box} minus the closed disc |p − c| ≤ {ex.get('radius')} "
                f"around c = ({centre})")
    if claim.method == "interval_emptiness":
        box = " × ".join(f"[{lo}, {hi}]" for lo, hi in reg.get("box", []))
        vs = ", ".join(reg.get("variables", []))
        return (f"the region box ({vs}) ∈ {box} where {reg.get('constraint')} (contains Int(S) ∩ "
                "region), on which {L_gB1 = 0} is shown empty")
    if claim.method == "sos_putinar_v1":
        glob = "on all of feature space" in claim.statement
        if glob:
            return "all histories (global SOS certificate in feature space)"
        return f"histories with values in the model's region ({reg.get('set', 'lifted box')})"
    return str(reg.get("set", reg))


def _coverage(claim: Claim) -> tuple[bool, str]:
    """Does the claim's region contain the condition's whole domain (module docstring)?"""
    if claim.method in ("small_gain_linear", "sos_putinar_v1", "reciprocal_identity", "lyapunov_definite",
                        "interval_nonvanishing", "termwise_positive", "lifted_bound", "dscp_scaling"):
        return True, "the proved region contains the condition's whole domain"
    if claim.method == "interval_emptiness":
        return True, ("the set on which (8) bites with U_i = R^m, {L_gB1 = 0} ∩ Int(S) ∩ region, is "
                      "empty, so (8) holds trivially on the condition's whole domain")
    if claim.method == "interval_cover":
        ex = dict(claim.region).get("excluded") or {}
        return False, (f"partial: the excluded closed disc (radius {ex.get('radius')}) strictly contains "
                       f"{ex.get('contains', 'the unsafe set')}, so histories of Int(S) between the two "
                       "(and the limit 1/B → 0 at ∂S) are not covered; the status is the sampling one")
    return False, f"method {claim.method!r}: coverage unknown, so not counted as a proof of the condition"


def _proof_evidence(claim: Claim, check: ClaimCheck, path: Path | None, full: bool, why: str
                    ) -> dict[str, Any]:
    return {"method": claim.method, "verdict": claim.verdict, "statement": claim.statement,
            "region": _region_text(claim), "covers_domain": full, "coverage": why,
            "reverified": check.ok, "verify": check.reason,
            "file": None if path is None else str(path),
            **({} if path is not None else {"file_note": "re-verified in this run; not written "
                                                         "(pass --proof-out PATH)"})}


def merge_proof(
    model: Model,
    conds: Sequence[Condition],
    results: Sequence[ConditionResult],
    proof: ProofFile,
    checks: Mapping[str, ClaimCheck],
    settings: CheckSettings,
    path: Path | None = None,
) -> list[ConditionResult]:
    """Merge re-verified claims into check results (the rules of the module docstring)."""
    out: list[ConditionResult] = []
    where = f"proof file {path}" if path is not None else "proof re-verified in this run (not written)"
    for cond, res in zip(conds, results):
        try:
            claim = proof.claim(res.id)
        except KeyError:
            out.append(res)
            continue
        check = checks.get(res.id)
        if check is None or claim.verdict == "not_proved":
            ev = {**res.evidence, "proof": {"method": claim.method, "verdict": claim.verdict,
                                            "reason": claim.reason}}
            out.append(replace(res, evidence=ev))
            continue
        if not check.ok:
            ev = {**res.evidence, "proof": {"method": claim.method, "verdict": claim.verdict,
                                            "reverified": False, "verify": check.reason}}
            out.append(replace(res, evidence=ev, message=res.message + f"; the prover's {claim.verdict} "
                               f"claim did NOT re-verify ({check.reason}) and is ignored"))
            continue
        if claim.verdict == "proved":
            full, why = _coverage(claim)
            pev = _proof_evidence(claim, check, path, full, why)
            ev = {**res.evidence, "proof": pev}
            region = pev["region"]
            if not full:
                out.append(replace(res, evidence=ev, message=res.message
                                   + f"; proved on {region} by {claim.method} ({why}); {where}"))
            elif res.status == "falsified":
                out.append(replace(res, status="inconclusive", evidence=ev, message=(
                    f"inconclusive: CONFLICT — {claim.method} proves it on {region} ({where}), but "
                    f"sampling found a re-evaluated counterexample: {res.message}")))
            elif res.status == "proved" and (res.evidence.get("proof") or {}).get("in_process"):
                # the plain check built and re-verified the same claim: say so, not all of it twice
                out.append(replace(res, evidence=ev, message=(
                    f"proved by {claim.method} on {region}: {claim.statement} ({where}; {check.reason})"
                    "; the plain check proved it in-process too")))
            else:
                out.append(replace(res, status="proved", evidence=ev, message=(
                    f"proved by {claim.method} on {region}: {claim.statement} ({where}; {check.reason})"
                    f"; sampling: {res.message}")))
            continue
        out.append(_merge_falsified(model, cond, res, claim, check, settings, path))
    return out


def _merge_falsified(model: Model, cond: Condition, res: ConditionResult, claim: Claim,
                     check: ClaimCheck, settings: CheckSettings, path: Path | None) -> ConditionResult:
    """A re-verified prover falsification, confirmed by the checker's re-evaluation or not."""
    pev = {"method": claim.method, "verdict": "falsified", "statement": claim.statement,
           "reverified": True, "verify": check.reason, "file": None if path is None else str(path)}
    if res.status == "falsified":
        return replace(res, evidence={**res.evidence, "proof": pev})
    if claim.method == "small_gain_linear":
        # an exact violating s (no history involved): the same exact check the condition runs
        s = (claim.certificate or {}).get("violating_s")
        ev = {**res.evidence, "proof": pev, "violation": {"s": s}}
        return replace(res, status="falsified", evidence=ev,
                       message=f"falsified by the prover: {claim.statement or claim.reason} at s = {s} "
                               f"(exact; {check.reason}); sampling said: {res.message}")
    hist = _claim_history(model, claim)
    if hist is None:
        return replace(res, evidence={**res.evidence, "proof": {**pev, "note": "not re-evaluable here"}})
    if claim.method == "certified_zero":
        return _merge_zero(model, cond, res, claim, pev, hist, settings, check)
    try:
        mexpr, sexpr = _exprs(cond)
    except NotImplementedError:
        return replace(res, evidence={**res.evidence, "proof": {**pev, "note": "not re-evaluable here"}})
    cons = tuple(getattr(cond, "constraint_exprs", ()))
    variables = _constraint_variables(model, cond, cons)
    re = reevaluate(model, mexpr, sexpr, hist, settings, constraint=cons, variables=variables)
    in_domain = _in_domain(cond, re.history)
    pev["reevaluation"] = re.detail
    if re.violated and in_domain:
        cex = history_counterexample(model, re.history, float(re.fine_margin), re.hp_margin, re.features,
                                     {"reevaluation": re.detail, "prover": claim.method,
                                      "source": f"certify prove ({claim.method}, exact/arb), re-evaluated "
                                                "by the checker"})
        return replace(res, status="falsified", counterexample=cex, evidence={**res.evidence, "proof": pev},
                       worst_margin=min(re.hp_margin, res.worst_margin if res.worst_margin is not None
                                        else re.hp_margin),
                       message=(f"falsified: the prover's ({claim.method}) counterexample "
                                f"({claim.statement}), "
                                f"re-evaluated by the checker: margin {re.hp_margin:.6g} < "
                                f"−{re.tolerance:.3g}; {re.detail}; sampling said: {res.message}"))
    why = "outside the condition's domain" if not in_domain else \
        f"not violated beyond the tolerance on re-evaluation ({re.detail})"
    pev["confirmed"] = False
    return replace(res, evidence={**res.evidence, "proof": pev}, message=res.message
                   + f"; the prover's ({claim.method}) counterexample was {why}, so it does not falsify the "
                     "condition and the sampling verdict stands")


def _claim_history(model: Model, claim: Claim):
    """The history a prover's falsified claim stands for, or None if it has none."""
    from certify.prove.lift import counterexample_history, point_history  # flint: only when proving

    cert = dict(claim.certificate or {})
    if claim.method == "lifted_counterexample":
        return counterexample_history(model, cert)
    if claim.method == "interval_counterexample":
        point = ((cert.get("cover") or {}).get("counterexample") or {}).get("point") or {}
        return point_history(model, {**dict(cert.get("fill") or {}), **point})
    if claim.method == "certified_zero":
        centre = dict(zip(cert.get("unknowns", []), cert.get("center", [])))
        return point_history(model, {**dict(cert.get("fill") or {}), **centre})
    return None


def _in_domain(cond: Condition, hist) -> bool:
    """The history is in the condition's domain: its own test, and a margin that is not
    +inf (the margin protocol's "holds by an argument", e.g. outside Int(S))."""
    if not isinstance(cond, MarginCondition):
        return True
    if not bool(cond.in_domain(hist)[0]):
        return False
    try:
        m, _ = cond.margin(hist)
    except NotImplementedError:
        return True
    return not (float(m[0]) == float("inf"))


def _merge_zero(model: Model, cond: Condition, res: ConditionResult, claim: Claim, pev: dict,
                hist, settings: CheckSettings, check: ClaimCheck) -> ConditionResult:
    """A Krawczyk-certified zero of ``G_i``: refined at 40 digits by the checker's own
    re-evaluation (Newton on ``G_i = 0``) before it falsifies regularity."""
    t = model.derived.sliding[cond.subject]
    cons = list(t.G)
    gn = sp.sqrt(sum((e**2 for e in t.G), sp.Integer(0)))
    hg = sp.sqrt(sum((e**2 for e in t.H), sp.Integer(0))) * sp.sqrt(sum((e**2 for e in t.g), sp.Integer(0)))
    used = set().union(*(model.numeric(c).free_symbols for c in cons))
    variables = tuple(v for v in model.state_symbols if v in used)
    re = reevaluate(model, gn, hg, hist, settings, constraint=cons, variables=variables)
    pev["reevaluation"] = re.detail
    ok = re.constraint_residual is not None and abs(re.hp_margin) <= 1e-25 * (1 + abs(re.scale))
    if ok:
        cex = history_counterexample(model, re.history, 0.0, -abs(re.hp_margin), re.features,
                                     {"G_norm": re.hp_margin, "prover": claim.method,
                                      "detail": re.detail})
        return replace(res, status="falsified", counterexample=cex, worst_margin=0.0,
                       evidence={**res.evidence, "proof": pev},
                       message=(f"falsified: the prover's certified zero of G_i ({claim.statement}; "
                                f"{check.reason}), refined by the checker: ‖G‖ = {re.hp_margin:.1e} "
                                f"at 40 digits; sampling said: {res.message}"))
    pev["confirmed"] = False
    return replace(res, evidence={**res.evidence, "proof": pev}, message=res.message
                   + f"; the prover's certified zero did not re-evaluate to ‖G‖ ≈ 0 ({re.detail}), so "
                     "the sampling verdict stands")


def _exprs(cond: Condition) -> tuple[Any, Any]:
    me = cond.margin_expr  # type: ignore[attr-defined]
    if callable(me):
        return me()
    return me, cond.scale_expr  # type: ignore[attr-defined]


def _constraint_variables(model: Model, cond: Condition, cons: tuple) -> tuple:
    c = getattr(cond, "constraint", None)
    if c is not None and hasattr(c, "variables"):
        return tuple(c.variables)
    if not cons:
        return ()
    used = set().union(*(model.numeric(e).free_symbols for e in cons))
    return tuple(v for v in model.state_symbols if v in used)
