"""Sliding conditions of Theorem 3: (16), (17), regularity — known answers."""

from __future__ import annotations

import pytest

from certify.conditions.base import CheckSettings
from certify.conditions.sliding import conditions
from certify.model.loader import load_model

FAST = CheckSettings(samples=300, search_starts=6, search_iterations=60)


def _check(path, overrides=None):
    m = load_model(path, overrides=overrides or {})
    return {c.kind: c.check(FAST) for c in conditions(m)}


def test_good_model_holds_with_limit_argument():
    r = _check("tests/data/sliding_good.toml")
    assert r["sliding.boundary"].status == "passed"
    assert "+inf by the limit" in r["sliding.boundary"].message
    assert r["sliding.manifold"].status == "passed"
    assert r["sliding.manifold"].worst_margin == pytest.approx(1.0, abs=1e-4)  # root x = 0
    assert r["sliding.regularity"].status == "passed"


def test_bad_model_fails_at_known_points():
    r = _check("tests/data/sliding_bad.toml")
    b = r["sliding.boundary"]
    assert b.status == "falsified"
    assert b.counterexample.points["0.0"]["x"] == pytest.approx(1.0, abs=1e-12)
    assert b.counterexample.reevaluated_margin == pytest.approx(-0.5625, rel=1e-9)
    man = r["sliding.manifold"]
    assert man.status == "falsified" and "U = 0 on ∂S" in man.message
    assert man.counterexample.points["0.0"]["x"] == pytest.approx(1.0, abs=1e-12)
    reg = r["sliding.regularity"]
    assert reg.status == "falsified"
    assert reg.counterexample.points["0.0"]["x"] == pytest.approx(0.0, abs=1e-12)


def test_regularity_fails_where_g_vanishes():
    # g = x: G = x/h² = 0 at x = 0 although H ≠ 0.
    from certify.model.system import (
        BarrierSpec,
        LyapunovSpec,
        ModelSpec,
        SlidingSpec,
        SubsystemSpec,
        build_model,
    )

    spec = ModelSpec("s", 1.0, [SubsystemSpec("s1", ["x"], ["-x"], ["u"], [["x"]],
                                              region=[[-2, 2]], initial=["0.5"])],
                     lyapunov=[LyapunovSpec("s1", "x**2")],
                     barriers=[BarrierSpec("wall", "s1", "1 - x", "1/(1 - x)")],
                     sliding=[SlidingSpec("s1", "wall - 1")])
    r = {c.kind: c.check(FAST) for c in conditions(build_model(spec))}
    assert r["sliding.regularity"].status == "falsified"
    assert r["sliding.regularity"].counterexample.points["0.0"]["x"] == pytest.approx(0, abs=1e-12)
    assert r["sliding.manifold"].status == "passed"


def test_empty_zero_set_is_stated():
    from certify.model.system import (
        BarrierSpec,
        LyapunovSpec,
        ModelSpec,
        SlidingSpec,
        SubsystemSpec,
        build_model,
    )

    spec = ModelSpec("s", 1.0, [SubsystemSpec("s1", ["x"], ["-x"], ["u"], [["1"]],
                                              region=[[-2, 2]], initial=["0.5"])],
                     lyapunov=[LyapunovSpec("s1", "x**2")],
                     barriers=[BarrierSpec("wall", "s1", "1 - x", "1/(1 - x)")],
                     sliding=[SlidingSpec("s1", "V + wall")])
    r = {c.kind: c.check(FAST) for c in conditions(build_model(spec))}
    assert r["sliding.manifold"].status == "passed"
    assert "appears empty" in r["sliding.manifold"].message
