"""The model's stacked input vector: which columns belong to which subsystem.

Every controller returns one input vector for the whole network, the subsystems' inputs
``u_i`` side by side in model order (eq. (1) stacked over ``i``).
"""

from __future__ import annotations

from certify.model.system import Model

__all__ = ["input_slices"]


def input_slices(model: Model) -> tuple[dict[str, slice], int]:
    """Each subsystem's columns of the model's input vector (model order), and its length."""
    slices: dict[str, slice] = {}
    k = 0
    for sub in model.subsystems:
        slices[sub.name] = slice(k, k + sub.m)
        k += sub.m
    return slices, k
