"""Projection of history samples onto a constraint set ``{φ : c(φ) = 0}``.

Why: with unbounded inputs, eq. (5) (and eq. (8)) bites only where ``b_i = L_{g_i}V_i1 = 0``
(resp. ``L_{g_i}B_1 = 0``), and Thm. 3's boundary condition (16) lives on ``∂S = {h = 0}``.
Random histories never land on such sets, so samples are moved onto them.

How: Gauss–Newton on the *current-state* coordinates ``x = φ(0)`` only, the rest of the
history left free (fixed).  Moving ``φ(0)`` alone is legitimate for piecewise-continuous
histories: the point value at ``θ = 0`` is independent of the integrals and of the
point values at other instants (DESIGN.md §1, "features"), so the projected history
is stored as a point value at ``θ = 0`` (``History.points[0.0]``) and every other
feature keeps its value.  Each step is the minimum-norm step ``Δx = −J⁺ c`` with
``J = ∂c/∂x`` obtained by sympy differentiation of the *derived* constraint
expression (never re-derived numerically) and compiled with
:func:`~certify.numeric.compile.compile_quantities`.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy as sp

from certify.errors import UsageError
from certify.model.system import Model
from certify.numeric.compile import Evaluator, compile_lazily
from certify.numeric.history import History, evaluate_features

__all__ = ["Constraint", "Projection", "project"]

#: ``Constraint.build`` results per (model, expressions, variables): compiling ``c`` and its
#: Jacobian is by far the most expensive part of a projection, and conditions project onto
#: the same sets (``h_k = d``, ``{b_i = 0}``) many times per check.  Keyed by ``id(model)``
#: with a weak reference to tell a recycled id from the same model (models are immutable).
_BUILT: dict[tuple[Any, ...], tuple[weakref.ref, Constraint]] = {}


#: see :func:`project`: a row whose residual does not halve in this many steps is stuck
STALL_WINDOW = 10


def _substituted(model: Model, e: sp.Expr) -> sp.Expr:
    """``model.numeric(e)`` by repeated ``xreplace`` (dict ``subs`` was most of a build)."""
    for _ in range(8):  # parameter values may refer to other parameters
        new = e.xreplace(model.values)
        if new == e:
            break
        e = new
    return e


@dataclass(frozen=True, eq=False)
class Constraint:
    """A vector constraint ``c(φ) = 0`` over features, moved along current-state symbols.

    Build with :meth:`Constraint.build`; ``exprs`` are sympy expressions over feature
    symbols and parameters (parameter values are substituted when compiling).
    """

    exprs: tuple[sp.Expr, ...]
    variables: tuple[sp.Symbol, ...]
    evaluator: Evaluator = field(repr=False)
    state_index: tuple[int, ...]  # model-order index of each variable

    @staticmethod
    def reachable(model: Model, exprs: Sequence[sp.Expr]) -> bool:
        """Whether projection can move a history onto ``{exprs = 0}``: it moves the current
        states only, so some expression must read one (else :meth:`build` refuses)."""
        states = set(model.state_symbols)
        return any(_substituted(model, sp.sympify(e)).free_symbols & states for e in exprs)

    @classmethod
    def build(
        cls, model: Model, exprs: Sequence[sp.Expr], variables: Sequence[sp.Symbol] | None = None
    ) -> Constraint:
        """Compile ``c`` and its Jacobian w.r.t. ``variables`` (default: the current states ``c`` uses).

        Cached per model and expressions (the result is immutable)."""
        exprs = tuple(sp.sympify(e) for e in exprs)
        if not exprs:
            raise UsageError("a constraint needs at least one expression")
        key = (id(model), exprs, None if variables is None else tuple(variables))
        hit = _BUILT.get(key)
        if hit is not None and hit[0]() is model:
            return hit[1]
        built = cls._build(model, exprs, variables)
        _BUILT[key] = (weakref.ref(model), built)
        return built

    @classmethod
    def _build(cls, model: Model, exprs: tuple[sp.Expr, ...], variables: Sequence[sp.Symbol] | None
               ) -> Constraint:
        states = list(model.state_symbols)
        if variables is None:
            used = set().union(*(_substituted(model, e).free_symbols for e in exprs))
            variables = [s for s in states if s in used]
        variables = tuple(variables)
        bad = [str(v) for v in variables if v not in states]
        if bad:
            raise UsageError(f"variables {bad} are not current-state symbols of {model.name!r}")
        if not variables:
            raise UsageError(
                "the constraint does not depend on any current state after substituting "
                "parameters; nothing can be projected (is it identically zero or constant?)"
            )
        # keyed by the constraint itself: a cached compilation skips differentiating it
        ev = compile_lazily(
            "constraint", [list(exprs), list(variables)],
            lambda: {"c": sp.ImmutableMatrix([list(exprs)]),
                     "J": sp.ImmutableMatrix([[sp.diff(e, v) for v in variables] for e in exprs])},
            model.values, model.features.symbols())
        return cls(exprs, variables, ev, tuple(states.index(v) for v in variables))


@dataclass(frozen=True, eq=False)
class Projection:
    """Result of :func:`project`: the moved histories and how well each converged."""

    history: History
    residual: np.ndarray  # (B,) ‖c‖₂ at the end
    converged: np.ndarray  # (B,) bool
    iterations: int


def _features(model: Model, hist: History, syms, nodes: int) -> np.ndarray:
    return evaluate_features(model, hist, list(syms), nodes=nodes)


def project(
    model: Model,
    constraint: Constraint,
    hist: History,
    *,
    max_iter: int = 300,
    tol: float = 1e-13,
    step_tol: float = 1e-12,
    nodes: int = 6,
    targets: np.ndarray | None = None,
    box: tuple[np.ndarray, np.ndarray] | None = None,
    max_step: float | None = None,
) -> Projection:
    """Move ``φ(0)`` of every history onto ``{c = 0}`` by minimum-norm Gauss–Newton.

    ``targets`` ``(B, r)`` (or anything broadcasting to it) solves ``c(φ) = target``
    instead — e.g. ``h = d`` at log-spaced distances ``d`` from ``∂S``.  ``box``
    (``(lo, hi)``, model order) clips the moved current state after every step;
    ``max_step`` caps the length of a step (far from the set, or at a nearly singular
    ``J``, a full Gauss–Newton step can leave the region).

    Converged means ``‖c‖ ≤ tol · (1 + ‖c(φ_start)‖)`` — relative, because the size
    of ``c`` sets what round-off it can have — *and* a last step ``‖Δx‖ ≤ step_tol·(1 + ‖x‖)``
    (degenerate zeros such as ``c = x⁴`` converge only linearly).  Histories whose Jacobian vanishes or
    that diverge are kept but flagged ``converged = False``; callers must not count
    them as samples of the set.
    """
    if max_iter < 1:
        raise UsageError(f"max_iter={max_iter!r} must be positive")
    if max_step is not None and not max_step > 0:
        raise UsageError(f"max_step={max_step!r} must be positive")
    ev = constraint.evaluator
    R = len(constraint.exprs)
    tgt = None
    if targets is not None:
        tgt = np.broadcast_to(np.asarray(targets, dtype=float), (hist.batch, R))
        if not np.all(np.isfinite(tgt)):
            raise UsageError("targets must be finite")
    lo_hi = None
    if box is not None:
        lo_hi = (np.asarray(box[0], dtype=float)[list(constraint.state_index)],
                 np.asarray(box[1], dtype=float)[list(constraint.state_index)])

    K = len(constraint.variables)

    def evaluate(Fsub: np.ndarray, sel: np.ndarray | slice) -> tuple[np.ndarray, np.ndarray]:
        """``(c − target, J)`` on the rows ``sel`` (features ``Fsub`` of those rows)."""
        out = ev(Fsub)
        nb = Fsub.shape[1]
        cc = np.broadcast_to(np.asarray(out["c"], dtype=float).reshape(-1, R), (nb, R))
        JJ = np.broadcast_to(np.asarray(out["J"], dtype=float).reshape(-1, R, K), (nb, R, K))
        return (cc if tgt is None else cc - tgt[sel]), JJ

    F = _features(model, hist, ev.features, nodes)
    row_of = {s: r for r, s in enumerate(ev.features)}
    x = hist.value_at(0.0).copy()  # (B, n) current state, model order
    cols = constraint.state_index
    rows = [row_of.get(v) for v in constraint.variables]
    for r, j in zip(rows, cols):
        if r is not None:
            F[r] = x[:, j]
    c, J = evaluate(F, slice(None))  # (B, r), (B, r, k)
    c, J = c.copy(), J.copy()
    c0 = np.sqrt((c**2).sum(axis=1))
    thresh = tol * (1.0 + np.where(np.isfinite(c0), c0, 0.0))
    it = 0
    cl = list(cols)
    # Rows leave for good once done (their c, J and last step no longer change) or stuck, so
    # every step works on the active rows only, kept packed in ascending row order (``act``):
    # on sets with few roots most rows stall early, and gathering them out of and back into
    # full-batch arrays every step was most of a projection.  Each row's arithmetic is the
    # same whichever other rows are active; the evaluator sees the same rows in the same order.
    act = np.arange(hist.batch)
    xa = x[:, cl].copy()  # (A, k) the moved coordinates of the active rows
    Fa, ca, Ja, tha = F, c, J, thresh
    last_step = np.full(hist.batch, np.inf)
    la = last_step.copy()
    # rows that cannot move any more (zero Jacobian, or pinned by the box) and are not on the
    # set: they would only repeat the same step until max_iter; they end unconverged
    sa = np.zeros(hist.batch, dtype=bool)
    # ... and rows that make no progress: every STALL_WINDOW steps a row's residual must at
    # least halve (a simple root converges quadratically, even c = x⁴ shrinks by 0.32 per
    # step), else it is stuck — e.g. on a function with no root (U > 0) GN settles at its minimum
    ka = np.full(hist.batch, np.inf)

    def release(leave: np.ndarray) -> None:
        """Write the leaving rows' final state back into the full-batch arrays."""
        rows_out = act[leave]
        x[np.ix_(rows_out, cl)] = xa[leave]
        c[rows_out], J[rows_out] = ca[leave], Ja[leave]
        last_step[rows_out] = la[leave]

    for _ in range(max_iter):
        it += 1
        with np.errstate(over="ignore", invalid="ignore"):
            res = np.sqrt((ca ** 2).sum(axis=1))
            xn = np.sqrt((xa ** 2).sum(axis=1))
        if it % STALL_WINDOW == 1:
            with np.errstate(invalid="ignore"):
                sa |= ~(res <= 0.5 * ka) & np.isfinite(ka) & (res > tha)
            ka = res
        # Small residual alone is not enough: at a degenerate zero (c = x⁴) a tiny |c| leaves
        # x far from the set, and Gauss–Newton only converges linearly there — so also
        # require the last step to be negligible.
        done = (res <= tha) & (la <= step_tol * (1.0 + xn))
        keep = ~done & ~sa  # NaN stays active, then fails
        if not keep.all():
            release(~keep)
            act, xa, ca, Ja, tha, la, sa, ka = (v[keep] for v in (act, xa, ca, Ja, tha, la, sa, ka))
            Fa = Fa[:, keep]
        if not act.size:
            break
        # rows with a non-finite c or J cannot step (and would break the SVD): they stay put
        # (a zero step: they end stuck below)
        fin = np.isfinite(ca).all(axis=1) & np.isfinite(Ja).all(axis=(1, 2))
        whole = bool(fin.all())
        step = _min_norm_step(Ja if whole else Ja[fin], ca if whole else ca[fin], R, K)
        step[~np.isfinite(step)] = 0.0
        if max_step is not None:
            norm = np.sqrt((step**2).sum(axis=1, keepdims=True))
            step = np.where(norm > max_step, step * (max_step / np.maximum(norm, 1e-300)), step)
        before = xa if whole else xa[fin]
        after = before - step
        if lo_hi is not None:
            after = np.clip(after, *lo_hi)
        with np.errstate(over="ignore", invalid="ignore"):
            proposed = np.sqrt((step**2).sum(axis=1))
            taken = np.sqrt(((after - before) ** 2).sum(axis=1))
        # convergence needs the Gauss–Newton step itself to be negligible — a step the box
        # clipped to nothing is not convergence; such rows are stuck and end unconverged
        if whole:
            xa = after
            la = proposed
            sa = sa | (taken == 0.0)
        else:
            xa[fin] = after
            la[~fin] = 0.0
            sa[~fin] = True
            la[fin] = proposed
            sa[fin] |= taken == 0.0
        Fm = Fa if whole else Fa[:, fin]  # (a fancy index copies)
        for r, jj in zip(rows, range(K)):
            if r is not None:
                Fm[r] = after[:, jj]
        # re-evaluate only the rows that moved (the others keep their c and J)
        if after.shape[0]:
            cn, Jn = evaluate(Fm, act if whole else act[fin])
            if whole:
                Fa, ca, Ja = Fm, np.array(cn), np.array(Jn)
            else:
                Fa[:, fin] = Fm
                ca[fin], Ja[fin] = cn, Jn
    release(np.ones(act.size, dtype=bool))
    with np.errstate(over="ignore", invalid="ignore"):  # diverged rows: inf/NaN, not converged
        res = np.sqrt((c**2).sum(axis=1))
        xn = np.sqrt((x[:, list(cols)] ** 2).sum(axis=1))
    conv = (res <= thresh) & (last_step <= step_tol * (1.0 + xn))
    points = dict(hist.points)
    points[0.0] = x
    moved = History(hist.edges, hist.left, hist.right, points)
    return Projection(moved, res, conv, it)


