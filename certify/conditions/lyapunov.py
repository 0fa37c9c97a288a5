"""Lyapunov-side conditions: ``mclf.bounds[i]`` (Def. 4(i)), ``mclf.decrease[i]`` (Def. 4(ii),
eq. (5)) and ``dscp[i]`` (Def. 5).

Every margin is built from the derived terms of :mod:`certify.model.calculus`
(``a_i``, ``b_i = L_{g_i}V_i1``, ``scale``) and compiled once with
:func:`~certify.numeric.compile.compile_quantities`; nothing is re-derived here.

Strict inequalities (DESIGN.md §1 item 11).  Eq. (5) and Def. 5 are strict, but a PC
history that is nonzero only on a null set away from the feature instants has every
feature zero, so ``<`` would fail trivially; the comparison theorems need only ``≤``.
Every check below therefore tests the non-strict form and counts a sample as violated
only when ``margin < −(abs_tol + rel_tol·scale)`` with ``scale = |L_fV1| + |D⁺V2| +
ρ(V) + Σγ(V_j)`` (plus ``Σ_k ū_k |b_ik|`` with bounded inputs).  Equality within that
tolerance on a nonzero history is reported as a note, never as a failure.

This is the group module (:data:`certify.conditions.groups.MODULES`): each condition has a
module of its own — :class:`DecreaseCondition` in ``_lyapunov_decrease``,
:class:`DSCPCondition` in ``_lyapunov_dscp``, :class:`BoundsCondition` in ``_lyapunov_bounds``,
their shared base in ``_lyapunov_common`` — and is imported from here.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

from certify.conditions._lyapunov_bounds import BoundsCondition
from certify.conditions._lyapunov_decrease import DecreaseCondition
from certify.conditions._lyapunov_dscp import DSCPCondition
from certify.conditions.base import Condition
from certify.model.system import Model

__all__ = ["BoundsCondition", "DSCPCondition", "DecreaseCondition", "conditions"]


def factories(model: Model) -> list[tuple[str, Callable[[], Condition]]]:
    """``(id, build)`` of ``mclf.bounds``, ``mclf.decrease`` and ``dscp`` for every subsystem with a
    ``[[lyapunov]]``, without building them (a worker builds only the conditions it checks)."""
    return [(f"{cls.kind}[{ly.subsystem}]", partial(cls, model, ly.subsystem))
            for ly in model.lyapunov for cls in (BoundsCondition, DecreaseCondition, DSCPCondition)]


def conditions(model: Model) -> list[Condition]:
    """``mclf.bounds``, ``mclf.decrease`` and ``dscp`` for every subsystem with a ``[[lyapunov]]``."""
    return [build() for _, build in factories(model)]

