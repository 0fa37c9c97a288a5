"""The symbolic model: network, functionals, gains and claims (paper §II–IV).

Two layers:

* ``*Spec`` dataclasses hold what a user writes (strings, numbers) — the Python API
  for users who prefer code to TOML; :mod:`certify.model.loader` is a thin layer
  that turns a TOML file into a :class:`ModelSpec`.
* :func:`build_model` parses and validates a spec into an immutable :class:`Model`
  whose expressions are sympy over feature symbols (:mod:`certify.model.features`).

Derived quantities (Lie derivatives, D⁺, a_i, b_i, ...) live in
:mod:`certify.model.calculus` and are computed once per model.
"""

from __future__ import annotations

import difflib
import hashlib
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

import sympy as sp

from certify.errors import ModelError
from certify.model.expr import RESERVED, ExprContext, exact_number, parse_constant, parse_expr
from certify.model.features import THETA, FeatureTable, IntegralFeature, real_symbol

if TYPE_CHECKING:
    from certify.model.calculus import Derived

__all__ = [
    "VSYM",
    "Barrier",
    "BarrierSpec",
    "Lyapunov",
    "LyapunovSpec",
    "Model",
    "ModelSpec",
    "QPConfig",
    "S",
    "SimulationConfig",
    "Sliding",
    "SlidingConfig",
    "SlidingSpec",
    "Subsystem",
    "SubsystemSpec",
    "build_model",
]

#: The argument of gain functions ``ρ, γ, η, χ, α``.
S = real_symbol("s")
#: Stands for the subsystem's ``V_i`` inside a sliding functional ``U_i = ψ_i(V_i, B)``.
VSYM = real_symbol("V")

_IDENT = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
CONTROLLERS = ("none", "sontag", "qp", "sliding")
INFEASIBLE_POLICIES = ("hold", "nominal", "least-violation")
QP_SOLVERS = ("auto", "daqp", "clarabel", "scs", "osqp")

Number = int | float
Expr = str | int | float


# --------------------------------------------------------------------------- specs
@dataclass(frozen=True)
class SubsystemSpec:
    """Subsystem ``S_i`` of eq. (1): ``ẋ_i = f_i(x_t) + g_i(x_t) u_i``."""

    name: str
    states: Sequence[str]
    f: Sequence[Expr]
    inputs: Sequence[str] = ()
    g: Sequence[Sequence[Expr]] = ()
    equilibrium: Sequence[Expr] | None = None
    output: Sequence[str] | None = None
    input_bounds: Sequence[Sequence[Expr]] | None = None
    region: Sequence[Sequence[Expr]] | None = None
    initial: Sequence[Expr] | None = None
    parameters: Mapping[str, Number] = field(default_factory=dict)


@dataclass(frozen=True)
class LyapunovSpec:
    """A multiple control Lyapunov functional ``V_i = V_i1 + V_i2`` (Def. 4)."""

    subsystem: str
    V1: Expr
    V2: Expr = "0"
    rho: Expr = "s"
    gamma: Mapping[str, Expr] = field(default_factory=dict)
    alpha1: Expr | None = None
    alpha2: Expr | None = None


@dataclass(frozen=True)
class BarrierSpec:
    """A multiple control barrier functional ``B_k = B_k1 + B_k2`` for safe set ``h_k ≥ 0`` (Def. 6)."""

    name: str
    subsystem: str
    h: Expr
    B1: Expr
    B2: Expr = "0"
    eta: Expr = "s"
    chi: Mapping[str, Expr] = field(default_factory=dict)
    alpha1: Expr | None = None
    alpha2: Expr | None = None


@dataclass(frozen=True)
class SlidingSpec:
    """A sliding functional ``U_i = ψ_i(V_i, B)`` (eq. 12), written in ``V`` and barrier names."""

    subsystem: str
    U: Expr


