"""Sum-of-squares proofs of polynomial non-negativity, with exact rational certificates.

Used for the margins of (5)/(8) lifted to polynomials over features (DESIGN.md §2): a margin
``m`` must be ``≥ 0`` on a box of features, possibly only on the set ``{b_i = 0}`` of
eq. (5)/(8) (DESIGN.md §1: with ``U_i = Rᵐ`` the infimum bites only there).

Certificate (Putinar/S-procedure form, fixed degree ``2d``)::

    p − ε Σ_i x_i²  =  σ_0  +  Σ_j σ_j · (x_j − lo_j)(hi_j − x_j)  +  Σ_k λ_k · e_k

with ``σ = zᵀ Q z`` SOS (Gram ``Q ⪰ 0`` over a monomial basis ``z``), ``λ_k`` free
polynomials and ``e_k = 0`` the equality constraints.  It proves ``p ≥ ε‖x‖²`` on
``{x : lo ≤ x ≤ hi, e_k(x) = 0}``; with ``ε > 0`` this is strict positivity away from 0.

Pipeline (Peyrl & Parrilo, "Computing sum of squares decompositions with rational
coefficients", 2008):

1. floating-point SDP (cvxpy, Clarabel then SCS), maximising the smallest eigenvalue
   ``t`` of the Gram matrices so that the solution is interior when possible;
2. round every unknown to a rational with denominator ``10^k``;
3. project the rounded unknowns *exactly* onto the affine coefficient-matching
   constraints ``A u = b`` (``u ← u − Aᵀ (A Aᵀ)⁻¹ (A u − b)`` in rationals);
4. accept only if :func:`verify_sos` — exact polynomial identity plus exact LDLᵀ of every
   Gram matrix, no floating point — accepts the resulting certificate.

When the SDP optimum sits on the boundary (``t ≈ 0``, e.g. a monomial that must vanish
from every square), basis monomials whose Gram diagonal is numerically zero are removed
and the SDP is re-solved (a poor man's facial reduction); that can only lose
certificates, never create false ones, because the exact check decides.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import flint
import numpy as np
import scipy.sparse as sp
import sympy
from scipy.optimize import linprog

from certify.errors import ProofFileError, UsageError
from certify.prove.exact import (
    PolyDict,
    format_fraction,
    is_psd_exact,
    parse_fraction,
    poly_add,
    poly_from_gram,
    poly_from_sympy,
    poly_is_zero,
    poly_mul,
    poly_scale,
    poly_to_terms,
    to_fraction,
)
from certify.prove.solvers import solve_in_turn

__all__ = [
    "CERT_KIND",
    "GramBlock",
    "SOSCertificate",
    "SOSFailure",
    "prove_nonnegative",
    "verify_sos",
]

CERT_KIND = "sos_putinar_v1"
Terms = tuple[tuple[tuple[int, ...], Fraction], ...]


def _terms(p: Mapping[tuple[int, ...], Fraction]) -> Terms:
    return tuple(sorted((k, v) for k, v in p.items() if v != 0))


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class GramBlock:
    """One SOS multiplier ``σ = zᵀ Q z``.

    ``kind == "sigma0"`` multiplies 1; ``kind == "box"`` multiplies
    ``(x_var − lo)(hi − x_var)`` for the variable named ``var``.
    """

    kind: str
    basis: tuple[tuple[int, ...], ...]
    gram: tuple[tuple[Fraction, ...], ...]
    var: str | None = None
    lo: Fraction | None = None
    hi: Fraction | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("sigma0", "box"):
            raise UsageError(f"GramBlock kind={self.kind!r} must be 'sigma0' or 'box'")
        n = len(self.basis)
        if len(self.gram) != n or any(len(r) != n for r in self.gram):
            raise UsageError(f"GramBlock gram must be {n} x {n} to match its basis")
        if self.kind == "box" and (self.var is None or self.lo is None or self.hi is None):
            raise UsageError("a box GramBlock needs var, lo and hi")
        if self.kind == "box" and not self.lo < self.hi:  # type: ignore[operator]
            raise UsageError(f"box bounds lo={self.lo} hi={self.hi} need lo < hi")

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "kind": self.kind,
            "basis": [list(m) for m in self.basis],
            "gram": [[format_fraction(q) for q in row] for row in self.gram],
        }
        if self.kind == "box":
            out.update(var=self.var, lo=format_fraction(self.lo), hi=format_fraction(self.hi))  # type: ignore[arg-type]
        return out


@dataclass(frozen=True)
class SOSCertificate:
    """An exact SOS certificate (see the module docstring for the identity it proves).

    ``to_json()`` holds everything :func:`verify_sos` needs: variable names (their order
    fixes the exponent tuples), the target polynomial, ``ε``, Gram blocks (bases as
    exponent tuples, matrices as ``"p/q"`` strings, box bounds), equality polynomials and
    their multipliers.
    """

    variables: tuple[str, ...]
    polynomial: Terms
    epsilon: Fraction
    blocks: tuple[GramBlock, ...]
    equalities: tuple[Terms, ...]
    multipliers: tuple[Terms, ...]
    degree: int
    notes: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if len(set(self.variables)) != len(self.variables):
            raise UsageError(f"variables={self.variables!r} has duplicate names")
        if self.epsilon < 0:
            raise UsageError(f"epsilon={self.epsilon} must be >= 0")
        if len(self.equalities) != len(self.multipliers):
            raise UsageError("need one multiplier per equality constraint")

    @property
    def region(self) -> str:
        """Human-readable statement of what the certificate proves."""
        return _region_text(
            self.variables,
            [(b.var, b.lo, b.hi) for b in self.blocks if b.kind == "box"],
            len(self.equalities),
            self.epsilon,
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": CERT_KIND,
            "claim": self.region,
            "variables": list(self.variables),
            "polynomial": poly_to_terms(dict(self.polynomial)),
            "epsilon": format_fraction(self.epsilon),
            "degree": self.degree,
            "blocks": [b.to_json() for b in self.blocks],
            "equalities": [poly_to_terms(dict(e)) for e in self.equalities],
            "multipliers": [poly_to_terms(dict(m)) for m in self.multipliers],
        }


@dataclass(frozen=True)
class SOSFailure:
    """No certificate found (this is *not* a falsification: ``p`` may still be ≥ 0)."""

    reason: str
    degree: int
    status: str = "inconclusive"
    attempts: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not self.reason:
            raise UsageError("SOSFailure needs a reason")


def _region_text(
    variables: Sequence[str],
    boxes: Sequence[tuple[str | None, Fraction | None, Fraction | None]],
    n_eq: int,
    eps: Fraction,
) -> str:
    parts = [f"{v} in [{format_fraction(lo)}, {format_fraction(hi)}]" for v, lo, hi in boxes]  # type: ignore[arg-type]
    where = ", ".join(parts) if parts else f"all of R^{len(variables)}"
    if n_eq:
        where += f", on the set where the {n_eq} equality constraint(s) vanish"
    lhs = "p" if eps == 0 else f"p - {format_fraction(eps)}*|x|^2"
    return f"{lhs} >= 0 for ({', '.join(variables)}) with {where}"


# --------------------------------------------------------------------------- monomials
def _monomials(n: int, max_deg: int) -> list[tuple[int, ...]]:
    """All exponent tuples of total degree ≤ ``max_deg`` (graded order)."""
    if max_deg < 0:
        return []
    out = []
    for d in range(max_deg + 1):
        for combo in itertools.combinations_with_replacement(range(n), d):
            e = [0] * n
            for i in combo:
                e[i] += 1
            out.append(tuple(e))
    return out


def _newton_basis(target: PolyDict, n: int, d0: int) -> list[tuple[int, ...]]:
    """Monomials ``α`` (degree ≤ d0) with ``2α`` in the Newton polytope of ``target``.

    Reznick: for ``target = Σ q_i²`` every monomial of every ``q_i`` lies in ½N(target).
    Valid only without multipliers (cancellation against ``σ_j g_j`` would break it).
    """
    if not target:
        return []
    if n == 0:
        return [()]
    supp = np.array(sorted(target), dtype=float).reshape(-1, n)
    lo, hi = supp.min(axis=0), supp.max(axis=0)
    dmin, dmax = supp.sum(axis=1).min(), supp.sum(axis=1).max()
    out = []
    for a in _monomials(n, d0):
        two = 2 * np.array(a, dtype=float)
        if np.any(two < lo) or np.any(two > hi) or not (dmin <= two.sum() <= dmax):
            continue
        if any(np.array_equal(two, row) for row in supp):
            out.append(a)
            continue
        # convex-combination feasibility: supp^T lam = 2a, sum lam = 1, lam >= 0
        A_eq = np.vstack([supp.T, np.ones(supp.shape[0])])
        b_eq = np.concatenate([two, [1.0]])
        res = linprog(np.zeros(supp.shape[0]), A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs")
        if res.status == 0:
            out.append(a)
    return out


def _shift(p: Mapping[tuple[int, ...], Fraction], m: tuple[int, ...], c: Fraction) -> PolyDict:
    return {tuple(x + y for x, y in zip(k, m)): v * c for k, v in p.items()}


def _box_poly(n: int, i: int, lo: Fraction, hi: Fraction) -> PolyDict:
    """``(x_i − lo)(hi − x_i) = −x_i² + (lo + hi) x_i − lo·hi``."""
    e1 = tuple(1 if k == i else 0 for k in range(n))
    e2 = tuple(2 if k == i else 0 for k in range(n))
    return {k: v for k, v in {e2: Fraction(-1), e1: lo + hi, (0,) * n: -lo * hi}.items() if v != 0}


# --------------------------------------------------------------------------- problem
@dataclass
class _Problem:
    """Linear system ``A u = b`` over the unknowns (Gram upper triangles, then λ coefs)."""

    n: int
    target: PolyDict
    block_specs: list[tuple[str, int | None, Fraction | None, Fraction | None, PolyDict]]
    bases: list[list[tuple[int, ...]]]
    eq_polys: list[PolyDict]
    eq_bases: list[list[tuple[int, ...]]]
    rows: dict[tuple[int, ...], int] = field(default_factory=dict)
    entries: list[tuple[int, int, Fraction]] = field(default_factory=list)
    n_unknowns: int = 0
    block_offsets: list[int] = field(default_factory=list)
    eq_offsets: list[int] = field(default_factory=list)

    def build(self) -> None:
        col = 0

        def row(m: tuple[int, ...]) -> int:
            if m not in self.rows:
                self.rows[m] = len(self.rows)
            return self.rows[m]

        for m in sorted(self.target):
            row(m)
        for (_kind, _i, _lo, _hi, g), basis in zip(self.block_specs, self.bases):
            self.block_offsets.append(col)
            nb = len(basis)
            for a in range(nb):
                for b in range(a, nb):
                    m = tuple(x + y for x, y in zip(basis[a], basis[b]))
                    w = Fraction(1 if a == b else 2)
                    for k, v in _shift(g, m, w).items():
                        self.entries.append((row(k), col, v))
                    col += 1
        for e, basis in zip(self.eq_polys, self.eq_bases):
            self.eq_offsets.append(col)
            for m in basis:
                for k, v in _shift(e, m, Fraction(1)).items():
                    self.entries.append((row(k), col, v))
                col += 1
        self.n_unknowns = col

    def b(self) -> list[Fraction]:
        out = [Fraction(0)] * len(self.rows)
        for m, v in self.target.items():
            out[self.rows[m]] = v
        return out

    def float_A(self) -> sp.csr_matrix:
        r = [e[0] for e in self.entries]
        c = [e[1] for e in self.entries]
        v = [float(e[2]) for e in self.entries]
        return sp.csr_matrix((v, (r, c)), shape=(len(self.rows), self.n_unknowns))


def _solve_sdp(prob: _Problem, solver: str, notes: list[str]) -> tuple[np.ndarray, float] | None:
    """Float SDP: max t s.t. A u = b/s, Q_b ⪰ t·I, t ≤ 1.  Returns (u unscaled, t)."""
    # cvxpy takes about a second to import: only a command that solves the SDP loads it
    import cvxpy as cp

    b = np.array([float(x) for x in prob.b()])
    scale = float(np.max(np.abs(b))) if b.size and np.max(np.abs(b)) > 0 else 1.0
    A = prob.float_A()
    parts = []
    cons = []
    t = cp.Variable()
    grams = []
    for basis in prob.bases:
        nb = len(basis)
        if nb == 0:
            continue
        X = cp.Variable((nb, nb), PSD=True)
        grams.append(X)
        # select the upper triangle (a <= b, row-major as in _Problem.build) from vec(X, 'F')
        idx = [b_ * nb + a for a in range(nb) for b_ in range(a, nb)]
        S = sp.csr_matrix((np.ones(len(idx)), (np.arange(len(idx)), idx)), shape=(len(idx), nb * nb))
        parts.append(S @ cp.vec(X, order="F"))
        cons.append(X >> t * np.eye(nb))
    n_lam = prob.n_unknowns - sum(len(b_) * (len(b_) + 1) // 2 for b_ in prob.bases)
    if n_lam:
        parts.append(cp.Variable(n_lam))
    if not parts:
        return None
    u = cp.hstack(parts) if len(parts) > 1 else parts[0]
    cons += [A @ u == b / scale, t <= 1]
    problem = cp.Problem(cp.Maximize(t) if grams else cp.Minimize(0), cons)
    order = [solver.upper()] + [s for s in ("CLARABEL", "SCS") if s != solver.upper()]
    for name in solve_in_turn(problem, order, notes, "SDP"):
        notes.append(f"SDP {name}: {problem.status}, t={t.value if grams else 'n/a'}")
        if problem.status in ("optimal", "optimal_inaccurate") and u.value is not None:
            uv = np.asarray(u.value, dtype=float) * scale
            if not np.all(np.isfinite(uv)):
                continue
            return uv, float(t.value) * scale if grams else 0.0
        if problem.status in ("infeasible", "infeasible_inaccurate"):
            return None
    return None


def _project_exact(prob: _Problem, u: list[Fraction]) -> list[Fraction] | None:
    """Exact orthogonal projection of ``u`` onto ``{A u = b}`` (Peyrl–Parrilo step 3)."""
    m = len(prob.rows)
    r = [-x for x in prob.b()]
    cols: dict[int, list[tuple[int, Fraction]]] = {}
    for i, j, v in prob.entries:
        r[i] += v * u[j]
        cols.setdefault(j, []).append((i, v))
    if all(x == 0 for x in r):
        return u
    # A A^T, sparse, exactly
    aat: dict[tuple[int, int], Fraction] = {}
    for lst in cols.values():
        for i, vi in lst:
            for k, vk in lst:
                aat[(i, k)] = aat.get((i, k), Fraction(0)) + vi * vk
    diagonal = all(i == k for (i, k), v in aat.items() if v != 0)
    y = [Fraction(0)] * m
    if diagonal:
        for i in range(m):
            d = aat.get((i, i), Fraction(0))
            if d == 0:
                if r[i] != 0:
                    return None  # a coefficient no unknown can reach
            else:
                y[i] = r[i] / d
    else:
        M = flint.fmpq_mat(m, m + 1)
        for (i, k), v in aat.items():
            if v != 0:
                M[i, k] = flint.fmpq(v.numerator, v.denominator)
        for i in range(m):
            M[i, m] = flint.fmpq(r[i].numerator, r[i].denominator)
        R, rank = M.rref()
        r_ = 0
        for c in range(m + 1):
            if r_ < rank and R[r_, c] != 0:
                if c == m:
                    return None  # inconsistent: b not in the range of A
                e = R[r_, m]
                y[c] = Fraction(int(e.p), int(e.q))
                r_ += 1
    out = list(u)
    for j, lst in cols.items():
        out[j] -= sum((v * y[i] for i, v in lst), Fraction(0))
    return out


def _assemble(
    prob: _Problem,
    u: list[Fraction],
    variables: tuple[str, ...],
    poly: PolyDict,
    eps: Fraction,
    degree: int,
    notes: list[str],
) -> SOSCertificate:
    blocks = []
    for (kind, i, lo, hi, _g), basis, off in zip(prob.block_specs, prob.bases, prob.block_offsets):
        nb = len(basis)
        Q = [[Fraction(0)] * nb for _ in range(nb)]
        c = off
        for a in range(nb):
            for b in range(a, nb):
                Q[a][b] = Q[b][a] = u[c]
                c += 1
        blocks.append(
            GramBlock(
                kind, tuple(basis), tuple(tuple(r) for r in Q), None if i is None else variables[i], lo, hi
            )
        )
    mults = []
    for basis, off in zip(prob.eq_bases, prob.eq_offsets):
        mults.append(_terms({m: u[off + k] for k, m in enumerate(basis)}))
    return SOSCertificate(
        variables,
        _terms(poly),
        eps,
        tuple(blocks),
        tuple(_terms(e) for e in prob.eq_polys),
        tuple(mults),
        degree,
        tuple(notes),
    )


# --------------------------------------------------------------------------- public API
def prove_nonnegative(
    p: sympy.Expr,
    variables: Sequence[sympy.Symbol],
    *,
    box: Mapping[sympy.Symbol, tuple[object, object]] | None = None,
    equalities: Sequence[sympy.Expr] = (),
    strict_ball: float | Fraction | str | None = None,
    degree: int | None = None,
    solver: str = "clarabel",
) -> SOSCertificate | SOSFailure:
    """Try to prove ``p ≥ 0`` (or ``p ≥ ε‖x‖²``) with an exact SOS certificate.

    ``box`` maps variables to ``(lo, hi)``; each bound adds the S-procedure multiplier
    ``σ_j (x_j − lo_j)(hi_j − x_j)``.  ``equalities`` are polynomials ``e_k`` restricting
    to ``{e_k = 0}`` (free multipliers ``λ_k``; e.g. the set ``b_i = 0`` of (5)/(8)).
    ``strict_ball = ε > 0`` proves ``p − ε Σ x_i² ≥ 0`` instead (strict positivity for
    ``x ≠ 0``; ``ε`` is converted exactly, floats via their decimal spelling).  ``degree``
    is the certificate degree ``2d`` (default: the smallest even number covering ``p``,
    the constraints and the box multipliers).

    Returns a :class:`SOSCertificate` that :func:`verify_sos` has already accepted, or an
    :class:`SOSFailure` with the reason (infeasible at this degree, solver trouble, or
    rounding could not produce an exactly PSD Gram matrix).
    """
    vars_ = list(variables)
    for v in vars_:
        if not isinstance(v, sympy.Symbol):
            raise UsageError(f"variables must be sympy Symbols, got {v!r}")
    names = tuple(str(v) for v in vars_)
    if len(set(names)) != len(names):
        raise UsageError(f"variables={list(names)!r} has duplicate names; rename them")
    n = len(vars_)
    poly = poly_from_sympy(p, vars_, "p")
    eps = Fraction(0) if strict_ball is None else to_fraction(strict_ball, "strict_ball")
    if strict_ball is not None and eps <= 0:
        raise UsageError(f"strict_ball={strict_ball!r} must be positive (it is the epsilon of p - eps|x|^2)")
    boxes: list[tuple[int, Fraction, Fraction]] = []
    for v, bounds in (box or {}).items():
        if v not in vars_:
            raise UsageError(f"box variable {v!r} is not among variables {list(names)}")
        try:
            lo_raw, hi_raw = bounds
        except (TypeError, ValueError) as exc:
            raise UsageError(f"box[{v}]={bounds!r} must be a pair (lo, hi)") from exc
        lo, hi = to_fraction(lo_raw, f"box[{v}].lo"), to_fraction(hi_raw, f"box[{v}].hi")
        if not lo < hi:
            raise UsageError(f"box[{v}]=({lo}, {hi}) needs lo < hi")
        boxes.append((vars_.index(v), lo, hi))
    boxes.sort()
    eqs = [poly_from_sympy(e, vars_, f"equalities[{k}]") for k, e in enumerate(equalities)]
    if any(not e for e in eqs):
        raise UsageError("an equality constraint is identically zero; drop it")

    target = poly_add(poly, poly_scale(_sum_squares(n), -eps)) if eps else dict(poly)
    deg_t = max((sum(k) for k in target), default=0)
    need = max([deg_t, 2 if boxes else 0] + [sum(max(e, key=sum)) for e in eqs])
    two_d = need + (need % 2)
    if degree is not None:
        if not isinstance(degree, int) or degree < need:
            raise UsageError(f"degree={degree!r} must be an integer >= {need} (degree of p and constraints)")
        two_d = degree + (degree % 2)
    d0 = two_d // 2
    notes: list[str] = []
    if not boxes and not eqs:
        basis0 = _newton_basis(target, n, d0)
        notes.append(f"Newton-polytope basis: {len(basis0)} of {len(_monomials(n, d0))} monomials")
    else:
        basis0 = _monomials(n, d0)
    specs: list[tuple[str, int | None, Fraction | None, Fraction | None, PolyDict]] = [
        ("sigma0", None, None, None, {(0,) * n: Fraction(1)})
    ]
    bases = [basis0]
    for i, lo, hi in boxes:
        specs.append(("box", i, lo, hi, _box_poly(n, i, lo, hi)))
        bases.append(_monomials(n, d0 - 1))
    eq_bases = [_monomials(n, two_d - max(sum(k) for k in e)) for e in eqs]

    attempts: list[str] = []
    for round_ in range(4):
        prob = _Problem(n, target, specs, [list(b) for b in bases], eqs, eq_bases)
        prob.build()
        if prob.n_unknowns == 0:
            if not target:
                cert = _assemble(prob, [], names, poly, eps, two_d, notes)
                return cert
            return SOSFailure(
                f"p - eps|x|^2 is a nonzero polynomial but the bases are empty "
                f"(degree {two_d}); raise degree",
                two_d,
                attempts=tuple(attempts),
            )
        sol = _solve_sdp(prob, solver, notes)
        if sol is None:
            return SOSFailure(
                f"no SOS certificate of degree {two_d}: the SDP is infeasible or the solvers "
                "failed (this is not a counterexample)",
                two_d,
                attempts=tuple(notes),
            )
        u, t = sol
        if not np.all(np.isfinite(u)):
            # NaN/inf from a solver is never evidence; report instead of rounding garbage
            return SOSFailure(
                f"SDP solver returned non-finite values at degree {two_d}", two_d, attempts=tuple(notes)
            )
        for k in (2, 3, 4, 5, 6, 8, 10, 12):
            D = 10**k
            ur = [Fraction(round(x * D), D) for x in u.tolist()]
            up = _project_exact(prob, ur)
            if up is None:
                attempts.append(f"round {round_}, 1e-{k}: exact projection inconsistent")
                continue
            cert = _assemble(prob, up, names, poly, eps, two_d, notes)
            ok, why = _verify_parsed(cert, poly, names)
            if ok:
                notes.append(f"rounded to denominators 10^{k} and projected exactly (round {round_})")
                return SOSCertificate(
                    cert.variables,
                    cert.polynomial,
                    cert.epsilon,
                    cert.blocks,
                    cert.equalities,
                    cert.multipliers,
                    cert.degree,
                    tuple(notes),
                )
            attempts.append(f"round {round_}, 1e-{k}: {why}")
        # boundary solution: drop basis monomials whose Gram diagonal is numerically zero
        new_bases = []
        changed = False
        for basis, off in zip(prob.bases, prob.block_offsets):
            nb = len(basis)
            diag_idx = [off + sum(nb - r for r in range(a)) for a in range(nb)]
            dmax = max((abs(u[i]) for i in diag_idx), default=0.0)
            keep = [m for m, i in zip(basis, diag_idx) if u[i] > 1e-7 * max(dmax, 1.0)]
            changed |= len(keep) != nb
            new_bases.append(keep)
        if not changed:
            break
        notes.append(f"t={t:.3g}: removed basis monomials with vanishing Gram diagonal")
        bases = new_bases
    return SOSFailure(
        f"SDP solved but no rounding gave an exactly PSD, exactly matching certificate at "
        f"degree {two_d} (the float solution is on or near the PSD boundary); "
        "try strict_ball=None/smaller, a higher degree, or tighter constraints",
        two_d,
        attempts=tuple(attempts[-8:]),
    )


def _sum_squares(n: int) -> PolyDict:
    return {tuple(2 if k == i else 0 for k in range(n)): Fraction(1) for i in range(n)}


# --------------------------------------------------------------------------- verification
def _verify_parsed(cert: SOSCertificate, poly: PolyDict, names: Sequence[str]) -> tuple[bool, str]:
    """Exact identity and PSD checks of a parsed certificate against ``poly`` (in ``names``)."""
    n = len(cert.variables)
    if tuple(names) != cert.variables:
        return False, "internal: variable order mismatch"
    for b in cert.blocks:
        for m in b.basis:
            if len(m) != n or any((not isinstance(e, int)) or e < 0 for e in m):
                return False, f"basis monomial {m} is not a tuple of {n} non-negative integers"
    for j, b in enumerate(cert.blocks):
        ok, why = is_psd_exact(b.gram)
        if not ok:
            return False, f"Gram block {j} ({b.kind}{'' if b.var is None else ' ' + b.var}) is not PSD: {why}"
    residual = dict(poly)
    if cert.epsilon:
        residual = poly_add(residual, poly_scale(_sum_squares(n), -cert.epsilon))
    for b in cert.blocks:
        s = poly_from_gram(b.basis, b.gram)
        if b.kind == "box":
            i = cert.variables.index(b.var)  # type: ignore[arg-type]
            s = poly_mul(s, _box_poly(n, i, b.lo, b.hi))  # type: ignore[arg-type]
        residual = poly_add(residual, poly_scale(s, Fraction(-1)))
    for e, lam in zip(cert.equalities, cert.multipliers):
        residual = poly_add(residual, poly_scale(poly_mul(dict(e), dict(lam)), Fraction(-1)))
    ok, why = poly_is_zero(residual)
    if not ok:
        return False, f"polynomial identity fails: {why}"
    return True, "identity holds exactly and every Gram matrix is PSD (exact LDLᵀ)"


def _parse_poly(obj: object, n: int, where: str) -> PolyDict:
    if not isinstance(obj, list):
        raise ProofFileError(f"{where}: expected a list of [exponents, 'p/q'] terms")
    out: PolyDict = {}
    for t_, term in enumerate(obj):
        if not (isinstance(term, list) and len(term) == 2 and isinstance(term[0], list)):
            raise ProofFileError(f"{where}[{t_}]: expected [exponents, 'p/q']")
        mono = _parse_mono(term[0], n, f"{where}[{t_}]")
        if mono in out:
            raise ProofFileError(f"{where}: monomial {mono} appears twice")
        out[mono] = parse_fraction(term[1], f"{where}[{t_}]")
    return {k: v for k, v in out.items() if v != 0}


def _parse_mono(obj: object, n: int, where: str) -> tuple[int, ...]:
    if not (
        isinstance(obj, list)
        and len(obj) == n
        and all(isinstance(e, int) and not isinstance(e, bool) and e >= 0 for e in obj)
    ):
        raise ProofFileError(f"{where}: exponent {obj!r} must be {n} non-negative integers")
    return tuple(obj)


def _parse_cert(cert: Mapping[str, Any]) -> SOSCertificate:
    if not isinstance(cert, Mapping) or cert.get("kind") != CERT_KIND:
        raise ProofFileError(f"not an SOS certificate: expected kind={CERT_KIND!r}")
    names = cert.get("variables")
    if not (isinstance(names, list) and all(isinstance(s, str) for s in names)):
        raise ProofFileError("SOS certificate: 'variables' must be a list of names")
    if len(set(names)) != len(names):
        raise ProofFileError(f"SOS certificate: duplicate variable names in {names!r}")
    n = len(names)
    eps = parse_fraction(cert.get("epsilon"), "epsilon")
    if eps < 0:
        raise ProofFileError("SOS certificate: epsilon must be >= 0")
    blocks = []
    raw_blocks = cert.get("blocks")
    if not isinstance(raw_blocks, list):
        raise ProofFileError("SOS certificate: 'blocks' must be a list")
    for j, b in enumerate(raw_blocks):
        w = f"blocks[{j}]"
        if not isinstance(b, Mapping) or b.get("kind") not in ("sigma0", "box"):
            raise ProofFileError(f"{w}: kind must be 'sigma0' or 'box'")
        basis = b.get("basis")
        gram = b.get("gram")
        if not isinstance(basis, list) or not isinstance(gram, list):
            raise ProofFileError(f"{w}: needs 'basis' and 'gram' lists")
        mons = tuple(_parse_mono(m, n, f"{w}.basis") for m in basis)
        nb = len(mons)
        if len(gram) != nb or any(not isinstance(r, list) or len(r) != nb for r in gram):
            raise ProofFileError(f"{w}: gram must be {nb} x {nb} to match the basis")
        Q = tuple(tuple(parse_fraction(q, f"{w}.gram") for q in r) for r in gram)
        var = lo = hi = None
        if b["kind"] == "box":
            var = b.get("var")
            if var not in names:
                raise ProofFileError(f"{w}: box variable {var!r} is not among {names}")
            lo, hi = parse_fraction(b.get("lo"), f"{w}.lo"), parse_fraction(b.get("hi"), f"{w}.hi")
            if not lo < hi:
                raise ProofFileError(f"{w}: box needs lo < hi")
        blocks.append(GramBlock(b["kind"], mons, Q, var, lo, hi))
    eqs_raw, mult_raw = cert.get("equalities", []), cert.get("multipliers", [])
    if not isinstance(eqs_raw, list) or not isinstance(mult_raw, list) or len(eqs_raw) != len(mult_raw):
        raise ProofFileError("SOS certificate: need equal-length 'equalities' and 'multipliers' lists")
    eqs = tuple(_terms(_parse_poly(e, n, f"equalities[{k}]")) for k, e in enumerate(eqs_raw))
    mults = tuple(_terms(_parse_poly(m, n, f"multipliers[{k}]")) for k, m in enumerate(mult_raw))
    poly = _terms(_parse_poly(cert.get("polynomial", []), n, "polynomial"))
    degree = cert.get("degree", 0)
    return SOSCertificate(
        tuple(names), poly, eps, tuple(blocks), eqs, mults, degree if isinstance(degree, int) else 0
    )


def _proportional(a: PolyDict, b: PolyDict) -> bool:
    if set(a) != set(b) or not a:
        return False
    k = next(iter(a))
    r = a[k] / b[k]
    return all(a[m] == r * b[m] for m in a)


def verify_sos(
    cert_json: Mapping[str, Any],
    p: sympy.Expr,
    variables: Sequence[sympy.Symbol],
    *,
    box: Mapping[sympy.Symbol, tuple[object, object]] | None = None,
    equalities: Sequence[sympy.Expr] = (),
    require_strict: bool = False,
) -> tuple[bool, str]:
    """Re-check an SOS certificate exactly: no floating point, no solver.

    Checks, in exact rationals: (1) the certificate's variable names are exactly those of
    ``variables`` (matched by *name*, so the caller's order does not matter); (2) every
    Gram matrix is symmetric PSD (exact LDLᵀ); (3) the identity
    ``p − εΣx² = σ_0 + Σ σ_j g_j + Σ λ_k e_k`` holds coefficient by coefficient, with the
    caller's ``p`` and with ``g_j`` rebuilt from the stated bounds; (4) the region is what
    the caller asked for: every box used lies *around* the caller's ``box`` interval for
    that variable (so the proof covers it) and every equality used is a rational multiple
    of one of the caller's ``equalities``.  A certificate that uses a constraint the
    caller did not give is rejected (pass ``box=``/``equalities=``).  With
    ``require_strict`` the certificate must have ``ε > 0``.

    Returns ``(ok, reason)``; the reason of a success states the proven region.
    Malformed certificates raise :class:`~certify.errors.ProofFileError`.
    """
    cert = _parse_cert(cert_json)
    vars_ = list(variables)
    by_name = {str(v): v for v in vars_}
    if len(by_name) != len(vars_):
        return False, "variables have duplicate names"
    if set(by_name) != set(cert.variables):
        return False, (f"certificate is over variables {list(cert.variables)}, not {[str(v) for v in vars_]}")
    ordered = [by_name[s] for s in cert.variables]
    try:
        poly = poly_from_sympy(p, ordered, "p")
    except UsageError as exc:
        return False, f"p cannot be read exactly: {exc}"
    if require_strict and cert.epsilon <= 0:
        return False, "a strict certificate (epsilon > 0) is required, this one has epsilon = 0"
    want_box: dict[str, tuple[Fraction, Fraction]] = {}
    for v, (lo, hi) in (box or {}).items():
        want_box[str(v)] = (to_fraction(lo, f"box[{v}].lo"), to_fraction(hi, f"box[{v}].hi"))
    for b in cert.blocks:
        if b.kind != "box":
            continue
        if b.var not in want_box:
            return False, (
                f"certificate uses the box constraint {b.var} in [{b.lo}, {b.hi}] "
                f"but no box was given for {b.var}; pass box={{...}} to accept it"
            )
        lo, hi = want_box[b.var]  # type: ignore[index]
        if not (b.lo <= lo and hi <= b.hi):  # type: ignore[operator]
            return False, (
                f"certificate box {b.var} in [{b.lo}, {b.hi}] does not contain the requested [{lo}, {hi}]"
            )
    want_eq = [poly_from_sympy(e, ordered, f"equalities[{k}]") for k, e in enumerate(equalities)]
    for k, e in enumerate(cert.equalities):
        if not any(_proportional(dict(e), w) for w in want_eq):
            return False, (
                f"certificate uses equality constraint #{k} that is not (a multiple of) "
                "one of the given equalities; pass equalities=[...] to accept it"
            )
    if dict(cert.polynomial) != poly:
        # the stored copy is informational; the caller's p is what is checked
        note = " (the certificate's stored polynomial differs from p; p was checked)"
    else:
        note = ""
    ok, why = _verify_parsed(cert, poly, cert.variables)
    if not ok:
        return False, why
    return True, f"{why}; proves {cert.region}{note}"
