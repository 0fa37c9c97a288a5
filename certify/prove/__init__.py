"""certify.prove: lifting to feature space, exact provers and the proof file.

:func:`prove` (``certify prove``) returns a ``certify-proof/1`` document;
:func:`verify_proof` (``certify verify``) re-checks it with exact rationals and arb
enclosures only.  The package itself can be called: ``certify.prove(model)`` is
:func:`certify.prove.model.prove`.
"""

from certify._public import callable_module
from certify.prove.certificate import (
    FORMAT,
    Claim,
    ClaimCheck,
    NotAttempted,
    ProofFile,
    VerifyReport,
    parse_claim,
    parse_proof,
    read_proof,
    verify_claim,
    verify_proof,
    write_proof,
)
from certify.prove.interval import (
    ExcludedBall,
    IntervalProof,
    arb_evaluator,
    prove_positive,
    verify_interval,
)
from certify.prove.lift import FeatureRange, LiftedBox, lift, state_box
from certify.prove.model import prove, prove_condition, prove_model
from certify.prove.small_gain import solve_small_gain, verify_small_gain
from certify.prove.sos import prove_nonnegative, verify_sos

__all__ = [
    "FORMAT",
    "Claim",
    "ClaimCheck",
    "ExcludedBall",
    "FeatureRange",
    "IntervalProof",
    "LiftedBox",
    "NotAttempted",
    "ProofFile",
    "VerifyReport",
    "arb_evaluator",
    "lift",
    "parse_claim",
    "parse_proof",
    "prove",
    "prove_condition",
    "prove_model",
    "prove_nonnegative",
    "prove_positive",
    "read_proof",
    "solve_small_gain",
    "state_box",
    "verify_claim",
    "verify_interval",
    "verify_proof",
    "verify_small_gain",
    "verify_sos",
    "write_proof",
]

callable_module(__name__, prove)
