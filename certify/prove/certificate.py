"""The ``certify-proof/1`` file: write, read, validate, and re-check (issue 8; DESIGN.md §2).

A proof file is one JSON document::

    {"format": "certify-proof/1", "certify_version": "...",
     "model": {"name", "source", "sha256", "text", "overrides"},
     "claims": [{"id", "kind", "subject", "ref", "method", "verdict", "statement",
                 "region", "certificate", "reason", "seconds", "notes"}, ...],
     "not_attempted": [{"id", "reason"}, ...]}

``verdict`` is ``proved`` (a certificate is stored and :func:`verify_proof` re-checks it),
``not_proved`` (attempted; the reason says why it failed — *not* a falsification) or
``falsified`` (only for an exact small-gain counterexample vector ``s``).

**What verify trusts.**  Nothing but the model *text*: its sha256 must match the stored
hash; it is re-parsed with :func:`certify.model.loader.loads_model` and the stored
``--set`` overrides, the margins are re-derived by the functional calculus (sympy, exact)
with exact parameter values, the lifted region is recomputed (arb, rounded outward), and
the certificate is checked against *those* with the exact re-checkers
(:func:`~certify.prove.small_gain.verify_small_gain`, :func:`~certify.prove.sos.verify_sos`,
:func:`~certify.prove.interval.verify_interval`, and for ``interval_emptiness``
:func:`~certify.prove.emptiness.check_claim`, which re-derives the numerators of ``L_gB1``).
The stored ``statement``/``region`` are compared with the recomputed ones, so a file cannot
state a larger region than it proves.  No solver runs and no float enters a decision.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import sympy as sp

from certify.errors import CertifyError, ProofFileError, UsageError
from certify.prove.exact import format_fraction

__all__ = [
    "FORMAT",
    "METHODS",
    "Claim",
    "ClaimCheck",
    "NotAttempted",
    "ProofFile",
    "VerifyReport",
    "load_model_of",
    "parse_claim",
    "read_proof",
    "verify_claim",
    "verify_proof",
    "write_proof",
]

FORMAT = "certify-proof/1"
Verdict = Literal["proved", "not_proved", "falsified"]
VERDICTS = ("proved", "not_proved", "falsified")
#: method -> what it is (the verify dispatch below has one branch per method)
METHODS = {
    "small_gain_linear": "rational small-gain vector ζ, exact (Def. 4(iii)/6(iii))",
    "sos_putinar_v1": "rational Gram matrices and monomial bases, exact identity + LDLᵀ",
    "interval_cover": "bisection cover of a box with arb enclosures (+ exact identities)",
    "interval_emptiness": ("bisection cover of a box ∩ {h_k >= 0} showing Σ N_j² > 0 for the "
                           "numerators of L_gB1 (arb), so {L_gB1 = 0} ∩ Int(S) = ∅"),
    "lifted_counterexample": "a piecewise-constant history whose exact margin is negative",
    "none": "not proved",
}


@dataclass(frozen=True)
class Claim:
    """One condition's entry in a proof file."""

    id: str
    kind: str
    subject: str
    ref: str
    method: str
    verdict: Verdict
    statement: str
    region: Mapping[str, Any]
    certificate: Mapping[str, Any] | None
    reason: str = ""
    seconds: float = 0.0
    notes: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if self.verdict not in VERDICTS:
            raise ProofFileError(f"claim {self.id!r}: verdict={self.verdict!r} must be one of {VERDICTS}")
        if self.method not in METHODS:
            raise ProofFileError(f"claim {self.id!r}: method={self.method!r} must be one of "
                                 f"{sorted(METHODS)}")
        if self.verdict == "proved" and (self.certificate is None or self.method == "none"):
            raise ProofFileError(f"claim {self.id!r} says proved but has no certificate/method")

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "subject": self.subject, "ref": self.ref,
                "method": self.method, "verdict": self.verdict, "statement": self.statement,
                "region": dict(self.region), "certificate": self.certificate,
                "reason": self.reason, "seconds": round(self.seconds, 4),
                "notes": list(self.notes)}


@dataclass(frozen=True)
class NotAttempted:
    id: str
    reason: str

    def to_json(self) -> dict[str, str]:
        return {"id": self.id, "reason": self.reason}


