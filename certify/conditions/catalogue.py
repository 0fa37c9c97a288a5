"""The catalogue of condition kinds: one row per row of DESIGN.md §1's table.

Every place that needs to know which conditions exist — the condition classes' ``ref``,
the full checker's id order, the local checker, the distributed checker, the provers and
the command line — reads this table instead of keeping its own list.  It imports nothing
from the rest of certify, so any module may read it.

==================  ==========================  ==========  =========  =====  =============
kind                paper                       group       subject    local  prover
==================  ==========================  ==========  =========  =====  =============
mclf.bounds         Def. 4(i)                   lyapunov    subsystem  yes    —
mclf.decrease       Def. 4(ii), eq. (5)         lyapunov    subsystem  yes    SOS, lifted
dscp                Def. 5                      lyapunov    subsystem  yes    —
mclf.small_gain     Def. 4(iii)                 small_gain  network    yes    exact vector
mcbf.small_gain     Def. 6(iii)                 small_gain  network    no     exact vector
mcbf.bounds         Def. 6(i)                   barrier     barrier    no     arb cover
mcbf.decrease       Def. 6(ii), eq. (8)         barrier     barrier    no     arb emptiness
sliding.boundary    Thm. 3, eq. (16)            sliding     subsystem  no     —
sliding.manifold    Thm. 3, eq. (17)            sliding     subsystem  no     —
sliding.regularity  Thm. 3 (G_i ≠ 0, eq. (15))  sliding     subsystem  no     —
==================  ==========================  ==========  =========  =====  =============

"local" means the family checker (:mod:`certify.conditions.local`) decides the kind from
each subsystem's neighbourhood; the others of a family go to the full checker.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

__all__ = [
    "CATALOGUE",
    "GROUPS",
    "KINDS",
    "LOCAL_KINDS",
    "ConditionKind",
    "condition_id",
    "condition_ids",
    "entry",
    "model_condition_ids",
    "ref",
]

Subject = Literal["subsystem", "barrier", "network"]


@dataclass(frozen=True)
class ConditionKind:
    """One kind of condition: its id pattern, where the paper states it, who decides it."""

    kind: str
    ref: str
    group: Literal["lyapunov", "small_gain", "barrier", "sliding"]
    subject: Subject
    statement: str
    local: bool = False
    prover: str | None = None

    @property
    def pattern(self) -> str:
        """The id pattern: ``kind[NAME]`` for a subsystem or barrier, ``kind`` for the network."""
        return self.kind if self.subject == "network" else f"{self.kind}[NAME]"


#: in report order (the full checker's order within a group)
CATALOGUE: tuple[ConditionKind, ...] = (
    ConditionKind("mclf.bounds", "Def. 4(i)", "lyapunov", "subsystem",
                  "α_i1(|φ_i(0)−x_i*|) ≤ V_i(φ_i) ≤ α_i2(‖φ_i−x_i*‖), or V_i positive definite and "
                  "radially unbounded", local=True),
    ConditionKind("mclf.decrease", "Def. 4(ii), eq. (5)", "lyapunov", "subsystem",
                  "inf_u {a_i + b_i u} ≤ 0 on nonzero histories", local=True, prover="sos"),
    ConditionKind("dscp", "Def. 5", "lyapunov", "subsystem",
                  "r_i(φ) = max(a_i, 0)/|b_i| → 0 as ‖φ‖ → 0", local=True),
    ConditionKind("mclf.small_gain", "Def. 4(iii)", "small_gain", "network",
                  "small-gain condition on ρ_i, γ_ij", local=True, prover="exact_small_gain"),
    ConditionKind("mcbf.small_gain", "Def. 6(iii)", "small_gain", "network",
                  "small-gain condition on η, χ", prover="exact_small_gain"),
    ConditionKind("mcbf.bounds", "Def. 6(i)", "barrier", "barrier",
                  "α_1(h) ≤ 1/B ≤ α_2(h), or B > 0 on Int(S) and 1/B → 0 at ∂S", prover="interval_cover"),
    ConditionKind("mcbf.decrease", "Def. 6(ii), eq. (8)", "barrier", "barrier",
                  "inf_u {L_f B1 + D⁺B2 + L_gB1 u} ≤ η(h_k) − Σ_j χ_kj(h_j) on Int(S)",
                  prover="interval_emptiness"),
    ConditionKind("sliding.boundary", "Thm. 3, eq. (16)", "sliding", "subsystem",
                  "U_i(φ)² ≥ U_i(ξ)² on ∂S"),
    ConditionKind("sliding.manifold", "Thm. 3, eq. (17)", "sliding", "subsystem",
                  "{φ ∈ S : U_i(φ) = 0} ⊂ Int(S)"),
    ConditionKind("sliding.regularity", "Thm. 3 (G_i ≠ 0, eq. (15))", "sliding", "subsystem",
                  "G_i(φ) ≠ 0 on S, so (15) is defined"),
)

_BY_KIND = {c.kind: c for c in CATALOGUE}
#: every kind, in report order
KINDS: tuple[str, ...] = tuple(_BY_KIND)
#: kinds the family checker decides from neighbourhoods, in the full checker's order
LOCAL_KINDS: tuple[str, ...] = tuple(c.kind for c in CATALOGUE if c.local)
#: the groups, in report order
GROUPS: tuple[str, ...] = tuple(dict.fromkeys(c.group for c in CATALOGUE))


def entry(kind: str) -> ConditionKind:
    """The catalogue row of ``kind`` (a ``KeyError`` naming the known kinds otherwise)."""
    try:
        return _BY_KIND[kind]
    except KeyError:
        raise KeyError(f"kind={kind!r} is not a condition kind; known: {', '.join(KINDS)}") from None


def ref(kind: str) -> str:
    """The paper reference of ``kind``."""
    return entry(kind).ref


def condition_id(kind: str, subject: str = "") -> str:
    """``kind[subject]``, or ``kind`` for a network-wide condition."""
    return f"{kind}[{subject}]" if subject else kind


def _group_ids(group: str, subjects: Iterable[str]) -> list[str]:
    kinds = [c for c in CATALOGUE if c.group == group]
    return [condition_id(c.kind, s) for s in subjects for c in kinds]


def condition_ids(lyapunov: Sequence[str], barriers: Sequence[str], sliding: Sequence[str]) -> list[str]:
    """Every condition id of a model with these functionals, in the full checker's order.

    ``lyapunov`` and ``sliding`` name subsystems with a ``[[lyapunov]]`` / ``[[sliding]]``
    table, ``barriers`` the barriers.  A small gain exists once its functionals do.
    """
    ids = _group_ids("lyapunov", lyapunov)
    if lyapunov:
        ids.append("mclf.small_gain")
    if barriers:
        ids.append("mcbf.small_gain")
    ids += _group_ids("barrier", barriers)
    ids += _group_ids("sliding", sliding)
    return ids


def model_condition_ids(model: Any) -> list[str]:
    """:func:`condition_ids` of a :class:`~certify.model.system.Model` (read from its tables)."""
    return condition_ids([ly.subsystem for ly in model.lyapunov], [bar.name for bar in model.barriers],
                         [sl.subsystem for sl in model.sliding])
