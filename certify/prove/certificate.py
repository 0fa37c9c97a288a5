"""Re-checking a ``certify-proof/1`` file (:mod:`certify.prove.proof_file`; DESIGN.md §2).

**What verify trusts.**  Nothing but the model *text*: its sha256 must match the stored
hash; it is re-parsed with :func:`certify.model.loader.loads_model` and the stored
``--set`` overrides, the margins are re-derived by the functional calculus (sympy, exact)
with exact parameter values, the lifted region is recomputed (arb, rounded outward), and
the certificate is checked against *those* with the exact re-checkers
(:func:`~certify.prove.small_gain.verify_small_gain`, :func:`~certify.prove.sos.verify_sos`,
:func:`~certify.prove.interval.verify_interval`, and for ``interval_emptiness``
:func:`~certify.prove.emptiness.check_claim`, which re-derives the numerators of ``L_gB1``).
The stored ``statement``/``region`` are compared with the recomputed ones, so a file cannot
state a larger region than it proves, and every condition id the model implies must be
listed (claimed or not attempted): ``VerifyReport.missing`` names the others, and in a file that
states it is complete (``certify prove`` writes ``"complete": true``) each is a failed check.
No solver runs and no float enters a decision.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import sympy as sp

from certify._json import canonical
from certify.conditions import catalogue
from certify.errors import CertifyError, ProofFileError, UsageError
from certify.model.loader import loads_model
from certify.prove._arb_eval import EnclosureError
from certify.prove.bounds import check_lyapunov_bounds, check_reciprocal
from certify.prove.classes import METHOD as CLASS_METHOD
from certify.prove.classes import check_classes
from certify.prove.dscp import check_dscp
from certify.prove.emptiness import check_claim
from certify.prove.enclosure import parse_q
from certify.prove.exact import format_fraction, parse_fraction
from certify.prove.interval import verify_interval
from certify.prove.lift import (
    barrier_bounds_target,
    constant_history_features,
    constant_sign,
    decrease_target,
    small_gain_gains,
    state_box,
)
from certify.prove.lifted import check_lifted
from certify.prove.proof_file import (
    FORMAT,
    METHODS,
    VERDICTS,
    Claim,
    NotAttempted,
    ProofFile,
    dumps_proof,
    parse_claim,
    parse_proof,
    read_proof,
    write_proof,
)
from certify.prove.sliding import box_in_int_s, check_certified_zero, check_nonvanishing, check_termwise
from certify.prove.small_gain import verify_small_gain, verify_small_gain_counterexample
from certify.prove.sos import verify_sos

# the file format is re-exported: reading, writing and re-checking a proof from one place
__all__ = [
    "FORMAT",
    "METHODS",
    "VERDICTS",
    "Claim",
    "ClaimCheck",
    "NotAttempted",
    "ProofFile",
    "VerifyReport",
    "dumps_proof",
    "load_model_of",
    "parse_claim",
    "parse_proof",
    "read_proof",
    "verify_claim",
    "verify_proof",
    "write_proof",
]


#: the verdict of a :class:`ClaimCheck` for a condition the file does not list at all
MISSING = "missing"


@dataclass(frozen=True)
class ClaimCheck:
    id: str
    verdict: str
    ok: bool | None  # None: not a proved claim, nothing to check
    reason: str


@dataclass(frozen=True)
class VerifyReport:
    checks: tuple[ClaimCheck, ...]
    model_ok: bool
    model_reason: str
    #: conditions the model implies that the file neither claims nor lists as not attempted
    missing: tuple[str, ...] = ()
    #: the ``--set`` values the model text was re-parsed with (the proof's): its claims are
    #: about the model with these, not about the text as written
    overrides: Mapping[str, int | float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True iff every ``proved`` claim re-checks (vacuously true with none); stored
        falsifications (exact counterexamples) are re-checked as well and count too; in a
        file that states it is complete, an omitted condition is a failed (``missing``) check."""
        return self.model_ok and all(c.ok for c in self.checks if c.ok is not None)

    @property
    def complete(self) -> bool:
        """True iff the file lists every condition the model implies."""
        return not self.missing

    @property
    def exit_code(self) -> int:
        return 0 if self.ok else 1


def load_model_of(proof: ProofFile):
    """Re-parse the stored model text (after checking its hash) with the stored overrides."""
    digest = hashlib.sha256(proof.model_text.encode()).hexdigest()
    if digest != proof.model_sha256:
        raise ProofFileError(f"the stored model text has sha256 {digest}, not the stored "
                             f"{proof.model_sha256}: the file was edited; regenerate it")
    return loads_model(proof.model_text, source=f"{proof.model_source} (stored in the proof)",
                       overrides=dict(proof.overrides))


