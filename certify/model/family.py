"""Families: one table describing ``count`` subsystems (functionals, barriers) of one structure.

A ``[[subsystem]]``, ``[[lyapunov]]``, ``[[barrier]]`` or ``[[sliding]]`` table with a
``count`` key is a *family*: instances ``i = 1, …, count`` (1-based, as the paper's
``i = 1, …, p``).  Inside the table's strings (names, expressions, and the keys of
``gamma``/``chi``) the placeholders

* ``{i}`` — the instance's own index,
* ``{i+K}``, ``{i-K}`` (``K`` a whole number) — a neighbour's index, wrapped modulo
  ``count`` into ``1 … count`` (a ring); with ``wrap = false`` an index outside
  ``1 … count`` is an error instead,

are replaced textually.  ``count`` is a whole number or the name of a parameter
(``count = "p"``, so ``--set p=1000`` resizes the network).  A subsystem family's local
``parameters`` may be arrays of ``count`` numbers: instance ``i`` gets entry ``i``
(1-based), e.g. ``parameters = { k = [1.0, 2.0, 3.0] }`` and ``k`` in the expressions.

A placeholder used as part of a name (``x{i-1}``, ``"n{i+1}"``) refers to an instance;
one used as a number (``(-1)**{i}``) is allowed only in ``initial`` — elsewhere it would
make instances differ in structure, which is what per-index parameter arrays are for.

Why this module exists: parsing ``N`` copies of the same expressions costs ``N`` times
the parse.  Instead the builder parses *one representative* instance ``r`` and makes
instance ``i`` by **renaming** (:class:`Renamer`): every name generated from a
placeholder at ``r`` is mapped to the one generated at ``i`` — states, feature symbols
(``x_{r-1}(t−τ) ↦ x_{i-1}(t−τ)``, integrals), local parameters, subsystem and barrier
names.  This is exact because textual expansion commutes with renaming when the
representative's generated names are distinct from each other and from every literal
name of the template (checked; otherwise each instance is parsed on its own).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import sympy as sp

from certify.errors import ModelError
from certify.model.features import (
    DelayFeature,
    DoubleIntegralFeature,
    FeatureTable,
    IntegralFeature,
    StateFeature,
    real_symbol,
)

__all__ = ["FamilyInfo", "Renamer", "Template", "resolve_count"]

_BRACE = re.compile(r"\{([^{}]*)\}")
_PLACEHOLDER = re.compile(r"^\s*i\s*(?:([+-])\s*(\d+)\s*)?$")
# a name, possibly built from placeholders: x{i}, n{i-1}_v, {i}x
_TOKEN = re.compile(r"(?:[A-Za-z0-9_]|\{[^{}]*\})+")
#: fields in which a placeholder may stand for a number (not part of a name)
NUMERIC_OK = frozenset({"initial"})


def resolve_count(value: object, params: Mapping[str, sp.Symbol], values: Mapping[sp.Symbol, sp.Expr],
                  where: str) -> int:
    """``count`` as a positive whole number: a literal or the (possibly ``--set``) parameter value."""
    if isinstance(value, str):
        if value not in params:
            raise ModelError(f"count = {value!r} is not a parameter; give a whole number or the name "
                             f"of a [parameters] entry (known: {', '.join(params) or 'none'})", where)
        v = values[params[value]]
        label = f"count = {value!r} (= {v})"
    elif isinstance(value, int) and not isinstance(value, bool):
        v = sp.Integer(value)
        label = f"count = {value!r}"
    else:
        raise ModelError(f"count must be a whole number or a parameter name, got {value!r}", where)
    if not (v.is_Integer and v >= 1):
        raise ModelError(f"{label} must be a positive whole number", where)
    return int(v)


@dataclass(frozen=True)
class _Ref:
    """One placeholder occurrence: offset ``K`` of ``{i+K}``."""

    offset: int


class Template:
    """The raw table of a family and its textual expansion (see the module docstring)."""

    def __init__(self, table: Mapping[str, Any], count: int, wrap: bool, where: str):
        if not isinstance(wrap, bool):
            raise ModelError(f"wrap must be true or false, got {wrap!r}", f"{where} field wrap")
        self.table = dict(table)
        self.count = count
        self.wrap = wrap
        self.where = where
        self.generated: set[str] = set()  # token templates such as "x{i-1}"
        self.literals: set[str] = set()  # plain identifiers
        self.offsets: set[int] = {0}
        self._offset_where: dict[int, str] = {}
        for key, value in self.table.items():
            self._scan(value, f"{where} field {key}", key)
        if not wrap:
            # every instance must stay in 1 … count: check the extreme ones once, here,
            # with the field the offending placeholder is in
            for k, w in sorted(self._offset_where.items()):
                i = 1 if k < 0 else count
                self.index(i, k, w)

    # -- validation ---------------------------------------------------------
    def _placeholder(self, body: str, where: str) -> int:
        m = _PLACEHOLDER.match(body)
        if not m:
            raise ModelError(
                f"unknown placeholder {{{body}}}; use {{i}}, {{i+K}} or {{i-K}} with a whole number K "
                "(i is the instance index, 1 … count)", where)
        if m.group(1) is None:
            return 0
        k = int(m.group(2))
        return k if m.group(1) == "+" else -k

    def _scan(self, value: object, where: str, fld: str) -> None:
        if isinstance(value, str):
            self._scan_text(value, where, fld)
        elif isinstance(value, list | tuple):
            for j, v in enumerate(value):
                self._scan(v, f"{where}[{j}]", fld)
        elif isinstance(value, Mapping):
            for k, v in value.items():
                self._scan_text(str(k), f"{where} (key {k!r})", fld)
                self._scan(v, f"{where}.{k}", fld)

    def _scan_text(self, text: str, where: str, fld: str) -> None:
        for m in _BRACE.finditer(text):
            k = self._placeholder(m.group(1), where)
            self.offsets.add(k)
            self._offset_where.setdefault(k, where)
        if "{" in _BRACE.sub("", text) or "}" in _BRACE.sub("", text):
            raise ModelError(f"unbalanced braces in {text!r}; placeholders are {{i}}, {{i+K}}, {{i-K}}",
                             where)
        for m in _TOKEN.finditer(text):
            tok = m.group(0)
            if "{" not in tok:
                if tok[0].isalpha():
                    self.literals.add(tok)
                continue
            if not re.search(r"[A-Za-z_]", _BRACE.sub("", tok)):
                # only digits around the placeholder: the index used as a number
                if fld not in NUMERIC_OK:
                    raise ModelError(
                        f"the index placeholder in {text!r} is used as a number; that is allowed only "
                        f"in {', '.join(sorted(NUMERIC_OK))} (it would make instances differ in "
                        "structure) — use a per-index parameter array instead, e.g. "
                        "parameters = { k = [...] } and k in the expression", where)
                continue
            self.generated.add(tok)

    # -- expansion ----------------------------------------------------------
    def index(self, i: int, offset: int, where: str) -> int:
        """The 1-based index of instance ``i``'s neighbour at ``offset``."""
        j = i + offset
        if self.wrap:
            return (j - 1) % self.count + 1
        if not 1 <= j <= self.count:
            raise ModelError(
                f"instance i = {i} refers to index {j}, outside 1 … {self.count} (count); "
                "set wrap = true for a ring, or change the template", where)
        return j

    def text(self, text: str, i: int, where: str) -> str:
        return _BRACE.sub(lambda m: str(self.index(i, self._placeholder(m.group(1), where), where)), text)

    def expand(self, value: Any, i: int, where: str) -> Any:
        """The table value with every placeholder replaced for instance ``i``."""
        if isinstance(value, str):
            return self.text(value, i, where)
        if isinstance(value, list | tuple):
            return [self.expand(v, i, f"{where}[{j}]") for j, v in enumerate(value)]
        if isinstance(value, Mapping):
            out: dict[str, Any] = {}
            for k, v in value.items():
                key = self.text(str(k), i, f"{where} (key {k!r})")
                if key in out:
                    raise ModelError(
                        f"two keys expand to {key!r} for instance i = {i} (count = {self.count}): the "
                        "network is too small for this template's neighbours", where)
                out[key] = self.expand(v, i, f"{where}.{k}")
            return out
        return value

    def instance(self, i: int, skip: Sequence[str] = ()) -> dict[str, Any]:
        """The expanded table of instance ``i`` (without ``count``/``wrap`` and ``skip`` keys)."""
        return {k: self.expand(v, i, f"{self.where} field {k}") for k, v in self.table.items()
                if k not in skip}

    def names_at(self, i: int) -> dict[str, str]:
        """Generated token template → its name at instance ``i``."""
        return {tok: self.text(tok, i, self.where) for tok in self.generated}

    def representative(self) -> int | None:
        """An index whose generated names are distinct and clash with no literal (or None)."""
        if not self.generated:
            return 1
        cands = [self.count // 2 + 1, *range(1, self.count + 1)]
        for r in cands[: 64]:
            try:
                names = self.names_at(r)
            except ModelError:
                continue
            vals = list(names.values())
            if len(set(vals)) == len(vals) and not set(vals) & self.literals:
                return r
        return None

    def renaming(self, r: int, i: int) -> dict[str, str]:
        """Name at the representative ``r`` → name at instance ``i``."""
        at_r, at_i = self.names_at(r), self.names_at(i)
        return {at_r[t]: at_i[t] for t in self.generated}


@dataclass(frozen=True)
class FamilyInfo:
    """How one family table was expanded: kept on :attr:`Model.families` for local checking.

    ``kind``: ``"subsystem"``, ``"lyapunov"``, ``"barrier"`` or ``"sliding"``; ``names``: the
    instances' names (subsystem, the functional's subsystem, or barrier name) in index order,
    at positions ``start … start + count − 1`` of the model's tuple of that kind;
    ``representative``: the parsed instance the others were renamed from (``None``: each
    instance was parsed on its own).
    """

    kind: str
    table: int
    count: int
    start: int
    names: tuple[str, ...]
    representative: int | None
    template: Template = field(repr=False, compare=False)
    #: per-index local parameter arrays (subsystem families): name -> values
    arrays: Mapping[str, tuple[sp.Expr, ...]] = field(default_factory=dict)

    def renaming(self, i: int) -> dict[str, str]:
        if self.representative is None:
            raise ValueError("this family was parsed instance by instance; there is no renaming")
        return self.template.renaming(self.representative, i)


class Renamer:
    """Apply a name mapping to sympy expressions over a model's features (see module docstring).

    States map to states, point and integral features to the renamed features (interned
    in ``features``), local parameters ``SUB.k`` follow their subsystem, other symbols
    whose name is mapped (barrier names inside sliding functionals) are renamed; every
    other symbol (parameters, ``s``, ``V``, θ) is left alone.
    """

    def __init__(self, features: FeatureTable, mapping: Mapping[str, str]):
        self.features = features
        self.mapping = dict(mapping)
        self._syms: dict[sp.Symbol, sp.Expr] = {}

    def name(self, s: str) -> str:
        return self.mapping.get(s, s)

    def _symbol(self, sym: sp.Symbol) -> sp.Expr:
        out = self._syms.get(sym)
        if out is not None:
            return out
        ft = self.features
        if ft.is_feature(sym):
            feat = ft.feature(sym)
            if isinstance(feat, StateFeature):
                out = ft.states[self.name(feat.state)]
            elif isinstance(feat, DelayFeature):
                out = ft.intern(DelayFeature(self.name(feat.state), feat.tau))
            elif isinstance(feat, IntegralFeature):
                out = ft.intern(IntegralFeature(self.states(feat.integrand), feat.a, feat.b))
            elif isinstance(feat, DoubleIntegralFeature):
                out = ft.intern(DoubleIntegralFeature(self.states(feat.integrand), feat.tau))
            else:  # pragma: no cover
                raise TypeError(feat)
        else:
            name = sym.name
            owner, dot, local = name.rpartition(".")
            if dot and owner in self.mapping:
                out = real_symbol(f"{self.mapping[owner]}.{local}")
            elif name in self.mapping:
                out = real_symbol(self.mapping[name])
            else:
                out = sym
        self._syms[sym] = out
        return out

    def states(self, expr: sp.Expr) -> sp.Expr:
        """Rename the state symbols of an integrand (``x(t+θ)``)."""
        st = self.features.states
        sub = {}
        for s in expr.free_symbols:
            n = self.mapping.get(s.name)
            if n is not None and s.name in st:
                sub[s] = st[n]
        return expr.xreplace(sub) if sub else expr

    def expr(self, expr: sp.Expr) -> sp.Expr:
        if not isinstance(expr, sp.Basic):
            return expr
        sub = {}
        for s in expr.free_symbols:
            t = self._symbol(s)  # type: ignore[arg-type]
            if t is not s:
                sub[s] = t
        return expr.xreplace(sub) if sub else expr

    def matrix(self, m: sp.ImmutableMatrix) -> sp.ImmutableMatrix:
        if not m.free_symbols:
            return m
        return sp.ImmutableMatrix(m.shape[0], m.shape[1], [self.expr(x) for x in m])
