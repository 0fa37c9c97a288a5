"""Lifting history conditions to boxes of feature space (DESIGN.md §1).

Every margin of DESIGN.md §1's table is an expression over *features* of a history:
current states ``x = φ(0)``, point values ``φ(−τ)`` and integral terms.  Over PC
histories whose values stay in the model's ``region`` (a box per subsystem):

* a point feature (current or delayed value of state ``x``) ranges over ``x``'s side of
  the region box;
* ``I = ∫_a^b q(φ(θ), θ) dθ`` lies in ``[(b−a)·q_lo, (b−a)·q_hi]`` where ``[q_lo, q_hi]``
  encloses ``q`` over the region box × ``θ ∈ [a, b]`` (arb enclosure, rounded outward to
  rationals);
* ``∫_{−τ}^0 ∫_s^0 q dθ ds`` lies in ``τ²/2 · [q_lo, q_hi]``.

Treating the features as independent gives a box that *contains* every reachable vector
of feature values (point values at distinct instants are independent of each other and of
the integrals, DESIGN.md §1), so a margin positive on the box is positive on every such
history: lifting is sound.  It can be loose — several integrals over overlapping
intervals of ``θ`` are coupled (e.g. ``∫x²`` and ``∫x`` by Cauchy–Schwarz) and the box
forgets that — and :class:`LiftedBox` says so in ``notes``.

The *targets* below (what each condition asks of which expression, on which set) are the
single definition used both by ``certify prove`` and by ``certify verify``, so a proof
file can never be checked against a weaker statement than the one it was made for.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np
import sympy as sp
from flint import ctx, fmpq

from certify.errors import UsageError
from certify.model.features import (
    THETA,
    DelayFeature,
    DoubleIntegralFeature,
    IntegralFeature,
    StateFeature,
)
from certify.model.parts import S
from certify.model.system import Model
from certify.numeric.history import History
from certify.prove._arb_eval import EnclosureError, compile_interval, exact_to_fmpq, rational_interval
from certify.prove.exact import format_fraction

__all__ = [
    "DENSE_GAINS_MAX",
    "BarrierBoundsTarget",
    "DecreaseTarget",
    "FeatureRange",
    "LiftedBox",
    "LinearGains",
    "barrier_bounds_target",
    "constant_history_features",
    "constant_sign",
    "counterexample_history",
    "decrease_target",
    "enclose",
    "lift",
    "lifted_counterexample",
    "linear_coefficient",
    "point_history",
    "small_gain_gains",
    "state_box",
]

#: arb working precision for ranges (bits); the ranges are rounded outward, so any
#: precision is sound — this one only makes them tight.
PREC = 128
#: per-dimension pieces when enclosing an integrand (total capped by _MAX_PIECES)
_PIECES = 8
_MAX_PIECES = 4096


def _q(x: fmpq) -> Fraction:
    return Fraction(int(x.p), int(x.q))


def _f(x: Fraction) -> fmpq:
    return fmpq(x.numerator, x.denominator)


def enclose(expr: sp.Expr, box: Sequence[tuple[sp.Symbol, Fraction, Fraction]],
            pieces: int = _PIECES) -> tuple[Fraction, Fraction]:
    """Rational ``[lo, hi]`` containing every value of ``expr`` on ``box`` (rigorous).

    The box is cut into a uniform grid (at most ``_MAX_PIECES`` cells) and the hull of the
    arb interval extensions on the cells is taken; the endpoints are exact arb points, so
    converting them to rationals loses nothing.  Raises :class:`EnclosureError` (a
    ``UsageError``) if the enclosure is undefined or unbounded on a cell, or ``expr`` has a head
    the interval compiler does not support: a limit of the prover, not bad input.
    """
    syms = [s for s, _, _ in box]
    comp = compile_interval(expr, syms)
    n = len(syms)
    # k**n <= _MAX_PIECES (the small epsilon guards against 4096**(1/2) = 63.99…)
    k = max(1, min(pieces, int(_MAX_PIECES ** (1 / n) + 1e-9))) if n else 1
    cuts = [[lo + (hi - lo) * Fraction(j, k) for j in range(k + 1)] for _, lo, hi in box]
    lo_best: fmpq | None = None
    hi_best: fmpq | None = None
    with ctx.workprec(PREC):
        for cell in itertools.product(range(k), repeat=n):
            ivs = [rational_interval(_f(cuts[d][c]), _f(cuts[d][c + 1])) for d, c in enumerate(cell)]
            out = comp(ivs)
            if out is None:
                raise EnclosureError(_undefined(expr, box))
            lo, hi = exact_to_fmpq(out[0]), exact_to_fmpq(out[1])
            lo_best = lo if lo_best is None or lo < lo_best else lo_best
            hi_best = hi if hi_best is None or hi > hi_best else hi_best
    assert lo_best is not None and hi_best is not None
    return _round_out(_q(lo_best), _q(hi_best))


def _undefined(expr: sp.Expr, box: Sequence[tuple[sp.Symbol, Fraction, Fraction]]) -> str:
    """Why :func:`enclose` gave up on ``expr``: a limit of interval arithmetic, which cannot
    tell an expression undefined on the box from one it over-estimates (or, for a constant,
    one it cannot resolve at the working precision)."""
    text = str(expr)
    text = text if len(text) <= 300 else text[:297] + "..."
    if not box:
        return (f"cannot enclose the constant {text} in interval arithmetic: its arb enclosure at "
                f"{PREC} bits is undefined or unbounded (cancellation or overflow, e.g. 1 - tanh of "
                "a large argument rounds to 0 under a log)")
    where = ", ".join(f"{s} in [{format_fraction(lo)}, {format_fraction(hi)}]" for s, lo, hi in box)
    return (f"cannot enclose {text} in interval arithmetic on {where}: its arb enclosure is "
            "undefined or unbounded on part of the box (the expression may be undefined there, or "
            "interval arithmetic over-estimates it)")


def _round_out(lo: Fraction, hi: Fraction, den: int = 10**6) -> tuple[Fraction, Fraction]:
    """Widen ``[lo, hi]`` to endpoints with denominator ``den`` (sound: outward)."""
    return (Fraction(math.floor(lo * den), den) if lo.denominator > den else lo,
            Fraction(math.ceil(hi * den), den) if hi.denominator > den else hi)


def _const_range(e: sp.Expr) -> tuple[Fraction, Fraction]:
    """A rational interval containing the real constant ``e`` (e.g. ``-pi``), outward."""
    if e.is_Rational:
        return Fraction(int(e.p), int(e.q)), Fraction(int(e.p), int(e.q))
    return enclose(e, [])


def state_box(model: Model) -> dict[str, tuple[Fraction, Fraction]]:
    """The model's region as exact rationals per state (irrational ends rounded outward)."""
    out: dict[str, tuple[Fraction, Fraction]] = {}
    for sub in model.subsystems:
        for name, (lo, hi) in zip(sub.states, sub.region):
            out[name] = (_const_range(model.numeric(lo))[0], _const_range(model.numeric(hi))[1])
    return out


