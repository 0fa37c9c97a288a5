"""Where numpy's float64 arithmetic and Python's float arithmetic give the same bits.

The one-history fast paths run generated code on Python floats and claim numpy's
numbers.  ``+ − × ÷`` and ``sqrt`` are IEEE correctly rounded on both sides; a power is
not: a Python float's ``**`` is the platform's ``pow``, and so is numpy's on a scalar and
(apart from its fast paths ``v**2 = v*v``, ``v**-1 = 1/v``) on an array — unless numpy
was built with a SIMD power of its own.  The probe here says which.
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["array_powers_are_pow"]


@functools.cache
def array_powers_are_pow() -> bool:
    """Whether numpy's float64 array ``v**k`` (integer ``k`` other than its fast paths 2 and
    −1) gives ``pow``'s bits here, as a Python float's ``**`` does (a probe over 12 decades;
    a SIMD library's power need not)."""
    rng = np.random.default_rng(0)
    v = np.concatenate([rng.standard_normal(3000) * 10.0 ** rng.uniform(-6, 6, 3000),
                        np.linspace(-3.0, 3.0, 601)])
    vl = v.tolist()
    with np.errstate(all="ignore"):
        for k in (3, 4, 5, 6, 7, -2, -3, -4):
            want = (v**k).tolist()
            for x, w in zip(vl, want):
                try:
                    got = x**k
                except (ArithmeticError, ValueError):
                    continue
                if not (got == w or (math.isnan(got) and math.isnan(w))):
                    return False
    return True
