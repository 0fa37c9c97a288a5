"""Tests of the QP safety filter of eq. (11) (certify.control.qp).

Known answers (closed-form projections), KKT conditions checked independently of any
solver, agreement of the DAQP fast path with cvxpy+Clarabel at tight tolerances on
hypothesis-generated problems, infeasible problems and each fallback policy, planted
solver defects (a lying or sloppy solver must never yield status "optimal").
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from certify.control.qp import (
    KKTResiduals,
    QPResult,
    QPSettings,
    SafetyFilter,
    StatusLog,
    kkt_residuals,
)
from certify.control.qp._settings import APPLIED, STATUSES
from certify.errors import UsageError

KKT_TOL = 1e-8
HYP = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# --------------------------------------------------------------------------- helpers


def make_problem(seed: int, m: int, k: int, box: bool, n_tight: int, dup: bool):
    """A feasible problem: b = A u0 + slack with u0 in the box (some slacks exactly 0)."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(k, m)) * rng.choice([0.1, 1.0, 10.0], size=(k, 1))
    if box:
        lo, hi = -rng.uniform(0.5, 3.0, m), rng.uniform(0.5, 3.0, m)
        u0 = rng.uniform(lo, hi)
    else:
        lo, hi = np.full(m, -np.inf), np.full(m, np.inf)
        u0 = rng.normal(size=m)
    slack = rng.exponential(1.0, size=k)
    slack[: min(n_tight, k)] = 0.0
    b = A @ u0 + slack
    if dup and k >= 2:  # a parallel, identically scaled copy of row 0
        c = rng.uniform(0.5, 2.0)
        A[1], b[1] = c * A[0], c * b[0]
    u_nom = u0 + 3.0 * rng.normal(size=m)
    return u_nom, A, b, lo, hi


problems = st.tuples(
    st.integers(0, 2**32 - 1),  # seed
    st.integers(1, 4),  # m
    st.integers(1, 8),  # k
    st.booleans(),  # box
    st.integers(0, 3),  # tight rows
    st.booleans(),  # duplicate rows
)


def kkt(res: QPResult, u_nom, A, b, lo, hi) -> KKTResiduals:
    return kkt_residuals(u_nom, A, b, res.u, res.multipliers, res.box_multipliers, lo, hi)


# --------------------------------------------------------------------------- settings


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"solver": "gurobi"}, "solver='gurobi'"),
        ({"on_infeasible": "relax"}, "on_infeasible='relax'"),
        ({"feas_tol": 0.0}, "feas_tol=0.0"),
        ({"feas_tol": float("nan")}, "feas_tol=nan"),
        ({"feas_tol": 1e-2}, "feas_tol=0.01"),
        ({"max_iter": 0}, "max_iter=0"),
        ({"max_iter": 2.5}, "max_iter=2.5"),
        ({"solver_options": {1: 2}}, "solver_options="),
    ],
)
def test_settings_reject_bad_values_and_echo_them(kwargs, fragment):
    with pytest.raises(UsageError, match=fragment.replace("(", r"\(")) as info:
        QPSettings(**kwargs)
    assert isinstance(info.value, ValueError)


def test_settings_are_immutable_and_auto_means_daqp():
    s = QPSettings()
    assert s.resolved_solver == "daqp"
    with pytest.raises(AttributeError):
        s.solver = "osqp"  # type: ignore[misc]
    with pytest.raises(TypeError):
        s.solver_options["x"] = 1  # type: ignore[index]


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        ((0, 2), "m=0"),
        ((2, -1), "k=-1"),
        ((True, 1), "m=True"),
    ],
)
def test_filter_rejects_bad_sizes(args, fragment):
    with pytest.raises(UsageError, match=fragment):
        SafetyFilter(*args)


def test_filter_rejects_empty_or_nan_box():
    with pytest.raises(UsageError, match="empty"):
        SafetyFilter(2, 1, lower=[0, 1], upper=[1, 0])
    with pytest.raises(UsageError, match="NaN"):
        SafetyFilter(2, 1, lower=[0, np.nan])
    with pytest.raises(UsageError, match="shape"):
        SafetyFilter(2, 1, lower=[0, 0, 0])


