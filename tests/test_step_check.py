"""The step-halving check (``certify.step_check``, ``certify simulate --step-check``).

Known answers: RK4 is of fourth order, so on a smooth closed loop the change at h/2 falls
16-fold when h is halved; on ẋ = −λx its stability interval is λh ≤ 2.785…, so a run at
λh = 4 grows by |R(−4)| = 5 a step (R(z) = 1 + z + z²/2 + z³/6 + z⁴/24) while the run at
λh = 2 decays — a planted case where the coarse run's "unsafe" is the step's, not the loop's.
"""

from __future__ import annotations

import json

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
    assert a.same_verdict and b.same_verdict
    assert a.step == 0.05 and a.half_step == 0.025 and b.step == 0.025
    ratio = a.state_change / b.state_change
    assert 12 < ratio < 20, ratio
    assert a.distances_set_by_step() == {}
    assert "differs by at most" in a.findings()[1]


def test_the_change_is_the_distance_between_the_runs():
    """Recomputed independently from the two runs' nodes (the fine grid holds every coarse node)."""
    model = load_model("models/scalar_delay.toml")
    sc = certify.step_check(model, "sontag", step=0.05)
    tc, tf = sc.coarse.t, sc.fine.t
    j = [int(np.argmin(np.abs(tf - t))) for t in tc]
    assert np.allclose(tf[j], tc, rtol=0, atol=1e-12)
    d = np.abs(sc.coarse.trajectory.x - sc.fine.trajectory.x[:, j, :])
    assert sc.state_change == float(d.max())
    assert sc.at_time == float(tc[np.argmax(d.max(axis=(0, 2)))])
    assert sc.where == "s1"


def test_planted_unstable_step_disagrees():
    """λh = 4: the coarse run blows past the barrier; at λh = 2 it decays and stays safe."""
    sc = certify.step_check(_stiff(), "none")
    assert sc.coarse.safe is False and sc.fine.safe is True
    assert not sc.same_verdict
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
    assert sc.same_verdict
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
    assert s["same_verdict"] is False and s["safe"] == [False, True]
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
    assert data["step_check"]["same_verdict"] is False
    rc = main(["simulate", "models/scalar_delay.toml", "--controller", "sontag", "--step-check"])
    assert rc == 0
    assert "the same at h = " in capsys.readouterr().out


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
    assert run["step_check"]["same_verdict"] is False
    assert run["step_check"]["half_step"] == 0.025
    assert run["step_check"]["findings"][0].startswith("the step does not resolve this run")
    page = (tmp_path / "index.html").read_text(encoding="utf-8")
    assert '<td class="falsified">NOT resolved: the verdict differs at h = 0.025</td>' in page
    assert "The same run at half the step" in page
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
