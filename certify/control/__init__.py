"""Controllers: the universal formula (6), the QP safety filter (11), the sliding-mode law (15)."""

from certify.control.controllers import CONTROLLER_NAMES, Controller, ControlOutput, make_controller
from certify.control.qp import (
    InfeasiblePolicy,
    KKTResiduals,
    QPResult,
    QPSettings,
    SafetyFilter,
    StatusLog,
    kkt_residuals,
)
from certify.control.sliding_mode import SlidingModeController, sliding_input, sliding_input_j_form
from certify.control.sontag import SontagController, sontag_input

__all__ = [
    "CONTROLLER_NAMES",
    "ControlOutput",
    "Controller",
    "InfeasiblePolicy",
    "KKTResiduals",
    "QPResult",
    "QPSettings",
    "SafetyFilter",
    "SlidingModeController",
    "SontagController",
    "StatusLog",
    "kkt_residuals",
    "make_controller",
    "sliding_input",
    "sliding_input_j_form",
    "sontag_input",
]