def test_wrong_shapes_are_usage_errors():
    f = SafetyFilter(3, 2)
    with pytest.raises(UsageError, match="expected"):
        f.solve(np.zeros(3), np.zeros((3, 2)), np.zeros(2))
    with pytest.raises(UsageError, match="u_prev"):
        f.solve(np.zeros(3), np.zeros((2, 3)), np.zeros(2), u_prev=np.zeros(2))


# --------------------------------------------------------------------------- known answers


@pytest.mark.parametrize("solver", ["daqp", "clarabel"])
def test_single_half_space_is_the_euclidean_projection(solver):
    # min ‖u − u_nom‖² s.t. a·u ≤ b has u = u_nom − max(0, a·u_nom − b)/‖a‖² · a.
    a, b = np.array([1.0, 2.0, -2.0]), np.array([0.5])
    u_nom = np.array([3.0, 1.0, 0.0])
    expected = u_nom - (a @ u_nom - b[0]) / (a @ a) * a
    lam = 2.0 * (a @ u_nom - b[0]) / (a @ a)  # from 2(u − u_nom) + λ a = 0
    res = SafetyFilter(3, 1, settings=QPSettings(solver=solver)).solve(u_nom, a[None], b)
    assert res.status == "optimal" and res.applied == "qp"
    np.testing.assert_allclose(res.u, expected, atol=1e-9)
    np.testing.assert_allclose(res.multipliers, [lam], atol=1e-8)


def test_inactive_constraint_returns_nominal_with_zero_multiplier():
    f = SafetyFilter(2, 1, lower=-5, upper=5)
    res = f.solve([1.0, 1.0], [[1.0, 0.0]], [2.0])
    assert res.status == "optimal"
    np.testing.assert_array_equal(res.u, [1.0, 1.0])
    assert res.multipliers[0] == 0.0 and res.violation == 0.0


def test_nominal_exactly_on_the_boundary_is_kept():
    # Equality-tight: a·u_nom = b.  The solution is u_nom itself, λ = 0.
    u_nom = np.array([0.3, -0.7])
    a = np.array([[2.0, 1.0]])
    res = SafetyFilter(2, 1).solve(u_nom, a, a @ u_nom)
    assert res.status == "optimal"
    np.testing.assert_allclose(res.u, u_nom, atol=1e-12)
    assert abs(res.multipliers[0]) <= 1e-12


def test_box_only_is_clipping():
    f = SafetyFilter(3, 0, lower=[-1, -1, 0], upper=[1, 1, 2])
    u_nom = np.array([3.0, -0.5, -4.0])
    res = f.solve(u_nom, np.zeros((0, 3)), np.zeros(0))
    np.testing.assert_array_equal(res.u, [1.0, -0.5, 0.0])
    assert res.status == "optimal"
    assert kkt(res, u_nom, np.zeros((0, 3)), np.zeros(0), f.lower, f.upper).worst == 0.0