@dataclass(frozen=True)
class ModelSpec:
    name: str
    delay_bound: Number
    subsystems: Sequence[SubsystemSpec]
    title: str = ""
    parameters: Mapping[str, Number] = field(default_factory=dict)
    lyapunov: Sequence[LyapunovSpec] = ()
    barriers: Sequence[BarrierSpec] = ()
    sliding: Sequence[SlidingSpec] = ()
    controller: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    simulation: Mapping[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- model
@dataclass(frozen=True)
class Subsystem:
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


@dataclass(frozen=True)
class Lyapunov:
    subsystem: str
    V1: sp.Expr
    V2: sp.Expr
    rho: sp.Expr
    gamma: dict[str, sp.Expr]
    alpha1: sp.Expr | None
    alpha2: sp.Expr | None


@dataclass(frozen=True)
class Barrier:
    name: str
    subsystem: str
    h: sp.Expr
    B1: sp.Expr
    B2: sp.Expr
    eta: sp.Expr
    chi: dict[str, sp.Expr]
    alpha1: sp.Expr | None
    alpha2: sp.Expr | None


@dataclass(frozen=True)
class Sliding:
    subsystem: str
    U: sp.Expr  # in VSYM and barrier symbols
    barriers: tuple[str, ...]


@dataclass(frozen=True)
class QPConfig:
    """Settings of the QP filter (11); validated here, used by :mod:`certify.control`."""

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
    t_final: float = 10.0
    step: float | None = None
    controllers: tuple[str, ...] = ()
    sample_period: float | None = None


@dataclass(frozen=True, eq=False)
class Model:
    """A parsed, validated model.  Immutable; derived quantities are cached."""

    name: str
    title: str
    delta: sp.Expr
    parameters: dict[str, sp.Symbol]
    values: dict[sp.Symbol, sp.Expr]
    subsystems: tuple[Subsystem, ...]
    lyapunov: tuple[Lyapunov, ...]
    barriers: tuple[Barrier, ...]
    sliding: tuple[Sliding, ...]
    sontag: bool
    qp: QPConfig | None
    sliding_control: SlidingConfig | None
    simulation: SimulationConfig
    features: FeatureTable = field(repr=False)
    source: str = "<python>"
    text: str | None = field(default=None, repr=False)

    def subsystem(self, name: str) -> Subsystem:
        for sub in self.subsystems:
            if sub.name == name:
                return sub
        raise KeyError(name)

    def lyapunov_of(self, name: str) -> Lyapunov | None:
        return next((ly for ly in self.lyapunov if ly.subsystem == name), None)

    def barrier(self, name: str) -> Barrier:
        return next(b for b in self.barriers if b.name == name)

    @property
    def states(self) -> tuple[str, ...]:
        return tuple(s for sub in self.subsystems for s in sub.states)

    @property
    def state_symbols(self) -> tuple[sp.Symbol, ...]:
        return tuple(sym for sub in self.subsystems for sym in sub.symbols)

    @property
    def owner(self) -> dict[str, str]:
        """state name -> subsystem name."""
        return {s: sub.name for sub in self.subsystems for s in sub.states}

    @cached_property
    def derived(self) -> Derived:
        """Every derived symbolic quantity (computed once; see :mod:`certify.model.calculus`)."""
        from certify.model.calculus import derive

        return derive(self)

    @cached_property
    def digest(self) -> str:
        """sha256 of the model text (or of its printed form for API-built models)."""
        body = self.text if self.text is not None else repr(self)
        return hashlib.sha256(body.encode()).hexdigest()

    def numeric(self, expr: sp.Expr) -> sp.Expr:
        """Substitute parameter values (exact)."""
        return expr.subs(self.values)


# --------------------------------------------------------------------------- builder
class _Builder:
    def __init__(self, spec: ModelSpec, source: str, overrides: Mapping[str, float]):
        self.spec = spec
        self.source = source
        self.overrides = dict(overrides)
        self.features = FeatureTable()
        self.params: dict[str, sp.Symbol] = {}
        self.values: dict[sp.Symbol, sp.Expr] = {}

    def where(self, table: str, index: int | None = None, fld: str | None = None) -> str:
        loc = f"{self.source}: [{table}]" if index is None else f"{self.source}: [[{table}]] #{index + 1}"
        return f"{loc} field {fld}" if fld else loc

    def ident(self, name: object, where: str, taken: dict[str, str]) -> str:
        if not isinstance(name, str) or not _IDENT.match(name) or "__" in name:
            raise ModelError(
                f"{name!r} is not a valid name: use letters, digits and single underscores, "
                "starting with a letter",
                where,
            )
        if name in RESERVED:
            raise ModelError(f"{name!r} is reserved (a function or built-in name); rename it", where)
        if name in taken:
            raise ModelError(f"name {name!r} is already used by {taken[name]}", where)
        return name

    def build(self) -> Model:
        spec = self.spec
        taken: dict[str, str] = {}
        if not isinstance(spec.name, str) or not spec.name.strip():
            raise ModelError("must be a non-empty string", self.where("model", fld="name"))
        delta = exact_number(spec.delay_bound, self.where("model", fld="delay_bound"))
        if delta <= 0:
            raise ModelError(
                f"delay_bound={spec.delay_bound!r} must be positive (Δ > 0)",
                self.where("model", fld="delay_bound"),
            )
        self.delta = delta
        for pname, pval in dict(spec.parameters).items():
            w = self.where("parameters", fld=str(pname))
            self.ident(pname, w, taken)
            taken[pname] = "a parameter"
            sym = real_symbol(pname)
            self.params[pname] = sym
            self.values[sym] = exact_number(pval, w)
        if not spec.subsystems:
            raise ModelError("a model needs at least one [[subsystem]]", f"{self.source}: [[subsystem]]")
        # States first: every expression may refer to any state.
        for i, sub in enumerate(spec.subsystems):
            w = self.where("subsystem", i, "name")
            self.ident(sub.name, w, taken)
            taken[sub.name] = f"subsystem #{i + 1}"
            states = list(sub.states) if isinstance(sub.states, list | tuple) else None
            if not states:
                raise ModelError(
                    "must be a non-empty list of state names", self.where("subsystem", i, "states")
                )
            for s in states:
                self.ident(s, self.where("subsystem", i, "states"), taken)
                taken[s] = f"a state of subsystem {sub.name!r}"
                self.features.add_state(s)
        # Barrier names are symbols inside sliding functionals; reserve them.
        for k, bar in enumerate(spec.barriers):
            self.ident(bar.name, self.where("barrier", k, "name"), taken)
            taken[bar.name] = f"barrier #{k + 1}"
        self.taken = taken
        self._apply_overrides()
        subsystems = tuple(self.subsystem(i, s) for i, s in enumerate(spec.subsystems))
        self.subs_by_name = {s.name: s for s in subsystems}
        lyap = tuple(self.lyapunov(i, ly) for i, ly in enumerate(spec.lyapunov))
        seen: set[str] = set()
        for i, ly in enumerate(lyap):
            if ly.subsystem in seen:
                raise ModelError(
                    f"subsystem {ly.subsystem!r} already has a Lyapunov functional",
                    self.where("lyapunov", i, "subsystem"),
                )
            seen.add(ly.subsystem)
        barriers = tuple(self.barrier(k, b) for k, b in enumerate(spec.barriers))
        sliding = tuple(self.sliding(i, s, lyap, barriers) for i, s in enumerate(spec.sliding))
        sontag, qp, sl_cfg = self.controllers(subsystems, lyap, barriers, sliding)
        sim = self.simulation(sontag, qp, sl_cfg)
        return Model(
            name=spec.name,
            title=spec.title or spec.name,
            delta=delta,
            parameters=dict(self.params),
            values=dict(self.values),
            subsystems=subsystems,
            lyapunov=lyap,
            barriers=barriers,
            sliding=sliding,
            sontag=sontag,
            qp=qp,
            sliding_control=sl_cfg,
            simulation=sim,
            features=self.features,
            source=self.source,
        )

    def _apply_overrides(self) -> None:
        local = {f"{s.name}.{k}" for s in self.spec.subsystems for k in dict(s.parameters)}
        for name, value in self.overrides.items():
            if name in self.params:
                self.values[self.params[name]] = exact_number(value, f"--set {name}")
            elif name not in local:
                options = [*self.params, *local]
                close = difflib.get_close_matches(name, options, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ModelError(
                    f"unknown parameter {name!r}{hint}; known: {', '.join(options) or 'none'}",
                    f"--set {name}",
                )

    # -- helpers ------------------------------------------------------------
    def names(self, local: Mapping[str, sp.Symbol] | None = None, states: bool = True) -> dict:
        out: dict[str, sp.Expr] = dict(self.params)
        if local:
            out.update(local)
        if states:
            out.update(self.features.states)
        return out

    def expr(self, text: object, where: str, *, local=None, history=True, states=True, extra=None,
             hint: str = "") -> sp.Expr:
        names = self.names(local, states)
        if extra:
            names.update(extra)
        ctx = ExprContext(
            where=where, names=names, features=self.features, history=history,
            delta=self.delta, constants=self.values, hint=hint,
        )
        return parse_expr(text, ctx)

    def const(self, text: object, where: str, local=None) -> sp.Expr:
        return parse_constant(text, where, self.names(local, states=False), self.values)

    def gain(self, text: object, where: str, local=None) -> sp.Expr:
        expr = self.expr(text, where, local=local, history=False, states=False, extra={"s": S},
                         hint=" (a gain is an expression in s and parameters)")
        return expr

    def local_params(self, i: int, sub: SubsystemSpec) -> dict[str, sp.Symbol]:
        out = {}
        for k, v in dict(sub.parameters).items():
            w = self.where("subsystem", i, f"parameters.{k}")
            if not isinstance(k, str) or not _IDENT.match(k) or "__" in k or k in RESERVED:
                raise ModelError(f"{k!r} is not a valid parameter name", w)
            if k in self.taken and not k in self.params:  # noqa: E713
                raise ModelError(f"name {k!r} is already used by {self.taken[k]}", w)
            sym = real_symbol(f"{sub.name}.{k}")
            out[k] = sym
            key = f"{sub.name}.{k}"
            val = self.overrides.get(key, v)
            self.values[sym] = exact_number(val, w)
        return out

    def _list(self, value: object, n: int, where: str, what: str) -> list:
        if not isinstance(value, list | tuple):
            raise ModelError(f"must be a list of {n} {what}, got {value!r}", where)
        if len(value) != n:
            raise ModelError(f"has {len(value)} entries; expected {n} ({what})", where)
        return list(value)

    def _box(self, value, n, where, names, local, allow_inf=False):
        rows = self._list(value, n, where, "[lo, hi] pairs")
        out = []
        for j, row in enumerate(rows):
            w = f"{where}[{j}]"
            if not isinstance(row, list | tuple) or len(row) != 2:
                raise ModelError(f"entry for {names[j]!r} must be a pair [lo, hi], got {row!r}", w)
            lo, hi = (self.const(x, w, local) for x in row)
            if not lo < hi:
                raise ModelError(f"needs lo < hi for {names[j]!r}, got [{lo}, {hi}]", w)
            out.append((lo, hi))
        return tuple(out)

    # -- tables -------------------------------------------------------------
    def subsystem(self, i: int, sub: SubsystemSpec) -> Subsystem:
        local = self.local_params(i, sub)
        states = tuple(sub.states)
        n = len(states)
        syms = tuple(self.features.states[s] for s in states)
        inputs = tuple(sub.inputs) if isinstance(sub.inputs, list | tuple) else None
        if inputs is None:
            raise ModelError("must be a list of input names", self.where("subsystem", i, "inputs"))
        for u in inputs:
            self.ident(u, self.where("subsystem", i, "inputs"), {})
        if len(set(inputs)) != len(inputs):
            raise ModelError("input names must be unique", self.where("subsystem", i, "inputs"))
        m = len(inputs)
        fw = self.where("subsystem", i, "f")
        f = tuple(
            self.expr(e, f"{fw}[{j}] ({states[j]})", local=local)
            for j, e in enumerate(self._list(sub.f, n, fw, "expressions, one per state"))
        )
        gw = self.where("subsystem", i, "g")
        if m == 0:
            if sub.g and any(len(r) for r in sub.g):
                raise ModelError("the subsystem has no inputs, so g must be empty", gw)
            g = sp.ImmutableMatrix.zeros(n, 0)
        else:
            rows = self._list(sub.g, n, gw, f"rows (states × inputs = {n} × {m})")
            grid = []
            for j, row in enumerate(rows):
                row = self._list(row, m, f"{gw}[{j}]", f"expressions, one per input ({m})")
                grid.append([self.expr(e, f"{gw}[{j}][{k}]", local=local) for k, e in enumerate(row)])
            g = sp.ImmutableMatrix(grid)
        if sub.equilibrium is None:
            eq = tuple(sp.Integer(0) for _ in states)
        else:
            ew = self.where("subsystem", i, "equilibrium")
            eq = tuple(self.const(e, ew, local) for e in self._list(sub.equilibrium, n, ew, "numbers"))
        if sub.output is None:
            output = states
        else:
            ow = self.where("subsystem", i, "output")
            output = tuple(sub.output) if isinstance(sub.output, list | tuple) else ()
            if not output:
                raise ModelError("must be a non-empty list of this subsystem's states", ow)
            for o in output:
                if o not in states:
                    close = difflib.get_close_matches(str(o), states, n=1)
                    hint = f" (did you mean {close[0]!r}?)" if close else ""
                    raise ModelError(f"{o!r} is not a state of subsystem {sub.name!r}{hint}", ow)
        bounds = None
        if sub.input_bounds is not None:
            bounds = self._box(sub.input_bounds, m, self.where("subsystem", i, "input_bounds"),
                               inputs, local)
        if sub.region is not None:
            region = self._box(sub.region, n, self.where("subsystem", i, "region"), states, local)
            for (lo, hi), e, s in zip(region, eq, states):
                if not lo <= e <= hi:
                    raise ModelError(
                        f"region for {s!r} [{lo}, {hi}] does not contain the equilibrium {e}",
                        self.where("subsystem", i, "region"),
                    )
        else:
            region = tuple((e - 1, e + 1) for e in eq)
        if sub.initial is None:
            initial = eq
        else:
            iw = self.where("subsystem", i, "initial")
            names = {**self.params, **local}
            initial = tuple(
                parse_expr(e, ExprContext(where=f"{iw}[{j}]", names=names, in_integrand=True,
                                          hint=" (an initial history is an expression in theta)"))
                .subs(self.values)
                for j, e in enumerate(self._list(sub.initial, n, iw, "expressions in theta"))
            )
        return Subsystem(
            name=sub.name, states=states, inputs=inputs, symbols=syms, f=f, g=g, equilibrium=eq,
            output=output, input_bounds=bounds, region=region, region_given=sub.region is not None,
            initial=initial, parameters=local,
        )

    def _sub(self, name: object, where: str) -> Subsystem:
        # Not a string (a TOML list or table): `in` would raise TypeError (unhashable).
        if not isinstance(name, str) or name not in self.subs_by_name:
            close = difflib.get_close_matches(str(name), list(self.subs_by_name), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ModelError(
                f"unknown subsystem {name!r}{hint}; known: {', '.join(self.subs_by_name)}", where
            )
        return self.subs_by_name[name]  # type: ignore[index]

    def _only(self, expr: sp.Expr, allowed: set, where: str, why: str) -> None:
        for sym in self.features.of(expr):
            if sym not in allowed:
                raise ModelError(f"uses {sym}; {why}", where)

    def lyapunov(self, i: int, ly: LyapunovSpec) -> Lyapunov:
        sub = self._sub(ly.subsystem, self.where("lyapunov", i, "subsystem"))
        local = sub.parameters
        own = set(sub.symbols)
        w = self.where("lyapunov", i, "V1")
        V1 = self.expr(ly.V1, w, local=local, history=True)
        self._only(V1, own, w,
                   f"V1 may depend on the current state of subsystem {sub.name!r} only (Def. 2)")
        w2 = self.where("lyapunov", i, "V2")
        V2 = self.expr(ly.V2, w2, local=local, history=True)
        self._check_history_only(V2, w2, own, "V2", f"subsystem {sub.name!r}")
        rho = self.gain(ly.rho, self.where("lyapunov", i, "rho"), local)
        gw = self.where("lyapunov", i, "gamma")
        if not isinstance(ly.gamma, Mapping):
            raise ModelError("must be a table keyed by subsystem name", gw)
        gamma = {}
        for key, val in ly.gamma.items():
            self._sub(key, f"{gw}.{key}")
            gamma[key] = self.gain(val, f"{gw}.{key}", local)
        a1 = None if ly.alpha1 is None else self.gain(ly.alpha1, self.where("lyapunov", i, "alpha1"), local)
        a2 = None if ly.alpha2 is None else self.gain(ly.alpha2, self.where("lyapunov", i, "alpha2"), local)
        return Lyapunov(sub.name, V1, V2, rho, gamma, a1, a2)

    def _check_history_only(self, expr, where, own_states, what, whose) -> None:
        """V2/B2 may use integral terms only (their D⁺ comes from the Leibniz rule)."""
        for sym in self.features.of(expr):
            feat = self.features.feature(sym)
            if not isinstance(feat, IntegralFeature) and type(feat).__name__ != "DoubleIntegralFeature":
                raise ModelError(
                    f"uses {sym}; {what} may depend on integral terms of the history only "
                    f"(point values have no invariant derivative; put current-state terms in "
                    f"{what[0]}1)",
                    where,
                )
            bad = [s for s in feat.integrand.free_symbols if s not in own_states and s != THETA
                   and self.features.is_feature(s)]
            if bad:
                raise ModelError(f"integrand uses {bad[0]}, which is not a state of {whose}", where)

    def barrier(self, k: int, bar: BarrierSpec) -> Barrier:
        sub = self._sub(bar.subsystem, self.where("barrier", k, "subsystem"))
        local = sub.parameters
        all_states = set(self.features.states.values())
        h = self.expr(bar.h, self.where("barrier", k, "h"), local=local)
        w1 = self.where("barrier", k, "B1")
        B1 = self.expr(bar.B1, w1, local=local)
        self._only(B1, all_states, w1, "B1 may depend on current states only (Def. 6)")
        w2 = self.where("barrier", k, "B2")
        B2 = self.expr(bar.B2, w2, local=local)
        self._check_history_only(B2, w2, all_states, "B2", "the model")
        eta = self.gain(bar.eta, self.where("barrier", k, "eta"), local)
        cw = self.where("barrier", k, "chi")
        if not isinstance(bar.chi, Mapping):
            raise ModelError("must be a table keyed by barrier name", cw)
        names = [b.name for b in self.spec.barriers]
        chi = {}
        for key, val in bar.chi.items():
            if key not in names:
                close = difflib.get_close_matches(str(key), names, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ModelError(f"unknown barrier {key!r}{hint}", f"{cw}.{key}")
            chi[key] = self.gain(val, f"{cw}.{key}", local)
        a1 = None if bar.alpha1 is None else self.gain(bar.alpha1, self.where("barrier", k, "alpha1"), local)
        a2 = None if bar.alpha2 is None else self.gain(bar.alpha2, self.where("barrier", k, "alpha2"), local)
        return Barrier(bar.name, sub.name, h, B1, B2, eta, chi, a1, a2)

    def sliding(self, i, sl: SlidingSpec, lyap, barriers) -> Sliding:
        sub = self._sub(sl.subsystem, self.where("sliding", i, "subsystem"))
        w = self.where("sliding", i, "U")
        if not any(ly.subsystem == sub.name for ly in lyap):
            raise ModelError(
                f"subsystem {sub.name!r} has no [[lyapunov]] table, so V is undefined", w
            )
        bsyms = {b.name: real_symbol(b.name) for b in barriers}
        U = self.expr(sl.U, w, local=sub.parameters, history=False, states=False,
                      extra={"V": VSYM, **bsyms},
                      hint=" (U is an expression in V, barrier names and parameters)")
        used = tuple(b for b in bsyms if bsyms[b] in U.free_symbols)
        return Sliding(sub.name, U, used)

    def controllers(self, subsystems, lyap, barriers, sliding):
        spec = self.spec.controller
        if not isinstance(spec, Mapping):
            raise ModelError("must be a table", f"{self.source}: [controller]")
        known = ("sontag", "qp", "sliding")
        for key in spec:
            if key not in known:
                close = difflib.get_close_matches(str(key), known, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ModelError(f"unknown controller {key!r}{hint}; known: {', '.join(known)}",
                                 f"{self.source}: [controller.{key}]")
        sontag = "sontag" in spec
        if sontag:
            _no_keys(spec["sontag"], (), f"{self.source}: [controller.sontag]")
        qp = None
        if "qp" in spec:
            w = f"{self.source}: [controller.qp]"
            tab = spec["qp"]
            _no_keys(tab, ("solver", "on_infeasible", "nominal"), w)
            qp = QPConfig(
                solver=_choice(tab.get("solver", "auto"), QP_SOLVERS, f"{w} field solver"),
                on_infeasible=_choice(tab.get("on_infeasible", "least-violation"),
                                      INFEASIBLE_POLICIES, f"{w} field on_infeasible"),
                nominal=_choice(tab.get("nominal", "sontag"), ("sontag", "none"),
                                f"{w} field nominal"),
            )
            if not barriers:
                raise ModelError("the QP filter (11) needs at least one [[barrier]]", w)
        sl_cfg = None
        if "sliding" in spec:
            w = f"{self.source}: [controller.sliding]"
            tab = spec["sliding"]
            _no_keys(tab, ("K", "varpi", "g_min", "saturation"), w)
            with_u = [s.subsystem for s in sliding]
            if not with_u:
                raise ModelError("the sliding-mode law (15) needs [[sliding]] tables", w)
            K = self._per_sub(tab.get("K", 1.0), with_u, f"{w} field K")
            varpi = self._per_sub(tab.get("varpi", 0.01), with_u, f"{w} field varpi")
            g_min = _positive(tab.get("g_min", 1e-9), f"{w} field g_min")
            sat = tab.get("saturation")
            sl_cfg = SlidingConfig(K, varpi, g_min,
                                   None if sat is None else _positive(sat, f"{w} field saturation"))
        return sontag, qp, sl_cfg

    def _per_sub(self, value, subs, where) -> dict[str, float]:
        if isinstance(value, Mapping):
            out = {}
            for s in subs:
                if s not in value:
                    raise ModelError(f"missing a value for subsystem {s!r}", where)
                out[s] = _positive(value[s], f"{where}.{s}")
            extra = set(value) - set(subs)
            if extra:
                raise ModelError(f"unknown subsystem(s) {sorted(extra)}", where)
            return out
        v = _positive(value, where)
        return dict.fromkeys(subs, v)

    def simulation(self, sontag, qp, sl_cfg) -> SimulationConfig:
        tab = self.spec.simulation
        w = f"{self.source}: [simulation]"
        if not isinstance(tab, Mapping):
            raise ModelError("must be a table", w)
        _no_keys(tab, ("t_final", "step", "controllers", "sample_period"), w)
        t_final = _positive(tab.get("t_final", 10.0), f"{w} field t_final")
        step = tab.get("step")
        step = None if step is None else _positive(step, f"{w} field step")
        sp_ = tab.get("sample_period")
        sp_ = None if sp_ is None else _positive(sp_, f"{w} field sample_period")
        ctrls = tab.get("controllers", [])
        if not isinstance(ctrls, list | tuple):
            raise ModelError(f"must be a list of controller names ({', '.join(CONTROLLERS)})",
                             f"{w} field controllers")
        have = {"none": True, "sontag": sontag or qp is not None, "qp": qp is not None,
                "sliding": sl_cfg is not None}
        for c in ctrls:
            _choice(c, CONTROLLERS, f"{w} field controllers")
            if not have[c]:
                raise ModelError(f"controller {c!r} is listed but [controller.{c}] is not given",
                                 f"{w} field controllers")
        return SimulationConfig(t_final, step, tuple(ctrls), sp_)


def _no_keys(tab: object, allowed: Sequence[str], where: str) -> None:
    if not isinstance(tab, Mapping):
        raise ModelError(f"must be a table, got {tab!r}", where)
    for key in tab:
        if key not in allowed:
            close = difflib.get_close_matches(str(key), list(allowed), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ModelError(
                f"unknown key {key!r}{hint}; allowed: {', '.join(allowed) or 'none'}", where
            )


def _choice(value: object, options: Sequence[str], where: str) -> str:
    if value not in options:
        close = difflib.get_close_matches(str(value), list(options), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ModelError(f"{value!r} is not one of {', '.join(options)}{hint}", where)
    return str(value)


def _positive(value: object, where: str) -> float:
    v = float(exact_number(value, where))
    if not v > 0:
        raise ModelError(f"{value!r} must be positive", where)
    return v


def build_model(
    spec: ModelSpec,
    *,
    source: str = "<python>",
    overrides: Mapping[str, float] | None = None,
    text: str | None = None,
) -> Model:
    """Parse and validate a :class:`ModelSpec` (the Python API; the TOML loader calls this).

    ``overrides`` replaces parameter values (``--set NAME=VALUE``); local parameters
    of a subsystem are addressed as ``SUBSYSTEM.NAME``.
    """
    model = _Builder(spec, source, overrides or {}).build()
    if text is not None:
        object.__setattr__(model, "text", text)
    return model
