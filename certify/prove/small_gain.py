"""Small-gain condition, Def. 4(iii) (MCLF) and Def. 6(iii) (MCBF), exactly.

Linear gains ``ρ_i(s) = ρ̄_i s`` and ``γ_ij(s) = γ̄_ij s`` (DESIGN.md §1, "Small gain").

*Reading of the paper (DESIGN.md, correction 2).*  Eq. (5) sums ``γ_ij`` over all
``j ∈ N``, item (iii) only over ``j ≠ i``; certify folds a diagonal gain into the decay
rate, ``ρ̃_i = ρ̄_i − γ̄_ii``, which must be positive.  With
``M_ij = γ̄_ij / ρ̃_j`` (``i ≠ j``, ``M_ii = 0``) we have ``Γ(A⁻¹(s)) = M s`` and item (iii)
holds iff some ``ζ > 0`` has ``ζᵀ M < ζᵀ`` componentwise, iff the spectral radius
``ρ(M) < 1``.

*Theorem of the alternative (Ville).*  Exactly one of the following holds:

* some ``ζ ≥ 0`` has ``(I − M)ᵀ ζ > 0`` (then ``ζ + ε·1 > 0`` works too), or
* some ``s ≥ 0, s ≠ 0`` has ``(I − M) s ≤ 0``, i.e. ``Γ(A⁻¹(s)) = M s ≥ s``; then
  ``ζᵀ Γ(A⁻¹(s)) ≥ ζᵀ s`` for every ``ζ > 0``, so item (iii) fails at that ``s``.

Both are checked in exact rational arithmetic, so *proved* and *falsified* are exact;
anything in between (both exact checks fail, e.g. ``ρ(M)`` within rounding of 1) is
*inconclusive*.  The spectral radius is reported as a float for information only.

For the inverse of the matrix in the exact checks we never divide by ``ρ̃_j`` in
floating point: the column condition ``ζ_j − Σ_i ζ_i γ̄_ij/ρ̃_j > 0`` is checked as
``ρ̃_j ζ_j − Σ_{i≠j} ζ_i γ̄_ij > 0`` over :class:`fractions.Fraction`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Literal

import flint
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.optimize import linprog

from certify.errors import ProofFileError, UsageError
from certify.prove.exact import format_fraction, parse_fraction, to_fraction
from certify.prove.solvers import solve_in_turn

__all__ = [
    "SmallGainResult",
    "solve_small_gain",
    "verify_small_gain",
    "verify_small_gain_counterexample",
]

Status = Literal["proved", "falsified", "inconclusive"]

#: above this size the dense eigen-solver and the cvxpy LP are replaced by sparse paths
#: (measured: dense eigvals + LP took 18.7 s at p = 1000, the sparse path 4.1 s at p = 10⁴;
#: the decision is the exact re-check either way)
DENSE_MAX = 200
#: exact rational linear solve (python-flint) only up to this size
EXACT_SOLVE_MAX = 300
_DENOMINATORS = (10, 100, 10**3, 10**4, 10**6, 10**8, 10**10, 10**12, 10**15)


# --------------------------------------------------------------------------- data
@dataclass(frozen=True)
class _Gains:
    """Exact folded gains: ``rho_t[j] = ρ̃_j`` and, per column ``j``, ``[(i, γ̄_ij)]``, ``i ≠ j``."""

    rho_t: tuple[Fraction, ...]
    cols: tuple[tuple[tuple[int, Fraction], ...], ...]
    rows: tuple[tuple[tuple[int, Fraction], ...], ...]

    @property
    def p(self) -> int:
        return len(self.rho_t)

    def float_matrix(self) -> sp.csr_matrix:
        """``M`` in floating point (numerics only; never used to decide)."""
        ii, jj, vv = [], [], []
        for j, col in enumerate(self.cols):
            for i, g in col:
                ii.append(i)
                jj.append(j)
                vv.append(float(g / self.rho_t[j]))
        return sp.csr_matrix((vv, (ii, jj)), shape=(self.p, self.p))


@dataclass(frozen=True)
class SmallGainResult:
    """Outcome of :func:`solve_small_gain` for Def. 4(iii) / Def. 6(iii), linear gains.

    ``zeta`` (proved) and ``violating_s`` (falsified) are rational strings ``"p/q"``
    that :func:`verify_small_gain` / :func:`verify_small_gain_counterexample` re-check
    exactly.  ``spectral_radius`` is a float estimate of ``ρ(M)`` (NaN if the
    eigen-solver failed), ``min_slack`` the exact minimum of ``ζᵀ(I−M)`` (as float) for a
    ``ζ`` normalised to ``max ζ = 1``.
    """

    status: Status
    message: str
    p: int
    rho_tilde: tuple[str, ...]
    spectral_radius: float
    zeta: tuple[str, ...] | None = None
    violating_s: tuple[str, ...] | None = None
    min_slack: float | None = None
    method: str = ""
    notes: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if self.status not in ("proved", "falsified", "inconclusive"):
            raise UsageError(f"status={self.status!r} must be proved, falsified or inconclusive")
        if self.status == "proved" and (self.zeta is None or len(self.zeta) != self.p):
            raise UsageError("a proved SmallGainResult needs zeta of length p")
        if self.zeta is not None:
            for z in self.zeta:
                parse_fraction(z, "SmallGainResult.zeta")
        if self.violating_s is not None:
            for z in self.violating_s:
                parse_fraction(z, "SmallGainResult.violating_s")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready certificate (the input of :func:`verify_small_gain`)."""
        return {
            "kind": "small_gain_linear",
            "status": self.status,
            "reading": "gamma_ii folded: rho_tilde_i = rho_i - gamma_ii (DESIGN.md correction 2)",
            "p": self.p,
            "rho_tilde": list(self.rho_tilde),
            "zeta": None if self.zeta is None else list(self.zeta),
            "violating_s": None if self.violating_s is None else list(self.violating_s),
            "spectral_radius": self.spectral_radius,
            "min_slack": self.min_slack,
            "method": self.method,
            "message": self.message,
        }


