"""certify.prove: lifting to feature space, exact provers and the proof file (issue 8).

``certify prove`` (:func:`prove_model`) writes a ``certify-proof/1`` file;
``certify verify`` (:func:`verify_proof`) re-checks it with exact rationals and arb
enclosures only.
"""

from certify.prove.certificate import (
    FORMAT,
    Claim,
    ClaimCheck,
    NotAttempted,
    ProofFile,
    VerifyReport,
    parse_proof,
    read_proof,
    verify_proof,
    write_proof,
)
from certify.prove.lift import FeatureRange, LiftedBox, lift, state_box
from certify.prove.prove_cmd import prove_condition, prove_model

__all__ = [
    "FORMAT",
    "Claim",
    "ClaimCheck",
    "FeatureRange",
    "LiftedBox",
    "NotAttempted",
    "ProofFile",
    "VerifyReport",
    "lift",
    "parse_proof",
    "prove_condition",
    "prove_model",
    "read_proof",
    "state_box",
    "verify_proof",
    "write_proof",
]
