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

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from certify.errors import UsageError
from certify.model.system import Model
from certify.numeric.compile import Evaluator, compile_quantities
from certify.numeric.history import History, evaluate_features

__all__ = ["Constraint", "Projection", "project"]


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

    @classmethod
    def build(
        cls, model: Model, exprs: Sequence[sp.Expr], variables: Sequence[sp.Symbol] | None = None
    ) -> Constraint:
        """Compile ``c`` and its Jacobian w.r.t. ``variables`` (default: the current states ``c`` uses)."""
        exprs = tuple(sp.sympify(e) for e in exprs)
        if not exprs:
            raise UsageError("a constraint needs at least one expression")
        states = list(model.state_symbols)
        if variables is None:
            used = set().union(*(model.numeric(e).free_symbols for e in exprs))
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
        J = sp.ImmutableMatrix([[sp.diff(e, v) for v in variables] for e in exprs])
        ev = compile_quantities(
            {"c": sp.ImmutableMatrix([list(exprs)]), "J": J}, model.values, model.features.symbols()
        )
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
) -> Projection:
    """Move ``φ(0)`` of every history onto ``{c = 0}`` by minimum-norm Gauss–Newton.

    Converged means ``‖c‖ ≤ tol · (1 + ‖c(φ_start)‖)`` — relative, because the size
    of ``c`` sets what round-off it can have — *and* a last step ``‖Δx‖ ≤ step_tol·(1 + ‖x‖)``
    (degenerate zeros such as ``c = x⁴`` converge only linearly).  Histories whose Jacobian vanishes or
    that diverge are kept but flagged ``converged = False``; callers must not count
    them as samples of the set.
    """
    if max_iter < 1:
        raise UsageError(f"max_iter={max_iter!r} must be positive")
    ev = constraint.evaluator
    F = _features(model, hist, ev.features, nodes)
    row_of = {s: r for r, s in enumerate(ev.features)}
    x = hist.value_at(0.0).copy()  # (B, n) current state, model order
    cols = constraint.state_index
    rows = [row_of.get(v) for v in constraint.variables]
    for r, j in zip(rows, cols):
        if r is not None:
            F[r] = x[:, j]
    out = ev(F)
    c = out["c"]  # (B, r)
    c0 = np.sqrt((c**2).sum(axis=1))
    thresh = tol * (1.0 + np.where(np.isfinite(c0), c0, 0.0))
    it = 0
    last_step = np.full(hist.batch, np.inf)
    for _ in range(max_iter):
        it += 1
        res = np.sqrt((c**2).sum(axis=1))
        # Small residual alone is not enough: at a degenerate zero (c = x⁴) a tiny |c| leaves
        # x far from the set, and Gauss–Newton only converges linearly there — so also
        # require the last step to be negligible.
        xn = np.sqrt((x[:, list(cols)] ** 2).sum(axis=1))
        done = (res <= thresh) & (last_step <= step_tol * (1.0 + xn))
        active = ~done  # NaN stays active, then fails
        if not active.any():
            break
        J = out["J"]  # (B, r, k)
        if J.ndim == 2:  # r == 1 or k == 1 collapsed by the evaluator
            J = J.reshape(hist.batch, len(constraint.exprs), len(constraint.variables))
        with np.errstate(all="ignore"):
            step = np.einsum("bkr,br->bk", np.linalg.pinv(J, rcond=1e-13), c)
        step[~active] = 0.0
        step[~np.isfinite(step)] = 0.0
        last_step = np.where(active, np.sqrt((step**2).sum(axis=1)), last_step)
        for q, (r, j) in enumerate(zip(rows, cols)):
            x[:, j] -= step[:, q]
            if r is not None:
                F[r] = x[:, j]
        out = ev(F)
        c = out["c"]
    res = np.sqrt((c**2).sum(axis=1))
    xn = np.sqrt((x[:, list(cols)] ** 2).sum(axis=1))
    conv = (res <= thresh) & (last_step <= step_tol * (1.0 + xn))
    points = dict(hist.points)
    points[0.0] = x
    moved = History(hist.edges, hist.left, hist.right, points)
    return Projection(moved, res, conv, it)
