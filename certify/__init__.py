"""certify: check safety and stability certificates for interconnected time-delay systems.

Follows Pan, Ren and Sun, "Multiple Control Functionals for Interconnected
Time-Delay Systems" (``shared/paper.tex``); ``DESIGN.md`` says how certify reads it.
"""

from __future__ import annotations

__version__ = "0.1.0"

from certify.errors import CertifyError, ModelError, ProofFileError, UsageError
from certify.model import (
    BarrierSpec,
    LyapunovSpec,
    Model,
    ModelSpec,
    SlidingSpec,
    SubsystemSpec,
    build_model,
    load_model,
    loads_model,
)
from certify.numeric import History, evaluate_features, evaluator, sample_histories

__all__ = [
    "BarrierSpec",
    "CertifyError",
    "History",
    "LyapunovSpec",
    "Model",
    "ModelError",
    "ModelSpec",
    "ProofFileError",
    "SlidingSpec",
    "SubsystemSpec",
    "UsageError",
    "__version__",
    "build_model",
    "evaluate_features",
    "evaluator",
    "load_model",
    "loads_model",
    "sample_histories",
]