@dataclass(frozen=True)
class FeatureRange:
    """The range a feature is given in the lifted box, and how it was obtained."""

    symbol: sp.Symbol
    kind: str  # state | delay | integral | double_integral
    lo: Fraction
    hi: Fraction
    how: str

    def __post_init__(self) -> None:
        if not self.lo <= self.hi:
            raise UsageError(f"feature {self.symbol}: range [{self.lo}, {self.hi}] is empty")

    def to_json(self) -> dict[str, Any]:
        return {"feature": str(self.symbol), "kind": self.kind, "lo": format_fraction(self.lo),
                "hi": format_fraction(self.hi), "how": self.how}


@dataclass(frozen=True)
class LiftedBox:
    """A box of feature space containing all feature values of histories in the region."""

    ranges: tuple[FeatureRange, ...]
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def variables(self) -> tuple[sp.Symbol, ...]:
        return tuple(r.symbol for r in self.ranges)

    @property
    def box(self) -> dict[sp.Symbol, tuple[Fraction, Fraction]]:
        return {r.symbol: (r.lo, r.hi) for r in self.ranges}

    @property
    def sides(self) -> tuple[tuple[Fraction, Fraction], ...]:
        """The box's ``(lo, hi)`` per feature, in :attr:`variables` order."""
        return tuple((r.lo, r.hi) for r in self.ranges)

    def to_json(self) -> dict[str, Any]:
        return {"features": [r.to_json() for r in self.ranges], "notes": list(self.notes)}


