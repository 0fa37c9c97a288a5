"""What the paper's three theorems get from a checked model: one verdict per theorem.

Each theorem needs a set of condition kinds, read from the condition catalogue
(:data:`certify.conditions.catalogue.CATALOGUE`) by the paper reference of the kind, so a
kind added to the catalogue under one of these references joins its theorem without an
edit here:

* **Theorem 1** (stabilization by the universal formula (6)): Def. 4(i)–(iii) (the MCLFs)
  and Def. 5 (the DSCP).
* **Theorem 2** (forward invariance of Int(S) under a controller in K_i, e.g. the QP (11)):
  Def. 6(i)–(iii) (the MCBFs).
* **Theorem 3** (reach-avoid by the sliding-mode law (15)): (16), (17) and G_i ≠ 0, and —
  Section IV.B's standing "let the MCLFs be V_i and the MCBFs be B_i" — Def. 4 and Def. 6
  (not Def. 5: (15) does not use the universal formula).

The rules (:func:`theorem_verdict`), over the conditions a theorem needs:

=====================================  ========================
the conditions                         verdict
=====================================  ========================
none in the model (no such functional)  ``not applicable``
any falsified                          ``not supported``
none falsified, any inconclusive       ``undecided``
  (or a needed kind has no condition)
all proved                             ``supported (proved)``
all proved or passed, some passed      ``supported on samples``
=====================================  ========================

"supported" is never stronger than its weakest condition: a single *passed* makes the
theorem's support rest on samples (DESIGN.md §2), however many others are proved.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from certify.conditions.catalogue import CATALOGUE

__all__ = ["THEOREMS", "VERDICTS", "Theorem", "TheoremVerdict", "theorem_verdict", "theorem_verdicts",
           "verdict_of"]

PROVED, SAMPLES, NOT, UNDECIDED, NA = ("supported (proved)", "supported on samples", "not supported",
                                       "undecided", "not applicable")
#: every verdict word, strongest support first
VERDICTS: tuple[str, ...] = (PROVED, SAMPLES, UNDECIDED, NOT, NA)


def _kinds(*prefixes: str) -> tuple[str, ...]:
    """The catalogue's kinds whose paper reference starts with one of ``prefixes``."""
    return tuple(c.kind for c in CATALOGUE if c.ref.startswith(prefixes))


@dataclass(frozen=True)
class Theorem:
    """One result of the paper and the condition kinds its hypotheses are."""

    name: str
    #: anchor on the page (``#thm-1``)
    key: str
    claim: str
    #: the theorem's own hypotheses
    kinds: tuple[str, ...]
    #: kinds it takes from the other theorems' settings (Theorem 3: the MCLFs and MCBFs)
    assumes: tuple[str, ...] = ()
    #: what the theorem needs that is not a catalogued condition (said on the page)
    unchecked: str = ""

    @property
    def hypotheses(self) -> str:
        """The hypotheses in the paper's words, e.g. ``Def. 4(i); Def. 4(ii), eq. (5); …``."""
        refs = {c.kind: c.ref for c in CATALOGUE}
        return "; ".join(refs[k] for k in self.kinds + self.assumes)


THEOREMS: tuple[Theorem, ...] = (
    Theorem("Theorem 1", "thm-1", "the closed loop under the universal formula (6) is GAS",
            _kinds("Def. 4", "Def. 5"),
            unchecked="(6) itself is computed, not checked: its continuity at φ = 0 is what Def. 5 is for"),
    Theorem("Theorem 2", "thm-2", "Int(S) is forward invariant under a Lipschitz controller in K_i "
            "(e.g. the QP (11))", _kinds("Def. 6"),
            unchecked="that the QP (11) is feasible and Lipschitz along the run is not a checked "
                      "condition (the closed-loop runs below show its status)"),
    Theorem("Theorem 3", "thm-3", "the sliding-mode law (15) stabilizes and keeps the state safe",
            _kinds("Thm. 3"), assumes=_kinds("Def. 4", "Def. 6"),
            unchecked="ϖ_i small enough and K_i > 0 are the model's choices, not checked"),
)


@dataclass(frozen=True)
class TheoremVerdict:
    """The verdict on one theorem with the conditions it rests on (ids in model order)."""

    theorem: Theorem
    verdict: str
    counts: dict[str, int]
    falsified: tuple[str, ...] = ()
    inconclusive: tuple[str, ...] = ()
    #: needed kinds with no condition in the model
    missing: tuple[str, ...] = ()
    #: of ``falsified`` and ``inconclusive``: those from ``theorem.assumes``
    from_assumed: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        return {"theorem": self.theorem.name, "claim": self.theorem.claim,
                "hypotheses": self.theorem.hypotheses, "verdict": self.verdict,
                "counts": dict(self.counts), "falsified": list(self.falsified),
                "inconclusive": list(self.inconclusive), "missing_kinds": list(self.missing),
                "from_assumed": list(self.from_assumed)}


def verdict_of(statuses: Iterable[str], missing: bool = False) -> str:
    """The rule of the module docstring on a theorem's condition statuses."""
    st = list(statuses)
    if not st:
        return NA
    if "falsified" in st:
        return NOT
    if missing or "inconclusive" in st:
        return UNDECIDED
    if all(s == "proved" for s in st):
        return PROVED
    return SAMPLES


def theorem_verdict(theorem: Theorem, conditions: Sequence[Any]) -> TheoremVerdict:
    """The verdict on ``theorem`` from a check's conditions (``.id``, ``.kind``, ``.status``).

    A theorem none of whose own kinds has a condition is ``not applicable`` (the model
    has no such functional), whatever its assumed kinds say.
    """
    own = [c for c in conditions if c.kind in theorem.kinds]
    if not own:
        return TheoremVerdict(theorem, NA, {})
    assumed = [c for c in conditions if c.kind in theorem.assumes]
    mine = own + assumed
    present = {c.kind for c in mine}
    missing = tuple(k for k in theorem.kinds + theorem.assumes if k not in present)
    counts: dict[str, int] = {}
    for c in mine:
        counts[c.status] = counts.get(c.status, 0) + 1
    order = {id(c): k for k, c in enumerate(conditions)}
    mine.sort(key=lambda c: order[id(c)])
    fals = tuple(c.id for c in mine if c.status == "falsified")
    inc = tuple(c.id for c in mine if c.status == "inconclusive")
    ass = {c.id for c in assumed}
    return TheoremVerdict(theorem, verdict_of([c.status for c in mine], bool(missing)), counts, fals, inc,
                          missing, tuple(i for i in fals + inc if i in ass))


def theorem_verdicts(conditions: Sequence[Any]) -> list[TheoremVerdict]:
    """:func:`theorem_verdict` of every theorem of :data:`THEOREMS`, in the paper's order."""
    return [theorem_verdict(t, conditions) for t in THEOREMS]
