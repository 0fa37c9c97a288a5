"""What every kind's results share: instance models and names, the re-evaluation budget, drawing units."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np
import sympy as sp

from certify.conditions import catalogue
from certify.conditions.base import (
    CheckSettings,
    ConditionResult,
    stream,
)
from certify.conditions.local.arrays import (
    UNIT_INSTANCES,
    UNIT_SAMPLES,
    trusted_history,
    with_points,
)
from certify.conditions.local.structure import Structure
from certify.model.family import RenameCache, Renamer
from certify.model.system import Model
from certify.numeric.history import sample_histories

#: instances per structure and kind whose float violations are re-evaluated (40-digit
#: re-evaluation costs ~0.1 s each); further ones are reported inconclusive, saying so
MAX_CONFIRM = 20


def block_rng(settings: CheckSettings, st: Structure, what: str, ib: int) -> np.random.Generator:
    return stream(settings.seed, f"local-{what}:{st.kind}:{st.key}", ib)


# --------------------------------------------------------------------------- results helpers
def instance_model(st: Structure, k: int) -> Model:
    """The neighbourhood model with instance ``k``'s per-index parameter values substituted."""
    if not st.params:
        return st.nbhd
    vals = dict(st.nbhd.values)
    for q, sym in enumerate(st.params):
        vals[sym] = sp.Rational(repr(float(st.param_values[k, q])))
    return replace(st.nbhd, values=vals)


def class_key(st: Structure, k: int) -> tuple:
    """Instance ``k``'s class: its per-index parameter values and region box.  Instances of a
    structure with the same key state the same condition up to renaming, so one search (or
    one ray) serves the class."""
    return (tuple(st.param_values[k]) if st.params else (), tuple(st.lo[k]), tuple(st.hi[k]))


class PerClass:
    """A search run once per :func:`class_key` and reused by the other instances of the class;
    subclasses implement ``_run(k, key)``."""

    def __init__(self, st: Structure, settings):
        self.st, self.settings = st, settings
        self.done: dict[tuple, tuple] = {}

    def search(self, k: int):
        key = class_key(self.st, k)
        if key not in self.done:
            self.done[key] = self._run(k, key)
        return self.done[key]

    def _run(self, k: int, key: tuple) -> tuple:  # pragma: no cover - abstract
        raise NotImplementedError


def instance_names(model: Model, st: Structure, k: int) -> dict[str, str]:
    """Representative subsystem and state names → instance ``k``'s."""
    smap: dict[str, str] = {}
    for rep, inst in st.renaming(k).items():
        smap[rep] = inst
        for a, b in zip(model.subsystem(rep).states, model.subsystem(inst).states):
            smap[a] = b
    return smap


def rename_cache(st: Structure):
    """A :class:`~certify.model.family.RenameCache` shared by the renamers of ``st``'s instances.

    Their mappings (:func:`instance_names`) all have the representative's names as keys, which is
    what the cache asks; without one every instance re-derived every rule and shape (the
    labels in the bounds' messages took ~10 s at p = 10⁴)."""
    return RenameCache()


def feature_names(model: Model, st: Structure, k: int, syms: Sequence[sp.Symbol], cache=None) -> list[str]:
    """Feature labels in instance ``k``'s own names (messages; ``cache``: :func:`rename_cache`)."""
    R = Renamer(model.features, instance_names(model, st, k), cache=cache)
    return [str(R.expr(s)) for s in syms]


def rename_cex(cex, model: Model, st: Structure, k: int, cache=None):
    """Counterexample keys in the instance's own names (states and feature labels)."""
    smap = instance_names(model, st, k)
    R = Renamer(model.features, smap, cache=cache)
    feats = {str(s): str(R.expr(s)) for s in st.nbhd.features.symbols()}
    return replace(
        cex,
        states={smap.get(k_, k_): v for k_, v in cex.states.items()},
        points={t: {smap.get(k_, k_): v for k_, v in d.items()} for t, d in cex.points.items()},
        features={feats.get(k_, smap.get(k_, k_)): v for k_, v in cex.features.items()},
        extra={
            **cex.extra,
            "neighbourhood": [smap.get(s, s) for s in st.nbhd.states],
            "note": "states outside the neighbourhood do not enter this margin",
        },
    )


def concat(outs: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {n: np.concatenate([o[n] for o in outs]) for n in outs[0]}


class Budget:
    """At most ``MAX_CONFIRM`` instances of a structure get 40-digit re-evaluations (in index order)."""

    def __init__(self) -> None:
        self.left = MAX_CONFIRM

    def take(self) -> bool:
        if self.left <= 0:
            return False
        self.left -= 1
        return True

    reason = (f"re-evaluation budget of {MAX_CONFIRM} instances spent; this instance's float "
              "violation was not re-evaluated")


def instance_result(st: Structure, kind: str, name: str, k: int, status, n, worst, message, cex=None,
                    evidence=None) -> ConditionResult:
    ev = {**(evidence or {}), "neighbourhood": list(st.slots[k]), "structure": st.representative,
          "checker": "local"}
    return ConditionResult(f"{kind}[{name}]", kind, catalogue.ref(kind), name, status, int(n),
                           None if worst is None or not math.isfinite(worst) else float(worst),
                           message, cex, ev)


def draw_units(st: Structure, settings: CheckSettings, ib: int, sbs: Sequence[int], total: int):
    """Unit-box histories of units ``(ib, sb)``: ``(hist, instance, sample index, units)``.

    ``units`` are ``(generator, rows)`` per unit, for draws that continue a unit's stream.

    Rows are sample-major within a unit, so :func:`sample_histories`' contiguous family
    blocks ("constant", …, "spikes") are spread over every instance of the block.
    """
    i0, i1 = ib * UNIT_INSTANCES, min((ib + 1) * UNIT_INSTANCES, len(st.instances))
    n = len(st.nbhd.states)
    unit = (np.zeros(n), np.ones(n))
    hs, insts, samps, rngs = [], [], [], []
    for sb in sbs:
        s0, s1 = sb * UNIT_SAMPLES, min((sb + 1) * UNIT_SAMPLES, total)
        rng = stream(settings.seed, f"local:{st.kind}:{st.key}", ib, sb)
        hs.append(with_points(sample_histories(st.nbhd, (i1 - i0) * (s1 - s0), rng, box=unit,
                                                edges=st.edges), st.instants))
        insts.append(np.tile(np.arange(i0, i1), s1 - s0))
        samps.append(np.repeat(np.arange(s0, s1), i1 - i0))
        rngs.append((rng, (i1 - i0) * (s1 - s0)))
    if len(hs) == 1:  # one unit (every kind's usual case: ≤ UNIT_SAMPLES samples): no copies
        return hs[0], insts[0], samps[0], rngs
    h = trusted_history(st.edges, np.concatenate([x.left for x in hs]), np.concatenate([x.right for x in hs]),
                        {t: np.concatenate([x.points[t] for x in hs]) for t in hs[0].points})
    return h, np.concatenate(insts), np.concatenate(samps), rngs