def lift(model: Model, exprs: Sequence[sp.Expr]) -> LiftedBox:
    """The lifted box of the features that ``exprs`` (parameters substituted) depend on."""
    ft = model.features
    states = state_box(model)
    syms: list[sp.Symbol] = []
    for e in exprs:
        for s in ft.of(sp.sympify(e)):
            if s not in syms:
                syms.append(s)
    extra = set().union(*(sp.sympify(e).free_symbols for e in exprs)) - set(syms) if exprs else set()
    if extra:
        raise UsageError(f"expressions have non-feature symbols {sorted(map(str, extra))}; "
                         "substitute parameters with model.numeric first")
    ranges: list[FeatureRange] = []
    windows: list[tuple[sp.Symbol, Fraction, Fraction, frozenset]] = []
    for s in syms:
        feat = ft.feature(s)
        if isinstance(feat, StateFeature | DelayFeature):
            lo, hi = states[feat.state]
            kind = "state" if isinstance(feat, StateFeature) else "delay"
            ranges.append(FeatureRange(s, kind, lo, hi, f"region of {feat.state}"))
            continue
        q = model.numeric(feat.integrand)
        if isinstance(feat, IntegralFeature):
            a = Fraction(str(model.numeric(feat.a)))
            b = Fraction(str(model.numeric(feat.b)))
            weight, kind, t_lo, t_hi = b - a, "integral", a, b
        elif isinstance(feat, DoubleIntegralFeature):
            tau = Fraction(str(model.numeric(feat.tau)))
            weight, kind, t_lo, t_hi = tau * tau / 2, "double_integral", -tau, Fraction(0)
        else:  # pragma: no cover - the feature table has no other kinds
            raise UsageError(f"unknown feature {feat!r}")
        inner = [(ft.states[n], *states[n]) for n in ft.states if ft.states[n] in q.free_symbols]
        if THETA in q.free_symbols:
            inner.append((THETA, t_lo, t_hi))
        qlo, qhi = enclose(q, inner) if inner else (_const_range(q))
        ranges.append(FeatureRange(
            s, kind, weight * qlo, weight * qhi,
            f"{format_fraction(weight)} * [{format_fraction(qlo)}, {format_fraction(qhi)}] "
            f"(arb enclosure of the integrand over the region, outward)"))
        windows.append((s, t_lo, t_hi, frozenset(q.free_symbols - {THETA})))
    notes = []
    for (s1, a1, b1, v1), (s2, a2, b2, v2) in itertools.combinations(windows, 2):
        # integrals of different states are independent; of one state over overlapping
        # windows they are coupled (Cauchy-Schwarz, monotonicity) and the box forgets it
        if max(a1, a2) < min(b1, b2) and v1 & v2:
            notes.append(f"{s1} and {s2} integrate over overlapping intervals of theta and are "
                         "treated as independent: the lifted box may be loose (sound, not tight)")
    return LiftedBox(tuple(ranges), tuple(notes))


# --------------------------------------------------------------------------- targets
def linear_coefficient(gain: sp.Expr) -> Fraction | None:
    """``ḡ`` if ``gain(s) = ḡ·s`` exactly (a rational ḡ), else None (nonlinear)."""
    g = sp.expand(gain)
    if g.free_symbols - {S}:
        return None
    c = sp.diff(g, S)
    if c.free_symbols or sp.expand(g - c * S) != 0 or not c.is_Rational:
        return None
    return Fraction(int(c.p), int(c.q))


#: a small-gain region lists the gains as a dense ``p × p`` matrix up to this ``p``, above it
#: the nonzero entries only (a ring of 10⁴ has 2·10⁴ nonzeros among 10⁸ entries)
DENSE_GAINS_MAX = 200


