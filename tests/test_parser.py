"""The expression language (certify.model.expr): whitelist, limits, error messages.

Issue 2, Must show: an expression with ``__import__('os').system(...)`` (and
attribute access, lambdas, comprehensions, ...) is rejected with a clear
ModelError naming the field, and nothing runs; random expression strings only
ever raise ModelError.
"""

from __future__ import annotations

import time
from pathlib import Path

import mpmath
import numpy as np
import pytest
import sympy as sp
from hypothesis import given
from hypothesis import strategies as st

from certify.errors import ModelError
from certify.model.expr import ExprContext, RealRoot, parse_expr
from certify.model.features import THETA, FeatureTable
from certify.model.loader import loads_model
from certify.numeric.compile import lambdify_numpy

ROOT = Path(__file__).resolve().parents[1]
SCALAR = (ROOT / "models" / "scalar_delay.toml").read_text()
F_LINE = 'f = ["-a*x + b*delay(x, tau)"]'


def _ctx(where: str = "m.toml: [[subsystem]] #1 field f[0]") -> ExprContext:
    ft = FeatureTable()
    x = ft.add_state("x")
    y = ft.add_state("y")
    a = sp.Symbol("a", real=True)
    return ExprContext(where=where, names={"x": x, "y": y, "a": a}, features=ft, history=True,
                       delta=sp.Integer(1), constants={a: sp.Rational(1, 2)})


def _with_f(expr: str) -> str:
    assert F_LINE in SCALAR
    return SCALAR.replace(F_LINE, "f = [" + _toml_str(expr) + "]")


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def test_valid_expressions_parse_exactly() -> None:
    ctx = _ctx()
    x, y = ctx.names["x"], ctx.names["y"]
    assert parse_expr("0.1*x", ctx) == sp.Rational(1, 10) * x  # decimals are exact
    assert parse_expr("x**2 + sin(y) - max(x, y)", ctx) == x**2 + sp.sin(y) - sp.Max(x, y)
    d = parse_expr("delay(x, a)", ctx)  # a delay may be a parameter expression
    assert ctx.features is not None
    assert ctx.features.feature(d).tau == sp.Rational(1, 2)
    assert parse_expr(3, ctx) == 3


def test_code_injection_is_rejected_and_nothing_runs(tmp_path: Path) -> None:
    target = tmp_path / "pwned"
    payload = f"__import__('os').system('touch {target}')"
    with pytest.raises(ModelError) as err:
        loads_model(_with_f(payload), "models/x.toml")
    assert not target.exists()
    msg = str(err.value)
    assert msg.startswith("models/x.toml: [[subsystem]] #1 field f[0]")
    assert "only calls of named functions" in msg
    # The same payload as a plain name call, and inside every kind of field.
    for text in (f"exec('open(\"{target}\", \"w\")')", "eval('1')*x"):
        with pytest.raises(ModelError, match="unknown function"):
            loads_model(_with_f(text), "models/x.toml")
    assert not target.exists()
    bad_v1 = SCALAR.replace('V1 = "x**2"', 'V1 = "().__class__.__bases__[0]"')
    with pytest.raises(ModelError, match=r"\[\[lyapunov\]\] #1 field V1"):
        loads_model(bad_v1, "models/x.toml")


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("x.real", "attribute access"),
        ("(lambda: 1)()", "only calls of named functions"),
        ("(lambda y: y)", "lambda is not allowed"),
        ("[i for i in (1, 2)]", "comprehensions"),
        ("{i: i for i in (1, 2)}", "comprehensions"),
        ("sum(i for i in (1, 2))", "unknown function"),
        ("x[0]", "Subscript"),
        ("(y := 1)", "NamedExpr"),
        ("f'{x}'", "JoinedStr"),
        ("max(*x)", "does not take *arguments"),
        ("max(x, key=1)", "takes no keyword arguments"),
        ("x ^ 2", "'^' is not a power"),
        ("x if x else 1", "comparisons and conditionals"),
        ("x < 1", "comparisons and conditionals"),
        ("x % 2", "Mod is not allowed"),
        ("'abc'", "only numbers"),
        ("None", "only numbers"),
        ("True", "only numbers"),
        ("1j", "only numbers"),
        ("x; 1", "cannot parse"),
        ("", "empty"),
        ("1e999", "not a finite number"),
        ("x*inf", "unknown name 'inf'"),
        ("x*nan", "unknown name 'nan'"),
        ("1/(x - x)", "division by zero"),
        ("log(0)*x", "not finite"),
        ("sqrt(-1)*x", "not real"),
        ("exp(10**10)*x", "not a finite number"),
        ("exp(exp(exp(100)))*x", "not a finite number"),
        ("xx + 1", "unknown name 'xx' (did you mean 'x'?)"),
        ("sinn(x)", "unknown function 'sinn' (did you mean 'sin'?)"),
        ("sin(x, x)", "takes 1 argument"),
        ("sin", "is a function; call it"),
        ("x + theta", "'theta' may only be used inside integral"),
        ("sin(" * 80 + "x" + ")" * 80, "nested more than"),
    ],
)
def test_forbidden_syntax_is_a_model_error(text: str, fragment: str) -> None:
    with pytest.raises(ModelError) as err:
        parse_expr(text, _ctx())
    assert fragment in str(err.value)
    assert str(err.value).startswith("m.toml: [[subsystem]] #1 field f[0]: ")


