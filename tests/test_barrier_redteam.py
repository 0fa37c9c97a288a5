"""Red-team models of ``mcbf.decrease[k]`` (Def. 6(ii), eq. (8)) that once passed wrongly.

MB3: with a bounded input the violation sits in a disc of radius ≈ 0.0083 about a corner of
the region box; the random sample hit it on some seeds only.  The decrease check now also
evaluates constant histories at the vertices, edge midpoints, face centres and centre of the
region box (seed-independent), so it is falsified on every seed and sample count.

MB1: a distributed-delay weight with a θ-window of width ~1/K.  The feature-space search runs;
where its θ-cells are wider than the window the verdict states the resolution it searched at.
"""

from __future__ import annotations

import pytest

import certify

MB3 = """
# |u| <= 1.  xdot = f1 + u, ydot = 0, h = x + 2, B1 = 1/h, eta = s.
# inf_u (L_f B1 + L_g B1 u) = (-f1 - 1)/h^2;  (8) <=> -f1 - 1 <= h^3.
# f1 = -1 - h^3 (C + D beta), beta = exp(-((x+1)^2 + (y-1)^2)/1e-4): false iff C + D beta > 1,
# i.e. (C, D) = (0.95, 0.1) near the corner (x, y) = (-1, 1) only; (0.95, 0.04) holds.
format = "certify/1"
[model]
name = "MB3_barrier_bounded_corner"
delay_bound = 0.1
[parameters]
C = 0.95
D = 0.1
[[subsystem]]
name = "s1"
states = ["x", "y"]
inputs = ["u"]
f = ["-1 - (x+2)**3*(C + D*exp(-((x+1)**2 + (y-1)**2)/0.0001))", "0"]
g = [["1"], ["0"]]
input_bounds = [[-1.0, 1.0]]
region = [[-1.0, 1.0], [-1.0, 1.0]]
[[barrier]]
name = "wall"
subsystem = "s1"
h = "x + 2"
B1 = "1/(x + 2)"
eta = "s"
alpha1 = "s"
alpha2 = "s"
"""

MB1 = """
# ydot = -y - 10 J,  J = int (K sech^2(K(th+0.505)) - 3) y^2 dth;  h = y + 2, B1 = 1/h, eta(s) = s.
# L_g B1 = 0: (8) is L_f B1 = (y + 10 J)/h^2 <= h.  At y(0) = 0 with y = 1 on a window of
# width ~1/K about theta = -0.505 (0 elsewhere), J ≈ 2 and L_f B1 ≈ 5 > 2: false for every K.
format = "certify/1"
[model]
name = "MB1_barrier_window"
delay_bound = 1.0
[parameters]
K = 1e8
[[subsystem]]
name = "s1"
states = ["x", "y"]
inputs = ["u"]
f = ["0", "-y - 10*integral((K*(1 - tanh(K*(theta + 0.505))**2) - 3)*y**2, -1, 0)"]
g = [["1"], ["0"]]
region = [[-1.0, 1.0], [-1.0, 1.0]]
[[barrier]]
name = "low"
subsystem = "s1"
h = "y + 2"
B1 = "1/(y + 2)"
eta = "s"
alpha1 = "s"
alpha2 = "s"
"""


def _decrease(text: str, cid: str, samples: int, seed: int, **overrides: float):
    model = certify.loads_model(text, overrides=overrides or None)
    report = certify.check(model, certify.CheckSettings(samples=samples, seed=seed))
    return next(c for c in report.conditions if c.id == cid)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mb3_corner_falsified_on_every_seed(seed):
    r = _decrease(MB3, "mcbf.decrease[wall]", 20_000, seed)
    assert r.status == "falsified"
    x, y = r.counterexample.points["0.0"]["x"], r.counterexample.points["0.0"]["y"]
    assert (x + 1) ** 2 + (y - 1) ** 2 < 0.0083 ** 2 + 1e-12
    assert r.counterexample.reevaluated_margin < 0


@pytest.mark.parametrize("seed", [0, 3])
def test_mb3_corner_falsified_with_few_samples(seed):
    assert _decrease(MB3, "mcbf.decrease[wall]", 300, seed).status == "falsified"


@pytest.mark.parametrize("seed", [0, 1])
def test_mb3_true_variant_passes(seed):
    # 0.95 + 0.04 β < 1 everywhere: (8) holds with margin ≥ 0.01·h; the corner is evaluated
    r = _decrease(MB3, "mcbf.decrease[wall]", 2_000, seed, D=0.04)
    assert r.status in ("passed", "proved")
    assert r.worst_margin == pytest.approx(0.01, abs=1e-6)
    assert r.evidence["structured_samples"]["histories"] == 9
    assert "constant histories at the points of {lo, centre, hi}^d" in r.message


def test_mb1_window_falsified_at_k_1e4():
    assert _decrease(MB1, "mcbf.decrease[low]", 2_000, 0, K=1e4).status == "falsified"


@pytest.mark.parametrize("K", [1e8, 1e6])
def test_mb1_narrow_window_states_its_resolution(K):
    r = _decrease(MB1, "mcbf.decrease[low]", 2_000, 0, K=K)
    assert r.status in ("falsified", "passed", "inconclusive")
    if r.status != "falsified":
        # the feature-space search ran and the verdict says at what θ resolution
        fs = r.evidence["feature_space"]
        assert fs["branches"] and fs["resolution"] is not None
        assert "feature-space search" in r.message and "θ-cells" in r.message
        assert f"{fs['resolution']:.2g}" in r.message
        assert "local searches" in r.message
