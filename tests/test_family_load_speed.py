"""Loading a large family fast must not change the model (certify.model.family, issue 9).

The fast path parses one representative and renames it, reusing the shape of one renamed
expression for every instance whose new names compare alike, label templates for renamed
integrals, and one parse of a numeric ``initial``.  Known answer: parsing every instance
on its own (the path taken when no representative exists), forced here.  "The same" is
strict: sympy trees with their argument order, feature labels and feature-table order.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import sympy as sp

import certify.model.family as family
from certify.errors import ModelError
from certify.model.expr import ExprContext, eval_tree, parse_expr, parse_tree
from certify.model.family import Template
from certify.model.loader import load_model, loads_model

ROOT = Path(__file__).resolve().parents[1]
RING = ROOT / "models" / "ring.toml"
MIXED = ROOT / "tests" / "data" / "family_mixed.toml"

# Names crossing a decade (x9 < x10 compare the other way round than 9 < 10) and the wrap,
# signs sympy canonicalises by comparing names (sin, abs of a difference), Max, atan2,
# integrals over two states and a local parameter, double integrals, per-index arrays, a
# numeric initial (standalone placeholders, and one glued to digits), barriers, sliding.
ADVERSARIAL = '''format = "certify/1"
[model]
name = "adv"
delay_bound = 1.0
[parameters]
p = 12
a = 2.0
tau = 0.5
t2 = 0.25
g = 0.1

[[subsystem]]
name = "hub"
states = ["z"]
inputs = ["w"]
f = ["-a*z + g*x1 + g*delay(z, tau)"]
g = [["1"]]

[[subsystem]]
count = "p"
name = "n{i}"
states = ["x{i}", "y{i}"]
inputs = ["u{i}"]
parameters = { k = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0], c = 0.5 }
f = ["y{i} - sin(x{i} - x{i+1}) + abs(x{i-1} - x{i}) + max(x{i}, y{i+1}) - delay(z, tau)",
     "-k*x{i} - c*y{i} + g*(delay(x{i-1}, tau) - delay(y{i+1}, t2)) + atan2(y{i}, x{i+2})"]
g = [["exp(-x{i+1})"], ["1 + x{i}**2/(1 + y{i+1}**2) + sqrt(1 + x{i}**2) - x{i}*x{i+1}/(2 + y{i-1}**2)"]]
region = [["-k", "k"], [-1.0, 1.0]]
initial = ["(-1)**{i} * cos(theta) + {i}/10", "k*theta + 1{i}/1000"]

[[lyapunov]]
subsystem = "hub"
V1 = "z**2"
rho = "s"

[[lyapunov]]
count = "p"
subsystem = "n{i}"
V1 = "k*x{i}**2 + y{i}**2 - x{i}*y{i}/4"
V2 = "integral(exp(k*theta)*(x{i}*y{i} + x{i}**2), -tau, 0) + double_integral(y{i}**2, t2)"
rho = "k*s/2"
gamma = { "n{i-1}" = "g*s", "n{i+1}" = "g*s", hub = "g*s" }

[[barrier]]
count = "p"
name = "b{i}"
subsystem = "n{i}"
h = "4 - x{i}**2 - x{i+1}**2"
B1 = "1/(4 - x{i}**2 - x{i+1}**2)"
B2 = "integral(x{i+1}*y{i}, -tau, 0) + double_integral(z**2 + y{i-1}**2, t2) + integral(z**2, -tau, 0)"
eta = "s"
chi = { "b{i+1}" = "s/10" }

[[sliding]]
count = "p"
subsystem = "n{i}"
U = "V + b{i} - b{i+1}/2"
'''

# x* per index and no initial: the default initial history is each instance's own x*
EQUILIBRIUM = '''format = "certify/1"
[model]
name = "eq"
delay_bound = 1.0
[parameters]
p = 4
[[subsystem]]
count = "p"
name = "n{i}"
states = ["x{i}"]
parameters = { e = [0.1, 0.2, 0.3, 0.4] }
f = ["-(x{i} - e) + 0.1*(x{i+1} - x{i})"]
equilibrium = ["e"]
'''


def _tree(e):
    """A sympy expression as nested tuples, argument order included (``==`` is, srepr is not)."""
    if isinstance(e, sp.Basic):
        if e.is_Symbol:
            return ("Symbol", e.name, tuple(sorted(e.assumptions0.items())))
        if not e.args:
            return (type(e).__name__, sp.srepr(e))
        return (type(e).__name__, tuple(_tree(a) for a in e.args))
    if isinstance(e, list | tuple):
        return tuple(_tree(x) for x in e)
    if isinstance(e, dict):
        return tuple((k if isinstance(k, str) else _tree(k), _tree(v)) for k, v in e.items())
    return e


def _dump(m) -> list:
    out = []
    for s in m.subsystems:
        out.append(("subsystem", s.name, s.states, s.inputs, _tree(s.symbols), _tree(s.f), _tree(list(s.g)),
                    s.g.shape, _tree(s.equilibrium), s.output, _tree(s.input_bounds), _tree(s.region),
                    s.region_given, _tree(s.initial), _tree(s.parameters)))
    for ly in m.lyapunov:
        out.append(("lyapunov", ly.subsystem, _tree(ly.V1), _tree(ly.V2), _tree(ly.rho), _tree(ly.gamma),
                    _tree(ly.alpha1), _tree(ly.alpha2)))
    for b in m.barriers:
        out.append(("barrier", b.name, b.subsystem, _tree(b.h), _tree(b.B1), _tree(b.B2), _tree(b.eta),
                    _tree(b.chi), _tree(b.alpha1), _tree(b.alpha2)))
    for sl in m.sliding:
        out.append(("sliding", sl.subsystem, _tree(sl.U), sl.barriers))
    out.append(("values", sorted((k.name, sp.srepr(v)) for k, v in m.values.items())))
    return out


def _features(m) -> list:
    ft = m.features
    return [(s.name, ft.feature(s)) for s in ft.symbols()]


def _load_both(monkeypatch, load):
    fast = load()
    assert all(f.representative is not None for f in fast.families)
    with monkeypatch.context() as mp:
        mp.setattr(Template, "representative", lambda self: None)
        slow = load()
    assert all(f.representative is None for f in slow.families)
    return fast, slow


@pytest.mark.parametrize("load", [
    pytest.param(lambda: load_model(RING), id="ring-p8"),
    pytest.param(lambda: load_model(RING, overrides={"p": 23}), id="ring-p23"),
    pytest.param(lambda: load_model(MIXED), id="mixed"),
    pytest.param(lambda: loads_model(ADVERSARIAL), id="adversarial"),
    pytest.param(lambda: loads_model(EQUILIBRIUM), id="equilibrium"),
])
def test_fast_path_builds_the_model_parsing_every_instance_builds(monkeypatch, load):
    fast, slow = _load_both(monkeypatch, load)
    assert fast.states == slow.states
    assert _dump(fast) == _dump(slow)
    for a, b in zip(fast.subsystems, slow.subsystems, strict=True):
        assert (a.f, a.g, a.initial) == (b.f, b.g, b.initial)
        assert [str(e) for e in a.f] == [str(e) for e in b.f]  # prints identically too
    for a, b in zip(fast.lyapunov, slow.lyapunov, strict=True):
        assert (a.V1, a.V2, a.gamma) == (b.V1, b.V2, b.gamma)
    # the same features, with the same labels, in the same order
    assert _features(fast) == _features(slow)


def test_feature_order_is_the_written_out_rings_in_every_process():
    # known answer: tests/data/ring_explicit.toml is models/ring.toml at p = 8 table by table
    fam, ring = load_model(RING), load_model(ROOT / "tests" / "data" / "ring_explicit.toml")
    assert [s.name for s in fam.features.symbols()] == [s.name for s in ring.features.symbols()]


@pytest.mark.parametrize("p", [8, 23, 120])
def test_renamed_feature_labels_are_what_label_gives(p):
    m = load_model(RING, overrides={"p": p})
    ft = m.features
    assert len(ft.symbols()) == 3 * p
    for sym in ft.symbols():
        assert sym.name == ft.feature(sym).label()
    m = loads_model(ADVERSARIAL)
    for sym in m.features.symbols():
        assert sym.name == m.features.feature(sym).label()


def test_a_local_parameter_inside_an_integrand_follows_its_instance():
    m = loads_model(ADVERSARIAL)
    for ly in m.lyapunov[1:]:
        ks = {str(s) for f in m.features.of(ly.V2)
              for s in getattr(m.features.feature(f), "integrand", sp.S.Zero).free_symbols}
        assert {k for k in ks if k.endswith(".k")} == {f"{ly.subsystem}.k"}


def test_default_initial_is_each_instances_equilibrium():
    m = loads_model(EQUILIBRIUM)
    assert [s.initial for s in m.subsystems] == [(sp.Rational(j, 10),) for j in (1, 2, 3, 4)]


def test_instances_share_few_renamed_shapes(monkeypatch):
    # the renaming pays one full re-evaluation per order of the new names, not per instance
    caches = []
    init = family.RenameCache.__init__

    def spy(self):
        init(self)
        caches.append(self)

    monkeypatch.setattr(family.RenameCache, "__init__", spy)
    m = load_model(RING, overrides={"p": 1000})
    assert len(m.subsystems) == 1000 and len(caches) == 2  # one per family table
    shapes = sum(len(c.shapes) for c in caches)
    assert 0 < shapes < 40, shapes


@pytest.mark.parametrize("text", ["(-1)**(__ip0__+1)", "(-1)**__ip0__ * cos(theta) + __ip0__/10",
                                  "2**__ip0__", "1**(-__ip0__)"])
def test_eval_tree_is_parse_expr_of_the_text(text):
    tree = parse_tree(text)
    assert tree is not None
    for i in range(-3, 70):
        ctx = ExprContext(where="w", names={"__ip0__": sp.Integer(i)}, in_integrand=True)
        try:
            want = parse_expr(text.replace("__ip0__", f"({i})"), ctx)
        except ModelError as exc:  # the same error must come out
            with pytest.raises(ModelError) as got_exc:
                eval_tree(tree, ctx)
            assert str(got_exc.value) == str(exc)
            continue
        got = eval_tree(tree, ctx)
        assert got == want and type(got) is type(want)
