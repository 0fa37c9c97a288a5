"""Local optimiser, Gauss–Newton helper and the hypothesis fuzzer."""

from __future__ import annotations

import json

import numpy as np
import pytest

from certify.model.loader import load_model
from certify.numeric.compile import evaluator
from certify.numeric.history import evaluate_features, sample_histories
from certify.search.fuzz import fuzz
from certify.search.optimize import minimize_margin
from certify.search.project import Constraint, project


def _lyap_margin(model):
    ev = evaluator(model, ["a[s1]", "scale[s1]"])

    def fn(h):
        out = ev(evaluate_features(model, h, ev.features))
        return -out["a[s1]"] / (1 + out["scale[s1]"])
    return fn


def test_optimiser_finds_krasovskii_violation():
    # a = 0.9 < |b| = 1 breaks D⁺V < 0; the exact minimum of −a/(1+scale) over the box
    # is reached with x(0) = x(t−τ) = ±2 (independent point values).
    m = load_model("models/scalar_delay.toml", overrides={"a": 0.9, "c": 0.9})
    rng = np.random.default_rng(0)
    starts = sample_histories(m, 4, rng, family="constant")
    best, margins = minimize_margin(m, _lyap_margin(m), starts, iterations=100, rng=rng)
    assert best.batch == 4 and margins.min() < -0.44
    assert np.all(margins <= _lyap_margin(m)(starts) + 1e-12)  # never worse than the start


def test_optimiser_is_deterministic_and_respects_box():
    m = load_model("models/scalar_delay.toml")
    starts = sample_histories(m, 3, np.random.default_rng(1))
    box = (np.array([-0.5]), np.array([0.5]))
    a = minimize_margin(m, _lyap_margin(m), starts, box, iterations=30, rng=np.random.default_rng(2))
    b = minimize_margin(m, _lyap_margin(m), starts, box, iterations=30, rng=np.random.default_rng(2))
    assert np.array_equal(a[1], b[1])
    improved = a[1] < _lyap_margin(m)(starts)
    assert np.all(np.abs(a[0].left[improved]) <= 0.5 + 1e-12)


def test_project_targets():
    m = load_model("models/scalar_delay.toml")
    x = m.features.states["x"]
    h = sample_histories(m, 5, np.random.default_rng(0))
    d = np.array([[0.1], [0.2], [0.3], [0.4], [0.5]])
    pr = project(m, Constraint.build(m, [x**2]), h, targets=d)
    moved, conv = pr.history, pr.converged
    assert conv.all()
    np.testing.assert_allclose(moved.value_at(0.0)[:, 0] ** 2, d[:, 0], rtol=1e-12)


def test_fuzz_finds_known_counterexample_and_is_reproducible():
    m = load_model("tests/data/barrier_push.toml")
    a = fuzz(m, examples=30, seed=3)
    b = fuzz(m, examples=30, seed=3)
    assert json.dumps(a.to_json()) == json.dumps(b.to_json())
    dec = next(o for o in a.outcomes if o.id == "mcbf.decrease[wall]")
    assert dec.result is not None and dec.result.status == "falsified"
    ce = dec.result.counterexample
    x = ce.points["0.0"]["x"] if "0.0" in ce.points else ce.states["x"][-1]
    assert 0 < x < 1  # the exact failing set {0 < x < 1}
    assert a.exit_code == 1