# --------------------------------------------------------------------------- input
def _exact_gains(rho: object, gamma: object) -> tuple[_Gains | None, list[Fraction], str | None]:
    """Validate and convert; returns (gains or None, rho_tilde, reason if ρ̃ ≤ 0)."""
    try:
        rho_list = list(rho)  # type: ignore[call-overload]
    except TypeError as exc:
        raise UsageError(f"rho={rho!r} must be a sequence of p positive rationals") from exc
    p = len(rho_list)
    if p == 0:
        raise UsageError("rho is empty; pass one decay rate per subsystem")
    rho_q = [to_fraction(r, f"rho[{i}]") for i, r in enumerate(rho_list)]
    for i, r in enumerate(rho_q):
        if r <= 0:
            raise UsageError(f"rho[{i}]={format_fraction(r)} must be positive (rho_i is class K)")
    entries: list[tuple[int, int, Fraction]] = []
    if isinstance(gamma, Mapping):  # {(i, j): γ̄_ij}, the nonzero entries of a large network
        for key, v in gamma.items():
            i, j = key
            if not (0 <= i < p and 0 <= j < p):
                raise UsageError(f"gamma entry {key!r} is outside the {p} x {p} matrix")
            entries.append((int(i), int(j), to_fraction(v, f"gamma[{i}][{j}]")))
    elif sp.issparse(gamma):
        g = sp.coo_matrix(gamma)
        if g.shape != (p, p):
            raise UsageError(f"gamma has shape {g.shape}, expected ({p}, {p}) to match rho")
        for i, j, v in zip(g.row.tolist(), g.col.tolist(), g.data.tolist()):
            entries.append((i, j, to_fraction(v, f"gamma[{i}][{j}]")))
    else:
        try:
            rows = [list(r) for r in gamma]  # type: ignore[union-attr]
        except TypeError as exc:
            raise UsageError(
                "gamma must be a p x p nested sequence, numpy array or scipy.sparse matrix"
            ) from exc
        if len(rows) != p or any(len(r) != p for r in rows):
            raise UsageError(f"gamma must be {p} x {p} to match rho (got {len(rows)} rows)")
        for i, r in enumerate(rows):
            for j, v in enumerate(r):
                entries.append((i, j, to_fraction(v, f"gamma[{i}][{j}]")))
    diag = [Fraction(0)] * p
    off: dict[tuple[int, int], Fraction] = {}
    for i, j, v in entries:
        if v < 0:
            raise UsageError(
                f"gamma[{i}][{j}]={format_fraction(v)} must be >= 0 (gains are class K or zero)"
            )
        if v == 0:
            continue
        if i == j:
            diag[i] += v
        else:
            off[(i, j)] = off.get((i, j), Fraction(0)) + v
    rho_t = [r - d for r, d in zip(rho_q, diag)]
    bad = [i for i, r in enumerate(rho_t) if r <= 0]
    if bad:
        i = bad[0]
        reason = (
            f"rho_tilde[{i}] = rho[{i}] - gamma[{i}][{i}] = {format_fraction(rho_q[i])} - "
            f"{format_fraction(diag[i])} = {format_fraction(rho_t[i])} <= 0: subsystem {i}'s own "
            "gain cancels its decay rate, so no small-gain vector can exist "
            "(DESIGN.md correction 2 folds gamma_ii into rho_i)"
        )
        return None, rho_t, reason
    cols: list[list[tuple[int, Fraction]]] = [[] for _ in range(p)]
    rws: list[list[tuple[int, Fraction]]] = [[] for _ in range(p)]
    for (i, j), v in sorted(off.items()):
        cols[j].append((i, v))
        rws[i].append((j, v))
    return (
        _Gains(tuple(rho_t), tuple(tuple(c) for c in cols), tuple(tuple(r) for r in rws)),
        rho_t,
        None,
    )


