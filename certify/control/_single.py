"""Compiled evaluators called for one history (B = 1): the simulator's every stage.

A simulation evaluates ``f``, ``g``, the controller's terms and the monitors of one
history at every stage.  :class:`~certify.numeric.compile.Evaluator` and
:class:`~certify.numeric.compile.StackedEvaluator` are built for batches: each output
is copied into a buffer one by one and re-sliced per name, which for the robots' 48
dynamics outputs cost several times the compiled code itself.  The wrappers here call
the *same* compiled function with the same arguments (numpy scalars) and place its
flat outputs with one array conversion and one gather per quantity: the same numbers,
bit for bit, with a handful of numpy calls.  Any other batch size goes to the wrapped
evaluator unchanged.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from certify.model.system import Model
from certify.numeric.compile import Evaluator, StackedEvaluator, evaluator, scalar_function

__all__ = ["FlatOutputs", "single_evaluator", "single_stacked"]


def _layout(ev: Evaluator) -> tuple[list[tuple[str, int, int, tuple[int, int] | None]], int]:
    """(name, offset, size, shape) of each output in the compiled function's flat result."""
    out, pos = [], 0
    for name, shape in zip(ev.names, ev.shapes):
        k = 1 if shape is None else shape[0] * shape[1]
        out.append((name, pos, k, shape))
        pos += k
    return out, pos


class _OneHistory:
    """A compiled function at one history ``F (features,)``: its outputs as one ``(total,)``
    array.  The generated code runs on Python floats (:func:`scalar_function`: the numbers
    it gives on numpy scalars, bit for bit); where that raises (numpy would have given inf
    or NaN) or there is no float version, on numpy float64 scalars as :class:`Evaluator`
    calls it for one history."""

    def __init__(self, fn: Any, total: int):
        self.fn, self.total = fn, total
        self.floats = scalar_function(fn)

    def __call__(self, F: np.ndarray) -> np.ndarray:
        if self.floats is not None:
            try:
                arr = np.array(self.floats(*F.tolist()), dtype=float)
            except (ArithmeticError, ValueError, TypeError):
                pass
            else:
                if arr.shape == (self.total,):
                    return arr
        return _flat(self.fn, F, self.total)


def _flat(fn: Any, F: np.ndarray, total: int) -> np.ndarray:
    """The compiled function's outputs at one history ``F (features,)`` as one ``(total,)`` array."""
    with np.errstate(all="ignore"):  # NaN/inf are reported by the consumers, as in Evaluator
        flat = fn(*F)  # numpy scalars, as Evaluator passes them for one history
        arr = np.array(flat, dtype=float)
        if arr.shape != (total,):  # an output that is not a scalar: place it as Evaluator does
            arr = np.empty(total)
            for k, v in enumerate(flat):
                arr[k] = np.asarray(v, dtype=float).reshape(-1)[0]
    return arr


class FlatOutputs:
    """``ev``'s compiled outputs at one history as one flat array, and where each name's are.

    ``offsets[name]`` is ``(start, size)``: a matrix output's ``size`` values row by row.
    """

    def __init__(self, ev: Evaluator):
        layout, self.total = _layout(ev)
        self.offsets = {name: (pos, k) for name, pos, k, _ in layout}
        self.n_features = len(ev.features)
        self._one = _OneHistory(ev.compiled, self.total)

    def __call__(self, F: np.ndarray) -> np.ndarray:
        """``F (features,)`` float64 → ``(total,)``."""
        return self._one(F)


