"""Exact rational helpers shared by the provers and the re-checker.

Everything here is exact: :class:`fractions.Fraction` arithmetic, no floating point
and no solver.  A certificate is only ever called *proved* after it has passed the
checks in this module (DESIGN.md §2, "proved").

* rationals: :func:`to_fraction` (exact conversion; a float is read through its
  shortest decimal ``repr``, so ``0.1`` becomes ``1/10``), :func:`format_fraction` /
  :func:`parse_fraction` for the ``"p/q"`` strings of proof files;
* :func:`is_psd_exact` — a symmetric rational matrix is positive *semi*-definite,
  by an LDLᵀ factorisation with diagonal pivoting that treats zero pivots correctly;
* sparse polynomials as ``dict[exponent tuple, Fraction]`` (:data:`PolyDict`) with
  :func:`poly_from_sympy`, :func:`poly_add`, :func:`poly_mul`,
  :func:`poly_from_gram` and the identity check :func:`poly_is_zero`.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from fractions import Fraction

import sympy

from certify.errors import ProofFileError, UsageError

__all__ = [
    "PolyDict",
    "format_fraction",
    "is_psd_exact",
    "parse_fraction",
    "poly_add",
    "poly_from_gram",
    "poly_from_sympy",
    "poly_from_terms",
    "poly_is_zero",
    "poly_mul",
    "poly_scale",
    "poly_to_terms",
    "to_fraction",
]

PolyDict = dict[tuple[int, ...], Fraction]


# --------------------------------------------------------------------------- rationals
def to_fraction(value: object, name: str = "value") -> Fraction:
    """Convert ``value`` to an exact :class:`Fraction`.

    Accepted: ``int``, ``Fraction``, sympy ``Integer``/``Rational``, ``str`` (``"3/4"``,
    ``"0.25"``, ``"1e-3"``), Python ``float`` and sympy ``Float`` (read through the
    shortest decimal ``repr`` of the double, so ``0.1 -> 1/10``: what the user wrote,
    not the binary approximation).  NaN and infinities raise :class:`UsageError`.
    """
    if isinstance(value, bool):
        raise UsageError(f"{name}={value!r} must be a number, not a bool")
    if isinstance(value, Fraction):
        return value
    if isinstance(value, int):
        return Fraction(value)
    if isinstance(value, sympy.Basic):
        if isinstance(value, sympy.Rational):  # includes Integer
            return Fraction(int(value.p), int(value.q))
        if isinstance(value, sympy.Float):
            return to_fraction(float(value), name)
        raise UsageError(
            f"{name}={value!r} must be a rational number (got a sympy {type(value).__name__})"
        )
    if isinstance(value, float):
        if not math.isfinite(value):
            raise UsageError(f"{name}={value!r} must be finite")
        return Fraction(repr(float(value)))
    if isinstance(value, str):
        try:
            out = Fraction(value.strip())
        except (ValueError, ZeroDivisionError) as exc:
            raise UsageError(
                f"{name}={value!r} is not a rational number such as '3/4' or '0.25'"
            ) from exc
        return out
    if isinstance(value, numbers.Integral):  # numpy integers
        return Fraction(int(value))
    if isinstance(value, numbers.Real):  # numpy floats
        return to_fraction(float(value), name)
    raise UsageError(f"{name}={value!r} must be an int, Fraction, sympy Rational, float or string")


def format_fraction(q: Fraction) -> str:
    """``Fraction(3, 4) -> "3/4"``, ``Fraction(2) -> "2"`` (the proof-file spelling)."""
    return str(q.numerator) if q.denominator == 1 else f"{q.numerator}/{q.denominator}"


def parse_fraction(text: object, where: str = "proof file") -> Fraction:
    """Parse a ``"p/q"`` (or integer) string from a proof file.

    Deliberately strict: decimals, floats and anything else raise
    :class:`ProofFileError`, so a certificate cannot smuggle in a rounded number.
    """
    if not isinstance(text, str):
        raise ProofFileError(f"{where}: expected a rational string like '3/4', got {text!r}")
    s = text.strip()
    num, _, den = s.partition("/")
    if not _is_int_literal(num) or (den and not _is_int_literal(den, signed=False)):
        raise ProofFileError(f"{where}: {text!r} is not a rational 'p/q' with integer p and q")
    if den and int(den) == 0:
        raise ProofFileError(f"{where}: {text!r} has a zero denominator")
    return Fraction(int(num), int(den) if den else 1)


def _is_int_literal(s: str, signed: bool = True) -> bool:
    if signed and s[:1] in "+-":
        s = s[1:]
    return s.isascii() and s.isdigit()


# --------------------------------------------------------------------------- PSD test
def is_psd_exact(matrix: Sequence[Sequence[Fraction]]) -> tuple[bool, str]:
    """Exact positive-semidefiniteness of a symmetric rational matrix.

    LDLᵀ with symmetric diagonal pivoting (Gaussian elimination on the Schur
    complement, always on the largest remaining diagonal entry).  PSD, not PD:

    * a negative diagonal entry (of the current Schur complement) ⇒ not PSD;
    * when every remaining diagonal entry is zero, the remaining block must be
      identically zero — a zero diagonal with a nonzero off-diagonal entry contains the
      indefinite principal minor ``[[0, b], [b, 0]]``;
    * otherwise eliminate on a positive pivot; the Schur complement of a PSD matrix
      with respect to a positive pivot is PSD and conversely.

    Returns ``(ok, reason)``; non-square or non-symmetric input is *not PSD* with that
    reason (a certificate must not be "symmetrised" silently).
    """
    n = len(matrix)
    rows = [list(r) for r in matrix]
    for i, r in enumerate(rows):
        if len(r) != n:
            return False, f"matrix is not square (row {i} has {len(r)} entries, expected {n})"
    a = [[Fraction(v) for v in r] for r in rows]
    for i in range(n):
        for j in range(i + 1, n):
            if a[i][j] != a[j][i]:
                return False, f"matrix is not symmetric at ({i}, {j})"
    active = list(range(n))
    while active:
        piv = max(active, key=lambda k: a[k][k])
        d = a[piv][piv]
        if d < 0:
            return False, f"negative pivot {format_fraction(d)} at index {piv}"
        if d == 0:
            for i in active:
                for j in active:
                    if a[i][j] != 0:
                        return False, (
                            f"zero diagonal at {i if a[i][i] == 0 else j} with nonzero "
                            f"off-diagonal entry ({i}, {j}): indefinite 2x2 minor"
                        )
            return True, "PSD (exact LDLᵀ; remaining block is zero)"
        active.remove(piv)
        col = [(i, a[i][piv]) for i in active if a[i][piv] != 0]
        for i, li in col:
            f = li / d
            ai = a[i]
            for j, lj in col:
                ai[j] -= f * lj
    return True, "PSD (exact LDLᵀ)"


# --------------------------------------------------------------------------- polynomials
def poly_from_sympy(
    expr: object, variables: Sequence[sympy.Symbol], name: str = "polynomial"
) -> PolyDict:
    """Exact sparse polynomial of ``expr`` in ``variables`` (in that order).

    Coefficients must be rational numbers (floats are read exactly through their
    decimal ``repr``, see :func:`to_fraction`).  Raises :class:`UsageError` if
    ``expr`` is not a polynomial in ``variables`` or has other free symbols.
    """
    e = sympy.sympify(expr)
    vs = list(variables)
    extra = e.free_symbols - set(vs)
    if extra:
        raise UsageError(
            f"{name} has symbols {sorted(map(str, extra))} that are not among the variables "
            f"{[str(v) for v in vs]}; substitute parameters by numbers or add them to variables"
        )
    if not vs:
        return poly_from_terms([((), to_fraction(e, name))]) if e != 0 else {}
    try:
        poly = sympy.Poly(sympy.expand(e), *vs)
    except sympy.PolynomialError as exc:
        raise UsageError(f"{name}={e} is not a polynomial in {[str(v) for v in vs]}") from exc
    out: PolyDict = {}
    for monom, coeff in poly.terms():
        c = to_fraction(coeff, f"coefficient of {name}")
        if c != 0:
            out[tuple(int(k) for k in monom)] = c
    return out


def poly_from_terms(terms: Iterable[tuple[Sequence[int], Fraction]]) -> PolyDict:
    """Build a :data:`PolyDict`, summing repeated exponents and dropping zeros."""
    out: PolyDict = {}
    for mono, c in terms:
        key = tuple(int(k) for k in mono)
        out[key] = out.get(key, Fraction(0)) + c
    return {k: v for k, v in out.items() if v != 0}


def poly_to_terms(p: Mapping[tuple[int, ...], Fraction]) -> list[list[object]]:
    """JSON form ``[[exponents], "p/q"]`` sorted by exponent."""
    return [[list(k), format_fraction(v)] for k, v in sorted(p.items())]


def poly_add(*polys: Mapping[tuple[int, ...], Fraction]) -> PolyDict:
    """Exact sum."""
    out: PolyDict = {}
    for p in polys:
        for k, v in p.items():
            out[k] = out.get(k, Fraction(0)) + v
    return {k: v for k, v in out.items() if v != 0}


def poly_scale(p: Mapping[tuple[int, ...], Fraction], c: Fraction) -> PolyDict:
    """Exact ``c · p``."""
    return {k: v * c for k, v in p.items() if v * c != 0}


def poly_mul(
    p: Mapping[tuple[int, ...], Fraction], q: Mapping[tuple[int, ...], Fraction]
) -> PolyDict:
    """Exact product."""
    out: PolyDict = {}
    for ka, va in p.items():
        for kb, vb in q.items():
            if len(ka) != len(kb):
                raise UsageError("cannot multiply polynomials in different numbers of variables")
            k = tuple(x + y for x, y in zip(ka, kb))
            out[k] = out.get(k, Fraction(0)) + va * vb
    return {k: v for k, v in out.items() if v != 0}


def poly_from_gram(
    basis: Sequence[tuple[int, ...]], gram: Sequence[Sequence[Fraction]]
) -> PolyDict:
    """``zᵀ Q z`` for the monomial vector ``z`` of ``basis`` (exact)."""
    out: PolyDict = {}
    n = len(basis)
    for i in range(n):
        for j in range(n):
            q = gram[i][j]
            if q == 0:
                continue
            k = tuple(x + y for x, y in zip(basis[i], basis[j]))
            out[k] = out.get(k, Fraction(0)) + q
    return {k: v for k, v in out.items() if v != 0}


def poly_is_zero(p: Mapping[tuple[int, ...], Fraction]) -> tuple[bool, str]:
    """Exact identity check: every coefficient is zero; otherwise name one that is not."""
    for k, v in sorted(p.items()):
        if v != 0:
            return False, f"coefficient of monomial {k} is {format_fraction(v)}, not 0"
    return True, "identity holds exactly"
