"""Rightmost characteristic roots: pseudospectral discretization, then Newton.

1. Breda–Maset–Vermiglio (SIAM J. Sci. Comput. 27, 2005; the method behind TDS-CONTROL
   and DDE-BIFTOOL): the infinitesimal generator of the solution semigroup on
   ``C([−τ_max, 0], Rⁿ)`` is collocated at the ``N + 1`` Chebyshev extremal points of
   ``[−τ_max, 0]``.  Rows 1…N differentiate the interpolating polynomial; row 0 is the
   right-hand side ``A0 p(0) + Σ A_k p(−τ_k) + ∫ A(θ) p(θ) dθ`` (point values by
   barycentric interpolation, integrals by Gauss–Legendre quadrature of kernel ×
   Lagrange basis).  Its eigenvalues (numpy) approximate the rightmost roots with
   spectral accuracy.
2. Newton on ``det Δ(λ)``: ``λ ← λ − 1/tr(Δ(λ)⁻¹ Δ'(λ))``.  Distributed terms are exact
   for polynomial×exponential kernels (closed-form ``∫_a^b θ^m e^{μθ} dθ``), otherwise
   Gauss–Legendre quadrature with :data:`QUAD_NODES` nodes (the result says which).

This is evidence (floating point), not proof: :mod:`certify.spectrum.enclose` encloses a
root rigorously.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from certify.errors import UsageError
from certify.spectrum.linearize import CharacteristicData, NumericData

__all__ = ["MAX_SIZE", "QUAD_NODES", "Root", "char_matrix", "default_N", "discretize", "newton",
           "rightmost_roots", "track_roots", "unstable_radius"]

#: Gauss–Legendre nodes for kernels without a closed-form integral
QUAD_NODES = 64
#: the largest discretized generator solved densely (O(size³) work)
MAX_SIZE = 4000


@dataclass(frozen=True)
class Root:
    """A characteristic root (Im λ ≥ 0 of a conjugate pair) and how it was found."""

    value: complex
    residual: float       # σ_min(Δ(λ)) relative to the size of its terms, after Newton
    converged: bool
    from_discretization: complex

    @property
    def real(self) -> float:
        return self.value.real


def _cheb(N: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev extremal points on [−1, 1] (x_0 = 1) and the differentiation matrix (Trefethen)."""
    x = np.cos(np.pi * np.arange(N + 1) / N)
    c = np.hstack([2.0, np.ones(N - 1), 2.0]) * (-1.0) ** np.arange(N + 1)
    X = np.tile(x, (N + 1, 1)).T
    dX = X - X.T
    D = np.outer(c, 1.0 / c) / (dX + np.eye(N + 1))
    D -= np.diag(D.sum(axis=1))
    return x, D


def _lagrange(nodes: np.ndarray, t: np.ndarray) -> np.ndarray:
    """ℓ_j(t) for the Chebyshev extremal nodes (barycentric formula); shape (len t, N + 1)."""
    N = len(nodes) - 1
    w = (-1.0) ** np.arange(N + 1)
    w[0] *= 0.5
    w[-1] *= 0.5
    t = np.atleast_1d(t).astype(float)
    diff = t[:, None] - nodes[None, :]
    out = np.empty_like(diff)
    exact = np.isclose(diff, 0.0, rtol=0.0, atol=1e-15)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = w[None, :] / diff
        out = q / q.sum(axis=1, keepdims=True)
    rows = exact.any(axis=1)
    out[rows] = exact[rows].astype(float)
    return out


def discretize(data: NumericData, N: int) -> np.ndarray:
    """The collocated generator, a square matrix of size n(N + 1) (module docstring)."""
    n, T = data.n, data.tau_max
    x, D = _cheb(N)
    nodes = T * (x - 1.0) / 2.0  # θ_0 = 0 … θ_N = −T
    M = np.zeros((n * (N + 1), n * (N + 1)))
    M[n:, :] = np.kron(D[1:, :] * (2.0 / T), np.eye(n))
    row = np.zeros((n, n * (N + 1)))
    row[:, :n] += data.A0
    for tau, A in data.delays:
        ell = _lagrange(nodes, np.array([-tau]))[0]
        row += np.kron(ell[None, :], A)
    for a, b, K, _ in data.kernels:
        g, w = np.polynomial.legendre.leggauss(N + QUAD_NODES)
        th = (b - a) / 2.0 * g + (a + b) / 2.0
        w = w * (b - a) / 2.0
        ell = _lagrange(nodes, th)               # (Q, N+1)
        Kq = K(th)                               # (Q, n, n)
        row += _kernel_row(w, ell, Kq)
    M[:n, :] = row
    return M


