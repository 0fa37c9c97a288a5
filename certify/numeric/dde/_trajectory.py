"""The result of a delay integration: the stored nodes and the dense solution between them."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from certify.errors import UsageError
from certify.numeric.dde._hermite import hermite
from certify.numeric.dde._problem import FloatArray, HistoryFn

__all__ = ["Trajectory"]



@dataclass(frozen=True)
class Trajectory:
    """The result of :func:`integrate`, for a batch of ``B`` histories on ``N`` nodes.

    ``x``/``dxdt`` ``(B, N, n)`` (``dxdt`` is the right derivative at each node),
    ``u`` ``(B, N, m)`` (the input applied from that node on), ``control_status``
    ``(B, N)``, ``aux`` ``(B, N, k)`` the integral features, ``monitors`` name →
    ``(B, N)``.  Samples after a member stopped are NaN (status −1).  ``status[b]`` is
    ``"ok"`` or says what stopped member ``b`` and when; ``stop_time[b]`` is that time
    (NaN if ok); ``h`` the step.  Call :meth:`at` for the dense (Hermite) solution.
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
    #: the fixed step (rk4) or the largest step allowed (adaptive) the run used
    h: float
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
                vals = hermite(self.t, self._x_tm, self._fr_tm, self._fl_tm, j[sl], s[sl])
                out[:, :, ip[sl]] = vals.transpose(1, 2, 0)
            # a member that stopped has no solution after its stop time
            for b in np.nonzero(np.isfinite(self.stop_time))[0]:
                out[b, :, ip[s > self.stop_time[b]]] = np.nan
        return out


