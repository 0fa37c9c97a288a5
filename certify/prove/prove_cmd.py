"""``certify prove MODEL [--out proofs/NAME.json] [--set NAME=VALUE]`` (issue 8).

Tries every condition it has a method for, writes one ``certify-proof/1`` file
(:mod:`certify.prove.certificate`) and prints one line per condition.  Which conditions
are attempted, and how (DESIGN.md §1–§2):

* ``mclf.small_gain`` / ``mcbf.small_gain`` (Def. 4(iii), Def. 6(iii) with correction 4):
  when every gain is linear (detected symbolically, :func:`~certify.prove.lift.linear_coefficient`)
  — exact rational ``ζ`` (:func:`~certify.prove.small_gain.solve_small_gain`);
* ``mclf.decrease[i]`` (Def. 4(ii), eq. (5), non-strict reading of DESIGN §1 item 11) with
  unbounded inputs: SOS proof of ``−a_i ≥ ε‖z‖²`` (strict, ``ε > 0``) or else ``−a_i ≥ 0`` on
  ``{b_i = 0}`` (equality multipliers) over the lifted box (:mod:`certify.prove.lift`);
* ``mcbf.bounds[k]`` (Def. 6(i)) for barriers ``B = B1(p)`` with a disc-shaped unsafe set:
  interval cover of ``B > 0`` and of the α-bounds (exact identities when they are) on the
  region minus a stated closed disc around the obstacle;
* ``mcbf.decrease[k]`` (Def. 6(ii), eq. (8)) with unbounded inputs: interval cover showing
  ``{L_gB1 = 0} ∩ Int(S) ∩ region = ∅`` (:mod:`certify.prove.emptiness`), so (8) holds
  trivially there.

Everything else is listed under ``not_attempted`` with the reason.  Exit code 0 when the
file was written (whatever was proved), 2 on bad input.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Mapping
from fractions import Fraction
from pathlib import Path
from typing import Any

import sympy as sp

from certify.conditions import catalogue
from certify.errors import UsageError
from certify.prove.certificate import Claim, NotAttempted, ProofFile, write_proof
from certify.prove.exact import format_fraction

__all__ = ["add_arguments", "prove_condition", "prove_model", "run"]

#: ε of the strict decrease certificate −a_i ≥ ε‖z‖² (exact)
EPSILON = Fraction(1, 1000)
#: barrier proofs: max boxes of one interval cover
MAX_BOXES = 200_000

def _claim(kind: str, subject: str, **kw: Any) -> Claim:
    return Claim(id=catalogue.condition_id(kind, subject), kind=kind, subject=subject,
                 ref=catalogue.ref(kind), **kw)


def _small_gain(model, kind: str) -> Claim | NotAttempted:
    from certify.prove.lift import mcbf_small_gain_gains, mclf_small_gain_gains
    from certify.prove.small_gain import solve_small_gain

    t0 = time.perf_counter()
    gains = (mclf_small_gain_gains if kind == "mclf.small_gain" else mcbf_small_gain_gains)(model)
    if isinstance(gains, str):
        return NotAttempted(kind, gains)
    rho = [format_fraction(r) for r in gains[0]]
    gam = [[format_fraction(g) for g in row] for row in gains[1]]
    region = {"set": "s >= 0, s != 0", "rho": rho, "gamma": gam}
    try:
        res = solve_small_gain(rho, gam)
    except UsageError as exc:  # e.g. rho_i = 0: not of class K, Def. 4(iii) does not apply
        return _claim(kind, "", method="none", verdict="not_proved", statement="",
                      region=region, certificate=None,
                      reason=f"not provable as stated: {exc}", seconds=time.perf_counter() - t0)
    region = {"set": "s >= 0, s != 0", "rho": rho, "gamma": gam}
    verdict = res.status if res.status != "inconclusive" else "not_proved"
    stmt = ("exists zeta > 0 with zeta^T (Gamma(A^-1(s)) - s) < 0 for all s >= 0, s != 0 "
            "(linear gains, gamma_ii folded into rho_i)")
    return _claim(kind, "", method="small_gain_linear" if verdict != "not_proved" else "none",
                  verdict=verdict, statement=stmt, region=region,
                  certificate=res.to_dict() if verdict != "not_proved" else None,
                  reason=res.message, seconds=time.perf_counter() - t0, notes=res.notes)


def _decrease(model, subsystem: str) -> Claim | NotAttempted:
    from certify.prove.lift import decrease_target
    from certify.prove.sos import SOSCertificate, prove_nonnegative

    kind = "mclf.decrease"
    cid = f"{kind}[{subsystem}]"
    t0 = time.perf_counter()
    try:
        target = decrease_target(model, subsystem)
    except UsageError as exc:
        return NotAttempted(cid, f"the margin cannot be lifted: {exc}")
    if isinstance(target, str):
        return NotAttempted(cid, target)
    from certify.prove.exact import poly_from_sympy

    try:
        for e in (target.margin, *target.equalities):
            poly_from_sympy(e, target.lifted.variables)
    except UsageError:
        return NotAttempted(cid, "-a_i or b_i is not a polynomial with rational coefficients "
                            "in the features; SOS does not apply (the checker samples it)")
    region = target.region_json()
    attempts = []
    for strict, use_box in ((True, False), (True, True), (False, False), (False, True)):
        res = prove_nonnegative(target.margin, target.lifted.variables,
                                box=target.lifted.box if use_box else None,
                                equalities=target.equalities,
                                strict_ball=EPSILON if strict else None)
        label = f"{'strict' if strict else 'non-strict'}, {'box' if use_box else 'global'}"
        if isinstance(res, SOSCertificate):
            rel = (f">= {format_fraction(EPSILON)}*|z|^2 (strict: positive away from 0)"
                   if strict else ">= 0 (non-strict reading, DESIGN §1 item 11)")
            where = "on the lifted box" if use_box else "on all of feature space (hence on the lifted box)"
            eqs = f" where b_{subsystem} = 0" if target.equalities else ""
            zs = ", ".join(map(str, target.lifted.variables))
            stmt = (f"-a_{subsystem} {rel} {where}{eqs}, z = ({zs}); "
                    "so inf_u (a_i + b_i u) <= 0 for every history in the region")
            return _claim(kind, subsystem, method="sos_putinar_v1", verdict="proved",
                          statement=stmt, region=region,
                          certificate={"strict": strict,
                                       "epsilon": format_fraction(EPSILON) if strict else "0",
                                       "sos": res.to_json()},
                          reason=f"SOS certificate found ({label})",
                          seconds=time.perf_counter() - t0,
                          notes=(*target.lifted.notes, *res.notes))
        attempts.append(f"{label}: {res.reason}")
    from certify.prove.lift import lifted_counterexample

    cex = lifted_counterexample(model, target.margin, target.equalities)
    if cex is not None:
        return _claim(kind, subsystem, method="lifted_counterexample", verdict="falsified",
                      statement=(f"-a_{subsystem} = {cex['margin']} < 0 at a PC history in the region"
                                 + (f" with b_{subsystem} = 0" if target.equalities else "")),
                      region=region, certificate=cex,
                      reason="no SOS certificate, and a lifted counterexample is realised by a "
                             "piecewise-constant history (exact): " + " | ".join(attempts),
                      seconds=time.perf_counter() - t0, notes=target.lifted.notes)
    return _claim(kind, subsystem, method="none", verdict="not_proved",
                  statement=f"-a_{subsystem} >= 0 on the lifted box", region=region,
                  certificate=None, reason="no SOS certificate: " + " | ".join(attempts),
                  seconds=time.perf_counter() - t0, notes=target.lifted.notes)


def _barrier_bounds(model, name: str) -> Claim | NotAttempted:
    from certify.prove.certificate import _identity
    from certify.prove.interval import ExcludedBall, prove_positive
    from certify.prove.lift import barrier_bounds_target

    kind = "mcbf.bounds"
    cid = f"{kind}[{name}]"
    t0 = time.perf_counter()
    target = barrier_bounds_target(model, name)
    if isinstance(target, str):
        return NotAttempted(cid, target)
    ex = target.excluded
    assert ex is not None
    ball = ExcludedBall(ex["center"], ex["radius"], "2")
    box = {v: (lo, hi) for v, (lo, hi) in zip(target.variables, target.box)}
    cert: dict[str, Any] = {}
    stats: dict[str, Any] = {}
    parts = [("B", target.B, False)] + [(s, e, True) for s, e in target.sides]
    for key, expr, nonneg in parts:
        if nonneg and _identity(expr):
            cert[key] = {"identity": True, "expr": sp.sstr(expr)}
            continue
        proof = prove_positive(expr, box, exclude_ball=ball, nonneg=nonneg, max_boxes=MAX_BOXES)
        stats[key] = {"verdict": proof.verdict, **proof.stats}
        if not proof.proved:
            return _claim(kind, name, method="none", verdict="not_proved",
                          statement=f"B_{name} > 0 and alpha-bounds on the stated region",
                          region=target.region_json(), certificate=None,
                          reason=f"{key}: interval cover {proof.verdict}: {proof.reason}",
                          seconds=time.perf_counter() - t0, notes=(f"stats: {stats}",))
        cert[key] = {"cover": proof.to_dict()}
    sides = " and ".join(f"{s} bound ({'identity' if cert[s].get('identity') else 'cover'})"
                         for s, _ in target.sides)
    stmt = (f"B_{name} > 0" + (f", {sides}" if sides else "") +
            f" for ({', '.join(map(str, target.variables))}) in the region box minus the closed "
            f"disc |p - c|_2 <= {ex['radius']} around c = {ex['center']} ({ex['contains']})")
    leaves = {k: v.get("leaves_certified", 0) + v.get("leaves_excluded", 0) for k, v in stats.items()}
    return _claim(kind, name, method="interval_cover", verdict="proved", statement=stmt,
                  region=target.region_json(), certificate=cert,
                  reason=f"interval cover: {leaves} leaves", seconds=time.perf_counter() - t0,
                  notes=(f"cover stats: {stats}",))


def _barrier_decrease(model, name: str) -> Claim | NotAttempted:
    from certify.prove.emptiness import prove_barrier_decrease

    return prove_barrier_decrease(model, name)


def prove_condition(model, cid: str) -> Claim | NotAttempted:
    """Attempt one condition by id (``mclf.decrease[s1]``, ``mclf.small_gain``,
    ``mcbf.bounds[r1_o1]``, ``mcbf.decrease[r1_o1]``, ``mcbf.small_gain``); anything else
    is not attempted."""
    kind, _, rest = cid.partition("[")
    subject = rest[:-1] if rest.endswith("]") else ""
    if kind in ("mclf.small_gain", "mcbf.small_gain") and not rest:
        return _small_gain(model, kind)
    if kind == "mclf.decrease" and subject:
        return _decrease(model, subject)
    if kind == "mcbf.bounds" and subject:
        return _barrier_bounds(model, subject)
    if kind == "mcbf.decrease" and subject:
        return _barrier_decrease(model, subject)
    return NotAttempted(cid, "no prover for this condition")


def prove_model(model, *, overrides: Mapping[str, int | float] | None = None,
                barriers: bool = True, progress=None) -> ProofFile:
    """Attempt every condition of ``model``; return the proof document (not yet written).

    ``overrides`` must be the ``--set`` values the model was loaded with: they are stored
    so that ``certify verify`` rebuilds the same model from the stored text.
    """
    from certify import __version__

    claims: list[Claim] = []
    skipped: list[NotAttempted] = []

    def add(r: Claim | NotAttempted) -> None:
        (claims if isinstance(r, Claim) else skipped).append(r)
        if progress is not None:
            progress(r)

    for ly in model.lyapunov:
        skipped.append(NotAttempted(f"mclf.bounds[{ly.subsystem}]",
                                    "functional bounds in ‖φ‖ are not lifted; the checker samples them"))
        add(_decrease(model, ly.subsystem))
        skipped.append(NotAttempted(f"dscp[{ly.subsystem}]",
                                    "a limit as ‖φ‖ → 0; no prover (the checker searches shrinking balls)"))
    add(_small_gain(model, "mclf.small_gain"))
    for bar in model.barriers:
        if barriers:
            add(_barrier_bounds(model, bar.name))
        else:
            skipped.append(NotAttempted(f"mcbf.bounds[{bar.name}]", "skipped (--no-barriers)"))
        add(_barrier_decrease(model, bar.name))
    if model.barriers:
        add(_small_gain(model, "mcbf.small_gain"))
    for sl in model.sliding:
        for k in ("boundary", "manifold", "regularity"):
            skipped.append(NotAttempted(f"sliding.{k}[{sl.subsystem}]",
                                        "no prover for Theorem 3's conditions"))
    if model.text is None:
        raise UsageError("prove_model needs a model loaded from text (loads_model/load_model): "
                         "its text is stored in the proof")
    return ProofFile(model.name, model.source, model.digest, model.text, dict(overrides or {}),
                     tuple(claims), tuple(skipped), __version__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from certify.cli import add_model_arguments

    add_model_arguments(p)
    p.add_argument("--out", metavar="FILE", help="proof file to write (default proofs/NAME.json)")
    p.add_argument("--no-barriers", action="store_true", help="skip the interval covers of mcbf.bounds")


def run(args: argparse.Namespace) -> int:
    from certify.cli import load_from_args
    from certify.model.loader import parse_overrides

    model = load_from_args(args)
    if model.text is None:
        raise UsageError("certify prove needs a model file (its text is stored in the proof)")
    overrides = parse_overrides(args.overrides)

    def show(r: Claim | NotAttempted) -> None:
        if isinstance(r, Claim):
            print(f"{r.id:32s} {r.verdict:11s} {r.method:18s} {r.seconds:7.2f}s  {r.reason[:120]}")
            sys.stdout.flush()

    proof = prove_model(model, overrides=overrides, barriers=not args.no_barriers, progress=show)
    out = Path(args.out) if args.out else Path("proofs") / f"{model.name}.json"
    write_proof(proof, out)
    n = sum(c.verdict == "proved" for c in proof.claims)
    print(f"wrote {out}: {n} proved, {len(proof.claims) - n} attempted but not proved, "
          f"{len(proof.not_attempted)} not attempted (see the file)")
    return 0

