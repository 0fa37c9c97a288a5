"""Exact pieces of an interval cover (:mod:`certify.prove.interval`): the excluded ball,
enclosures of an expression over boxes of rationals, and how a proof file writes numbers.

Both the prover and the verifier decide with these alone: exact rationals for boxes and
the ball test, python-flint ``arb`` enclosures (:mod:`certify.prove._arb_eval`) compared
exactly with 0.  The natural enclosure is one pass of interval arithmetic; the centred
one is the mean-value form ``m(c) + Σ_i ∂_i m(X) · (X_i − c_i)``, used only when ``m`` is
analytic on its open domain (see :mod:`certify.prove.interval`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Literal

import sympy
from flint import fmpq

from certify.errors import ProofFileError, UsageError
from certify.prove._arb_eval import (
    Compiled,
    Interval,
    compile_interval,
    exact_to_fmpq,
    point_interval,
    rational_interval,
    to_fmpq,
)

__all__ = [
    "ENCLOSURE_DIGITS",
    "Encloser",
    "ExcludedBall",
    "box_inside_ball",
    "certifies",
    "decimal_out",
    "enclosure_json",
    "parse_q",
    "point_outside_ball",
    "q_str",
]


def q_str(q: fmpq) -> str:
    """An exact rational as a proof file writes it: ``"3/4"``, ``"-2"``."""
    return str(q.p) if q.q == 1 else f"{q.p}/{q.q}"


def parse_q(s: object, where: str) -> fmpq:
    """A proof file's rational (see :func:`q_str`); :class:`ProofFileError` if it is none."""
    if not isinstance(s, (str, int)) or isinstance(s, bool):
        raise ProofFileError(f"{where}: expected a rational string like '3/4', got {s!r}")
    try:
        return to_fmpq(str(s))
    except (ValueError, ZeroDivisionError) as exc:
        raise ProofFileError(f"{where}: {s!r} is not a rational: {exc}") from None


# --------------------------------------------------------------------------- the ball


@dataclass(frozen=True)
class ExcludedBall:
    """The closed ball ``{x : ‖x − center‖ ≤ radius}`` left out of the proved region.

    ``center`` maps each symbol (or its name) to an exact rational; ``norm`` is ``"inf"``
    (max-norm, a cube) or ``"2"`` (Euclidean).  A box is excluded only when it lies
    entirely inside the ball, which is decided exactly: for the max-norm edge by edge, for
    the Euclidean norm by its farthest corner.
    """

    center: Mapping[Any, Any]
    radius: Any
    norm: Literal["inf", "2"] = "inf"

    def __post_init__(self) -> None:
        if self.norm not in ("inf", "2"):
            raise UsageError(f"norm={self.norm!r} must be 'inf' or '2'")
        try:
            r = to_fmpq(self.radius)
        except (TypeError, ValueError) as exc:
            raise UsageError(f"radius={self.radius!r} must be an exact number: {exc}") from None
        if r < 0:
            raise UsageError(f"radius={self.radius!r} must be non-negative")

    def resolved(self, symbols: Sequence[sympy.Symbol]) -> tuple[tuple[fmpq, ...], fmpq]:
        names = {str(k): v for k, v in self.center.items()}
        unknown = set(names) - {str(s) for s in symbols}
        if unknown:
            raise UsageError(f"excluded-ball centre names {sorted(unknown)} are not box "
                             f"symbols {[str(s) for s in symbols]}")
        try:
            c = tuple(to_fmpq(names.get(str(s), 0)) for s in symbols)
        except (TypeError, ValueError) as exc:
            raise UsageError(f"excluded-ball centre {self.center!r}: {exc}") from None
        return c, to_fmpq(self.radius)


def box_inside_ball(box: Sequence[tuple[fmpq, fmpq]], c: Sequence[fmpq], r: fmpq,
                    norm: str) -> bool:
    """Whether the whole box lies in the closed ball ``‖x − c‖ ≤ r`` (exact)."""
    if norm == "inf":
        return all(ci - r <= lo and hi <= ci + r for (lo, hi), ci in zip(box, c))
    total = fmpq(0)
    for (lo, hi), ci in zip(box, c):
        d = max(abs(lo - ci), abs(hi - ci))
        total += d * d
    return total <= r * r


