"""Prove a model's conditions exactly: the ``certify-proof/1`` document (DESIGN.md §2).

:func:`prove` (``certify.prove(model)``, and ``certify prove MODEL``) tries every condition it
has a method for and returns one proof document (:mod:`certify.prove.certificate`).  Which
conditions are attempted, and how (DESIGN.md §1–§2):

* ``mclf.small_gain`` / ``mcbf.small_gain`` (Def. 4(iii), Def. 6(iii) with correction 4):
  when every gain is linear (detected symbolically, :func:`~certify.prove.lift.linear_coefficient`)
  — exact rational ``ζ`` (:func:`~certify.prove.small_gain.solve_small_gain`);
* ``mclf.decrease[i]`` (Def. 4(ii), eq. (5), non-strict reading of DESIGN §1 item 11) with
  unbounded inputs: SOS proof of ``−a_i ≥ ε‖z‖²`` (strict, ``ε > 0``) or else ``−a_i ≥ 0`` on
  ``{b_i = 0}`` (equality multipliers) over the lifted box (:mod:`certify.prove.lift`); when
  SOS does not apply (square roots, ``e^{−λτ}``) or finds nothing, the lifted bound on the
  branches of ``{b_i = 0}`` (:mod:`certify.prove.lifted`);
* ``dscp[i]`` (Def. 5): ``r_i ≤ C‖φ − x*‖^κ`` on a stated ball when ``a_i`` and ``b_i`` are
  homogeneous in the deviation from ``x*`` (:mod:`certify.prove.dscp`);
* ``mclf.bounds[i]`` (Def. 4(i)) without α's: global SOS of ``V_i1 − ε|y − y*|²``, exact
  ``V_i(x*) = 0`` and a cover of ``V_i2 ≥ 0`` (:mod:`certify.prove.bounds`);
* ``mcbf.bounds[k]`` (Def. 6(i)): on all of ``Int(S)`` when ``1/B = c·h`` exactly
  (:mod:`certify.prove.bounds`); else, for barriers ``B = B1(p)`` with a disc-shaped unsafe
  set, interval cover of ``B > 0`` and of the α-bounds (exact identities when they are) on
  the region minus a stated closed disc around the obstacle (a point where a part is
  certainly violated is kept as an ``interval_counterexample``);
* ``mcbf.decrease[k]`` (Def. 6(ii), eq. (8)) with unbounded inputs: interval cover showing
  ``{L_gB1 = 0} ∩ Int(S) ∩ region = ∅`` (:mod:`certify.prove.emptiness`), so (8) holds
  trivially there;
* Theorem 3 (:mod:`certify.prove.sliding`): regularity by a cover of ``G_i``'s numerators or a
  Krawczyk-certified zero (falsified), (17) termwise or by a cover, (16) by blow-up at ``∂S``.

Everything else is listed under ``not_attempted`` with the reason.  A prover that meets an
expression interval arithmetic cannot enclose (:class:`~certify.prove._arb_eval.EnclosureError`:
``Heaviside`` from differentiating ``Min``/``Max``, a constant arb cannot resolve at its
precision) gives that condition a ``not_proved`` claim with the reason — a limit of the prover,
not bad input, so ``certify check --prove`` keeps every verdict; bad input is refused when the
model is loaded.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from fractions import Fraction
from typing import Any

import sympy as sp

from certify import __version__
from certify._public import need_bool, need_instance, need_path
from certify.conditions import catalogue
from certify.errors import UsageError
from certify.model.system import Model
from certify.prove._arb_eval import EnclosureError
from certify.prove.bounds import prove_lyapunov_bounds, prove_reciprocal_bounds
from certify.prove.certificate import Claim, NotAttempted, ProofFile, _identity, write_proof
from certify.prove.classes import FamilyClass, class_json, class_model, family_classes, member_claim
from certify.prove.dscp import METHOD as DSCP
from certify.prove.dscp import prove_dscp
from certify.prove.emptiness import prove_barrier_decrease
from certify.prove.exact import format_fraction, poly_from_sympy
from certify.prove.interval import ExcludedBall, prove_positive
from certify.prove.lift import (
    barrier_bounds_target,
    decrease_target,
    lifted_counterexample,
    small_gain_gains,
)
from certify.prove.lifted import METHOD as LIFTED
from certify.prove.lifted import prove_lifted_decrease
from certify.prove.sliding import KINDS as SLIDING_KINDS
from certify.prove.sliding import prove_sliding
from certify.prove.small_gain import solve_small_gain
from certify.prove.sos import SOSCertificate, prove_nonnegative

__all__ = ["EPSILON", "MAX_BOXES", "prove", "prove_barrier_cover", "prove_condition", "prove_model"]

#: ε of the strict decrease certificate −a_i ≥ ε‖z‖² (exact)
EPSILON = Fraction(1, 1000)
#: barrier proofs: max boxes of one interval cover
MAX_BOXES = 200_000


def _claim(kind: str, subject: str, **kw: Any) -> Claim:
    return Claim(id=catalogue.condition_id(kind, subject), kind=kind, subject=subject,
                 ref=catalogue.ref(kind), **kw)


def _not_enclosable(cid: str, exc: EnclosureError, t0: float) -> Claim:
    """The ``not_proved`` claim of a condition whose prover met an expression it cannot enclose.

    Not bad input (the model loaded, and the checker samples it): interval arithmetic cannot
    enclose a head it does not support (``Heaviside`` from differentiating ``Min``/``Max``) or a
    value it cannot resolve, so the condition is simply not proved, with the reason; the check's
    verdicts stand.  No certificate, so it can never read as proved (verify skips it)."""
    kind, _, rest = cid.partition("[")
    subject = rest[:-1] if rest.endswith("]") else ""
    return _claim(kind, subject, method="none", verdict="not_proved", statement="", region={},
                  certificate=None, reason=f"not proved: {exc}", seconds=time.perf_counter() - t0)


def _attempt(cid: str, fn: Callable[..., Any], *args: Any, **kw: Any) -> Any:
    """``fn(*args, **kw)``, or the ``not_proved`` claim of ``cid`` if it meets an expression it
    cannot enclose (:func:`_not_enclosable`); every other error propagates."""
    t0 = time.perf_counter()
    try:
        return fn(*args, **kw)
    except EnclosureError as exc:
        return _not_enclosable(cid, exc, t0)


def _small_gain(model, kind: str) -> Claim | NotAttempted:
    t0 = time.perf_counter()
    gains = small_gain_gains(model, kind)
    if isinstance(gains, str):
        return NotAttempted(kind, gains)
    region = gains.region_json()
    rho = [format_fraction(r) for r in gains.rho]
    try:
        res = solve_small_gain(rho, gains.entries)
    except UsageError as exc:  # e.g. rho_i = 0: not of class K, Def. 4(iii) does not apply
        return _claim(kind, "", method="none", verdict="not_proved", statement="",
                      region=region, certificate=None,
                      reason=f"not provable as stated: {exc}", seconds=time.perf_counter() - t0)
    verdict = res.status if res.status != "inconclusive" else "not_proved"
    stmt = ("exists zeta > 0 with zeta^T (Gamma(A^-1(s)) - s) < 0 for all s >= 0, s != 0 "
            "(linear gains, gamma_ii folded into rho_i)")
    return _claim(kind, "", method="small_gain_linear" if verdict != "not_proved" else "none",
                  verdict=verdict, statement=stmt, region=region,
                  certificate=res.to_dict() if verdict != "not_proved" else None,
                  reason=res.message, seconds=time.perf_counter() - t0, notes=res.notes)


def _decrease(model, subsystem: str) -> Claim | NotAttempted:
    kind = "mclf.decrease"
    cid = f"{kind}[{subsystem}]"
    t0 = time.perf_counter()
    try:
        target = decrease_target(model, subsystem)
    except EnclosureError as exc:
        return _not_enclosable(cid, exc, t0)
    except UsageError as exc:
        return NotAttempted(cid, f"the margin cannot be lifted: {exc}")
    if isinstance(target, str):
        return NotAttempted(cid, target)
    try:
        for e in (target.margin, *target.equalities):
            poly_from_sympy(e, target.lifted.variables)
    except UsageError:
        lifted = _lifted(model, subsystem, t0)
        if isinstance(lifted, Claim):
            return lifted
        return _claim(kind, subsystem, method="none", verdict="not_proved",
                      statement=f"-a_{subsystem} >= 0 on the lifted set", region=target.region_json(),
                      certificate=None,
                      reason=("-a_i or b_i is not a polynomial with rational coefficients in the "
                              f"features, so SOS does not apply; the lifted bound: {lifted}"),
                      seconds=time.perf_counter() - t0, notes=target.lifted.notes)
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
    lifted = _lifted(model, subsystem, t0)
    if isinstance(lifted, Claim):
        return lifted
    attempts.append(f"lifted bound: {lifted}")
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


def _lifted(model, subsystem: str, t0: float) -> Claim | str:
    """``mclf.decrease[subsystem]`` by the lifted bound (:mod:`certify.prove.lifted`), or why not
    (an expression it cannot enclose is a reason, so the other attempts' reasons are kept)."""
    try:
        res = prove_lifted_decrease(model, subsystem)
    except EnclosureError as exc:
        return str(exc)
    if isinstance(res, str):
        return res
    region, cert, stmt = res
    n = sum(len(b.get("groups", ())) for b in cert["branches"])
    return _claim("mclf.decrease", subsystem, method=LIFTED, verdict="proved", statement=stmt,
                  region=region, certificate=cert,
                  reason=f"lifted bound: {len(cert['branches'])} branch(es), {n} group bounds",
                  seconds=time.perf_counter() - t0)


def _dscp(model, subsystem: str) -> Claim | NotAttempted:
    """Def. 5 by the scaling certificate (:mod:`certify.prove.dscp`), or why not."""
    t0 = time.perf_counter()
    res = prove_dscp(model, subsystem)
    if isinstance(res, str):
        return NotAttempted(f"dscp[{subsystem}]", f"a limit as ‖φ‖ → 0; the scaling certificate does not "
                            f"apply ({res}); the checker searches shrinking balls")
    region, cert, stmt = res
    return _claim("dscp", subsystem, method=DSCP, verdict="proved", statement=stmt, region=region,
                  certificate=cert, reason=f"scaling certificate: C = {cert['C']}, kappa = {cert['kappa']}",
                  seconds=time.perf_counter() - t0)


def _barrier_bounds(model, name: str) -> Claim | NotAttempted:
    """Def. 6(i) on all of Int(S) by the reciprocal identity when it holds
    (:mod:`certify.prove.bounds`), else the cover of the region minus a disc."""
    full = prove_reciprocal_bounds(model, name)
    if isinstance(full, Claim):
        return full
    res = prove_barrier_cover(model, name)
    if isinstance(res, NotAttempted):
        return NotAttempted(res.id, f"{res.reason}; the reciprocal identity does not apply: {full}")
    return res


def prove_barrier_cover(model, name: str) -> Claim | NotAttempted:
    """``mcbf.bounds[name]`` by an interval cover of the region minus a closed disc around
    the obstacle; a point the cover finds where a part is certainly violated is kept as an
    ``interval_counterexample`` claim (re-checked by verify, re-evaluated by the checker)."""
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
    for key, expr, nonneg in target.parts:
        if nonneg and _identity(expr):
            cert[key] = {"identity": True, "expr": sp.sstr(expr)}
            continue
        proof = prove_positive(expr, box, exclude_ball=ball, nonneg=nonneg, max_boxes=MAX_BOXES)
        stats[key] = {"verdict": proof.verdict, **proof.stats}
        if proof.verdict == "falsified":
            pt = (proof.counterexample or {}).get("point", {})
            at = ", ".join(f"{k} = {v}" for k, v in pt.items())
            return _claim(kind, name, method="interval_counterexample", verdict="falsified",
                          statement=f"{key} of Def. 6(i) for B_{name} is violated at ({at}), outside the "
                                    f"excluded disc (in Int(S))",
                          region=target.region_json(),
                          certificate={"part": key, "cover": {**proof.to_dict(), "tree": {}},
                                       "fill": _fill(model, target.variables)},
                          reason=f"{key}: interval search found a point where it is certainly negative "
                                 f"({proof.reason})",
                          seconds=time.perf_counter() - t0, notes=(f"stats: {stats}",))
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


def _fill(model, variables) -> dict[str, str]:
    """Values for the states a point counterexample does not fix: each state's equilibrium
    value (a guess the checker's re-evaluation tests: it must lie in Int(S))."""
    fixed = {str(v) for v in variables}
    out = {}
    for sub in model.subsystems:
        for n, e in zip(sub.states, sub.equilibrium):
            if n not in fixed:
                out[n] = sp.sstr(sp.nsimplify(model.numeric(e), rational=True))
    return out


def _barrier_decrease(model, name: str) -> Claim | NotAttempted:
    return prove_barrier_decrease(model, name)


def _sliding_one(model, subject: str, kind: str) -> Claim | NotAttempted:
    cid = catalogue.condition_id(kind, subject)
    return next(iter(prove_sliding(model, subject, kinds=(kind,))),
                NotAttempted(cid, "no sliding functional for this subsystem"))


def prove_condition(model, cid: str) -> Claim | NotAttempted:
    """Attempt one condition by id (``mclf.decrease[s1]``, ``mclf.small_gain``,
    ``mcbf.bounds[r1_o1]``, ``mcbf.decrease[r1_o1]``, ``mcbf.small_gain``); anything else
    is not attempted.  A prover that meets an expression it cannot enclose gives a
    ``not_proved`` claim with the reason (:func:`_not_enclosable`), not an error."""
    kind, _, rest = cid.partition("[")
    subject = rest[:-1] if rest.endswith("]") else ""
    if kind in ("mclf.small_gain", "mcbf.small_gain") and not rest:
        return _attempt(cid, _small_gain, model, kind)
    if kind == "mclf.decrease" and subject:
        return _attempt(cid, _decrease, model, subject)
    if kind == "mcbf.bounds" and subject:
        return _attempt(cid, _barrier_bounds, model, subject)
    if kind == "mclf.bounds" and subject:
        return _attempt(cid, prove_lyapunov_bounds, model, subject)
    if kind == "dscp" and subject:
        return _attempt(cid, _dscp, model, subject)
    if kind.startswith("sliding.") and subject:
        return _attempt(cid, _sliding_one, model, subject, kind)
    if kind == "mcbf.decrease" and subject:
        return _attempt(cid, _barrier_decrease, model, subject)
    return NotAttempted(cid, "no prover for this condition")


def prove_model(model, *, overrides: Mapping[str, int | float] | None = None,
                barriers: bool = True, progress=None, by_class: bool = False) -> ProofFile:
    """Attempt every condition of ``model``; return the proof document (not yet written).

    ``overrides`` must be the ``--set`` values the model was loaded with: they are stored
    so that ``certify verify`` rebuilds the same model from the stored text.  ``by_class``:
    a family's ``mclf.bounds``, ``mclf.decrease`` and ``dscp`` are proved once per class of
    identical conditions (:mod:`certify.prove.classes`), each member's claim naming its class;
    ``progress`` then sees each class certificate once, not the members.
    """
    claims: list[Claim] = []
    skipped: list[NotAttempted] = []

    def add(r: Claim | NotAttempted, show: bool = True) -> None:
        if isinstance(r, Claim):
            claims.append(r)
        else:
            skipped.append(r)
        if progress is not None and show:
            progress(r)

    fam = family_classes(model) if by_class else {}
    # class name -> (class, subject, certificate)
    done: dict[str, tuple[FamilyClass, str, Claim | NotAttempted]] = {}
    for ly in model.lyapunov:
        for kind, one in (("mclf.bounds", prove_lyapunov_bounds), ("mclf.decrease", _decrease),
                          ("dscp", _dscp)):
            cid = catalogue.condition_id(kind, ly.subsystem)
            fc, k = fam.get(cid, (None, 0))
            if fc is None:
                add(_attempt(cid, one, model, ly.subsystem))
                continue
            if fc.name not in done:
                cm, subject = class_model(model, fc)
                done[fc.name] = (fc, subject,
                                 _attempt(catalogue.condition_id(kind, subject), one, cm, subject))
                shown = done[fc.name][2]
                if progress is not None and isinstance(shown, Claim):  # the line names the class
                    progress(replace(shown, reason=f"[{fc.name}, {len(fc.members)} members] {shown.reason}"))
            _, subject, cert = done[fc.name]
            add(member_claim(fc, k, subject, cert), show=False)
    # every prover through _attempt: one that cannot enclose an expression loses its own claim only
    add(_attempt("mclf.small_gain", _small_gain, model, "mclf.small_gain"))
    for bar in model.barriers:
        if barriers:
            add(_attempt(f"mcbf.bounds[{bar.name}]", _barrier_bounds, model, bar.name))
        else:
            skipped.append(NotAttempted(f"mcbf.bounds[{bar.name}]", "skipped (--no-barriers)"))
        add(_attempt(f"mcbf.decrease[{bar.name}]", _barrier_decrease, model, bar.name))
    if model.barriers:
        add(_attempt("mcbf.small_gain", _small_gain, model, "mcbf.small_gain"))
    for sl in model.sliding:
        for kind in SLIDING_KINDS:
            add(_attempt(catalogue.condition_id(kind, sl.subsystem), _sliding_one, model, sl.subsystem,
                         kind))
    if model.text is None:
        raise UsageError("prove_model needs a model loaded from text (loads_model/load_model): "
                         "its text is stored in the proof")
    entries = tuple(class_json(*v) for v in done.values())
    return ProofFile(model.name, model.source, model.digest, model.text, dict(overrides or {}),
                     tuple(claims), tuple(skipped), __version__, complete=True, classes=entries)


def prove(
    model: Model,
    *,
    out: str | os.PathLike[str] | None = None,
    overrides: Mapping[str, float] | None = None,
    barriers: bool = True,
    progress: Callable[[Claim | NotAttempted], None] | None = None,
    by_class: bool = True,
) -> ProofFile:
    """Prove what can be proved exactly about ``model``: a ``certify-proof/1`` document.

    Small gain (Def. 4(iii), 6(iii)) by exact rational vectors, ``mclf.decrease`` (eq. (5))
    by SOS, ``mcbf.bounds`` (Def. 6(i)) by interval covers, ``mcbf.decrease`` (eq. (8)) by
    emptiness of ``{L_gB1 = 0}`` (module docstring); everything else is listed, with the
    reason, under ``not_attempted``.

    Parameters
    ----------
    model : Model
        Loaded from text (:func:`certify.load_model`, :func:`certify.loads_model`): the text
        is stored in the proof.
    out : path, optional
        Also write the document there (parent folders are created).
    overrides : mapping, optional
        The parameter values ``model`` was loaded with, stored so that :func:`certify.verify`
        rebuilds the same model.
    barriers : bool
        ``False`` skips the interval covers of ``mcbf.bounds`` (the slowest proofs).
    progress : callable, optional
        Called with each claim (or ``NotAttempted``) as it is decided (with ``by_class``: each
        class certificate once, not its members).
    by_class : bool
        A family's conditions are proved once per class of identical conditions, the
        certificate stored once and every member's claim naming its class
        (:mod:`certify.prove.classes`); ``False`` proves every instance on its own.

    Returns
    -------
    ProofFile
        ``.claims`` (``.id``, ``.verdict``, ``.method``, ``.reason``) and ``.not_attempted``;
        :func:`certify.verify` re-checks it.

    Examples
    --------
    >>> import certify
    >>> proof = certify.prove(certify.load_model("models/scalar_delay.toml"))
    >>> [c.id for c in proof.claims if c.verdict == "proved"]
    ['mclf.decrease[s1]']
    """
    need_instance("model", model, Model, "a Model (certify.load_model or certify.loads_model)")
    need_bool("barriers", barriers)
    if model.text is None:
        raise UsageError(f"model={model.name!r} must be loaded from text (certify.load_model or "
                         "certify.loads_model): its text is stored in the proof")
    path = None if out is None else need_path("out", out)
    need_bool("by_class", by_class)
    proof = prove_model(model, overrides=overrides, barriers=barriers, progress=progress,
                        by_class=by_class)
    if path is not None:
        write_proof(proof, path)
    return proof
