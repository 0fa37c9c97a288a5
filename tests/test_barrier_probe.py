"""``mcbf.decrease`` with ``U_i = R^m``: the probe schedule of ``BarrierDecrease.PROBE``.

A leading slice of the sample is projected onto ``{L_gB1 = 0}`` first; only when none of it
reaches the set does the exact emptiness argument (eq. (8) holds trivially on an empty set)
run before the rest of the sample.  The schedule must never change a verdict: an empty set is
still proved, and a set the slice misses is still found by the whole sample.
"""

from __future__ import annotations

import copy

from certify.conditions.barrier import BarrierDecrease, InteriorDraw, interior_samples
from certify.conditions.base import CheckSettings
from certify.model.loader import loads_model
from certify.prove.emptiness import prove_barrier_decrease

#: more samples than the probe draws
SETTINGS = CheckSettings(samples=2400, seed=0, search_starts=4, search_iterations=20)


def _model(f: str, g: str, h: str, region: str, states: str = '["x"]', inputs: str = '["u0"]') -> str:
    return "\n".join([
        'format = "certify/1"', "[model]", 'name = "probe"', "delay_bound = 0.1",
        "[[subsystem]]", 'name = "s1"', f"states = {states}", f"inputs = {inputs}", f"f = {f}",
        f"g = {g}", f"region = {region}",
        "[[barrier]]", 'name = "b"', 'subsystem = "s1"', f'h = "{h}"', f'B1 = "1/({h})"', 'eta = "s"',
    ]) + "\n"


#: a rotating body, ``(∇h)ᵀg = 2R(θ)ᵀp`` vanishes only at p = 0, inside the obstacle: empty set
EMPTY = _model('["0", "0", "0"]', '[["cos(th)", "-sin(th)"], ["sin(th)", "cos(th)"], ["0", "0"]]',
               "x**2 + y**2 - 1", '[["-3", "3"], ["-3", "3"], ["-pi", "pi"]]', '["x", "y", "th"]',
               '["u0", "u1"]')
#: ``L_gB1 = −(x − r)(x + 1)/x²`` with ``r = 10⁻⁵``: the set meets Int(S) = (0, 3] only at
#: ``x = r``, next to ∂S; Gauss–Newton from a far draw runs to the box edge, only the
#: histories moved near ∂S reach it, and there ``L_fB1 = 1/x²`` breaks (8)
CORNER = _model('["-1"]', '[["(x - 1/100000)*(x + 1)"]]', "x", '[["-3", "3"]]')


def _without_probe(cond: BarrierDecrease) -> BarrierDecrease:
    cond.PROBE = 10**9  # the instance only: every draw is projected, as without the schedule
    return cond


def test_interior_draw_is_interior_samples():
    m = loads_model(EMPTY, source="test")
    rng = SETTINGS.rng("t")
    a = interior_samples(m, 500, copy.deepcopy(rng))
    d = InteriorDraw(m, 500, rng)
    b = d.samples(rng)
    assert a.batch == b.batch and (a.value_at(0.0) == b.value_at(0.0)).all()
    assert (a.left == b.left).all() and (a.right == b.right).all()
    assert (d.far.value_at(0.0) == b.value_at(0.0)[: d.far.batch]).all()


def test_empty_set_is_proved_after_the_probe():
    m = loads_model(EMPTY, source="test")
    r = BarrierDecrease(m, "b").check(SETTINGS)
    assert r.status == "proved", r.message
    proj = r.evidence["projection"]
    assert proj["histories_projected"] == BarrierDecrease.PROBE and proj["reached_set"] == 0
    assert proj["sample_not_drawn"] == SETTINGS.samples
    # the message states what was projected and what was not (never "from each sample")
    assert f"a probe of {BarrierDecrease.PROBE} histories drawn in Int(S)" in r.message
    assert "neither drawn nor projected" in r.message and "from each sample" not in r.message
    # the same proof as when every draw is projected first
    full = _without_probe(BarrierDecrease(m, "b")).check(SETTINGS)
    assert full.status == "proved" and "from each sample" in full.message
    assert full.evidence["proof"] == r.evidence["proof"]
    assert BarrierDecrease(m, "b").check(SETTINGS).to_json() == r.to_json()


def test_a_set_the_probe_misses_is_still_found():
    m = loads_model(CORNER, source="test")
    cond = BarrierDecrease(m, "b")
    rng = SETTINGS.rng(cond.id)
    probe = InteriorDraw(m, cond.PROBE, copy.deepcopy(rng), near_fraction=0.0).far
    assert probe.batch == cond.PROBE
    assert cond._onto_set(probe).batch == 0  # the probe sees nothing
    draw = InteriorDraw(m, SETTINGS.samples, rng)
    assert cond._onto_set(draw.samples(rng)).batch > 0  # the whole sample reaches the set
    claim = prove_barrier_decrease(m, "b")
    assert claim.verdict == "not_proved"  # the argument cannot prove a non-empty set empty
    r = cond.check(SETTINGS)
    assert r.status == "falsified", r.message
    # byte-identical to the check without the probe
    assert _without_probe(BarrierDecrease(m, "b")).check(SETTINGS).to_json() == r.to_json()