@dataclass(frozen=True)
class ProofFile:
    """A ``certify-proof/1`` document (see the module docstring)."""

    model_name: str
    model_source: str
    model_sha256: str
    model_text: str
    overrides: Mapping[str, int | float]
    claims: tuple[Claim, ...]
    not_attempted: tuple[NotAttempted, ...] = ()
    certify_version: str = ""

    def __post_init__(self) -> None:
        ids = [c.id for c in self.claims]
        if len(set(ids)) != len(ids):
            raise ProofFileError(f"duplicate claim ids in {ids}")

    def claim(self, cid: str) -> Claim:
        for c in self.claims:
            if c.id == cid:
                return c
        raise KeyError(cid)

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "certify_version": self.certify_version,
            "model": {"name": self.model_name, "source": self.model_source,
                      "sha256": self.model_sha256, "overrides": dict(self.overrides),
                      "text": self.model_text},
            "summary": {v: sum(c.verdict == v for c in self.claims) for v in VERDICTS}
            | {"not_attempted": len(self.not_attempted)},
            "claims": [c.to_json() for c in self.claims],
            "not_attempted": [n.to_json() for n in self.not_attempted],
        }


def dumps_proof(proof: ProofFile) -> str:
    """The file's text: indented JSON, except that each interval cover's bisection tree is
    written on one line (hundreds of nested leaves, where indentation would dominate the
    file's size).  Same JSON document either way."""
    doc = proof.to_json()
    trees: list[Any] = []

    def lift_trees(node: Any) -> Any:  # a copy: the claims' own certificates stay untouched
        if isinstance(node, dict):
            out = {}
            for k, v in node.items():
                if k == "tree" and isinstance(v, dict):
                    trees.append(v)
                    out[k] = f"\x00tree{len(trees) - 1}\x00"
                else:
                    out[k] = lift_trees(v)
            return out
        if isinstance(node, list):
            return [lift_trees(v) for v in node]
        return node

    doc["claims"] = [{**c, "certificate": lift_trees(c.get("certificate"))} for c in doc["claims"]]
    text = json.dumps(doc, indent=1, ensure_ascii=False)
    for i, t in enumerate(trees):
        text = text.replace(json.dumps(f"\x00tree{i}\x00"),
                            json.dumps(t, ensure_ascii=False, separators=(",", ":")), 1)
    return text + "\n"