def test_box_corner_known_answer():
    # u_nom far outside a box with one diagonal cut: solution at a vertex.
    f = SafetyFilter(2, 1, lower=-1, upper=1)
    res = f.solve([5.0, 5.0], [[1.0, 1.0]], [1.5])
    np.testing.assert_allclose(res.u, [0.75, 0.75], atol=1e-12)
    # u1 at its upper bound, the cut active: 2(0.5 − 2) + λ = 0, 2(1 − 5) + λ + ν1 = 0
    res = f.solve([5.0, 2.0], [[1.0, 1.0]], [1.5])
    np.testing.assert_allclose(res.u, [1.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(res.multipliers, [3.0], atol=1e-12)
    np.testing.assert_allclose(res.box_multipliers, [5.0, 0.0], atol=1e-12)


def test_duplicate_and_parallel_rows():
    u_nom = np.array([2.0, 2.0])
    a = np.array([1.0, 1.0])
    # same half-space three times (two rescaled) plus a looser parallel one
    A = np.array([a, a, 2 * a, a])
    b = np.array([1.0, 1.0, 2.0, 3.0])
    for solver in ("daqp", "clarabel"):
        res = SafetyFilter(2, 4, settings=QPSettings(solver=solver)).solve(u_nom, A, b)
        assert res.status == "optimal"
        np.testing.assert_allclose(res.u, [0.5, 0.5], atol=1e-9)
        assert kkt(res, u_nom, A, b, None, None).worst <= KKT_TOL


def test_zero_rows():
    f = SafetyFilter(2, 2, lower=-1, upper=1)
    # 0·u ≤ 0.3 is trivially satisfied
    res = f.solve([0.5, 0.5], [[0.0, 0.0], [1.0, 0.0]], [0.3, 0.2])
    assert res.status == "optimal"
    np.testing.assert_allclose(res.u, [0.2, 0.5], atol=1e-12)
    # 0·u ≤ −0.3 cannot hold: infeasible, violation at least 0.3 whatever u is
    res = f.solve([0.5, 0.5], [[0.0, 0.0], [1.0, 0.0]], [-0.3, 0.2])
    assert res.status == "infeasible" and res.applied == "least-violation"
    assert res.violation == pytest.approx(0.3, abs=1e-12)
    assert np.isfinite(res.u).all() and res.u[0] <= 0.2 + 1e-12


# --------------------------------------------------------------------------- properties


@HYP
@given(problems)
def test_daqp_solution_satisfies_kkt(p):
    u_nom, A, b, lo, hi = make_problem(*p)
    f = SafetyFilter(A.shape[1], A.shape[0], lower=lo, upper=hi)
    res = f.solve(u_nom, A, b)
    assert res.status == "optimal", res
    r = kkt(res, u_nom, A, b, lo, hi)
    assert r.primal <= KKT_TOL
    assert r.dual <= KKT_TOL
    assert r.complementarity <= KKT_TOL * max(1.0, float(np.abs(b).max()))
    assert r.stationarity <= KKT_TOL * max(1.0, float(np.abs(A).max()))
    assert lo.size == res.u.size and np.all(res.u >= lo) and np.all(res.u <= hi)


@HYP
@given(problems)
def test_daqp_agrees_with_tight_clarabel(p):
    u_nom, A, b, lo, hi = make_problem(*p)
    m, k = A.shape[1], A.shape[0]
    fast = SafetyFilter(m, k, lo, hi).solve(u_nom, A, b)
    ref = SafetyFilter(m, k, lo, hi, QPSettings(solver="clarabel")).solve(u_nom, A, b)
    assert fast.status == ref.status == "optimal"
    # The minimiser is unique (strictly convex objective): compare u, not multipliers,
    # which are not unique with duplicate rows.
    scale = max(1.0, float(np.abs(fast.u).max()))
    assert np.max(np.abs(fast.u - ref.u)) <= 1e-8 * scale


def make_infeasible(seed: int, m: int, k: int, box: bool):
    """Planted contradiction: a·u ≤ −1 and −a·u ≤ −1, plus random feasible rows."""
    u_nom, A, b, lo, hi = make_problem(seed, m, max(k, 2), box, 0, False)
    rng = np.random.default_rng(seed + 1)
    a = rng.normal(size=m)
    A[0], A[1], b[0], b[1] = a, -a, -1.0, -1.0
    return u_nom, A, b, lo, hi


@HYP
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 4),
    st.integers(2, 7),
    st.booleans(),
    st.sampled_from(["hold", "nominal", "least-violation"]),
)
def test_infeasible_returns_status_and_configured_fallback(seed, m, k, box, policy):
    u_nom, A, b, lo, hi = make_infeasible(seed, m, k, box)
    f = SafetyFilter(m, A.shape[0], lo, hi, QPSettings(on_infeasible=policy))
    u_prev = np.clip(np.random.default_rng(seed).normal(size=m), lo, hi)
    res = f.solve(u_nom, A, b, u_prev=u_prev)
    assert res.status == "infeasible" and res.applied == policy
    assert np.isfinite(res.u).all() and np.all(res.u >= lo) and np.all(res.u <= hi)
    assert np.isnan(res.multipliers).all()  # no QP solution, hence no multipliers
    measured = max(0.0, float(np.max(A @ res.u - b)))
    assert res.violation == measured and res.violation >= 1.0 - 1e-9
    if policy == "hold":
        np.testing.assert_array_equal(res.u, u_prev)
    elif policy == "nominal":
        np.testing.assert_array_equal(res.u, np.clip(u_nom, lo, hi))
    else:
        # least: no worse than random inputs from the box (or around u_nom)
        rng = np.random.default_rng(seed + 2)
        lo_s = np.where(np.isfinite(lo), lo, -10.0)
        hi_s = np.where(np.isfinite(hi), hi, 10.0)
        cand = rng.uniform(lo_s, hi_s, size=(200, m))
        worst_cand = np.max(cand @ A.T - b, axis=1)
        assert res.violation <= worst_cand.min() + 1e-9


