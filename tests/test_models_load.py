"""The models library (issue 6): every model loads, `certify show` works, and the
structural facts each model file promises hold (numbers of subsystems and barriers,
the DESIGN.md §1 corrections, the hand-derived known answers).

The verdict tests at the end run the checker; where the checker and the mathematics
disagree the test xfails naming the discrepancy (KNOWN_CHECKER_DISAGREEMENTS), so it
stays visible; any other disagreement fails.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from certify.cli import main
from certify.model.loader import load_model
from certify.numeric import evaluator

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
ALL = sorted(p.name for p in MODELS.glob("*.toml"))
EXPECTED_FILES = {"scalar_delay.toml", "robots.toml", "robots_repaired.toml", "delay_margin.toml",
                  "platoon.toml", "ring.toml", "dscp_fails.toml", "barrier_fails.toml"}


def load(name: str, **overrides):
    return load_model(MODELS / name, overrides=overrides or None)


def values(model) -> dict[str, float]:
    return {k: float(model.values[s]) for k, s in model.parameters.items()}


def feed(model, ev, point: dict[str, float], integral: dict[str, float] | None = None) -> dict:
    """Evaluate ``ev`` at feature values: ``point`` by label (``px1``, ``px2(t-1/2)``),
    integral features by the state their integrand uses (``integral['px1']``)."""
    integral = integral or {}
    F = {}
    for sym in ev.features:
        feat = model.features.feature(sym)
        label = feat.label()
        if label.startswith("∫"):
            used = [str(s) for s in feat.integrand.free_symbols if str(s) in model.owner]
            F[sym] = np.array([next((integral[u] for u in used if u in integral), 0.0)])
        else:
            F[sym] = np.array([point[label]])
    return {k: v[0] for k, v in ev(F).items()}


# --------------------------------------------------------------------------- every model
def test_library_is_complete():
    assert EXPECTED_FILES <= set(ALL)
    assert (MODELS / "README.md").is_file()


@pytest.mark.parametrize("name", ALL)
def test_model_loads_and_derives(name):
    m = load(name)
    d = m.derived  # every derived quantity computes
    assert len(d.lyapunov) == len(m.lyapunov)
    assert len(d.barriers) == len(m.barriers)


@pytest.mark.parametrize("name", ALL)
def test_certify_show(name, capsys):
    assert main(["show", str(MODELS / name)]) == 0
    assert capsys.readouterr().out.strip()


def test_packaged_copy_is_byte_identical():
    packaged = ROOT / "certify" / "data" / "robots.toml"
    assert packaged.read_bytes() == (MODELS / "robots.toml").read_bytes()


# --------------------------------------------------------------------------- robots (Section V)
C6 = math.cos(math.pi / 6)


def printed_J(L: float) -> np.ndarray:
    return np.array([[0.0, C6, -C6], [-1.0, 0.5, 0.5], [L, L, L]])


@pytest.fixture(scope="module", params=["robots.toml", "robots_repaired.toml"])
def robots(request):
    return load(request.param)


def test_robots_structure(robots):
    m = robots
    assert [s.name for s in m.subsystems] == ["r1", "r2", "r3", "r4"]
    assert all(s.n == 3 and s.m == 3 for s in m.subsystems)
    assert len(m.lyapunov) == 4 and len(m.sliding) == 4
    assert sorted(b.name for b in m.barriers) == sorted(
        f"r{i}_o{k}" for i in range(1, 5) for k in range(1, 6))
    assert m.delta == sp.Rational(1, 2)
    for sub in m.subsystems:
        i = sub.name[1]
        assert sub.output == (f"px{i}", f"py{i}")  # θ is not certified
        assert sub.f[2] == 0  # f_i3 = 0
    for b in m.barriers:
        assert b.subsystem == b.name.split("_")[0] and not b.chi and b.B2 == 0
    # U_i = V_i + Σ_k ϰ B_k over the robot's own five barriers
    for sl in m.sliding:
        assert sorted(sl.barriers) == [f"{sl.subsystem}_o{k}" for k in range(1, 6)]


def test_robots_printed_values(robots):
    v = values(robots)
    assert (v["Rw"], v["L"], v["tau"]) == (0.02, 0.2, 0.5)
    # σ_4 = 0.05: DESIGN §1 item 6 (the paper prints σ_3 twice)
    assert [v[f"sigma{i}"] for i in range(1, 5)] == [0.1, 0.1, 0.15, 0.05]
    S = sp.Symbol("s", real=True)
    for ly in robots.lyapunov:
        assert sp.simplify(robots.numeric(ly.rho) - S) == 0  # ρ̄ = 1
        assert sorted(ly.gamma) == ["r1", "r2", "r3", "r4"]  # all j, including i (item 2)
        for gam in ly.gamma.values():
            assert sp.simplify(robots.numeric(gam) - S / 5) == 0


def test_robots_barrier_sign_is_corrected(robots):
    # DESIGN §1 item 7: h_k = |p − r_k|² − R_k² is negative inside obstacle k, positive outside.
    v = values(robots)
    for b in robots.barriers:
        i, k = b.name[1], b.name.split("_o")[1]
        px, py = sp.Symbol(f"px{i}", real=True), sp.Symbol(f"py{i}", real=True)
        h = sp.lambdify((px, py), robots.numeric(b.h))
        cx, cy, R = v[f"ox{k}"], v[f"oy{k}"], v[f"R{k}"]
        assert h(cx, cy) == pytest.approx(-R * R)
        assert h(cx + 2 * R, cy) > 0
        assert sp.simplify(robots.numeric(b.B1 * b.h) - 1) == 0  # reciprocal barrier B = 1/h


def test_robots_input_map_is_R_Jinv_T_Rw(robots):
    v = values(robots)
    JinvT = np.linalg.inv(printed_J(v["L"])).T
    for sub in robots.subsystems:
        th = sub.symbols[2]
        g = sp.lambdify(th, robots.numeric(sub.g), "numpy")
        for angle in (0.0, 0.7, -2.1):
            c, s = math.cos(angle), math.sin(angle)
            Rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            np.testing.assert_allclose(np.array(g(angle), dtype=float), Rot @ JinvT * v["Rw"],
                                       atol=1e-15)


def test_robots_scene(robots):
    """Starts and targets outside every obstacle; each straight path is blocked."""
    v = values(robots)
    obs = [(v[f"ox{k}"], v[f"oy{k}"], v[f"R{k}"]) for k in range(1, 6)]
    for n, sub in enumerate(robots.subsystems, 1):
        start = np.array([float(e) for e in sub.initial[:2]])
        target = np.array([v[f"qx{n}"], v[f"qy{n}"]])
        assert tuple(float(e) for e in sub.equilibrium) == (target[0], target[1], 0.0)
        for p in (start, target):
            assert all(np.hypot(*(p - (cx, cy))) > R + 0.3 for cx, cy, R in obs)
        seg = start + np.linspace(0, 1, 401)[:, None] * (target - start)
        assert any(np.min(np.hypot(*(seg - (cx, cy)).T)) < R for cx, cy, R in obs)


def robot_point(v, delayed_too=True):
    pt = {}
    for i in range(1, 5):
        for c, q in (("px", "qx"), ("py", "qy")):
            pt[f"{c}{i}"] = v[f"{q}{i}"]
            if delayed_too:
                pt[f"{c}{i}(t-1/2)"] = v[f"{q}{i}"]
        pt[f"th{i}"] = 0.0
    return pt


def test_robots_coupling_reading(robots):
    """f_il = Σ_{j≠i} k (x_il(t) − x_jl(t−τ)) / (|p_i(t) − p_j(t−τ)| + ε) (the file's reading)."""
    m = robots
    v = values(m)
    rng = np.random.default_rng(1)
    cur = rng.uniform(-2, 2, (4, 2))
    dly = rng.uniform(-2, 2, (4, 2))
    pt = {}
    for i in range(4):
        pt[f"px{i+1}"], pt[f"py{i+1}"], pt[f"th{i+1}"] = cur[i, 0], cur[i, 1], 0.3
        pt[f"px{i+1}(t-1/2)"], pt[f"py{i+1}(t-1/2)"] = dly[i]
    ev = evaluator(m, [f"f[r{i}]" for i in range(1, 5)])
    out = feed(m, ev, pt)
    for i in range(4):
        want = sum(v["k"] * (cur[i] - dly[j]) / (np.linalg.norm(cur[i] - dly[j]) + v["eps"])
                   for j in range(4) if j != i)
        np.testing.assert_allclose(np.asarray(out[f"f[r{i+1}]"])[:2], want, rtol=1e-12)


def test_robots_printed_V2_violates_eq5():
    """The finding: on {b_i = 0} = {p_i(0) = q_i}, a_i = 0.8 σ_i ∫|e_i|² − σ_i|e_i(−Δ)|² − … > 0."""
    m = load("robots.toml")
    v = values(m)
    ev = evaluator(m, ["a[r1]", "b[r1]"])
    out = feed(m, ev, robot_point(v), integral={"px1": 0.125})
    np.testing.assert_allclose(out["b[r1]"], 0.0, atol=1e-15)
    assert out["a[r1]"] == pytest.approx(0.8 * 0.1 * 0.125)  # = 0.01 > 0: (5) fails


def test_robots_repaired_V2_satisfies_eq5_on_b_zero():
    m = load("robots_repaired.toml")
    v = values(m)
    rng = np.random.default_rng(7)
    for i in range(1, 5):
        ev = evaluator(m, [f"a[r{i}]", f"b[r{i}]"])
        for _ in range(200):
            pt = robot_point(v)
            for j in range(1, 5):  # arbitrary delayed values and integrals, p_i(0) = q_i
                pt[f"px{j}(t-1/2)"], pt[f"py{j}(t-1/2)"] = rng.uniform(-3, 3, 2)
                if j != i:
                    pt[f"px{j}"], pt[f"py{j}"] = rng.uniform(-3, 3, 2)
            ints = {f"px{j}": rng.uniform(0, 5) for j in range(1, 5)}
            out = feed(m, ev, pt, integral=ints)
            np.testing.assert_allclose(out[f"b[r{i}]"], 0.0, atol=1e-12)
            assert out[f"a[r{i}]"] <= 1e-12


def test_robots_dscp_limit_is_drift_over_input_gain():
    """Along e_1 ∥ f0_1 the min-norm effort tends to |f0_1| / (R_w √(2/3)) ≈ 7.10 rad/s, not 0."""
    m = load("robots.toml")
    v = values(m)
    q = np.array([[v[f"qx{i}"], v[f"qy{i}"]] for i in range(1, 5)])
    f0 = sum(v["k"] * (q[0] - q[j]) / (np.linalg.norm(q[0] - q[j]) + v["eps"]) for j in (1, 2, 3))
    limit = np.linalg.norm(f0) / (v["Rw"] * math.sqrt(2 / 3))
    assert limit == pytest.approx(7.098, abs=2e-3)
    ev = evaluator(m, ["a[r1]", "b[r1]"])
    for t in (1e-3, 1e-5):
        pt = robot_point(v)
        d = t * f0 / np.linalg.norm(f0)
        pt["px1"] += d[0]
        pt["py1"] += d[1]
        out = feed(m, ev, pt)
        r = max(out["a[r1]"], 0.0) / np.linalg.norm(out["b[r1]"])
        assert r == pytest.approx(limit, rel=1e-2)


def test_robots_sliding_G_vanishes_at_the_minimiser_of_U():
    m = load("robots.toml")
    v = values(m)
    p = np.array([0.70583, 1.36847])  # minimiser of V_11 + ϰ Σ_k B_k1 (in the file's header)
    ev = evaluator(m, ["G[r1]"])
    pt = robot_point(v)
    pt["px1"], pt["py1"] = p
    G = np.asarray(feed(m, ev, pt)["G[r1]"])
    assert np.linalg.norm(G) < 1e-4  # ‖G‖ is ~ 1e-2·|e| elsewhere at this distance


# --------------------------------------------------------------------------- known answers
def gains(model):
    """Linear ρ̄_i and γ̄_ij from the model (for the exact small-gain solver)."""
    S = sp.Symbol("s", real=True)
    names = [ly.subsystem for ly in model.lyapunov]
    rho = [sp.nsimplify(model.numeric(ly.rho).diff(S)) for ly in model.lyapunov]
    gam = [[sp.nsimplify(model.numeric(ly.gamma[j]).diff(S)) if j in ly.gamma else 0 for j in names]
           for ly in model.lyapunov]
    return rho, gam


@pytest.mark.parametrize("gbar, radius, status", [(0.3, 0.6, "proved"), (0.6, 1.2, "falsified")])
def test_ring_spectral_radius_is_2gbar_over_rho(gbar, radius, status):
    from certify.prove.small_gain import solve_small_gain

    m = load("ring.toml", gbar=gbar)
    assert len(m.subsystems) == 8
    rho, gam = gains(m)
    r = solve_small_gain(rho, gam)
    assert r.spectral_radius == pytest.approx(radius)
    assert r.status == status


def test_platoon_is_a_cascade():
    from certify.prove.small_gain import solve_small_gain

    m = load("platoon.toml")
    assert len(m.subsystems) >= 4
    rho, gam = gains(m)
    assert all(gam[i][j] == 0 for i in range(len(gam)) for j in range(len(gam)) if j != i - 1)
    r = solve_small_gain(rho, gam)
    assert r.status == "proved" and r.spectral_radius == pytest.approx(0.0, abs=1e-12)


def test_dscp_fails_effort_grows_like_inverse_square():
    m = load("dscp_fails.toml")
    ev = evaluator(m, ["a[s1]", "b[s1]"])
    for x in (1e-1, 1e-2, 1e-3):
        out = feed(m, ev, {"x": x})
        assert max(out["a[s1]"], 0) / abs(np.asarray(out["b[s1]"])[0]) == pytest.approx(1.5 / x**2)


def test_barrier_fails_at_known_points():
    m = load("barrier_fails.toml")
    ev = evaluator(m, ["LgB1[disc]", "qp_b[disc]"])
    bad = feed(m, ev, {"x": 1.2, "y": 0.0})  # right of the disc: (8) fails
    assert np.asarray(bad["LgB1[disc]"])[0] == 0 and bad["qp_b[disc]"] < 0
    good = feed(m, ev, {"x": -1.2, "y": 0.0})  # left of the disc: holds
    assert good["qp_b[disc]"] > 0
    x = sp.Symbol("x")
    assert float(sp.nsolve((x**2 - 1) ** 3 - 2 * x, x, 1.6)) == pytest.approx(1.5698, abs=1e-4)


def test_delay_margin_has_no_input_and_takes_tau():
    m = load("delay_margin.toml", tau=1.65)
    assert m.subsystems[0].m == 0
    assert values(m)["tau"] == 1.65 and float(m.delta) >= 1.65


# --------------------------------------------------------------------------- verdicts
# The expected status of every condition, from the mathematics (models/README.md).  HOLDS
# accepts proved or passed (which one depends on the prover); FALSIFIED is exact.
HOLDS = {"proved", "passed"}
F_ = {"falsified"}
PROVED = {"proved"}


def lyap_ids(subs, bounds=HOLDS, decrease=HOLDS, dscp=HOLDS):
    out = {}
    for s in subs:
        out[f"mclf.bounds[{s}]"] = bounds
        out[f"mclf.decrease[{s}]"] = decrease
        out[f"dscp[{s}]"] = dscp
    return out


ROBOTS = [f"r{i}" for i in range(1, 5)]
BARS = [f"r{i}_o{k}" for i in range(1, 5) for k in range(1, 6)]


def robots_expected(decrease):
    exp = lyap_ids(ROBOTS, decrease=decrease, dscp=F_)
    exp["mclf.small_gain"] = PROVED
    exp["mcbf.small_gain"] = PROVED
    for b in BARS:
        exp[f"mcbf.bounds[{b}]"] = HOLDS
        # (8) with U_i = R^m bites only on {L_gB1 = 0} ∩ Int(S), which is empty (L_gB1 vanishes
        # only at the obstacle centre): the plain check proves that exactly (interval cover)
        exp[f"mcbf.decrease[{b}]"] = PROVED
    for r in ROBOTS:
        # DESIGN §1: S = ∏ S_i and (16) is required on ∂S, which contains histories where
        # another robot sits on its obstacle while robot i is anywhere; U_i does not see
        # other robots' barriers, so (16) fails (it holds on robot i's own ∂S_i only).
        exp[f"sliding.boundary[{r}]"] = F_
        exp[f"sliding.manifold[{r}]"] = HOLDS  # vacuously: U_i > 0
        exp[f"sliding.regularity[{r}]"] = F_
    return exp


EXPECTED = {
    "scalar_delay.toml": {**lyap_ids(["s1"]), "mclf.small_gain": F_},  # ρ ≡ 0 by default
    "delay_margin.toml": {**lyap_ids(["s1"], decrease=F_, dscp=F_), "mclf.small_gain": PROVED},
    "platoon.toml": {**lyap_ids([f"v{i}" for i in range(1, 5)]), "mclf.small_gain": PROVED},
    "ring.toml": {**lyap_ids([f"n{i}" for i in range(1, 9)]), "mclf.small_gain": PROVED},
    "dscp_fails.toml": {**lyap_ids(["s1"], dscp=F_), "mclf.small_gain": PROVED},
    "barrier_fails.toml": {"mcbf.bounds[disc]": HOLDS, "mcbf.decrease[disc]": F_,
                           "mcbf.small_gain": PROVED},
    "robots.toml": robots_expected(decrease=F_),
    "robots_repaired.toml": robots_expected(decrease=HOLDS),
}

#: (model, condition) where today's checker disagrees with the mathematics: the verdict test
#: xfails with the reason (visible in every run) and passes once the checker is fixed.
#: (Empty: the robots' 20 mcbf.decrease, inconclusive while sampling could only fail to find
#: {L_gB1 = 0} ∩ Int(S), are now proved by the exact emptiness argument.)
KNOWN_CHECKER_DISAGREEMENTS: dict[tuple[str, str], str] = {}

SLOW = {"ring.toml", "robots.toml", "robots_repaired.toml"}


def _cases():
    for name, exp in EXPECTED.items():
        marks = [pytest.mark.slow] if name in SLOW else []
        yield pytest.param(name, exp, marks=marks, id=name)


@pytest.mark.parametrize("name, expected", list(_cases()))
def test_check_verdicts(name, expected):
    registry = pytest.importorskip("certify.conditions.registry")
    from certify.conditions.base import CheckSettings

    samples = 20_000 if name.startswith("robots") else 4_000
    # (the two-minute budget for robots is measured in benchmarks/, not asserted here)
    report = registry.check_model(load(name), CheckSettings(samples=samples, seed=0))
    got = {c.id: c.status for c in report.conditions}
    assert set(got) == set(expected), f"condition ids differ: {sorted(set(got) ^ set(expected))}"
    wrong = {cid: got[cid] for cid in expected if got[cid] not in expected[cid]
             and (name, cid) not in KNOWN_CHECKER_DISAGREEMENTS}
    assert not wrong, f"{name}: unexpected verdicts {wrong}"
    known = [(cid, why) for (n, cid), why in KNOWN_CHECKER_DISAGREEMENTS.items()
             if n == name and got[cid] not in expected[cid]]
    if known:
        pytest.xfail("; ".join(f"{cid}: {why}" for cid, why in known))