def _check_small_gain(model, claim: Claim) -> tuple[bool, str]:
    gains = small_gain_gains(model, claim.kind)
    if isinstance(gains, str):
        return False, f"the model's gains are not linear any more: {gains}"
    if dict(claim.region) != gains.region_json():
        return False, "the stated gains/region differ from the model's (re-derived) gains"
    assert claim.certificate is not None
    return verify_small_gain(dict(claim.certificate), [format_fraction(r) for r in gains.rho],
                             gains.entries)


def _check_sos(model, claim: Claim) -> tuple[bool, str]:
    if claim.kind != "mclf.decrease":
        return False, f"method sos_putinar_v1 is not defined for {claim.kind}"
    target = decrease_target(model, claim.subject)
    if isinstance(target, str):
        return False, f"the condition cannot be re-derived as an SOS target: {target}"
    region = target.region_json()
    if canonical(claim.region) != canonical(region):
        return False, "the stated region differs from the re-derived lifted region"
    assert claim.certificate is not None
    strict = bool(claim.certificate.get("strict", False))
    if strict != ("(strict:" in claim.statement):
        return False, "the statement's strictness differs from the certificate's 'strict' flag"
    cert = claim.certificate.get("sos")
    if not isinstance(cert, dict):
        raise ProofFileError(f"claim {claim.id}: certificate.sos must be an object")
    ok, why = verify_sos(cert, target.margin, target.lifted.variables, box=target.lifted.box,
                         equalities=target.equalities, require_strict=strict)
    return ok, why


def _identity(expr: sp.Expr) -> bool:
    """Exact symbolic identity ``expr ≡ 0`` (rational function arithmetic, no floats)."""
    return sp.cancel(sp.together(expr)) == 0


def _cover_region(key: str, proof: Any, target, nonneg: bool) -> str | None:
    """Why the cover ``proof`` of part ``key`` is not over the target's region (root box
    containing the region, the same excluded disc, the right inequality), or None."""
    box = proof.get("box")
    if not isinstance(box, list) or len(box) != len(target.box):
        return f"{key}: cover box has the wrong dimension"
    for (lo, hi), (tlo, thi) in zip(box, target.box):
        if not (parse_fraction(lo, "box") <= tlo and thi <= parse_fraction(hi, "box")):
            return f"{key}: cover box {box} does not contain the region"
    ex = proof.get("exclude")
    want = {k: v for k, v in (target.excluded or {}).items() if k != "contains"}
    if ex is None or {k: ex.get(k) for k in ("center", "radius", "norm")} != want:
        return f"{key}: excluded set {ex} is not the stated {want}"
    if (proof.get("parameters") or {}).get("nonneg") is not nonneg:
        return f"{key}: the cover proves the wrong inequality (want nonneg={nonneg})"
    return None


def _bounds_target(model, claim: Claim):
    """The re-derived cover target of ``mcbf.bounds``, or why the claim does not match it."""
    target = barrier_bounds_target(model, claim.subject)
    if isinstance(target, str):
        return f"the condition cannot be re-derived: {target}"
    if canonical(claim.region) != canonical(target.region_json()):
        return "the stated region differs from the re-derived one"
    return target


def _check_interval_cex(model, claim: Claim) -> tuple[bool, str]:
    """A point of the region box, outside the excluded disc and inside every barrier set
    ``h_j > 0`` that reads only the same states (so in Int(S) for any values of the other
    states there), where a part of Def. 6(i) is certainly violated (arb)."""
    target = _bounds_target(model, claim)
    if isinstance(target, str):
        return False, target
    cert = claim.certificate or {}
    key, proof = cert.get("part"), cert.get("cover")
    parts = {k: (e, nonneg) for k, e, nonneg in target.parts}
    if key not in parts or not isinstance(proof, dict):
        raise ProofFileError(f"claim {claim.id}: certificate needs a part in {sorted(parts)} and a cover")
    expr, nonneg = parts[key]
    bad = _cover_region(key, proof, target, nonneg)
    if bad is not None:
        return False, bad
    root = [(parse_fraction(lo, "box"), parse_fraction(hi, "box")) for lo, hi in proof["box"]]
    if root != list(target.box):
        return False, f"{key}: the counterexample's box is not the region box"
    if proof.get("verdict") != "falsified":
        return False, f"{key}: the cover is not a falsification"
    ok, why = verify_interval(proof, expr, target.variables)
    if not ok:
        return False, f"{key}: {why}"
    pt = proof["counterexample"]["point"]
    q = [parse_q(pt[str(v)], "point") for v in target.variables]
    fill = cert.get("fill")
    if not isinstance(fill, dict) or set(fill) != set(model.states) - {str(v) for v in target.variables}:
        return False, "the fill must give exactly the states the point does not fix"
    subs = {model.features.states[n]: sp.Rational(str(parse_fraction(v, "fill"))) for n, v in fill.items()}
    ok, where = box_in_int_s(model, target.variables, [(x, x) for x in q], subs)
    if not ok:
        return False, f"the counterexample is not in Int(S) ∩ region: {where}"
    return True, f"{key} violated: {why}; the point with the fill is {where}"


