"""Functional calculus: Lie derivatives, invariant derivatives D⁺ and the derived
quantities every condition and controller uses (computed once per model).

D⁺ of history terms (DESIGN.md §1, Leibniz rule), for ``I = ∫_a^b q(φ(θ), θ) dθ``:

    D⁺I = q(φ(b), b) − q(φ(a), a) − ∫_a^b ∂q/∂θ (φ(θ), θ) dθ,

which for ``q = w(θ) q̃(φ(θ))`` is the table's ``w(b)q̃(φ(b)) − w(a)q̃(φ(a)) − ∫ w' q̃``;
for ``∫_{-τ}^0 ∫_s^0 q dθ ds`` it is ``τ q(φ(0)) − ∫_{-τ}^0 q dθ``; a smooth
``F(I_1, …, I_k)`` follows the chain rule.  ``D⁺V1 = ∂V1/∂x · (f + g u)``.

Corrections of the paper adopted here (DESIGN.md §1): (2) the sum in (5) runs over
all ``j`` and a ``γ_ii`` is kept in ``a_i`` (the small-gain check folds it into
``ρ_i``); (5) the QP constraint of (11) uses ``b_k = η(h_k) − Σ_j χ_kj(h_j) −
L_f B_k1 − D⁺B_k2``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import sympy as sp

from certify.model.features import (
    THETA,
    DelayFeature,
    DoubleIntegralFeature,
    FeatureTable,
    IntegralFeature,
    StateFeature,
)
from certify.model.parts import VSYM, S, barrier_symbol

if TYPE_CHECKING:  # for annotations only: Model.derived calls derive, so system imports this module
    from certify.model.system import Model

__all__ = ["BarrierTerms", "Derived", "LyapunovTerms", "SlidingTerms", "derive", "derive_all", "dplus",
           "lyapunov_terms"]


def dplus(expr: sp.Expr, features: FeatureTable) -> sp.Expr:
    """Invariant derivative D⁺ of a functional built from integral features (chain rule)."""
    out = sp.Integer(0)
    for sym in features.of(expr):
        feat = features.feature(sym)
        d = sp.diff(expr, sym)
        if d == 0:
            continue
        out += d * _dplus_feature(feat, features)
    return out


def _at(q: sp.Expr, instant: sp.Expr, features: FeatureTable) -> sp.Expr:
    """``q(φ(instant), instant)``: state symbols become point features at ``instant``."""
    # over q's own symbols, not every state of the model: free_symbols per state made deriving
    # a network O(N²) (≈ 0.18 s per subsystem at N = 10⁴).  In table order, not set order: the
    # point features are interned here, and their order in the table is their order in every
    # document, so it must not depend on the hash seed.
    subs = {}
    for sym in features.of(q):
        feat = features.feature(sym)
        if isinstance(feat, StateFeature):
            subs[sym] = features.point(feat.state, instant)
    subs[THETA] = instant
    return q.xreplace(subs)


def _dplus_feature(feat, features: FeatureTable) -> sp.Expr:
    if isinstance(feat, IntegralFeature):
        q, a, b = feat.integrand, feat.a, feat.b
        return (_at(q, b, features) - _at(q, a, features)
                - features.integral(sp.diff(q, THETA), a, b))
    if isinstance(feat, DoubleIntegralFeature):
        q, tau = feat.integrand, feat.tau
        return tau * _at(q, sp.Integer(0), features) - features.integral(q, -tau, sp.Integer(0))
    kind = "a current state" if isinstance(feat, StateFeature) else "a point value"
    assert isinstance(feat, StateFeature | DelayFeature)
    raise ValueError(f"{feat.label()} is {kind}; it has no invariant derivative")


def _grad(expr: sp.Expr, syms) -> sp.ImmutableMatrix:
    return _grad_of(expr, tuple(syms))


@lru_cache(maxsize=4096)
def _grad_of(expr: sp.Expr, syms: tuple[sp.Symbol, ...]) -> sp.ImmutableMatrix:
    # Memoised: derive_all differentiates each V_i1 and B_k1 twice (for L_f, L_g and again
    # for the sliding surface's H_i), and each sympy diff here costs milliseconds.
    return sp.ImmutableMatrix([[sp.diff(expr, s) for s in syms]])


@dataclass(frozen=True)
class LyapunovTerms:
    """Terms of eq. (5) for subsystem ``i``: ``a_i + b_i u < 0`` is required on ``{b_i = 0}``."""

    subsystem: str
    V: sp.Expr
    V1: sp.Expr
    V2: sp.Expr
    LfV1: sp.Expr
    LgV1: sp.ImmutableMatrix  # 1 × m_i  (b_i of Theorem 1)
    DV2: sp.Expr
    rho: sp.Expr  # ρ_i(V_i)
    gamma_sum: sp.Expr  # Σ_j γ_ij(V_j)
    a: sp.Expr  # 𝔞_i = L_f V1 + D⁺V2 + ρ_i(V_i) − Σ_j γ_ij(V_j)

    @property
    def b(self) -> sp.ImmutableMatrix:
        return self.LgV1

    @property
    def scale(self) -> sp.Expr:
        """Size of the terms of (5), for the relative tolerance of DESIGN.md §1 item 11."""
        return sp.Abs(self.LfV1) + sp.Abs(self.DV2) + sp.Abs(self.rho) + sp.Abs(self.gamma_sum)


@dataclass(frozen=True)
class BarrierTerms:
    """Terms of eq. (8) for barrier ``k`` (input of subsystem ``i``) and the QP row of (11)."""

    name: str
    subsystem: str
    h: sp.Expr
    B: sp.Expr
    B1: sp.Expr
    B2: sp.Expr
    LfB1: sp.Expr  # Σ_j ∂B1/∂x_j f_j
    LgB1: sp.ImmutableMatrix  # 1 × m_i: A_k of (11)
    DB2: sp.Expr
    eta: sp.Expr  # η_k(h_k)
    chi_sum: sp.Expr  # Σ_j χ_kj(h_j)
    rhs: sp.Expr  # η_k(h_k) − Σ_j χ_kj(h_j)
    qp_b: sp.Expr  # b_k of (11), corrected: rhs − L_f B1 − D⁺B2

    @property
    def scale(self) -> sp.Expr:
        return sp.Abs(self.LfB1) + sp.Abs(self.DB2) + sp.Abs(self.eta) + sp.Abs(self.chi_sum)


@dataclass(frozen=True)
class SlidingTerms:
    """Eqs. (12)–(15): ``U_i``, ``H_i``, ``F_i = H_i f_i``, ``G_i = H_i g_i``, ``L_i``."""

    subsystem: str
    U: sp.Expr
    H: sp.ImmutableMatrix  # 1 × n_i
    F: sp.Expr
    G: sp.ImmutableMatrix  # 1 × m_i
    L: sp.Expr
    f: sp.ImmutableMatrix  # n_i × 1
    g: sp.ImmutableMatrix  # n_i × m_i
    cross_coupled: tuple[str, ...]  # barriers in U_i whose B1 reads other subsystems' states


@dataclass(frozen=True)
class Derived:
    lyapunov: dict[str, LyapunovTerms]
    barriers: dict[str, BarrierTerms]
    sliding: dict[str, SlidingTerms]


def lyapunov_terms(model: Model, name: str) -> LyapunovTerms:
    """The terms of eq. (5) for one subsystem's functional, without deriving the others.

    Uses only subsystem ``name``'s own ``f, g`` and the ``V_j`` its gains ``γ_ij`` read: the
    local checker (:mod:`certify.conditions.local`) derives one representative of a family
    this way, so derivation cost does not grow with the number of subsystems.
    """
    ly = model.lyapunov_of(name)
    if ly is None:
        raise KeyError(f"subsystem {name!r} has no Lyapunov functional")
    ft = model.features
    sub = model.subsystem(ly.subsystem)
    grad = _grad(ly.V1, sub.symbols)
    # polynomial expansion only: exp(a + b) → exp(a)·exp(b) overflows to inf·0 = NaN
    LfV1 = (sp.expand((grad * sp.ImmutableMatrix(sub.f))[0, 0], power_exp=False, power_base=False,
                      log=False) if sub.n else sp.Integer(0))
    LgV1 = sp.ImmutableMatrix(grad * sub.g) if sub.m else sp.ImmutableMatrix.zeros(1, 0)
    DV2 = dplus(ly.V2, ft)
    V = ly.V1 + ly.V2
    rho = ly.rho.xreplace({S: V})
    gsum = sp.Integer(0)
    for j, gam in ly.gamma.items():
        other = model.lyapunov_of(j)
        if other is None:
            raise ValueError(f"gamma refers to {j!r}, which has no Lyapunov functional")
        gsum += gam.xreplace({S: other.V1 + other.V2})
    a = LfV1 + DV2 + rho - gsum
    return LyapunovTerms(ly.subsystem, V, ly.V1, ly.V2, LfV1, LgV1, DV2, rho, gsum, a)


class _Deriver:
    """Runs :func:`derive_all` once, when the first term beyond ``V_i`` is asked for."""

    def __init__(self, model: Model):
        self.model = model
        self.done: Derived | None = None

    def full(self) -> Derived:
        if self.done is None:
            self.done = derive_all(self.model)
        return self.done


class _PendingLyapunov:
    """A functional's terms before derivation: ``V = V1 + V2`` (as derived: the same
    expression) at once; any other attribute derives the whole model (:class:`_Deriver`)."""

    __slots__ = ("V", "V1", "V2", "_deriver", "subsystem")

    def __init__(self, deriver: _Deriver, name: str):
        ly = deriver.model.lyapunov_of(name)
        self._deriver = deriver
        self.subsystem = ly.subsystem
        self.V1, self.V2 = ly.V1, ly.V2
        self.V = ly.V1 + ly.V2

    def _terms(self) -> LyapunovTerms:
        return self._deriver.full().lyapunov[self.subsystem]

    def __getattr__(self, attr: str):
        if attr.startswith("_"):  # (copy/pickle probing a half-built object)
            raise AttributeError(attr)
        return getattr(self._terms(), attr)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, _PendingLyapunov):
            other = other._terms()
        return self._terms() == other

    __hash__ = None  # type: ignore[assignment]  (as the dataclass it stands for)


class _Terms(Mapping):
    """``Derived``'s per-name mappings, derived on demand (keys and order known up front).

    Indexing gives the derived terms (deriving the model if it was not yet); iterating
    ``items()``/``values()`` of the functionals gives them too once derived, and until
    then stand-ins holding ``V_i`` that derive on any other attribute — which is how
    :func:`~certify.numeric.compile.quantities` reads them."""

    def __init__(self, deriver: _Deriver, kind: str, keys: list[str]):
        self._deriver, self._kind = deriver, kind
        self._keys = dict.fromkeys(keys)
        self._pending: dict[str, _PendingLyapunov] = {}

    def __getitem__(self, key: str):
        if key not in self._keys:
            raise KeyError(key)
        return getattr(self._deriver.full(), self._kind)[key]

    def _lazy(self, key: str):
        d = self._deriver
        if d.done is None and self._kind == "lyapunov":
            p = self._pending.get(key)
            if p is None:
                p = self._pending[key] = _PendingLyapunov(d, key)
            return p
        return getattr(d.full(), self._kind)[key]

    def items(self):  # type: ignore[override]
        return [(k, self._lazy(k)) for k in self._keys]

    def values(self):  # type: ignore[override]
        return [self._lazy(k) for k in self._keys]

    def __iter__(self):
        return iter(self._keys)

    def __len__(self) -> int:
        return len(self._keys)

    def __contains__(self, key: object) -> bool:
        return key in self._keys


def derive(model: Model) -> Derived:
    """All derived quantities, symbolic in parameters (use ``model.values`` to substitute).

    Derived when first needed: ``V_i`` (and the names of everything) at once, everything
    else — :func:`derive_all`, in its order, so the feature table grows as it always did —
    at the first access of any other term.  A simulation without a controller needs only
    ``f``, ``g`` and ``V_i``: a family of 10⁴ subsystems is then not differentiated at all.
    """
    d = _Deriver(model)
    return Derived(_Terms(d, "lyapunov", [ly.subsystem for ly in model.lyapunov]),  # type: ignore[arg-type]
                   _Terms(d, "barriers", [b.name for b in model.barriers]),  # type: ignore[arg-type]
                   _Terms(d, "sliding", [sl.subsystem for sl in model.sliding]))  # type: ignore[arg-type]


def derive_all(model: Model) -> Derived:
    """All derived quantities at once (what :func:`derive`'s terms are on first use)."""
    ft = model.features
    fvec = {sym: fx for sub in model.subsystems for sym, fx in zip(sub.symbols, sub.f)}
    lyap: dict[str, LyapunovTerms] = {}
    for ly in model.lyapunov:
        lyap[ly.subsystem] = lyapunov_terms(model, ly.subsystem)
    bars: dict[str, BarrierTerms] = {}
    hexpr = {b.name: b.h for b in model.barriers}
    all_syms = set(model.state_symbols)
    for bar in model.barriers:
        sub = model.subsystem(bar.subsystem)
        # only the states B1 reads (a scan of every state per barrier was quadratic in families)
        used = [s for s in ft.of(bar.B1) if s in fvec]
        grad_i = _grad(bar.B1, sub.symbols)
        partial = dict(zip(sub.symbols, grad_i))  # for L_f B1 too
        LfB1 = sum(((partial[s] if s in partial else sp.diff(bar.B1, s)) * fvec[s] for s in used),
                   sp.Integer(0))
        LgB1 = sp.ImmutableMatrix(grad_i * sub.g) if sub.m else sp.ImmutableMatrix.zeros(1, 0)
        DB2 = dplus(bar.B2, ft)
        eta = bar.eta.xreplace({S: bar.h})
        csum = sum((c.xreplace({S: hexpr[j]}) for j, c in bar.chi.items()), sp.Integer(0))
        rhs = eta - csum
        bars[bar.name] = BarrierTerms(bar.name, bar.subsystem, bar.h, bar.B1 + bar.B2, bar.B1,
                                      bar.B2, LfB1, LgB1, DB2, eta, csum, rhs, rhs - LfB1 - DB2)
    slid: dict[str, SlidingTerms] = {}
    for sl in model.sliding:
        sub = model.subsystem(sl.subsystem)
        lt = lyap[sl.subsystem]
        bsyms = {name: barrier_symbol(name) for name in sl.barriers}
        subs = {VSYM: lt.V, **{bsyms[n]: bars[n].B for n in sl.barriers}}
        U = sl.U.xreplace(subs)
        dpsi_dV = sp.diff(sl.U, VSYM).xreplace(subs)
        H = dpsi_dV * _grad(lt.V1, sub.symbols)
        L = dpsi_dV * lt.DV2
        cross = []
        own = set(sub.symbols)
        for n in sl.barriers:
            dpsi_dB = sp.diff(sl.U, bsyms[n]).xreplace(subs)
            H = H + dpsi_dB * _grad(bars[n].B1, sub.symbols)
            L = L + dpsi_dB * bars[n].DB2
            if any(s not in own for s in bars[n].B1.free_symbols if s in all_syms):
                cross.append(n)
        H = sp.ImmutableMatrix(H)
        fcol = sp.ImmutableMatrix(sub.f)
        F = (H * fcol)[0, 0]
        G = sp.ImmutableMatrix(H * sub.g) if sub.m else sp.ImmutableMatrix.zeros(1, 0)
        slid[sl.subsystem] = SlidingTerms(sl.subsystem, U, H, F, G, L, fcol, sub.g, tuple(cross))
    return Derived(lyap, bars, slid)
