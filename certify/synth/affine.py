"""Margins as affine functions of the free parameters, at fixed feature vectors.

Every margin of DESIGN.md §1 is an expression over the *features* of a history (point
values, integrals) and the model's parameters.  The features of a history do not depend on
a parameter that multiplies them (``c·∫x²``; the feature table pulls constant factors out of
integrals), so at the feature vector ``F_k`` of a fixed counterexample history the margin is
a function ``p ↦ m(p; F_k)`` of the free parameters alone.  When that function is affine —
``V`` linear in its coefficients, linear gains: the common case — each counterexample gives
one linear inequality ``m0(F_k) + ∇m(F_k)·p ≥ 0`` of the LP of :mod:`certify.synth.lp`.

Affinity is decided on the model's own symbolic margins (``margin_expr`` of the checker's
conditions; nothing is re-derived): the gradient in the free parameters must be free of them.
A free parameter that enters a feature's definition (``λ`` in ``∫ e^{λθ} x²``, a delay, a
target inside ``(p − q)²``) changes the features themselves: not supported here.

Small gain (Def. 4(iii), Def. 6(iii)) with linear gains ``ρ_i = ρ̄_i s``, ``γ_ij = γ̄_ij s``
(DESIGN.md §1): with ``ζ > 0`` held fixed, ``ζ_j ρ̃_j − Σ_{i≠j} ζ_i γ̄_ij > 0`` for every ``j``
is linear in the gains and sufficient for item (iii) — a restriction, so an LP that is
infeasible with these rows shows nothing by itself (:mod:`certify.synth.loop` says so).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np
import sympy as sp

from certify.conditions.base import Condition, MarginCondition
from certify.conditions.lyapunov import DSCPCondition
from certify.conditions.small_gain import BarrierSmallGain, LyapunovSmallGain
from certify.errors import UsageError
from certify.model.parts import S
from certify.model.system import Model
from certify.numeric.compile import Evaluator, compile_quantities
from certify.numeric.history import History, evaluate_features

__all__ = ["AffineMargin", "GainRows", "NotAffine", "Rows", "affine_expr", "affine_margin", "gain_rows"]


class NotAffine(UsageError):
    """A selected condition's margin is not affine in the free parameters at fixed features."""