def _check_interval(model, claim: Claim) -> tuple[bool, str]:
    if claim.kind != "mcbf.bounds":
        return False, f"method interval_cover is not defined for {claim.kind}"
    target = _bounds_target(model, claim)
    if isinstance(target, str):
        return False, target
    cert = claim.certificate or {}
    parts = target.parts
    if set(cert) != {p[0] for p in parts}:
        return False, f"certificate parts {sorted(cert)} are not {[p[0] for p in parts]}"
    reasons = []
    for key, expr, nonneg in parts:
        part = cert[key]
        if not isinstance(part, dict):
            raise ProofFileError(f"claim {claim.id}: certificate.{key} must be an object")
        if part.get("identity") is True:
            if not _identity(expr):
                return False, f"{key}: the stored identity {expr} = 0 does not hold"
            reasons.append(f"{key}: exact identity")
            continue
        proof = part.get("cover")
        if not isinstance(proof, dict):
            raise ProofFileError(f"claim {claim.id}: certificate.{key}.cover must be an object")
        bad = _cover_region(key, proof, target, nonneg)
        if bad is not None:
            return False, bad
        ok, why = verify_interval(proof, expr, target.variables)
        if not ok:
            return False, f"{key}: {why}"
        reasons.append(f"{key}: {why}")
    return True, "; ".join(reasons)


def _check_lifted_cex(model, claim: Claim) -> tuple[bool, str]:
    """Re-evaluate a falsifying history exactly: its features are recomputed from the
    stored pieces and point values (not read from the file)."""
    target = decrease_target(model, claim.subject)
    if isinstance(target, str):
        return False, f"the condition cannot be re-derived: {target}"
    cert = claim.certificate or {}
    hist = cert.get("history")
    if not isinstance(hist, dict):
        raise ProofFileError("certificate.history must be an object")
    pieces = {n: sp.Rational(str(Fraction(v))) for n, v in hist["pieces"].items()}
    points = {str(Fraction(k)): v for k, v in hist["points"].items()}

    box = state_box(model)
    pts = {inst: {n: sp.Rational(str(v)) for n, v in d.items()} for inst, d in points.items()}
    vals = constant_history_features(model, model.features.of(sp.Add(target.margin, *target.equalities)),
                                     pieces, pts)
    for n, v in pieces.items():
        lo, hi = box[n]
        if not lo <= Fraction(int(v.p), int(v.q)) <= hi:
            return False, f"the history leaves the region: {n} = {v}"
    for inst, d in points.items():
        for n, v in d.items():
            q = Fraction(str(sp.Rational(str(v))))
            if not box[n][0] <= q <= box[n][1]:
                return False, f"the history leaves the region: {n}({inst}) = {v}"
    if any(sp.expand(e.xreplace(vals)) != 0 for e in target.equalities):
        return False, "the history is not on {b_i = 0}"
    m = target.margin.xreplace(vals)
    if constant_sign(m) != -1:
        return False, f"the margin there is {m}, not certainly negative"
    return True, f"exact: -a_i = {m} < 0 at the stored PC history"


def _check_sg_cex(model, claim: Claim) -> tuple[bool, str]:
    gains = small_gain_gains(model, claim.kind)
    if isinstance(gains, str):
        return False, gains
    s = (claim.certificate or {}).get("violating_s")
    if not isinstance(s, list):
        raise ProofFileError("certificate.violating_s must be a list")
    return verify_small_gain_counterexample(s, [format_fraction(r) for r in gains.rho], gains.entries)


def _check_emptiness(model, claim: Claim) -> tuple[bool, str]:
    return check_claim(model, claim)


_CEX_DISPATCH = {
    "lifted_counterexample": _check_lifted_cex,
    "interval_counterexample": _check_interval_cex,
    "certified_zero": check_certified_zero,
}

_DISPATCH = {
    "reciprocal_identity": check_reciprocal,
    "lyapunov_definite": check_lyapunov_bounds,
    "interval_nonvanishing": check_nonvanishing,
    "termwise_positive": check_termwise,
    "small_gain_linear": _check_small_gain,
    "sos_putinar_v1": _check_sos,
    "lifted_bound": check_lifted,
    "dscp_scaling": check_dscp,
    "interval_cover": _check_interval,
    "interval_emptiness": _check_emptiness,
}