def _kernel_row(w: np.ndarray, ell: np.ndarray, Kq: np.ndarray) -> np.ndarray:
    # block j of the row is ∫ A(θ) ℓ_j(θ) dθ ≈ Σ_q w_q ℓ_j(θ_q) A(θ_q)
    blocks = np.einsum("q,qj,qik->jik", w, ell, Kq)
    return np.hstack(list(blocks))


def _power_exp_integrals(mu: complex, a: float, b: float, mmax: int) -> list[complex]:
    """∫_a^b θ^m e^{μθ} dθ for m = 0…mmax (series for small |μ|, else integration by parts)."""
    L = max(abs(a), abs(b))
    if abs(mu) * L <= 2.0:
        out = []
        for m in range(mmax + 1):
            s, term_fac = 0j, 1.0 + 0j
            for k in range(80):
                s += term_fac * (b ** (m + k + 1) - a ** (m + k + 1)) / (m + k + 1)
                term_fac *= mu / (k + 1)
            out.append(s)
        return out
    eb, ea = np.exp(mu * b), np.exp(mu * a)
    out = [(eb - ea) / mu]
    for m in range(1, mmax + 1):
        out.append((b ** m * eb - a ** m * ea) / mu - m / mu * out[-1])
    return out


def _kernel_integral(lam: complex, a: float, b: float, K, terms, order: int) -> np.ndarray:
    """∫_a^b θ^order A(θ) e^{λθ} dθ (order 0: Δ's term; 1: the derivative's)."""
    if terms is not None:
        n = len(terms)
        out = np.zeros((n, n), dtype=complex)
        for i in range(n):
            for j in range(n):
                for c, m, r in terms[i][j]:
                    out[i, j] += c * _power_exp_integrals(lam + r, a, b, m + order)[m + order]
        return out
    g, w = np.polynomial.legendre.leggauss(QUAD_NODES)
    th = (b - a) / 2.0 * g + (a + b) / 2.0
    w = w * (b - a) / 2.0 * np.exp(lam * th) * th ** order
    return np.einsum("q,qik->ik", w, K(th))


def char_matrix(data: NumericData, lam: complex) -> tuple[np.ndarray, np.ndarray]:
    """``(Δ(λ), Δ'(λ))`` in floating point."""
    n = data.n
    Dl = lam * np.eye(n, dtype=complex) - data.A0
    Dp = np.eye(n, dtype=complex)
    for tau, A in data.delays:
        e = np.exp(-lam * tau)
        Dl -= A * e
        Dp += tau * A * e
    for a, b, K, terms in data.kernels:
        Dl -= _kernel_integral(lam, a, b, K, terms, 0)
        Dp -= _kernel_integral(lam, a, b, K, terms, 1)
    return Dl, Dp


def newton(data: NumericData, lam0: complex, tol: float = 1e-13,
           maxit: int = 60) -> tuple[complex, bool, float]:
    """Newton on det Δ from ``lam0``: (λ, converged, relative residual σ_min(Δ)/scale)."""
    lam = complex(lam0)
    ok = False
    for _ in range(maxit):
        Dl, Dp = char_matrix(data, lam)
        try:
            t = np.trace(np.linalg.solve(Dl, Dp))
        except np.linalg.LinAlgError:
            ok = True  # Δ(λ) exactly singular: λ is a root
            break
        if not np.isfinite(t) or t == 0:
            break
        step = 1.0 / t
        lam -= step
        if abs(step) <= tol * (1.0 + abs(lam)):
            ok = True
            break
    Dl, _ = char_matrix(data, lam)
    s = np.linalg.svd(Dl, compute_uv=False)
    # relative to the size of Δ's terms (σ_max alone is 1 for every scalar equation)
    scale = 1.0 + abs(lam) + np.linalg.norm(data.A0, 2) + sum(
        np.linalg.norm(A, 2) * abs(np.exp(-lam * tau)) for tau, A in data.delays)
    res = float(s[-1] / scale) if np.isfinite(s[-1]) else math.inf
    return lam, ok and math.isfinite(lam.real) and math.isfinite(lam.imag), res