def _min_norm_step(Ja: np.ndarray, ca: np.ndarray, R: int, K: int) -> np.ndarray:
    """The minimum-norm Gauss–Newton step ``J⁺c`` of every row, ``(A, k)``."""
    step = np.zeros((Ja.shape[0], K))
    with np.errstate(all="ignore"):
        if R == 1:  # pinv of a row g is gᵀ/|g|² (the rcond cut-off only removes g = 0)
            g = Ja[:, 0, :]
            nn = (g * g).sum(axis=1)
            return np.where((nn > 0)[:, None], g * (ca[:, 0] / np.where(nn > 0, nn, 1.0))[:, None], 0.0)
        if R == 2 and K >= 2:
            # two constraints (U = 0 = h_j): the same minimum-norm step with the 2×2
            # Gram matrix solved in closed form — batched LAPACK on 2×2 blocks was most
            # of a projection's time
            g0, g1 = Ja[:, 0, :], Ja[:, 1, :]
            a, b, d = (g0 * g0).sum(axis=1), (g0 * g1).sum(axis=1), (g1 * g1).sum(axis=1)
            gn = np.maximum(np.maximum(np.abs(a), np.abs(b)), np.abs(d))
            det = a * d - b * b
            safe = np.where(gn > 0, gn, 1.0)
            good = np.isfinite(det) & (np.abs(det / safe / safe) > 1e-12) & (gn > 0)
            gi = np.nonzero(good)[0]
            if gi.size:
                c0, c1, dg = ca[gi, 0], ca[gi, 1], det[gi]
                y0 = (d[gi] * c0 - b[gi] * c1) / dg
                y1 = (a[gi] * c1 - b[gi] * c0) / dg
                step[gi] = g0[gi] * y0[:, None] + g1[gi] * y1[:, None]
            bi = np.nonzero(~good)[0]
            if bi.size:
                step[bi] = np.einsum("bkr,br->bk", np.linalg.pinv(Ja[bi], rcond=1e-13), ca[bi])
            return step
        if R <= K:
            # full row rank: the minimum-norm step Jᵀ(JJᵀ)⁻¹c (= J⁺c) by a batched solve;
            # rows where JJᵀ is near singular (relative to its size) fall back to pinv
            G = np.einsum("brk,bsk->brs", Ja, Ja)
            gn = np.abs(G).max(axis=(1, 2))
            det = np.linalg.det(G / np.where(gn > 0, gn, 1.0)[:, None, None])
            good = np.isfinite(det) & (np.abs(det) > 1e-12) & (gn > 0)
            gi = np.nonzero(good)[0]
            if gi.size:
                y = np.linalg.solve(G[gi], ca[gi][:, :, None])[:, :, 0]
                step[gi] = np.einsum("brk,br->bk", Ja[gi], y)
            bi = np.nonzero(~good)[0]
            if bi.size:
                step[bi] = np.einsum("bkr,br->bk", np.linalg.pinv(Ja[bi], rcond=1e-13), ca[bi])
            return step
        return np.einsum("bkr,br->bk", np.linalg.pinv(Ja, rcond=1e-13), ca)
