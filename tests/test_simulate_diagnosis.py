"""Why a subsystem did not reach its target: the diagnosis computed from the record."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

from certify.model.loader import loads_model
from certify.simulate import REACH_TOLERANCE, simulate

# one robot, one obstacle, box |u| <= 2 (shared with tests/test_simulate.py)
OBSTACLE = (Path(__file__).resolve().parent / "data" / "obstacle.toml").read_text()

# U = V + 0.2 B: the barrier term is large enough to pull the minimiser of U 0.175 away
# from the target, and U > 0 everywhere (B > 0 off the obstacle).
STALLS = OBSTACLE.replace('U = "V + 0.01*o"', 'U = "V + 0.2*o"')


def _u_at_rest(p):
    """U of STALLS for a robot at rest at p: V1 + V2 = (1 + 0.1·0.5)|p|² and 0.2 B."""
    return 1.05 * (p[0] ** 2 + p[1] ** 2) + 0.2 / ((p[0] + 1) ** 2 + p[1] ** 2 - 0.25)


def test_sliding_law_stalled_off_the_manifold_is_diagnosed():
    res = simulate(loads_model(STALLS), "sliding")
    assert res.safe is True and not res.reached
    d = res.summary()["diagnosis"]["r"]
    assert d["reached"] is False and d["distance"] > REACH_TOLERANCE
    assert d["cause"].startswith("the sliding law stalled") and "cannot reach" in d["cause"]
    ev = d["evidence"]
    # U stays positive and stationary, its barrier part is what keeps it from 0 ...
    assert ev["U_at_t_end"] > 0 and ev["U_minus_V_at_t_end"] > 0.1
    lo, hi = ev["U_range_in_window"]
    assert hi - lo < 1e-3 * ev["U_at_t_end"]
    # ... and it stalled at U's positive minimum: the law did what it could
    best = minimize(_u_at_rest, res.trajectory.x[0, -1], method="Nelder-Mead",
                    options={"xatol": 1e-12, "fatol": 1e-14})
    assert ev["U_at_t_end"] == pytest.approx(best.fun, rel=2e-3)
    # the box was the binding limit at the end (|u| = 2 on every step of the stretch)
    assert ev["input_saturated_fraction"] == 1.0
    assert any("input saturated (its box)" in f for f in d["findings"])


def test_same_law_with_a_small_barrier_weight_chatters_and_is_diagnosed_differently():
    """ϰ = 0.01: U's minimiser is within tolerance, but the law chatters around it at the
    input box; the diagnosis says so (it is computed, not a fixed sentence)."""
    res = simulate(loads_model(OBSTACLE), "sliding")
    d = res.diagnosis()["r"]
    assert not d["reached"] and d["cause"].startswith("chattering")
    ev = d["evidence"]
    lo, hi = ev["distance_range_in_window"]
    assert ev["distance_motion"] == "chattering" and lo < REACH_TOLERANCE < hi
    assert 0 < ev["fraction_within_tolerance_in_window"] < 1
    assert "input saturated" in d["cause"] and "stalled" not in d["cause"]


def test_too_short_a_horizon_is_diagnosed_as_such():
    res = simulate(loads_model(OBSTACLE), "qp", t_final=1.5)
    d = res.diagnosis()["r"]
    assert not d["reached"] and d["cause"].startswith("t_final too short")
    ev = d["evidence"]
    assert ev["distance_motion"] == "approaching" and ev["time_still_needed"] > 0
    assert any("V_r still decreasing" in f for f in d["findings"])
    # and with the model's horizon it does reach
    assert simulate(loads_model(OBSTACLE), "qp").diagnosis()["r"]["reached"]


def test_an_unsafe_stop_after_qp_infeasibility_is_diagnosed():
    """A drift of 1.5 toward the obstacle against inputs bounded by 1: the QP of (11) is
    infeasible before the robot enters the obstacle, and the run stops there."""
    txt = (OBSTACLE.replace('f = ["0", "0"]', 'f = ["1.5", "0"]')
           .replace("input_bounds = [[-2, 2], [-2, 2]]", "input_bounds = [[-1, 1], [-1, 1]]"))
    res = simulate(loads_model(txt), "qp")
    d = res.diagnosis()["r"]
    assert not d["reached"] and d["evidence"]["t_end"] < 1.0  # of t_final = 8
    assert d["cause"].startswith("the run stopped early: unsafe at t=")
    assert "qp-infeasible" in d["cause"]
    assert d["evidence"]["controller_status_in_window"]["qp-infeasible"] >= 1


def test_cli_prints_and_writes_the_diagnosis(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text(STALLS)
    js = tmp_path / "s.json"
    proc = subprocess.run([sys.executable, "-m", "certify", "simulate", str(path), "--controller",
                           "sliding", "--json", str(js)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(js.read_text())
    for key in ("controller", "safe", "min_h", "reached", "final_distance", "max_input", "steps",
                "wall_s", "status"):
        assert key in data  # the documented keys stay
    diag = data["diagnosis"]["r"]
    assert diag["reached"] is False and "stalled" in diag["cause"]
    out = " ".join(proc.stdout.split())  # rich wraps long lines
    assert f"r not within {REACH_TOLERANCE} of its target" in out
    assert "U_r - V_r =" in out


def test_sample_period_zero_is_continuous_feedback():
    """sample_period=0 overrides a model's zero-order hold (continuous control)."""
    model = loads_model(OBSTACLE.replace('controllers = ["qp", "sliding"]',
                                         'controllers = ["qp", "sliding"]\nsample_period = 0.1'))
    held = simulate(model, "qp", t_final=1.0)
    cont = simulate(model, "qp", t_final=1.0, sample_period=0)
    ref = simulate(loads_model(OBSTACLE), "qp", t_final=1.0)
    np.testing.assert_array_equal(cont.trajectory.x, ref.trajectory.x)
    assert np.max(np.abs(held.trajectory.x[0, -1] - cont.trajectory.x[0, -1])) > 1e-3


def test_entering_an_obstacle_names_the_barrier_and_a_barrier_blind_controller():
    """Under (6) the robot heads straight for its target through the obstacle at (−1, 0):
    the diagnosis names the barrier, when h went negative, and that (6) ignores barriers."""
    res = simulate(loads_model(OBSTACLE), "sontag")
    assert res.safe is False
    d = res.diagnosis()["r"]
    assert not d["reached"] and d["cause"].startswith("the run stopped early: unsafe")
    entered = [f for f in d["findings"] if "entered the unsafe set of barrier o" in f]
    assert len(entered) == 1
    hit = d["evidence"]["unsafe"]["o"]
    assert hit["h"] < 0 and 0 < hit["t"] < 8.0
    # independently: the robot's position at that time is inside the disc of radius 0.5
    k = int(np.argmin(np.abs(res.trajectory.t - hit["t"])))
    px, py = res.trajectory.x[0, k]
    assert (px + 1) ** 2 + py ** 2 < 0.25
    assert any("does not use the barrier functionals" in f for f in d["findings"])
    # the QP filter keeps h > 0 on the same scene: no such finding there
    q = simulate(loads_model(OBSTACLE), "qp").diagnosis()["r"]
    assert not any("entered the unsafe set" in f for f in q.get("findings", []))