def point_outside_ball(p: Sequence[fmpq], c: Sequence[fmpq], r: fmpq, norm: str) -> bool:
    """Whether ``‖p − c‖ > r`` (exact)."""
    if norm == "inf":
        return any(abs(pi - ci) > r for pi, ci in zip(p, c))
    return sum(((pi - ci) * (pi - ci) for pi, ci in zip(p, c)), fmpq(0)) > r * r


# --------------------------------------------------------------------------- enclosures


class Encloser:
    """Natural and centred enclosures of one expression over boxes of rationals."""

    def __init__(self, expr: sympy.Expr, symbols: Sequence[sympy.Symbol], centered: bool):
        self.symbols = tuple(symbols)
        self.f: Compiled = compile_interval(expr, self.symbols)
        self.grad: list[Compiled] | None = None
        if centered and self.f.smooth:
            try:
                grads = [compile_interval(sympy.diff(expr, s), self.symbols)
                         for s in self.symbols]
            except UsageError:
                grads = None  # e.g. a derivative sympy writes with an unsupported head
            if grads is not None and all(g.smooth for g in grads):
                self.grad = grads

    def natural(self, box: Sequence[tuple[fmpq, fmpq]]) -> Interval | None:
        return self.f([rational_interval(lo, hi) for lo, hi in box])

    def gradient(self, box: Sequence[tuple[fmpq, fmpq]]) -> list[Interval] | None:
        if self.grad is None:
            return None
        ivs = [rational_interval(lo, hi) for lo, hi in box]
        out = []
        for g in self.grad:
            v = g(ivs)
            if v is None:
                return None
            out.append(v)
        return out

    def centered(self, box: Sequence[tuple[fmpq, fmpq]],
                 grad: list[Interval] | None = None) -> Interval | None:
        """Mean-value form; call only when the natural enclosure is finite on ``box``."""
        if grad is None:
            grad = self.gradient(box)
        if grad is None:
            return None
        mids = [(lo + hi) / 2 for lo, hi in box]
        acc = self.f([point_interval(m) for m in mids])
        if acc is None:
            return None
        for (lo, hi), m, g in zip(box, mids, grad):
            d = rational_interval(lo - m, hi - m)
            ps = (g[0] * d[0], g[0] * d[1], g[1] * d[0], g[1] * d[1])
            term = (min(p.lower() for p in ps), max(p.upper() for p in ps))
            acc = ((acc[0] + term[0]).lower(), (acc[1] + term[1]).upper())
        return acc

    def at_point(self, p: Sequence[fmpq]) -> Interval | None:
        return self.f([point_interval(x) for x in p])


def certifies(iv: Interval | None, nonneg: bool) -> bool:
    """Whether an enclosure shows ``m > 0`` (``m ≥ 0`` with ``nonneg``); ``None`` never does."""
    if iv is None:
        return False
    return bool(iv[0] >= 0) if nonneg else bool(iv[0] > 0)


#: significant decimal digits of a stored enclosure's ends
ENCLOSURE_DIGITS = 8


def decimal_out(q: fmpq, up: bool) -> str:
    """``q`` rounded outward (down, or ``up``) to ``ENCLOSURE_DIGITS`` significant decimal
    digits, as an exact decimal string ``"<int>e<exp>"`` (``Fraction`` parses it)."""
    if q == 0:
        return "0"
    f = Fraction(int(q.p), int(q.q))
    a = abs(f)
    e = len(str(a.numerator)) - len(str(a.denominator))  # 10^(e-1) < a < 10^(e+1)
    if Fraction(10) ** e > a:
        e -= 1
    shift = ENCLOSURE_DIGITS - 1 - e
    scaled = f * Fraction(10) ** shift
    m = -((-scaled.numerator) // scaled.denominator) if up else scaled.numerator // scaled.denominator
    exp = -shift
    while m % 10 == 0:  # m ≠ 0 here: q ≠ 0 has a nonzero leading digit
        m //= 10
        exp += 1
    return f"{m}e{exp}" if exp else str(m)


def enclosure_json(iv: Interval) -> dict[str, str]:
    """A stored enclosure: ``[lo, hi]`` rounded outward to short decimals.  It contains the
    arb enclosure (so it is a true bound, which the verifier re-checks) and keeps its sign
    information: ``lo > 0``, ``lo = 0`` and ``hi < 0`` survive the rounding."""
    lo, hi = exact_to_fmpq(iv[0]), exact_to_fmpq(iv[1])
    return {"lo": decimal_out(lo, up=False), "hi": decimal_out(hi, up=True)}
