"""Rigorous truncated Taylor series of sympy expressions with python-flint ``arb_series``.

An expression is compiled once into a flat instruction list (equal sub-expressions share one
register, as in :mod:`certify.prove._arb_eval`) and evaluated on ``arb_series`` inputs.  By
arb's contract every operation returns balls that contain the exact result for every choice
of inputs inside the input balls, so when the inputs are the Taylor series of the arguments at
a point ``μ`` taken from a ball ``X``, coefficient ``k`` of the output encloses
``f^{(k)}(μ)/k!`` for *every* ``μ ∈ X`` — the enclosure of a Lagrange remainder over an
interval, without differentiating symbolically.

A function that is not analytic somewhere on the ball (``sqrt``/``log`` of a series whose value
ball reaches 0, a division by a ball containing 0, ``asin`` at ±1, ``tan`` at a pole) comes
out as non-finite coefficients (arb's indeterminate balls propagate), and :meth:`Series.__call__`
returns ``None``.  Non-analytic heads (``Abs``, ``Min``, ``Max``, ``atan2``) are refused at
compile time: a Taylor expansion through them would be wrong, not merely loose.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import sympy
from flint import arb, arb_series, fmpq

from certify.prove._arb_eval import Program, _float_to_fmpq

__all__ = ["Series", "SeriesUnsupported", "compile_series"]


class SeriesUnsupported(ValueError):
    """The expression has a head the series evaluator does not expand (it is not analytic,
    or not implemented); the caller decides by another argument or not at all."""


def _sinh(s: arb_series) -> arb_series:
    return (s.exp() - (-s).exp()) / 2


def _cosh(s: arb_series) -> arb_series:
    return (s.exp() + (-s).exp()) / 2


def _tanh(s: arb_series) -> arb_series:
    return 1 - 2 / ((2 * s).exp() + 1)


def _asinh(s: arb_series) -> arb_series:
    return (s + (s * s + 1).sqrt()).log()


_UNARY: dict[type, Callable[[arb_series], arb_series]] = {
    sympy.exp: arb_series.exp,
    sympy.log: arb_series.log,
    sympy.sin: arb_series.sin,
    sympy.cos: arb_series.cos,
    sympy.tan: arb_series.tan,
    sympy.atan: arb_series.atan,
    sympy.asin: arb_series.asin,
    sympy.acos: arb_series.acos,
    sympy.sinh: _sinh,
    sympy.cosh: _cosh,
    sympy.tanh: _tanh,
    sympy.asinh: _asinh,
}


def _rpow(p: int, q: int) -> Callable[[arb_series], arb_series]:
    if (p, q) == (1, 2):
        return arb_series.sqrt
    if (p, q) == (-1, 2):
        return arb_series.rsqrt
    # b^(p/q) = exp((p/q)·log b): analytic where b > 0, which is where it is expanded
    return lambda s: (s.log() * arb(fmpq(p, q))).exp()


class Series(Program):
    """``expr`` compiled over ``symbols`` (:class:`~certify.prove._arb_eval.Program`); call with
    one ``arb_series`` per symbol, all of the same length ``n``, to get the expression's series
    of length ``n`` (or ``None``, see the module docstring).  The working precision is flint's
    ``ctx.prec`` at call time."""

    __slots__ = ()

    def _fold(self, op: Callable[..., arb_series], args: tuple, memo: dict[sympy.Basic, int]) -> int:
        regs = [self._walk(a, memo) for a in args]
        r = regs[0]
        for a in regs[1:]:
            r = self._emit(op, (r, a))
        return r

    def _walk_new(self, e: sympy.Basic, memo: dict[sympy.Basic, int]) -> int:
        if isinstance(e, sympy.Symbol):
            raise SeriesUnsupported(f"the symbol {e} is not an input")
        if isinstance(e, sympy.Rational):
            return self._const(fmpq(int(e.p), int(e.q)))
        if isinstance(e, sympy.Float):
            q = _float_to_fmpq(e)
            if q is None:
                raise SeriesUnsupported(f"the constant {e} is not finite")
            return self._const(q)
        if e is sympy.pi or e is sympy.E:
            return self._const(e)
        if isinstance(e, sympy.Add):
            return self._fold(arb_series.__add__, e.args, memo)
        if isinstance(e, sympy.Mul):
            return self._fold(arb_series.__mul__, e.args, memo)
        if isinstance(e, sympy.Pow):
            base, ex = e.args
            if isinstance(ex, sympy.Float) and (q := _float_to_fmpq(ex)) is not None:
                ex = sympy.Rational(int(q.p), int(q.q))
            if isinstance(ex, sympy.Integer):
                return self._emit(lambda s, n=int(ex): s ** n, (self._walk(base, memo),))
            if isinstance(ex, sympy.Rational):
                return self._emit(_rpow(int(ex.p), int(ex.q)), (self._walk(base, memo),))
            if base is sympy.E:
                return self._emit(arb_series.exp, (self._walk(ex, memo),))
            return self._walk(sympy.exp(ex * sympy.log(base), evaluate=False), memo)
        fn = _UNARY.get(type(e))
        if fn is not None and len(e.args) == 1:
            return self._emit(fn, (self._walk(e.args[0], memo),))
        raise SeriesUnsupported(f"{type(e).__name__} is not expanded in Taylor series ({e})")

    def __call__(self, inputs: Sequence[arb_series]) -> arb_series | None:
        if len(inputs) != self.n_inputs:
            raise ValueError(f"expected {self.n_inputs} series, got {len(inputs)}")
        n = inputs[0].prec if inputs else 1
        regs: list[arb_series | None] = [None] * self._nreg
        regs[: self.n_inputs] = inputs
        for r, value in self._consts:
            c = arb.pi() if value is sympy.pi else arb.const_e() if value is sympy.E else arb(value)
            regs[r] = arb_series([c], prec=n)
        for r, fn, args in self._steps:
            regs[r] = fn(*(regs[a] for a in args))
        out = regs[self._out]
        assert out is not None
        return out if all(c.is_finite() for c in out.coeffs()) else None

    def coefficients(self, inputs: Sequence[arb_series]) -> list[arb] | None:
        """The output's ``n`` coefficients (exact zeros where arb stores none), or ``None``."""
        out = self(inputs)
        if out is None:
            return None
        n = inputs[0].prec if inputs else 1
        if out.prec < n:  # cut by flint's global cap: the missing terms are not known to be 0
            return None
        c = list(out.coeffs())[:n]
        return c + [arb(0)] * (n - len(c))


def compile_series(expr: sympy.Expr, symbols: Sequence[sympy.Symbol]) -> Series:
    """Compile ``expr`` over ``symbols`` (see :class:`Series`); :class:`SeriesUnsupported`
    for a head it does not expand."""
    return Series(expr, symbols)
