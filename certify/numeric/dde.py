"""Reference integrator for interconnected time-delay systems, paper eq. (1).

Solves ``ẋ = f(x_t) + g(x_t) u`` (eq. (1), stacked over the subsystems) from an
initial history ``ξ ∈ PC([-Δ, 0], Rⁿ)``, for a batch of histories at once.  The
engine is generic: the right-hand side sees the *features* of the history
(DESIGN §1) — the current state ``x(t)``, point delays ``x(t − τ)`` and integral
terms ``∫_a^b q(x(t+θ), θ) dθ`` — so a compiled certify model plugs in directly.

How it keeps its order (why each piece is there):

* Delayed values come from a cubic Hermite interpolant of the stored nodes and
  their *exact* derivatives (``ẋ`` evaluated at every node), O(h⁴) like RK4
  itself; linear interpolation would make the method second-order.  For
  ``t − τ ≤ 0`` the exact history is called.
* A history that is not itself a solution makes the solution's derivatives jump
  at ``θ_j + τ, θ_j + 2τ, …`` (method of steps).  Those instants, to
  ``discontinuity_order`` lags deep, are nodes of the step sequence; at nodes where
  a delayed *value* jumps (``t − τ`` hits a jump of ξ) both one-sided derivatives
  are stored and each Hermite piece uses the one from its own side.
* The step never exceeds the smallest delay, so every delayed value a stage needs
  is already stored: the scheme is explicit, no iteration.  Fixed-step RK4 knows
  every instant ``t − τ`` it will read from its grid, so it classifies them up front
  and interpolates them in blocks of about ``τ/h`` steps (``_LookupPlan``; the same
  values, bit for bit, as interpolating one instant at a time).
* Distributed delays: either Gauss–Legendre quadrature of the dense history on each
  stored interval (split at the jumps of ξ), or augmented states ``y = ∫_a^b q``
  integrated with their exact Leibniz derivative ``q(x(t+b)) − q(x(t+a))`` (DESIGN
  §1 table; only for θ-independent ``q``).
* Sampled-data control holds ``u`` (zero-order hold) between sample instants, which
  are nodes; continuous control is re-evaluated at every stage on the live buffer.

Nothing that fails is reported as success: a non-finite or too large state, a
non-finite input or monitored value ends that batch member with a status that
says what happened and when; its later samples are NaN.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from certify.errors import UsageError
from certify.numeric._dde_grid import propagated_breakpoints, segment_grid

__all__ = [
    "DEFAULT_STEP",
    "DDEProblem",
    "IntegralGroup",
    "IntegralSpec",
    "SolverSettings",
    "Trajectory",
    "integrate",
]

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


def _positive_finite(name: str, value: float) -> float:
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

    def __post_init__(self) -> None:
        if not callable(self.q):
            raise UsageError(f"IntegralSpec.q={self.q!r} must be callable q(xs, theta)")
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

    def __post_init__(self) -> None:
        if not callable(self.q):
            raise UsageError(f"IntegralGroup.q={self.q!r} must be callable q(xs, theta)")
        if self.q_rows is not None and not callable(self.q_rows):
            raise UsageError(f"IntegralGroup.q_rows={self.q_rows!r} must be callable or None")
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
    * ``stop(t, x, xd, aux, u) -> (B,) bool``: "safety violated" (e.g. ``min h < 0``);
      ends that member with status ``unsafe at t=…``.
    * ``integrals_in_rhs`` / ``integrals_in_control``: set ``False`` when ``rhs`` /
      ``control`` never reads ``aux`` (e.g. only the monitors read the ``V_i2``
      integrals of a certificate): the quadrature is then skipped at Runge–Kutta
      stages where nobody reads it, and ``aux`` is NaN there.  Nodes always have them.
    """

    n: int
    rhs: RhsFn
    history: HistoryFn
    delays: tuple[float, ...] = ()
    history_jumps: tuple[float, ...] = ()
    integrals: tuple[IntegralSpec, ...] = ()
    integral_groups: tuple[IntegralGroup, ...] = ()
    m: int = 0
    control: ControlFn | None = None
    monitor: MonitorFn | None = None
    stop: StopFn | None = None
    integrals_in_rhs: bool = True
    integrals_in_control: bool = True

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
        for name in ("integrals_in_rhs", "integrals_in_control"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise UsageError(f"{name}={getattr(self, name)!r} must be True or False")
        delays = tuple(_positive_finite("delay", d) for d in self.delays)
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

    def __post_init__(self) -> None:
        if self.method not in ("rk4", "adaptive"):
            raise UsageError(f"method={self.method!r} must be 'rk4' or 'adaptive'")
        if self.integral_method not in ("quadrature", "augmented"):
            raise UsageError(
                f"integral_method={self.integral_method!r} must be 'quadrature' or 'augmented'"
            )
        if self.h is not None:
            _positive_finite("h", self.h)
        if self.sample_period is not None:
            _positive_finite("sample_period", self.sample_period)
        _positive_finite("rtol", self.rtol)
        _positive_finite("atol", self.atol)
        _positive_finite("max_norm", self.max_norm)
        for name in ("discontinuity_order", "quad_nodes", "max_steps"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise UsageError(f"{name}={v!r} must be a positive integer")


@dataclass(frozen=True)
class Trajectory:
    """The result of :func:`integrate`, for a batch of ``B`` histories on ``N`` nodes.

    ``x``/``dxdt`` ``(B, N, n)`` (``dxdt`` is the right derivative at each node),
    ``u`` ``(B, N, m)`` (the input applied from that node on), ``control_status``
    ``(B, N)``, ``aux`` ``(B, N, k)`` the integral features, ``monitors`` name →
    ``(B, N)``.  Samples after a member stopped are NaN (status −1).  ``status[b]`` is
    ``"ok"`` or says what stopped member ``b`` and when; ``stop_time[b]`` is that time
    (NaN if ok).  Call :meth:`at` for the dense (Hermite) solution.
    """

    t: FloatArray
    x: FloatArray
    dxdt: FloatArray
    u: FloatArray
    control_status: NDArray[np.int64]
    aux: FloatArray
    monitors: Mapping[str, FloatArray]
    status: tuple[str, ...]
    stop_time: FloatArray
    n_steps: int
    n_rejected: int
    n_rhs_evals: int
    wall_time: float
    # time-major (N, B, n) storage behind the (B, N, n) views above, used by `at`
    _x_tm: FloatArray = field(repr=False)
    _fr_tm: FloatArray = field(repr=False)
    _fl_tm: FloatArray = field(repr=False)
    _history: HistoryFn = field(repr=False)

    @property
    def ok(self) -> bool:
        """True when every member ran to the end with no stop."""
        return all(s == "ok" for s in self.status)

    def at(self, times: ArrayLike) -> FloatArray:
        """Dense solution ``(B, n, K)`` at ``times`` (history for t < 0, Hermite after)."""
        tq = np.atleast_1d(np.asarray(times, dtype=float))
        if tq.ndim != 1:
            raise UsageError("times must be a scalar or a 1-D array")
        if np.any(tq > self.t[-1] * (1 + 1e-12) + 1e-300):
            raise UsageError(f"times beyond the end of the trajectory t={self.t[-1]!r}")
        B, _, n = self.x.shape
        out = np.empty((B, n, tq.size))
        neg = tq < 0
        if np.any(neg):
            out[:, :, neg] = np.asarray(self._history(tq[neg]), dtype=float)
        pos = ~neg
        if np.any(pos) and self.t.size == 1:
            out[:, :, pos] = self.x[:, 0, :, None]
        elif np.any(pos):
            ip = np.nonzero(pos)[0]
            s = tq[ip]
            j = np.clip(np.searchsorted(self.t, s, side="right") - 1, 0, self.t.size - 2)
            # in blocks of ~2·10⁵ values: a batch of 1000 × 12 states × 2001 times in one
            # piece made four 190 MB temporaries (the evaluation took longer than the run)
            step = max(1, 200_000 // max(1, B * n))
            for k0 in range(0, s.size, step):
                sl = slice(k0, k0 + step)
                vals = _hermite(self.t, self._x_tm, self._fr_tm, self._fl_tm, j[sl], s[sl])
                out[:, :, ip[sl]] = vals.transpose(1, 2, 0)
            # a member that stopped has no solution after its stop time
            for b in np.nonzero(np.isfinite(self.stop_time))[0]:
                out[b, :, ip[s > self.stop_time[b]]] = np.nan
        return out


def _batch(v: Any, dtype: type, B: int) -> np.ndarray:
    """``v`` as a ``(B,)`` array of ``dtype`` (broadcast only when it is not one already)."""
    a = np.asarray(v, dtype=dtype)
    if a.shape == (B,):
        return a
    return np.full(B, a, dtype=dtype) if a.ndim == 0 else np.broadcast_to(a, (B,))


def _hermite(
    T: FloatArray, X: FloatArray, FR: FloatArray, FL: FloatArray, j: NDArray, s: FloatArray
) -> FloatArray:
    """Cubic Hermite on intervals ``[T[j], T[j+1]]`` at times ``s``: ``(K, B, n)``.

    Arrays are time-major ``(N, B, n)``.

    Uses the right derivative at the left end and the left derivative at the right
    end, so a jump of ẋ at a node never leaks into the neighbouring piece.
    """
    return _hermite_apply(X, FR, FL, j, _hermite_weights(T, j, s))


def _hermite_weights(T: FloatArray, j: NDArray, s: FloatArray) -> tuple[FloatArray, ...]:
    """The four basis weights ``(K, 1, 1)`` of :func:`_hermite` (derivative ones × dt)."""
    dt = T[j + 1] - T[j]
    r = (s - T[j]) / dt
    r2 = r * r
    r3 = r2 * r
    h00 = (2 * r3 - 3 * r2 + 1)[:, None, None]
    h10 = ((r3 - 2 * r2 + r) * dt)[:, None, None]
    h01 = (-2 * r3 + 3 * r2)[:, None, None]
    h11 = ((r3 - r2) * dt)[:, None, None]
    return h00, h10, h01, h11


def _hermite_apply(
    X: FloatArray, FR: FloatArray, FL: FloatArray, j: NDArray, w: tuple[FloatArray, ...]
) -> FloatArray:
    h00, h10, h01, h11 = w
    out = np.take(X, j, axis=0)  # a new array: accumulate in place (one temporary per term)
    out *= h00
    out += h10 * FR[j]
    out += h01 * X[j + 1]
    out += h11 * FL[j + 1]
    return out


# Butcher tableaus (c, A rows, b, b_hat).  Classical RK4 and Dormand–Prince 5(4).
_RK4 = (
    (0.0, 0.5, 0.5, 1.0),
    ((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
    (1 / 6, 1 / 3, 1 / 3, 1 / 6),
    None,
)
_DP5 = (
    (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0),
    (
        (),
        (1 / 5,),
        (3 / 40, 9 / 40),
        (44 / 45, -56 / 15, 32 / 9),
        (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
        (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
        (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
    ),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0.0),
    (5179 / 57600, 0.0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40),
)

_DP5_DENSE = (
    -12715105075 / 11282082432,
    0.0,
    87487479700 / 32700410799,
    -10690763975 / 1880347072,
    701980252875 / 199316789632,
    -1453857185 / 822651844,
    69997945 / 29380423,
)


def _rk4_dense(t0: float, h: float, z0: FloatArray, ks: list[FloatArray]):
    """Third-order continuous extension of classical RK4 (Hairer–Nørsett–Wanner II.6)."""

    def dense(s: FloatArray) -> FloatArray:
        th = ((s - t0) / h)[:, None, None]
        b1 = th - 1.5 * th**2 + (2 / 3) * th**3
        b23 = th**2 - (2 / 3) * th**3
        b4 = -0.5 * th**2 + (2 / 3) * th**3
        return z0[None] + h * (b1 * ks[0][None] + b23 * (ks[1] + ks[2])[None] + b4 * ks[3][None])

    return dense


def _dp5_dense(t0: float, h: float, z0: FloatArray, z1: FloatArray, ks, r5: FloatArray):
    """Quartic dense output of Dormand–Prince 5(4) (dopri5 ``contd5``)."""
    r2 = z1 - z0
    r3 = h * ks[0] - r2
    r4 = r2 - h * ks[-1] - r3

    def dense(s: FloatArray) -> FloatArray:
        th = ((s - t0) / h)[:, None, None]
        th1 = 1 - th
        return z0[None] + th * (r2[None] + th1 * (r3[None] + th * (r4[None] + th1 * r5[None])))

    return dense


class _LookupPlan:
    """Every delayed value a fixed-step RK4 run reads, planned from its grid.

    On a fixed grid the instants ``t − τ_k`` read at every node (right side), at the two
    mid stages of a step (they share theirs) and at its last stage are known before the
    run starts, and since ``h ≤ τ_min`` each of them lies in the history or on an
    interval that is already stored when it is read (the method of steps).  They are
    classified here (vectorised, ``CHUNK`` events at a time) exactly as
    :meth:`_Run._point` classifies one instant (history with its one-sided values at
    declared jumps, a stored node within ``tol``, or the cubic Hermite piece of
    interval ``j``), and evaluated in blocks: when an event is
    read that is not in the current block, it and every following event whose nodes are
    all stored are evaluated at once — one vectorised Hermite evaluation for about
    ``3 τ_min / h`` events, one history call for the first ``τ`` — instead of one search
    and four small products per stage.  Same formulas, same order of operations, same
    snapping: the values are the pointwise path's, bit for bit.

    Event ``e = 3 i + c``: ``c = 0`` node ``i`` (right side), ``c = 1`` the mid stages of
    step ``i``, ``c = 2`` its last stage (left side).
    """

    _HIST, _NODE, _HERM = 0, 1, 2
    #: elements per block buffer (delays × batch × states per event): ~1 MB
    BLOCK_ELEMENTS = 1 << 17
    #: events classified at a time (the plan's memory is O(CHUNK · delays), not O(steps))
    CHUNK = 3 * 1024

    def __init__(self, run: _Run, grid: FloatArray):
        self.grid = grid
        self.ns = grid.size - 1
        self.n_events = 3 * self.ns + 1
        self.tol = run.tol
        self.delays = run.delays
        self.nd = run.delays.size
        self.jumps = run.jumps
        per_event = max(1, self.nd * run.B * run.n)
        self.cap = int(min(self.n_events, max(4, self.BLOCK_ELEMENTS // per_event)))
        self.buf = np.empty((self.cap, self.nd, run.B, run.n))
        self.e0 = self.e1 = 0  # the block in buf
        self.c0 = self.c1 = 0  # the classified chunk

    def _classify(self, c0: int) -> None:
        """Classify events ``[c0, c0 + CHUNK)`` as :meth:`_Run._point` would."""
        grid, ns, tol, jumps = self.grid, self.ns, self.tol, self.jumps
        c1 = min(self.n_events, c0 + self.CHUNK)
        ev = np.arange(c0, c1)
        i, c = ev // 3, ev % 3
        ip = np.minimum(i + 1, ns)
        # the stage times as the step computes them: t, t + 0.5 h, t + 1.0 h
        ts = grid[i] + np.array([0.0, 0.5, 1.0])[c] * (grid[ip] - grid[i])
        ts[c == 0] = grid[i[c == 0]]
        left = c == 2
        s = ts[:, None] - self.delays[None, :]  # (E, nd)
        left_at_0 = bool(jumps.size) and jumps[-1] == 0
        hist = (s < -tol) | ((s <= tol) & left[:, None] & left_at_0)
        stored = ~hist & (s > tol)
        j = np.clip(np.searchsorted(grid, s, side="right") - 1, 0, ns)
        lo = stored & (np.abs(s - grid[j]) <= tol)
        j1 = np.minimum(j + 1, ns)
        hi = stored & ~lo & (j + 1 <= ns) & (np.abs(s - grid[j1]) <= tol)
        herm = stored & ~lo & ~hi
        kind = np.full(s.shape, self._NODE, dtype=np.int8)  # s within tol of 0: node 0
        idx = np.zeros(s.shape, dtype=np.intp)
        kind[herm] = self._HERM
        idx[herm] = j[herm]
        idx[lo] = j[lo]
        idx[hi] = j1[hi]
        need = idx + herm  # the last node each value reads
        # history: ξ(s), or its one-sided value at a declared jump (as _history_sided)
        theta = np.minimum(s, 0.0)
        kind[hist] = self._HIST
        need[hist] = -1
        if jumps.size and hist.any():
            near = np.abs(theta[:, :, None] - jumps[None, None, :])
            at = hist & (near.min(axis=2) <= tol)
            jj = jumps[near.argmin(axis=2)]
            side_left = np.broadcast_to(left[:, None], s.shape)
            own = at & (jj == 0.0) & ~side_left  # x(0) itself, from the right
            kind[own], idx[own], need[own] = self._NODE, 0, 0
            rest = at & ~own
            theta[rest] = np.where(side_left[rest], np.nextafter(jj[rest], -np.inf),
                                   np.nextafter(jj[rest], np.inf))
        # positions (e − c0)·nd + k of each kind, with what evaluating them takes
        kind, idx, theta, s = kind.ravel(), idx.ravel(), theta.ravel(), s.ravel()
        self.herm_pos = np.flatnonzero(kind == self._HERM)
        self.herm_j = idx[self.herm_pos]
        self.herm_w = _hermite_weights(grid, self.herm_j, s[self.herm_pos])
        self.node_pos = np.flatnonzero(kind == self._NODE)
        self.node_j = idx[self.node_pos]
        self.hist_pos = np.flatnonzero(kind == self._HIST)
        self.hist_theta = theta[self.hist_pos]
        self.need = need.max(axis=1)
        self.need_cum = np.maximum.accumulate(self.need)
        self.c0, self.c1 = c0, c1

    def values(self, run: _Run, e: int) -> FloatArray | None:
        """``xd`` ``(nd, B, n)`` of event ``e``, or None when its nodes are not stored yet."""
        if self.e0 <= e < self.e1:
            return self.buf[e - self.e0]
        if not self.c0 <= e < self.c1:
            self._classify(e)
        c0 = self.c0
        avail = run.N - 1
        if self.need[e - c0] > avail:
            return None  # (only if the step exceeded the smallest delay: pointwise path)
        e_end = c0 + int(self.need_cum.searchsorted(avail, side="right"))
        e_end = min(max(e_end, e + 1), e + self.cap, self.c1)
        n = run.n
        lo, hi = (e - c0) * self.nd, (e_end - c0) * self.nd
        flat = self.buf[: e_end - e].reshape(-1, run.B, n)
        a, b = self.herm_pos.searchsorted((lo, hi))
        if b > a:
            w = tuple(wk[a:b] for wk in self.herm_w)
            flat[self.herm_pos[a:b] - lo] = _hermite_apply(
                run.Z, run.FR, run.FL, self.herm_j[a:b], w)[:, :, :n]
        a, b = self.node_pos.searchsorted((lo, hi))
        if b > a:
            flat[self.node_pos[a:b] - lo] = run.Z[self.node_j[a:b], :, :n]
        a, b = self.hist_pos.searchsorted((lo, hi))
        if b > a:
            flat[self.hist_pos[a:b] - lo] = run._history(self.hist_theta[a:b]).transpose(2, 0, 1)
        self.e0, self.e1 = e, e_end
        return self.buf[0]


class _Run:
    """Mutable state of one call of :func:`integrate` (buffers, counters, status)."""

    def __init__(self, problem: DDEProblem, t_final: float, settings: SolverSettings):
        self.p = problem
        self.s = settings
        self.t_final = t_final
        self.tol = 1e-10 * max(1.0, t_final)
        p = problem
        self.n, self.m = int(p.n), int(p.m)
        self.delays = np.asarray(p.delays, dtype=float)
        self.tau_min = float(self.delays.min()) if self.delays.size else math.inf
        self.jumps = np.asarray(p.history_jumps, dtype=float)
        self.augmented = settings.integral_method == "augmented" and bool(p.integrals)
        if self.augmented:
            bad = [s.name or i for i, s in enumerate(p.integrals) if not s.theta_free]
            if bad:
                raise UsageError(
                    f"integral_method='augmented' needs θ-free integrands, but integrals {bad} "
                    "are not marked theta_free=True: use integral_method='quadrature'"
                )
        self.k = len(p.integrals)
        # integral groups (index arrays) and the integrals evaluated one by one
        self._groups = [(g, np.asarray(g.index, dtype=np.intp)) for g in p.integral_groups
                        if g.index]
        grouped = {i for g in p.integral_groups for i in g.index}
        self._singles = [i for i in range(self.k) if i not in grouped]
        self.nz = self.n + (self.k if self.augmented else 0)
        gx, gw = np.polynomial.legendre.leggauss(settings.quad_nodes)
        self.gx, self.gw = gx, gw

        # the step: divides the smallest delay where it can, never exceeds it
        if settings.h is None:
            if math.isfinite(self.tau_min):
                self.h = self.tau_min / math.ceil(self.tau_min / DEFAULT_STEP - 1e-9)
            else:
                self.h = DEFAULT_STEP
        else:
            self.h = float(settings.h)
            if self.h > self.tau_min * (1 + 1e-12):
                raise UsageError(
                    f"h={self.h!r} exceeds the smallest delay {self.tau_min!r}: the scheme "
                    "needs every delayed value already computed; pass h <= min(delays)"
                )
        self.Ts = settings.sample_period

        # breakpoints: jumps of ξ and θ=0, propagated through the lags
        lags = [*p.delays, *(-s.a for s in p.integrals), *(-s.b for s in p.integrals)]
        sources = [*p.history_jumps, 0.0]
        self.samples: list[float] = []
        if self.Ts is not None:
            ns = math.floor(t_final / self.Ts + 1e-9)
            self.samples = [i * self.Ts for i in range(ns + 1) if i * self.Ts < t_final - self.tol]
            sources += self.samples
        self.breaks = np.asarray(
            propagated_breakpoints(sources, lags, t_final, settings.discontinuity_order)
            + [s for s in self.samples if s > self.tol],
            dtype=float,
        )
        self.breaks.sort()
        # nodes where some delayed *value* (not just a derivative) jumps: both
        # one-sided derivatives are needed there
        vj = [j + d for j in p.history_jumps for d in p.delays if j + d > self.tol]
        if self.augmented:
            vj += [j - s.a for j in p.history_jumps for s in p.integrals if j - s.a > self.tol]
            vj += [j - s.b for j in p.history_jumps for s in p.integrals if j - s.b > self.tol]
        self.value_jumps = np.asarray(sorted(vj), dtype=float)
        self.sample_arr = np.asarray(self.samples, dtype=float)

        self.n_evals = 0
        self._node_cache: tuple[FloatArray, NDArray] | None = None  # see _stored_values
        self._pcache: tuple = (None, -1, None)  # (s, N, x(s)) of the last interpolated point
        self._plan: _LookupPlan | None = None  # fixed-step RK4: delayed values in blocks
        self.dense: Callable[[FloatArray], FloatArray] | None = None
        self.cap = 0
        self.N = 0  # number of stored nodes

    # ---------------------------------------------------------------- buffers
    def _alloc(self, cap: int) -> None:
        B, nz, m, k = self.B, self.nz, self.m, self.k
        if self.cap == 0:
            self.T = np.empty(cap)
            # time-major: a node is one contiguous block (fast writes and gathers)
            self.Z = np.empty((cap, B, nz))
            self.FR = np.empty((cap, B, nz))
            self.FL = np.empty((cap, B, nz))
            self.U = np.full((cap, B, m), np.nan)
            self.CS = np.full((cap, B), -1, dtype=np.int64)
            self.AUX = np.full((cap, B, k), np.nan)
            self.MON: dict[str, FloatArray] = {}
        else:
            def grow(a: np.ndarray, axis: int, fill: float) -> np.ndarray:
                shape = list(a.shape)
                shape[axis] = cap - self.cap
                return np.concatenate([a, np.full(shape, fill, dtype=a.dtype)], axis=axis)

            self.T = grow(self.T, 0, np.nan)
            self.Z, self.FR, self.FL = (grow(a, 0, np.nan) for a in (self.Z, self.FR, self.FL))
            self.U, self.AUX = grow(self.U, 0, np.nan), grow(self.AUX, 0, np.nan)
            self.CS = grow(self.CS, 0, -1)
            self.MON = {key: grow(v, 0, np.nan) for key, v in self.MON.items()}
            self.is_break = np.concatenate([self.is_break, np.zeros(cap - self.cap, dtype=bool)])
        self.cap = cap

    # ---------------------------------------------------------------- history
    def _history(self, theta: FloatArray) -> FloatArray:
        out = np.asarray(self.p.history(np.asarray(theta, dtype=float)), dtype=float)
        if out.ndim != 3 or out.shape[1] != self.n or out.shape[2] != theta.size:
            raise UsageError(
                f"history(theta) returned shape {out.shape}; expected (B, n={self.n}, "
                f"K={theta.size}) for theta of shape ({theta.size},)"
            )
        return out

    def _history_sided(self, s: float, side: str) -> FloatArray:
        """ξ(s⁻) or ξ(s⁺) at a declared jump, ξ(s) elsewhere: ``(B, n)``."""
        if self.jumps.size and np.min(np.abs(self.jumps - s)) <= self.tol:
            j = float(self.jumps[np.argmin(np.abs(self.jumps - s))])
            if j == 0.0 and side != "left":
                return self.Z[0, :, : self.n]
            s = float(np.nextafter(j, -np.inf if side == "left" else np.inf))
        return self._history(np.array([s]))[:, :, 0]

    # ---------------------------------------------------------------- point values
    def _extrap(self, s: FloatArray) -> FloatArray:
        """x(s) for s beyond the last stored node (inside the current step): (B, K, nz).

        Cubic extrapolation of the last interval is O(h⁴) pointwise; right after a node
        where ẋ jumps (t = 0, a delayed value jumping, a new sample) that interval is on
        the other side of the jump, so the first-order Taylor polynomial with the right
        derivative is used instead.
        """
        n = self.N - 1
        tn = self.T[n]
        if self.dense is not None:
            # at the end of a step its own continuous extension is available: O(h⁴)
            return self.dense(s)
        if n >= 1 and not self.is_break[n]:
            j = np.full(s.shape, n - 1)
            return _hermite(self.T, self.Z, self.FR, self.FL, j, s)
        return self.Z[n][None] + (s - tn)[:, None, None] * self.FR[n][None]

    def _point(self, s: float, side: str, t: float, z: FloatArray) -> FloatArray:
        """x(s) seen from a stage at time t with state z: (B, n)."""
        tol = self.tol
        if s < -tol or (s <= tol and side == "left" and self.jumps.size and self.jumps[-1] == 0):
            return self._history_sided(min(s, 0.0), side)
        if s <= tol:
            return self.Z[0, :, : self.n]
        if abs(s - t) <= tol or self.N == 0:
            return z[:, : self.n]
        tn = self.T[self.N - 1]
        if s <= tn + tol:
            N = self.N
            pc = self._pcache
            if pc[0] == s and pc[1] == N:
                # RK4's two mid stages read the same delayed instant from stored nodes only
                return pc[2]
            T = self.T[:N]
            j = int(T.searchsorted(s, side="right")) - 1
            if abs(s - T[j]) <= tol:
                return self.Z[j, :, : self.n]
            if j + 1 < N and abs(s - T[j + 1]) <= tol:
                return self.Z[j + 1, :, : self.n]
            j = min(j, N - 2)
            # one point: scalar basis weights, four axpys (the hot path of delayed values)
            t0, t1 = float(T[j]), float(T[j + 1])
            dt = t1 - t0
            r = (s - t0) / dt
            r2 = r * r
            r3 = r2 * r
            n = self.n
            val = (
                (2 * r3 - 3 * r2 + 1) * self.Z[j, :, :n]
                + ((r3 - 2 * r2 + r) * dt) * self.FR[j, :, :n]
                + (-2 * r3 + 3 * r2) * self.Z[j + 1, :, :n]
                + ((r3 - r2) * dt) * self.FL[j + 1, :, :n]
            )
            self._pcache = (s, N, val)
            return val
        return self._extrap(np.array([s]))[0, :, : self.n]

    # ---------------------------------------------------------------- integrals
    def _gl(self, edges: FloatArray) -> tuple[FloatArray, FloatArray, NDArray]:
        """Gauss nodes/weights on each piece [edges[i], edges[i+1]] (+ piece index)."""
        lo, hi = edges[:-1], edges[1:]
        keep = hi - lo > 0
        lo, hi = lo[keep], hi[keep]
        idx = np.nonzero(keep)[0]
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        nodes = (mid[:, None] + half[:, None] * self.gx[None, :]).ravel()
        weights = (half[:, None] * self.gw[None, :]).ravel()
        return nodes, weights, np.repeat(idx, self.gx.size)

    def _history_quad_nodes(self, lo: float, hi: float, fine: bool) -> tuple[FloatArray, ...]:
        inner = self.jumps[(self.jumps > lo) & (self.jumps < hi)]
        edges = np.concatenate([[lo], inner, [hi]])
        # ξ is smooth between its jumps but otherwise unknown: pieces no longer than the
        # step (h/4 for the one-off initial value of an augmented state) keep this
        # quadrature at the accuracy of the one on the computed solution
        size = self.h / 4 if fine else self.h
        sub = []
        for a, b in pairwise(edges):
            kk = max(1, math.ceil((b - a) / size - 1e-9))
            sub.append(a + (b - a) * np.arange(kk) / kk)
        edges = np.concatenate([*sub, [hi]])
        nodes, w, _ = self._gl(edges)
        return nodes, w

    def _window(
        self, a: float, b: float, t: float, z: FloatArray, fine: bool = False
    ) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """Quadrature nodes of ``[t+a, t+b]`` on the dense history: ``(xs (B, n, K), θ, w)``.

        Shared by every integral over the same window (the robots' four ``V_i2`` read
        the same ``[t−Δ, t]``): the history is interpolated once, not once per integral.
        """
        lo, hi = t + a, t + b
        parts_x, parts_s, parts_w = [], [], []
        if lo < 0:
            nodes, w = self._history_quad_nodes(lo, min(hi, 0.0), fine)
            if nodes.size:
                parts_x.append(self._history(nodes).transpose(2, 0, 1))
                parts_s.append(nodes)
                parts_w.append(w)
        N = self.N
        if N == 0:  # at t = 0 the window lies in the history
            hi = min(hi, 0.0)
            N, tn = 1, 0.0
        else:
            tn = self.T[N - 1]
        a2, b2 = max(lo, 0.0), min(hi, tn)
        if b2 > a2 and N >= 2:
            T = self.T[:N]
            j0 = int(np.searchsorted(T, a2, side="right")) - 1
            j1 = int(np.searchsorted(T, b2, side="left"))
            edges = np.concatenate([[a2], T[j0 + 1 : j1], [b2]])
            nodes, w, piece = self._gl(edges)
            j = np.minimum(j0 + piece, N - 2)
            parts_x.append(self._stored_values(edges, j, nodes))
            parts_s.append(nodes)
            parts_w.append(w)
        a3 = max(lo, tn)
        if hi > a3 + self.tol:
            nodes, w, _ = self._gl(np.array([a3, hi]))
            parts_x.append(self._extrap(nodes)[:, :, : self.n])
            parts_s.append(nodes)
            parts_w.append(w)
        if not parts_x:
            return None
        xs = np.concatenate(parts_x, axis=0).transpose(1, 2, 0)  # (B, n, K)
        return xs, np.concatenate(parts_s) - t, np.concatenate(parts_w)

    #: values per chunk of an integral group's integrand (IntegralGroup.q_rows)
    GROUP_CHUNK = 1 << 16
    #: states × batch from which interpolated quadrature nodes are kept (below: recomputed)
    NODE_CACHE_MIN = 512

    def _stored_values(self, edges: FloatArray, j: NDArray, nodes: FloatArray) -> FloatArray:
        """The dense solution at Gauss nodes on stored intervals: ``(K, B, n)``.

        The nodes of a whole stored interval ``[T_j, T_{j+1}]`` are the same at every stage
        whose window covers it, and so are their Hermite values (nodes and values depend on
        the stored ``T, Z, FR, FL`` of ``j, j+1`` alone): for a large network they are kept
        in a ring of intervals instead of being re-interpolated at every stage — a
        window of 50 intervals shifts by one per step.  The same numbers, bit for bit;
        partial pieces at the window's ends are interpolated as before.
        """
        n = self.n
        if self.B * n < self.NODE_CACHE_MIN:
            return _hermite(self.T, self.Z, self.FR, self.FL, j, nodes)[:, :, :n]
        g = self.gx.size
        lo, hi = edges[:-1], edges[1:]
        keep = hi - lo > 0
        lo, hi = lo[keep], hi[keep]
        jp = j[::g]  # the interval of each kept piece
        T = self.T
        full = (lo == T[jp]) & (hi == T[jp + 1])
        cache = self._node_cache
        R = 0 if cache is None else cache[0].shape[0]
        fj = jp[full]
        if fj.size == 0 or fj.size > R or (fj.size > 1 and np.unique(fj % R).size < fj.size):
            return _hermite(self.T, self.Z, self.FR, self.FL, j, nodes)[:, :, :n]
        vals, tags = cache
        slots = fj % R
        miss = tags[slots] != fj
        if miss.any():
            mj = fj[miss]
            pos = (np.flatnonzero(full)[miss][:, None] * g + np.arange(g)).ravel()
            new = _hermite(self.T, self.Z, self.FR, self.FL, np.repeat(mj, g), nodes[pos])
            vals[slots[miss]] = new[:, :, :n].reshape(mj.size, g, self.B, n)
            tags[slots[miss]] = mj
        out = np.empty((nodes.size, self.B, n))
        fpos = (np.flatnonzero(full)[:, None] * g + np.arange(g)).ravel()
        out[fpos] = vals[slots].reshape(-1, self.B, n)
        if not full.all():
            ppos = (np.flatnonzero(~full)[:, None] * g + np.arange(g)).ravel()
            out[ppos] = _hermite(self.T, self.Z, self.FR, self.FL, j[ppos], nodes[ppos])[:, :, :n]
        return out

    def _quad(self, spec: IntegralSpec, t: float, z: FloatArray, fine: bool = False,
              window=None) -> FloatArray:
        """∫_a^b q(x(t+θ), θ) dθ by Gauss–Legendre on the dense history: (B,)."""
        win = self._window(spec.a, spec.b, t, z, fine) if window is None else window
        if win is None:
            return np.zeros(self.B)
        xs, theta, w = win
        qv = np.asarray(spec.q(xs, theta), dtype=float)
        # an elementwise product and row sums, not BLAS: a batch member gets the same
        # bits whatever the batch size
        return (qv * w[None, :]).sum(axis=1)

    def _integrals(self, t: float, z: FloatArray, fine: bool = False) -> FloatArray:
        """Every integral feature at a stage or node: ``(B, k)``.

        An :class:`IntegralGroup` is one integrand call and one row-sum for all its
        members (the same products and sums per member as :meth:`_quad`)."""
        wins: dict[tuple[float, float], Any] = {}
        out = np.empty((self.B, self.k))
        for g, idx in self._groups:
            key = (g.a, g.b)
            if key not in wins:
                wins[key] = self._window(g.a, g.b, t, z, fine)
            win = wins[key]
            if win is None:
                out[:, idx] = 0.0
                continue
            xs, theta, w = win
            step = idx.size if g.q_rows is None else max(1, self.GROUP_CHUNK // (self.B * theta.size))
            for r0 in range(0, idx.size, step):
                sl = slice(r0, min(r0 + step, idx.size))
                qv = np.asarray(g.q(xs, theta) if step >= idx.size else g.q_rows(xs, theta, sl),
                                dtype=float)
                want = (self.B, sl.stop - sl.start, theta.size)
                if qv.shape != want:
                    raise UsageError(f"IntegralGroup.q returned shape {qv.shape}; expected "
                                     f"(B, members, K) = {want}")
                out[:, idx[sl]] = (qv * w).sum(axis=2)  # per member: the same row sums
        for i in self._singles:
            spec = self.p.integrals[i]
            key = (spec.a, spec.b)
            if key not in wins:
                wins[key] = self._window(spec.a, spec.b, t, z, fine)
            out[:, i] = self._quad(spec, t, z, window=wins[key])
        return out

    # ---------------------------------------------------------------- features & rhs
    def _features(
        self, t: float, z: FloatArray, side: str, need_aux: bool = True, event: int = -1
    ) -> tuple[FloatArray, FloatArray]:
        xd = None
        if event >= 0 and self._plan is not None:
            xd = self._plan.values(self, event)
        if xd is None:
            xd = np.empty((self.delays.size, self.B, self.n))
            for i, d in enumerate(self.delays):
                xd[i] = self._point(t - d, side, t, z)
        if self.augmented:
            aux = z[:, self.n :]
        elif self.k and need_aux:
            aux = self._integrals(t, z)
        elif self.k:
            # nobody reads them at this stage (DDEProblem.integrals_in_rhs=False and the
            # held input is not re-evaluated): NaN, so a reader would be caught at once
            aux = self.aux_nan
        else:
            aux = self.aux_empty
        return xd, aux

    def _control(self, t: float, x: FloatArray, xd: FloatArray, aux: FloatArray):
        u, st = self.p.control(t, x, xd, aux)  # type: ignore[misc]
        if type(u) is not np.ndarray or u.dtype != np.float64 or u.shape != (self.B, self.m):
            u = np.asarray(u, dtype=float).reshape(self.B, self.m)
        st = self.st0 if type(st) is int and st == 0 else _batch(st, np.int64, self.B)
        return u, st

    def _deriv(self, t: float, z: FloatArray, side: str, sample: bool = False,
               node: bool = False, feats: tuple[FloatArray, FloatArray] | None = None,
               event: int = -1):
        """(ż, u, control status, xd, aux) at a stage or node.

        ``node``: the integral features are needed whatever reads them (they are
        recorded, and the monitors see them); ``feats`` reuses features already
        computed at this (t, z) on the same side.
        """
        self.n_evals += 1
        x = z if self.nz == self.n else z[:, : self.n]
        evaluate_control = self.m > 0 and (self.Ts is None or sample)
        pl = self._plan
        if feats is not None:
            xd, aux = feats
        elif self.k == 0 and pl is not None and pl.e0 <= event < pl.e1:
            xd, aux = pl.buf[event - pl.e0], self.aux_empty  # (the planned fast path)
        else:
            need_aux = (node or self.p.integrals_in_rhs
                        or (evaluate_control and self.p.integrals_in_control))
            xd, aux = self._features(t, z, side, need_aux, event)
        if self.m == 0:
            u, st = self.u0, self.st0
        elif evaluate_control:
            u, st = self._control(t, x, xd, aux)
            if sample:
                self.u_hold, self.st_hold = u, st
        else:
            u, st = self.u_hold, self.st_hold
        dx = np.asarray(self.p.rhs(t, x, xd, aux, u), dtype=float)
        if dx.shape != x.shape:
            raise UsageError(f"rhs returned shape {dx.shape}; expected (B, n) = {x.shape}")
        if self.augmented:
            dy = np.empty((self.B, self.k))
            for g, idx in self._groups:
                xb = self._point(t + g.b, side, t, z)
                xa = self._point(t + g.a, side, t, z)
                th = np.array([g.b, g.a])
                qv = np.asarray(g.q(np.stack([xb, xa], axis=2), th), dtype=float)
                dy[:, idx] = qv[:, :, 0] - qv[:, :, 1]
            for i in self._singles:
                spec = self.p.integrals[i]
                xb = self._point(t + spec.b, side, t, z)
                xa = self._point(t + spec.a, side, t, z)
                th = np.array([spec.b, spec.a])
                qv = np.asarray(spec.q(np.stack([xb, xa], axis=2), th), dtype=float)
                dy[:, i] = qv[:, 0] - qv[:, 1]
            dz = np.concatenate([dx, dy], axis=1)
        else:
            dz = dx
        # stopped members are frozen, so their garbage never spreads warnings or NaN
        if self.any_dead:
            dz = np.where(self.dead[:, None], 0.0, dz)
        return dz, u, st, xd, aux

    # ---------------------------------------------------------------- nodes
    def _near(self, arr: FloatArray, t: float) -> bool:
        return bool(arr.size) and bool(np.min(np.abs(arr - t)) <= self.tol)

    def _near_grid(self, arr: FloatArray, grid: FloatArray) -> NDArray[np.bool_]:
        if not arr.size:
            return np.zeros(grid.size, dtype=bool)
        k = np.clip(np.searchsorted(arr, grid), 1, arr.size - 1) if arr.size > 1 else None
        if k is None:
            return np.abs(grid - arr[0]) <= self.tol
        d = np.minimum(np.abs(grid - arr[k - 1]), np.abs(grid - arr[k]))
        return d <= self.tol

    def _kill(self, mask: NDArray[np.bool_], t: float, why: str) -> None:
        new = mask & ~self.dead
        for b in np.nonzero(new)[0]:
            self.status[b] = why
            self.stop_time[b] = t
            self.stop_index[b] = self.N - 1
        self.dead |= new
        self.any_dead = bool(self.dead.any())

    def _node(self, z: FloatArray, t: float, f_left: FloatArray | None) -> None:
        """Store node t with state z; compute its one-sided derivatives and checks."""
        i = self.N
        if i >= self.cap:
            self._alloc(max(16, 2 * self.cap))
        # The node is written but not yet counted: while its derivatives are computed it
        # is a stage at t like any other (its last interval has no ẋ(t) yet), so the
        # integral features see [t_{i-1}, t] through the extrapolation, never through
        # the unset derivative slot.
        self.T[i] = t
        self.Z[i] = z
        if self.node_flags is not None:
            brk, sample, jump = self.node_flags[i]
        else:
            brk = self._near(self.breaks, t)
            sample = self.Ts is not None and self._near(self.sample_arr, t)
            jump = sample or self._near(self.value_jumps, t)
        jump = jump or i == 0
        # only where ẋ itself may jump is extrapolating the previous cubic wrong to first
        # order; across a propagated (higher-order) kink it stays better than Taylor
        self.is_break[i] = jump
        del brk
        feats = None
        if f_left is None and jump and i > 0:
            if not self._near(self.value_jumps, t):
                # only ẋ jumps here (a new sample of the held input): the delayed values and
                # integrals are the same from both sides, so both derivatives share them
                feats = self._features(t, z, "right", True, 3 * i)
            # evaluated before the right one: a sample node must see the old held input
            f_left = self._deriv(t, z, "left", feats=feats)[0]
        fr, u, st, xd, aux = self._deriv(t, z, "right", sample=sample, node=True, feats=feats,
                                         event=3 * i)
        self.N += 1
        self.FR[i] = fr
        self.FL[i] = fr if (i == 0 or not jump) else f_left
        self.U[i] = u
        self.CS[i] = st
        if self.k:
            self.AUX[i] = aux
        x = z[:, : self.n]
        if self.m and not np.isfinite(u).all():
            bad_u = ~np.all(np.isfinite(u), axis=1)
            self._kill(bad_u, t, f"controller returned a non-finite input at t={t:.10g}")
        if self.p.monitor is not None:
            mon = self.p.monitor(t, x, xd, aux, u)
            for name, val in mon.items():
                if isinstance(name, tuple):  # a block of len(name) monitors, (B, k)
                    v = np.asarray(val, dtype=np.float64)
                    if v.shape != (self.B, len(name)):
                        raise UsageError(f"monitor block of {len(name)} names returned shape "
                                         f"{v.shape}; expected {(self.B, len(name))}")
                    if name not in self.MON:
                        self.MON[name] = np.full((self.cap, self.B, len(name)), np.nan)
                    self.MON[name][i] = v
                    if not np.isfinite(v).all():
                        bad = ~np.isfinite(v)
                        for k in np.unique(np.argmax(bad, axis=1)[bad.any(axis=1)]):
                            self._kill(bad.any(axis=1) & (np.argmax(bad, axis=1) == k), t,
                                       f"monitor {name[k]!r} is not finite at t={t:.10g}")
                    continue
                v = _batch(val, np.float64, self.B)
                if name not in self.MON:
                    self.MON[name] = np.full((self.cap, self.B), np.nan)
                self.MON[name][i] = v
                if not np.isfinite(v).all():  # (a per-name mask op was 30 % of a node)
                    self._kill(~np.isfinite(v), t, f"monitor {name!r} is not finite at t={t:.10g}")
        if self.p.stop is not None:
            viol = _batch(self.p.stop(t, x, xd, aux, u), np.bool_, self.B)
            if not viol.any():
                pass
            elif self.s.stop_on_unsafe:
                prev = f" (safe at t={self.T[i - 1]:.10g})" if i > 0 else ""
                self._kill(viol, t, f"unsafe at t={t:.10g}{prev}")
            else:
                for b in np.nonzero(viol & ~self.flagged_unsafe)[0]:
                    self.notes[b] = f"first unsafe at t={t:.10g}"
                self.flagged_unsafe |= viol

    def _check_state(self, z_new: FloatArray, z_old: FloatArray, t: float) -> FloatArray:
        """Stop members whose new state is non-finite or too large; freeze them."""
        if not self.any_dead and np.abs(z_new).max(initial=0.0) <= self.s.max_norm:
            return z_new  # all finite (a NaN max fails the test) and none too large
        x = z_new[:, : self.n]
        finite = np.all(np.isfinite(z_new), axis=1)
        big = np.zeros(self.B, dtype=bool)
        big[finite] = np.max(np.abs(x[finite]), axis=1, initial=0.0) > self.s.max_norm
        # record the time *of the new node*, then store the last good state instead
        self.N += 1
        self._kill(~finite, t, f"non-finite state at t={t:.10g}")
        for b in np.nonzero(big & ~self.dead)[0]:
            self._kill(
                np.arange(self.B) == b,
                t,
                f"blow-up at t={t:.10g} (|x|∞={np.max(np.abs(x[b])):.3g} > "
                f"max_norm={self.s.max_norm:.3g})",
            )
        self.N -= 1
        return np.where(self.dead[:, None], z_old, z_new)

    # ---------------------------------------------------------------- stepping
    def _stages(self, tab, t: float, h: float, z: FloatArray, k1: FloatArray):
        c, A, _, _ = tab
        ks = [k1]
        for ci, row in zip(c[1:], A[1:]):
            zi = None
            for aij, kj in zip(row, ks):
                if aij != 0.0:
                    if zi is None:
                        zi = z + (h * aij) * kj
                    else:
                        zi += (h * aij) * kj
            zi = z.copy() if zi is None else zi
            side = "left" if ci == 1.0 else "mid"
            ks.append(self._deriv(t + ci * h, zi, side)[0])
        return ks

    def run(self) -> Trajectory:
        t0 = time.perf_counter()
        x0 = self._history(np.array([0.0]))[:, :, 0]
        self.B = x0.shape[0]
        B = self.B
        self.dead = np.zeros(B, dtype=bool)
        self.any_dead = False
        self.flagged_unsafe = np.zeros(B, dtype=bool)
        self.status = ["ok"] * B
        self.notes = [""] * B
        self.stop_time = np.full(B, np.nan)
        self.stop_index = np.full(B, -1)
        self.u0 = np.zeros((B, 0))
        self.st0 = np.zeros(B, dtype=np.int64)
        self.u_hold, self.st_hold = np.full((B, self.m), np.nan), self.st0
        self.aux_nan = np.full((B, self.k), np.nan)
        if self.k and not self.augmented and B * self.n >= self.NODE_CACHE_MIN:
            # intervals of the longest window (fixed step: its length / h, plus slack)
            span = max((s.b - s.a for s in self.p.integrals), default=0.0)
            R = 2 * math.ceil(span / self.h + 1e-9) + 8
            self._node_cache = (np.empty((R, self.gx.size, B, self.n)), np.full(R, -1))
        self.aux_empty = np.zeros((B, 0))

        if self.s.method == "rk4":
            grid = segment_grid(self.breaks, self.t_final, self.h)
            if grid.size - 1 > self.s.max_steps:
                raise UsageError(
                    f"{grid.size - 1} steps exceed max_steps={self.s.max_steps}: raise it or h"
                )
            self._alloc(grid.size)
            self._plan = self._make_plan(grid)
            # classify every node once (vectorised) instead of once per step
            self.node_flags = list(
                zip(
                    self._near_grid(self.breaks, grid).tolist(),
                    self._near_grid(self.sample_arr, grid).tolist(),
                    (
                        self._near_grid(self.sample_arr, grid)
                        | self._near_grid(self.value_jumps, grid)
                    ).tolist(),
                )
            )
        else:
            self.node_flags = None
            self._alloc(1024)
        self.is_break = np.zeros(self.cap, dtype=bool)

        z0 = x0
        if self.augmented:
            y0 = self._integrals(0.0, x0, fine=True)
            z0 = np.concatenate([x0, y0], axis=1)
        with np.errstate(all="ignore"):
            self._check_state(z0, z0, 0.0)
            self._node(z0, 0.0, None)
            if self.s.method == "rk4":
                n_rej = self._run_fixed(grid)
            else:
                n_rej = self._run_adaptive()
        return self._result(time.perf_counter() - t0, n_rej)

    def _make_plan(self, grid: FloatArray) -> _LookupPlan | None:
        """The delayed values of a fixed-step run, planned (None: read pointwise)."""
        if self.delays.size and float(self.delays.min()) > 2 * self.tol:
            return _LookupPlan(self, grid)
        return None

    def _stage_fn(self) -> Callable[[float, FloatArray, str, int], FloatArray]:
        """``ż`` at an RK4 stage: ``_deriv(...)[0]``, or a lean equivalent when it can be.

        The lean one serves the common case — no integral features, the input evaluated
        at every stage (or no input), planned delayed values, nobody stopped — with the
        same calls in the same order and the same checks of what ``rhs`` returns; the
        controller's status is not needed at a stage (nodes record and check it).
        Anything else goes through :meth:`_deriv`.
        """
        deriv = self._deriv

        def general(t: float, z: FloatArray, side: str, event: int) -> FloatArray:
            return deriv(t, z, side, event=event)[0]

        plan = self._plan
        if self.k or plan is None or (self.m and self.Ts is not None):
            return general
        rhs, control = self.p.rhs, self.p.control
        m, aux = self.m, self.aux_empty
        u0 = self.u0
        shape, ushape = (self.B, self.n), (self.B, self.m)

        def lean(t: float, z: FloatArray, side: str, event: int) -> FloatArray:
            if self.any_dead or not plan.e0 <= event < plan.e1:
                return deriv(t, z, side, event=event)[0]
            self.n_evals += 1
            xd = plan.buf[event - plan.e0]
            if m:
                u = control(t, z, xd, aux)[0]
                if type(u) is not np.ndarray or u.dtype != np.float64 or u.shape != ushape:
                    u = np.asarray(u, dtype=float).reshape(ushape)
            else:
                u = u0
            dx = rhs(t, z, xd, aux, u)
            if type(dx) is not np.ndarray or dx.dtype != np.float64:
                dx = np.asarray(dx, dtype=float)
            if dx.shape != shape:
                raise UsageError(f"rhs returned shape {dx.shape}; expected (B, n) = {shape}")
            return dx

        return lean

    def _run_fixed(self, grid: FloatArray) -> int:
        """Classical RK4 on the grid (``_RK4``'s tableau written out, same operations)."""
        dense = self.k and not self.augmented
        stage = self._stage_fn()
        times = grid.tolist()  # Python floats: the same arithmetic, less overhead
        for i in range(grid.size - 1):
            if self.any_dead and self.dead.all():
                break
            t, t1 = times[i], times[i + 1]
            h = t1 - t
            z = self.Z[i]
            k1 = self.FR[i]
            e = 3 * i
            tm = t + 0.5 * h
            k2 = stage(tm, z + (h * 0.5) * k1, "mid", e + 1)
            k3 = stage(tm, z + (h * 0.5) * k2, "mid", e + 1)
            k4 = stage(t + 1.0 * h, z + (h * 1.0) * k3, "left", e + 2)
            # b = (1/6, 1/3, 1/3, 1/6): z + (h/6) (k1 + k4 + 2 (k2 + k3)), in place
            acc = k2 + k3
            acc *= 2.0
            z1 = k1 + k4
            z1 += acc
            z1 *= h / 6
            z1 += z
            z1 = self._check_state(z1, z, t1)
            if dense:
                self.dense = _rk4_dense(t, h, z, [k1, k2, k3, k4])
            self._node(z1, t1, None)
            self.dense = None
        return 0

    def _run_adaptive(self) -> int:
        tab = _DP5
        s = self.s
        h_cap = min(self.h if s.h is not None else math.inf, self.tau_min)
        h = min(h_cap, 1e-2)
        h_min = 1e-12 * max(1.0, self.t_final)
        stops = np.concatenate([self.breaks, [self.t_final]])
        n_rej = 0
        steps = 0
        while self.T[self.N - 1] < self.t_final - self.tol and not self.dead.all():
            i = self.N - 1
            t = self.T[i]
            nxt = stops[np.searchsorted(stops, t + self.tol, side="right")]
            hh = min(h, h_cap, nxt - t)
            land = nxt - t - hh <= self.tol
            if land:
                hh = nxt - t
            z = self.Z[i]
            ks = self._stages(tab, t, hh, z, self.FR[i])
            z1 = z + hh * sum(bi * ki for bi, ki in zip(tab[2], ks) if bi != 0.0)
            est = hh * sum((bi - ei) * ki for bi, ei, ki in zip(tab[2], tab[3], ks))
            scale = s.atol + s.rtol * np.maximum(np.abs(z), np.abs(z1))
            # The history is read back through the cubic Hermite interpolant, whose error
            # the step estimate does not see.  Dormand–Prince's quartic dense output
            # differs from that cubic by θ²(1−θ)²·r5 (Hairer–Nørsett–Wanner, dopri5
            # `contd5`), largest at θ=½: control it like the step error.
            r5 = hh * sum(di * ki for di, ki in zip(_DP5_DENSE, ks) if di != 0.0)
            est = np.maximum(np.abs(est), np.abs(r5) / 16.0)
            alive = ~self.dead
            ratio = np.sqrt(np.mean((est / scale) ** 2, axis=1))[alive]
            finite = np.isfinite(ratio)
            err = float(np.max(ratio[finite], initial=0.0)) if finite.all() else math.inf
            if err > 1.0 and hh > h_min:
                n_rej += 1
                h = hh * (max(0.2, 0.9 * err ** -0.2) if math.isfinite(err) else 0.2)
                continue
            steps += 1
            if steps > s.max_steps:
                raise UsageError(f"adaptive integration exceeded max_steps={s.max_steps}")
            t1 = t + hh
            z1 = self._check_state(z1, z, t1)
            if self.k and not self.augmented:
                self.dense = _dp5_dense(t, hh, z, z1, ks, r5)
            # Dormand–Prince is FSAL: its last stage is ẋ(t1⁻) at the new node
            self._node(z1, t1, ks[-1])
            self.dense = None
            fac = 5.0 if err == 0 else min(5.0, max(0.2, 0.9 * err ** -0.2))
            h = (h if land and hh < h else hh) * fac
        return n_rej

    def _result(self, wall: float, n_rej: int) -> Trajectory:
        N = self.N
        n = self.n
        # time-major results; the public (B, N, ·) arrays are transposed views of them
        Z = self.Z[:N, :, :n].copy()
        FR = self.FR[:N, :, :n].copy()
        FL = self.FL[:N, :, :n].copy()
        U, CS = self.U[:N].copy(), self.CS[:N].copy()
        aux = self.Z[:N, :, n:].copy() if self.augmented else self.AUX[:N].copy()
        MON: dict[str, FloatArray] = {}
        for k, v in self.MON.items():
            if isinstance(k, tuple):  # a block: one (N, B) view per name
                blk = v[:N].copy()
                MON.update((name, blk[:, :, j]) for j, name in enumerate(k))
            else:
                MON[k] = v[:N].copy()
        for b in np.nonzero(self.dead)[0]:
            j = self.stop_index[b]
            # the node where it stopped keeps its (last good) values for inspection of
            # what led there only if the stop was a safety/monitor verdict
            cut = j if self.status[b].startswith(("non-finite", "blow-up")) else j + 1
            for arr in (Z, FR, FL, U, aux):
                arr[cut:, b] = np.nan
            CS[cut:, b] = -1
            for v in MON.values():
                v[cut:, b] = np.nan
        status = tuple(
            s if not note else f"{s}; {note}" for s, note in zip(self.status, self.notes)
        )
        return Trajectory(
            t=self.T[:N].copy(),
            x=Z.transpose(1, 0, 2),
            dxdt=FR.transpose(1, 0, 2),
            u=U.transpose(1, 0, 2),
            control_status=CS.T,
            aux=aux.transpose(1, 0, 2),
            monitors={k: v.T for k, v in MON.items()},
            status=status,
            stop_time=self.stop_time.copy(),
            n_steps=N - 1,
            n_rejected=n_rej,
            n_rhs_evals=self.n_evals,
            wall_time=wall,
            _x_tm=Z,
            _fr_tm=FR,
            _fl_tm=FL,
            _history=self.p.history,
        )


def integrate(
    problem: DDEProblem, t_final: float, settings: SolverSettings | None = None
) -> Trajectory:
    """Integrate eq. (1) in feature form from ``t = 0`` to ``t_final`` for the whole batch.

    See the module docstring for the method; :class:`SolverSettings` for the options.
    Raises :class:`~certify.errors.UsageError` for malformed problems or callbacks
    returning wrongly shaped arrays; numerical failure is never raised, it is reported
    per member in :attr:`Trajectory.status`.
    """
    if not isinstance(problem, DDEProblem):
        raise UsageError(f"problem must be a DDEProblem, got {type(problem).__name__}")
    t_final = _positive_finite("t_final", t_final)
    return _Run(problem, t_final, settings or SolverSettings()).run()
