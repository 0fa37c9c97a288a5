"""The problem a delay integration solves: eq. (1) in feature form, and how to integrate it.

:class:`DDEProblem` states the right-hand side, the initial histories, the delays and
the integral features the right-hand side sees (DESIGN §1); :class:`SolverSettings`
the method and its options.  Both validate what they are given, so that a malformed
problem is a :class:`~certify.errors.UsageError` before anything runs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from certify.errors import UsageError

__all__ = ["DEFAULT_STEP", "DDEProblem", "IntegralGroup", "IntegralSpec", "SolverSettings"]

FloatArray = NDArray[np.float64]

#: Largest default fixed step; the actual default is ``τ_min / ceil(τ_min / DEFAULT_STEP)``
#: so that it divides the smallest delay.
DEFAULT_STEP = 0.05

RhsFn = Callable[[float, FloatArray, FloatArray, FloatArray, FloatArray], FloatArray]
HistoryFn = Callable[[FloatArray], FloatArray]
QFn = Callable[[FloatArray, FloatArray], FloatArray]
ControlFn = Callable[[float, FloatArray, FloatArray, FloatArray], tuple[FloatArray, Any]]
MonitorFn = Callable[
    [float, FloatArray, FloatArray, FloatArray, FloatArray], Mapping[str, ArrayLike]
]
StopFn = Callable[[float, FloatArray, FloatArray, FloatArray, FloatArray], ArrayLike]


def positive_finite(name: str, value: float) -> float:
    """``value`` as a float, or a :class:`~certify.errors.UsageError` naming ``name``."""
    v = float(value)
    if not math.isfinite(v) or v <= 0:
        raise UsageError(f"{name}={value!r} must be a positive finite number")
    return v


@dataclass(frozen=True)
class IntegralSpec:
    """One distributed-delay feature ``I(t) = ∫_a^b q(x(t+θ), θ) dθ``, ``-Δ ≤ a < b ≤ 0``.

    ``q(xs, theta)`` takes ``xs`` of shape ``(B, n, K)`` and ``theta`` of shape ``(K,)``
    and returns ``(B, K)``.  Set ``theta_free=True`` when ``q`` does not depend on θ:
    only then can the value be carried as an augmented state whose derivative is the
    Leibniz rule ``q(x(t+b)) − q(x(t+a))`` (DESIGN §1).
    """

    q: QFn
    a: float
    b: float
    name: str = ""
    theta_free: bool = False
    #: optional ``node_q(x, θ) → float``: ``q`` at one node from its ``n`` state values as
    #: Python floats, *bit for bit* what ``q`` gives there on arrays (it may raise where
    #: ``q`` would give inf or NaN); one history's integrals then skip numpy per stage
    node_q: Callable[[list, float], float] | None = None

    def __post_init__(self) -> None:
        if not callable(self.q):
            raise UsageError(f"IntegralSpec.q={self.q!r} must be callable q(xs, theta)")
        if self.node_q is not None and not callable(self.node_q):
            raise UsageError(f"IntegralSpec.node_q={self.node_q!r} must be callable or None")
        a, b = float(self.a), float(self.b)
        if not (math.isfinite(a) and math.isfinite(b) and a < b <= 0.0):
            raise UsageError(
                f"IntegralSpec limits a={self.a!r}, b={self.b!r} must satisfy a < b <= 0 "
                "(θ runs over the past window [-Δ, 0])"
            )
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)


@dataclass(frozen=True)
class IntegralGroup:
    """Several integral features over one window, evaluated in one vectorised pass.

    ``index`` lists positions in :attr:`DDEProblem.integrals` (all with limits ``a``,
    ``b``); ``q(xs, theta)`` takes ``xs`` ``(B, n, K)`` and ``theta`` ``(K,)`` and returns
    ``(B, len(index), K)``: member ``r``'s integrand values, which must be what
    ``integrals[index[r]].q`` returns (the specs stay the reference; a group only saves
    the per-integral Python work — a network of 10⁴ ``V_i2`` terms is one call, not 10⁴).
    """

    q: Callable[[FloatArray, FloatArray], FloatArray]
    a: float
    b: float
    index: tuple[int, ...]
    #: optional ``q_rows(xs, theta, sl) → (B, len(sl), K)``: ``q``'s members ``sl`` (a
    #: slice) alone, so that a large group is evaluated in cache-sized chunks (the
    #: temporaries of 10⁴ members × 150 nodes cost more than the arithmetic)
    q_rows: Callable[[FloatArray, FloatArray, slice], FloatArray] | None = None
    #: optional ``node_q(x, θ) → list``: the members' integrands at one node, as
    #: :attr:`IntegralSpec.node_q` (bit for bit what ``q`` gives there on arrays)
    node_q: Callable[[list, float], list] | None = None

    def __post_init__(self) -> None:
        if not callable(self.q):
            raise UsageError(f"IntegralGroup.q={self.q!r} must be callable q(xs, theta)")
        for name in ("q_rows", "node_q"):
            v = getattr(self, name)
            if v is not None and not callable(v):
                raise UsageError(f"IntegralGroup.{name}={v!r} must be callable or None")
        object.__setattr__(self, "a", float(self.a))
        object.__setattr__(self, "b", float(self.b))
        object.__setattr__(self, "index", tuple(int(i) for i in self.index))


@dataclass(frozen=True)
class DDEProblem:
    """A batch of initial-value problems for eq. (1) in feature form.

    * ``rhs(t, x, xd, aux, u) -> ẋ``: ``x`` ``(B, n)``, ``xd`` ``(len(delays), B, n)``
      with ``xd[i] = x(t − delays[i])``, ``aux`` ``(B, len(integrals))``, ``u`` ``(B, m)``.
    * ``history(theta) -> (B, n, K)`` for ``theta`` ``(K,)`` in ``[-Δ, 0]``: the exact
      initial histories ξ (the batch size ``B`` is read from it).  ``x(0) = history(0)``.
    * ``history_jumps``: the θ ≤ 0 where ξ is discontinuous; include ``0.0`` when
      ``ξ(0⁻) ≠ ξ(0)``.  A jump of ξ that is not declared costs the method its order
      but is not otherwise detected.
    * ``control(t, x, xd, aux) -> (u (B, m), status (B,) int)``; status 0 means fine,
      anything else (e.g. "QP infeasible") is recorded per node.
    * ``monitor(t, x, xd, aux, u) -> {name: (B,)}``: recorded at every node (``V_i``,
      ``B_k``, ``h_k``); a non-finite value ends that member.  A key may also be a tuple
      of ``k`` names with a ``(B, k)`` value: ``k`` monitors recorded as one block (a
      network's ``V_i``, without a Python step per name and node).
    * ``integral_groups``: :class:`IntegralGroup` s evaluating some of ``integrals`` in
      one pass each (disjoint; the rest are evaluated one by one).
    * ``integral_batches``: further :class:`IntegralGroup` s over integrals that are not in
      ``integral_groups``, used only to *evaluate* their integrands together where one
      history is integrated (:meth:`Quadrature.lean_integrals`); each integral keeps its
      own row sum, so a batch of any size changes no number.
    * ``stop(t, x, xd, aux, u) -> (B,) bool``: "safety violated" (e.g. ``min h < 0``);
      ends that member with status ``unsafe at t=…``.
    * ``integrals_in_rhs`` / ``integrals_in_control``: set ``False`` when ``rhs`` /
      ``control`` never reads ``aux`` (e.g. only the monitors read the ``V_i2``
      integrals of a certificate): the quadrature is then skipped at Runge–Kutta
      stages where nobody reads it, and ``aux`` is NaN there.  Nodes always have them.
    * ``integrals_in_stop``: set ``False`` when ``stop`` never reads ``aux``.
    * ``deferred_monitor``: call ``monitor`` after a fixed-step RK4 run instead of at every
      node — once per node, in order, with the arguments it would have had.  When neither
      ``rhs``, ``control`` nor ``stop`` reads the integral features, they are computed after
      the run too (``certify.numeric.dde._deferred``: the same numbers).  A monitor must then
      not be needed by ``stop``.  A deferred value that is not finite where its member was
      running means the run would have stopped that member there: the run is repeated
      with the monitor at every node, so the result is always that of the undeferred run.
    """

    n: int
    rhs: RhsFn
    history: HistoryFn
    delays: tuple[float, ...] = ()
    history_jumps: tuple[float, ...] = ()
    integrals: tuple[IntegralSpec, ...] = ()
    integral_groups: tuple[IntegralGroup, ...] = ()
    integral_batches: tuple[IntegralGroup, ...] = ()
    m: int = 0
    control: ControlFn | None = None
    monitor: MonitorFn | None = None
    stop: StopFn | None = None
    integrals_in_rhs: bool = True
    integrals_in_control: bool = True
    integrals_in_stop: bool = True
    deferred_monitor: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.n, (int, np.integer)) or self.n < 1:
            raise UsageError(f"n={self.n!r} must be a positive integer (number of states)")
        if not isinstance(self.m, (int, np.integer)) or self.m < 0:
            raise UsageError(f"m={self.m!r} must be a non-negative integer (number of inputs)")
        for name in ("rhs", "history"):
            if not callable(getattr(self, name)):
                raise UsageError(f"{name}={getattr(self, name)!r} must be callable")
        for name in ("control", "monitor", "stop"):
            v = getattr(self, name)
            if v is not None and not callable(v):
                raise UsageError(f"{name}={v!r} must be callable or None")
        if self.m > 0 and self.control is None:
            raise UsageError(f"m={self.m} inputs but control=None: pass a controller or set m=0")
        for name in ("integrals_in_rhs", "integrals_in_control", "integrals_in_stop",
                     "deferred_monitor"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise UsageError(f"{name}={getattr(self, name)!r} must be True or False")
        delays = tuple(positive_finite("delay", d) for d in self.delays)
        object.__setattr__(self, "delays", delays)
        integrals = tuple(self.integrals)
        for s in integrals:
            if not isinstance(s, IntegralSpec):
                raise UsageError(f"integrals must be IntegralSpec instances, got {s!r}")
        object.__setattr__(self, "integrals", integrals)
        groups = tuple(self.integral_groups)
        seen: set[int] = set()
        for g in groups:
            if not isinstance(g, IntegralGroup):
                raise UsageError(f"integral_groups must be IntegralGroup instances, got {g!r}")
            for i in g.index:
                if not 0 <= i < len(integrals) or i in seen:
                    raise UsageError(f"IntegralGroup index {i} is out of range or in two groups")
                if (integrals[i].a, integrals[i].b) != (g.a, g.b):
                    raise UsageError(f"IntegralGroup over [{g.a}, {g.b}] holds integral {i} over "
                                     f"[{integrals[i].a}, {integrals[i].b}]")
                seen.add(i)
        object.__setattr__(self, "integral_groups", groups)
        batches = tuple(self.integral_batches)
        for g in batches:
            if not isinstance(g, IntegralGroup):
                raise UsageError(f"integral_batches must be IntegralGroup instances, got {g!r}")
            for i in g.index:
                if not 0 <= i < len(integrals) or i in seen:
                    raise UsageError(f"integral_batches index {i} is out of range, in a group or "
                                     "in two batches")
                if (integrals[i].a, integrals[i].b) != (g.a, g.b):
                    raise UsageError(f"IntegralGroup over [{g.a}, {g.b}] holds integral {i} over "
                                     f"[{integrals[i].a}, {integrals[i].b}]")
                seen.add(i)
        object.__setattr__(self, "integral_batches", batches)
        jumps = tuple(sorted({float(j) for j in self.history_jumps}))
        lo = -self.max_delay
        for j in jumps:
            if not math.isfinite(j) or j > 0 or j < lo - 1e-12:
                raise UsageError(
                    f"history_jumps entry {j!r} must lie in [-Δ, 0] = [{lo}, 0]"
                )
        object.__setattr__(self, "history_jumps", jumps)

    @property
    def max_delay(self) -> float:
        """Δ: the length of the history window the problem looks at."""
        lags = [*self.delays, *(-s.a for s in self.integrals)]
        return max(lags, default=0.0)


@dataclass(frozen=True)
class SolverSettings:
    """How to integrate.

    * ``method``: ``"rk4"`` (fixed step, default) or ``"adaptive"`` (Dormand–Prince
      5(4) with error control on ``rtol``/``atol``; the step is shared by the batch,
      chosen by its worst member).
    * ``h``: fixed step (rk4) or largest step (adaptive).  Default:
      ``τ_min / ceil(τ_min / DEFAULT_STEP)``, which divides the smallest delay.
      Must not exceed the smallest delay.
    * ``sample_period``: zero-order-hold control at this period; ``None`` evaluates
      the controller at every stage (continuous feedback).
    * ``max_norm``: a member whose ``‖x‖∞`` exceeds it is stopped as "blow-up".
    * ``discontinuity_order``: how many lags deep propagated discontinuities are made
      nodes.
    * ``quad_nodes``: Gauss–Legendre nodes per stored interval for integral terms.
    * ``integral_method``: ``"quadrature"`` or ``"augmented"`` (θ-free integrands only).
    * ``stop_on_unsafe``: end a member when ``stop`` says so (otherwise only record).
    * ``substeps`` (rk4): every step of the grid of ``h`` cut into this many equal steps, so the
      run's nodes contain every node of the run with ``substeps=1`` (the step-halving check).
    """

    method: Literal["rk4", "adaptive"] = "rk4"
    h: float | None = None
    rtol: float = 1e-8
    atol: float = 1e-10
    sample_period: float | None = None
    max_norm: float = 1e8
    discontinuity_order: int = 5
    quad_nodes: int = 3
    integral_method: Literal["quadrature", "augmented"] = "quadrature"
    stop_on_unsafe: bool = True
    max_steps: int = 5_000_000
    substeps: int = 1

    def __post_init__(self) -> None:
        if self.method not in ("rk4", "adaptive"):
            raise UsageError(f"method={self.method!r} must be 'rk4' or 'adaptive'")
        if self.integral_method not in ("quadrature", "augmented"):
            raise UsageError(
                f"integral_method={self.integral_method!r} must be 'quadrature' or 'augmented'"
            )
        if self.h is not None:
            positive_finite("h", self.h)
        if self.sample_period is not None:
            positive_finite("sample_period", self.sample_period)
        positive_finite("rtol", self.rtol)
        positive_finite("atol", self.atol)
        positive_finite("max_norm", self.max_norm)
        for name in ("discontinuity_order", "quad_nodes", "max_steps", "substeps"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise UsageError(f"{name}={v!r} must be a positive integer")
        if self.substeps != 1 and self.method != "rk4":
            raise UsageError(f"substeps={self.substeps!r} cuts the fixed steps of method='rk4'; "
                             "the adaptive method chooses its own")
