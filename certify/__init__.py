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
    certify.write_report(model, "certify-report/scalar_delay")

Everything else (``certify.conditions``, ``certify.numeric``, …) is the library's inside and
may change.
"""

from __future__ import annotations

__version__ = "0.1.0"

import importlib
from typing import TYPE_CHECKING, Any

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

if TYPE_CHECKING:
    from certify import strategies as strategies
    from certify._api import check as check
    from certify._api import verify as verify
    from certify.conditions.base import CheckReport as CheckReport
    from certify.conditions.base import CheckSettings as CheckSettings
    from certify.conditions.base import ConditionResult as ConditionResult
    from certify.conditions.base import Counterexample as Counterexample
    from certify.prove.model import prove as prove
    from certify.report.build import write_report as write_report
    from certify.simulate import SimulationResult as SimulationResult
    from certify.simulate import simulate as simulate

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
    "SubsystemSpec",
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
    "strategies",
    "verify",
    "write_report",
]

#: public name -> (module, attribute; ``None``: the module itself).  Imported on first use:
#: the checkers, provers and plotting stack double ``import certify`` (and ``certify --help``).
#: ``prove`` and ``simulate`` are a package and a module that can be called
#: (:func:`certify._public.callable_module`), so every import form of them keeps working.
_LAZY: dict[str, tuple[str, str | None]] = {
    "check": ("certify._api", "check"),
    "verify": ("certify._api", "verify"),
    "CheckReport": ("certify.conditions.base", "CheckReport"),
    "CheckSettings": ("certify.conditions.base", "CheckSettings"),
    "ConditionResult": ("certify.conditions.base", "ConditionResult"),
    "Counterexample": ("certify.conditions.base", "Counterexample"),
    "prove": ("certify.prove", None),
    "simulate": ("certify.simulate", None),
    "SimulationResult": ("certify.simulate", "SimulationResult"),
    "write_report": ("certify.report.build", "write_report"),
    "strategies": ("certify.strategies", None),
}

if not TYPE_CHECKING:

    def __getattr__(name: str) -> Any:
        try:
            module, attr = _LAZY[name]
        except KeyError:
            raise AttributeError(f"module 'certify' has no attribute {name!r}") from None
        value = importlib.import_module(module)
        if attr is not None:
            value = getattr(value, attr)
        globals()[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(globals()) | set(__all__))