@dataclass(frozen=True)
class LinearGains:
    """The linear gains of Def. 4(iii) or 6(iii): ``ρ̄_i`` (or ``η̄_i``) and the nonzero
    ``γ̄_ij`` (or ``χ̄_ij``) by 0-based index in the order of the model's functionals."""

    rho: tuple[Fraction, ...]
    entries: Mapping[tuple[int, int], Fraction]

    def dense(self) -> list[list[Fraction]]:
        gam = [[Fraction(0)] * len(self.rho) for _ in self.rho]
        for (i, j), v in self.entries.items():
            gam[i][j] = v
        return gam

    def region_json(self) -> dict[str, Any]:
        """The stated region of a small-gain claim: the gains it is about (dense up to
        :data:`DENSE_GAINS_MAX` functionals, else the nonzero entries ``[i, j, γ̄_ij]``)."""
        rho = [format_fraction(r) for r in self.rho]
        if len(self.rho) <= DENSE_GAINS_MAX:
            return {"set": "s >= 0, s != 0", "rho": rho,
                    "gamma": [[format_fraction(g) for g in row] for row in self.dense()]}
        return {"set": "s >= 0, s != 0", "rho": rho,
                "gamma_nonzero": [[i, j, format_fraction(v)] for (i, j), v in sorted(self.entries.items())],
                "indices": "0-based, in the order of the functionals"}


def small_gain_gains(model: Model, kind: str) -> LinearGains | str:
    """The linear gains of ``mclf.small_gain`` (Def. 4(iii)) or ``mcbf.small_gain`` (Def. 6(iii),
    DESIGN correction 4), or the reason they are not linear.  Each distinct gain expression is
    read once (a family's 10⁴ functionals share a few)."""
    if kind == "mclf.small_gain":
        items = [(ly.subsystem, ly.rho, ly.gamma) for ly in model.lyapunov]
        what, none = ("rho", "gamma"), "the model has no [[lyapunov]] functionals"
    else:
        items = [(b.name, b.eta, b.chi) for b in model.barriers]
        what, none = ("eta", "chi"), "the model has no [[barrier]] functionals"
    if not items:
        return none
    index = {name: k for k, (name, _, _) in enumerate(items)}
    cache: dict[sp.Expr, Fraction | None] = {}

    def coef(e: sp.Expr) -> Fraction | None:
        if e not in cache:
            cache[e] = linear_coefficient(model.numeric(e))
        return cache[e]

    rho: list[Fraction] = []
    entries: dict[tuple[int, int], Fraction] = {}
    for i, (name, r, gains) in enumerate(items):
        c = coef(r)
        if c is None:
            shown = f" ({what[0]}(s) = {r})" if kind == "mclf.small_gain" else ""
            return f"{what[0]} of {name} is not linear{shown}: nonlinear small gain is searched, not proved"
        rho.append(c)
        for j, g in gains.items():
            cg = coef(g)
            if cg is None:
                return f"{what[1]}[{name}][{j}] is not linear: nonlinear small gain is searched, not proved"
            key = (i, index[j])
            v = entries.get(key, Fraction(0)) + cg
            if v:
                entries[key] = v
            else:
                entries.pop(key, None)
    return LinearGains(tuple(rho), entries)


@dataclass(frozen=True)
class DecreaseTarget:
    """``mclf.decrease[i]``, eq. (5) with ``U_i = Rᵐ`` in its non-strict reading (DESIGN §1
    item 11): ``−a_i ≥ 0`` on ``{b_i = 0}`` — lifted to the box ``lifted``."""

    subsystem: str
    margin: sp.Expr  # −a_i, parameters substituted
    equalities: tuple[sp.Expr, ...]  # the entries of b_i that are not identically 0
    lifted: LiftedBox

    def region_json(self) -> dict[str, Any]:
        return {"set": "lifted box of the model's region" + (
            f", restricted to b_{self.subsystem} = 0 ({len(self.equalities)} equations)"
            if self.equalities else " (b_i = 0 identically)"),
            "equalities": [sp.sstr(e) for e in self.equalities], **self.lifted.to_json()}


def decrease_target(model: Model, subsystem: str) -> DecreaseTarget | str:
    """The SOS target of ``mclf.decrease[subsystem]``, or why it is not attempted."""
    lt = model.derived.lyapunov.get(subsystem)
    if lt is None:
        return f"subsystem {subsystem!r} has no Lyapunov functional"
    sub = model.subsystem(subsystem)
    b = [sp.expand(model.numeric(e)) for e in lt.LgV1]
    b = [e for e in b if e != 0]
    if sub.input_bounds is not None and b:
        return ("inputs are bounded, so inf_u (a_i + b_i u) = a_i − Σ ū|b_i| is not polynomial; "
                "not attempted (the checker samples it)")
    margin = sp.expand(-model.numeric(lt.a))
    return DecreaseTarget(subsystem, margin, tuple(b), lift(model, [margin, *b]))


