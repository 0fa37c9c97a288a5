"""Model files (certify.model.loader / system): validation and error messages.

Issue 2: every error names the file, the table, the field and what is wrong; the
loader raises only ModelError on any TOML document (hypothesis fuzz below).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import sympy as sp
import tomllib
from hypothesis import given, settings
from hypothesis import strategies as st

from certify.errors import ModelError
from certify.model.loader import load_model, loads_model, parse_overrides

ROOT = Path(__file__).resolve().parents[1]
SCALAR_PATH = ROOT / "models" / "scalar_delay.toml"
SCALAR = SCALAR_PATH.read_text()
SRC = "models/x.toml"

TWO = """
format = "certify/1"
[model]
name = "two"
delay_bound = 1.0
[parameters]
k = 1.0
[[subsystem]]
name = "p"
states = ["x1", "x2"]
inputs = ["u"]
f = ["x2", "-x1 + delay(x2, 0.5)"]
g = [["0"], ["1"]]
region = [[-1, 1], [-1, 1]]
input_bounds = [[-2, 2]]
[[subsystem]]
name = "q"
states = ["y"]
f = ["-y + x1"]
[[lyapunov]]
subsystem = "p"
V1 = "x1**2 + x2**2"
V2 = "integral(x2**2, -0.5, 0)"
[[lyapunov]]
subsystem = "q"
V1 = "y**2"
gamma = { p = "k*s" }
[[barrier]]
name = "wall"
subsystem = "p"
h = "1 - x1"
B1 = "1/(1 - x1)"
"""


def _err(text: str, **kw: Any) -> str:
    with pytest.raises(ModelError) as err:
        loads_model(text, SRC, **kw)
    return str(err.value)


def test_scalar_delay_loads() -> None:
    m = load_model(SCALAR_PATH)
    assert m.name == "scalar_delay"
    assert m.states == ("x",)
    assert m.delta == 1
    x = m.features.states["x"]
    d = m.derived.lyapunov["s1"]
    assert sp.simplify(m.numeric(d.LgV1[0, 0])) == 0  # k = 0 by default
    m1 = load_model(SCALAR_PATH, overrides={"k": 1})
    assert sp.simplify(m1.numeric(m1.derived.lyapunov["s1"].LgV1[0, 0]) - 2 * x) == 0


def test_two_subsystem_model_loads() -> None:
    m = loads_model(TWO, SRC)
    assert m.states == ("x1", "x2", "y")
    assert m.subsystem("p").input_bounds == ((-2, 2),)


def test_set_overrides_a_parameter_and_unknown_set_is_rejected() -> None:
    m = loads_model(SCALAR, SRC, overrides={"a": 3})
    assert m.values[m.parameters["a"]] == 3
    msg = _err(SCALAR, overrides={"aa": 3})
    assert "unknown parameter 'aa' (did you mean 'a'?)" in msg
    assert msg.startswith("--set aa")
    with pytest.raises(ModelError, match="expected NAME=VALUE"):
        parse_overrides(["a"])
    with pytest.raises(ModelError, match="not a number"):
        parse_overrides(["a=x"])
    with pytest.raises(ModelError, match="not finite"):
        parse_overrides(["a=nan"])
    assert parse_overrides(["a=2", "b=0.5"]) == {"a": 2, "b": 0.5}


# (mutation of the scalar model, expected message fragment, incl. file/table/field)
MUTATIONS = [
    ('V1 = "x**2"', 'V1 = "x**2 + delay(x, 0.5)**2"',
     "models/x.toml: [[lyapunov]] #1 field V1: uses x(t-1/2); V1 may depend on the current "
     "state of subsystem 's1' only (Def. 2)"),
    ('V2 = "c*integral(x**2, -tau, 0)"', 'V2 = "delay(x, 0.5)**2"',
     "[[lyapunov]] #1 field V2: uses x(t-1/2); V2 may depend on integral terms"),
    ('V2 = "c*integral(x**2, -tau, 0)"', 'V2 = "x**2"',
     "[[lyapunov]] #1 field V2: uses x; V2 may depend on integral terms"),
    ('rho = "r*s"', 'rho = "r*x"', "[[lyapunov]] #1 field rho: unknown name 'x'"),
    ('rho = "r*s"', 'rho = "r*s + integral(x, -1, 0)"', "[[lyapunov]] #1 field rho:"),
    ('f = ["-a*x + b*delay(x, tau)"]', 'f = ["-a*x", "x"]',
     "[[subsystem]] #1 field f: has 2 entries; expected 1"),
    ('f = ["-a*x + b*delay(x, tau)"]', 'f = "-a*x"', "[[subsystem]] #1 field f: must be a list"),
    ('g = [["k"]]', 'g = [["k", "1"]]', "[[subsystem]] #1 field g[0]: has 2 entries; expected 1"),
    ('g = [["k"]]', 'g = [["k"], ["k"]]', "[[subsystem]] #1 field g: has 2 entries; expected 1"),
    ('region = [[-2.0, 2.0]]', 'region = [[-2.0, 2.0], [0, 1]]',
     "[[subsystem]] #1 field region: has 2 entries"),
    ('region = [[-2.0, 2.0]]', 'region = [[2.0, -2.0]]', "field region[0]: needs lo < hi"),
    ('region = [[-2.0, 2.0]]', 'region = [[1.0, 2.0]]', "does not contain the equilibrium"),
    ('region = [[-2.0, 2.0]]', 'region = [[-2.0, inf]]', "field region[0]: inf is not a finite"),
    ('region = [[-2.0, 2.0]]', 'region = [[-2.0, 2.0]]\ninput_bounds = [[-1, 1], [0, 1]]',
     "[[subsystem]] #1 field input_bounds: has 2 entries; expected 1"),
    ('a = 2.0', 'a = nan', "[parameters] field a: nan is not a finite number"),
    ('a = 2.0', 'a = "two"', "[parameters] field a: expected a number"),
    ('delay_bound = 1.0', 'delay_bound = -1.0', "[model] field delay_bound: delay_bound=-1.0 must be"),
    ('delay_bound = 1.0', 'delay_bound = 0.5', "delay 1 is outside [0, delay_bound=1/2]"),
    ('V2 = "c*integral(x**2, -tau, 0)"', 'V2 = "c*integral(x**2, -2, 0)"',
     "[[lyapunov]] #1 field V2: integral limits [-2, 0] must satisfy"),
    ('V2 = "c*integral(x**2, -tau, 0)"', 'V2 = "c*integral(x**2, -1, 0.5)"', "must satisfy"),
    ('tau = 1.0', 'tau = 1.5', "field f[0] (x): delay 3/2 is outside [0, delay_bound=1]"),
    ('V1 = "x**2"', 'V1 = "xx**2"', "field V1: unknown name 'xx' (did you mean 'x'?)"),
    ('V1 = "x**2"', 'VV1 = "x**2"', "[[lyapunov]] #1: unknown key 'VV1' (did you mean 'V1'?)"),
    ('[simulation]', '[simulaton]', "unknown top-level key or table 'simulaton' (did you mean "
     "'simulation'?)"),
    ('t_final = 10.0', 't_finall = 10.0', "[simulation]: unknown key 't_finall' (did you mean "
     "'t_final'?)"),
    ('format = "certify/1"', 'format = "certify/2"', 'format must be "certify/1"'),
    ('subsystem = "s1"', 'subsystem = "s2"', "unknown subsystem 's2'; known: s1"),
    ('name = "s1"', 'name = "s1"\nparameters = { q = 1 }\nbogus = 1',
     "[[subsystem]] #1: unknown key 'bogus'"),
    ('states = ["x"]', 'states = ["x", "x"]', "name 'x' is already used"),
    ('states = ["x"]', 'states = ["sin"]', "'sin' is reserved"),
    ('states = ["x"]', 'states = ["__x"]', "is not a valid name"),
]


@pytest.mark.parametrize(("old", "new", "fragment"), MUTATIONS)
def test_validation_errors_name_file_table_field(old: str, new: str, fragment: str) -> None:
    assert old in SCALAR
    msg = _err(SCALAR.replace(old, new, 1))
    assert fragment in msg
    assert msg.startswith(SRC) or msg.startswith("--set")
    assert "\n" not in msg


def test_invalid_toml_and_missing_file(tmp_path: Path) -> None:
    assert "is not valid TOML" in _err("x = = 1")
    with pytest.raises(ModelError, match="no such file"):
        load_model(tmp_path / "nope.toml")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ModelError, match="cannot read"):
        load_model(tmp_path / "bin.toml")


def test_gains_may_not_use_states_and_barriers_need_current_states() -> None:
    assert "unknown name 'x1'" in _err(TWO.replace('gamma = { p = "k*s" }', 'gamma = { p = "k*x1" }'))
    msg = _err(TWO.replace('B1 = "1/(1 - x1)"', 'B1 = "1/(1 - delay(x1, 0.5))"'))
    assert "[[barrier]] #1 field B1: uses x1(t-1/2); B1 may depend on current states only" in msg
    msg = _err(TWO.replace('V2 = "integral(x2**2, -0.5, 0)"', 'V2 = "integral(y**2, -0.5, 0)"'))
    assert "integrand uses y, which is not a state of subsystem 'p'" in msg


# --- fuzzing -------------------------------------------------------------------
_SKELETON = tomllib.loads(SCALAR)
_TWO = tomllib.loads(TWO)

_leaf = st.one_of(
    st.none(), st.booleans(), st.integers(-10**400, 10**400),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.sampled_from(["x", "x**2", "delay(x, tau)", "integral(x**2, -1, 0)", "s1", "p", "-a*x",
                     "1/0", "__import__('os')", "certify/1", "s", "V"]),
)
_json = st.recursive(
    _leaf,
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.sampled_from(["name", "f", "g", "states", "V1", "x",
                                                             "subsystem", "U", "K", "region"]),
                                            inner, max_size=4)),
    max_leaves=10,
)


def _paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*prefix, i))
    return out


@st.composite
def _mutated(draw: st.DrawFn) -> dict:
    import copy

    doc = copy.deepcopy(draw(st.sampled_from([_SKELETON, _TWO])))
    for _ in range(draw(st.integers(1, 4))):
        paths = [p for p in _paths(doc) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        action = draw(st.sampled_from(["replace", "delete", "add"]))
        if action == "delete":
            del parent[path[-1]]
        elif action == "replace":
            parent[path[-1]] = draw(_json)
        elif isinstance(parent, dict):
            parent[draw(st.text(min_size=1, max_size=8))] = draw(_json)
        else:
            parent.append(draw(_json))
    return doc


def _dump(value: Any) -> str:
    """Minimal TOML writer (inline tables) for fuzzed documents; None becomes a missing key."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(value), repr(value))
    if isinstance(value, str):
        return '"' + "".join(c if c.isprintable() and c not in '"\\' else f"\\U{ord(c):08x}"
                             for c in value) + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_dump(v) for v in value if v is not None) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_dump(str(k))} = {_dump(v)}" for k, v in value.items()
                               if v is not None) + "}"
    raise TypeError(value)