def test_least_violation_known_answer():
    # u1 ≤ −0.5 and u1 ≥ 0.5 conflict: t* = 0.5 at u1 = 0, and those two rows bind.
    # Lexicographically, the remaining rows (u2, u3 ≤ 1, u1 + u2 + u3 ≤ 1) can all be
    # met, so they are not relaxed: the projection of u_nom = (1, 1, 1) onto them is
    # u2 = u3 = 0.5.  (Min-max alone would relax the sum row to 1.5: u2 = u3 = 0.75.)
    A = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]])
    b = np.array([-0.5, -0.5, 1, 1, 1])
    for solver in ("daqp", "clarabel", "osqp", "scs"):
        f = SafetyFilter(3, 5, -1, 1, QPSettings(solver=solver))
        res = f.solve(np.ones(3), A, b)
        assert res.status == "infeasible", solver
        np.testing.assert_allclose(res.u, [0.0, 0.5, 0.5], atol=1e-6)
        assert res.violation == pytest.approx(0.5, abs=1e-6)
        r = A @ res.u - b
        assert np.all(r[2:] <= 1e-6)  # the satisfiable rows are met


def test_infeasibility_certificate_is_checked_independently():
    # u1 ≤ −2 with the box [−1, 1]: y = (1,) gives min over the box of u1 + 2 = 1.
    f = SafetyFilter(2, 1, lower=-1, upper=1)
    A, b = np.array([[1.0, 0.0]]), np.array([-2.0])
    assert f._infeasibility_bound(A, b, np.array([1.0])) == pytest.approx(1.0)
    assert f._infeasibility_bound(A, b, np.array([0.0])) == -np.inf
    # without a box in u1 the same weights prove nothing
    g = SafetyFilter(2, 1)
    assert g._infeasibility_bound(A, b, np.array([1.0])) == -np.inf


def test_box_makes_it_infeasible():
    f = SafetyFilter(2, 1, lower=-1, upper=1)
    res = f.solve([0.0, 0.0], [[1.0, 0.0]], [-2.0])  # u1 ≤ −2 outside the box
    assert res.status == "infeasible"
    np.testing.assert_allclose(res.u, [-1.0, 0.0], atol=1e-12)
    assert res.violation == pytest.approx(1.0)


def test_hold_without_u_prev_holds_zero_clipped_into_the_box():
    f = SafetyFilter(2, 1, lower=[0.5, -1], upper=[1, 1], settings=QPSettings(on_infeasible="hold"))
    res = f.solve([0.0, 0.0], [[1.0, 0.0]], [-2.0])
    assert res.status == "infeasible" and res.applied == "hold"
    np.testing.assert_array_equal(res.u, [0.5, 0.0])