@dataclass(frozen=True)
class BarrierBoundsTarget:
    """``mcbf.bounds[k]``, Def. 6(i) on a stated part of Int(S): ``B_k > 0`` and the
    α-bounds ``α_1(h) ≤ 1/B ≤ α_2(h)`` when given, on the region box of ``B``'s variables
    minus the closed Euclidean disc ``excluded`` (which contains the unsafe set ``h ≤ 0``)."""

    barrier: str
    B: sp.Expr
    sides: tuple[tuple[str, sp.Expr], ...]  # ("alpha1"/"alpha2", expression that must be ≥ 0)
    variables: tuple[sp.Symbol, ...]
    box: tuple[tuple[Fraction, Fraction], ...]
    excluded: dict[str, Any] | None  # {"center": {name: "p/q"}, "radius": "p/q", "norm": "2"}

    @property
    def parts(self) -> list[tuple[str, sp.Expr, bool]]:
        """``(key, expression, nonneg)``: ``B > 0`` and each given α side ``≥ 0``."""
        return [("B", self.B, False)] + [(s, e, True) for s, e in self.sides]

    def region_json(self) -> dict[str, Any]:
        return {
            "set": "region box of the barrier's variables minus the excluded closed disc",
            "variables": [str(v) for v in self.variables],
            "box": [[format_fraction(lo), format_fraction(hi)] for lo, hi in self.box],
            "excluded": self.excluded,
        }


def _disc_of(h: sp.Expr, variables: Sequence[sp.Symbol]) -> tuple[list[Fraction], Fraction] | None:
    """``(c, R²)`` if ``h = |p − c|² − R²`` exactly, ``R² > 0`` (the robots' obstacles)."""
    try:
        poly = sp.Poly(sp.expand(h), *variables)
    except sp.PolynomialError:
        return None
    if poly.total_degree() != 2 or not all(c.is_Rational for c in poly.coeffs()):
        return None
    n = len(variables)
    d = poly.as_dict()
    centre: list[Fraction] = []
    for i in range(n):
        sq = tuple(2 if j == i else 0 for j in range(n))
        lin = tuple(1 if j == i else 0 for j in range(n))
        if d.get(sq) != 1:
            return None
        centre.append(-Fraction(str(d.get(lin, 0))) / 2)
    allowed = {tuple(2 if j == i else 0 for j in range(n)) for i in range(n)}
    allowed |= {tuple(1 if j == i else 0 for j in range(n)) for i in range(n)} | {(0,) * n}
    if set(d) - allowed:
        return None
    r2 = sum(c * c for c in centre) - Fraction(str(d.get((0,) * n, 0)))
    return (centre, r2) if r2 > 0 else None


