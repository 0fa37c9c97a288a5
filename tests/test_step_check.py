"""The step-halving check (``certify.step_check``, ``certify simulate --step-check``).

Known answers: RK4 is of fourth order, so on a smooth closed loop the change at h/2 falls
16-fold when h is halved; on ẋ = −λx its stability interval is λh ≤ 2.785…, so a run at
λh = 4 grows by |R(−4)| = 5 a step (R(z) = 1 + z + z²/2 + z³/6 + z⁴/24) while the run at
λh = 2 decays — a planted case where the coarse run's "unsafe" is the step's, not the loop's.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import certify
from certify import _json as strict_json
from certify.cli import main
from certify.errors import UsageError
from certify.model.loader import load_model, loads_model

STIFF = """
format = "certify/1"
[model]
name = "stiff"
delay_bound = 0.1
[parameters]
lam = 80.0
[[subsystem]]
name = "s1"
states = ["x"]
inputs = []
f = ["-lam*x"]
g = [[]]
region = [[-2.0, 2.0]]
initial = ["1"]
[[barrier]]
name = "box"
subsystem = "s1"
h = "1.5 - x**2"
B1 = "1/(1.5 - x**2)"
eta = "s"
[simulation]
t_final = 1.0
step = 0.05
"""


def _stiff():
    try:
        return loads_model(STIFF)
    except certify.ModelError as exc:  # pragma: no cover - the fixture itself is wrong
        pytest.fail(f"the planted model does not load: {exc}")


def test_fourth_order_on_a_smooth_loop():
    """scalar_delay under (6) is smooth after its breakpoints: the change at h/2 is ≈ 15/16 of
    the coarse error ∝ h⁴, so halving h divides it by ≈ 16."""
    model = load_model("models/scalar_delay.toml")
    a = certify.step_check(model, "sontag", step=0.05)
    b = certify.step_check(model, "sontag", step=0.025)
    assert a.resolved and b.resolved
    assert a.step == 0.05 and a.half_step == 0.025 and b.step == 0.025
    ratio = a.state_change / b.state_change
    assert 12 < ratio < 20, ratio
    assert a.distances_set_by_step() == {}
    assert "differs by at most" in a.findings()[1]


def test_the_change_is_the_distance_between_the_runs():
    """Recomputed independently from the two runs' nodes: the fine grid holds every coarse node
    bit for bit and has one more between each two (every step halved)."""
    model = load_model("models/scalar_delay.toml")
    sc = certify.step_check(model, "sontag", step=0.05)
    tc, tf = sc.coarse.t, sc.fine.t
    assert tf.size == 2 * tc.size - 1
    j = 2 * np.arange(tc.size)
    assert np.array_equal(tf[j], tc)
    assert np.allclose(np.diff(tf), np.repeat(np.diff(tc) / 2, 2), rtol=1e-12, atol=0)
    d = np.abs(sc.coarse.trajectory.x - sc.fine.trajectory.x[:, j, :])
    assert sc.state_change == float(d.max())
    assert sc.at_time == float(tc[np.argmax(d.max(axis=(0, 2)))])
    assert sc.where == "s1"


def test_planted_unstable_step_disagrees():
    """λh = 4: the coarse run blows past the barrier; at λh = 2 it decays and stays safe."""
    sc = certify.step_check(_stiff(), "none")
    assert sc.coarse.safe is False and sc.fine.safe is True
    assert not sc.same_verdict and not sc.resolved
    first = sc.findings()[0]
    assert first.startswith("the step does not resolve this run")
    assert "safe False at h = 0.05, True at h = 0.025" in first
    # the run at h/2 is the one the closed loop agrees with: |R(−2)| = 1/3 a step
    r = 1 - 2 + 2 - 4 / 3 + 2 / 3
    x = sc.fine.trajectory.x[0, :, 0]
    assert x[1] == pytest.approx(r, rel=1e-12)


def test_first_order_near_the_robots_targets():
    """The robots' drift f_i (their mutual repulsion) does not vanish at their targets, so 𝔞_i
    and 𝔟_i both vanish linearly there and (6) depends on the direction to the target only:
    |u_i| stays ≈ 14 at any distance (a discontinuous feedback), the run chatters, and the
    final distance is the step's — it halves with the step."""
    model = load_model("models/robots.toml")
    sc = certify.step_check(model, "sontag", step=0.05, t_final=20.0, sample_period=0,
                            stop_on_unsafe=False)
    u = sc.coarse.trajectory.u[0, -40:, sc.coarse.input_index["r1"]]
    assert np.all(np.linalg.norm(u, axis=1) > 10)  # no small control near the target
    assert sc.resolved
    set_by = sc.distances_set_by_step()
    assert set(set_by) == {"r1", "r2", "r3", "r4"}
    for a, b in set_by.values():
        assert 1.7 <= a / b <= 2.3
    assert any("halves with the step" in f for f in sc.findings())


