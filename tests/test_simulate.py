"""The model-level simulator: known answers through model files, controllers, outputs."""

from __future__ import annotations

import json
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from certify.model.loader import loads_model
from certify.simulate import simulate

DELAY_ONE = """
format = "certify/1"
[model]
name = "neg_delay"
delay_bound = 1.0
[[subsystem]]
name = "s1"
states = ["x"]
f = ["-delay(x, 1)"]
initial = ["1"]
"""


def _method_of_steps(t_end: int) -> float:
    """ẋ = −x(t−1), x ≡ 1 on [−1, 0]: exact piecewise polynomials, x(t_end) as a Fraction."""
    # On [k−1, k] (k ≥ 1): x_k(s) with s = t − (k−1) ∈ [0, 1]; coefficients in s.
    prev = [Fraction(1)]  # history
    start = Fraction(1)
    for _ in range(t_end):
        # x_k(s) = x_k(0) − ∫_0^s x_{k−1}(σ) dσ
        integ = [Fraction(0)] + [c / (i + 1) for i, c in enumerate(prev)]
        cur = [start - integ[0]] + [-c for c in integ[1:]]
        start = sum(cur)  # value at s = 1
        prev = cur
    return float(start)


def test_discrete_delay_known_answer_through_a_model_file():
    model = loads_model(DELAY_ONE)
    res = simulate(model, "none", t_final=5.0)
    assert res.trajectory.ok
    assert abs(res.trajectory.x[0, -1, 0] - _method_of_steps(5)) <= 1e-8


def test_distributed_delay_matches_the_equivalent_discrete_system():
    """ẋ = −∫_{-1}^0 x(t+θ)dθ ⇔ with y = ∫: ẏ = x − x(t−1); compare with a fine run."""
    model = loads_model(DELAY_ONE.replace('f = ["-delay(x, 1)"]', 'f = ["-integral(x, -1, 0)"]'))
    coarse = simulate(model, "none", t_final=4.0)
    fine = simulate(model, "none", t_final=4.0, step=0.05 / 8)
    err = np.max(np.abs(coarse.trajectory.at(fine.t)[0, 0] - fine.trajectory.x[0, :, 0]))
    assert err < 1e-6
    # x ≡ 1 on the past: ẋ(0) = −1, and the solution oscillates and decays (roots of s² e^s… )
    assert fine.trajectory.dxdt[0, 0, 0] == pytest.approx(-1.0)


OBSTACLE = (Path(__file__).resolve().parent / "data" / "obstacle.toml").read_text()


def test_nominal_controller_hits_the_obstacle_and_the_qp_filter_avoids_it():
    model = loads_model(OBSTACLE)
    plain = simulate(model, "sontag")
    assert plain.safe is False and "unsafe" in plain.trajectory.status[0]
    filt = simulate(model, "qp")
    assert filt.safe is True and filt.min_h > 0
    # the filter's input respects the box exactly
    assert filt.max_input <= 2.0 + 1e-12


def test_batch_equals_single_runs_and_outputs(tmp_path):
    model = loads_model(OBSTACLE)
    offsets = np.array([[0.0, 0.0], [0.0, 0.3]])
    batch = simulate(model, "qp", t_final=2.0, perturb=offsets)
    for k in range(2):
        one = simulate(model, "qp", t_final=2.0, perturb=offsets[k:k + 1])
        np.testing.assert_allclose(batch.trajectory.x[k], one.trajectory.x[0], rtol=0, atol=1e-12)
    out = tmp_path / "run.csv"
    one.write(str(out))
    header = out.read_text().splitlines()[0].split(",")
    assert header[:3] == ["t", "px", "py"] and "h[o]" in header and "V[r]" in header


def test_cli_simulate_json(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text(OBSTACLE)
    js = tmp_path / "s.json"
    proc = subprocess.run([sys.executable, "-m", "certify", "simulate", str(path), "--controller", "qp",
                           "--t-final", "3", "--json", str(js)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(js.read_text())
    for key in ("controller", "safe", "min_h", "reached", "final_distance", "max_input", "steps",
                "wall_s", "status"):
        assert key in data
    assert data["safe"] is True
    bad = subprocess.run([sys.executable, "-m", "certify", "simulate", str(path), "--step", "-1"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr


def test_formula_output_is_clipped_to_the_input_box_and_recorded():
    """(6) ignores input bounds; the simulated actuator clips and the status says 'saturated'."""
    model = loads_model(OBSTACLE)
    res = simulate(model, "sontag", t_final=0.1, stop_on_unsafe=False)
    assert res.max_input <= 2.0
    assert res.status_counts().get("saturated", 0) > 0


TWO_ROBOTS = """
format = "certify/1"
[model]
name = "two"
delay_bound = 0.5
""" + "".join(f"""
[[subsystem]]
name = "r{i}"
states = ["px{i}", "py{i}"]
inputs = ["ux{i}", "uy{i}"]
f = ["0.1*delay(px{j}, 0.5)", "0"]
g = [["1", "0"], ["0", "1 + 0.1*px{i}**2"]]
initial = ["-2", "0.05"]
input_bounds = [[-{bound}, {bound}], [-{bound}, {bound}]]
region = [[-3, 3], [-3, 3]]
[[lyapunov]]
subsystem = "r{i}"
V1 = "px{i}**2 + py{i}**2"
V2 = "0.1*integral(px{i}**2, -0.5, 0)"
rho = "s"
[[barrier]]
name = "o{i}"
subsystem = "r{i}"
h = "(px{i} + 1)**2 + py{i}**2 - 0.25"
B1 = "1/((px{i} + 1)**2 + py{i}**2 - 0.25)"
eta = "s"
""" for i, j, bound in ((1, 2, 2), (2, 3, 2), (3, 1, 3))) + """
[controller.sontag]
[controller.qp]
"""


def test_qp_controller_solves_alike_subsystems_as_one_batch_with_the_same_result():
    """r1 and r2 (same QP shape and box) share one solve_batch call, r3 (other box) has its
    own; every input equals the subsystem's own QP of eq. (11) solved alone."""
    from certify.control.controllers import make_controller
    from certify.control.qp import SafetyFilter
    from certify.control.sontag import SontagController
    from certify.numeric.compile import evaluator

    model = loads_model(TWO_ROBOTS)
    ctrl = make_controller(model, "qp")
    assert sorted(len(names) for _, names in ctrl.groups) == [1, 2]
    rng = np.random.default_rng(3)
    F = rng.uniform(-2.0, 2.0, size=(len(ctrl.features), 7))
    out = ctrl(F)
    feat = dict(zip(ctrl.features, F))
    nominal = SontagController(model)(feat)
    for i, bound in ((1, 2.0), (2, 2.0), (3, 3.0)):
        vals = evaluator(model, [f"LgB1[o{i}]", f"qp_b[o{i}]"])(feat)
        alone = SafetyFilter(2, 1, -bound, bound).solve_batch(
            nominal[f"r{i}"], vals[f"LgB1[o{i}]"][:, None, :], vals[f"qp_b[o{i}]"][:, None])
        np.testing.assert_allclose(out.u[:, ctrl.slices[f"r{i}"]], alone.u, rtol=0, atol=1e-12)
    assert np.max(np.abs(out.u)) > 0.1  # not a vacuous comparison
