"""Runge–Kutta tableaux of the delay integrator and their continuous extensions.

Classical RK4 (fixed step) and Dormand–Prince 5(4) (adaptive), as ``(c, A rows, b,
b_hat)``; the dense outputs give the solution inside the step being taken, which the
integral features over a window reaching into that step read.
"""

from __future__ import annotations

from collections.abc import Callable

from certify.numeric._floats import array_powers_are_pow
from certify.numeric.dde._problem import FloatArray

__all__ = ["DP5", "DP5_DENSE", "RK4", "dp5_dense", "rk4_dense"]

RK4 = (
    (0.0, 0.5, 0.5, 1.0),
    ((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
    (1 / 6, 1 / 3, 1 / 3, 1 / 6),
    None,
)
DP5 = (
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

DP5_DENSE = (
    -12715105075 / 11282082432,
    0.0,
    87487479700 / 32700410799,
    -10690763975 / 1880347072,
    701980252875 / 199316789632,
    -1453857185 / 822651844,
    69997945 / 29380423,
)


def rk4_dense(
    t0: float, h: float, z0: FloatArray, ks: list[FloatArray]
) -> Callable[[FloatArray], FloatArray]:
    """Third-order continuous extension of classical RK4 (Hairer–Nørsett–Wanner II.6)."""

    def dense(s: FloatArray) -> FloatArray:
        th = ((s - t0) / h)[:, None, None]
        b1 = th - 1.5 * th**2 + (2 / 3) * th**3
        b23 = th**2 - (2 / 3) * th**3
        b4 = -0.5 * th**2 + (2 / 3) * th**3
        return z0[None] + h * (b1 * ks[0][None] + b23 * (ks[1] + ks[2])[None] + b4 * ks[3][None])

    def floats(s: list[float]) -> list[list[float]]:
        """``dense(s)[:, 0, :]`` on Python floats, operation for operation (an array's
        ``th**2`` is ``th*th``, its ``th**3`` is ``pow``): batch member 0's values."""
        z, k0, k4 = z0[0].tolist(), ks[0][0].tolist(), ks[3][0].tolist()
        k23 = (ks[1][0] + ks[2][0]).tolist()
        rows = []
        for si in s:
            th = (si - t0) / h
            th2, th3 = th * th, th**3
            b1 = th - 1.5 * th2 + (2 / 3) * th3
            b23 = th2 - (2 / 3) * th3
            b4 = -0.5 * th2 + (2 / 3) * th3
            rows.append([zc + h * (b1 * c0 + b23 * c23 + b4 * c4)
                         for zc, c0, c23, c4 in zip(z, k0, k23, k4)])
        return rows

    if array_powers_are_pow():  # th**3 on an array is pow here, as on a float
        dense.floats = floats  # type: ignore[attr-defined]
    return dense


def dp5_dense(
    t0: float, h: float, z0: FloatArray, z1: FloatArray, ks: list[FloatArray], r5: FloatArray
) -> Callable[[FloatArray], FloatArray]:
    """Quartic dense output of Dormand–Prince 5(4) (dopri5 ``contd5``)."""
    r2 = z1 - z0
    r3 = h * ks[0] - r2
    r4 = r2 - h * ks[-1] - r3

    def dense(s: FloatArray) -> FloatArray:
        th = ((s - t0) / h)[:, None, None]
        th1 = 1 - th
        return z0[None] + th * (r2[None] + th1 * (r3[None] + th * (r4[None] + th1 * r5[None])))

    return dense

