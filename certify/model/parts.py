"""The parsed parts of a :class:`~certify.model.system.Model` (paper §II–IV).

Subsystems (eq. 1), multiple control Lyapunov functionals (Def. 4), barrier functionals
(Def. 6), sliding functionals (eq. 12) and the controller and simulation settings, as
:mod:`certify.model.build` makes them from the specs: every expression is sympy over
feature symbols (:mod:`certify.model.features`).
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from certify.model.features import real_symbol

__all__ = [
    "VSYM",
    "Barrier",
    "Comparison",
    "Lyapunov",
    "QPConfig",
    "S",
    "SimulationConfig",
    "Sliding",
    "SlidingConfig",
    "Subsystem",
    "barrier_symbol",
]

#: The argument of gain functions ``ρ, γ, η, χ, α``.
S = real_symbol("s")
#: Stands for the subsystem's ``V_i`` inside a sliding functional ``U_i = ψ_i(V_i, B)``.
VSYM = real_symbol("V")


def barrier_symbol(name: str) -> sp.Symbol:
    """The symbol standing for barrier ``B_k`` (by name) inside a sliding functional (eq. 12)."""
    return real_symbol(name)


@dataclass(frozen=True)
class Subsystem:
    """Subsystem ``S_i`` of eq. (1), parsed: ``ẋ_i = f_i(x_t) + g_i(x_t) u_i``."""

    name: str
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    symbols: tuple[sp.Symbol, ...]
    f: tuple[sp.Expr, ...]
    g: sp.ImmutableMatrix  # n_i × m_i
    equilibrium: tuple[sp.Expr, ...]
    output: tuple[str, ...]
    input_bounds: tuple[tuple[sp.Expr, sp.Expr], ...] | None
    region: tuple[tuple[sp.Expr, sp.Expr], ...]
    region_given: bool
    initial: tuple[sp.Expr, ...]  # expressions in THETA
    parameters: dict[str, sp.Symbol]

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def m(self) -> int:
        return len(self.inputs)


@dataclass(frozen=True, kw_only=True)
class Comparison:
    """The optional comparison functions ``α_1 ≤ · ≤ α_2`` of Def. 4(i) and Def. 6(i), in ``s``."""

    alpha1: sp.Expr | None
    alpha2: sp.Expr | None


@dataclass(frozen=True)
class Lyapunov(Comparison):
    """``V_i = V_i1 + V_i2`` of subsystem ``i``, its ``ρ_i`` and gains ``γ_ij`` (Def. 4)."""

    subsystem: str
    V1: sp.Expr
    V2: sp.Expr
    rho: sp.Expr
    gamma: dict[str, sp.Expr]


@dataclass(frozen=True)
class Barrier(Comparison):
    """``B_k = B_k1 + B_k2`` for the safe set ``h_k ≥ 0``, its ``η_k`` and gains ``χ_kj`` (Def. 6)."""

    name: str
    subsystem: str
    h: sp.Expr
    B1: sp.Expr
    B2: sp.Expr
    eta: sp.Expr
    chi: dict[str, sp.Expr]


@dataclass(frozen=True)
class Sliding:
    """A sliding functional ``U_i = ψ_i(V_i, B)`` (eq. 12) and the barriers it reads."""

    subsystem: str
    U: sp.Expr  # in VSYM and barrier symbols
    barriers: tuple[str, ...]


@dataclass(frozen=True)
class QPConfig:
    """Settings of the QP filter (11): validated by :mod:`certify.model.spec`, used by
    :mod:`certify.control`."""

    solver: str = "auto"
    on_infeasible: str = "least-violation"
    nominal: str = "sontag"


@dataclass(frozen=True)
class SlidingConfig:
    """``K_i`` and ``ϖ_i`` of Theorem 3, per subsystem; ``g_min``: where ‖G_i‖ is too small."""

    K: dict[str, float]
    varpi: dict[str, float]
    g_min: float = 1e-9
    saturation: float | None = None


@dataclass(frozen=True)
class SimulationConfig:
    """The ``[simulation]`` table: horizon, step, controllers to run, sample period."""

    t_final: float = 10.0
    step: float | None = None
    controllers: tuple[str, ...] = ()
    sample_period: float | None = None
