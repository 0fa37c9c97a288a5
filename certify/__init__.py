"""certify: check safety and stability certificates for interconnected time-delay systems.

Follows Pan, Ren and Sun, "Multiple Control Functionals for Interconnected
Time-Delay Systems" (``shared/paper.tex``); ``DESIGN.md`` says how certify reads it.

The public API is the names in ``__all__``::

    import certify

    model = certify.load_model("models/scalar_delay.toml")
    report = certify.check(model, certify.CheckSettings(samples=5000, seed=1))
    proof = certify.prove(model)
    assert certify.verify(proof).ok
    run = certify.simulate(model, "sontag")
    assert certify.step_check(model, "sontag").same_verdict  # the same run at half the step
    certify.write_report(model, "certify-report/scalar_delay")

Everything else (``certify.conditions``, ``certify.numeric``, …) is the library's inside and
may change.
"""

from __future__ import annotations

__version__ = "0.1.0"

import importlib
import importlib.util
import os
from typing import TYPE_CHECKING, Any

# sympy's expression cache holds 1000 entries by default: a model's derivation, compilation and
# proofs rebuild the same large expressions and evict each other (the robots' check spends 7 %
# of its time re-deriving them). Read by sympy at its import, which certify defers; a caller's
# own setting wins.
os.environ.setdefault("SYMPY_CACHE_SIZE", "50000")

from certify.errors import CertifyError, ModelError, ProofFileError, UsageError

if TYPE_CHECKING:
    from certify import strategies as strategies
    from certify._api import check as check
    from certify._api import verify as verify
    from certify._step_check import StepCheck as StepCheck
    from certify._step_check import step_check as step_check
    from certify.conditions.base import CheckReport as CheckReport
    from certify.conditions.base import CheckSettings as CheckSettings
    from certify.conditions.base import ConditionResult as ConditionResult
    from certify.conditions.base import Counterexample as Counterexample
    from certify.model import BarrierSpec as BarrierSpec
    from certify.model import LyapunovSpec as LyapunovSpec
    from certify.model import Model as Model
    from certify.model import ModelSpec as ModelSpec
    from certify.model import SlidingSpec as SlidingSpec
    from certify.model import SubsystemSpec as SubsystemSpec
    from certify.model import build_model as build_model
    from certify.model import load_model as load_model
    from certify.model import loads_model as loads_model
    from certify.numeric import History as History
    from certify.numeric import evaluate_features as evaluate_features
    from certify.numeric import evaluator as evaluator
    from certify.numeric import sample_histories as sample_histories
    from certify.prove.model import prove as prove
    from certify.report.build import write_report as write_report
    from certify.simulate import SimulationResult as SimulationResult
    from certify.simulate import simulate as simulate
    from certify.synth import SynthesisResult as SynthesisResult
    from certify.synth import synthesize as synthesize

__all__ = [
    "BarrierSpec",
    "CertifyError",
    "CheckReport",
    "CheckSettings",
    "ConditionResult",
    "Counterexample",
    "History",
    "LyapunovSpec",
    "Model",
    "ModelError",
    "ModelSpec",
    "ProofFileError",
    "SimulationResult",
    "SlidingSpec",
    "StepCheck",
    "SubsystemSpec",
    "SynthesisResult",
    "UsageError",
    "__version__",
    "build_model",
    "check",
    "evaluate_features",
    "evaluator",
    "load_model",
    "loads_model",
    "prove",
    "sample_histories",
    "simulate",
    "step_check",
    "strategies",
    "synthesize",
    "verify",
    "write_report",
]

#: module -> the public names it provides, imported on first use: sympy and numpy alone take
#: most of a second to import, the checkers, provers and plotting stack more, and
#: ``certify --help`` (which imports this package) needs none of them.  ``prove``,
#: ``simulate`` and ``strategies`` are the package / modules themselves; the first two can be
#: called (:func:`certify._public.callable_module`), so every import form of them keeps working.
_LAZY_MODULES = {
    "certify.model": ("BarrierSpec", "LyapunovSpec", "Model", "ModelSpec", "SlidingSpec",
                      "SubsystemSpec", "build_model", "load_model", "loads_model"),
    "certify.numeric": ("History", "evaluate_features", "evaluator", "sample_histories"),
    "certify._api": ("check", "verify"),
    "certify.conditions.base": ("CheckReport", "CheckSettings", "ConditionResult", "Counterexample"),
    "certify.report.build": ("write_report",),
    "certify.simulate": ("SimulationResult",),
    "certify._step_check": ("StepCheck", "step_check"),
    "certify.synth": ("SynthesisResult", "synthesize"),
}
_LAZY = {name: module for module, names in _LAZY_MODULES.items() for name in names}
_MODULES = {"prove": "certify.prove", "simulate": "certify.simulate", "strategies": "certify.strategies"}

if not TYPE_CHECKING:

    def __getattr__(name: str) -> Any:
        if name in _MODULES:
            value = importlib.import_module(_MODULES[name])
        elif name in _LAZY:
            value = getattr(importlib.import_module(_LAZY[name]), name)
        elif not name.startswith("_") and importlib.util.find_spec(f"certify.{name}") is not None:
            # a subpackage (certify.model, certify.numeric, …): reachable as an attribute
            # of ``import certify`` alone, as when this package imported them eagerly
            value = importlib.import_module(f"certify.{name}")
        else:
            raise AttributeError(f"module 'certify' has no attribute {name!r}")
        globals()[name] = value
        return value

    def __dir__() -> list[str]:
        # the public API only: not this module's own imports (importlib, Any, TYPE_CHECKING)
        return sorted(__all__)
