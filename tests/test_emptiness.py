"""``mcbf.decrease[k]`` with unbounded inputs: the exact emptiness argument for
``{L_gB1 = 0} ∩ Int(S)`` (certify/prove/emptiness.py).

Known answers (hand derivations in each row): for ``B1 = 1/h``, ``L_gB1 = −(∇h)ᵀg / h²``,
so the set is empty iff ``(∇h)ᵀg`` has no zero in ``{h > 0}`` (within the region).  Planted
defects — an input map with a kernel direction along ``∇h`` somewhere in ``S``, a barrier
with an interior critical point, a denominator that vanishes in ``S`` — must never be
proved; a tampered proof file must be rejected by ``certify verify`` (exit 1).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from hypothesis import given
from hypothesis import settings as hsettings
from hypothesis import strategies as hst

from certify.cli import main
from certify.conditions.barrier import BarrierDecrease
from certify.conditions.base import CheckSettings
from certify.model.loader import load_model, loads_model
from certify.prove import ProofFile, verify_claim, verify_proof, write_proof
from certify.prove.emptiness import emptiness_target, prove_barrier_decrease, pythagorean
from certify.prove.interval import prove_positive
from certify.prove.proof_file import Claim, NotAttempted, parse_proof

ROOT = Path(__file__).resolve().parents[1]


def _q(xs) -> str:
    return "[" + ", ".join(f'"{x}"' for x in xs) + "]"


def model_text(states, f, g, h, region, *, bounds=None, name="t") -> str:
    """One subsystem, one reciprocal barrier B1 = 1/h (inputs u0, u1, …)."""
    inputs = [f"u{j}" for j in range(len(g[0]))] if g else []
    reg = "[" + ", ".join(f'["{lo}", "{hi}"]' for lo, hi in region) + "]"
    lines = ['format = "certify/1"', "[model]", f'name = "{name}"', "delay_bound = 0.1",
             "[[subsystem]]", 'name = "s1"', f"states = {_q(states)}", f"inputs = {_q(inputs)}",
             f"f = {_q(f)}", "g = [" + ", ".join(_q(r) for r in g) + "]", f"region = {reg}"]
    if bounds is not None:
        lines.append("input_bounds = [" + ", ".join(f"[{lo}, {hi}]" for lo, hi in bounds) + "]")
    lines += ["[[barrier]]", 'name = "b"', 'subsystem = "s1"', f'h = "{h}"', f'B1 = "1/({h})"',
              'eta = "s"']
    return "\n".join(lines) + "\n"


def build(*args, **kw):
    return loads_model(model_text(*args, **kw), source="test")


XY = (["x", "y"], [(-3, 3), (-3, 3)])
XYT = (["x", "y", "th"], [(-3, 3), (-3, 3), ("-pi", "pi")])

#: (id, states, f, g, h, region, a point of Int(S) where L_gB1 = 0 exactly)
DEFECTS = [
    # L_gB1 = −2y/h²: the input acts sideways only, its kernel is ∇h on the x-axis (|x| > 1)
    ("kernel_along_grad_h", XY[0], ["-1", "0"], [["0"], ["1"]], "x**2 + y**2 - 1", XY[1], (2, 0)),
    # h = 4 − |p|² has its maximum (∇h = 0) at the origin, inside S
    ("interior_critical_point", XY[0], ["0", "0"], [["1", "0"], ["0", "1"]], "4 - x**2 - y**2",
     XY[1], (0, 0)),
    # a unicycle pushing along its heading: (∇h)ᵀg = 2(x cos θ + y sin θ) = 0 for θ ⟂ p
    ("heading_perpendicular", XYT[0], ["0", "0", "0"], [["cos(th)"], ["sin(th)"], ["0"]],
     "x**2 + y**2 - 1", XYT[1], (2, 0, sp.pi / 2)),
    # N = −2x never vanishes on |x| ≥ 1, but the denominator factor (x − 2) does, at x = 2 ∈ S:
    # the reduction to numerators is not valid there, so no proof
    ("denominator_vanishes_in_S", ["x"], ["0"], [["1/(x - 2)"]], "x**2 - 1", [(-3, 3)], None),
]

#: (id, states, f, g, h, region): {L_gB1 = 0} ∩ Int(S) = ∅
EMPTY = [
    ("identity_input", XY[0], ["0", "0"], [["1", "0"], ["0", "1"]], "x**2 + y**2 - 1", XY[1]),
    # a rotating 2-input body: (∇h)ᵀg = 2 R(θ)ᵀp vanishes only at p = 0 (inside the obstacle)
    ("rotated_input", XYT[0], ["0", "0", "0"], [["cos(th)", "-sin(th)"], ["sin(th)", "cos(th)"],
                                                ["0", "0"]], "x**2 + y**2 - 1", XYT[1]),
    # an unguarded denominator factor (2x − 1) that vanishes only outside S (|x| < 1)
    ("denominator_outside_S", ["x"], ["0"], [["1/(2*x - 1)"]], "x**2 - 1", [(-3, 3)]),
    # h = (x − 2)(x + 2) is reducible: each factor of h² in the denominator is a factor of h
    ("reducible_h", ["x"], ["1"], [["1"]], "(x - 2)*(x + 2)", [(-3, 3)]),
]


def _entries_at(model, point) -> list[float]:
    t = model.derived.barriers["b"]
    sub = dict(zip(model.state_symbols, map(sp.sympify, point)))
    return [float(model.numeric(e).xreplace(sub)) for e in t.LgB1]


# --------------------------------------------------------------------------- the prover
@pytest.mark.parametrize("case", DEFECTS, ids=[c[0] for c in DEFECTS])
def test_planted_defect_is_never_proved(case):
    _, states, f, g, h, region, zero = case
    m = build(states, f, g, h, region)
    if zero is not None:  # the defect is real: a point of Int(S) where L_gB1 = 0 exactly
        sub = dict(zip(m.state_symbols, map(sp.sympify, zero)))
        assert m.numeric(m.barrier("b").h).xreplace(sub) > 0
        assert _entries_at(m, zero) == [0.0] * len(g[0])
    c = prove_barrier_decrease(m, "b")
    assert isinstance(c, Claim) and c.verdict == "not_proved" and c.certificate is None
    assert "may vanish" in c.reason and "stays undecided" in c.reason
    if case[0] == "denominator_vanishes_in_S":
        assert "denominator" in c.reason and "x=2.0" in c.reason


def test_the_reported_zero_is_where_the_set_is():
    m = build(*DEFECTS[1][1:6])  # interior critical point at the origin
    c = prove_barrier_decrease(m, "b")
    x, y = (float(s.split("=")[1]) for s in c.reason.split("around (")[1].split(")")[0].split(", "))
    assert abs(x) < 1e-2 and abs(y) < 1e-2


@pytest.mark.parametrize("case", EMPTY, ids=[c[0] for c in EMPTY])
def test_empty_set_is_proved_and_reverifies(case, tmp_path):
    _, states, f, g, h, region = case
    text = model_text(states, f, g, h, region)
    m = loads_model(text, source="test")
    c = prove_barrier_decrease(m, "b")
    assert c.verdict == "proved" and c.method == "interval_emptiness", c.reason
    assert verify_claim(m, c).ok
    # through a file and `certify verify` (the stored model text is re-parsed)
    path = write_proof(ProofFile(m.name, m.source, m.digest, m.text, {}, (c,)), tmp_path / "p.json")
    assert main(["verify", str(path), "-q"]) == 0


def test_denominator_factors_are_stated():
    m = build(*EMPTY[2][1:6])
    t = emptiness_target(m, "b")
    assert [str(f) for f in t.unguarded] == ["2*x - 1"]
    why = {d["factor"]: d["nonzero_on_IntS"] for d in t.region_json()["denominator_factors"]}
    assert why["2*x - 1"].startswith("proved")
    assert any("factor of h_b" in w for w in why.values())
    r = build(*EMPTY[3][1:6])
    tr = emptiness_target(r, "b")
    assert not tr.unguarded and sum("factor of h_b" in w for _, w in tr.guarded) == 2


@pytest.mark.parametrize("kw, needle", [
    ({"bounds": [(-1, 1)]}, "inputs are bounded"),
])
def test_not_attempted_with_bounded_inputs(kw, needle):
    m = build(["x", "y"], ["0", "0"], [["1"], ["0"]], "x**2 + y**2 - 1", XY[1], **kw)
    r = prove_barrier_decrease(m, "b")
    assert isinstance(r, NotAttempted) and needle in r.reason


def test_not_attempted_when_LgB1_is_identically_zero():
    # the input moves θ only; h reads the position: L_gB1 ≡ 0, (8) bites everywhere
    m = build(XYT[0], ["0", "0", "0"], [["0"], ["0"], ["1"]], "x**2 + y**2 - 1", XYT[1])
    r = prove_barrier_decrease(m, "b")
    assert isinstance(r, NotAttempted) and "≡ 0" in r.reason


# --------------------------------------------------------------------------- tampering
@pytest.fixture(scope="module")
def proved_doc():
    m = build(*EMPTY[1][1:6])  # rotated input: a 3-D cover with certified and outside leaves
    c = prove_barrier_decrease(m, "b")
    assert c.verdict == "proved"
    return ProofFile(m.name, m.source, m.digest, m.text, {}, (c,)).to_json()


def _leaves(node, kind, out):
    if "children" in node:
        for ch in node["children"]:
            _leaves(ch, kind, out)
    elif node.get("leaf") == kind:
        out.append(node)
    return out


def _cover(doc):
    return doc["claims"][0]["certificate"]["cover"]


def _raise_lo(doc):  # a certified leaf claims a larger lower bound than arb can show
    leaf = _leaves(_cover(doc)["tree"], "certified", [])[0]
    hi = leaf["enclosure"]["hi"]
    leaf["enclosure"]["lo"] = hi


def _negative_lo(doc):  # a stored bound that does not certify the leaf
    leaf = _leaves(_cover(doc)["tree"], "certified", [])[0]
    leaf["enclosure"]["lo"] = "-1"


def _remove_leaf(doc):
    node = _cover(doc)["tree"]
    while "children" in node["children"][1]:
        node = node["children"][1]
    node["children"].pop()


def _fake_outside(doc):  # a box inside S relabelled "outside": its h is not < 0
    leaf = _leaves(_cover(doc)["tree"], "certified", [])[-1]
    leaf.clear()
    leaf.update(leaf="outside", constraint_enclosure={"lo": "-2", "hi": "-1"})


def _weaker_constraint(doc):  # the cover claims only h ≥ 1: fewer points to cover
    c = _cover(doc)
    c["constraint"]["expr"] = sp.srepr(sp.sympify(c["constraint"]["expr_str"]) - 1)


def _edit_numerator(doc):  # state another L_gB1
    doc["claims"][0]["region"]["numerators"][0] = "x"


def _shrink_box(doc):
    _cover(doc)["box"][0] = ["-1", "3"]


#: each edit and the words of the verifier's rejection
TAMPER = [(_raise_lo, "does not contain the recomputed one"),
          (_negative_lo, "does not certify the leaf"),
          (_remove_leaf, "exactly two children"),
          (_fake_outside, "marked outside the constraint set"),
          (_weaker_constraint, "constraint differs"),
          (_edit_numerator, "stated region"),
          (_shrink_box, "does not contain the region")]


@pytest.mark.parametrize("edit, why", TAMPER, ids=[t[0].__name__.strip("_") for t in TAMPER])
def test_tampered_proof_file_is_rejected(proved_doc, edit, why, tmp_path, capsys):
    ok = tmp_path / "ok.json"
    ok.write_text(json.dumps(proved_doc))
    assert main(["verify", str(ok), "-q"]) == 0
    doc = copy.deepcopy(proved_doc)
    edit(doc)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    assert main(["verify", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "FAIL  mcbf.decrease[b]" in out and why in out


def test_a_cover_for_one_model_does_not_prove_another(proved_doc):
    # the same claim stored with a planted-defect model's text: re-derived target differs
    other = build(*DEFECTS[2][1:6])  # heading ⟂ p: same states, one input along the heading
    doc = copy.deepcopy(proved_doc)
    import hashlib

    doc["model"]["text"] = other.text
    doc["model"]["sha256"] = hashlib.sha256(other.text.encode()).hexdigest()
    rep = verify_proof(parse_proof(doc))
    assert not rep.ok and "differs" in rep.checks[0].reason


# --------------------------------------------------------------------------- the checker
FAST = CheckSettings(samples=300, seed=0, search_starts=4, search_iterations=20)


def test_plain_check_proves_an_empty_set():
    m = build(*EMPTY[0][1:6])
    r = BarrierDecrease(m, "b").check(FAST)
    assert r.status == "proved", r.message
    assert r.message.startswith("proved: (8) holds trivially with U_i = R^m")
    pe = r.evidence["proof"]
    assert pe["method"] == "interval_emptiness" and pe["reverified"] and pe["covers_domain"]
    assert pe["cover"]["leaves_certified"] > 0 and pe["cover"]["boxes_processed"] > 0
    # deterministic evidence (no wall time): same settings ⇒ same document
    assert BarrierDecrease(m, "b").check(FAST).to_json() == r.to_json()


@pytest.mark.parametrize("case", DEFECTS[:3], ids=[c[0] for c in DEFECTS[:3]])
def test_plain_check_never_proves_a_planted_defect(case):
    m = build(*case[1:6])
    r = BarrierDecrease(m, "b").check(FAST)
    assert r.status != "proved", r.message


def test_plain_check_reports_a_failed_emptiness_argument(monkeypatch):
    # sampling misses the set (pretend): the prover is asked, finds the zero, and says so
    m = build(*DEFECTS[1][1:6])
    cond = BarrierDecrease(m, "b")
    monkeypatch.setattr(cond, "_domain", lambda settings, rng: cond.domain_samples(0, rng)[:0])
    r = cond.check(FAST)
    assert r.status == "inconclusive"
    assert "did not succeed" in r.message and "may vanish" in r.message
    assert r.evidence["emptiness_proof"]["verdict"] == "not_proved"


def test_check_prove_merges_the_claim_as_a_full_proof(tmp_path):
    from certify.conditions.registry import check_model

    m = build(*EMPTY[0][1:6])
    rep = check_model(m, FAST, prove=True, proof_out=tmp_path / "p.json")
    r = next(c for c in rep.conditions if c.id == "mcbf.decrease[b]")
    assert r.status == "proved" and r.evidence["proof"]["covers_domain"] is True
    assert "interval_emptiness" in r.message and "plain check proved it in-process too" in r.message
    assert main(["verify", str(tmp_path / "p.json"), "-q"]) == 0


def test_robots_barrier_decrease_proved(tmp_path):
    m = load_model(ROOT / "models" / "robots.toml")
    c = prove_barrier_decrease(m, "r2_o1")
    assert c.verdict == "proved", c.reason
    st = c.certificate["cover"]["stats"]
    assert st["leaves_outside"] > 0 and st["leaves_certified"] > 0
    reg = c.region
    assert reg["variables"] == ["px2", "py2", "th2"]
    assert {d["nonzero_on_IntS"] for d in reg["denominator_factors"]} == {
        "a nonzero constant", "a factor of h_r2_o1, and h_r2_o1 > 0 on Int(S)"}
    assert verify_claim(m, c).ok
    # the derived L_gB1 really is nonzero off the obstacle centre (spot check)
    assert np.linalg.norm(_entries_robot(m, "r2_o1", (1.0, 1.0, 0.3))) > 0


def _entries_robot(m, name, p):
    t = m.derived.barriers[name]
    syms = [s for s in m.state_symbols if str(s) in ("px2", "py2", "th2")]
    sub = dict(zip(syms, map(sp.nsimplify, p)))
    return [float(m.numeric(e).xreplace(sub)) for e in t.LgB1]


def test_proof_file_text_is_the_same_document_with_one_line_trees(proved_doc):
    from certify.prove.proof_file import dumps_proof

    proof = parse_proof(proved_doc)
    text = dumps_proof(proof)
    assert json.loads(text) == json.loads(json.dumps(proof.to_json()))
    tree_line = next(ln for ln in text.splitlines() if '"tree":' in ln)
    assert tree_line.strip().startswith('"tree": {"split":')  # the tree on one line
    # writing does not touch the claim's own certificate
    assert isinstance(proof.claims[0].certificate["cover"]["tree"], dict)


def test_stored_enclosures_are_short_outward_decimals(proved_doc):
    from fractions import Fraction

    leaf = _leaves(_cover(proved_doc)["tree"], "certified", [])[0]
    lo, hi = leaf["enclosure"]["lo"], leaf["enclosure"]["hi"]
    assert set(leaf["enclosure"]) == {"lo", "hi"} and len(lo) <= 14 and len(hi) <= 14
    assert 0 < Fraction(lo) < Fraction(hi)


# ---- sin² + cos² = 1 before the cover, and variables the cover does not split
_px, _py, _th, _ph = sp.symbols("px py th ph")


def _rotated_sum(cx, cy) -> sp.Expr:
    """The robots' Σ_j N_j²: (p − c) read in three directions 120° apart, turned by θ."""
    dirs = [(sp.cos(_th + k * 2 * sp.pi / 3), sp.sin(_th + k * 2 * sp.pi / 3)) for k in range(3)]
    return sp.Add(*[(16 * ((_px - cx) * u + (_py - cy) * v)) ** 2 for u, v in dirs])