def _sqrt_up(x: Fraction, den: int = 10**6) -> Fraction:
    """A rational ≥ √x with denominator ``den`` (exact integer square root)."""
    # ceil(√(x)·den) = ceil(√(x·den²))
    t = x * den * den
    r = math.isqrt(t.numerator // t.denominator)
    while Fraction(r * r) < t:
        r += 1
    return Fraction(r, den)


def barrier_bounds_target(model: Model, name: str, margin: Fraction = Fraction(1, 10)
                          ) -> BarrierBoundsTarget | str:
    """The interval target of ``mcbf.bounds[name]``; ``margin``: the excluded disc has
    radius ``(1 + margin)·R`` (rounded up), since an interval cover cannot reach ∂S where
    ``B → ∞``.  Only barriers with ``B2 = 0`` whose ``h`` is ``|p − c|² − R²``."""
    bars = model.derived.barriers
    if name not in bars:
        return f"no barrier {name!r}"
    bt = bars[name]
    if sp.expand(model.numeric(bt.B2)) != 0:
        return "B2 is not 0: the bounds involve integral features; not attempted"
    B = model.numeric(bt.B1)
    h = model.numeric(bt.h)
    variables = tuple(s for s in model.state_symbols if s in (B.free_symbols | h.free_symbols))
    if B.free_symbols - set(variables):
        return "B depends on non-state features; not attempted"
    disc = _disc_of(h, variables)
    if disc is None:
        return "h is not of the form |p − c|² − R² (a disc), so the unsafe set is not excluded; not attempted"
    centre, r2 = disc
    radius = _sqrt_up(r2 * (1 + margin) ** 2)
    states = state_box(model)
    box = tuple(states[str(v)] for v in variables)
    bar = model.barrier(name)
    sides: list[tuple[str, sp.Expr]] = []
    for side, alpha in (("alpha1", bar.alpha1), ("alpha2", bar.alpha2)):
        if alpha is None:
            continue
        a_h = model.numeric(alpha).xreplace({S: h})
        sides.append((side, (1 / B - a_h) if side == "alpha1" else (a_h - 1 / B)))
    excluded = {"center": {str(v): format_fraction(c) for v, c in zip(variables, centre)},
                "radius": format_fraction(radius), "norm": "2",
                "contains": f"the unsafe set h <= 0 (disc of radius^2 {format_fraction(r2)}), "
                            f"enlarged by the factor {format_fraction(1 + margin)}"}
    return BarrierBoundsTarget(name, B, tuple(sides), variables, box, excluded)


def box_json(box: Mapping[sp.Symbol, tuple[Fraction, Fraction]]) -> dict[str, list[str]]:
    return {str(s): [format_fraction(lo), format_fraction(hi)] for s, (lo, hi) in box.items()}


# --------------------------------------------------------------------------- counterexamples
def constant_history_features(model: Model, symbols, pieces: Mapping[str, sp.Expr],
                              points: Mapping[str, Mapping[str, sp.Expr]] | None = None
                              ) -> dict[sp.Symbol, sp.Expr]:
    """Exact feature values of the PC history equal to ``pieces[s]`` (exact numbers) on
    ``[−Δ, 0]`` except at the instants of ``points`` (``{instant: {state: value}}``, the
    instant a rational string): a PC history may differ from its pieces on a null set
    (DESIGN §1), so point features read ``points`` and integral features the pieces."""
    ft = model.features
    points = points or {}
    vals: dict[sp.Symbol, sp.Expr] = {}
    w = {ft.states[n]: v for n, v in pieces.items() if n in ft.states}
    for s in symbols:
        feat = ft.feature(s)
        if isinstance(feat, StateFeature | DelayFeature):
            inst = "0" if isinstance(feat, StateFeature) else str(-Fraction(str(model.numeric(feat.tau))))
            vals[s] = sp.sympify(points.get(inst, {}).get(feat.state, pieces[feat.state]))
            continue
        q = model.numeric(feat.integrand).xreplace(w)
        if isinstance(feat, IntegralFeature):
            vals[s] = sp.integrate(q, (THETA, model.numeric(feat.a), model.numeric(feat.b)))
        else:
            vals[s] = q * model.numeric(feat.tau) ** 2 / 2
    return vals


def constant_sign(e: sp.Expr) -> int | None:
    """Exact/rigorous sign of a real constant: rationals exactly, others by arb (None if
    the enclosure contains 0)."""
    e = sp.sympify(e)
    if e.is_Rational:
        return 1 if e > 0 else -1 if e < 0 else 0
    lo, hi = enclose(e, [])
    return 1 if lo > 0 else -1 if hi < 0 else None


def lifted_counterexample(model: Model, margin: sp.Expr, equalities: Sequence[sp.Expr] = (),
                          max_candidates: int = 4096) -> dict[str, Any] | None:
    """A PC history, in the region, with ``margin < 0`` and every equality ``= 0``, or None.

    Candidates are *realisable by construction*: each state ``s`` takes a constant value
    ``w_s`` on ``[−Δ, 0]`` except at the finitely many feature instants, where point
    features take their own values (a PC history may differ from the pieces on a null
    set, DESIGN §1), so integral features equal ``∫_a^b q(w, θ) dθ`` exactly.  Values come
    from a rational grid of the region (ends, halves, 0).  Floats only order the search;
    the returned candidate is re-evaluated exactly (sympy rationals; arb for irrational
    constants) before it is returned, so ``margin`` in the result is a rigorous sign.
    """
    ft = model.features
    exprs = [margin, *equalities]
    syms = []
    for e in exprs:
        for s in ft.of(e):
            if s not in syms:
                syms.append(s)
    states = state_box(model)
    points = [s for s in syms if isinstance(ft.feature(s), StateFeature | DelayFeature)]
    integrals = [s for s in syms if s not in points]
    inner_states = sorted({str(x) for s in integrals for x in ft.feature(s).integrand.free_symbols
                           if x != THETA})

    def grid(name: str) -> list[Fraction]:
        lo, hi = states[name]
        vals = {lo, hi, lo / 2, hi / 2}
        if lo <= 0 <= hi:
            vals.add(Fraction(0))
        return sorted(vals)

    axes = [grid(ft.feature(s).state) for s in points] + [grid(n) for n in inner_states]
    total = 1
    for ax in axes:
        total *= len(ax)
    if total <= max_candidates:
        combos = list(itertools.product(*axes))
    else:
        rng = np.random.default_rng(0)
        combos = [tuple(ax[int(rng.integers(len(ax)))] for ax in axes) for _ in range(max_candidates)]

    def assignment(combo) -> dict[sp.Symbol, sp.Expr]:
        vals: dict[sp.Symbol, sp.Expr] = {s: sp.Rational(v.numerator, v.denominator)
                                          for s, v in zip(points, combo)}
        w = {ft.states[n]: sp.Rational(v.numerator, v.denominator)
             for n, v in zip(inner_states, combo[len(points):])}
        for s in integrals:
            feat = ft.feature(s)
            q = model.numeric(feat.integrand).xreplace(w)
            if isinstance(feat, IntegralFeature):
                vals[s] = sp.integrate(q, (THETA, model.numeric(feat.a), model.numeric(feat.b)))
            else:
                tau = model.numeric(feat.tau)
                vals[s] = q * tau**2 / 2
        return vals

    # float screening (ordering only) — the decision below is exact
    f = sp.lambdify(syms, [margin, *equalities], modules="math") if syms else None
    scored = []
    for combo in combos:
        vals = assignment(combo)
        try:
            out = f(*[float(vals[s]) for s in syms]) if f else [float(e) for e in exprs]
        except (ValueError, ZeroDivisionError, OverflowError):
            continue
        if all(abs(v) < 1e-12 for v in out[1:]) and out[0] < 0:
            scored.append((out[0], combo, vals))
    scored.sort(key=lambda t: t[0])
    for _, combo, vals in scored[:20]:
        if any(sp.expand(e.xreplace(vals)) != 0 for e in equalities):
            continue
        m_val = margin.xreplace(vals)
        if constant_sign(m_val) != -1:
            continue
        w = dict(zip(inner_states, combo[len(points):]))
        pts: dict[str, dict[str, str]] = {}
        for s in points:
            feat = ft.feature(s)
            inst = format_fraction(Fraction(str(-model.numeric(feat.tau))) if isinstance(feat, DelayFeature)
                                   else Fraction(0))
            pts.setdefault(inst, {})[feat.state] = sp.sstr(vals[s])
        return {
            "history": {"pieces": {n: format_fraction(w.get(n, Fraction(0))) for n in model.states},
                        "points": pts,
                        "description": "phi_s(theta) = pieces[s] on [-Delta, 0] except at the listed "
                                       "instants, where phi_s(instant) = points[instant][s]"},
            "features": {str(s): sp.sstr(vals[s]) for s in syms},
            "margin": sp.sstr(m_val),
            "margin_float": float(m_val),
        }
    return None


def counterexample_history(model: Model, cex: Mapping[str, Any]):
    """The :class:`~certify.numeric.history.History` (batch 1) of a lifted counterexample,
    for the checker to re-evaluate independently."""
    delta = float(model.delta)
    piece = np.array([[float(Fraction(cex["history"]["pieces"][n])) for n in model.states]])
    pts = {}
    for inst, vals in cex["history"]["points"].items():
        v = piece.copy()
        for name, val in vals.items():
            v[0, model.states.index(name)] = float(sp.Rational(val))
        pts[float(Fraction(inst))] = v
    left = piece[:, :, None]
    return History(np.array([-delta, 0.0]), left, left.copy(), points=pts)


def point_history(model: Model, values: Mapping[str, Any]):
    """The constant :class:`~certify.numeric.history.History` (batch 1) with every state at
    ``values[state]`` (exact numbers or rational strings): a point counterexample of a
    condition on current states, for the checker to re-evaluate."""
    missing = [n for n in model.states if n not in values]
    if missing:
        raise UsageError(f"the point gives no value for the states {missing}")
    piece = np.array([[float(sp.Rational(str(values[n]))) for n in model.states]])
    left = piece[:, :, None]
    return History(np.array([-float(model.delta), 0.0]), left, left.copy())