@pytest.mark.parametrize("where", ["u_nom", "A", "b"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("batch", [False, True])
def test_non_finite_data_raises_never_passes(where, bad, batch):
    u_nom, A, b, lo, hi = make_problem(3, 3, 4, True, 0, False)
    data = {"u_nom": u_nom.copy(), "A": A.copy(), "b": b.copy()}
    data[where].flat[1] = bad
    f = SafetyFilter(3, 4, lo, hi)
    with pytest.raises(UsageError, match=f"{where} is not finite"):
        if batch:
            f.solve_batch(data["u_nom"][None], data["A"][None], data["b"][None])
        else:
            f.solve(data["u_nom"], data["A"], data["b"])
    assert len(f.log) == 0  # nothing was recorded as a call


def test_non_finite_u_prev_raises():
    f = SafetyFilter(2, 1)
    with pytest.raises(UsageError, match="u_prev"):
        f.solve([0.0, 0.0], [[1.0, 0.0]], [1.0], u_prev=[np.nan, 0.0])


def _mixed_batch(seed: int, m: int, k: int, box: bool):
    """Six problems, about 30 % infeasible, sharing the filter's box: ``(u_nom, A, b, lo, hi)``."""
    rng = np.random.default_rng(seed)
    probs = [
        make_infeasible(seed + i, m, k, box)
        if rng.random() < 0.3
        else make_problem(seed + i, m, k, box, i % 3, i % 2 == 0)
        for i in range(6)
    ]
    return (np.array([p[0] for p in probs]), np.array([p[1] for p in probs]),
            np.array([p[2] for p in probs]), probs[0][3], probs[0][4])


@HYP
@given(st.integers(0, 2**32 - 1), st.integers(1, 4), st.integers(2, 6), st.booleans())
def test_batch_equals_one_by_one(seed, m, k, box):
    U, A, b, lo, hi = _mixed_batch(seed, m, k, box)
    f1, f2 = SafetyFilter(m, k, lo, hi), SafetyFilter(m, k, lo, hi)
    batch = f1.solve_batch(U, A, b)
    for i in range(len(U)):
        one = f2.solve(U[i], A[i], b[i])
        np.testing.assert_array_equal(batch.u[i], one.u)
        assert batch.status[i] == one.status and batch.applied[i] == one.applied
        assert batch.violation[i] == one.violation
    assert f1.log.counts() == f2.log.counts()
    np.testing.assert_array_equal(f1.log.violations, f2.log.violations)


def test_same_input_same_output():
    u_nom, A, b, lo, hi = make_problem(11, 3, 5, True, 1, True)
    f = SafetyFilter(3, 5, lo, hi)
    r1, r2 = f.solve(u_nom, A, b), f.solve(u_nom, A, b)
    np.testing.assert_array_equal(r1.u, r2.u)
    np.testing.assert_array_equal(r1.multipliers, r2.multipliers)


# --------------------------------------------------------------------------- planted defects


def test_a_lying_solver_is_caught_by_verification():
    # DAQP replaced by a solver that claims optimality for an infeasible point.
    f = SafetyFilter(2, 1, lower=-1, upper=1)

    def liar(H, f_, A, bu, bl, sense, **kw):
        x = np.ones(H.shape[0])  # violates u1 ≤ 0 below
        return x, 0.0, 1, {"iterations": 1, "lam": np.zeros(len(bu))}

    f._backend._solve = liar
    f._backend.direct = f._backend.via_solve  # the filter's QP through the planted solver too
    res = f.solve([1.0, 1.0], [[1.0, 0.0]], [0.0])
    # The LP (same liar) "finds" (1, 1, 1) with zero duals: that is no certificate of
    # infeasibility, so the status is fallback, and the applied u carries its violation.
    assert res.status == "fallback"
    assert res.violation == max(0.0, res.u[0]) and np.isfinite(res.u).all()
    assert f.log.counts()["optimal"] == 0


def test_a_liar_that_is_right_about_infeasibility_is_still_confirmed():
    # A solver that says "infeasible" for a feasible problem must not produce status
    # "infeasible": the least-violation LP finds t* = 0, and the retry gives the optimum.
    f = SafetyFilter(2, 1, lower=-1, upper=1)
    real = f._backend._solve
    calls = {"n": 0}

    def first_call_lies(*args, **kw):
        calls["n"] += 1
        if calls["n"] == 1:
            return np.zeros(2), 0.0, -1, {"iterations": 1, "lam": np.zeros(3)}
        return real(*args, **kw)

    f._backend._solve = first_call_lies
    f._backend.direct = f._backend.via_solve  # the filter's QP through the planted solver too
    res = f.solve([1.0, 0.0], [[1.0, 0.0]], [0.5])
    assert res.status == "optimal"
    np.testing.assert_allclose(res.u, [0.5, 0.0], atol=1e-12)


def test_sloppy_osqp_defaults_never_count_as_optimal():
    # OSQP at its defaults (eps 1e-3, no polish): whatever it returns, status optimal
    # must mean verified feasibility at feas_tol.
    sloppy = QPSettings(solver="osqp", solver_options={"eps_abs": 1e-3, "eps_rel": 1e-3, "polishing": False})
    n_optimal = n_total = 0
    for seed in range(15):
        u_nom, A, b, lo, hi = make_problem(seed, 3, 5, True, 2, False)
        f = SafetyFilter(3, 5, lo, hi, sloppy)
        res = f.solve(u_nom, A, b)
        n_total += 1
        r = A @ res.u - b
        tol = 1e-9 * np.maximum(np.maximum(np.abs(A).sum(1) * np.abs(res.u).max(), np.abs(b)), 1)
        if res.status == "optimal":
            n_optimal += 1
            assert np.all(r <= tol)
    assert n_total == 15


def test_iteration_limit_is_a_fallback_not_a_success():
    u_nom, A, b, lo, hi = make_problem(5, 4, 8, True, 3, False)
    u_nom = u_nom * 10  # make many constraints active
    f = SafetyFilter(4, 8, lo, hi, QPSettings(max_iter=1, on_infeasible="nominal"))
    res = f.solve(u_nom, A, b)
    assert res.status == "fallback" and res.applied == "nominal"
    np.testing.assert_array_equal(res.u, np.clip(u_nom, lo, hi))
    assert res.violation == max(0.0, float(np.max(A @ res.u - b)))


@pytest.mark.parametrize("solver", ["clarabel", "osqp", "scs"])
def test_cvxpy_paths_are_verified(solver):
    u_nom, A, b, lo, hi = make_problem(7, 3, 5, True, 1, False)
    ref = SafetyFilter(3, 5, lo, hi).solve(u_nom, A, b)
    res = SafetyFilter(3, 5, lo, hi, QPSettings(solver=solver)).solve(u_nom, A, b)
    assert res.solver == solver
    if res.status == "optimal":
        assert kkt(res, u_nom, A, b, lo, hi).primal <= 1e-8
        np.testing.assert_allclose(res.u, ref.u, atol=1e-6)
    else:  # an inaccurate solver must say so, and still return a usable input
        assert res.status == "fallback" and np.isfinite(res.u).all()


# --------------------------------------------------------------------------- log


def test_status_log_records_every_call():
    log = StatusLog()
    f = SafetyFilter(2, 1, lower=-1, upper=1, log=log)
    f.solve([0.0, 0.0], [[1.0, 0.0]], [0.5])  # optimal
    f.solve([0.0, 0.0], [[1.0, 0.0]], [-2.0])  # infeasible
    f.solve_batch(np.zeros((3, 2)), np.tile([[[1.0, 0.0]]], (3, 1, 1)), [[0.5], [-3.0], [1.0]])
    assert len(log) == 5
    assert log.counts() == {"optimal": 3, "infeasible": 2, "fallback": 0}
    s = log.summary()
    assert s["calls"] == 5 and s["worst_call"] == 3
    assert s["max_violation"] == pytest.approx(2.0)
    assert s["applied"]["least-violation"] == 2
    assert list(log.statuses) == ["optimal", "infeasible", "optimal", "infeasible", "optimal"]
    assert np.all(log.seconds > 0)
    log.clear()
    assert len(log) == 0 and log.summary()["worst_call"] is None


@HYP
@given(st.integers(0, 2**32 - 1), st.integers(1, 4), st.integers(2, 6), st.booleans())
def test_arrays_without_duals_are_the_batch(seed, m, k, box):
    """The controller's one-history path (``_solve_arrays(duals=False)``: codes, no λ, ν) gives
    solve_batch's inputs and statuses bit for bit, infeasible problems included, and logs alike."""
    U, A, b, lo, hi = _mixed_batch(seed, m, k, box)
    f1, f2 = SafetyFilter(m, k, lo, hi), SafetyFilter(m, k, lo, hi)
    batch = f1.solve_batch(U, A, b)
    u, code, applied, viol, *_ = f2._solve_arrays(U, A, b, None, 0.0, duals=False)
    np.testing.assert_array_equal(batch.u, u)
    assert [STATUSES[c] for c in code] == list(batch.status)
    assert [APPLIED[c] for c in applied] == list(batch.applied)
    np.testing.assert_array_equal(batch.violation, viol)
    assert len(f1.log) == len(f2.log) == 6
