"""Features of a history: the quantities every model expression is built from.

A history is ``φ ∈ PC([-Δ, 0], Rⁿ)`` (DESIGN.md §1).  certify never manipulates
histories symbolically; it manipulates *features* of them:

* :class:`StateFeature` — the current value ``x = φ(0)`` of one state,
* :class:`DelayFeature` — a point value ``φ_x(-τ)``, written ``delay(x, tau)``,
* :class:`IntegralFeature` — ``∫_a^b q(φ(θ), θ) dθ``, written ``integral(q, a, b)``,
* :class:`DoubleIntegralFeature` — ``∫_{-τ}^0 ∫_s^0 q(φ(θ)) dθ ds``.

Each feature is represented in sympy by one real :class:`sympy.Symbol`; the
:class:`FeatureTable` of a model maps symbols back to their meaning.  Inside an
integrand, state symbols mean the value at ``t + θ`` and ``theta`` is ``θ``.

For piecewise-continuous histories, point values at distinct instants are
independent of each other and of the integrals (a PC function can be changed on a
null set), which the samplers, the search and the provers rely on.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import sympy as sp
from sympy.printing.str import StrPrinter

__all__ = [
    "THETA",
    "DelayFeature",
    "DoubleIntegralFeature",
    "Feature",
    "FeatureTable",
    "IntegralFeature",
    "StateFeature",
    "real_symbol",
]


def real_symbol(name: str) -> sp.Symbol:
    """The one way certify makes symbols: real, so abs/sqrt simplify sanely."""
    return sp.Symbol(name, real=True)


#: ``θ ∈ [-Δ, 0]`` inside integrands.
THETA = real_symbol("theta")


def _exact(v: object) -> sp.Expr:
    """An exact instant/limit: floats are rationalised, exact values pass through.

    ``nsimplify`` of an already exact number costs a sympy parse (milliseconds per
    call, and the calculus calls it for every point it creates), so skip it then.
    """
    e = sp.sympify(v)
    return sp.nsimplify(e) if e.has(sp.Float) else e


#: printed exact instants/limits: every renamed family instance labels the same few τ, a, b
_NUM_STR: dict[sp.Expr, str] = {}


def _num_str(v: sp.Expr) -> str:
    out = _NUM_STR.get(v) if isinstance(v, sp.Rational) else None
    if out is None:
        out = sp.sstr(_exact(v)) if v != 0 else "0"
        if isinstance(v, sp.Rational) and len(_NUM_STR) < 4096:
            _NUM_STR[v] = out
    return out


@dataclass(frozen=True)
class StateFeature:
    """The current value ``φ(0)`` of state ``state``."""

    state: str

    @property
    def instant(self) -> sp.Expr:
        return sp.Integer(0)

    def label(self) -> str:
        return self.state


@dataclass(frozen=True)
class DelayFeature:
    """The point value ``φ_state(-tau)``, i.e. ``x(t - τ)`` along a solution; ``0 < τ ≤ Δ``."""

    state: str
    tau: sp.Expr  # exact, positive

    @property
    def instant(self) -> sp.Expr:
        return -self.tau

    def label(self) -> str:
        return f"{self.state}(t-{_num_str(self.tau)})"


@dataclass(frozen=True)
class IntegralFeature:
    """``∫_a^b q(φ(θ), θ) dθ`` with ``-Δ ≤ a < b ≤ 0``.

    ``integrand`` is a sympy expression over state symbols (meaning ``x(t+θ)``)
    and :data:`THETA`.
    """

    integrand: sp.Expr
    a: sp.Expr
    b: sp.Expr

    def label(self) -> str:
        return self._text(sp.sstr)

    def _text(self, show: Callable[[sp.Expr], str]) -> str:
        return f"∫[{_num_str(self.a)},{_num_str(self.b)}]({show(self.integrand)})dθ"


@dataclass(frozen=True)
class DoubleIntegralFeature:
    """``∫_{-τ}^0 ∫_s^0 q(φ(θ)) dθ ds`` (the integrand may not depend on θ)."""

    integrand: sp.Expr
    tau: sp.Expr

    def label(self) -> str:
        return self._text(sp.sstr)

    def _text(self, show: Callable[[sp.Expr], str]) -> str:
        return f"∫∫[-{_num_str(self.tau)},0]({show(self.integrand)})"


Feature = StateFeature | DelayFeature | IntegralFeature | DoubleIntegralFeature

_MARK = "\x00"  # cannot occur in a printed expression


class _MarkedPrinter(StrPrinter):
    """``sstr`` with chosen symbols printed as numbered marks (``\x00k\x00``).

    The order of terms and factors still comes from the real symbols, so the text around
    the marks is exactly what ``sstr`` prints.
    """

    def __init__(self, marks: Mapping[sp.Symbol, int]):
        super().__init__()
        self._marks = marks

    def _print_Symbol(self, expr: sp.Symbol) -> str:
        k = self._marks.get(expr)
        return expr.name if k is None else f"{_MARK}{k}{_MARK}"


def label_template(feat: IntegralFeature | DoubleIntegralFeature,
                   slots: Sequence[sp.Symbol]) -> Callable[[Sequence[str]], str]:
    """``names ↦`` the label of ``feat`` with symbol ``slots[k]`` renamed to ``names[k]``.

    Valid for every renaming that orders the integrand's symbols as the slots are ordered
    (printing orders terms by name): a family labels its 10⁴ renamed integrals without
    printing each one (``sstr`` is most of the cost of interning a renamed integral).
    """
    if not isinstance(feat, IntegralFeature | DoubleIntegralFeature):
        raise TypeError(f"only integral features have an integrand to print, got {feat!r}")
    marks: dict[sp.Symbol, int] = {}
    for k, s in enumerate(slots):
        marks.setdefault(s, k)
    text = feat._text(_MarkedPrinter(marks).doprint)
    parts = text.split(_MARK)
    lits, idx = parts[0::2], [int(k) for k in parts[1::2]]
    if not idx:
        return lambda names: text

    def fill(names: Sequence[str]) -> str:
        out = [lits[0]]
        for j, k in enumerate(idx):
            out.append(names[k])
            out.append(lits[j + 1])
        return "".join(out)

    return fill


@dataclass
class FeatureTable:
    """Interning table: one symbol per feature, and the way back.

    State symbols are registered first (by the model builder); other features are
    created on demand by the parser and by the functional calculus (D⁺ introduces
    new point values and integrals).  Creation order is deterministic, so feature
    order (and hence evaluation order) is reproducible.
    """

    states: dict[str, sp.Symbol] = field(default_factory=dict)
    _by_symbol: dict[sp.Symbol, Feature] = field(default_factory=dict)
    _by_feature: dict[Feature, sp.Symbol] = field(default_factory=dict)
    # creation index of every symbol: `of`/`closure` sort a few symbols by it instead of
    # scanning the whole table (a family of 10⁴ subsystems has 10⁴+ features)
    _order: dict[sp.Symbol, int] = field(default_factory=dict)
    # while a family's representative is parsed: every feature it interns, in call order
    _trace: list[tuple[sp.Symbol, Feature]] | None = field(default=None, repr=False, compare=False)

    def add_state(self, name: str) -> sp.Symbol:
        sym = real_symbol(name)
        feat = StateFeature(name)
        self.states[name] = sym
        self._by_symbol[sym] = feat
        self._by_feature[feat] = sym
        self._order.setdefault(sym, len(self._order))
        return sym

    def _intern(self, feat: Feature, label: str | None = None) -> sp.Symbol:
        sym = self._by_feature.get(feat)
        if sym is None:
            sym = real_symbol(feat.label() if label is None else label)
            if sym in self._by_symbol:  # pragma: no cover - labels are canonical
                raise RuntimeError(f"feature label collision: {sym.name}")
            self._by_feature[feat] = sym
            self._by_symbol[sym] = feat
            self._order[sym] = len(self._order)
        if self._trace is not None:
            self._trace.append((sym, feat))
        return sym

    def intern(self, feat: Feature, label: str | None = None) -> sp.Symbol:
        """The symbol of an already canonical feature (used when renaming family instances).

        ``label``: ``feat.label()`` when the caller already knows it (a renamed family
        instance fills in a template instead of printing the integrand again).
        """
        if isinstance(feat, StateFeature):
            return self.states[feat.state]
        return self._intern(feat, label)

    def lookup(self, feat: Feature) -> sp.Symbol | None:
        """The symbol of ``feat`` if it is interned already (nothing is created)."""
        if isinstance(feat, StateFeature):
            return self.states.get(feat.state)
        return self._by_feature.get(feat)

    @contextmanager
    def tracing(self) -> Iterator[list[tuple[sp.Symbol, Feature]]]:
        """Record every feature interned inside the block (hits too), in call order.

        A family's representative is parsed inside this block: replaying the record,
        renamed, interns instance ``i``'s features in the order parsing ``i`` would.
        """
        if self._trace is not None:  # pragma: no cover - the builder does not nest families
            raise RuntimeError("feature tracing does not nest")
        self._trace = []
        try:
            yield self._trace
        finally:
            self._trace = None

    def size(self) -> int:
        """How many symbols (states and features) the table holds: a mark for :meth:`withdraw`."""
        return len(self._order)

    def withdraw(self, mark: int) -> None:
        """Forget the features created since :meth:`size` returned ``mark``.

        The builder parses a family's representative ``r`` first, then re-interns its
        features when instance ``r``'s turn comes, so that feature order is the order of
        parsing every instance (1, 2, …) rather than ``r`` first.
        """
        late = [s for s, k in self._order.items() if k >= mark]
        for sym in late:
            if isinstance(self._by_symbol[sym], StateFeature):  # pragma: no cover
                raise RuntimeError("cannot withdraw a state")
            del self._order[sym]
            feat = self._by_symbol.pop(sym)
            del self._by_feature[feat]

    def point(self, state: str, instant: sp.Expr) -> sp.Symbol:
        """Symbol of ``φ_state(instant)`` (instant ≤ 0); ``instant = 0`` is the current state."""
        instant = _exact(instant)
        if instant == 0:
            return self.states[state]
        return self._intern(DelayFeature(state, -instant))

    def delay(self, state: str, tau: sp.Expr) -> sp.Symbol:
        return self.point(state, -_exact(tau))

    def _split_constant(self, integrand: sp.Expr) -> tuple[sp.Expr, sp.Expr]:
        """``integrand = c · q`` with ``c`` free of θ and of the states (parameters, numbers).

        Pulling ``c`` out of the integral makes ``∫ c q`` and ``c ∫ q`` the *same*
        feature: the Leibniz rule turns ``∫ e^{λθ} x²`` into ``... − ∫ λ e^{λθ} x²``,
        which must be ``− λ · (that integral)`` (a known answer), not a new
        feature the search and the provers would treat as independent of it.
        """
        integrand = sp.factor_terms(sp.sympify(integrand))
        # against the integrand's own θ and states — symbols it does not contain cannot make a
        # factor dependent — not a set of every state per call (~110 s deriving a 10⁴ ring)
        dep = [s for s in integrand.free_symbols
               if s is THETA or isinstance(self._by_symbol.get(s), StateFeature)]
        if not dep:  # a constant integrand (as_independent of no symbols means something else)
            return integrand, sp.Integer(1)
        c, q = integrand.as_independent(*dep, as_Add=False)
        return c, q

    def integral(self, integrand: sp.Expr, a: sp.Expr, b: sp.Expr) -> sp.Expr:
        """``∫_a^b integrand dθ`` as ``c · symbol`` (0 when the integrand is identically 0).

        Constant factors ``c`` (free of θ and states) are pulled out, see
        :meth:`_split_constant`.
        """
        integrand = sp.sympify(integrand)
        if integrand == 0:
            return sp.Integer(0)
        c, q = self._split_constant(integrand)
        return c * self._intern(IntegralFeature(q, _exact(a), _exact(b)))

    def double_integral(self, integrand: sp.Expr, tau: sp.Expr) -> sp.Expr:
        """``∫_{-τ}^0 ∫_s^0 integrand dθ ds`` as ``c · symbol`` (constant factors pulled out)."""
        integrand = sp.sympify(integrand)
        if integrand == 0:
            return sp.Integer(0)
        c, q = self._split_constant(integrand)
        return c * self._intern(DoubleIntegralFeature(q, _exact(tau)))

    def feature(self, sym: sp.Symbol) -> Feature:
        return self._by_symbol[sym]

    def is_feature(self, sym: sp.Basic) -> bool:
        return sym in self._by_symbol

    def of(self, expr: sp.Expr) -> list[sp.Symbol]:
        """Feature symbols an expression depends on, in table order."""
        order = self._order
        return sorted((s for s in expr.free_symbols if s in order), key=order.__getitem__)

    def symbols(self) -> list[sp.Symbol]:
        return list(self._by_symbol)

    def closure(self, syms: Iterable[sp.Symbol]) -> list[sp.Symbol]:
        """Features needed to evaluate ``syms`` (all are leaves: integrands use states at θ)."""
        order = self._order
        return sorted({s for s in syms if s in order}, key=order.__getitem__)

    def instants(self) -> list[sp.Expr]:
        """Every θ at which some feature reads a point value or an integral limit."""
        out: set[sp.Expr] = {sp.Integer(0)}
        for f in self._by_symbol.values():
            if isinstance(f, DelayFeature):
                out.add(-f.tau)
            elif isinstance(f, IntegralFeature):
                out.update((f.a, f.b))
            elif isinstance(f, DoubleIntegralFeature):
                out.add(-f.tau)
        return sorted(out, key=float)