def test_adaptive_is_refused():
    with pytest.raises(UsageError, match="fixed-step"):
        certify.step_check(load_model("models/scalar_delay.toml"), "sontag", method="adaptive")


def test_summary_is_strict_json():
    """The blown-up coarse run makes non-finite numbers: they are written as strict JSON."""
    sc = certify.step_check(_stiff(), "none")
    s = sc.summary()
    assert s["resolved"] is False and s["same_verdict"] is False and s["safe"] == [False, True]
    back = json.loads(strict_json.dumps(s))
    assert back["findings"] == sc.findings()
    assert back["step"] == 0.05 and back["half_step"] == 0.025
    assert back["status"][1] == ["ok"] and back["status"][0][0].startswith(("unsafe", "blow-up"))


def test_cli_step_check(tmp_path, capsys):
    path = tmp_path / "stiff.toml"
    path.write_text(STIFF)
    out = tmp_path / "s.json"
    rc = main(["simulate", str(path), "--step-check", "--json", str(out)])
    text = capsys.readouterr().out
    assert rc == 1
    assert "step check" in text and "does not resolve" in text
    data = json.loads(out.read_text())
    assert data["step_check"]["resolved"] is False
    rc = main(["simulate", "models/scalar_delay.toml", "--controller", "sontag", "--step-check"])
    assert rc == 0
    assert "are the same at h = 0.05 and at h = 0.025" in " ".join(capsys.readouterr().out.split())


def test_cli_step_check_adaptive_is_a_usage_error(capsys):
    rc = main(["simulate", "models/scalar_delay.toml", "--method", "adaptive", "--step-check"])
    assert rc == 2
    assert "--method rk4" in capsys.readouterr().err


def test_report_carries_the_step_check(tmp_path):
    """The report's run is step-checked: its row, its section, result.json and summary.md say
    that the planted stiff run is not resolved by its step."""
    model = loads_model(STIFF.replace('step = 0.05\n', 'step = 0.05\ncontrollers = ["none"]\n'))
    certify.write_report(model, tmp_path, certify.CheckSettings(samples=200, seed=0))
    doc = json.loads((tmp_path / "result.json").read_text(encoding="utf-8"))
    (run,) = doc["simulations"]
    assert run["step_check"]["resolved"] is False
    assert run["step_check"]["half_step"] == 0.025
    assert run["step_check"]["findings"][0].startswith("the step does not resolve this run")
    page = (tmp_path / "index.html").read_text(encoding="utf-8")
    assert '<td class="falsified">NOT resolved at h = 0.025: the step does not resolve this run: safe' in page
    assert "The same run with every step halved" in page
    assert "**not resolved**: the step does not resolve this run" in (tmp_path / "summary.md").read_text()


def test_report_says_why_a_large_network_is_not_step_checked(monkeypatch):
    """Above the report's bound the run is made once, and its record says why and how to check."""
    from certify.report import closed_loop

    monkeypatch.setattr(closed_loop, "STEP_CHECK_MAX_SUBSYSTEMS", 0)
    sim = closed_loop.run_checked(load_model("models/scalar_delay.toml"), "sontag")
    assert sim.step_check["made"] is False
    assert "certify simulate --step-check" in sim.step_check["why"]
    cell, para, ok = closed_loop._step_words(sim)
    assert cell == "not made" and ok and "made: 1 subsystem (" in para