def unstable_radius(data: NumericData) -> float:
    """R with every root in Re λ ≥ 0 inside |λ| ≤ R: there ‖e^{−λτ}‖ ≤ 1 and ‖e^{λθ}‖ ≤ 1
    (θ ≤ 0), so ``λv = A0 v + …`` gives |λ| ≤ ‖A0‖ + Σ‖A_k‖ + Σ∫‖A(θ)‖dθ (2-norms)."""
    R = np.linalg.norm(data.A0, 2) + sum(np.linalg.norm(A, 2) for _, A in data.delays)
    for a, b, K, _ in data.kernels:
        g, w = np.polynomial.legendre.leggauss(QUAD_NODES)
        th = (b - a) / 2.0 * g + (a + b) / 2.0
        R += float(np.sum(w * (b - a) / 2.0 * np.array([np.linalg.norm(M, 2) for M in K(th)])))
    return float(R)


def default_N(data: CharacteristicData | NumericData) -> int:
    """Collocation degree: 40, or more when roots in Re λ ≥ 0 may have |λ|·τ_max large.

    Such roots lie in |λ| ≤ R (:func:`unstable_radius`); Chebyshev interpolation of e^{λθ}
    on an interval of length τ_max needs about |λ|τ_max/2 points (π per wavelength) plus a
    few tens for accuracy, so N = 0.75·R·τ_max + 20 leaves a factor 1.5; at most 160.
    """
    num = data if isinstance(data, NumericData) else data.numeric()
    if num.tau_max == 0:
        return 0
    return int(min(160, max(40, math.ceil(0.75 * unstable_radius(num) * num.tau_max) + 20)))


def rightmost_roots(data: CharacteristicData, count: int = 6, N: int | None = None) -> list[Root]:
    """The ``count`` rightmost roots (Im λ ≥ 0 of each conjugate pair), Newton-refined.

    Discretization eigenvalues whose Newton iteration does not converge are dropped;
    refined roots closer than 1e-8 (relative) are merged.
    """
    num = data.numeric()
    n = num.n
    if num.tau_max == 0:
        # no history term: an ODE, whose roots are the eigenvalues of A0 (+ kernels on a null set)
        ev = scipy.linalg.eigvals(num.A0)
        roots = [Root(complex(v), 0.0, True, complex(v)) for v in ev if v.imag >= -1e-14]
        roots.sort(key=lambda r: (-r.real, -abs(r.value.imag)))
        return roots[:count]
    N = N or default_N(num)  # the float copy: kernels are compiled once
    if n * (N + 1) > MAX_SIZE:
        raise UsageError(
            f"the discretized generator would have size n(N+1) = {n}·{N + 1} = {n * (N + 1)} > "
            f"{MAX_SIZE} (dense eigenvalues); linearize a smaller instance (e.g. --set p=… for a "
            "family) or pass a smaller N")
    ev = scipy.linalg.eigvals(discretize(num, N))
    ev = ev[np.isfinite(ev)]
    ev = ev[ev.imag >= -1e-9]
    ev = ev[np.argsort(-ev.real)]
    return _refine(num, [complex(v) for v in ev[: max(4 * count, count + 2 * n)]], count)


def _refine(num: NumericData, seeds: list[complex], count: int) -> list[Root]:
    """Newton from each seed; drop the non-converged and those that wandered, merge duplicates."""
    out: list[Root] = []
    for v in seeds:
        lam, ok, res = newton(num, v)
        if not ok or abs(lam - v) > 0.1 * (1.0 + abs(v)):
            continue
        if lam.imag < 0:
            lam = lam.conjugate()
        if abs(lam.imag) < 1e-12 * (1 + abs(lam)):
            lam = complex(lam.real, 0.0)
        if any(abs(lam - r.value) <= 1e-8 * (1.0 + abs(lam)) for r in out):
            continue
        out.append(Root(complex(lam), res, ok, v))
    out.sort(key=lambda r: (-r.real, -abs(r.value.imag)))
    return out[:count]


def track_roots(data: CharacteristicData, seeds: list[complex], count: int = 6) -> list[Root]:
    """Roots continued by Newton from ``seeds`` (roots at a nearby parameter value): no
    discretization, so only the seeded roots are found — continuation, not a spectrum."""
    return _refine(data.numeric(), [complex(s) for s in seeds], count)