def _document(doc: dict) -> str:
    return "\n".join(f"{_dump(str(k))} = {_dump(v)}" for k, v in doc.items() if v is not None)


# Cheap per example, and the bugs live deep in valid skeletons: 5x the profile's budget.
@settings(max_examples=5 * settings().max_examples)
@given(st.one_of(_mutated(), st.dictionaries(st.text(max_size=10), _json, max_size=5)))
def test_fuzz_toml_documents_raise_only_model_error(doc: dict) -> None:
    text = _document(doc)
    try:
        loads_model(text, SRC)
    except ModelError as exc:
        assert str(exc).startswith(SRC) or str(exc).startswith("--set")


@given(st.text(max_size=200))
def test_fuzz_raw_text_raises_only_model_error(text: str) -> None:
    try:
        loads_model(text, SRC)
    except ModelError:
        pass


@given(st.sampled_from(['V1 = "x**2"', 'f = ["-a*x + b*delay(x, tau)"]', 'rho = "r*s"',
                        'V2 = "c*integral(x**2, -tau, 0)"']),
       st.text(max_size=40))
def test_fuzz_expression_fields_raise_only_model_error(line: str, expr: str) -> None:
    key = line.split(" = ")[0]
    new = f"{key} = [{_dump(expr)}]" if key == "f" else f"{key} = {_dump(expr)}"
    try:
        loads_model(SCALAR.replace(line, new), SRC)
    except ModelError:
        pass


def test_fuzz_writer_round_trips_the_skeletons() -> None:
    # The fuzzer mutates *valid* documents; make sure the writer keeps them valid,
    # otherwise every fuzzed case would stop at "is not valid TOML".
    for doc in (_SKELETON, _TWO):
        assert tomllib.loads(_document(doc)) == doc
        loads_model(_document(doc), SRC)
