"""The solution being computed: its stored nodes and the dense solution read from them.

A delayed value ``x(s)`` a stage needs is the exact history for ``s ≤ 0`` (with its
one-sided values at declared jumps), a stored node, the cubic Hermite piece of a stored
interval, or — inside the step being taken — that step's continuous extension.  Since
the step never exceeds the smallest delay, every value a stage reads is available: the
scheme is explicit (the method of steps).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from certify.errors import UsageError
from certify.numeric.dde._hermite import hermite
from certify.numeric.dde._problem import FloatArray, HistoryFn

__all__ = ["Solution"]


class Solution:
    """Node buffers of one integration (time-major ``(N, B, ·)``) and the values between them.

    ``N`` nodes are stored; the stepper writes them (``T``, ``Z``, the right and left
    derivatives ``FR``/``FL``, inputs ``U``, control status ``CS``, integral features
    ``AUX``, monitors ``MON``) and sets ``dense`` to the continuous extension of the step
    it has just taken while that step's end node is computed.
    """

    def __init__(self, history: HistoryFn, n: int, nz: int, m: int, k: int, tol: float,
                 jumps: FloatArray):
        self.history_fn = history
        self.n, self.nz, self.m, self.k = n, nz, m, k
        self.tol = tol
        self.jumps = jumps
        self.B = 0
        self._pcache: tuple = (None, -1, None)  # (s, N, x(s)) of the last interpolated point
        self.dense: Callable[[FloatArray], FloatArray] | None = None
        self.cap = 0
        self.N = 0  # number of stored nodes

    # ---------------------------------------------------------------- buffers
    def alloc(self, cap: int) -> None:
        """Room for ``cap`` nodes (the first call allocates, later calls grow)."""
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
            self.is_break = np.zeros(cap, dtype=bool)  # nodes where ẋ may jump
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
    def history(self, theta: FloatArray) -> FloatArray:
        """The initial histories ξ at ``theta`` ``(K,)``: ``(B, n, K)``, shape-checked."""
        out = np.asarray(self.history_fn(np.asarray(theta, dtype=float)), dtype=float)
        if out.ndim != 3 or out.shape[1] != self.n or out.shape[2] != theta.size:
            raise UsageError(
                f"history(theta) returned shape {out.shape}; expected (B, n={self.n}, "
                f"K={theta.size}) for theta of shape ({theta.size},)"
            )
        return out

    def history_sided(self, s: float, side: str) -> FloatArray:
        """ξ(s⁻) or ξ(s⁺) at a declared jump, ξ(s) elsewhere: ``(B, n)``."""
        if self.jumps.size and np.min(np.abs(self.jumps - s)) <= self.tol:
            j = float(self.jumps[np.argmin(np.abs(self.jumps - s))])
            if j == 0.0 and side != "left":
                return self.Z[0, :, : self.n]
            s = float(np.nextafter(j, -np.inf if side == "left" else np.inf))
        return self.history(np.array([s]))[:, :, 0]

    # ---------------------------------------------------------------- point values
    def extrap(self, s: FloatArray) -> FloatArray:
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
            return hermite(self.T, self.Z, self.FR, self.FL, j, s)
        return self.Z[n][None] + (s - tn)[:, None, None] * self.FR[n][None]

    def point(self, s: float, side: str, t: float, z: FloatArray) -> FloatArray:
        """x(s) seen from a stage at time t with state z: (B, n)."""
        tol = self.tol
        if s < -tol or (s <= tol and side == "left" and self.jumps.size and self.jumps[-1] == 0):
            return self.history_sided(min(s, 0.0), side)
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
        return self.extrap(np.array([s]))[0, :, : self.n]