# --------------------------------------------------------------------------- exact checks
def _check_zeta(g: _Gains, zeta: Sequence[Fraction]) -> tuple[bool, str, Fraction | None]:
    """Exact: ``ζ > 0`` and ``ρ̃_j ζ_j − Σ_{i≠j} ζ_i γ̄_ij > 0`` for every ``j``.

    Returns ``(ok, reason, min slack of ζᵀ(I − M) for ζ scaled to max 1)``.
    """
    if len(zeta) != g.p:
        return False, f"zeta has {len(zeta)} entries, expected p={g.p}", None
    for i, z in enumerate(zeta):
        if z <= 0:
            return False, f"zeta[{i}]={format_fraction(z)} is not positive", None
    zmax = max(zeta)
    worst: Fraction | None = None
    for j in range(g.p):
        s = g.rho_t[j] * zeta[j] - sum((zeta[i] * v for i, v in g.cols[j]), Fraction(0))
        if s <= 0:
            return (
                False,
                (
                    f"column {j}: rho_tilde_j*zeta_j - sum_i zeta_i*gamma_ij = "
                    f"{format_fraction(s)} <= 0, so zeta^T M < zeta^T fails there"
                ),
                None,
            )
        slack = s / g.rho_t[j] / zmax
        worst = slack if worst is None or slack < worst else worst
    return True, "zeta > 0 and zeta^T (I - M) > 0 hold exactly", worst


def _check_s(g: _Gains, s: Sequence[Fraction]) -> tuple[bool, str]:
    """Exact: ``s ≥ 0``, ``s ≠ 0`` and ``(M s)_i = Σ_{j≠i} γ̄_ij s_j/ρ̃_j ≥ s_i`` for all ``i``."""
    if len(s) != g.p:
        return False, f"s has {len(s)} entries, expected p={g.p}"
    if any(v < 0 for v in s):
        return False, "s has a negative entry"
    if all(v == 0 for v in s):
        return False, "s is zero"
    for i in range(g.p):
        ms = sum((v * s[j] / g.rho_t[j] for j, v in g.rows[i]), Fraction(0))
        if ms < s[i]:
            return (
                False,
                f"row {i}: (M s)_i = {format_fraction(ms)} < s_i = {format_fraction(s[i])}",
            )
    return True, "s >= 0, s != 0 and Gamma(A^-1(s)) = M s >= s hold exactly"


def _rationalise(v: np.ndarray, den: int, clip_zero: bool) -> list[Fraction] | None:
    """Float vector -> rationals with denominators ≤ ``den``, scaled to max 1."""
    if not np.all(np.isfinite(v)):
        return None
    m = float(np.max(np.abs(v)))
    if m <= 0 or not math.isfinite(m):
        return None
    w = v / m
    out = []
    for x in w.tolist():
        if clip_zero and x < 1e-13:
            x = 0.0
        out.append(Fraction(x).limit_denominator(den))
    return out


