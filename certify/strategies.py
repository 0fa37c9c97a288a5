"""Public hypothesis strategies over a model's histories (``@given(histories(model))``).

Users fuzz their own functionals with these::

    from hypothesis import given
    from certify.strategies import histories, quantities

    @given(histories(model))
    def test_V_nonnegative(h):
        assert quantities(model, h, ["V[s1]"])["V[s1]"][0] >= 0

A drawn :class:`~certify.numeric.history.History` is piecewise constant or piecewise
linear on :func:`~certify.numeric.history.default_edges`, with values from
``st.floats`` inside the box (never NaN), plus — optionally — independent point values
at the feature instants (DESIGN.md §1: point values at distinct instants are
independent of each other and of the integrals).  Values are drawn as offsets from the
equilibrium, so hypothesis shrinks towards the simplest history: the constant
equilibrium, without point values.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from hypothesis import strategies as st

from certify.errors import UsageError
from certify.model.system import Model
from certify.numeric.compile import evaluator
from certify.numeric.history import History, default_edges, evaluate_features, region_box

__all__ = ["equilibrium_history", "histories", "quantities"]

_FAMILIES = ("constant", "piecewise-constant", "piecewise-linear")


def _equilibrium(model: Model) -> np.ndarray:
    return np.array([float(model.numeric(e)) for sub in model.subsystems for e in sub.equilibrium])


def equilibrium_history(model: Model, batch: int = 1, pieces: int = 8) -> History:
    """The constant history at the model's equilibrium (what :func:`histories` shrinks to)."""
    e = default_edges(model, pieces)
    x = np.broadcast_to(_equilibrium(model)[None, :, None], (batch, len(model.states), e.size - 1))
    return History(e, x.copy(), x.copy())


def histories(
    model: Model,
    *,
    box: tuple[Sequence[float], Sequence[float]] | None = None,
    family: str | Sequence[str] | None = None,
    batch: int = 1,
    points: bool = True,
    pieces: int = 8,
) -> st.SearchStrategy[History]:
    """A strategy of :class:`History` batches of size ``batch`` for ``model``.

    ``box`` = ``(lo, hi)`` per state (default: the model's region); ``family`` one or
    several of ``"constant"``, ``"piecewise-constant"``, ``"piecewise-linear"`` (default
    all, shrinking towards ``"constant"``); ``points`` allows independent point values
    at the feature instants; ``pieces`` the uniform grid (refined by the instants).
    """
    if not isinstance(batch, int) or batch < 1:
        raise UsageError(f"batch={batch!r} must be a positive integer")
    fams = list(_FAMILIES) if family is None else [family] if isinstance(family, str) else list(family)
    for f in fams:
        if f not in _FAMILIES:
            raise UsageError(f"family={f!r} must be one of {', '.join(_FAMILIES)}")
    lo, hi = region_box(model) if box is None else (np.asarray(box[0], float), np.asarray(box[1], float))
    n = len(model.states)
    if lo.shape != (n,) or hi.shape != (n,) or np.any(~(lo <= hi)):
        raise UsageError(f"box must be (lo, hi) with {n} finite values each and lo <= hi")
    eq = np.clip(_equilibrium(model), lo, hi)
    edges = default_edges(model, pieces)
    P = edges.size - 1
    instants = [float(t) for t in model.features.instants()]

    def value(j: int) -> st.SearchStrategy[float]:
        # Offsets from the equilibrium shrink to 0, i.e. to the equilibrium.
        return st.floats(float(lo[j] - eq[j]), float(hi[j] - eq[j]), allow_nan=False,
                         allow_infinity=False).map(lambda d, j=j: float(np.clip(eq[j] + d, lo[j], hi[j])))

    def vector() -> st.SearchStrategy[list[float]]:
        return st.tuples(*(value(j) for j in range(n))).map(list)

    @st.composite
    def one(draw) -> History:
        fam = draw(st.sampled_from(fams))
        if fam == "constant":
            v = np.array(draw(vector()))[:, None]
            L = R = np.repeat(v, P, axis=1)
        elif fam == "piecewise-constant":
            L = R = np.array(draw(st.lists(vector(), min_size=P, max_size=P))).T
        else:
            knots = np.array(draw(st.lists(vector(), min_size=P + 1, max_size=P + 1))).T
            L, R = knots[:, :-1], knots[:, 1:]
        pts = {}
        if points:
            for t in instants:
                if draw(st.booleans()):
                    pts[t] = np.array(draw(vector()))[None, :]
        return History(edges, L[None].copy(), R[None].copy(), pts)

    def stack(hs: list[History]) -> History:
        keys = sorted(set().union(*(h.points for h in hs)))
        return History(edges, np.concatenate([h.left for h in hs]),
                       np.concatenate([h.right for h in hs]),
                       {t: np.concatenate([h.value_at(t) for h in hs]) for t in keys})

    if batch == 1:
        return one()
    return st.lists(one(), min_size=batch, max_size=batch).map(stack)


def quantities(model: Model, hist: History, names: Sequence[str], *, nodes: int = 6) -> dict[str, np.ndarray]:
    """Named derived quantities (``V[i]``, ``a[i]``, ``h[k]``, ``U[i]``, …) on ``hist``."""
    ev = evaluator(model, list(names))
    F = evaluate_features(model, hist, ev.features, nodes=nodes)
    return ev(F)
