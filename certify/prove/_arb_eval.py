"""Rigorous interval evaluation of sympy expressions with python-flint ``arb``.

Why intervals with exact endpoints, not plain arb balls: a ball ``[m ± r]`` built as the
hull of ``[0, h]`` has its radius rounded *up* (arb radii carry a 30-bit mantissa), so its
lower end becomes ``-ε`` and ``sqrt``/``log``/``x**(1/3)`` of it is ``nan``.  Every box
touching a domain boundary would then stay undecided forever.  So an interval here is a
pair ``(lo, hi)`` of *exact* arb points (dyadic floats); each operation computes a rigorous
arb ball for the endpoint formula and keeps only ``ball.lower()`` / ``ball.upper()``, which
is outward (directed) rounding done by arb.  Non-monotone functions (sin, cos, atan2) are
evaluated on the hull ball by arb and read back the same way.

Domain errors are ``None`` ("undefined somewhere on the box"): division by an interval
containing 0, sqrt/log/rational powers of intervals reaching below their domain, tan over
a pole, atan2 over the origin.  Any non-finite endpoint is also ``None``.  ``None``
propagates, so a finite final enclosure implies every sub-expression was defined and
finite on the whole box — which is what :mod:`certify.prove.interval` relies on.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from fractions import Fraction
from typing import Any

import sympy
from flint import arb, ctx, fmpq

from certify.errors import UsageError

__all__ = [
    "SMOOTH_HEADS",
    "Compiled",
    "EnclosureError",
    "Interval",
    "Program",
    "arb_evaluator",
    "compile_interval",
    "exact_to_fmpq",
    "hull_ball",
    "point_interval",
    "to_fmpq",
]



class EnclosureError(UsageError):
    """An expression the interval compiler or arb cannot enclose (a function head it does not
    support, or an enclosure that comes out undefined or unbounded).

    A limit of the prover, not bad input: the provers turn it into a ``not_proved`` claim of
    the condition they were attempting (:mod:`certify.prove.model`), and the check's verdicts
    stand.  A :class:`UsageError` still, so callers of :func:`compile_interval` that catch
    that keep working.
    """


Interval = tuple[arb, arb]
"""``(lo, hi)``: exact arb points with ``lo <= hi``; the real numbers between them."""

_ZERO = arb(0)
_ONE = arb(1)


# --------------------------------------------------------------------------- conversions


def to_fmpq(value: object) -> fmpq:
    """Convert an exact number (int, Fraction, fmpq, sympy Rational/Float, ``"p/q"``)
    to ``fmpq``.  Python and sympy floats are converted *exactly* (they are dyadic)."""
    if isinstance(value, fmpq):
        return value
    if isinstance(value, bool):
        raise TypeError(f"value={value!r} is a bool, not a number")
    if isinstance(value, int):
        return fmpq(value)
    if isinstance(value, Fraction):
        return fmpq(value.numerator, value.denominator)
    if isinstance(value, float):
        if value != value or value in (float("inf"), float("-inf")):
            raise ValueError(f"value={value!r} is not finite")
        f = Fraction(value)
        return fmpq(f.numerator, f.denominator)
    if isinstance(value, str):
        f = Fraction(value.strip())
        return fmpq(f.numerator, f.denominator)
    if isinstance(value, sympy.Basic):
        if isinstance(value, sympy.Rational):
            return fmpq(int(value.p), int(value.q))
        if isinstance(value, sympy.Float):
            q = _float_to_fmpq(value)
            if q is None:
                raise ValueError(f"value={value!r} is not finite")
            return q
    raise TypeError(f"value={value!r} ({type(value).__name__}) is not an exact number; "
                    "pass an int, Fraction, sympy Rational or a 'p/q' string")


def _float_to_fmpq(value: sympy.Float) -> fmpq | None:
    """The exact dyadic rational of a sympy Float, or None for nan/inf."""
    sign, man, exp, _bc = value._mpf_
    if man == 0 and exp != 0:  # mpmath encodes nan/inf as man == 0 with a special exp
        return None
    num = -int(man) if sign else int(man)
    if exp >= 0:
        return fmpq(num * 2**exp)
    return fmpq(num, 2 ** (-exp))


def exact_to_fmpq(x: arb) -> fmpq:
    """The exact rational value of an exact (radius 0), finite arb point."""
    if not (x.is_exact() and x.is_finite()):
        raise ValueError(f"{x!r} is not an exact finite point")
    man, exp = x.mid().man_exp()
    man_i, exp_i = int(man), int(exp)
    if exp_i >= 0:
        return fmpq(man_i * 2**exp_i)
    return fmpq(man_i, 2 ** (-exp_i))


def point_interval(q: fmpq) -> Interval:
    """The tightest interval with exact arb endpoints containing the rational ``q``."""
    b = arb(q)
    return (b.lower(), b.upper())


def rational_interval(lo: fmpq, hi: fmpq) -> Interval:
    """An interval with exact arb endpoints containing ``[lo, hi]`` (outward rounded)."""
    return (arb(lo).lower(), arb(hi).upper())


def hull_ball(iv: Interval) -> arb:
    """An arb ball containing the interval (the union of its two exact endpoints)."""
    return iv[0].union(iv[1])


def _from_ball(b: arb) -> Interval | None:
    if not b.is_finite():
        return None
    return (b.lower(), b.upper())


# --------------------------------------------------------------------------- operations
# Each takes intervals and returns an interval or None (undefined / non-finite).


def _add(a: Interval, b: Interval) -> Interval:
    return ((a[0] + b[0]).lower(), (a[1] + b[1]).upper())


def _mul(a: Interval, b: Interval) -> Interval:
    # the endpoint products that can be extreme, chosen by the signs of the (exact)
    # endpoints: two products instead of four unless both intervals straddle 0
    a0, a1 = a
    b0, b1 = b
    if a0 >= 0:
        if b0 >= 0:
            return ((a0 * b0).lower(), (a1 * b1).upper())
        if b1 <= 0:
            return ((a1 * b0).lower(), (a0 * b1).upper())
        return ((a1 * b0).lower(), (a1 * b1).upper())
    if a1 <= 0:
        if b0 >= 0:
            return ((a0 * b1).lower(), (a1 * b0).upper())
        if b1 <= 0:
            return ((a1 * b1).lower(), (a0 * b0).upper())
        return ((a0 * b1).lower(), (a0 * b0).upper())
    if b0 >= 0:
        return ((a0 * b1).lower(), (a1 * b1).upper())
    if b1 <= 0:
        return ((a1 * b0).lower(), (a0 * b0).upper())
    p, q = a0 * b1, a1 * b0
    r, s = a0 * b0, a1 * b1
    lo = p.lower() if p.lower() < q.lower() else q.lower()
    hi = r.upper() if r.upper() > s.upper() else s.upper()
    return (lo, hi)


def _recip(a: Interval) -> Interval | None:
    # 1/x is unbounded (undefined at 0) on any interval reaching 0: never a finite answer.
    if a[0] <= 0 <= a[1]:
        return None
    return ((_ONE / a[1]).lower(), (_ONE / a[0]).upper())


def _powi(a: Interval, n: int) -> Interval | None:
    """x**n for an integer n: monotone for odd n; the tight even-power enclosure
    (lower end exactly 0 when the interval contains 0), not x·x."""
    if n == 0:
        return (_ONE, _ONE)
    if n < 0:
        p = _powi(a, -n)
        return None if p is None else _recip(p)
    lo, hi = a
    if n % 2 == 1 or lo >= 0:
        return ((lo**n).lower(), (hi**n).upper())
    if hi <= 0:
        return ((hi**n).lower(), (lo**n).upper())
    m = -lo if -lo > hi else hi
    return (_ZERO, (m**n).upper())


def _rpow(a: Interval, p: int, q: int) -> Interval | None:
    """x**(p/q), q > 1: sympy's principal power is real only for x >= 0 (x > 0 if p < 0),
    and increasing there for p > 0."""
    if p < 0:
        r = _rpow(a, -p, q)
        return None if r is None else _recip(r)
    lo, hi = a
    if lo < 0:
        return None
    e = fmpq(p, q)
    lo_end = _ZERO if lo == 0 else (lo**e).lower()
    hi_end = _ZERO if hi == 0 else (hi**e).upper()
    return (lo_end, hi_end)


def _sqrt(a: Interval) -> Interval | None:
    if a[0] < 0:
        return None
    return (a[0].sqrt().lower(), a[1].sqrt().upper())


def _increasing(fn: Callable[[arb], arb]) -> Callable[[Interval], Interval | None]:
    def op(a: Interval) -> Interval | None:
        return (fn(a[0]).lower(), fn(a[1]).upper())

    return op


def _log(a: Interval) -> Interval | None:
    if a[0] <= 0:
        return None
    return (a[0].log().lower(), a[1].log().upper())


def _asin(a: Interval) -> Interval | None:
    if a[0] < -1 or a[1] > 1:
        return None
    return (a[0].asin().lower(), a[1].asin().upper())


def _acos(a: Interval) -> Interval | None:
    if a[0] < -1 or a[1] > 1:
        return None
    return (a[1].acos().lower(), a[0].acos().upper())


def _may_contain(a: Interval, offset: arb, period: arb) -> bool:
    """Conservatively: does [lo, hi] contain a point offset + k·period (k integer)?
    False is certain; True may be spurious (which only loosens a bound)."""
    t0 = ((a[0] - offset) / period).lower()
    t1 = ((a[1] - offset) / period).upper()
    return bool(t0.ceil().upper() <= t1.floor().lower()) or not (
        t0.is_finite() and t1.is_finite()
    )


def _sin(a: Interval) -> Interval | None:
    pi = arb.pi()
    s0, s1 = a[0].sin(), a[1].sin()
    lo = min(s0.lower(), s1.lower())
    hi = max(s0.upper(), s1.upper())
    if _may_contain(a, pi / 2, 2 * pi):
        hi = _ONE
    if _may_contain(a, -pi / 2, 2 * pi):
        lo = -_ONE
    return (max(lo, -_ONE), min(hi, _ONE))


def _cos(a: Interval) -> Interval | None:
    # cos x = sin(x + π/2); the shift is rounded outward, so the enclosure stays rigorous.
    h = arb.pi() / 2
    return _sin(((a[0] + h).lower(), (a[1] + h).upper()))


def _tan(a: Interval) -> Interval | None:
    pi = arb.pi()
    if _may_contain(a, pi / 2, pi):
        return None  # a pole may lie in the box: tan is unbounded there
    return (a[0].tan().lower(), a[1].tan().upper())


def _cosh(a: Interval) -> Interval | None:
    lo, hi = a
    if lo >= 0:
        return (lo.cosh().lower(), hi.cosh().upper())
    if hi <= 0:
        return (hi.cosh().lower(), lo.cosh().upper())
    m = -lo if -lo > hi else hi
    return (_ONE, m.cosh().upper())


def _abs(a: Interval) -> Interval:
    lo, hi = a
    if lo >= 0:
        return a
    if hi <= 0:
        return (-hi, -lo)
    return (_ZERO, -lo if -lo > hi else hi)


def _min2(a: Interval, b: Interval) -> Interval:
    return (min(a[0], b[0]), min(a[1], b[1]))


def _max2(a: Interval, b: Interval) -> Interval:
    return (max(a[0], b[0]), max(a[1], b[1]))


def _atan2(y: Interval, x: Interval) -> Interval | None:
    # sympy's atan2(0, 0) is nan, arb's is 0: undefined at the origin, say so.
    if y[0] <= 0 <= y[1] and x[0] <= 0 <= x[1]:
        return None
    # arb's ball atan2 returns the whole [-π, π] when the ball crosses the cut x < 0, y = 0.
    return _from_ball(arb.atan2(hull_ball(y), hull_ball(x)))


_UNARY: dict[type, Callable[[Interval], Interval | None]] = {
    sympy.sin: _sin,
    sympy.cos: _cos,
    sympy.tan: _tan,
    sympy.exp: _increasing(arb.exp),
    sympy.log: _log,
    sympy.tanh: _increasing(arb.tanh),
    sympy.atan: _increasing(arb.atan),
    sympy.sinh: _increasing(arb.sinh),
    sympy.cosh: _cosh,
    sympy.asinh: _increasing(arb.asinh),
    sympy.asin: _asin,
    sympy.acos: _acos,
    sympy.Abs: _abs,
}

SMOOTH_HEADS: frozenset[type] = frozenset(
    {sympy.sin, sympy.cos, sympy.tan, sympy.exp, sympy.log, sympy.tanh, sympy.atan,
     sympy.sinh, sympy.cosh, sympy.asinh, sympy.asin, sympy.acos}
)
"""Function heads that are analytic on the open interior of their domain.  The centred
(mean-value) form is only used for expressions built from these, + − × ÷ and powers:
Abs/Min/Max are not differentiable and atan2 jumps across its cut (a finite gradient
there would give a *wrong* mean-value enclosure)."""

SUPPORTED = ("+ − × ÷, integer and rational powers, sqrt, "
             + ", ".join(sorted(f.__name__ for f in _UNARY))
             + ", atan2, Min, Max, pi, E, Integer/Rational/Float constants")


# --------------------------------------------------------------------------- compiler


class Program:
    """A flat instruction list over registers; registers 0..n-1 hold the inputs.

    Built by one walk of the sympy tree with common sub-expressions shared (equal sympy
    nodes map to one register); a subclass compiles each new node (``_walk_new``) and says
    what the registers hold when called.  Constants are kept as values, materialised at call
    time so that the working precision of the call applies to π and e.
    """

    __slots__ = ("_consts", "_nreg", "_out", "_steps", "n_inputs")

    def __init__(self, expr: sympy.Expr, symbols: Sequence[sympy.Symbol]):
        self.n_inputs = len(symbols)
        self._steps: list[tuple[int, Callable[..., Any], tuple[int, ...]]] = []
        self._consts: list[tuple[int, object]] = []
        memo: dict[sympy.Basic, int] = {s: i for i, s in enumerate(symbols)}
        self._nreg = self.n_inputs
        self._out = self._walk(sympy.sympify(expr), memo)

    def _new(self) -> int:
        self._nreg += 1
        return self._nreg - 1

    def _const(self, value: object) -> int:
        r = self._new()
        self._consts.append((r, value))
        return r

    def _emit(self, fn: Callable[..., Any], args: tuple[int, ...]) -> int:
        assert len(args) in (1, 2), "operations are unary or binary"
        r = self._new()
        self._steps.append((r, fn, args))
        return r

    def _walk(self, e: sympy.Basic, memo: dict[sympy.Basic, int]) -> int:
        if e in memo:
            return memo[e]
        r = self._walk_new(e, memo)
        memo[e] = r
        return r

    def _walk_new(self, e: sympy.Basic, memo: dict[sympy.Basic, int]) -> int:
        raise NotImplementedError


class Compiled(Program):
    """The interval program of ``expr`` (:class:`Program`): call with a sequence of intervals,
    one per symbol."""

    __slots__ = ("_const_cache", "smooth")

    def __init__(self, expr: sympy.Expr, symbols: Sequence[sympy.Symbol]):
        self._const_cache: dict[int, list[tuple[int, Interval]] | None] = {}
        self.smooth = True
        super().__init__(expr, symbols)

    def _walk_new(self, e: sympy.Basic, memo: dict[sympy.Basic, int]) -> int:
        if isinstance(e, sympy.Symbol):
            raise _unsupported(e, "a symbol that is not in the box")
        if isinstance(e, sympy.Rational):  # Integer is a Rational
            return self._const(fmpq(int(e.p), int(e.q)))
        if isinstance(e, sympy.Float):
            q = _float_to_fmpq(e)
            return self._const(q if q is not None else "nan")
        if e is sympy.pi:
            return self._const("pi")
        if e is sympy.E:
            return self._const("e")
        if e in (sympy.nan, sympy.zoo, sympy.oo, -sympy.oo, sympy.I):
            # non-real or non-finite (sympy writes sqrt(-2) as sqrt(2)*I): undefined as a
            # real margin, so it can never be certified
            return self._const("nan")
        if isinstance(e, sympy.Add):
            args = [self._walk(a, memo) for a in e.args]
            r = args[0]
            for a in args[1:]:
                r = self._emit(_add, (r, a))
            return r
        if isinstance(e, sympy.Mul):
            args = [self._walk(a, memo) for a in e.args]
            r = args[0]
            for a in args[1:]:
                r = self._emit(_mul, (r, a))
            return r
        if isinstance(e, sympy.Pow):
            return self._walk_pow(e, memo)
        if isinstance(e, (sympy.Min, sympy.Max)):
            self.smooth = False
            fn = _min2 if isinstance(e, sympy.Min) else _max2
            args = [self._walk(a, memo) for a in e.args]
            r = args[0]
            for a in args[1:]:
                r = self._emit(fn, (r, a))
            return r
        if isinstance(e, sympy.atan2):
            self.smooth = False
            y, x = (self._walk(a, memo) for a in e.args)
            return self._emit(_atan2, (y, x))
        head = type(e)
        if isinstance(e, sympy.Function) and len(e.args) == 1:
            for cls, fn in _UNARY.items():
                if head is cls:
                    if cls not in SMOOTH_HEADS:
                        self.smooth = False
                    return self._emit(fn, (self._walk(e.args[0], memo),))
        raise _unsupported(e, f"{head.__name__}")

    def _walk_pow(self, e: sympy.Pow, memo: dict[sympy.Basic, int]) -> int:
        base, ex = e.args
        if isinstance(ex, sympy.Float):
            q = _float_to_fmpq(ex)
            if q is None:
                return self._const("nan")
            ex = sympy.Rational(int(q.p), int(q.q))
        if isinstance(ex, sympy.Integer):
            n = int(ex)
            b = self._walk(base, memo)
            return self._emit(lambda a, n=n: _powi(a, n), (b,))
        if isinstance(ex, sympy.Rational):
            p, q = int(ex.p), int(ex.q)
            b = self._walk(base, memo)
            if q == 2 and p == 1:
                return self._emit(_sqrt, (b,))
            if q == 2 and p == -1:
                return self._emit(lambda a: None if (s := _sqrt(a)) is None else _recip(s),
                                  (b,))
            return self._emit(lambda a, p=p, q=q: _rpow(a, p, q), (b,))
        if base is sympy.E:
            return self._emit(_UNARY[sympy.exp], (self._walk(ex, memo),))
        # b**e with a non-constant exponent: exp(e·log b), defined for b > 0 only.
        return self._walk(sympy.exp(ex * sympy.log(base), evaluate=False), memo)

    def _constants(self) -> list[tuple[int, Interval]] | None:
        """The constants' intervals at the current working precision (cached per precision:
        rationals and π/e round differently at different precisions)."""
        prec = ctx.prec
        hit = self._const_cache.get(prec)
        if hit is not None or prec in self._const_cache:
            return hit
        out: list[tuple[int, Interval]] | None = []
        for r, value in self._consts:
            if value == "pi":
                b = arb.pi()
                out.append((r, (b.lower(), b.upper())))
            elif value == "e":
                b = arb.const_e()
                out.append((r, (b.lower(), b.upper())))
            elif value == "nan":
                out = None  # a nan constant: the expression is undefined, never provable
                break
            else:
                out.append((r, point_interval(value)))  # type: ignore[arg-type]
        self._const_cache[prec] = out
        return out

    def __call__(self, inputs: Sequence[Interval]) -> Interval | None:
        regs: list[Interval | None] = [None] * self._nreg
        regs[: self.n_inputs] = inputs
        consts = self._constants()
        if consts is None:
            return None
        for r, iv in consts:
            regs[r] = iv
        for r, fn, args in self._steps:
            # every operation is unary or binary (the compiler folds n-ary + and ×)
            v = fn(regs[args[0]], regs[args[1]]) if len(args) == 2 else fn(regs[args[0]])
            if v is None or not (v[0].is_finite() and v[1].is_finite()):
                return None
            regs[r] = v
        return regs[self._out]


#: heads the functional calculus produces by differentiating Min/Max/Abs/sign, not typed by users
_DERIVED_HEADS = {"Heaviside": "Min/Max", "sign": "Abs", "DiracDelta": "Heaviside or sign"}


def _unsupported(e: sympy.Basic, what: str) -> Exception:
    if isinstance(e, sympy.Symbol):  # the caller's box does not name it: a usage error
        return UsageError(f"cannot enclose {e!r}: {what} is not supported; supported are {SUPPORTED}")
    origin = _DERIVED_HEADS.get(type(e).__name__)
    why = f" (it comes from differentiating {origin})" if origin else ""
    return EnclosureError(f"cannot enclose {e!r} in interval arithmetic: {what} is not "
                          f"supported{why}; supported are {SUPPORTED}")


def compile_interval(expr: sympy.Expr, symbols: Sequence[sympy.Symbol]) -> Compiled:
    """Compile ``expr`` over ``symbols`` into an interval function (see :class:`Compiled`).

    Raises :class:`EnclosureError` (a ``UsageError``) for unsupported heads, ``UsageError``
    for free symbols not in ``symbols``.
    """
    return Compiled(expr, tuple(symbols))


def arb_evaluator(expr: sympy.Expr, symbols: Sequence[sympy.Symbol]) -> Callable[..., arb]:
    """Compile ``expr`` into a function of arb balls, one per symbol, returning an arb ball
    that contains every value of ``expr`` on the product of the balls.

    The result is ``arb('nan')`` (never a wrong finite ball) when the expression may be
    undefined on the balls: division by a ball containing 0, sqrt/log/fractional power
    below the domain, tan over a pole, atan2 over the origin, a nan constant.
    Evaluation uses the working precision in effect (``flint.ctx.prec``).
    """
    compiled = compile_interval(expr, symbols)

    def evaluate(*balls: arb) -> arb:
        if len(balls) == 1 and isinstance(balls[0], (list, tuple)):
            balls = tuple(balls[0])
        if len(balls) != compiled.n_inputs:
            raise UsageError(f"expected {compiled.n_inputs} balls, got {len(balls)}")
        ivs = []
        for b in balls:
            b = b if isinstance(b, arb) else arb(b)
            if not b.is_finite():
                return arb("nan")
            ivs.append((b.lower(), b.upper()))
        out = compiled(ivs)
        return arb("nan") if out is None else hull_ball(out)

    return evaluate


def working_precision(prec: int):
    """Context manager setting flint's working precision (bits)."""
    return ctx.workprec(prec)
