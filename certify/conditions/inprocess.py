"""A prover's claim built inside a plain ``certify check`` and re-verified there.

Some conditions hold for an exact reason a cheap prover finds: the set ``{L_gB1 = 0} ∩ Int(S)``
on which eq. (8) bites is empty (``mcbf.decrease``), or ``U_i`` has no zero on ``S`` so eq.
(17) holds vacuously (``sliding.manifold``).  Projecting tens of thousands of samples onto
such a set can never find anything; the check asks the prover instead.  A claim counts only
after what a proof file would hold — its JSON, read back — passes the per-claim check of
``certify verify`` (:func:`certify.prove.certificate.verify_claim`), so no float decides.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from certify.errors import CertifyError
from certify.model.system import Model

__all__ = ["InProcessProof", "attempt", "proof_evidence", "reverified"]


@dataclass(frozen=True)
class InProcessProof:
    """A prover's outcome inside the check: the claim, its verdict, and the re-verification."""

    claim: Any  # a Claim, or NotAttempted when the argument does not apply
    proved: bool  # the prover's verdict
    reverified: bool  # certify verify's check accepted the claim after a JSON round trip
    why: str  # that check's reason

    @property
    def holds(self) -> bool:
        """Proved and re-verified: the only outcome that may settle a condition."""
        return self.proved and self.reverified


def attempt(model: Model, prover: Callable[[], Any]) -> InProcessProof:
    """``prover()``'s claim, re-verified (:func:`reverified`); a prover that cannot handle the
    model (an expression it cannot enclose, say) has proved nothing, and the check goes on."""
    try:
        claim = prover()
    except CertifyError as exc:
        return InProcessProof(None, False, False, f"the prover could not run: {exc}")
    return reverified(model, claim)


def reverified(model: Model, claim: Any) -> InProcessProof:
    """``claim`` (from a prover) re-checked by ``certify verify``'s per-claim check, after a
    JSON round trip; a claim that is not a proof is returned as not proved."""
    from certify.prove.certificate import Claim, parse_claim, verify_claim

    if not isinstance(claim, Claim) or claim.verdict != "proved":
        return InProcessProof(claim, False, False, "")
    try:
        back = parse_claim(json.loads(json.dumps(claim.to_json(), ensure_ascii=False)))
        check = verify_claim(model, back)
        return InProcessProof(claim, True, bool(check.ok), check.reason)
    except CertifyError as exc:  # pragma: no cover - the prover wrote a malformed claim
        return InProcessProof(claim, True, False, str(exc))


def proof_evidence(proof: InProcessProof, **extra: Any) -> dict[str, Any]:
    """The ``evidence.proof`` of a condition settled by ``proof`` (no wall time in it: same
    seed, identical document)."""
    claim = proof.claim
    region = claim.region
    return {"method": claim.method, "verdict": "proved", "statement": claim.statement,
            "region": region.get("set"), "variables": region.get("variables"),
            "box": region.get("box"), "constraint": region.get("constraint"),
            "covers_domain": True, "reverified": True, "verify": proof.why, "in_process": True,
            **extra,
            "file_note": "built and re-verified in this run; `certify prove` writes it to a file"}
