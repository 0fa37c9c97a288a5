"""The benchmark's hand-written robot dynamics (benchmarks/_robots_reference.py).

The benchmark compares solvers on these dynamics, so they are checked here against
eq. (18) and the inverse-input-map feedback written out robot by robot in plain
floats, the most literal form there is.  Also: the batch axis never mixes members,
and the inputs are not modified.
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "benchmarks"))
import _robots_reference as R


def _literal(r: R.Robots, x: list[float], xd: list[float]) -> tuple[list[float], list[float]]:
    """(u, ẋ) of one member, robot by robot: u = Jᵀ R(θ)ᵀ (−K e) / ρ_w, ẋ = f + R(θ) J⁻ᵀ ρ_w u."""
    J, Jit = R.J.tolist(), R.J_INV_T.tolist()
    u_all, dx_all = [], []
    for i in range(r.p):
        px, py, th = x[3 * i : 3 * i + 3]
        fx = fy = 0.0
        for j in range(r.p):
            if j == i:
                continue
            qx, qy = xd[3 * j], xd[3 * j + 1]
            w = r.k / (math.sqrt((px - qx) ** 2 + (py - qy) ** 2) + r.eps)
            fx += w * (px - qx)
            fy += w * (py - qy)
        e = [px - r.targets[i, 0], py - r.targets[i, 1], th]
        w3 = [-r.gain * ei for ei in e]
        c, s = math.cos(th), math.sin(th)
        rt = [c * w3[0] + s * w3[1], -s * w3[0] + c * w3[1], w3[2]]
        u = [sum(J[k][m] * rt[k] for k in range(3)) / R.RHO_W for m in range(3)]
        v = [R.RHO_W * sum(Jit[m][k] * u[k] for k in range(3)) for m in range(3)]
        u_all += u
        dx_all += [fx + c * v[0] - s * v[1], fy + s * v[0] + c * v[1], v[2]]
    return u_all, dx_all


@pytest.mark.parametrize("p", [2, 4, 7])
@pytest.mark.parametrize("B", [1, 3])
def test_vectorised_dynamics_equal_the_literal_formulas(p, B):
    r = R.Robots(p=p)
    rng = np.random.default_rng(10 * p + B)
    x = rng.normal(scale=2.0, size=(B, r.n))
    xd = x + rng.normal(scale=0.3, size=(B, r.n))
    x_in, xd_in = x.copy(), xd.copy()
    u = R.feedback_flat(r, x)
    dx_open = R.open_loop_flat(r, x, xd, u)
    dx = R.closed_loop(r, x, xd)
    assert np.array_equal(x, x_in) and np.array_equal(xd, xd_in)  # inputs untouched
    assert u.shape == dx.shape == (B, r.n)
    for b in range(B):
        u_lit, dx_lit = _literal(r, x[b].tolist(), xd[b].tolist())
        scale_u = max(1.0, max(abs(a) for a in u_lit))
        np.testing.assert_allclose(u[b], u_lit, rtol=0, atol=1e-14 * scale_u)
        np.testing.assert_allclose(dx[b], dx_lit, rtol=0, atol=1e-13)
        np.testing.assert_allclose(dx_open[b], dx_lit, rtol=0, atol=1e-13)
    # the structured pieces agree with the flat ones
    X, Xd = x.reshape(B, p, 3), xd.reshape(B, p, 3)
    f = R.coupling(r, X, Xd)
    assert np.all(f[..., 2] == 0.0)
    np.testing.assert_allclose(
        f + R.input_apply(X[..., 2], u.reshape(B, p, 3)), dx.reshape(B, p, 3), rtol=0, atol=1e-15
    )


def test_batch_members_do_not_mix():
    r = R.Robots(p=4)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5, r.n))
    xd = rng.normal(size=(5, r.n))
    whole = R.closed_loop(r, x, xd)
    for b in range(5):
        assert np.array_equal(R.closed_loop(r, x[b : b + 1], xd[b : b + 1])[0], whole[b])


def test_row_dot_fallback_for_numpy_1():
    """Without ``np.vecdot`` (numpy < 2) the coupling's row-wise dot is an einsum: same values."""
    rng = np.random.default_rng(1)
    w = rng.random((3, 5, 5))
    D = rng.normal(size=(3, 5, 5)) + 1j * rng.normal(size=(3, 5, 5))
    expected = (w * D).sum(axis=2)
    np.testing.assert_allclose(R._rowdot_einsum(w, D), expected, rtol=1e-14)
    np.testing.assert_allclose(R._rowdot(w, D), expected, rtol=1e-14)