# --------------------------------------------------------------------------- numerics
def _spectral_radius(M: sp.csr_matrix, notes: list[str]) -> float:
    p = M.shape[0]
    if M.nnz == 0:
        return 0.0
    if p <= DENSE_MAX:
        ev = np.linalg.eigvals(M.toarray())
        return float(np.max(np.abs(ev)))
    try:
        ev = spla.eigs(M, k=1, which="LM", return_eigenvectors=False, maxiter=300, tol=1e-10)
        return float(np.max(np.abs(ev)))
    except (spla.ArpackNoConvergence, spla.ArpackError) as exc:
        notes.append(f"ARPACK did not converge ({type(exc).__name__}); radius from power iteration")
    # Collatz–Wielandt: for x > 0, min (Mx)_i/x_i <= rho(M) <= max (Mx)_i/x_i; iterate on M + I
    # (primitive when M is irreducible, so periodic spectra such as rings do not stall).
    x = np.ones(p)
    hi = math.nan
    for _ in range(2000):
        y = M @ x + x
        x = y / np.max(y)
        r = (M @ x) / np.maximum(x, 1e-300)
        lo, hi = float(np.min(r)), float(np.max(r))
        if hi - lo < 1e-10 * max(hi, 1e-300):
            break
    return hi


def _lp_zeta(g: _Gains, M: sp.csr_matrix, notes: list[str]) -> np.ndarray | None:
    """LP: maximise ``t`` s.t. ``(I − M)ᵀ ζ ≥ t``, ``ζ ≥ t``, ``Σ ζ = 1``, ``t ≤ 1``."""
    # cvxpy takes about a second to import: only a command that solves the LP loads it
    import cvxpy as cp

    p = g.p
    zeta = cp.Variable(p)
    t = cp.Variable()
    A = (sp.identity(p, format="csr") - M).T.tocsr()
    cons = [A @ zeta >= t, zeta >= t, cp.sum(zeta) == 1, t <= 1]
    prob = cp.Problem(cp.Maximize(t), cons)
    for solver in solve_in_turn(prob, ("CLARABEL", "SCS", "HIGHS"), notes, "LP"):
        if prob.status in ("optimal", "optimal_inaccurate") and zeta.value is not None:
            notes.append(f"LP ({solver}, {prob.status}): max min-slack t = {float(t.value):.3g}")
            if float(t.value) <= 0:
                return None
            return np.asarray(zeta.value, dtype=float)
        notes.append(f"LP solver {solver} status {prob.status}")
    return None


def _linear_zeta(g: _Gains, M: sp.csr_matrix, notes: list[str]) -> np.ndarray | None:
    """``ζ = (I − Mᵀ)⁻¹ 1 = Σ_k (Mᵀ)ᵏ 1`` — positive whenever ``ρ(M) < 1``, slack exactly 1."""
    p = g.p
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            z = spla.spsolve((sp.identity(p, format="csc") - M.T).tocsc(), np.ones(p))
    except (RuntimeError, ValueError) as exc:
        notes.append(f"sparse solve failed: {exc}")
        return None
    z = np.atleast_1d(np.asarray(z, dtype=float))
    if not np.all(np.isfinite(z)) or np.min(z) <= 0:
        return None
    return z


def _exact_linear_zeta(g: _Gains) -> list[Fraction] | None:
    """Exact rational solution of ``(I − Mᵀ) ζ = 1`` scaled by ``ρ̃`` (python-flint)."""
    p = g.p
    # column j of (I - M)^T zeta = 1 reads zeta_j - sum_i zeta_i gamma_ij/rho_t_j = 1;
    # multiply by rho_t_j to stay in small integers-over-rationals.
    A = flint.fmpq_mat(p, p)
    b = flint.fmpq_mat(p, 1)
    for j in range(p):
        A[j, j] = flint.fmpq(g.rho_t[j].numerator, g.rho_t[j].denominator)
        for i, v in g.cols[j]:
            A[j, i] = A[j, i] - flint.fmpq(v.numerator, v.denominator)
        b[j, 0] = flint.fmpq(g.rho_t[j].numerator, g.rho_t[j].denominator)
    try:
        x = A.solve(b)
    except ZeroDivisionError:
        return None
    return [Fraction(int(x[i, 0].p), int(x[i, 0].q)) for i in range(p)]


def _perron_candidates(M: sp.csr_matrix) -> list[np.ndarray]:
    p = M.shape[0]
    out: list[np.ndarray] = []
    if p <= DENSE_MAX:
        w, V = np.linalg.eig(M.toarray())
        k = int(np.argmax(w.real))
        v = V[:, k].real
        v = v if v.sum() >= 0 else -v
        out.append(np.clip(v, 0, None))
    x = np.ones(p)
    for _ in range(3000):  # power iteration on M + I (primitive for irreducible M)
        y = M @ x + x
        x = y / np.max(y)
    out.append(x)
    return out