def single_evaluator(ev: Evaluator) -> Callable[[np.ndarray], dict[str, np.ndarray]]:
    """``ev`` as a call on ``F (features, B)``, lean for ``B = 1`` (same outputs, same bits)."""
    layout, total = _layout(ev)
    one = _OneHistory(ev.compiled, total)
    views = []
    for name, pos, k, shape in layout:
        if shape is None:
            views.append((name, slice(pos, pos + 1), None))
        elif k == 0:
            views.append((name, None, shape))
        elif 1 in shape:
            views.append((name, slice(pos, pos + k), (1, k)))
        else:
            views.append((name, slice(pos, pos + k), (1, *shape)))

    def call(F: np.ndarray) -> dict[str, np.ndarray]:
        if F.ndim != 2 or F.shape[1] != 1 or F.shape[0] != len(ev.features) or F.dtype != np.float64:
            return ev(F)
        arr = one(F[:, 0])
        out: dict[str, np.ndarray] = {}
        for name, sl, shape in views:
            if sl is None:
                r, c = shape  # type: ignore[misc]
                out[name] = np.zeros((1, r if c == 1 else c) if 1 in (r, c) else (1, r, c))
            elif shape is None:
                out[name] = arr[sl]
            else:
                out[name] = arr[sl].reshape(shape)
        return out

    return call


def single_stacked(model: Model, stacked: StackedEvaluator,
                   blocks: Sequence[tuple[Sequence[str], Sequence[str]]],
                   rows: np.ndarray | None = None) -> Callable[[np.ndarray], dict[str, np.ndarray]]:
    """``stacked`` (built from ``blocks``) as a call on the source ``src (rows, B)``, lean for ``B = 1``.

    ``rows``: as for :meth:`StackedEvaluator.bind` (``None``: ``src`` is ``F`` itself).
    Only a stacked evaluator without stacked groups (every object alike fewer than
    ``min_group`` others, e.g. the robots) has a lean path: then every quantity comes
    from the model's per-name evaluator of the blocks' names — the same cached, compiled
    code :class:`StackedEvaluator` calls.  Otherwise, and for ``B ≠ 1``, the stacked
    evaluator is called as it is.
    """
    nf = len(stacked.features)
    # without rows: src is F itself, and the stacked evaluator's own call checks its shape
    bound = stacked if rows is None else stacked.bind(rows)
    rows = np.arange(nf) if rows is None else np.asarray(rows, dtype=np.intp)
    checked = bound is stacked
    if stacked.groups:
        return bound
    names = [f"{q}[{o}]" for qs, objs in blocks for o in objs for q in qs]
    ev = evaluator(model, names)
    pos = {s: k for k, s in enumerate(stacked.features)}
    idx = rows[[pos[s] for s in ev.features]] if ev.features else rows[:0]
    layout, total = _layout(ev)
    sel = {q: np.empty(w, dtype=np.intp) for q, w in stacked.width.items()}
    for name, off, k, _ in layout:
        q, o = name[: name.index("[")], name[name.index("[") + 1 : -1]
        sel[q][stacked.columns[q][o]] = np.arange(off, off + k)
    gathers = tuple(sel.items())
    one = _OneHistory(ev.compiled, total)

    def call(src: np.ndarray) -> dict[str, np.ndarray]:
        """``src (rows, B)``, or one history's ``(rows,)``."""
        if src.ndim == 1:
            arr = one(src[idx])
        elif src.ndim != 2 or src.shape[1] != 1 or (checked and src.shape[0] != nf):
            return bound(src)
        else:
            arr = one(src[idx, 0])
        return {q: arr[s][None, :] for q, s in gathers}

    def flat(src1: np.ndarray) -> np.ndarray:
        """One history's flat outputs from its source ``(rows,)``; ``flat.columns[q]`` are
        quantity ``q``'s positions in them (what ``call`` gathers)."""
        return one(src1[idx])

    ident = bool(np.array_equal(idx, np.arange(len(idx))))
    pick = idx.tolist()

    def floats(src1: list) -> list | None:
        """``flat``'s outputs as Python floats from the source as a list of floats, or
        None where the float code cannot give them (``flat`` then: numpy's inf or NaN)."""
        fn = one.floats
        if fn is None:
            return None
        try:
            out = fn(*(src1 if ident and len(src1) == len(pick) else [src1[i] for i in pick]))
        except (ArithmeticError, ValueError, TypeError):
            return None
        return out if len(out) == total else None  # (a constant output may be a Python int)

    flat.columns = dict(sel)  # type: ignore[attr-defined]
    flat.floats = floats  # type: ignore[attr-defined]
    call.flat = flat  # type: ignore[attr-defined]
    return call
