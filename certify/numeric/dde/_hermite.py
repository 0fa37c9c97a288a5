"""Cubic Hermite interpolation of stored nodes and their one-sided derivatives.

Delayed values are read from this interpolant of the nodes and their *exact*
derivatives (``ẋ`` evaluated at every node): O(h⁴) like RK4 itself, where linear
interpolation would make the method second-order.  Arrays are time-major
``(N, B, n)``: a node is one contiguous block.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from certify.numeric.dde._problem import FloatArray

__all__ = ["hermite", "hermite_apply", "hermite_weights"]


def hermite(
    T: FloatArray, X: FloatArray, FR: FloatArray, FL: FloatArray, j: NDArray, s: FloatArray
) -> FloatArray:
    """Cubic Hermite on intervals ``[T[j], T[j+1]]`` at times ``s``: ``(K, B, n)``.

    Arrays are time-major ``(N, B, n)``.

    Uses the right derivative at the left end and the left derivative at the right
    end, so a jump of ẋ at a node never leaks into the neighbouring piece.
    """
    return hermite_apply(X, FR, FL, j, hermite_weights(T, j, s))


def hermite_weights(T: FloatArray, j: NDArray, s: FloatArray) -> tuple[FloatArray, ...]:
    """The four basis weights ``(K, 1, 1)`` of :func:`hermite` (derivative ones × dt)."""
    dt = T[j + 1] - T[j]
    r = (s - T[j]) / dt
    r2 = r * r
    r3 = r2 * r
    h00 = (2 * r3 - 3 * r2 + 1)[:, None, None]
    h10 = ((r3 - 2 * r2 + r) * dt)[:, None, None]
    h01 = (-2 * r3 + 3 * r2)[:, None, None]
    h11 = ((r3 - r2) * dt)[:, None, None]
    return h00, h10, h01, h11


def hermite_apply(
    X: FloatArray, FR: FloatArray, FL: FloatArray, j: NDArray, w: tuple[FloatArray, ...]
) -> FloatArray:
    """:func:`hermite` with its weights ``w`` from :func:`hermite_weights` already computed."""
    h00, h10, h01, h11 = w
    out = np.take(X, j, axis=0)  # a new array: accumulate in place (one temporary per term)
    out *= h00
    out += h10 * FR[j]
    out += h01 * X[j + 1]
    out += h11 * FL[j + 1]
    return out