def _lp_s(M: sp.csr_matrix) -> np.ndarray | None:
    """LP feasibility (HiGHS vertex): ``s ≥ 0``, ``Σ s = 1``, ``(M − I) s ≥ 0``."""
    p = M.shape[0]
    A_ub = (sp.identity(p, format="csr") - M).tocsr()
    res = linprog(
        np.zeros(p),
        A_ub=A_ub,
        b_ub=np.zeros(p),
        A_eq=np.ones((1, p)),
        b_eq=[1.0],
        bounds=[(0, None)] * p,
        method="highs",
    )
    return np.asarray(res.x, dtype=float) if res.status == 0 and res.x is not None else None


def _exact_null_s(g: _Gains) -> list[list[Fraction]]:
    """Exact null-space vectors of ``diag(ρ̃)(I − M)`` (for ``ρ(M) = 1`` exactly)."""
    p = g.p
    A = flint.fmpq_mat(p, p)
    for i in range(p):
        A[i, i] = flint.fmpq(1)
        for j, v in g.rows[i]:
            q = v / g.rho_t[j]
            A[i, j] = A[i, j] - flint.fmpq(q.numerator, q.denominator)
    R, rank = A.rref()
    if rank == p:
        return []
    pivots: list[int] = []
    r = 0
    for c in range(p):
        if r < rank and R[r, c] != 0:
            pivots.append(c)
            r += 1
    free = [c for c in range(p) if c not in pivots]
    vecs = []
    for f in free:
        v = [Fraction(0)] * p
        v[f] = Fraction(1)
        for r, c in enumerate(pivots):
            e = -R[r, f]
            v[c] = Fraction(int(e.p), int(e.q))
        vecs.append(v)
        vecs.append([-x for x in v])
    return vecs


# --------------------------------------------------------------------------- public API
def solve_small_gain(rho: Sequence[object], gamma: object) -> SmallGainResult:
    """Decide the linear small-gain condition of Def. 4(iii) / Def. 6(iii) exactly.

    ``rho``: ``(p,)`` decay rates ``ρ̄_i > 0``; ``gamma``: ``p × p`` gains ``γ̄_ij ≥ 0``
    (nested sequence, numpy array, ``scipy.sparse`` matrix or a mapping ``{(i, j): γ̄_ij}`` of
    the nonzero entries; diagonal allowed and
    folded into ``ρ̃_i = ρ̄_i − γ̄_ii``).  Numbers are converted exactly (floats and
    strings through their decimal spelling, :func:`~certify.prove.exact.to_fraction`).

    Proof: an LP (cvxpy; Clarabel, then SCS, then HiGHS) maximises the minimal slack of
    ``ζ ≥ t``, ``ζᵀ(I − M) ≥ t`` with ``Σζ = 1``; ``ζ`` is rounded to small-denominator
    rationals and re-checked exactly.  Fallbacks: ``ζ = (I − Mᵀ)⁻¹1`` in floating point,
    then solved exactly (``p ≤ 300``).  Falsification: a rational ``s ≥ 0, s ≠ 0`` with
    ``M s ≥ s`` exactly (Perron vector, HiGHS vertex, or exact null space).
    """
    g, rho_t, reason = _exact_gains(rho, gamma)
    p = len(rho_t)
    rt = tuple(format_fraction(r) for r in rho_t)
    if g is None:
        return SmallGainResult("falsified", reason or "", p, rt, math.nan, method="rho_tilde")
    notes: list[str] = []
    M = g.float_matrix()
    radius = _spectral_radius(M, notes)
    near = 1e-6
    # --- proof attempts (skip when numerics say clearly impossible)
    if not (radius >= 1 + near):
        # lazy: each candidate is rationalised and checked only if the previous failed
        def rounded(z: np.ndarray | None) -> Iterator[list[Fraction]]:
            if z is None:
                return
            for d in _DENOMINATORS:
                c = _rationalise(z, d, False)
                if c is not None:
                    yield c

        def exact_solve() -> Iterator[list[Fraction]]:
            z = _exact_linear_zeta(g)
            if z is not None:
                yield z

        candidates: list[tuple[str, Callable[[], Iterator[list[Fraction]]]]] = []
        if p <= DENSE_MAX:
            candidates.append(("lp", lambda: rounded(_lp_zeta(g, M, notes))))
        candidates.append(("neumann", lambda: rounded(_linear_zeta(g, M, notes))))
        if p <= EXACT_SOLVE_MAX:
            candidates.append(("exact-solve", exact_solve))
        for method, make in candidates:
            for zeta in make():
                ok, why, slack = _check_zeta(g, zeta)
                if ok:
                    zmax = max(zeta)
                    zeta_n = [z / zmax for z in zeta]
                    return SmallGainResult(
                        "proved",
                        f"small gain holds: {why}; spectral radius rho(M) ~ {radius:.6g} < 1 "
                        f"(exact bound: rho(M) <= 1 - {float(slack):.3g} by Collatz-Wielandt)",
                        p,
                        rt,
                        radius,
                        zeta=tuple(format_fraction(z) for z in zeta_n),
                        min_slack=float(slack) if slack is not None else None,
                        method=method,
                        notes=tuple(notes),
                    )
    # --- falsification attempts
    if not (radius < 1 - near):
        for v in _perron_candidates(M):
            for d in _DENOMINATORS:
                c = _rationalise(v, d, True)
                if c is not None and _check_s(g, c)[0]:
                    return _falsified(c, radius, p, rt, "perron", notes)
        v = _lp_s(M)
        if v is not None:
            for d in _DENOMINATORS:
                c = _rationalise(v, d, True)
                if c is not None and _check_s(g, c)[0]:
                    return _falsified(c, radius, p, rt, "lp-vertex", notes)
        if p <= EXACT_SOLVE_MAX:
            for s in _exact_null_s(g):
                if _check_s(g, s)[0]:
                    return _falsified(s, radius, p, rt, "exact-nullspace", notes)
    return SmallGainResult(
        "inconclusive",
        f"no exact certificate either way: spectral radius rho(M) ~ {radius:.12g} "
        "(within rounding of 1, or the solvers failed); see notes",
        p,
        rt,
        radius,
        method="none",
        notes=tuple(notes),
    )