TWO = """
format = "certify/1"
[model]
name = "two"
delay_bound = 0.1
[parameters]
lam = 80.0
[[subsystem]]
name = "s1"
states = ["x"]
inputs = []
f = ["-lam*x"]
g = [[]]
region = [[-2.0, 2.0]]
initial = ["1"]
[[subsystem]]
name = "s2"
states = ["y"]
inputs = []
f = ["GROWTH"]
g = [[]]
region = [[-2.0, 2.0]]
initial = ["1"]
[[lyapunov]]
subsystem = "s1"
V1 = "x**2"
rho = "0*s"
[[lyapunov]]
subsystem = "s2"
V1 = "y**2"
rho = "0*s"
[simulation]
t_final = 0.5
step = 0.05
"""


def test_grid_set_by_sample_instants_is_still_refined():
    """Samples every 0.05 make a step of 0.1 into steps of 0.05; halving h alone would give the
    same grid and two identical runs.  Every step is cut in two instead: λh = 4 against 2."""
    sc = certify.step_check(_stiff(), "none", step=0.1, sample_period=0.05)
    assert np.max(np.diff(sc.coarse.t)) == pytest.approx(0.05)
    assert np.max(np.diff(sc.fine.t)) == pytest.approx(0.025)
    assert not sc.resolved and "safe False" in sc.findings()[0]


def test_one_subsystem_disagrees_while_another_misses_its_target_in_both():
    """s2 grows away in both runs (reached False twice); s1 blows up at λh = 4 only: the verdict
    is compared subsystem by subsystem, not as one 'reached' for the network."""
    sc = certify.step_check(loads_model(TWO.replace("GROWTH", "0.1*y")), "none")
    assert sc.coarse.reached is False and sc.fine.reached is False
    assert not sc.resolved
    assert sc.disagreements == ("s1 reached False at h = 0.05, True at h = 0.025",)


def test_a_batch_is_compared_history_by_history():
    """History 1 blows up at t = 0 in both runs; history 0 is wrong at h only.  The comparison
    of history 0 runs to its own end, not to history 1's stop."""
    model = loads_model(TWO.replace("GROWTH", "-y"))
    sc = certify.step_check(model, "none", perturb=np.array([[0.0, 0.0], [1e9, 0.0]]))
    assert sc.until == (0.5, 0.0)
    assert sc.disagreements == ("history 0: s1 reached False at h = 0.05, True at h = 0.025",)
    assert sc.per_subsystem["s1"] > 1e6 and not sc.resolved


def test_both_blow_up_alike_but_the_trajectory_is_not_resolved():
    """ẋ = x², x(0) = 1 blows up near t = 1 in both runs (same verdict); up to the earlier stop
    the state moves by half its size, so the step does not resolve the trajectory."""
    model = loads_model(TWO.replace("-lam*x", "x**2").replace("GROWTH", "-y").replace("0.5\n", "3.0\n"))
    sc = certify.step_check(model, "none", t_final=3.0)
    assert all(s.startswith("blow-up") for s in sc.coarse.trajectory.status + sc.fine.trajectory.status)
    assert sc.same_verdict and not sc.resolved
    assert math.isfinite(sc.state_change)  # the NaN stop node is not a mismatch
    assert "does not resolve the trajectory" in sc.findings()[1]


@pytest.mark.parametrize(("kw", "match"), [
    ({"perturb": np.array([[np.nan]])}, "non-finite"),
    ({"perturb": np.zeros((2, 3))}, "must be \\(B, 1\\)"),
    ({"step": 5e-324}, "max_steps"),
    ({"stack_min": "x"}, "stack_min"),
])
def test_bad_arguments_are_usage_errors(kw, match):
    with pytest.raises(UsageError, match=match):
        certify.step_check(_stiff(), "none", **kw)
