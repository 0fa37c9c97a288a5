"""Barrier conditions (Def. 6): known answers and the mutation table."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from certify.conditions.barrier import conditions
from certify.conditions.base import CheckSettings
from certify.model.loader import load_model

PUSH = "tests/data/barrier_push.toml"
DELAY = "tests/data/barrier_delay.toml"
FAST = CheckSettings(samples=800, search_starts=6, search_iterations=60)


def _check(path, overrides=None):
    m = load_model(path, overrides=overrides or {})
    return {c.id: c.check(FAST) for c in conditions(m)}


def test_push_falsified_in_known_region():
    # margin = c·h − v/h² with v = c = 1: violated exactly where 0 < h < 1, i.e. 0 < x < 1.
    r = _check(PUSH)["mcbf.decrease[wall]"]
    assert r.status == "falsified"
    x = r.counterexample.points["0.0"]["x"]
    assert 0.0 < x < 1.0
    h = 1.0 - x
    assert r.counterexample.reevaluated_margin == pytest.approx(h - 1.0 / h**2, rel=1e-9)


@pytest.mark.parametrize("c, v, status", [(1.0, -1.0, "passed"), (0.5, 1e-3, "falsified")])
def test_push_variants(c, v, status):
    # v = −1 moves away from the wall: margin = c·h + 1/h² > 0.  Small v still fails near
    # the wall (h³ < v/c), a thin set found only through the log-spaced boundary samples.
    r = _check(PUSH, {"c": c, "v": v})["mcbf.decrease[wall]"]
    assert r.status == status
    if status == "falsified":
        h = 1.0 - r.counterexample.points["0.0"]["x"]
        assert h**3 < v / c


def test_bounds_reciprocal_barrier_passes_with_limit():
    r = _check(PUSH)["mcbf.bounds[wall]"]
    assert r.status == "passed" and "1/B → 0" in r.message


def test_bounds_limit_failure_is_falsified():
    from certify.model.system import BarrierSpec, ModelSpec, SubsystemSpec, build_model

    spec = ModelSpec("b", 1.0, [SubsystemSpec("s1", ["x"], ["0"], region=[[-2, 2]])],
                     barriers=[BarrierSpec("w", "s1", "1 - x", "1/(2 - x)")])
    m = build_model(spec)
    r = next(c for c in conditions(m) if c.kind == "mcbf.bounds").check(FAST)
    assert r.status == "falsified" and "does not tend to 0" in r.message


def test_unbounded_input_projects_onto_LgB1_zero():
    # ẋ = 1 + x u, h = 1 − x, B = 1/h: L_gB1 = x/h² vanishes only at x = 0, where the
    # margin is c − 1: c = 0.5 fails exactly there, c = 2 passes.
    from certify.model.system import BarrierSpec, ModelSpec, SubsystemSpec, build_model

    def model(c):
        spec = ModelSpec("b", 1.0, [SubsystemSpec("s1", ["x"], ["1"], ["u"], [["x"]],
                                                   region=[[-2, 2]])],
                         parameters={"c": c},
                         barriers=[BarrierSpec("w", "s1", "1 - x", "1/(1 - x)", eta="c*s")])
        return build_model(spec)

    bad = next(c for c in conditions(model(0.5)) if c.kind == "mcbf.decrease").check(FAST)
    assert bad.status == "falsified"
    assert abs(bad.counterexample.points["0.0"]["x"]) < 1e-12
    assert bad.counterexample.reevaluated_margin == pytest.approx(-0.5, rel=1e-9)
    good = next(c for c in conditions(model(2.0)) if c.kind == "mcbf.decrease").check(FAST)
    assert good.status == "passed" and "L_gB1 = 0" in good.message


def test_delay_model_passes_with_known_minimum():
    # 4000 samples (still fast): at 800 hitting the minimum within 2e-3 depended on the draw
    # (seed 1 gave 0.9964 with per-condition streams, seed 0 0.9897 with the shared Int(S) one)
    st = CheckSettings(samples=4000, search_starts=6, search_iterations=60)
    r = next(c for c in conditions(load_model(DELAY)) if c.id == "mcbf.decrease[wall]").check(st)
    assert r.status == "passed"
    assert r.worst_margin == pytest.approx(0.98592, abs=2e-3)  # dense-grid minimum


MUTATIONS = [
    ("sign of f flipped", {"sgn": -1.0}),
    ("eta too small", {"eta": 0.01}),
    ("wrong B2 (weight too large)", {"w": 1.0}),
]


@pytest.mark.parametrize("what, overrides", MUTATIONS, ids=[m[0] for m in MUTATIONS])
def test_mutation_table(what, overrides):
    r = _check(DELAY, overrides)["mcbf.decrease[wall]"]
    assert r.status == "falsified", what
    ce = r.counterexample
    assert ce.reevaluated_margin < 0 and np.isfinite(ce.reevaluated_margin)


def test_same_seed_same_result():
    a = _check(DELAY, {"eta": 0.01})["mcbf.decrease[wall]"]
    b = _check(DELAY, {"eta": 0.01})["mcbf.decrease[wall]"]
    assert a.to_json() == b.to_json()


def test_no_histogram_is_drawn_of_a_domain_the_check_proved_empty():
    """The robots' {L_gB1 = 0} ∩ Int(S) is empty (an interval cover proves it): the report's
    histogram says so instead of projecting 2000 fresh histories to find none."""
    from certify.conditions.base import histogram_margins
    from certify.conditions.groups import condition_factories

    m = load_model("models/robots.toml")
    cond = dict(condition_factories(m))["mcbf.decrease[r1_o1]"]()
    st = CheckSettings()
    res = cond.check(st)
    assert res.status == "proved"
    assert histogram_margins(cond, st, 500, res) == (None, cond.histogram_note(res))
    assert "empty (proved" in cond.histogram_note(res)
    margins, why = histogram_margins(cond, st, 500)  # without the check's result: sampled
    assert margins is None and "no history of its domain was found in 500 draws" in why
    assert cond.histogram_note(replace(res, status="passed")) is None