def _falsified(
    s: list[Fraction], radius: float, p: int, rt: tuple[str, ...], method: str, notes: list[str]
) -> SmallGainResult:
    m = max(s)
    s = [v / m for v in s]
    return SmallGainResult(
        "falsified",
        "small gain fails: s >= 0, s != 0 with Gamma(A^-1(s)) = M s >= s holds exactly, so "
        "zeta^T Gamma(A^-1(s)) >= zeta^T s for EVERY zeta > 0 and no small-gain vector exists "
        f"(Def. 4(iii)/6(iii)); spectral radius rho(M) ~ {radius:.6g} >= 1",
        p,
        rt,
        radius,
        violating_s=tuple(format_fraction(v) for v in s),
        method=method,
        notes=tuple(notes),
    )


def verify_small_gain(
    cert: dict[str, Any], rho: Sequence[object], gamma: object
) -> tuple[bool, str]:
    """Re-check a stored *proved* certificate in exact rational arithmetic.

    Only ``cert["zeta"]`` is taken from the certificate; ``ρ̃`` and ``M`` are rebuilt
    from the caller's ``rho`` and ``gamma``, so a certificate cannot change the gains it
    speaks about.  ``ok`` is True iff ``ζ > 0`` and ``ζᵀ(I − M) > 0`` hold exactly.
    Malformed certificates raise :class:`~certify.errors.ProofFileError`.
    """
    if not isinstance(cert, dict) or "zeta" not in cert:
        raise ProofFileError("small-gain certificate must be a dict with a 'zeta' list")
    raw = cert["zeta"]
    if raw is None:
        return False, "certificate has no zeta (it does not claim the small-gain condition holds)"
    if not isinstance(raw, list):
        raise ProofFileError("small-gain certificate: 'zeta' must be a list of 'p/q' strings")
    zeta = [parse_fraction(z, f"zeta[{i}]") for i, z in enumerate(raw)]
    g, _rho_t, reason = _exact_gains(rho, gamma)
    if g is None:
        return False, reason or "rho_tilde <= 0"
    ok, why, _ = _check_zeta(g, zeta)
    return ok, why


def verify_small_gain_counterexample(
    s: Sequence[str], rho: Sequence[object], gamma: object
) -> tuple[bool, str]:
    """Exact check of a falsification: ``s ≥ 0, s ≠ 0`` and ``Γ(A⁻¹(s)) = M s ≥ s``."""
    vec = [parse_fraction(v, f"s[{i}]") for i, v in enumerate(s)]
    g, _rho_t, reason = _exact_gains(rho, gamma)
    if g is None:
        return True, reason or "rho_tilde <= 0"
    return _check_s(g, vec)