def test_fuzz_passing_model_and_cli(tmp_path):
    from certify.cli import main

    out = tmp_path / "f.json"
    assert main(["fuzz", "tests/data/barrier_delay.toml", "--examples", "20", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["format"] == "certify-fuzz/1"
    assert all(c["result"] is None for c in doc["conditions"])


@pytest.mark.slow
def test_fuzz_mutations_caught():
    for ov in ({"sgn": -1.0}, {"eta": 0.01}, {"w": 1.0}):
        m = load_model("tests/data/barrier_delay.toml", overrides=ov)
        rep = fuzz(m, examples=300, seed=0)
        assert rep.exit_code == 1, ov


# --- fuzz covers mclf.decrease and dscp (not only barrier/sliding) -----------------------
def test_fuzz_covers_decrease_and_dscp():
    from certify.search.fuzz import fuzzable_conditions

    ids = [c.id for c in fuzzable_conditions(load_model("models/scalar_delay.toml"))]
    assert ids == ["mclf.decrease[s1]", "dscp[s1]"]


@pytest.mark.parametrize("ov, on_set", [({"a": 2.0, "b": 3.0, "c": 2.0}, False),
                                        ({"k": 1.0, "r": 0.1}, True)])
def test_fuzz_finds_krasovskii_violation_through_decrease(ov, on_set):
    # a = 2 < |b| = 3: no c makes D⁺V ≤ 0 (Fridman 2014 §3.3); with k = 1 and ρ = 0.1 s the
    # violation lives on {b_1 = 2x = 0} only: x(0) = 0, x(t−τ) = 0, ∫x² > 0 gives a = 0.2∫x² > 0.
    m = load_model("models/scalar_delay.toml", overrides=ov)
    rep = fuzz(m, examples=150, seed=0)
    dec = next(o for o in rep.outcomes if o.id == "mclf.decrease[s1]")
    assert dec.result is not None and dec.result.status == "falsified"
    ce = dec.result.counterexample
    assert ce.reevaluated_margin < 0 and "re-evaluated margin" in ce.extra["reevaluation"]
    if on_set:  # re-evaluated *on* the set, moved there at 40 digits
        assert abs(float(ce.extra["state_40_digits"]["x"])) < 1e-30
    assert rep.exit_code == 1


def test_fuzz_decrease_and_dscp_hold_on_the_known_good_certificate():
    rep = fuzz(load_model("models/scalar_delay.toml"), examples=100, seed=1)
    assert all(o.result is None for o in rep.outcomes) and rep.exit_code == 0


def test_fuzz_finds_dscp_failure_with_limit_evidence():
    # ẋ = x + x³u, V = x²/2: r = 1.5/x² → ∞ as x → 0 (Sontag 1989)
    rep = fuzz(load_model("models/dscp_fails.toml"), examples=100, seed=0)
    d = next(o for o in rep.outcomes if o.id == "dscp[s1]")
    assert d.result is not None and d.result.status == "falsified"
    assert d.result.counterexample.reevaluated_margin < 0
    assert "ray_norm_r" in d.result.counterexample.extra
    dec = next(o for o in rep.outcomes if o.id == "mclf.decrease[s1]")
    assert dec.result is None  # (5) holds there (equality only at x = 0)


@pytest.mark.parametrize("hold", [False, True])
def test_gradients_over_the_read_coordinates_only_give_the_same_search(hold):
    # the robots' mclf.decrease[r1] reads 8 of 12 states' histories: the other coordinates'
    # forward differences are 0, so leaving them out does not change a bit of the result here.
    # (Elsewhere a row's features can move by an ulp with its place in the batch; the full
    # gradient turned that into ~1e-9 entries for unread coordinates, now exactly 0.)
    from certify.conditions.base import CheckSettings, relative_margin
    from certify.conditions.groups import condition_factories
    from certify.search.optimize import HistoryParametrisation

    m = load_model("models/robots.toml")
    cond = dict(condition_factories(m))["mclf.decrease[r1]"]()
    feats = list(cond.ev.features)
    st = CheckSettings()

    def objective(h):
        mm, ss, _ = cond.evaluate(h)
        return relative_margin(mm, ss, st)

    starts = sample_histories(m, 2, np.random.default_rng(3))
    kw = dict(iterations=8, hold_current=hold)
    full = minimize_margin(m, objective, starts, rng=np.random.default_rng(4), **kw)
    part = minimize_margin(m, objective, starts, rng=np.random.default_rng(4), features=feats, **kw)
    assert np.array_equal(full[1], part[1])
    assert np.array_equal(full[0].left, part[0].left) and np.array_equal(full[0].right, part[0].right)
    lo, hi = (np.full(len(m.states), -1.0), np.full(len(m.states), 1.0))
    par = HistoryParametrisation(starts.edges, len(m.states), (-0.5, 0.0), "constant", lo, hi, hold)
    live = par.live(m, feats)
    assert 0 < live.sum() < par.dim  # the thetas' pieces are not read


def test_optimiser_stops_where_told_and_returns_the_other_starts_as_they_were():
    m = load_model("models/scalar_delay.toml", overrides={"a": 0.9, "c": 0.9})
    fn = _lyap_margin(m)
    starts = sample_histories(m, 4, np.random.default_rng(0), family="constant")
    full = minimize_margin(m, fn, starts, iterations=100, rng=np.random.default_rng(3))
    seen: list[tuple[int, float]] = []

    def never(s, end, margin):
        seen.append((s, margin))
        assert end.batch == 1 and margin == fn(end)[0]
        return False

    same = minimize_margin(m, fn, starts, iterations=100, rng=np.random.default_rng(3), stop=never)
    assert [s for s, _ in seen] == [0, 1, 2, 3] and np.array_equal(same[1], full[1])
    early = minimize_margin(m, fn, starts, iterations=100, rng=np.random.default_rng(3),
                            stop=lambda s, end, margin: s == 1)
    assert np.array_equal(early[1][:2], full[1][:2])  # the starts run are as in the full search
    assert np.array_equal(early[1][2:], fn(starts)[2:])  # the others are the starts themselves
    assert np.array_equal(early[0].left[2:], starts.left[2:])
