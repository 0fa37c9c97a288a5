"""Linearization of a model at its equilibrium: the characteristic data of a linear DDE.

The network of eq. (1), ``ẋ_i = f_i(x_t) + g_i(x_t) u_i``, is linearized at the model's
equilibrium ``x*`` (each subsystem's ``equilibrium``, default the origin) in *open loop*,
``u = 0``: the linearization is the one of ``f`` alone.  The paper's controllers are not
linearized — Sontag's formula (6), the QP filter (11) and the sliding-mode law (15) are in
general not differentiable at the equilibrium, where ``L_gV`` vanishes.

Every feature of a history that ``f`` reads becomes one term of the linear DDE

    ẋ(t) = A0 x(t) + Σ_k A_k x(t − τ_k) + Σ_m ∫_{a_m}^{b_m} A_m(θ) x(t + θ) dθ,

by sympy differentiation of the model's own expressions with respect to the feature
symbols of :mod:`certify.model.features`: the current state gives ``A0``, a point value
``delay(x, τ)`` a column of ``A_τ``, and an integral feature ``∫_a^b q(φ(θ), θ) dθ`` the
kernel ``∂f/∂I · ∂q/∂x(x*, θ)`` on ``[a, b]`` (a double integral ``∫_{-τ}^0∫_s^0 q`` is
``∫_{-τ}^0 (θ + τ) q(φ(θ)) dθ``).  Everything is exact (parameters are substituted by
their exact rational values); the characteristic function is then

    Δ(λ) = λI − A0 − Σ_k A_k e^{−λτ_k} − Σ_m ∫_{a_m}^{b_m} A_m(θ) e^{λθ} dθ.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from certify.errors import ModelError
from certify.model.features import (
    THETA,
    DelayFeature,
    DoubleIntegralFeature,
    IntegralFeature,
    StateFeature,
)
from certify.model.system import Model

__all__ = ["CharacteristicData", "Kernel", "characteristic_data", "linearize"]

#: sympy heads whose derivative is not defined where their argument vanishes (or ties)
_KINKS = (sp.Abs, sp.sign, sp.Heaviside, sp.floor, sp.ceiling, sp.DiracDelta)
_TIES = (sp.Max, sp.Min)

#: a polynomial×exponential kernel entry: [(coefficient, power m, rate c)] for Σ coef θ^m e^{cθ}
Terms = list[tuple[sp.Expr, int, sp.Expr]]


@dataclass(frozen=True)
class Kernel:
    """A distributed term ``∫_a^b A(θ) x(t + θ) dθ``; ``A`` is an exact matrix in θ."""

    a: sp.Expr
    b: sp.Expr
    A: sp.ImmutableMatrix

    @property
    def terms(self) -> list[list[Terms | None]]:
        """Each entry as Σ coef·θ^m·e^{cθ} (``None``: not of that form, see :func:`poly_exp_terms`)."""
        return [[poly_exp_terms(self.A[i, j]) for j in range(self.A.cols)] for i in range(self.A.rows)]

    @property
    def poly_exp(self) -> bool:
        """Every entry polynomial × exponential: closed-form integrals apply."""
        return all(t is not None for row in self.terms for t in row)

    def numeric(self) -> Callable[[np.ndarray], np.ndarray]:
        """θ (array) ↦ A(θ) as an array of shape (len θ, n, n)."""
        n = self.A.rows

        entries = [[sp.lambdify(THETA, self.A[i, j], modules="numpy") for j in range(n)]
                   for i in range(n)]

        def evaluate(theta: np.ndarray) -> np.ndarray:
            th = np.atleast_1d(np.asarray(theta, dtype=float))
            out = np.empty((th.size, n, n))
            for i in range(n):
                for j in range(n):
                    out[:, i, j] = np.broadcast_to(entries[i][j](th), th.shape)  # constants too
            return out

        return evaluate


@dataclass(frozen=True)
class CharacteristicData:
    """The linear DDE of a linearization (exact sympy entries); see the module docstring."""

    states: tuple[str, ...]
    A0: sp.ImmutableMatrix
    delays: tuple[tuple[sp.Expr, sp.ImmutableMatrix], ...] = ()
    kernels: tuple[Kernel, ...] = ()
    #: what the inputs were set to (the linearization is of the open loop)
    inputs: str = "open loop (u = 0)"
    equilibrium: tuple[sp.Expr, ...] = field(default=())

    @property
    def n(self) -> int:
        return self.A0.rows

    @property
    def tau_max(self) -> float:
        """The farthest point back any term reads (the length of the generator's interval)."""
        out = [float(t) for t, _ in self.delays] + [float(-k.a) for k in self.kernels]
        return max(out, default=0.0)

    def numeric(self) -> NumericData:
        return NumericData(
            A0=_float_matrix(self.A0),
            delays=tuple((float(t), _float_matrix(A)) for t, A in self.delays),
            kernels=tuple((float(k.a), float(k.b), k.numeric(), _float_terms(k)) for k in self.kernels),
        )


@dataclass(frozen=True)
class NumericData:
    """Float copies of :class:`CharacteristicData` for the spectral method and Newton."""

    A0: np.ndarray
    delays: tuple[tuple[float, np.ndarray], ...]
    #: (a, b, θ ↦ A(θ), poly×exp terms per entry or None)
    kernels: tuple[tuple[float, float, Callable[[np.ndarray], np.ndarray], list | None], ...]

    @property
    def n(self) -> int:
        return self.A0.shape[0]

    @property
    def tau_max(self) -> float:
        return max([t for t, _ in self.delays] + [-a for a, *_ in self.kernels], default=0.0)


def _float_matrix(A: sp.Matrix) -> np.ndarray:
    return np.array([[float(A[i, j]) for j in range(A.cols)] for i in range(A.rows)], dtype=float)


def _float_terms(k: Kernel) -> list | None:
    if not k.poly_exp:
        return None
    return [[[(float(c), m, float(r)) for c, m, r in entry] for entry in row] for row in k.terms]


def poly_exp_terms(expr: sp.Expr) -> Terms | None:
    """``expr(θ)`` as ``[(coef, m, c)]`` with ``expr = Σ coef·θ^m·e^{cθ}``, or ``None``.

    coef and c are constants (free of θ); m ≥ 0 an integer.  Such kernels have
    closed-form integrals ``∫_a^b θ^m e^{μθ} dθ`` (integration by parts), which the
    rigorous enclosure evaluates in arb.
    """
    e = sp.expand(sp.sympify(expr), power_exp=True, mul=True, power_base=False, log=False)
    out: Terms = []
    for term in sp.Add.make_args(e):
        if term == 0:
            continue
        coef, dep = term.as_independent(THETA, as_Add=False)
        m, rate = 0, sp.Integer(0)
        for fac in sp.Mul.make_args(sp.powsimp(dep)):
            if fac == 1:
                continue
            if fac == THETA:
                m += 1
            elif fac.is_Pow and fac.base == THETA and fac.exp.is_Integer and fac.exp > 0:
                m += int(fac.exp)
            elif isinstance(fac, sp.exp) or (fac.is_Pow and fac.base == sp.E):
                arg = fac.args[0] if isinstance(fac, sp.exp) else fac.exp
                c = sp.simplify(arg / THETA)
                if c.has(THETA) or not c.is_real:
                    return None
                rate += c
            else:
                return None
        out.append((coef, m, rate))
    return out


def _at(expr: sp.Expr, point: dict) -> sp.Expr:
    return sp.sympify(expr).xreplace(point)


def _check_smooth(expr: sp.Expr, point: dict, where: str) -> None:
    """A clear error where ``expr`` has a kink at the equilibrium (|·|, sign, max/min ties)."""
    for node in sp.preorder_traversal(expr):
        if isinstance(node, _KINKS):
            if sp.simplify(_at(node.args[0], point)) == 0:
                raise ModelError(
                    f"f is not differentiable at the equilibrium: {sp.sstr(node)} has a kink "
                    "there (its argument vanishes), so there is no linearization", where)
        elif isinstance(node, _TIES):
            vals = [sp.simplify(_at(a, point)) for a in node.args]
            if len(set(vals)) < len(vals):
                raise ModelError(
                    f"f is not differentiable at the equilibrium: {sp.sstr(node)} has tied "
                    "arguments there, so there is no linearization", where)
        elif isinstance(node, sp.Piecewise):
            raise ModelError("f uses a piecewise expression; certify does not linearize it", where)


def _short(value: sp.Expr) -> str:
    text = sp.sstr(value)
    return text if len(text) <= 40 else f"{float(value):.6g}"


def _finite(value: sp.Expr, what: str, where: str) -> sp.Expr:
    value = sp.nsimplify(value) if value.has(sp.Float) else sp.simplify(value)
    if value.has(sp.nan, sp.zoo, sp.oo, -sp.oo) or not value.is_real:
        raise ModelError(f"{what} is not a finite real number at the equilibrium ({sp.sstr(value)}): "
                         "f is not differentiable there", where)
    return value


def linearize(model: Model) -> CharacteristicData:
    """The characteristic data of ``model`` linearized at ``x*`` in open loop (module docstring).

    Raises :class:`~certify.errors.ModelError` when ``x*`` is not an equilibrium of the
    open loop (``f(x*) ≠ 0``) or ``f`` is not differentiable there.
    """
    table = model.features
    states = model.states
    n = len(states)
    index = {s: j for j, s in enumerate(states)}
    xstar = {sym: e for sub in model.subsystems for sym, e in zip(sub.symbols, sub.equilibrium)}
    eq_of = {s: xstar[table.states[s]] for s in states}
    f = [model.numeric(e) for sub in model.subsystems for e in sub.f]
    where = f"{model.source}: linearization at x*"
    used: list[sp.Symbol] = table.closure(set().union(*(e.free_symbols for e in f)) if f else set())
    # every feature at the equilibrium: point values x*, integrals of q(x*, θ)
    point: dict[sp.Symbol, sp.Expr] = {}
    for sym in used:
        feat = table.feature(sym)
        if isinstance(feat, StateFeature | DelayFeature):
            point[sym] = eq_of[feat.state]
        elif isinstance(feat, IntegralFeature):
            point[sym] = sp.integrate(model.numeric(feat.integrand).xreplace(xstar), (THETA, feat.a, feat.b))
        elif isinstance(feat, DoubleIntegralFeature):
            point[sym] = model.numeric(feat.integrand).xreplace(xstar) * feat.tau ** 2 / 2
    for i, e in enumerate(f):
        _check_smooth(e, point, f"{where}, f[{states[i]}]")
        r = _finite(_at(e, point), f"f[{states[i]}]", where)
        if r != 0:
            raise ModelError(
                f"x* = ({', '.join(sp.sstr(eq_of[s]) for s in states)}) is not an equilibrium of the "
                f"open loop (u = 0): f[{states[i]}](x*) = {_short(r)} ≠ 0; give the subsystem's "
                "equilibrium = [...]", where)
    A0 = sp.zeros(n, n)
    delays: dict[sp.Expr, sp.Matrix] = {}
    kernels: dict[tuple[sp.Expr, sp.Expr], sp.Matrix] = {}
    for i, e in enumerate(f):
        for sym in used:
            if sym not in e.free_symbols:
                continue
            d = _finite(_at(sp.diff(e, sym), point), f"∂f[{states[i]}]/∂{sym}", where)
            _check_smooth(sp.diff(e, sym), point, f"{where}, ∂f[{states[i]}]/∂{sym}")
            if d == 0:
                continue
            feat = table.feature(sym)
            if isinstance(feat, StateFeature):
                A0[i, index[feat.state]] += d
            elif isinstance(feat, DelayFeature):
                delays.setdefault(feat.tau, sp.zeros(n, n))[i, index[feat.state]] += d
            else:
                if isinstance(feat, IntegralFeature):
                    q, a, b, w = feat.integrand, feat.a, feat.b, sp.Integer(1)
                else:
                    q, a, b, w = feat.integrand, -feat.tau, sp.Integer(0), THETA + feat.tau
                q = model.numeric(q)
                K = kernels.setdefault((a, b), sp.zeros(n, n))
                for s in states:
                    x = table.states[s]
                    if x not in q.free_symbols:
                        continue
                    dq = sp.diff(q, x)
                    _check_smooth(dq, xstar, f"{where}, integrand {sp.sstr(q)}")
                    K[i, index[s]] += sp.simplify(d * w * dq.xreplace(xstar))
    return CharacteristicData(
        states=tuple(states),
        A0=sp.ImmutableMatrix(A0),
        delays=tuple((t, sp.ImmutableMatrix(A))
                     for t, A in sorted(delays.items(), key=lambda kv: float(kv[0]))
                     if any(v != 0 for v in A)),
        kernels=tuple(Kernel(a, b, sp.ImmutableMatrix(K)) for (a, b), K in
                      sorted(kernels.items(), key=lambda kv: (float(kv[0][0]), float(kv[0][1])))
                      if any(v != 0 for v in K)),
        equilibrium=tuple(eq_of[s] for s in states),
    )


def characteristic_data(A0, delays=(), kernels=()) -> CharacteristicData:
    """Characteristic data from matrices (the Python API, without a model file).

    ``delays``: ``[(τ, A)]``; ``kernels``: ``[(a, b, A(θ))]`` with ``A(θ)`` a matrix of
    sympy expressions in :data:`~certify.model.features.THETA`.  Numbers are made exact
    (floats via their shortest repr).
    """
    def ex(v):
        v = sp.sympify(v)
        return sp.Rational(repr(float(v))) if isinstance(v, sp.Float) else v

    def mat(M):
        return sp.ImmutableMatrix(sp.Matrix(M).applyfunc(ex))

    A0 = mat(A0)
    return CharacteristicData(
        states=tuple(f"x{j + 1}" for j in range(A0.rows)),
        A0=A0,
        delays=tuple((ex(t), mat(A)) for t, A in delays),
        kernels=tuple(Kernel(ex(a), ex(b), mat(A)) for a, b, A in kernels),
        equilibrium=tuple(sp.Integer(0) for _ in range(A0.rows)),
    )
