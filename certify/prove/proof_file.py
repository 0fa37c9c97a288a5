"""The ``certify-proof/1`` file: its claims, written and read as JSON (DESIGN.md §2).

A proof file is one JSON document::

    {"format": "certify-proof/1", "certify_version": "...",
     "model": {"name", "source", "sha256", "text", "overrides"},
     "claims": [{"id", "kind", "subject", "ref", "method", "verdict", "statement",
                 "region", "certificate", "reason", "seconds", "notes"}, ...],
     "not_attempted": [{"id", "reason"}, ...],
     "classes": [{"name", "kind", "structure", "first", "members", "subject", "key",
                  "claim" | "not_attempted"}, ...], "complete": true}

``classes`` (families only, :mod:`certify.prove.classes`): each class of identical
conditions with its certificate, stored once; the members' claims (``class_member``) name
their class.  ``complete`` (written by ``certify prove``) states that ``claims`` and ``not_attempted``
together list every condition the model implies; verify then fails on any it omits.

``verdict`` is ``proved`` (a certificate is stored and
:func:`certify.prove.certificate.verify_proof` re-checks it), ``not_proved`` (attempted;
the reason says why it failed — *not* a falsification) or ``falsified`` (an exact
counterexample: a small-gain vector ``s`` or a lifted history, re-checked as well).
Reading validates the document's shape only; what it claims is re-checked by
:mod:`certify.prove.certificate`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from certify import _display
from certify import _json as strict_json
from certify.errors import ProofFileError

__all__ = [
    "FORMAT",
    "METHODS",
    "VERDICTS",
    "Claim",
    "NotAttempted",
    "ProofFile",
    "dumps_proof",
    "parse_claim",
    "parse_proof",
    "read_proof",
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
    "interval_counterexample": ("a rational point of the region where a part of Def. 6(i) is "
                                "certainly violated (arb)"),
    "reciprocal_identity": ("1/B = c·h exactly (so B > 0 on Int(S), 1/B → 0 at ∂S) and the "
                            "α-bounds as identities or 1-D arb covers in s = h"),
    "lyapunov_definite": ("global SOS of V_i1 − ε|y − y*|², V_i(x*) = 0 exactly, arb cover of "
                          "V_i2 ≥ 0 on the lifted box"),
    "interval_nonvanishing": ("bisection cover of a box ∩ S showing Σ N_j² > 0 for the numerators "
                              "of an expression (arb), so it has no zero there"),
    "termwise_positive": ("U_i a sum of terms c/h_k^m (c > 0, exact) and terms >= 0 (arb covers), "
                          "so U_i > 0 on S where finite"),
    "certified_zero": ("a Krawczyk box (arb) containing a unique zero of G_i's factor H_i, "
                       "inside Int(S)"),
    "lifted_bound": ("eq. (5) on {b_i = 0}: branches solved exactly, feature ranges by valid "
                     "inequalities, exact/arb lower bounds of separated groups (certify.prove.lifted)"),
    "dscp_scaling": ("Def. 5: a_i, b_i homogeneous in the deviation (exact), so r_i <= C||phi - x*||^kappa "
                     "follows from three lifted bounds on the unit box (certify.prove.dscp)"),
    "class_member": ("the certificate of the member's class of identical conditions, stored once "
                     "under 'classes' (certify.prove.classes); verify re-derives the class from the model"),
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
    #: the file states that it lists every condition of the model (``certify prove`` writes
    #: such files); verify then fails on a condition it omits
    complete: bool = False
    #: a family's classes of identical conditions, each with its certificate (stored once;
    #: :func:`certify.prove.classes.class_json`)
    classes: tuple[Mapping[str, Any], ...] = ()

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
            **({"classes": [dict(c) for c in self.classes]} if self.classes else {}),
            **({"complete": True} if self.complete else {}),
        }

    def _repr_html_(self) -> str:  # Jupyter's rich display
        return _display.html(self)

    def _repr_markdown_(self) -> str:
        return _display.markdown(self)


def dumps_proof(proof: ProofFile) -> str:
    """The file's text: indented JSON, except that each interval cover's bisection tree is
    written on one line (hundreds of nested leaves, where indentation would dominate the
    file's size).  Same JSON document either way; strict RFC 8259 (:mod:`certify._json`: a
    non-finite number is the string ``"Infinity"``, ``"-Infinity"`` or ``"NaN"``)."""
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
    if "classes" in doc:
        doc["classes"] = [
            {**e, "claim": {**e["claim"], "certificate": lift_trees(e["claim"].get("certificate"))}}
            if isinstance(e.get("claim"), dict) else e for e in doc["classes"]]
    text = strict_json.dumps(doc, indent=1, ensure_ascii=False)
    for i, t in enumerate(trees):
        text = text.replace(json.dumps(f"\x00tree{i}\x00"),
                            strict_json.dumps(t, ensure_ascii=False, separators=(",", ":")), 1)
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


def _seconds(v: object, where: str) -> float:
    try:
        return strict_json.number(v)
    except ValueError as exc:
        raise ProofFileError(f"{where}: field 'seconds': {exc}") from None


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
        seconds=_seconds(c.get("seconds", 0.0), w), notes=tuple(map(str, c.get("notes", []))))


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
    entries = doc.get("classes", [])
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise ProofFileError(f"{where}: classes must be a list of objects")
    return ProofFile(name, source, digest, text, overrides, tuple(claims), tuple(na),
                     str(doc.get("certify_version", "")), doc.get("complete") is True, tuple(entries))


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
