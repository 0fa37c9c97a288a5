"""Numerics: history batches, samplers, feature evaluation, sympy → numpy compilation."""

from certify.numeric.compile import Evaluator, evaluator, quantities
from certify.numeric.history import (
    FAMILIES,
    History,
    default_edges,
    evaluate_features,
    region_box,
    sample_histories,
)

__all__ = [
    "FAMILIES",
    "Evaluator",
    "History",
    "default_edges",
    "evaluate_features",
    "evaluator",
    "quantities",
    "region_box",
    "sample_histories",
]
