"""What the Lyapunov-side conditions share: the base class of ``mclf.bounds[i]``, ``mclf.decrease[i]``
and ``dscp[i]`` (subsystem, derived terms ``a_i``, ``b_i``, equilibrium, domain of (5)) and the
history helpers their samplers use (:mod:`certify.conditions.lyapunov`).
"""

from __future__ import annotations

import numpy as np

from certify.conditions.base import ConditionResult, MarginCondition
from certify.conditions.rules import deviation_norm
from certify.model.system import Model, Subsystem
from certify.numeric.history import History

__all__ = ["LyapunovCondition", "deviation_norm_of", "with_instant_points"]


def deviation_norm_of(model: Model, hist: History, states: tuple[str, ...], center: np.ndarray) -> np.ndarray:
    """``sup_θ |φ_S(θ) − x*_S|`` over the given states (:func:`deviation_norm`)."""
    return deviation_norm(hist, [model.states.index(s) for s in states], center)


def _equilibrium(model: Model) -> np.ndarray:
    return np.array([float(model.numeric(e)) for sub in model.subsystems for e in sub.equilibrium])


def with_instant_points(model: Model, hist: History) -> History:
    """Give every history explicit point values at all feature instants (so search can move them)."""
    pts = dict(hist.points)
    for t in model.features.instants():
        t = float(t)
        if not any(abs(k - t) <= 1e-12 for k in pts):
            pts[t] = hist.value_at(t).copy()
    return History(hist.edges, hist.left, hist.right, pts)


class LyapunovCondition(MarginCondition):
    """A condition on subsystem ``i``'s functional ``V_i``: its derived terms, the equilibrium ``x*``
    and the domain ``φ_i ≠ x_i*`` of (5)."""

    subject_kind = "subsystem"

    def __init__(self, model: Model, subsystem: str):
        super().__init__(model, subsystem)
        self.sub: Subsystem = model.subsystem(subsystem)
        self.terms = model.derived.lyapunov[subsystem]
        self.x_star = _equilibrium(model)
        own = [model.states.index(s) for s in self.sub.states]
        self.out_idx = [model.states.index(s) for s in self.sub.output]
        self.own_idx = own

    def _result(self, status, samples, worst, message, cex=None, evidence=None) -> ConditionResult:
        return ConditionResult(self.id, self.kind, self.ref, self.subject, status, int(samples),
                               None if worst is None else float(worst), message, cex, evidence or {})

    def in_domain(self, hist: History) -> np.ndarray:
        """Domain of (5): ``φ_i ≠ x_i*`` in the output coordinates (on the whole history)."""
        return deviation_norm_of(self.model, hist, self.sub.output, self.x_star[self.out_idx]) > 0
