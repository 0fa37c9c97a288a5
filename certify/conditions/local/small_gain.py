"""``mclf.small_gain`` (Def. 4(iii)) on the sparse gain matrix of a family."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import scipy.sparse as sps
import sympy as sp

from certify.conditions.base import (
    ConditionResult,
)
from certify.conditions.small_gain import linear_coefficient
from certify.model.system import Model
from certify.prove.small_gain import solve_small_gain


def small_gain_result(model: Model) -> ConditionResult:
    """``mclf.small_gain`` on the sparse gain matrix (exact rationals; Def. 4(iii))."""
    def result(status: str, margin: float | None, message: str, evidence: dict) -> ConditionResult:
        return ConditionResult("mclf.small_gain", "mclf.small_gain", "Def. 4(iii)", "", status, 0,
                               margin, message, None, evidence, "network")

    idx = {ly.subsystem: k for k, ly in enumerate(model.lyapunov)}
    labels = list(idx)
    # a family's 10⁴ functionals share a few gain expressions: each is read (and made a
    # Fraction) once
    cache: dict[sp.Expr, Fraction | None] = {}

    def coef(e: sp.Expr) -> Fraction | None:
        if e not in cache:
            c = linear_coefficient(model.numeric(e))
            cache[e] = None if c is None else Fraction(int(c.p), int(c.q))
        return cache[e]

    rho, rows, cols, vals = [], [], [], []
    nonlinear = None
    for ly in model.lyapunov:
        c = coef(ly.rho)
        if c is None:
            nonlinear = f"ρ of {ly.subsystem}"
            break
        if c == 0:
            return result("falsified", None,
                f"falsified: ρ_{ly.subsystem}(s) ≡ 0 is not of class K, and ∫₀^∞ ζ(ρ(s)) ds "
                "= 0 for every positive definite ζ, so item (iii) fails exactly",
                {"violation": f"ρ_{ly.subsystem} ≡ 0"})
        rho.append(c)
        for j, g in ly.gamma.items():
            cg = coef(g)
            if cg is None:
                nonlinear = f"γ of {ly.subsystem} on {j}"
                break
            if cg != 0:
                rows.append(idx[ly.subsystem])
                cols.append(idx[j])
                vals.append(cg)
        if nonlinear:
            break
    if nonlinear:
        return result("inconclusive", None,
            f"inconclusive: {nonlinear} is not linear; the local checker decides linear "
            "gains only (use the full checker's ray search)",
            {})
    p = len(labels)
    # scipy.sparse holds no exact rationals: scale every gain by the common denominator D
    # (M_ij = γ̄_ij/ρ̃_j is invariant) so the matrix is an exact integer one.
    distinct = {*rho, *vals}  # (lcm and max over the distinct values: the same numbers)
    D = math.lcm(*(v.denominator for v in distinct))
    big = max((abs(v) * D for v in distinct), default=0)
    if big < 2**62:
        scaled = {v: int(v * D) for v in distinct}
        rho_in: list = [scaled[v] for v in rho]
        data = np.array([scaled[v] for v in vals], dtype=np.int64)
        exact = "exact integers (gains × their common denominator)"
    else:  # pragma: no cover - huge denominators
        rho_in = list(rho)
        data = np.array([float(v) for v in vals], dtype=float)
        exact = "binary floats (the common denominator overflows int64)"
    G = sps.coo_matrix(
        (data, (np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64))), shape=(p, p)
    ).tocsr()
    r = solve_small_gain(rho_in, G)
    ev = {
        "certificate_summary": {"status": r.status, "spectral_radius": r.spectral_radius},
        "spectral_radius": r.spectral_radius,
        "gains": "linear",
        "sparse": True,
        "nonzeros": len(vals),
        "p": p,
        "entries": exact,
    }
    if r.status == "proved":
        return result("proved", r.min_slack,
            f"proved: exact rational ζ > 0 with ζᵀ(I − M) > 0 for the sparse {p}×{p} gain "
            f"matrix ({len(vals)} nonzeros); spectral radius ρ(M) ≈ "
            f"{r.spectral_radius:.6g} < 1. {r.message}",
            ev)
    if r.status == "falsified":
        ev["violation"] = {"s_nonzeros": int(sum(1 for v in (r.violating_s or ()) if v))}
        return result("falsified", None,
            f"falsified: an exact s ≥ 0, s ≠ 0 with Γ(A⁻¹(s)) ≥ s; spectral radius ρ(M) ≈ "
            f"{r.spectral_radius:.6g} ≥ 1. {r.message}",
            ev)
    return result("inconclusive", None,
        f"inconclusive: {r.message}",
        ev)

