"""Independent re-evaluation of a counterexample (DESIGN.md §2, "falsified").

A violation found by the batched float evaluator is reported only after it is
recomputed two more ways that share nothing with the search but the history itself:

1. **finer quadrature** — :func:`~certify.numeric.history.evaluate_features` with
   ``4·nodes`` Gauss–Legendre nodes on every piece split in 8, then the margin expression
   compiled afresh;
2. **higher precision** — every feature recomputed with mpmath at ``dps`` digits
   (default 40): point values read from the history's linear pieces, integrals by
   ``mpmath.quad`` on each linear piece of the history, and the *sympy* margin expression
   evaluated with exact parameter values at that precision (an arb enclosure, which must be
   narrow, where arb knows every head; sympy's Floats otherwise).

Optionally the history is first moved exactly onto a constraint set (``{b_i = 0}``) by
Newton's method at ``dps`` digits on the current state, so a counterexample "on the set"
is on it to ~``10^-dps``, not merely to float round-off.

The violation must exceed the stated tolerance ``abs_tol + rel_tol · scale``
(DESIGN.md §1 item 11) in both re-evaluations, with ``scale`` recomputed the same way.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field

import mpmath
import numpy as np
import sympy as sp
from flint import arb, ctx, fmpz

from certify.conditions.base import CheckSettings
from certify.errors import UsageError
from certify.model.features import (
    THETA,
    DelayFeature,
    DoubleIntegralFeature,
    IntegralFeature,
    StateFeature,
)
from certify.model.system import Model
from certify.numeric.compile import compile_quantities
from certify.numeric.history import History, evaluate_features
from certify.prove._arb_eval import Compiled, compile_interval

__all__ = ["Reevaluation", "history_features_mp", "reevaluate"]


@dataclass(frozen=True)
class Reevaluation:
    """Outcome of :func:`reevaluate` for one history."""

    fine_margin: float
    hp_margin: float  # at dps digits, rounded to float for reporting
    scale: float
    tolerance: float
    violated: bool
    features: dict[str, float]
    history: History  # possibly moved onto the constraint set
    detail: str
    hp_state: dict[str, str] = field(default_factory=dict)  # current state at dps digits
    constraint_residual: float | None = None


def _point_mp(hist: History, theta: float, j: int) -> mpmath.mpf:
    """``φ_j(θ)`` exactly as :meth:`History.value_at` defines it, in mpmath."""
    for k, v in hist.points.items():
        if abs(k - theta) <= 1e-12 * max(1.0, abs(theta)):
            return mpmath.mpf(float(v[0, j]))
    e = hist.edges
    if theta >= 0.0:
        return mpmath.mpf(float(hist.right[0, j, -1]))
    k = int(np.clip(np.searchsorted(e, theta, side="right") - 1, 0, e.size - 2))
    ek, ek1 = mpmath.mpf(float(e[k])), mpmath.mpf(float(e[k + 1]))
    w = (mpmath.mpf(theta) - ek) / (ek1 - ek)
    L, R = mpmath.mpf(float(hist.left[0, j, k])), mpmath.mpf(float(hist.right[0, j, k]))
    return L * (1 - w) + R * w


def _gl_rule(degree: int) -> list[tuple[mpmath.mpf, mpmath.mpf]] | None:
    """Gauss–Legendre nodes and weights on [−1, 1] at the current precision, exact for
    polynomials of ``degree`` (``3·2^(k−1)`` nodes are exact to degree ``3·2^k − 1``)."""
    for k in range(1, 4):
        if 3 * 2**k - 1 >= degree:
            key = (k, mpmath.mp.prec)
            if key not in _GL:
                _GL[key] = mpmath.calculus.quadrature.GaussLegendre(mpmath.mp).calc_nodes(k, mpmath.mp.prec)
            return _GL[key]
    return None


#: Gauss–Legendre rules per (level, precision)
_GL: dict[tuple[int, int], list] = {}


def _theta_degree(q: sp.Expr, syms: Sequence[sp.Symbol]) -> int | None:
    """An upper bound of the total degree of ``q`` as a polynomial in the states it reads and θ,
    else None (not visibly a polynomial): on a linear piece of the history that bounds its degree
    in θ.  Read off the expression tree (a sum: the largest; a product: the sum; an integer
    power: times it), without expanding — ``(x + y + 1)**60`` costs nothing."""
    gens = {*syms, THETA}

    def deg(e: sp.Expr) -> int | None:
        if e in gens:
            return 1
        if not (e.free_symbols & gens):
            return 0
        if isinstance(e, sp.Add | sp.Mul):
            parts = [deg(a) for a in e.args]
            if any(d is None for d in parts):
                return None
            return max(parts) if isinstance(e, sp.Add) else sum(parts)
        if isinstance(e, sp.Pow) and e.exp.is_Integer and e.exp >= 0:
            d = deg(e.base)
            return None if d is None else d * int(e.exp)
        return None

    return deg(sp.sympify(q))


def _integral_mp(model: Model, hist: History, q: sp.Expr, a: float, b: float) -> mpmath.mpf:
    """``∫_a^b q(φ(θ), θ) dθ`` on each linear piece (point values are a null set): a
    polynomial integrand by the Gauss–Legendre rule that is exact for its degree, any other by
    ``mpmath.quad`` (tanh–sinh, to the working precision)."""
    q = sp.sympify(q).xreplace(model.values)
    # only the states the integrand reads are interpolated (a network has many others)
    cols = [j for j, s in enumerate(model.state_symbols) if s in q.free_symbols]
    syms = [model.state_symbols[j] for j in cols]
    fn = sp.lambdify([*syms, THETA], q, modules="mpmath")
    deg = _theta_degree(q, syms)
    rule = None if deg is None else _gl_rule(deg)
    e = hist.edges
    total = mpmath.mpf(0)
    for k in range(e.size - 1):
        lo, hi = max(float(e[k]), a), min(float(e[k + 1]), b)
        if hi <= lo:
            continue
        ek, ek1 = mpmath.mpf(float(e[k])), mpmath.mpf(float(e[k + 1]))
        L = [mpmath.mpf(float(hist.left[0, j, k])) for j in cols]
        R = [mpmath.mpf(float(hist.right[0, j, k])) for j in cols]

        def integrand(t, L=L, R=R, ek=ek, ek1=ek1):
            w = (t - ek) / (ek1 - ek)
            return fn(*(L[j] * (1 - w) + R[j] * w for j in range(len(syms))), t)

        if rule is None:
            total += mpmath.quad(integrand, [mpmath.mpf(lo), mpmath.mpf(hi)])
            continue
        half, mid = (mpmath.mpf(hi) - mpmath.mpf(lo)) / 2, (mpmath.mpf(hi) + mpmath.mpf(lo)) / 2
        total += half * mpmath.fsum(w * integrand(mid + half * x) for x, w in rule)
    return total


def history_features_mp(
    model: Model, hist: History, symbols: Sequence[sp.Symbol]
) -> dict[sp.Symbol, mpmath.mpf]:
    """Feature values of a single history at the current mpmath precision."""
    if hist.batch != 1:
        raise UsageError(f"history_features_mp takes one history, got a batch of {hist.batch}")
    index = {s: k for k, s in enumerate(model.states)}
    out: dict[sp.Symbol, mpmath.mpf] = {}
    for sym in symbols:
        feat = model.features.feature(sym)
        if isinstance(feat, StateFeature):
            out[sym] = _point_mp(hist, 0.0, index[feat.state])
        elif isinstance(feat, DelayFeature):
            out[sym] = _point_mp(hist, -float(feat.tau), index[feat.state])
        elif isinstance(feat, IntegralFeature):
            out[sym] = _integral_mp(model, hist, feat.integrand, float(feat.a), float(feat.b))
        elif isinstance(feat, DoubleIntegralFeature):
            out[sym] = _integral_mp(model, hist, (THETA + feat.tau) * feat.integrand, -float(feat.tau), 0.0)
        else:  # pragma: no cover
            raise TypeError(feat)
    return out


@functools.lru_cache(maxsize=1024)
def _arb_function(expr: sp.Expr, values: frozenset, exact: bool = False
                  ) -> tuple[tuple[sp.Symbol, ...], tuple, Compiled] | None:
    """``expr`` compiled for arb over its features and then its parameters, whose exact ``values``
    enter as enclosures at call time (the large expression is not rebuilt by substitution); with
    ``exact``, the values substituted into it instead.  None for a head the arb evaluator lacks
    (:mod:`certify.prove._arb_eval`)."""
    given = dict(values)
    e = sp.sympify(expr).xreplace(given) if exact else sp.sympify(expr)
    params = tuple(sorted((s for s in e.free_symbols if s in given), key=sp.default_sort_key))
    syms = tuple(sorted(e.free_symbols - set(params), key=sp.default_sort_key))
    try:
        consts = tuple(compile_interval(sp.sympify(given[p]), []) for p in params)
        return syms, consts, compile_interval(e, syms + params)
    except UsageError:
        return None


def _to_arb(v: mpmath.mpf) -> arb:
    """The exact arb of a finite mpf (binary: exact at the caller's precision, which has the bits)."""
    sign, man, exp, _ = v._mpf_
    return arb(fmpz(-int(man) if sign else int(man))) * arb(2) ** int(exp)


_NAN = mpmath.mpf("nan")


def _arb_value(compiled: tuple[tuple[sp.Symbol, ...], tuple, Compiled], vals: dict[sp.Symbol, mpmath.mpf],
               dps: int) -> mpmath.mpf | None:
    """The arb evaluation of :func:`_eval_mp`; None where the enclosure is undefined."""
    syms, consts, fn = compiled
    if not all(s in vals and mpmath.isfinite(vals[s]) for s in syms):
        return _NAN
    # enough bits for the digits asked and for every input's mantissa (read exactly)
    bits = max([int((dps + 10) * 3.33) + 8] + [int(vals[s]._mpf_[1]).bit_length() + 8 for s in syms])
    with ctx.workprec(bits):
        params = [c([]) for c in consts]
        if None in params:
            return None
        out = fn([(x, x) for x in (_to_arb(vals[s]) for s in syms)] + params)
        if out is None:
            return None
        lo, hi = out
        tiny = arb(10) ** (-dps)
        if lo <= 0 <= hi:
            # the sign is not known: zero to dps digits (a residual on a constraint set), or nan
            return mpmath.mpf(0) if hi - lo <= tiny else _NAN
        mid = (lo + hi) / 2
        if not (hi - lo <= tiny or hi - lo <= abs(mid) * arb(10) ** (-(dps // 2))):
            return _NAN  # a cancellation is never reported as digits
        man, exp = mid.mid().man_exp()
    with mpmath.workdps(dps):
        return +mpmath.mpf((int(man), int(exp)))


def _eval_mp(expr: sp.Expr, model: Model, vals: dict[sp.Symbol, mpmath.mpf], dps: int) -> mpmath.mpf:
    """``expr`` at the features ``vals`` to ``dps`` digits; nan where it is undefined, not real,
    or not finite.

    With arb where it knows every head: exact parameter values, a rigorous enclosure at
    ``dps + 10`` digits; its midpoint if the enclosure excludes 0 and is narrower than
    ``10^{-dps}`` or than ``10^{-dps/2}`` of the value, 0 if it holds 0 within ``10^{-dps}`` (a
    residual on a constraint set), and nan otherwise (a cancellation is never reported as
    digits, nor a sign that is not known).  The parameters enter as enclosures; where that leaves
    the enclosure undefined — at a domain's edge, ``√(3k − 1)`` at ``k = 1/3`` — they are substituted exactly
    and arb evaluates again (undefined then: nan).  Only for a head arb lacks does sympy
    substitute the values as ``dps + 5``-digit Floats and evaluate."""
    key = frozenset(model.values.items())
    try:  # (sympy refuses to build some undefined values, e.g. Min(y, asin(7/3)))
        for exact in (False, True):
            compiled = _arb_function(expr, key, exact)
            if compiled is None:
                break
            v = _arb_value(compiled, vals, dps)
            if v is not None:
                return v
        else:
            return _NAN
        e = sp.sympify(expr).xreplace(model.values)
        subs = {s: sp.Float(mpmath.nstr(v, dps + 5, strip_zeros=False), dps + 5) for s, v in vals.items()
                if s in e.free_symbols}
        r = e.xreplace(subs).evalf(dps)
    except (ArithmeticError, ValueError, TypeError):
        return _NAN
    if not r.is_number or r.has(sp.nan, sp.zoo, sp.oo, -sp.oo) or not r.is_real:
        return _NAN
    return mpmath.mpf(str(r))


def _min_norm_step(Jv: mpmath.matrix, cv: mpmath.matrix, dps: int) -> mpmath.matrix | None:
    """``J⁺ c`` at ``dps`` digits: ``Jᵀ(JJᵀ)⁻¹c`` at full row rank, else a truncated SVD.

    Rank-deficient Jacobians are the rule on sets such as ``{b_i = L_g V_1 = 0}`` of an
    input map with a kernel direction (the robots' ``{p = q}`` is 3 equations of rank 2),
    where ``JJᵀ`` is singular and Newton must step in the range of ``J`` only.
    """
    try:
        return Jv.T * mpmath.lu_solve(Jv * Jv.T, cv)
    except ZeroDivisionError:
        pass
    U, S, V = mpmath.svd_r(Jv, full_matrices=False, compute_uv=True)
    smax = max((abs(x) for x in S), default=mpmath.mpf(0))
    if not smax > 0:
        return None
    cut = smax * mpmath.mpf(10) ** (-(dps // 2))
    step = mpmath.matrix(Jv.cols, 1)
    for k in range(len(S)):
        if S[k] > cut:
            coef = sum((U[r, k] * cv[r] for r in range(Jv.rows)), mpmath.mpf(0)) / S[k]
            for q in range(Jv.cols):
                step[q] += V[k, q] * coef
    return step


@functools.lru_cache(maxsize=256)
def _jacobian(cs: tuple[sp.Expr, ...], variables: tuple[sp.Symbol, ...]) -> list[list[sp.Expr]]:
    """``∂c/∂v`` of a constraint set (derived once: Newton runs on it for every candidate)."""
    return [[sp.diff(c, v) for v in variables] for c in cs]


def _refine_mp(model: Model, constraint: Sequence[sp.Expr], variables: Sequence[sp.Symbol],
               vals: dict[sp.Symbol, mpmath.mpf], dps: int) -> float | None:
    """Newton (minimum-norm) on the point-value variables at ``dps`` digits; returns ‖c‖ or None."""
    cs = [sp.sympify(c).xreplace(model.values) for c in constraint]
    J = _jacobian(tuple(cs), tuple(variables))
    res = None
    for _ in range(60):
        cv = mpmath.matrix([_eval_mp(c, model, vals, dps) for c in cs])
        res = mpmath.norm(cv)
        if not mpmath.isfinite(res):
            return None
        if res <= mpmath.mpf(10) ** (-(dps - 2)):
            return float(res)
        Jv = mpmath.matrix([[_eval_mp(d, model, vals, dps) for d in row] for row in J])
        step = _min_norm_step(Jv, cv, dps)
        if step is None:
            return None
        for q, v in enumerate(variables):
            vals[v] = vals[v] - step[q]
    return None


def _instant_of(model: Model, v: sp.Symbol) -> tuple[float, int]:
    """``(θ, state index)`` of a point-value variable: a current state or a delayed one."""
    if v in model.state_symbols:
        return 0.0, model.state_symbols.index(v)
    feat = model.features.feature(v)
    if not isinstance(feat, DelayFeature):
        raise UsageError(f"{v} is not a point value of the history")
    return -float(feat.tau), model.states.index(feat.state)


def point_variables(model: Model, exprs: Sequence[sp.Expr]) -> tuple[sp.Symbol, ...]:
    """The point values (current and delayed states) ``exprs`` read, in feature order: the
    variables a re-evaluation may move to put a history on ``{exprs = 0}``."""
    used = set().union(*(model.numeric(e).free_symbols for e in exprs)) if exprs else set()
    feats = model.features
    return tuple(x for x in feats.symbols() if x in used
                 and isinstance(feats.feature(x), StateFeature | DelayFeature))


def reevaluate(
    model: Model,
    margin: sp.Expr,
    scale: sp.Expr,
    hist: History,
    settings: CheckSettings,
    *,
    constraint: Sequence[sp.Expr] = (),
    variables: Sequence[sp.Symbol] = (),
    dps: int = 40,
) -> Reevaluation:
    """Recompute ``margin`` (and ``scale``) on one history independently; see the module docstring.

    ``violated`` is true only if *both* the finer-quadrature float value and the
    ``dps``-digit value are below ``−(abs_tol + rel_tol·scale)``, and (with a
    ``constraint``) the Newton refinement reached ``‖c‖ ≤ 10^{2−dps}``.
    """
    if hist.batch != 1:
        raise UsageError(f"reevaluate takes one history, got a batch of {hist.batch}")
    margin = sp.sympify(margin)
    scale = sp.sympify(scale)
    with mpmath.workdps(dps + 10):
        # features of each expression separately: in a sum, terms can cancel (−x² + |x²| = 0)
        # and a feature the margin needs would go missing (then NaN, never a violation)
        syms: list[sp.Symbol] = []
        # (unsubstituted expressions: a superset of the features, without Model.numeric's
        # slow dict subs — a feature a zero parameter removes is merely computed in vain)
        for e in (margin, scale, *map(sp.sympify, constraint)):
            for s in model.features.of(e):
                if s not in syms:
                    syms.append(s)
        vals = history_features_mp(model, hist, syms)
        residual = None
        detail = []
        if constraint:
            for v in variables:
                if v not in vals:
                    vals[v] = history_features_mp(model, hist, [v])[v]
            residual = _refine_mp(model, constraint, variables, vals, dps)
            if residual is None:
                detail.append(f"Newton refinement onto the constraint set failed at {dps} digits")
            else:
                detail.append(f"moved onto the constraint set at {dps} digits (residual {residual:.1e})")
            # the moved point values become the history's values at their instants (θ = 0 for
            # the current state, −τ for a delayed one: a PC history's point values are free)
            pts = {t: v.copy() for t, v in hist.points.items()}  # the caller's history is not moved
            for v in variables:
                theta, j = _instant_of(model, v)
                if theta not in pts:
                    pts[theta] = hist.value_at(theta).copy()
                pts[theta][0, j] = float(vals[v])
            hist = History(hist.edges, hist.left, hist.right, pts)
        hp = _eval_mp(margin, model, vals, dps)
        hp_scale = _eval_mp(scale, model, vals, dps)
        hp_state = {str(v): mpmath.nstr(vals[v], dps) for v in variables}
    # Finer quadrature in floats, on the (float-rounded) moved history.  With a constraint the
    # float history is only on the set to ~1e-16; the mp value above is the one on the set.
    exprs = {"m": margin, "scale": scale}
    ev = compile_quantities(exprs, model.values, model.features.symbols())
    F = evaluate_features(model, hist, list(ev.features), nodes=max(4 * settings.nodes, 12), subdivide=8)
    out = ev(F)
    fine, fine_scale = float(out["m"][0]), float(out["scale"][0])
    tol_hp = settings.abs_tol + settings.rel_tol * abs(float(hp_scale))
    tol_fine = settings.abs_tol + settings.rel_tol * abs(fine_scale)
    ok_constraint = not constraint or residual is not None
    violated = bool(
        ok_constraint and mpmath.isfinite(hp) and np.isfinite(fine)
        and float(hp) < -tol_hp and fine < -tol_fine
    )
    detail.append(
        f"re-evaluated margin {float(hp):.6g} ({dps} digits, mpmath quadrature) and {fine:.6g} "
        f"(Gauss–Legendre {max(4 * settings.nodes, 12)}×8 per piece); tolerance {tol_hp:.3g}"
    )
    return Reevaluation(
        fine_margin=fine,
        hp_margin=float(hp),
        scale=float(hp_scale),
        tolerance=tol_hp,
        violated=violated,
        features={str(s): float(v) for s, v in vals.items()},
        history=hist,
        detail="; ".join(detail),
        hp_state=hp_state,
        constraint_residual=residual,
    )


def reevaluate_on_set(model: Model, margin: sp.Expr, scale: sp.Expr, hist: History, settings: CheckSettings,
                      constraint: Sequence[sp.Expr], variables: Sequence[sp.Symbol]) -> Reevaluation:
    """:func:`reevaluate` onto ``{constraint = 0}`` moving ``variables`` (the current states), and
    again moving every point value the constraint reads when that does not confirm: Newton in
    the current state alone may cross to another branch of the set (x = 0 of
    ``b = x·(3x(t−τ) − 1)`` from a float ``x(t−τ) ≈ 1/3``)."""
    re = reevaluate(model, margin, scale, hist, settings, constraint=constraint, variables=variables)
    if constraint and not re.violated:
        moved = point_variables(model, constraint)
        if set(moved) != set(variables):
            again = reevaluate(model, margin, scale, hist, settings, constraint=constraint, variables=moved)
            if again.violated:
                return again
    return re
