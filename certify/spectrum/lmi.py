"""Lyapunov–Krasovskii functionals of linear DDEs as LMIs: synthesis and exact decision.

The linear(ized) system, with ``m`` distinct delays ``h_1 < … < h_m`` (from
:func:`~certify.spectrum.linearize.linearize`), is

    ẋ(t) = A0 x(t) + Σ_k A_k x(t − h_k) + Σ_k D_k ∫_{t−h_k}^t x(s) ds,

(``D_k``: a constant kernel on ``[−h_k, 0]``; other kernels are outside these classes).
With ``ξ = (x, x(t−h_1), …, x(t−h_m), y_1, …, y_m)``, ``y_k = ∫_{t−h_k}^t x``, every class
below reads ``D⁺V ≤ ξᵀ Ψ ξ``; ``P, Q_k, R_k ≻ 0`` and ``Ψ ≺ 0`` give ``D⁺V ≤ −ε|x|²`` with
``V ≥ ε|x(t)|²``, hence exponential stability of the linear DDE (the Lyapunov–Krasovskii
theorem: Gu, Kharitonov & Chen, *Stability of Time-Delay Systems*, Birkhäuser 2003,
Thm. 1.3; Fridman, *Introduction to Time-Delay Systems*, Birkhäuser 2014, Thm. 3.1) and, by
linearized stability (Hale & Verduyn Lunel 1993, Ch. 10), local exponential stability of the
nonlinear model's equilibrium.  ``A = [A0, A_1…A_m, D_1…D_m]`` is the row with ``ẋ = Aξ``;
``E_0, E_k, F_k`` select ``x, x(t−h_k), y_k`` from ``ξ``; ``He(X) = X + Xᵀ``.

* ``krasovskii`` (delay-independent; discrete delays only): ``V = xᵀPx + Σ_k ∫_{t−h_k}^t xᵀQ_k x``,
  ``Ψ = He(E_0ᵀ P A) + E_0ᵀ(Σ Q_k)E_0 − Σ E_kᵀ Q_k E_k`` — the LMI
  ``[[A0ᵀP + PA0 + ΣQ_k, PA_1 …], [·, −diag Q_k]] ≺ 0``.  Ψ does not contain ``h``:
  feasibility proves stability **for every** ``h_k ≥ 0`` (Gu, Kharitonov & Chen 2003, §3.3).
* ``jensen`` (delay-dependent; discrete delays only): ``V`` above plus
  ``Σ_k h_k ∫_{−h_k}^0 ∫_{t+θ}^t ẋᵀ R_k ẋ``; Jensen's inequality
  ``h ∫_{t−h}^t ẋᵀRẋ ≥ (x − x_h)ᵀR(x − x_h)`` gives
  ``Ψ_J = Ψ_K + Σ_k h_k² AᵀR_kA − Σ_k (E_0 − E_k)ᵀ R_k (E_0 − E_k)``
  (Gu, Kharitonov & Chen 2003, Prop. 5.21 / §5.7; the "Jensen" row of Seuret & Gouaisbaut,
  "Wirtinger-based integral inequality: application to time-delay systems", Automatica 49,
  2013, Table 1).  Feasibility at ``h`` proves stability **for every** ``τ_k ∈ [0, h_k]``:
  with ``R_k' = R_k h_k²/τ_k²`` the LMI at ``τ`` is ``Ψ_J(τ) ⪯ Ψ_J(h) ≺ 0``, and at
  ``τ_k = 0`` the congruence ``E_k = E_0`` leaves ``He(P(A0 + A_k)) + … ≺ 0``.  It cannot prove
  a system that is unstable at ``τ = 0`` (the two-crossing window).
* ``wirtinger`` (delay-dependent; discrete delays and constant distributed kernels):
  ``V = ηᵀPη + Σ∫Q_k + Σ h_k∫∫ẋᵀR_kẋ`` with ``η = (x, y_1, …, y_m)``, ``η̇ = (Aξ, x − x(t−h_k))``;
  Wirtinger's inequality ``h∫_{t−h}^t ẋᵀRẋ ≥ (x − x_h)ᵀR(x − x_h) + 3ΩᵀRΩ``,
  ``Ω = x + x_h − (2/h) y`` (Seuret & Gouaisbaut 2013, Lemma 3 and Theorem 5) gives
  ``Ψ_W = He(GᵀPH) + E_0ᵀ(ΣQ_k)E_0 − ΣE_kᵀQ_kE_k + Σh_k²AᵀR_kA − Σ[(E_0−E_k)ᵀR_k(E_0−E_k) + 3Ω_kᵀR_kΩ_k]``
  (``G = (E_0; F_k)``, ``H = (A; E_0 − E_k)``).  ``η`` depends on ``h``: feasibility proves
  stability **at the stated delays only** — which is what a stability window needs.

Synthesis (:func:`synthesize`) maximizes a margin ``t`` (``P, Q, R ⪰ tI``, ``Ψ ⪯ −tI``,
each ⪯ I) with cvxpy (Clarabel; SCS if it fails) — floating point that only *proposes*
matrices.  They are rounded to rationals and :func:`decide` decides the LMIs **exactly**:
``Ψ`` is rebuilt over ℚ (python-flint ``fmpq``) from the exact A-matrices and delays, and
each matrix that must be positive definite has every leading pivot of its LDLᵀ > 0
(Sylvester's criterion).  No float enters the decision.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np
import sympy as sp
from flint import fmpq

from certify.errors import UsageError
from certify.model.features import THETA
from certify.spectrum.linearize import CharacteristicData

__all__ = ["CLAIMS", "CLASSES", "LinearSystem", "NotApplicable", "decide", "is_positive_definite",
           "matrices_to_json", "parse_matrices", "pivots_positive", "prove", "psi", "rationalize", "shapes",
           "synthesize", "system_of"]

#: the functional classes, weakest first
CLASSES = ("krasovskii", "jensen", "wirtinger")
#: what feasibility of each class proves (stated in certificates and reports)
CLAIMS = {
    "krasovskii": "exponentially stable for every delay value h_k ≥ 0 (delay-independent; these matrices)",
    "jensen": "exponentially stable for every delay vector with 0 ≤ τ_k ≤ h_k (these matrices)",
    "wirtinger": "exponentially stable at the stated delays",
}
#: rationals proposed from the solver's floats: denominators up to this
DENOMINATOR = 10 ** 12


class NotApplicable(ValueError):
    """The system is outside a class (distributed kernels, irrational data); says why."""


@dataclass(frozen=True)
class LinearSystem:
    """Exact data of ``ẋ = A0 x + Σ A_k x(t − h_k) + Σ D_k ∫_{t−h_k}^t x`` (fmpq object arrays)."""

    A0: np.ndarray
    h: tuple[fmpq, ...]
    A: tuple[np.ndarray, ...]
    D: tuple[np.ndarray, ...]

    @property
    def n(self) -> int:
        return self.A0.shape[0]

    @property
    def m(self) -> int:
        return len(self.h)

    @property
    def distributed(self) -> bool:
        return any(any(v != 0 for v in Dk.flat) for Dk in self.D)


def _q(v: sp.Expr, what: str) -> fmpq:
    v = sp.nsimplify(v) if isinstance(v, sp.Float) else sp.sympify(v)
    if not v.is_Rational:
        raise NotApplicable(f"{what} = {sp.sstr(v)} is not rational; the exact LMI test needs "
                            "rational data")
    return fmpq(int(v.p), int(v.q))


def _qmat(M: sp.Matrix, what: str) -> np.ndarray:
    out = np.empty((M.rows, M.cols), dtype=object)
    for i in range(M.rows):
        for j in range(M.cols):
            out[i, j] = _q(M[i, j], f"{what}[{i},{j}]")
    return out


def _zeros(n: int, cols: int | None = None) -> np.ndarray:
    out = np.empty((n, n if cols is None else cols), dtype=object)
    out[...] = fmpq(0)
    return out


def system_of(data: CharacteristicData) -> LinearSystem:
    """The exact :class:`LinearSystem` of characteristic data, or :class:`NotApplicable`."""
    n = data.n
    A0 = _qmat(data.A0, "A0")
    disc: dict[fmpq, np.ndarray] = {}
    dist: dict[fmpq, np.ndarray] = {}
    for tau, A in data.delays:
        h = _q(tau, "a delay")
        if h == 0:
            A0 = A0 + _qmat(A, "A(0)")
            continue
        disc[h] = disc.get(h, _zeros(n)) + _qmat(A, f"A(τ={tau})")
    for k in data.kernels:
        if k.b != 0 or k.A.has(THETA) or not (k.a < 0):
            raise NotApplicable(f"the distributed kernel on [{k.a}, {k.b}] is not a constant matrix "
                                "on [−h, 0]; these classes cover only ∫_{t−h}^t D x(s) ds")
        h = _q(-k.a, "a kernel's delay")
        dist[h] = dist.get(h, _zeros(n)) + _qmat(k.A, f"D(h={-k.a})")
    hs = tuple(sorted(set(disc) | set(dist)))
    return LinearSystem(A0, hs, tuple(disc.get(h, _zeros(n)) for h in hs),
                        tuple(dist.get(h, _zeros(n)) for h in hs))


# --------------------------------------------------------------------------- the LMIs
def shapes(cls: str, sys: LinearSystem) -> dict[str, list[int]]:
    """The decision matrices of ``cls``: name → the sizes of its blocks (one per delay for Q, R)."""
    n, m = sys.n, sys.m
    if cls not in CLASSES:
        raise UsageError(f"class={cls!r} must be one of {', '.join(CLASSES)}")
    if cls != "wirtinger" and sys.distributed:
        raise NotApplicable(f"the {cls} class has no term for a distributed delay (use wirtinger)")
    if cls == "krasovskii":
        return {"P": [n], "Q": [n] * m}
    if cls == "jensen":
        return {"P": [n], "Q": [n] * m, "R": [n] * m}
    return {"P": [n * (1 + m)], "Q": [n] * m, "R": [n] * m}


def _selectors(cls: str, sys: LinearSystem, one: Any, zero: Any):
    """E_0, E_k, F_k and the row A (ẋ = Aξ) as arrays over the ring of ``one``/``zero``."""
    n, m = sys.n, sys.m
    width = n * (1 + m) + (n * m if cls == "wirtinger" else 0)

    def sel(block: int) -> np.ndarray:
        out = np.empty((n, width), dtype=object)
        out[...] = zero
        for i in range(n):
            out[i, block * n + i] = one
        return out

    E = [sel(k) for k in range(m + 1)]
    F = [sel(1 + m + k) for k in range(m)] if cls == "wirtinger" else []
    blocks = [sys.A0, *sys.A] + (list(sys.D) if cls == "wirtinger" else [])
    A = np.concatenate(blocks, axis=1)
    return E, F, A


def psi(cls: str, sys: LinearSystem, mats: Mapping[str, Any], *, exact: bool = True) -> Any:
    """Ψ of ``cls`` (module docstring) for decision matrices ``mats`` = {P, Q: [..], R: [..]}.

    ``exact``: fmpq object arrays throughout (the decision); otherwise the system is made float
    and ``mats`` may be cvxpy expressions (the synthesis) — the same formula either way.
    """
    one, zero = (fmpq(1), fmpq(0)) if exact else (1.0, 0.0)
    E, F, A = _selectors(cls, sys, one, zero)
    h = list(sys.h)
    if not exact:
        E = [e.astype(float) for e in E]
        F = [f.astype(float) for f in F]
        A = A.astype(float)
        h = [float(x) for x in h]
    P, Q, R = mats["P"], list(mats.get("Q", [])), list(mats.get("R", []))
    E0 = E[0]
    if cls == "wirtinger":
        G = np.concatenate([E0, *F], axis=0)
        H = np.concatenate([A, *[E0 - E[k + 1] for k in range(sys.m)]], axis=0)
        cross = G.T @ P @ H
    else:
        cross = E0.T @ P @ A
    out = cross + cross.T
    for k in range(sys.m):
        Ek = E[k + 1]
        out = out + E0.T @ Q[k] @ E0 - Ek.T @ Q[k] @ Ek
        if cls == "krasovskii":
            continue
        d = E0 - Ek
        out = out + (h[k] * h[k]) * (A.T @ R[k] @ A) - d.T @ R[k] @ d
        if cls == "wirtinger":
            om = E0 + Ek - F[k] * (2 / h[k] if not exact else fmpq(2) / h[k])
            out = out - 3 * (om.T @ R[k] @ om)
    return out


def is_positive_definite(M: np.ndarray) -> bool:
    """Exact test over ℚ: every pivot of the symmetric LDLᵀ elimination is > 0 (Sylvester)."""
    n = M.shape[0]
    if M.shape != (n, n):
        return False
    a = [[fmpq(M[i, j]) for j in range(n)] for i in range(n)]
    for i in range(n):
        for j in range(i):
            if a[i][j] != a[j][i]:
                return False
    return pivots_positive(a)


def pivots_positive(a: list[list[Any]]) -> bool:
    """Every pivot of the symmetric elimination of ``a`` (rows of ``fmpq`` or ``arb``, modified
    in place) is > 0.  With arb balls ``>`` holds only for a ball wholly above 0, so ``True``
    is rigorous there too; an update is skipped only for an exact zero factor."""
    n = len(a)
    for k in range(n):
        piv = a[k][k]
        if not piv > 0:
            return False
        for i in range(k + 1, n):
            f = a[i][k] / piv
            if isinstance(f, fmpq) and f == 0:
                continue
            for j in range(k + 1, n):
                a[i][j] -= f * a[k][j]
    return True


def decide(cls: str, sys: LinearSystem, mats: Mapping[str, Any]) -> tuple[bool, str]:
    """Whether rational ``mats`` prove ``cls`` for ``sys``, exactly: ``(ok, reason)``."""
    want = shapes(cls, sys)
    if set(mats) != set(want):
        return False, f"the {cls} class needs the matrices {sorted(want)}, got {sorted(mats)}"
    blocks: list[tuple[str, np.ndarray]] = []
    for name, sizes in want.items():
        got = mats[name] if name != "P" else [mats[name]]
        if len(got) != len(sizes):
            return False, f"{name}: {len(sizes)} block(s) expected (one per delay), got {len(got)}"
        for k, (M, s) in enumerate(zip(got, sizes)):
            if not (isinstance(M, np.ndarray) and M.shape == (s, s)):
                return False, f"{name}[{k}] must be {s}×{s}"
            blocks.append((name if name == "P" else f"{name}[{k}]", M))
    for label, M in blocks:
        if not is_positive_definite(M):
            return False, f"{label} is not positive definite (exact LDLᵀ over ℚ)"
    if not is_positive_definite(-psi(cls, sys, mats)):
        return False, "Ψ ≺ 0 fails: a pivot of −Ψ's exact LDLᵀ over ℚ is ≤ 0"
    return True, f"{cls}: P, Q, R ≻ 0 and Ψ ≺ 0 decided exactly over ℚ ({CLAIMS[cls]})"


# --------------------------------------------------------------------------- synthesis
def synthesize(cls: str, sys: LinearSystem) -> dict[str, Any] | None:
    """Float decision matrices with the largest margin t > 0 (module docstring), or ``None``."""
    import cvxpy as cp  # the solver stack only when a functional is synthesized

    want = shapes(cls, sys)
    var = {name: [cp.Variable((s, s), symmetric=True) for s in sizes] for name, sizes in want.items()}
    mats = {"P": var["P"][0], **{k: v for k, v in var.items() if k != "P"}}
    t = cp.Variable()
    ps = psi(cls, sys, mats, exact=False)
    ps = (ps + ps.T) / 2  # symmetric already; cvxpy's PSD constraint wants it visibly so
    cons = [ps << -t * np.eye(ps.shape[0]), t <= 1]
    for blocks in var.values():
        for X in blocks:
            s = X.shape[0]
            cons += [X >> t * np.eye(s), X << np.eye(s)]
    prob = cp.Problem(cp.Maximize(t), cons)
    for solver in ("CLARABEL", "SCS"):
        try:
            prob.solve(solver=solver)
        except (cp.error.SolverError, ArithmeticError, ValueError):
            continue
        if prob.status in ("optimal", "optimal_inaccurate") and t.value is not None \
                and math.isfinite(float(t.value)):
            break
    else:
        return None
    if t.value is None or not float(t.value) > 0:
        return None
    return {name: [np.asarray(X.value, dtype=float) for X in blocks] for name, blocks in var.items()}


def rationalize(M: np.ndarray, denominator: int = DENOMINATOR) -> np.ndarray:
    """A symmetric fmpq matrix near the float ``M`` (upper triangle rounded, then mirrored)."""
    if not np.all(np.isfinite(M)):
        raise ValueError("the solver returned a non-finite matrix")
    n = M.shape[0]
    out = np.empty((n, n), dtype=object)
    for i in range(n):
        for j in range(i, n):
            f = Fraction(float((M[i, j] + M[j, i]) / 2)).limit_denominator(denominator)
            out[i, j] = out[j, i] = fmpq(f.numerator, f.denominator)
    return out


def prove(cls: str, sys: LinearSystem) -> dict[str, Any] | None:
    """Rational matrices that :func:`decide` accepts for ``cls``, or ``None``."""
    got = synthesize(cls, sys)
    if got is None:
        return None
    for den in (DENOMINATOR, 10 ** 15):
        try:
            mats: dict[str, Any] = {k: [rationalize(M, den) for M in v] for k, v in got.items()}
        except ValueError:
            return None
        mats["P"] = mats["P"][0]
        if decide(cls, sys, mats)[0]:
            return mats
    return None


def matrices_to_json(mats: Mapping[str, Any]) -> dict[str, Any]:
    """``{P: [[\"p/q\"]], Q: [[[..]]], R: ...}`` (exact strings)."""
    def mat(M: np.ndarray) -> list[list[str]]:
        return [[str(M[i, j]) for j in range(M.shape[1])] for i in range(M.shape[0])]

    return {k: mat(v) if k == "P" else [mat(M) for M in v] for k, v in mats.items()}


def parse_matrices(doc: Mapping[str, Any]) -> dict[str, Any]:
    """The inverse of :func:`matrices_to_json`; ValueError on anything but exact rationals."""
    def mat(rows: Sequence[Sequence[str]]) -> np.ndarray:
        if not isinstance(rows, list) or not rows or any(not isinstance(r, list) or len(r) != len(rows)
                                                           for r in rows):
            raise ValueError("a matrix must be a non-empty square array of strings")
        out = np.empty((len(rows), len(rows)), dtype=object)
        for i, r in enumerate(rows):
            for j, s in enumerate(r):
                out[i, j] = _fmpq_str(s)
        return out

    if not isinstance(doc, Mapping):
        raise ValueError("matrices must be an object")
    out: dict[str, Any] = {}
    for k, v in doc.items():
        if k == "P":
            out[k] = mat(v)
        else:
            if not isinstance(v, list):
                raise ValueError(f"{k} must be a list of matrices")
            out[k] = [mat(M) for M in v]
    return out


def _fmpq_str(s: object) -> fmpq:
    if not isinstance(s, str):
        raise ValueError(f"expected a rational string p/q, got {s!r}")
    p, sep, q = s.partition("/")
    try:
        num, den = int(p), int(q) if sep else 1
    except ValueError:
        raise ValueError(f"{s!r} is not a rational p/q") from None
    if den <= 0:
        raise ValueError(f"{s!r}: the denominator must be positive")
    return fmpq(num, den)
