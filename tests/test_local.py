"""Local checking of mclf.bounds, mclf.decrease and dscp (issue 9): the full checker's verdicts.

Known answers: the family ``models/ring.toml`` at ``p = 8`` is ``tests/data/ring_explicit.toml``
written out, so local checking of the family must give the full checker's verdicts on the
explicit ring; a defect planted in one instance through a per-index parameter is caught at
that index and not elsewhere (and, through the gains, where the paper's conditions say it
propagates).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from certify.conditions import (
    _lyapunov_bounds,
    _lyapunov_decrease,
    _lyapunov_dscp,
    lyapunov,
    rules,
    small_gain,
)
from certify.conditions.base import CheckSettings
from certify.conditions.implied import dscp_from_decrease
from certify.conditions.local import LOCAL_KINDS, check_family_local, structures
from certify.model.loader import load_model, loads_model

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
RING = ROOT / "models" / "ring.toml"

# A ring (as models/ring.toml) whose subsystems carry three per-index parameters, all 1 by
# default: w scales V_i2, r is ρ̄_i, k enters the input gain g_i = k_i + x_i².
#   w_i = −1: V_i2 < 0 — Def. 4(i) fails at i; V_i < 0 then enters a_{i±1} through
#             −γ̄ V_i, and (5) fails at i±1 on {x_{i±1} = 0} when φ_{i±1}, φ_{i∓2} ≈ 0;
#             (5) fails at i too (a_i = (ρ̄_i − λ)V_i2 + … > 0 on {x_i = 0} once V_i2 < 0).  At
#             each of the three, the ray λψ of a counterexample ψ on {x_j = 0} keeps b_j = 0 < a_j
#             (a_j a form of degree 2), so r_j = +∞ in every ball: Def. 5 fails there as well;
#   k_i = 0:  b_i = 2x_i³ vanishes faster than a_i: Def. 5 fails at i only ({b_i = 0} is still
#             {x_i = 0}, so (5) holds);
#   r_i = 2:  ρ̄_i > λ: on {x_i = 0}, a_i = (ρ̄_i − λ)V_i2 − … > 0, (5) fails at i only, and
#             with it Def. 5 at i (r_i = +∞ along the ray of that counterexample, as for w).
DEFECTS = '''format = "certify/1"
[model]
name = "ring_defects"
delay_bound = 0.5
[parameters]
p = 6
a = 1.0
c = 0.8
tau = 0.5
beta = 0.5
lam = 1.5
gbar = 0.3
[[subsystem]]
count = "p"
name = "n{i}"
states = ["x{i}"]
inputs = ["u{i}"]
parameters = { w = [1, 1, 1, 1, 1, 1], r = [1, 1, 1, 1, 1, 1], k = [1, 1, 1, 1, 1, 1] }
f = ["-a*x{i} + (c/2)*(delay(x{i-1}, tau) + delay(x{i+1}, tau))"]
g = [["k + x{i}**2"]]
region = [[-2.0, 2.0]]
[[lyapunov]]
count = "p"
subsystem = "n{i}"
V1 = "x{i}**2"
V2 = "w*beta*integral(exp(lam*theta)*x{i}**2, -tau, 0)"
rho = "r*s"
gamma = { "n{i-1}" = "gbar*s", "n{i+1}" = "gbar*s" }
'''

#: (planted defect, the conditions that must fail — every other one passes or is proved)
PLANTED = [
    ({}, set()),
    ({"n3.w": -1}, {"mclf.bounds[n3]", "mclf.decrease[n2]", "mclf.decrease[n3]", "mclf.decrease[n4]",
                    "dscp[n2]", "dscp[n3]", "dscp[n4]"}),
    ({"n3.k": 0}, {"dscp[n3]"}),
    ({"n3.r": 2}, {"mclf.decrease[n3]", "dscp[n3]"}),
]


def _full(model, settings):
    """The full checker on the (explicit) model: its Lyapunov-side and small-gain conditions,
    with the step both checkers end on (Def. 5 re-examined where (5) fails on {b_i = 0})."""
    conds = [*lyapunov.conditions(model),
             *(c for c in small_gain.conditions(model) if c.kind == "mclf.small_gain")]
    return {r.id: r for r in dscp_from_decrease(model, [c.check(settings) for c in conds], settings)}


def _local(model, settings):
    res = check_family_local(model, settings, kinds=LOCAL_KINDS)
    return {r.id: r for r in dscp_from_decrease(model, res, settings)}


@pytest.mark.parametrize(("overrides", "failing"), [
    pytest.param(*PLANTED[0], id="none"),
    pytest.param(*PLANTED[1], id="w3", marks=pytest.mark.slow),
    pytest.param(*PLANTED[2], id="k3", marks=pytest.mark.slow),
    pytest.param(*PLANTED[3], id="r3"),
])
def test_planted_defect_is_caught_at_its_index_and_not_elsewhere(overrides, failing):
    m = loads_model(DEFECTS, overrides=overrides)
    res = _local(m, CheckSettings(samples=400, seed=0))
    assert len(res) == 3 * 6 + 1
    bad = {i for i, r in res.items() if r.status not in ("passed", "proved")}
    assert bad == failing, {i: res[i].message for i in bad ^ failing}
    for i in failing:
        r = res[i]
        assert r.status == "falsified" and r.evidence["checker"] == "local"
        if r.counterexample is not None:  # re-evaluated, in the instance's own names
            assert r.counterexample.reevaluated_margin < 0
            assert r.counterexample.extra["neighbourhood"][0] == "x" + r.subject[1:]
    assert res["mclf.small_gain"].status == "proved"


def _cases():
    s = CheckSettings(samples=400, seed=0, search_iterations=20)
    # the whole ring through the full checker costs about a minute: with the slow tests
    # (family_mixed below keeps a network in the default run)
    yield pytest.param(RING, DATA / "ring_explicit.toml", {}, s, id="ring8", marks=pytest.mark.slow)
    for ov, name in (({"lam": 0.5}, "ring8-lam"), ({"beta": -0.5}, "ring8-beta")):
        yield pytest.param(RING, DATA / "ring_explicit.toml", ov, s, id=name, marks=pytest.mark.slow)
    for ov, _ in PLANTED[1:]:
        yield pytest.param(DEFECTS, DEFECTS, ov, s, id="defects-" + next(iter(ov)), marks=pytest.mark.slow)
    small = CheckSettings(samples=1500, seed=0, search_iterations=60)
    scalar = ROOT / "models" / "scalar_delay.toml"
    for path, ov in ((scalar, {}), (scalar, {"b": 3}), (scalar, {"c": -1}), (DATA / "dscp_fails.toml", {}),
                     (DATA / "dscp_holds.toml", {}), (DATA / "bounds_alpha.toml", {}),
                     (DATA / "bounds_alpha.toml", {"q2": 2.5}), (DATA / "bounds_alpha.toml", {"q1": 1.5}),
                     (ROOT / "models" / "delay_margin.toml", {}), (DATA / "family_mixed.toml", {})):
        yield pytest.param(path, path, ov, small, id=f"{path.stem}{''.join(f'-{k}' for k in ov)}")


def _load(src, ov):
    return loads_model(src, overrides=ov) if isinstance(src, str) else load_model(src, overrides=ov)


@pytest.mark.parametrize(("local_src", "explicit_src", "overrides", "settings"), list(_cases()))
def test_local_verdicts_equal_the_full_checkers_on_the_explicit_model(local_src, explicit_src, overrides,
                                                                       settings):
    fam, explicit = _load(local_src, overrides), _load(explicit_src, overrides)
    loc, full = _local(fam, settings), _full(explicit, settings)
    assert list(loc) == list(full)  # same ids, same order
    diff = {i: (loc[i].status, full[i].status, loc[i].message, full[i].message) for i in full
            if loc[i].status != full[i].status}
    assert not diff, diff
    for i, r in loc.items():
        if r.kind == "mclf.bounds":  # the full checker's sample counts (region half + 3 shells)
            assert r.samples == full[i].samples


def test_each_kind_reads_its_own_neighbourhood_with_per_index_parameters_as_inputs():
    m = loads_model(DEFECTS)
    (b,) = structures(m, "mclf.bounds")
    (d,) = structures(m, "mclf.decrease")
    (s,) = structures(m, "dscp")
    assert b.representative == d.representative == "n4"
    assert b.slots[0] == ("n1",) and d.slots[0] == s.slots[0] == ("n1", "n6", "n2")
    assert [str(p) for p in b.params] == ["n4.w"]  # V_4 reads its own w only
    assert [str(p) for p in d.params] == ["n4.w", "n4.r", "n4.k", "n3.w", "n5.w"]
    m3 = loads_model(DEFECTS, overrides={"n3.w": -1})
    (d3,) = structures(m3, "mclf.decrease")
    # instance n2's neighbour n3 (slot "i+1" = the representative's n5) carries w = −1
    assert d3.param_values[1].tolist() == [1, 1, 1, 1, -1]
    assert d3.constraint  # unbounded input: (5) on {b_i = 2x_i(k_i + x_i²) = 0}


@pytest.mark.slow
def test_counterexamples_are_in_the_instances_own_names():
    m = loads_model(DEFECTS, overrides={"n3.w": -1, "n5.k": 0})
    res = _local(m, CheckSettings(samples=400, seed=1))
    cex = res["mclf.bounds[n3]"].counterexample
    assert set(cex.states) == {"x3"} and any("x3" in k for k in cex.features)
    assert res["dscp[n5]"].status == "falsified"
    dc = res["dscp[n5]"].counterexample
    assert set(dc.states) == {"x5", "x4", "x6"}
    assert res["dscp[n5]"].evidence["sup_r"][-1] > 1.0  # r_5 = a_5/|2x_5³| grows as δ → 0


def _doc(results) -> str:
    return json.dumps([r.to_json() for r in results], sort_keys=True)


def test_all_kinds_independent_of_chunk_size_order_and_block_grouping():
    # p = 66: two instance blocks; 1030 samples: two sample units per block for every kind (a
    # block's units in separate chunks are merged, then searched by a finishing task)
    m = load_model(RING, overrides={"p": 66})
    s = CheckSettings(samples=1030, seed=5, search_iterations=4)
    a = check_family_local(m, s, kinds=LOCAL_KINDS, chunk=1 << 22)
    b = check_family_local(m, s, kinds=LOCAL_KINDS, chunk=1)
    c = check_family_local(m, s, kinds=LOCAL_KINDS, chunk=5000,
                           map_chunks=lambda fn, xs: reversed([fn(x) for x in xs]))
    assert _doc(a) == _doc(b) == _doc(c)
    assert {r.kind for r in a} == set(LOCAL_KINDS)


def test_bounds_definiteness_and_dscp_curve_evidence():
    m = load_model(RING, overrides={"p": 5})
    res = _local(m, CheckSettings(samples=900, seed=0))
    b = res["mclf.bounds[n2]"]
    assert b.status == "passed" and "V_i(x*) = 0" in b.message and "grows along" in b.message
    d = res["dscp[n2]"]
    curve = np.array(d.evidence["sup_r"])
    assert d.status == "passed" and curve.size == 9 and curve[-1] <= 1e-7 < curve[0]
    assert d.evidence["neighbourhood"] == ["n2", "n1", "n3"]


def test_verdict_rules_are_the_full_checkers_functions():
    """One implementation of each rule: local checking decides by the full checker's array-level rules."""
    from certify.conditions.local import bounds, decrease, dscp

    # the local kinds read the rules through the full checker's module, and keep no copies
    assert bounds.rules is rules and decrease.rules is rules and dscp.rules is rules
    for name in ("dscp_effort", "dscp_surrogate", "dscp_verdict", "dscp_epsilon_margin", "dscp_curve_text",
                 "dscp_samples_per_shell", "bounds_checks", "bounds_check_scale", "bounds_radial_growth",
                 "bounds_equilibrium_fails", "bounds_strata", "bounds_sphere_points", "relative_margin"):
        for checker in (lyapunov, _lyapunov_bounds, _lyapunov_decrease, _lyapunov_dscp):
            assert getattr(rules, name) is getattr(checker, name, getattr(rules, name)), name
        assert not any(hasattr(m, name) for m in (bounds, decrease, dscp)), name
    assert not any(hasattr(m, "_effort") or hasattr(m, "_surrogate") for m in (bounds, decrease, dscp))
    # known answers of the curve rule (Def. 5): falls by 10³ and not rising at the end — passed;
    # bounded away over the last three shells — ε = ½ min of them; else neither
    falls = [1.0 * 10.0 ** -k for k in range(9)]
    assert rules.dscp_verdict(falls).status == "passed"
    assert rules.dscp_verdict([0.0] * 9).status == "passed"
    v = rules.dscp_verdict([1.0] * 6 + [0.4, 0.5, 0.6])
    assert v.status == "bounded" and v.epsilon == 0.2
    assert rules.dscp_verdict([1.0] * 8 + [np.inf]).epsilon == 0.5  # inf: b_i = 0 < a_i
    assert rules.dscp_verdict([1.0] * 6 + [0.01] * 3).status == "neither"
    assert rules.bounds_radial_growth([1.0, 1e6, 1e12]) and not rules.bounds_radial_growth([1, 2, 3])
    assert [q for _, q in rules.bounds_checks(None, None)] == ["V", "V2"]
    assert [q for _, q in rules.bounds_checks(sp.Symbol("a"), sp.Symbol("b"))] == ["lo", "hi"]


