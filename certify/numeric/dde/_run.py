"""The run loop of the delay integrator: stages, nodes, checks, and :func:`integrate`.

A fixed-step RK4 run knows every delayed instant it reads from its grid (``LookupPlan``);
an adaptive Dormand–Prince run reads them pointwise from the :class:`Solution`.  Either
way continuous control is re-evaluated at every stage on the live buffer, while a
zero-order-hold input is held between its sample instants, which are nodes.

Nothing that fails is reported as success: a non-finite or too large state, a
non-finite input or monitored value ends that batch member with a status that says
what happened and when; its later samples are NaN.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from certify.errors import UsageError
from certify.numeric.dde._deferred import node_integrals
from certify.numeric.dde._grid import StepPlan, segment_grid
from certify.numeric.dde._lookup import LookupPlan
from certify.numeric.dde._problem import DDEProblem, FloatArray, SolverSettings, positive_finite
from certify.numeric.dde._quadrature import Quadrature
from certify.numeric.dde._solution import Solution
from certify.numeric.dde._tableaux import DP5, DP5_DENSE, dp5_dense, rk4_dense
from certify.numeric.dde._trajectory import Trajectory

__all__ = ["integrate"]


def _batch(v: Any, dtype: type, B: int) -> np.ndarray:
    """``v`` as a ``(B,)`` array of ``dtype`` (broadcast only when it is not one already)."""
    a = np.asarray(v, dtype=dtype)
    if a.shape == (B,):
        return a
    return np.full(B, a, dtype=dtype) if a.ndim == 0 else np.broadcast_to(a, (B,))


class _Run:
    """One call of :func:`integrate`: the stepper over a :class:`Solution`.

    ``DEFER_MAX_VALUES``: the most values a run keeps for deferred monitors and integral
    features (every node's delayed values and RK4 stages); beyond it they are computed node
    by node.

    It owns the right-hand side, the controller and the per-member status; the stored
    nodes and the values between them are the :class:`Solution`'s, the integral
    features the :class:`Quadrature`'s, the step and the nodes it must hit the
    :class:`StepPlan`'s.
    """

    DEFER_MAX_VALUES = 1 << 23

    def __init__(self, problem: DDEProblem, t_final: float, settings: SolverSettings):
        self.p = problem
        self.s = settings
        self.t_final = t_final
        p = problem
        self.n, self.m = int(p.n), int(p.m)
        self.delays = np.asarray(p.delays, dtype=float)
        self.augmented = settings.integral_method == "augmented" and bool(p.integrals)
        if self.augmented:
            bad = [s.name or i for i, s in enumerate(p.integrals) if not s.theta_free]
            if bad:
                raise UsageError(
                    f"integral_method='augmented' needs θ-free integrands, but integrals {bad} "
                    "are not marked theta_free=True: use integral_method='quadrature'"
                )
        self.k = len(p.integrals)
        self.nz = self.n + (self.k if self.augmented else 0)
        self.steps = StepPlan(p, t_final, settings, self.augmented)
        self.tol = self.steps.tol
        self.Ts = self.steps.Ts
        self.sol = Solution(p.history, self.n, self.nz, self.m, self.k, self.tol,
                            np.asarray(p.history_jumps, dtype=float))
        # (the quadrature's pieces follow the steps actually taken)
        self.quad = Quadrature(p, settings, self.sol, self.steps.h / settings.substeps)
        self.n_evals = 0
        self._plan: LookupPlan | None = None  # fixed-step RK4: delayed values in blocks
        # monitors (and, when nothing else reads them, the integral features) after the run
        self.defer = bool(p.deferred_monitor and p.monitor is not None and settings.method == "rk4")
        self.defer_aux = bool(self.defer and self.k and not self.augmented and not (
            p.integrals_in_rhs or p.integrals_in_control or p.integrals_in_stop))

    # ---------------------------------------------------------------- features & rhs
    def _features(
        self, t: float, z: FloatArray, side: str, need_aux: bool = True, event: int = -1
    ) -> tuple[FloatArray, FloatArray]:
        xd = None
        if event >= 0 and self._plan is not None:
            xd = self._plan.values(self.sol, event)
        if xd is None:
            point = self.sol.point
            xd = np.empty((self.delays.size, self.B, self.n))
            for i, d in enumerate(self.delays):
                xd[i] = point(t - d, side, t, z)
        if self.augmented:
            aux = z[:, self.n :]
        elif self.k and need_aux and not self.defer_aux:
            aux = self.quad.integrals(t, z)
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
        elif (self.k == 0 or self.defer_aux) and pl is not None and pl.e0 <= event < pl.e1:
            xd, aux = pl.buf[event - pl.e0], self.aux_nan  # (the planned fast path)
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
            dy = self.quad.leibniz(t, z, side)
            dz = np.concatenate([dx, dy], axis=1)
        else:
            dz = dx
        # stopped members are frozen, so their garbage never spreads warnings or NaN
        if self.any_dead:
            dz = np.where(self.dead[:, None], 0.0, dz)
        return dz, u, st, xd, aux

    # ---------------------------------------------------------------- nodes
    def _kill(self, mask: NDArray[np.bool_], t: float, why: str) -> None:
        new = mask & ~self.dead
        for b in np.nonzero(new)[0]:
            self.status[b] = why
            self.stop_time[b] = t
            self.stop_index[b] = self.sol.N - 1
        self.dead |= new
        self.any_dead = bool(self.dead.any())

    def _node(self, z: FloatArray, t: float, f_left: FloatArray | None) -> None:
        """Store node t with state z; compute its one-sided derivatives and checks."""
        sol = self.sol
        i = sol.N
        if i >= sol.cap:
            sol.alloc(max(16, 2 * sol.cap))
        # The node is written but not yet counted: while its derivatives are computed it
        # is a stage at t like any other (its last interval has no ẋ(t) yet), so the
        # integral features see [t_{i-1}, t] through the extrapolation, never through
        # the unset derivative slot.
        sol.T[i] = t
        sol.Z[i] = z
        if self.node_flags is not None:
            sample, jump = self.node_flags[i]
        else:
            sample, jump = self.steps.flags_at(t)
        jump = jump or i == 0
        # only where ẋ itself may jump is extrapolating the previous cubic wrong to first
        # order; across a propagated (higher-order) kink it stays better than Taylor
        sol.is_break[i] = jump
        feats = None
        if f_left is None and jump and i > 0:
            if not self.steps.near(self.steps.value_jumps, t):
                # only ẋ jumps here (a new sample of the held input): the delayed values and
                # integrals are the same from both sides, so both derivatives share them
                feats = self._features(t, z, "right", True, 3 * i)
            # evaluated before the right one: a sample node must see the old held input
            f_left = self._deriv(t, z, "left", feats=feats)[0]
        fr, u, st, xd, aux = self._deriv(t, z, "right", sample=sample, node=True, feats=feats,
                                         event=3 * i)
        sol.N += 1
        sol.FR[i] = fr
        sol.FL[i] = fr if (i == 0 or not jump) else f_left
        sol.U[i] = u
        sol.CS[i] = st
        if self.k and not self.defer_aux:
            sol.AUX[i] = aux
        x = z[:, : self.n]
        if self.m and not np.isfinite(u).all():
            bad_u = ~np.all(np.isfinite(u), axis=1)
            self._kill(bad_u, t, f"controller returned a non-finite input at t={t:.10g}")
        if self.defer:
            self.XD[i] = xd  # the monitor's delayed values, for the call after the run
        elif self.p.monitor is not None:
            self._record(i, t, self.p.monitor(t, x, xd, aux, u))
        if self.p.stop is not None:
            viol = _batch(self.p.stop(t, x, xd, aux, u), np.bool_, self.B)
            if not viol.any():
                pass
            elif self.s.stop_on_unsafe:
                prev = f" (safe at t={sol.T[i - 1]:.10g})" if i > 0 else ""
                self._kill(viol, t, f"unsafe at t={t:.10g}{prev}")
            else:
                for b in np.nonzero(viol & ~self.flagged_unsafe)[0]:
                    self.notes[b] = f"first unsafe at t={t:.10g}"
                self.flagged_unsafe |= viol

    def _record(self, i: int, t: float, mon, kill: bool = True) -> NDArray[np.bool_]:
        """Store node ``i``'s monitor values; ``kill``: stop the members with a non-finite
        one.  Returns which members had one."""
        sol = self.sol
        bad_any = np.zeros(self.B, dtype=bool)
        for name, val in mon.items():
            if isinstance(name, tuple):  # a block of len(name) monitors, (B, k)
                v = np.asarray(val, dtype=np.float64)
                if v.shape != (self.B, len(name)):
                    raise UsageError(f"monitor block of {len(name)} names returned shape "
                                     f"{v.shape}; expected {(self.B, len(name))}")
                if name not in sol.MON:
                    sol.MON[name] = np.full((sol.cap, self.B, len(name)), np.nan)
                sol.MON[name][i] = v
                if not np.isfinite(v).all():
                    bad = ~np.isfinite(v)
                    bad_any |= bad.any(axis=1)
                    if not kill:
                        continue
                    for k in np.unique(np.argmax(bad, axis=1)[bad.any(axis=1)]):
                        self._kill(bad.any(axis=1) & (np.argmax(bad, axis=1) == k), t,
                                   f"monitor {name[k]!r} is not finite at t={t:.10g}")
                continue
            v = _batch(val, np.float64, self.B)
            if name not in sol.MON:
                sol.MON[name] = np.full((sol.cap, self.B), np.nan)
            sol.MON[name][i] = v
            if not np.isfinite(v).all():  # (a per-name mask op was 30 % of a node)
                bad_any |= ~np.isfinite(v)
                if kill:
                    self._kill(~np.isfinite(v), t, f"monitor {name!r} is not finite at t={t:.10g}")
        return bad_any

    def _check_state(self, z_new: FloatArray, z_old: FloatArray, t: float) -> FloatArray:
        """Stop members whose new state is non-finite or too large; freeze them."""
        if not self.any_dead and np.abs(z_new).max(initial=0.0) <= self.s.max_norm:
            return z_new  # all finite (a NaN max fails the test) and none too large
        x = z_new[:, : self.n]
        finite = np.all(np.isfinite(z_new), axis=1)
        big = np.zeros(self.B, dtype=bool)
        big[finite] = np.max(np.abs(x[finite]), axis=1, initial=0.0) > self.s.max_norm
        # record the time *of the new node*, then store the last good state instead
        sol = self.sol
        sol.N += 1
        self._kill(~finite, t, f"non-finite state at t={t:.10g}")
        for b in np.nonzero(big & ~self.dead)[0]:
            self._kill(
                np.arange(self.B) == b,
                t,
                f"blow-up at t={t:.10g} (|x|∞={np.max(np.abs(x[b])):.3g} > "
                f"max_norm={self.s.max_norm:.3g})",
            )
        sol.N -= 1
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
        """Integrate the whole batch; the result as a :class:`Trajectory`."""
        t0 = time.perf_counter()
        sol = self.sol
        x0 = sol.history(np.array([0.0]))[:, :, 0]
        self.B = sol.B = x0.shape[0]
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
        self.quad.start(self.augmented)
        self.aux_empty = np.zeros((B, 0))

        if self.s.method == "rk4":
            # (before the grid is built: a tiny h would make it, or its step count, overflow)
            if not self.t_final / self.steps.h * self.s.substeps <= self.s.max_steps:
                raise UsageError(f"about {self.t_final / self.steps.h * self.s.substeps:.3g} steps exceed "
                                 f"max_steps={self.s.max_steps}: raise it or h")
            grid = segment_grid(self.steps.breaks, self.t_final, self.steps.h, self.s.substeps)
            if grid.size - 1 > self.s.max_steps:
                raise UsageError(
                    f"{grid.size - 1} steps exceed max_steps={self.s.max_steps}: raise it or h"
                )
            sol.alloc(grid.size)
            kept = grid.size * B * (self.delays.size * self.n + (3 * self.nz if self.defer_aux else 0))
            if kept > self.DEFER_MAX_VALUES:  # a large network: node by node, as it fits
                self.defer = self.defer_aux = False
            if self.defer:
                self.XD = np.empty((grid.size, self.delays.size, B, self.n))
            if self.defer_aux:
                self.KS = np.empty((grid.size, 3, B, self.nz))
            self._plan = self._make_plan(grid)
            self.node_flags = self.steps.node_flags(grid)
        else:
            self.node_flags = None
            sol.alloc(1024)

        z0 = x0
        if self.augmented:
            y0 = self.quad.integrals(0.0, x0, fine=True)
            z0 = np.concatenate([x0, y0], axis=1)
        with np.errstate(all="ignore"):
            self._check_state(z0, z0, 0.0)
            self._node(z0, 0.0, None)
            if self.s.method == "rk4":
                n_rej = self._run_fixed(grid)
            else:
                n_rej = self._run_adaptive()
            if self.defer and not self._deferred():
                # a monitor would have stopped a member: the run with monitors at every node
                again = dataclasses.replace(self.p, deferred_monitor=False)
                return _Run(again, self.t_final, self.s).run()
        return self._result(time.perf_counter() - t0, n_rej)

    def _deferred(self) -> bool:
        """The integral features (if deferred) and the monitors of every node, after the run;
        False if a monitor is not finite where its member was still running."""
        sol = self.sol
        N = sol.N
        if self.defer_aux:
            sol.AUX[:N] = node_integrals(self.quad, self.KS)
        n = self.n
        # a member stopped at node j: its monitors from j on were never checked by the run
        last = np.where(self.dead, self.stop_index, N - 1)
        for i in range(N):
            mon = self.p.monitor(float(sol.T[i]), sol.Z[i][:, :n], self.XD[i], sol.AUX[i],  # type: ignore[misc]
                                 sol.U[i])
            bad = self._record(i, float(sol.T[i]), mon, kill=False)
            if bad.any() and bool(np.any(bad & (i <= last))):
                return False
        return True

    def _make_plan(self, grid: FloatArray) -> LookupPlan | None:
        """The delayed values of a fixed-step run, planned (None: read pointwise)."""
        if self.delays.size and float(self.delays.min()) > 2 * self.tol:
            return LookupPlan(self.sol, self.delays, grid)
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
        if (self.k and not self.defer_aux) or plan is None or (self.m and self.Ts is not None):
            return general
        rhs, control = self.p.rhs, self.p.control
        m, aux = self.m, (self.aux_nan if self.k else self.aux_empty)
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
        """Classical RK4 on the grid (``RK4``'s tableau written out, same operations)."""
        sol = self.sol
        dense = self.k and not self.augmented
        stage = self._stage_fn()
        times = grid.tolist()  # Python floats: the same arithmetic, less overhead
        for i in range(grid.size - 1):
            if self.any_dead and self.dead.all():
                break
            t, t1 = times[i], times[i + 1]
            h = t1 - t
            z = sol.Z[i]
            k1 = sol.FR[i]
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
            if self.defer_aux:
                ks = self.KS[i]  # stages 2-4: the step's dense output, for node_integrals
                ks[0], ks[1], ks[2] = k2, k3, k4
            if dense:
                sol.dense = rk4_dense(t, h, z, [k1, k2, k3, k4])
            self._node(z1, t1, None)
            sol.dense = None
        return 0

    def _run_adaptive(self) -> int:
        """Dormand–Prince 5(4) with error control; the number of rejected steps."""
        sol = self.sol
        tab = DP5
        s = self.s
        h_cap = min(self.steps.h if s.h is not None else math.inf, self.steps.tau_min)
        h = min(h_cap, 1e-2)
        h_min = 1e-12 * max(1.0, self.t_final)
        stops = np.concatenate([self.steps.breaks, [self.t_final]])
        n_rej = 0
        steps = 0
        while sol.T[sol.N - 1] < self.t_final - self.tol and not self.dead.all():
            i = sol.N - 1
            t = sol.T[i]
            nxt = stops[np.searchsorted(stops, t + self.tol, side="right")]
            hh = min(h, h_cap, nxt - t)
            land = nxt - t - hh <= self.tol
            if land:
                hh = nxt - t
            z = sol.Z[i]
            ks = self._stages(tab, t, hh, z, sol.FR[i])
            z1 = z + hh * sum(bi * ki for bi, ki in zip(tab[2], ks) if bi != 0.0)
            est = hh * sum((bi - ei) * ki for bi, ei, ki in zip(tab[2], tab[3], ks))
            scale = s.atol + s.rtol * np.maximum(np.abs(z), np.abs(z1))
            # The history is read back through the cubic Hermite interpolant, whose error
            # the step estimate does not see.  Dormand–Prince's quartic dense output
            # differs from that cubic by θ²(1−θ)²·r5 (Hairer–Nørsett–Wanner, dopri5
            # `contd5`), largest at θ=½: control it like the step error.
            r5 = hh * sum(di * ki for di, ki in zip(DP5_DENSE, ks) if di != 0.0)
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
                sol.dense = dp5_dense(t, hh, z, z1, ks, r5)
            # Dormand–Prince is FSAL: its last stage is ẋ(t1⁻) at the new node
            self._node(z1, t1, ks[-1])
            sol.dense = None
            fac = 5.0 if err == 0 else min(5.0, max(0.2, 0.9 * err ** -0.2))
            h = (h if land and hh < h else hh) * fac
        return n_rej

    def _result(self, wall: float, n_rej: int) -> Trajectory:
        sol = self.sol
        N = sol.N
        n = self.n
        # time-major results; the public (B, N, ·) arrays are transposed views of them
        Z = sol.Z[:N, :, :n].copy()
        FR = sol.FR[:N, :, :n].copy()
        FL = sol.FL[:N, :, :n].copy()
        U, CS = sol.U[:N].copy(), sol.CS[:N].copy()
        aux = sol.Z[:N, :, n:].copy() if self.augmented else sol.AUX[:N].copy()
        MON: dict[str, FloatArray] = {}
        for k, v in sol.MON.items():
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
            t=sol.T[:N].copy(),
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
            h=float(self.steps.h) / self.s.substeps,
            _x_tm=Z,
            _fr_tm=FR,
            _fl_tm=FL,
            _history=self.p.history,
        )


def integrate(
    problem: DDEProblem, t_final: float, settings: SolverSettings | None = None
) -> Trajectory:
    """Integrate eq. (1) in feature form from ``t = 0`` to ``t_final`` for the whole batch.

    See :mod:`certify.numeric.dde` for the method; :class:`SolverSettings` for the options.
    Raises :class:`~certify.errors.UsageError` for malformed problems or callbacks
    returning wrongly shaped arrays; numerical failure is never raised, it is reported
    per member in :attr:`Trajectory.status`.
    """
    if not isinstance(problem, DDEProblem):
        raise UsageError(f"problem must be a DDEProblem, got {type(problem).__name__}")
    t_final = positive_finite("t_final", t_final)
    return _Run(problem, t_final, settings or SolverSettings()).run()
