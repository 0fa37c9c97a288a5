"""Known answers for the Gauss–Newton projection and the 40-digit Newton refinement.

For affine constraints ``A x = b`` the minimum-norm Gauss–Newton step lands in one step on
the orthogonal projection ``x − Aᵀ(AAᵀ)⁻¹(Ax − b)``; with parallel rows (rank-deficient
``A``) the step must use the pseudo-inverse and still reach the set.  These pin the
closed-form two-constraint path of :func:`certify.search.project.project` and the SVD
fallback of :func:`certify.conditions.reeval._min_norm_step`.
"""

from __future__ import annotations

import mpmath
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from certify.conditions.reeval import _min_norm_step
from certify.model.loader import load_model
from certify.numeric.history import sample_histories
from certify.search.project import Constraint, project

ROBOTS = load_model("models/robots.toml")
PX, PY, TH = (ROBOTS.features.states[s] for s in ("px1", "py1", "th1"))
COLS = [ROBOTS.states.index(s) for s in ("px1", "py1", "th1")]

coef = st.floats(-3, 3, allow_nan=False).filter(lambda v: abs(v) > 0.1)


@settings(max_examples=30, deadline=None)
@given(a=st.tuples(coef, coef, coef), b=st.tuples(coef, coef, coef), rhs=st.tuples(coef, coef),
       seed=st.integers(0, 2**16))
def test_two_affine_constraints_project_orthogonally(a, b, rhs, seed):
    A = np.array([a, b])
    if abs(np.linalg.det(A @ A.T)) < 1e-3 * np.abs(A @ A.T).max() ** 2:
        return  # nearly parallel rows: the rank-deficient test below covers them
    exprs = [sum(c * s for c, s in zip(row, (PX, PY, TH))) - r for row, r in zip(A, rhs)]
    h = sample_histories(ROBOTS, 64, np.random.default_rng(seed))
    pr = project(ROBOTS, Constraint.build(ROBOTS, exprs), h)
    assert pr.converged.all()
    x0 = h.value_at(0.0)[:, COLS]
    want = x0 - (A.T @ np.linalg.solve(A @ A.T, (x0 @ A.T - np.array(rhs)).T)).T
    np.testing.assert_allclose(pr.history.value_at(0.0)[:, COLS], want, atol=1e-10)
    # the other states are not moved
    others = [j for j in range(len(ROBOTS.states)) if j not in COLS]
    np.testing.assert_array_equal(pr.history.value_at(0.0)[:, others], h.value_at(0.0)[:, others])


def test_parallel_constraints_use_the_pseudo_inverse():
    h = sample_histories(ROBOTS, 32, np.random.default_rng(3))
    pr = project(ROBOTS, Constraint.build(ROBOTS, [PX - 1, 2 * PX - 2]), h)
    assert pr.converged.all()
    x = pr.history.value_at(0.0)
    np.testing.assert_allclose(x[:, COLS[0]], 1.0, atol=1e-12)
    np.testing.assert_array_equal(x[:, COLS[1:]], h.value_at(0.0)[:, COLS[1:]])


@pytest.mark.parametrize("J, c, step", [
    ([[1, 0], [2, 0]], [1, 2], [1, 0]),          # rank 1: JJᵀ singular
    ([[1, 0], [0, 2]], [1, 2], [1, 1]),          # full rank: Jᵀ(JJᵀ)⁻¹c
    ([[1, 1, 0], [1, 1, 0], [0, 0, 0]], [2, 2, 0], [1, 1, 0]),  # rank 1 with a zero row
])
def test_min_norm_step_at_40_digits(J, c, step):
    with mpmath.workdps(40):
        s = _min_norm_step(mpmath.matrix(J), mpmath.matrix(c), 40)
        assert s is not None
        assert max(abs(s[k] - step[k]) for k in range(len(step))) < mpmath.mpf(10) ** -30


def test_min_norm_step_of_a_zero_jacobian_is_none():
    with mpmath.workdps(40):
        assert _min_norm_step(mpmath.matrix([[0, 0]]), mpmath.matrix([1]), 40) is None


def test_features_of_an_empty_batch():
    # a projection or a domain filter can leave no history; integrals of none are none
    from certify.numeric.history import evaluate_features

    h = sample_histories(ROBOTS, 4, np.random.default_rng(0))[:0]
    syms = list(ROBOTS.features.symbols())
    assert evaluate_features(ROBOTS, h, syms).shape == (len(syms), 0)
