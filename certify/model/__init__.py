"""Models: features, network, functionals, gains and the loader (DESIGN.md §3)."""

from certify.model.calculus import Derived, derive, dplus
from certify.model.features import THETA, FeatureTable
from certify.model.loader import load_model, loads_model, parse_overrides
from certify.model.spec import BarrierSpec, LyapunovSpec, ModelSpec, SlidingSpec, SubsystemSpec
from certify.model.system import Model, build_model

__all__ = [
    "THETA",
    "BarrierSpec",
    "Derived",
    "FeatureTable",
    "LyapunovSpec",
    "Model",
    "ModelSpec",
    "SlidingSpec",
    "SubsystemSpec",
    "build_model",
    "derive",
    "dplus",
    "load_model",
    "loads_model",
    "parse_overrides",
]