@pytest.mark.parametrize(
    "text",
    [
        "2**10**10",
        "x**(10**10)",
        "(2**64)**64**64",
        "((((((((((10**5)**8)**8)**8)**8)**8)**8)**8)**8)**8)**8",  # 8^k digits if computed
        "10**300*10**300*x",
        "x**1e10",
        "exp(x)**64**64",
        "pi**pi**pi**pi*x",
    ],
)
def test_huge_powers_are_rejected_fast(text: str) -> None:
    start = time.perf_counter()
    with pytest.raises(ModelError, match=r"too large|not a finite"):
        parse_expr(text, _ctx())
    assert time.perf_counter() - start < 1.0


def test_deep_nesting_and_long_input() -> None:
    with pytest.raises(ModelError, match="nested"):
        parse_expr("-" * 5000 + "x", _ctx())
    with pytest.raises(ModelError, match="characters long"):
        parse_expr("x+" * 20_000 + "x", _ctx())
    with pytest.raises(ModelError, match="nested"):
        parse_expr("(" * 100 + "x" + "+1)" * 100, _ctx())  # 100 nested additions
    assert parse_expr("(" * 200 + "x" + ")" * 200, _ctx()) == _ctx().names["x"]  # parens are free


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("delay(x, 2)", "delay 2 is outside [0, delay_bound=1]"),
        ("delay(x, -0.5)", "delay -1/2 is outside [0, delay_bound=1]"),
        ("delay(x, x)", "must be a number or an expression in parameters"),
        ("delay(z, 1)", "must be a state name"),
        ("delay(x, 1, 2)", "takes 2 arguments"),
        ("integral(x, -2, 0)", "must satisfy -delay_bound (-1) <= a < b <= 0"),
        ("integral(x, -0.5, 0.25)", "must satisfy"),
        ("integral(x, -0.5, -0.5)", "must satisfy"),
        ("integral(x, 0, -1)", "must satisfy"),
        ("integral(a, -1, 0)", "must depend on at least one state"),
        ("integral(delay(x, 1), -1, 0)", "not allowed here"),
        ("integral(integral(x, -1, 0), -1, 0)", "not allowed here"),
        ("double_integral(x, 0)", "outside (0, 1]"),
        ("double_integral(x, 1.5)", "outside (0, 1]"),
        ("double_integral(theta*x, 1)", "'theta' may only be used inside integral"),
    ],
)
def test_history_operator_limits(text: str, fragment: str) -> None:
    with pytest.raises(ModelError) as err:
        parse_expr(text, _ctx())
    assert fragment in str(err.value)


def test_history_operators_build_features() -> None:
    ctx = _ctx()
    ft = ctx.features
    assert ft is not None
    i = parse_expr("integral(exp(theta)*x**2, -1, -0.5)", ctx)
    feat = ft.feature(i)
    assert (feat.a, feat.b) == (-1, sp.Rational(-1, 2))
    assert feat.integrand == sp.exp(THETA) * ctx.names["x"] ** 2
    assert parse_expr("delay(x, 0)", ctx) == ctx.names["x"]  # a zero delay is the current state
    d = parse_expr("double_integral(y**2, 0.5)", ctx)
    assert ft.feature(d).tau == sp.Rational(1, 2)


# --- fuzzing -----------------------------------------------------------------
_ATOMS = st.sampled_from(["x", "y", "a", "theta", "pi", "0", "1", "2.5", "1e308", "-1", "10**300",
                          "inf", "nan", "__import__", "os", "s", "V"])