@dataclass(frozen=True)
class Rows:
    """Linear rows ``m0 + D·p ≥ t·w`` (one per history) of one condition."""

    condition: str
    m0: np.ndarray  # (K,)
    D: np.ndarray  # (K, n)
    exact: bool  # each row is a necessary condition of the condition (see AffineMargin.exact)

    def margin(self, p: np.ndarray) -> np.ndarray:
        return self.m0 + self.D @ p

    def weight(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """A positive normaliser independent of ``p``: the margin's size over the box."""
        reach = np.maximum(np.abs(lo), np.abs(hi))
        return 1.0 + np.abs(self.m0) + np.abs(self.D) @ reach


def _feature_symbols(feat: object) -> set[sp.Symbol]:
    out: set[sp.Symbol] = set()
    for f in fields(feat):  # type: ignore[arg-type]
        v = getattr(feat, f.name)
        if isinstance(v, sp.Basic):
            out |= v.free_symbols
    return out


@dataclass(frozen=True)
class AffineMargin:
    """``m(p; F) = m0(F) + Σ_i d_i(F) p_i`` for one margin condition, compiled over its features.

    ``exact``: a violated row is a violation of the condition itself for that ``p`` — the
    margin is the condition's (not the finite fuzz form of Def. 5's limit) and its domain
    (constraint set, region, equilibrium) does not move with the free parameters; ``note``
    says why not otherwise.
    """

    condition: str
    free: tuple[str, ...]
    ev: Evaluator
    exact: bool
    note: str = ""

    @property
    def features(self) -> tuple[sp.Symbol, ...]:
        return self.ev.features

    def rows(self, model: Model, hist: History, *, nodes: int = 6, subdivide: int = 1) -> Rows:
        """The rows of the histories of ``hist`` (features evaluated on ``model``'s states)."""
        F = evaluate_features(model, hist, list(self.features), nodes=nodes, subdivide=subdivide)
        out = self.ev(F)
        D = np.stack([np.asarray(out[f"d{i}"], dtype=float).reshape(-1) for i in range(len(self.free))],
                     axis=1) if self.free else np.zeros((hist.batch, 0))
        m0 = np.broadcast_to(np.asarray(out["m0"], dtype=float), (hist.batch,)).copy()
        return Rows(self.condition, m0, D.reshape(hist.batch, len(self.free)), self.exact)


def _fixed_values(model: Model, free: Sequence[str]) -> dict[sp.Symbol, sp.Expr]:
    syms = {model.parameters[n] for n in free}
    return {s: v for s, v in model.values.items() if s not in syms}


def _gradient(expr: sp.Expr, syms: Sequence[sp.Symbol], what: str) -> tuple[sp.Expr, list[sp.Expr]]:
    """``(m0, [∂m/∂p_i])`` of an expression affine in ``syms``, else :class:`NotAffine`."""
    grads = [sp.diff(expr, s) for s in syms]
    free = set(syms)
    for s, g in zip(syms, grads):
        if g.free_symbols & free:
            g2 = sp.simplify(g)
            if g2.free_symbols & free:
                raise NotAffine(
                    f"{what} is not affine in the free parameters: ∂/∂{s} = {sp.sstr(g2)[:120]} still "
                    f"depends on {sorted(map(str, g2.free_symbols & free))}; parameters entering "
                    "nonlinearly are not supported yet (fix them, or search them on an outer grid: "
                    "--grid NAME=LO:HI:N)")
    m0 = expr.xreplace({s: sp.Integer(0) for s in syms})
    return m0, grads


def affine_margin(model: Model, cond: MarginCondition, free: Sequence[str]) -> AffineMargin:
    """The affine form of ``cond``'s margin (module docstring), or :class:`NotAffine`."""
    m_expr, _ = cond.margin_expr()
    notes = []
    if isinstance(cond, DSCPCondition):
        notes.append("Def. 5 is a limit; its rows are the finite form ε|b_i| − a_i ≥ 0 at a small history")
    return affine_expr(model, cond.id, m_expr, free, tuple(getattr(cond, "constraint_exprs", ())), notes)


def affine_expr(model: Model, label: str, expr: sp.Expr, free: Sequence[str],
                constraint: Sequence[sp.Expr] = (), notes: Sequence[str] = ()) -> AffineMargin:
    """The affine form of any margin expression ``expr`` whose domain is ``{constraint = 0}``."""
    syms = [model.parameters[n] for n in free]
    fixed = _fixed_values(model, free)
    m = sp.sympify(expr).xreplace(fixed)
    feats = model.features.of(m)
    for f in feats:
        used = _feature_symbols(model.features.feature(f)) & set(syms)
        if used:
            raise NotAffine(
                f"{label}: the free parameter(s) {sorted(map(str, used))} enter the feature {f} "
                "itself (its integrand, limits or delay), so the margin at a fixed history is not a "
                "function of them alone; not supported yet (fix them, or search them on an outer "
                "grid: --grid NAME=LO:HI:N)")
    m0, grads = _gradient(m, syms, f"the margin of {label}")
    exprs = {"m0": m0, **{f"d{i}": g for i, g in enumerate(grads)}}
    ev = compile_quantities(exprs, {}, feats)
    notes = list(notes)
    for c in constraint:
        c = sp.sympify(c).xreplace(fixed)
        _, shape = c.as_independent(*model.features.of(c), as_Add=False)
        if shape.free_symbols & set(syms):
            notes.append(f"its constraint set {{{sp.sstr(c)} = 0}} moves with the free parameters")
    where = _domain_dependence(model, syms)
    if where:
        notes.append(f"the {where} depend(s) on the free parameters")
    return AffineMargin(label, tuple(free), ev, not notes, "; ".join(notes))


def _domain_dependence(model: Model, syms: Sequence[sp.Symbol]) -> str:
    """Which parts of every condition's domain read a free parameter (region, x*, Δ)."""
    free = set(syms)
    parts = []
    for sub in model.subsystems:
        exprs = [e for pair in sub.region for e in pair] if sub.region_given else []
        if any(sp.sympify(e).free_symbols & free for e in exprs):
            parts.append(f"region of {sub.name}")
        if any(sp.sympify(e).free_symbols & free for e in sub.equilibrium):
            parts.append(f"equilibrium of {sub.name}")
    if sp.sympify(model.delta).free_symbols & free:
        parts.append("delay bound")
    return ", ".join(parts)


# --------------------------------------------------------------------------- small gain
@dataclass(frozen=True)
class GainRows:
    """Linear gains of one small-gain condition as affine functions of the free parameters.

    ``rho[j] = (c, g)``: ``ρ̃_j(p) = c + g·p`` (``γ_jj`` folded in, DESIGN.md correction 2);
    ``gamma[(i, j)] = (c, g)``: ``γ̄_ij(p)``, ``i ≠ j``.
    """

    condition: str
    labels: tuple[str, ...]
    rho: tuple[tuple[float, np.ndarray], ...]
    gamma: Mapping[tuple[int, int], tuple[float, np.ndarray]]

    @property
    def depends(self) -> bool:
        return any(np.any(g != 0) for _, g in self.rho) or any(np.any(g != 0) for _, g in self.gamma.values())

    def matrices(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(ρ̃, Γ)`` at ``p`` (``Γ[i, j] = γ̄_ij``, zero diagonal)."""
        n = len(self.labels)
        rho = np.array([c + g @ p for c, g in self.rho])
        G = np.zeros((n, n))
        for (i, j), (c, g) in self.gamma.items():
            G[i, j] = c + g @ p
        return rho, G

    def zeta(self, p: np.ndarray) -> np.ndarray:
        """The left Perron vector of ``M = Γ diag(ρ̃)⁻¹`` at ``p`` (all ones if ``ρ̃ ≤ 0`` somewhere):
        the ``ζ`` with the most uniform slack ``ζᵀ(I − M)`` when item (iii) holds there."""
        rho, G = self.matrices(p)
        n = rho.size
        if np.any(rho <= 0) or not np.all(np.isfinite(G)):
            return np.ones(n)
        M = G / rho[None, :]
        w, V = np.linalg.eig(M.T)
        k = int(np.argmax(w.real))
        z = np.abs(V[:, k].real)
        z = z / z.max() if z.max() > 0 else np.ones(n)
        return z + 1e-6

    def rows(self, p: np.ndarray) -> Rows:
        """``ζ_j ρ̃_j(p) − Σ_{i≠j} ζ_i γ̄_ij(p) ≥ t·w_j`` with ``ζ`` fixed at :meth:`zeta` ``(p)``."""
        z = self.zeta(p)
        n, k = len(self.labels), len(p)
        m0, D = np.zeros(n), np.zeros((n, k))
        for j, (c, g) in enumerate(self.rho):
            m0[j] += z[j] * c
            D[j] += z[j] * g
        for (i, j), (c, g) in self.gamma.items():
            m0[j] -= z[i] * c
            D[j] -= z[i] * g
        return Rows(self.condition, m0, D, False)


def _linear_gain(expr: sp.Expr, fixed: Mapping[sp.Symbol, sp.Expr], syms: Sequence[sp.Symbol],
                 what: str) -> tuple[float, np.ndarray]:
    e = sp.expand(sp.sympify(expr).xreplace(dict(fixed)))
    slope = sp.diff(e, S)
    if slope.has(S) or sp.simplify(e - slope * S) != 0:
        raise NotAffine(f"{what} = {sp.sstr(e)} is not linear in s: synthesis with nonlinear gains is "
                        "not supported yet")
    c, g = _gradient(slope, syms, what)
    vals = [float(x) for x in (c, *g)]
    return vals[0], np.array(vals[1:])


def gain_rows(model: Model, cond: Condition, free: Sequence[str]) -> GainRows:
    """The affine gains of ``mclf.small_gain`` / ``mcbf.small_gain`` (:class:`GainRows`)."""
    syms = [model.parameters[n] for n in free]
    fixed = _fixed_values(model, free)
    if isinstance(cond, LyapunovSmallGain):
        labels = [ly.subsystem for ly in model.lyapunov]
        decay = [ly.rho for ly in model.lyapunov]
        coupling = [[ly.gamma.get(j, sp.Integer(0)) for j in labels] for ly in model.lyapunov]
    elif isinstance(cond, BarrierSmallGain):
        labels = [b.name for b in model.barriers]
        decay = [b.eta for b in model.barriers]
        coupling = [[b.chi.get(j, sp.Integer(0)) for j in labels] for b in model.barriers]
    else:  # pragma: no cover - callers pass small-gain conditions only
        raise TypeError(type(cond).__name__)
    rho, gamma = [], {}
    for i, lab in enumerate(labels):
        c, g = _linear_gain(decay[i], fixed, syms, f"{cond.id}: the decay gain of {lab}")
        cd, gd = _linear_gain(coupling[i][i], fixed, syms, f"{cond.id}: γ_{lab}{lab}")
        rho.append((c - cd, g - gd))
        for j in range(len(labels)):
            if j != i and coupling[i][j] != 0:
                gamma[(i, j)] = _linear_gain(coupling[i][j], fixed, syms,
                                             f"{cond.id}: the gain {lab} ← {labels[j]}")
    return GainRows(cond.id, tuple(labels), tuple(rho), gamma)