@hsettings(max_examples=20, deadline=None)
@given(cx=hst.fractions(-2, 2, max_denominator=50), cy=hst.fractions(-2, 2, max_denominator=50),
       x=hst.floats(-3, 3), y=hst.floats(-3, 3), t=hst.floats(-3, 3))
def test_pythagorean_is_the_same_function_and_drops_the_angle(cx, cy, x, y, t):
    e = sp.expand_trig(_rotated_sum(sp.Rational(cx), sp.Rational(cy)))
    r = pythagorean(e)
    assert _th not in r.free_symbols  # 384((p_x − c_x)² + (p_y − c_y)²)
    at = {_px: x, _py: y, _th: t}
    assert abs(float(e.xreplace(at)) - float(r.xreplace(at))) <= 1e-9 * (1 + abs(float(r.xreplace(at))))


def test_pythagorean_leaves_what_it_cannot_improve():
    keep = [sp.sin(_th) * _px + _py, sp.sin(_th) ** 2 + _px / sp.cos(_th),  # still reads θ / not polynomial
            (sp.sin(_th) ** 2 + sp.cos(_th) ** 2) * (_px ** 2 + _px * _py + 1)]  # a cross term
    for e in keep:
        assert pythagorean(e) == e
    e = (sp.sin(_th) ** 2 + sp.cos(_th) ** 2) * (3 * _px ** 2 - 6 * _px + 2 * _py ** 2 + 5)
    assert sp.expand(pythagorean(e) - (3 * (_px - 1) ** 2 + 2 * _py ** 2 + 2)) == 0
    assert pythagorean(e).count(_px) == 1  # completed: p_x once, not p_x² and p_x apart


def test_a_variable_the_margin_does_not_read_is_not_split():
    box = {_px: (-2, 2), _py: (-2, 2), _ph: (-3, 3)}
    proof = prove_positive(_px ** 2 + _py ** 2, box, constraint=_px ** 2 + _py ** 2 - sp.Rational(1, 4))
    assert proof.proved

    def splits(node):
        if "split" in node:
            yield node["split"]["var"]
            for c in node["children"]:
                yield from splits(c)
    used = set(splits(proof.tree))
    assert used and "ph" not in used
