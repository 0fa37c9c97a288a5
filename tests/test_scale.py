"""Local checking of families (issue 9): known answers, chunk independence, shared structures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from certify.conditions.base import CheckSettings
from certify.conditions.local import check_family_local, structures
from certify.model.loader import load_model

ROOT = Path(__file__).resolve().parents[1]
RING_FAMILY = ROOT / "models" / "ring.toml"
MIXED = ROOT / "tests" / "data" / "family_mixed.toml"


def _doc(results) -> str:
    return json.dumps([r.to_json() for r in results], sort_keys=True)


def test_ring_known_answers_and_ids():
    m = load_model(RING_FAMILY)
    res = check_family_local(m, CheckSettings(samples=1500, seed=1))
    ids = [r.id for r in res]
    assert ids == [f"mclf.decrease[n{i}]" for i in range(1, 9)] + ["mclf.small_gain"]
    assert all(r.status == "passed" and r.samples == 1500 for r in res[:-1])
    assert all(r.worst_margin >= 0 for r in res[:-1])
    sg = res[-1]
    assert sg.status == "proved" and sg.evidence["spectral_radius"] == pytest.approx(0.6)
    # one structure: the eight nodes share one compiled evaluator
    (st,) = structures(m)
    assert st.instances == tuple(f"n{i}" for i in range(1, 9))
    assert st.slots[0] == ("n1", "n8", "n2") and st.slots[7] == ("n8", "n7", "n1")


def test_small_gain_falsified_past_the_border():
    m = load_model(RING_FAMILY, overrides={"gbar": 0.6, "p": 50})
    res = check_family_local(m, CheckSettings(samples=64, seed=0, search=False))
    assert res[-1].status == "falsified"
    assert res[-1].evidence["spectral_radius"] == pytest.approx(1.2)


def test_decrease_falsified_with_a_reevaluated_local_counterexample():
    # λ < ρ̄: a_i = −βe^{−λτ}x_i(t−τ)² + (ρ̄ − λ)V_i2 − γ̄(V_{i−1} + V_{i+1}) > 0 for some histories
    m = load_model(RING_FAMILY, overrides={"lam": 0.5, "p": 5})
    res = check_family_local(m, CheckSettings(samples=512, seed=0))
    dec = [r for r in res if r.kind == "mclf.decrease"]
    assert all(r.status == "falsified" for r in dec)
    cex = dec[2].counterexample
    assert set(cex.states) == {"x3", "x2", "x4"}  # instance n3's own neighbourhood, its names
    assert cex.reevaluated_margin < 0
    assert abs(cex.points["0.0"]["x3"]) < 1e-12  # on {b_3 = 2 x_3 = 0}


def test_results_do_not_depend_on_chunk_size_or_chunk_order():
    m = load_model(RING_FAMILY, overrides={"p": 70})
    s = CheckSettings(samples=1100, seed=3, search_iterations=5)
    a = check_family_local(m, s, chunk=1 << 20)
    b = check_family_local(m, s, chunk=1)
    c = check_family_local(m, s, chunk=5000, map_chunks=lambda fn, xs: reversed([fn(x) for x in xs]))
    assert _doc(a) == _doc(b) == _doc(c)
    d = check_family_local(m, CheckSettings(samples=1100, seed=4, search_iterations=5))
    assert _doc(a) != _doc(d)  # the seed matters


def test_per_index_parameters_are_evaluator_inputs():
    m = load_model(MIXED)
    sts = structures(m)
    fam = next(st for st in sts if len(st.instances) > 1)
    assert fam.instances == ("n1", "n2", "n3", "n4")
    # the representative's k and its neighbours' (their V_j = k_j x_j² + v_j² enter a_i): inputs
    assert [str(p) for p in fam.params] == ["n3.k", "n2.k", "n4.k"]
    assert np.array_equal(fam.param_values, [[1, 4, 2], [2, 1, 3], [3, 2, 4], [4, 3, 1]])
    assert np.array_equal(fam.hi[:, 0], [1.0, 2.0, 3.0, 4.0])  # x_i ∈ [−k_i, k_i]
    res = check_family_local(m, CheckSettings(samples=256, seed=0, search_iterations=5))
    assert [r.id for r in res] == ["mclf.decrease[hub]", *(f"mclf.decrease[n{i}]" for i in range(1, 5)),
                                   "mclf.small_gain"]
    # hub: V = z², b = 2z; on z = 0 every term vanishes (a = 0): passed, with equality noted.
    # n_i: on {b_i = 2v_i = 0}, a_i = x_i² − x_i(t−τ)² + (k_i/2)V_i − Σ γ V_j > 0 for large x_i.
    status = {r.id: r.status for r in res}
    assert status.pop("mclf.decrease[hub]") == "passed"
    assert status.pop("mclf.small_gain") == "proved"
    assert set(status.values()) == {"falsified"}