def write_proof(proof: ProofFile, path: str | Path) -> Path:
    """Write ``proof`` as JSON (creating parent folders); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dumps_proof(proof), encoding="utf-8")
    return path


def _need(d: Mapping[str, Any], key: str, typ: type | tuple[type, ...], where: str) -> Any:
    if key not in d:
        raise ProofFileError(f"{where}: missing field {key!r}")
    v = d[key]
    if not isinstance(v, typ):
        raise ProofFileError(f"{where}: field {key!r} has type {type(v).__name__}")
    return v


def parse_claim(c: object, where: str = "claim") -> Claim:
    """Validate one decoded claim object (as in a proof file's ``claims`` list)."""
    w = where
    if not isinstance(c, dict):
        raise ProofFileError(f"{w}: must be an object")
    cert = c.get("certificate")
    if cert is not None and not isinstance(cert, dict):
        raise ProofFileError(f"{w}: certificate must be an object or null")
    return Claim(
        id=_need(c, "id", str, w), kind=_need(c, "kind", str, w),
        subject=_need(c, "subject", str, w), ref=_need(c, "ref", str, w),
        method=_need(c, "method", str, w), verdict=_need(c, "verdict", str, w),
        statement=_need(c, "statement", str, w), region=_need(c, "region", dict, w),
        certificate=cert, reason=str(c.get("reason", "")),
        seconds=float(c.get("seconds", 0.0)), notes=tuple(map(str, c.get("notes", []))))


def parse_proof(doc: object, where: str = "proof file") -> ProofFile:
    """Validate a decoded JSON document; :class:`ProofFileError` says what is wrong."""
    if not isinstance(doc, dict):
        raise ProofFileError(f"{where}: must be a JSON object")
    if doc.get("format") != FORMAT:
        raise ProofFileError(f"{where}: format must be {FORMAT!r} (found {doc.get('format')!r}); "
                             "regenerate it with `certify prove MODEL --out FILE`")
    m = _need(doc, "model", dict, where)
    name = _need(m, "name", str, f"{where}: model")
    source = _need(m, "source", str, f"{where}: model")
    digest = _need(m, "sha256", str, f"{where}: model")
    text = _need(m, "text", str, f"{where}: model")
    overrides = _need(m, "overrides", dict, f"{where}: model")
    for k, v in overrides.items():
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ProofFileError(f"{where}: model.overrides[{k!r}] must be a number")
    claims = [parse_claim(c, f"{where}: claims[{i}]")
              for i, c in enumerate(_need(doc, "claims", list, where))]
    na = []
    for i, n in enumerate(doc.get("not_attempted", [])):
        if not isinstance(n, dict):
            raise ProofFileError(f"{where}: not_attempted[{i}] must be an object")
        na.append(NotAttempted(str(n.get("id", "")), str(n.get("reason", ""))))
    return ProofFile(name, source, digest, text, overrides, tuple(claims), tuple(na),
                     str(doc.get("certify_version", "")))


def read_proof(path: str | Path) -> ProofFile:
    """Read and validate a proof file (:class:`ProofFileError` if malformed)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ProofFileError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ProofFileError(f"{path}: not a readable JSON proof file: {exc}") from None
    return parse_proof(doc, str(path))


# --------------------------------------------------------------------------- verification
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

    @property
    def ok(self) -> bool:
        """True iff every ``proved`` claim re-checks (vacuously true with none); stored
        falsifications (exact counterexamples) are re-checked as well and count too."""
        return self.model_ok and all(c.ok for c in self.checks if c.ok is not None)

    @property
    def exit_code(self) -> int:
        return 0 if self.ok else 1


def load_model_of(proof: ProofFile):
    """Re-parse the stored model text (after checking its hash) with the stored overrides."""
    from certify.model.loader import loads_model

    digest = hashlib.sha256(proof.model_text.encode()).hexdigest()
    if digest != proof.model_sha256:
        raise ProofFileError(f"the stored model text has sha256 {digest}, not the stored "
                             f"{proof.model_sha256}: the file was edited; regenerate it")
    return loads_model(proof.model_text, source=f"{proof.model_source} (stored in the proof)",
                       overrides=dict(proof.overrides))


def _gains_matrix(gains) -> tuple[list[str], list[list[str]]]:
    rho, gam = gains
    return [format_fraction(r) for r in rho], [[format_fraction(g) for g in row] for row in gam]


def _check_small_gain(model, claim: Claim) -> tuple[bool, str]:
    from certify.prove.lift import mcbf_small_gain_gains, mclf_small_gain_gains
    from certify.prove.small_gain import verify_small_gain

    gains = (mclf_small_gain_gains if claim.kind == "mclf.small_gain" else mcbf_small_gain_gains)(model)
    if isinstance(gains, str):
        return False, f"the model's gains are not linear any more: {gains}"
    rho, gam = _gains_matrix(gains)
    if dict(claim.region) != {"set": "s >= 0, s != 0", "rho": rho, "gamma": gam}:
        return False, "the stated gains/region differ from the model's (re-derived) gains"
    assert claim.certificate is not None
    return verify_small_gain(dict(claim.certificate), rho, gam)


def _check_sos(model, claim: Claim) -> tuple[bool, str]:
    from certify.prove.lift import decrease_target
    from certify.prove.sos import verify_sos

    if claim.kind != "mclf.decrease":
        return False, f"method sos_putinar_v1 is not defined for {claim.kind}"
    target = decrease_target(model, claim.subject)
    if isinstance(target, str):
        return False, f"the condition cannot be re-derived as an SOS target: {target}"
    region = target.region_json()
    if _canon(claim.region) != _canon(region):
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


def _check_interval(model, claim: Claim) -> tuple[bool, str]:
    from certify.prove.interval import verify_interval
    from certify.prove.lift import barrier_bounds_target

    if claim.kind != "mcbf.bounds":
        return False, f"method interval_cover is not defined for {claim.kind}"
    target = barrier_bounds_target(model, claim.subject)
    if isinstance(target, str):
        return False, f"the condition cannot be re-derived: {target}"
    if _canon(claim.region) != _canon(target.region_json()):
        return False, "the stated region differs from the re-derived one"
    cert = claim.certificate or {}
    parts = [("B", target.B, False)] + [(s, e, True) for s, e in target.sides]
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
        # the region must be the target's: same root box (or larger), same excluded disc
        from certify.prove.exact import parse_fraction as pf

        box = proof.get("box")
        if not isinstance(box, list) or len(box) != len(target.box):
            return False, f"{key}: cover box has the wrong dimension"
        for (lo, hi), (tlo, thi) in zip(box, target.box):
            if not (pf(lo, "box") <= tlo and thi <= pf(hi, "box")):
                return False, f"{key}: cover box {box} does not contain the region"
        ex = proof.get("exclude")
        want = {k: v for k, v in (target.excluded or {}).items() if k != "contains"}
        if ex is None or {k: ex.get(k) for k in ("center", "radius", "norm")} != want:
            return False, f"{key}: excluded set {ex} is not the stated {want}"
        if (proof.get("parameters") or {}).get("nonneg") is not nonneg:
            return False, f"{key}: the cover proves the wrong inequality (want nonneg={nonneg})"
        ok, why = verify_interval(proof, expr, target.variables)
        if not ok:
            return False, f"{key}: {why}"
        reasons.append(f"{key}: {why}")
    return True, "; ".join(reasons)


def _check_lifted_cex(model, claim: Claim) -> tuple[bool, str]:
    """Re-evaluate a falsifying history exactly: its features are recomputed from the
    stored pieces and point values (not read from the file)."""
    from fractions import Fraction

    from certify.model.features import THETA, DelayFeature, IntegralFeature, StateFeature
    from certify.prove.lift import _sign, decrease_target

    target = decrease_target(model, claim.subject)
    if isinstance(target, str):
        return False, f"the condition cannot be re-derived: {target}"
    cert = claim.certificate or {}
    hist = cert.get("history")
    if not isinstance(hist, dict):
        raise ProofFileError("certificate.history must be an object")
    pieces = {n: sp.Rational(str(Fraction(v))) for n, v in hist["pieces"].items()}
    points = {str(Fraction(k)): v for k, v in hist["points"].items()}
    from certify.prove.lift import state_box

    box = state_box(model)
    ft = model.features
    vals: dict[sp.Symbol, sp.Expr] = {}
    for s in ft.of(sp.Add(target.margin, *target.equalities)):
        feat = ft.feature(s)
        if isinstance(feat, StateFeature | DelayFeature):
            inst = "0" if isinstance(feat, StateFeature) else str(-Fraction(str(model.numeric(feat.tau))))
            v = points.get(inst, {}).get(feat.state, pieces[feat.state])
            vals[s] = sp.Rational(str(v))
        else:
            w = {ft.states[n]: pieces[n] for n in ft.states}
            q = model.numeric(feat.integrand).xreplace(w)
            if isinstance(feat, IntegralFeature):
                vals[s] = sp.integrate(q, (THETA, model.numeric(feat.a), model.numeric(feat.b)))
            else:
                vals[s] = q * model.numeric(feat.tau) ** 2 / 2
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
    if _sign(m) != -1:
        return False, f"the margin there is {m}, not certainly negative"
    return True, f"exact: -a_i = {m} < 0 at the stored PC history"


def _check_sg_cex(model, claim: Claim) -> tuple[bool, str]:
    from certify.prove.lift import mcbf_small_gain_gains, mclf_small_gain_gains
    from certify.prove.small_gain import verify_small_gain_counterexample

    gains = (mclf_small_gain_gains if claim.kind == "mclf.small_gain" else mcbf_small_gain_gains)(model)
    if isinstance(gains, str):
        return False, gains
    rho, gam = _gains_matrix(gains)
    s = (claim.certificate or {}).get("violating_s")
    if not isinstance(s, list):
        raise ProofFileError("certificate.violating_s must be a list")
    return verify_small_gain_counterexample(s, rho, gam)


def _canon(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, ensure_ascii=False)


def _check_emptiness(model, claim: Claim) -> tuple[bool, str]:
    from certify.prove.emptiness import check_claim

    return check_claim(model, claim)


_DISPATCH = {
    "small_gain_linear": _check_small_gain,
    "sos_putinar_v1": _check_sos,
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
    out = [verify_claim(model, c) for c in proof.claims]
    return VerifyReport(tuple(out), True, "model text matches its sha256 and re-parses")


def verify_claim(model, c: Claim) -> ClaimCheck:
    """Re-check one claim against ``model`` (the per-claim step of :func:`verify_proof`;
    ``certify check`` uses it for the proofs it builds in-process).  Raises
    :class:`ProofFileError` for a malformed certificate."""
    if c.verdict == "falsified" and c.certificate is not None:
        check = _check_lifted_cex if c.method == "lifted_counterexample" else _check_sg_cex
        try:
            ok, why = check(model, c)
        except (ProofFileError, UsageError, KeyError, TypeError, ValueError) as exc:
            raise ProofFileError(f"claim {c.id}: malformed counterexample: {exc!r}") from None
        return ClaimCheck(c.id, c.verdict, bool(ok), why)
    if c.verdict != "proved":
        return ClaimCheck(c.id, c.verdict, None, c.reason or "not claimed")
    try:
        ok, why = _DISPATCH[c.method](model, c)
    except ProofFileError as exc:  # malformed, not merely wrong: exit code 2
        raise ProofFileError(f"claim {c.id}: {exc}") from None
    except (UsageError, KeyError, TypeError, ValueError) as exc:
        raise ProofFileError(f"claim {c.id}: malformed certificate: {exc!r}") from None
    return ClaimCheck(c.id, c.verdict, bool(ok), why)