def test_same_model_from_another_path_gives_the_same_results(tmp_path):
    # the random streams are named after the structure, not after the file it was read from
    copy = tmp_path / "elsewhere.toml"
    copy.write_text(RING.read_text())
    s = CheckSettings(samples=200, seed=2, search_iterations=4)
    a = check_family_local(load_model(RING, overrides={"p": 5}), s, kinds=LOCAL_KINDS)
    b = check_family_local(load_model(copy, overrides={"p": 5}), s, kinds=LOCAL_KINDS)
    assert _doc(a) == _doc(b)


def test_kinds_are_validated():
    from certify.errors import UsageError

    m = load_model(RING, overrides={"p": 3})
    with pytest.raises(UsageError, match="not a local kind"):
        check_family_local(m, CheckSettings(samples=16), kinds=["mcbf.bounds"])
    with pytest.raises(UsageError, match="must be one of"):
        structures(m, "sliding.boundary")


def test_cli_checks_a_family_locally(tmp_path, capsys):
    from certify.cli import main

    out = tmp_path / "r.json"
    code = main(["check", str(RING), "--set", "p=12", "--samples", "200", "--quiet", "--json", str(out)])
    assert code == 0
    doc = json.loads(out.read_text())
    assert doc["summary"] == {"proved": 1, "passed": 36, "falsified": 0, "inconclusive": 0}
    assert doc["checker"]["local"] == sorted(LOCAL_KINDS)
    assert "checked locally" in capsys.readouterr().err
    assert main(["check", str(RING), "--set", "p=12", "--samples", "50", "--jobs", "2", "--quiet"]) == 2
    assert "--workers N" in capsys.readouterr().err


def test_cli_summarises_a_large_family_per_kind(capsys):
    from certify.cli import main
    from certify.report.limits import MAX_TABLE_ROWS

    p = MAX_TABLE_ROWS // 3 + 1  # 3p + 1 conditions: more than a table shows
    assert main(["check", str(RING), "--set", f"p={p}", "--samples", "300", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert f"{3 * p + 1} conditions, 0 not proved or passed" in out
    assert "mclf.decrease[n1]" not in out and "mclf.decrease" in out  # per kind, not per condition
