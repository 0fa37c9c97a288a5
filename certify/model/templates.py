"""Templates of the model language: ``quadratic(x1, x2)`` expands into named coefficients.

``quadratic(x1, …, xn)`` is the quadratic form ``xᵀPx`` with one parameter per entry of the
upper triangle of ``P``:

    Σ_i P_xi_xi·xi² + Σ_{i<j} 2·P_xi_xj·xi·xj

named ``P_<xi>_<xj>`` (``i ≤ j``, in the order listed) outside an integral and ``Q_<xi>_<xj>``
inside one; ``quadratic(x1, x2, name=R)`` names them ``R_<xi>_<xj>``.  The coefficients are
ordinary parameters and must be declared in ``[parameters]`` (that is where
``certify synthesize`` writes them).  Inside ``integral(q, a, b)`` the form is distributed,
``integral(w·quadratic(x1, x2), a, b) = Σ_k c_k·integral(w·m_k, a, b)`` with ``m_k`` the
monomials, so each coefficient multiplies a feature of the history and the margins stay affine
in the coefficients (:mod:`certify.synth.affine`); this needs ``q`` linear in the form (a
product or quotient with it as a factor), and anything else is an error.
"""

from __future__ import annotations

import ast
import copy
from collections.abc import Callable

__all__ = ["TEMPLATES", "expand_templates", "quadratic_names"]

TEMPLATES = ("quadratic",)


def quadratic_names(states: list[str], prefix: str) -> list[tuple[str, str, str]]:
    """``(coefficient, xi, xj)`` for ``i ≤ j`` in the order of ``states``."""
    return [(f"{prefix}_{a}_{b}", a, b) for i, a in enumerate(states) for b in states[i:]]


def _is_template(n: ast.AST) -> bool:
    return isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id in TEMPLATES


def _args(call: ast.Call, fail: Callable[[str], Exception], default: str) -> tuple[list[str], str]:
    if not call.args or any(not isinstance(a, ast.Name) for a in call.args):
        raise fail("quadratic(x1, x2, …) takes state names (and optionally name=PREFIX)")
    states = [a.id for a in call.args]  # type: ignore[union-attr]
    if len(set(states)) != len(states):
        raise fail(f"quadratic({', '.join(states)}): a state is listed twice")
    prefix = default
    for kw in call.keywords:
        if kw.arg != "name" or not isinstance(kw.value, ast.Name):
            raise fail("quadratic(...) takes one keyword, name=PREFIX (a bare identifier)")
        prefix = kw.value.id
    return states, prefix


def _monomial(a: str, b: str) -> ast.expr:
    if a == b:
        return ast.BinOp(ast.Name(a, ast.Load()), ast.Pow(), ast.Constant(2))
    return ast.BinOp(ast.BinOp(ast.Constant(2), ast.Mult(), ast.Name(a, ast.Load())), ast.Mult(),
                     ast.Name(b, ast.Load()))


def _expanded(call: ast.Call, fail: Callable[[str], Exception], default: str) -> ast.expr:
    states, prefix = _args(call, fail, default)
    terms = [ast.BinOp(ast.Name(c, ast.Load()), ast.Mult(), _monomial(a, b))
             for c, a, b in quadratic_names(states, prefix)]
    out = terms[0]
    for t in terms[1:]:
        out = ast.BinOp(out, ast.Add(), t)
    return out


def _linear_slot(q: ast.expr, fail: Callable[[str], Exception]) -> list[str]:
    """The path to the one template call in ``q`` through factors only (``*``, ``/`` numerator, ``-``)."""
    calls = [n for n in ast.walk(q) if _is_template(n)]
    if len(calls) != 1:
        raise fail("an integrand may contain one quadratic(...) (write a sum of integrals for more)")
    path: list[str] = []
    node = q
    while not _is_template(node):
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
            path.append("operand")
            node = node.operand
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult):
            side = "left" if any(n is calls[0] for n in ast.walk(node.left)) else "right"
            path.append(side)
            node = getattr(node, side)
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div) and \
                any(n is calls[0] for n in ast.walk(node.left)):
            path.append("left")
            node = node.left
        else:
            raise fail("inside integral(...), quadratic(...) must be a factor of the integrand "
                       "(w(θ)·quadratic(x1, x2)): the integral is distributed over its coefficients")
    return path


def _integral(call: ast.Call, fail: Callable[[str], Exception]) -> ast.expr:
    if len(call.args) != 3 or call.keywords:
        raise fail("integral(q, a, b) takes 3 arguments")
    q, a, b = call.args
    path = _linear_slot(q, fail)
    node = q
    for step in path:
        node = getattr(node, step)
    states, prefix = _args(node, fail, "Q")  # type: ignore[arg-type]
    out: ast.expr | None = None
    for c, xa, xb in quadratic_names(states, prefix):
        qk = copy.deepcopy(q)
        if path:
            parent = qk
            for step in path[:-1]:
                parent = getattr(parent, step)
            setattr(parent, path[-1], _monomial(xa, xb))
        else:
            qk = _monomial(xa, xb)
        limits = [copy.deepcopy(a), copy.deepcopy(b)]
        term = ast.BinOp(ast.Name(c, ast.Load()), ast.Mult(),
                         ast.Call(ast.Name("integral", ast.Load()), [qk, *limits], []))
        out = term if out is None else ast.BinOp(out, ast.Add(), term)
    assert out is not None
    return out


class _Expand(ast.NodeTransformer):
    def __init__(self, fail: Callable[[str], Exception]):
        self.fail = fail

    def visit_Call(self, node: ast.Call) -> ast.AST:
        if isinstance(node.func, ast.Name) and node.func.id == "integral" and \
                any(_is_template(n) for a in node.args for n in ast.walk(a)):
            return _integral(node, self.fail)
        if _is_template(node):
            return _expanded(node, self.fail, "P")
        self.generic_visit(node)
        return node


def expand_templates(tree: ast.expr, fail: Callable[[str], Exception]) -> ast.expr:
    """``tree`` with every template call expanded (module docstring); ``fail(message)`` is raised."""
    if not any(_is_template(n) for n in ast.walk(tree)):
        return tree
    out = _Expand(fail).visit(copy.deepcopy(tree))
    return ast.fix_missing_locations(out)