def verify_proof(proof: ProofFile) -> VerifyReport:
    """Re-check every ``proved`` claim of ``proof`` (see the module docstring)."""
    try:
        model = load_model_of(proof)
    except CertifyError as exc:
        checks = tuple(ClaimCheck(c.id, c.verdict, False if c.verdict == "proved" else None,
                                  "model could not be rebuilt") for c in proof.claims)
        return VerifyReport(checks, False, str(exc))
    ids = catalogue.model_condition_ids(model)
    known = set(ids)
    # the verdict printed and the exit code go by the id (unique: the parser refuses repeats),
    # so an id must be a condition of this model (and name its claim's kind: verify_claim)
    members, class_checks = ({}, []) if not proof.classes and not any(
        c.method == CLASS_METHOD for c in proof.claims) else check_classes(
        model, proof.classes, proof.claims, verify_claim)
    given_up = {n.id for n in proof.not_attempted}

    def check(c: Claim) -> ClaimCheck:
        if c.id not in known:
            return ClaimCheck(c.id, c.verdict, False, "not a condition of the model")
        if c.id in given_up:
            return ClaimCheck(c.id, c.verdict, False, "the file also lists this condition as not attempted "
                              "(a condition is claimed or not attempted, not both)")
        if c.id in members:  # a class member: its id must still name its kind and subject
            return _misnamed(c) or ClaimCheck(c.id, c.verdict, *members[c.id])
        return verify_claim(model, c)

    out = [check(c) for c in proof.claims]
    # each class certificate once (its members' checks above name it)
    out += [ClaimCheck(f"class {name}", verdict or "none", ok, why)
            for name, ok, why, verdict in class_checks]
    # a file that silently omits a condition would read as "everything checks"
    listed = {c.id for c in proof.claims} | {n.id for n in proof.not_attempted}
    missing = tuple(cid for cid in ids if cid not in listed)
    if proof.complete:
        out += [ClaimCheck(cid, MISSING, False, "incomplete: the file states it lists every condition of "
                           "the model, but neither claims this one nor lists it as not attempted")
                for cid in missing]
    reason = "model text matches its sha256 and re-parses" + (
        f" with the proof's overrides {format_overrides(proof.overrides)}" if proof.overrides else "") + (
        f"; a partial file: {len(missing)} condition(s) of the model not listed" if missing else "")
    return VerifyReport(tuple(out), True, reason, missing, dict(proof.overrides))


def format_overrides(overrides: Mapping[str, int | float]) -> str:
    """``--set NAME=VALUE …`` as the command line would give them."""
    return " ".join(f"--set {k}={v!r}" for k, v in overrides.items())


def _misnamed(c: Claim) -> ClaimCheck | None:
    """A failed check if the claim's id does not name its kind and subject (``None`` if it does):
    the id is what is printed and counted, the kind and subject what is checked."""
    want = catalogue.condition_id(c.kind, c.subject)
    if c.id == want:
        return None
    return ClaimCheck(c.id, c.verdict, False, f"the id does not name the claim's kind and subject ({want})")


def verify_claim(model, c: Claim) -> ClaimCheck:
    """Re-check one claim against ``model`` (the per-claim step of :func:`verify_proof`;
    ``certify check`` uses it for the proofs it builds in-process).  Raises
    :class:`ProofFileError` for a malformed certificate."""
    bad = _misnamed(c)
    if bad is not None:
        return bad
    if c.method == CLASS_METHOD:
        members, _ = check_classes(model, (), (c,), verify_claim)
        return ClaimCheck(c.id, c.verdict, False, members[c.id][1] + " (a member is re-checked with "
                          "its proof file's classes: verify_proof)")
    if c.verdict == "falsified" and c.certificate is not None:
        check = _CEX_DISPATCH.get(c.method, _check_sg_cex)
        try:
            ok, why = check(model, c)
        except EnclosureError as exc:  # well-formed, but the re-check cannot enclose it: not shown
            return ClaimCheck(c.id, c.verdict, False, f"does not re-check: {exc}")
        except (ProofFileError, UsageError, KeyError, TypeError, ValueError) as exc:
            raise ProofFileError(f"claim {c.id}: malformed counterexample: {exc!r}") from None
        return ClaimCheck(c.id, c.verdict, bool(ok), why)
    if c.verdict != "proved":
        return ClaimCheck(c.id, c.verdict, None, c.reason or "not claimed")
    try:
        ok, why = _DISPATCH[c.method](model, c)
    except ProofFileError as exc:  # malformed, not merely wrong: exit code 2
        raise ProofFileError(f"claim {c.id}: {exc}") from None
    except EnclosureError as exc:  # the re-check meets an expression it cannot enclose: not proved
        return ClaimCheck(c.id, c.verdict, False, f"does not re-check: {exc}")
    except (UsageError, KeyError, TypeError, ValueError) as exc:
        raise ProofFileError(f"claim {c.id}: malformed certificate: {exc!r}") from None
    return ClaimCheck(c.id, c.verdict, bool(ok), why)