_FUNCS = st.sampled_from(["sin", "cos", "exp", "log", "sqrt", "abs", "tanh", "atan2", "min", "max",
                          "delay", "integral", "double_integral", "eval", "getattr", "sum"])
_OPS = st.sampled_from(["+", "-", "*", "/", "**", "^", "%", "//", "@", "<", "and", ".", ",", ":="])


def _grammarish() -> st.SearchStrategy[str]:
    def extend(inner: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
        return st.one_of(
            st.tuples(inner, _OPS, inner).map(lambda t: f"{t[0]} {t[1]} {t[2]}"),
            st.tuples(_FUNCS, st.lists(inner, max_size=4)).map(lambda t: f"{t[0]}({', '.join(t[1])})"),
            inner.map(lambda s: f"({s})"),
            inner.map(lambda s: f"-{s}"),
            st.tuples(inner, st.sampled_from(["[0]", ".real", "()", "(key=1)", "(*x)"]))
            .map(lambda t: t[0] + t[1]),
        )

    return st.recursive(_ATOMS, extend, max_leaves=12)


@given(st.one_of(st.text(max_size=60), _grammarish()))
def test_fuzz_parse_expr_raises_only_model_error(text: str) -> None:
    try:
        out = parse_expr(text, _ctx())
    except ModelError as exc:
        assert str(exc).startswith("m.toml: ")
        return
    assert isinstance(out, sp.Expr)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("(-8)**(1/3)*x", "not real"),  # principal root 1 + i√3, not −2
        ("x - (-1)**(2/5)", "not real"),
        ("x**(1/3)", "x can be negative"),
        ("(x - y)**(2/3)", "can be negative"),
        ("min(x, 0)**(1/5)", "can be negative"),
        ("real_root(x, 2)", "odd positive integer"),
        ("real_root(x, y)", "odd positive integer"),
        ("cbrt(x, 3)", "takes 1 argument"),
    ],
)
def test_complex_powers_are_model_errors_naming_the_field(text: str, fragment: str) -> None:
    with pytest.raises(ModelError) as err:
        parse_expr(text, _ctx())
    assert fragment in str(err.value), str(err.value)
    assert str(err.value).startswith("m.toml: [[subsystem]] #1 field f[0]: ")


def test_odd_root_error_names_the_real_root_fix() -> None:
    with pytest.raises(ModelError, match=r"real_root\(x, 3\)\*\*2 for the real root.*cbrt"):
        parse_expr("x**(2/3)", _ctx())


def test_real_roots_and_nonnegative_bases_parse() -> None:
    ctx = _ctx()
    x = ctx.names["x"]
    assert parse_expr("cbrt(-8)", ctx) == -2
    assert parse_expr("real_root(-32, 5)", ctx) == -2
    assert parse_expr("cbrt(x)", ctx) == RealRoot(x, 3)
    assert parse_expr("cbrt(x**2 + 1)", ctx) == (x**2 + 1) ** sp.Rational(1, 3)  # nonnegative base
    assert parse_expr("abs(x)**(1/3)", ctx) == sp.Abs(x) ** sp.Rational(1, 3)
    assert parse_expr("a**(1/3)*x", ctx) == sp.Symbol("a", real=True) ** sp.Rational(1, 3) * x
    assert parse_expr("sqrt(x)", ctx) == sp.sqrt(x)  # even roots of negatives are NaN, not complex
    assert parse_expr("8**(1/3)*x", ctx) == 2 * x


def test_real_root_evaluates_and_differentiates_as_the_real_root() -> None:
    x = sp.Symbol("x", real=True)
    r = parse_expr("cbrt(x)", _ctx())
    r = r.xreplace({r.args[0]: x})
    assert list(lambdify_numpy([x], r)(np.array([-8.0, 0.0, 27.0]))) == [-2.0, 0.0, 3.0]
    assert float(sp.lambdify([x], r, "mpmath")(mpmath.mpf(-8))) == pytest.approx(-2.0, abs=1e-15)
    assert sp.lambdify([x], r, "math")(-8.0) == pytest.approx(-2.0)
    assert float(r.subs(x, sp.Float(-8.0)).evalf()) == pytest.approx(-2.0)
    d = sp.diff(r, x)  # (1/3) x^(-2/3), real for x < 0
    assert float(d.subs(x, -8)) == pytest.approx(1 / 12)
    assert lambdify_numpy([x], d)(np.array([-8.0]))[0] == pytest.approx(1 / 12)
