"""sympy → numpy compilation: one compiled evaluator per set of quantities.

Every consumer (conditions, search, controllers, simulator, report) evaluates the
derived quantities of :mod:`certify.model.calculus` through :class:`Evaluator`:
the expressions are compiled once with :func:`sympy.lambdify` (common
subexpressions eliminated across all outputs) and evaluated on a whole batch of
feature vectors in one vectorised call.  lambdify generates Python source from
the sympy tree — built by certify's whitelisting parser, never from user text —
so compiling does not execute anything from a model file.

Quantity names (see :func:`quantities`): ``a[i]``, ``b[i]`` (row), ``V[i]``,
``LfV1[i]``, ``DV2[i]``, ``scale[i]``, ``f[i]`` (column), ``g[i]``; per barrier
``h[k]``, ``B[k]``, ``LfB1[k]``, ``LgB1[k]``, ``DB2[k]``, ``rhs[k]``, ``qp_b[k]``,
``bscale[k]``; per sliding functional ``U[i]``, ``H[i]``, ``F[i]``, ``G[i]``, ``L[i]``.
"""

from __future__ import annotations

import ast
import functools
import linecache
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import sympy as sp
from sympy.printing.numpy import NumPyPrinter

from certify.model.features import THETA
from certify.model.system import Model
from certify.numeric import codecache
from certify.numeric._floats import array_powers_are_pow

__all__ = [
    "Evaluator",
    "StackedEvaluator",
    "compile_lazily",
    "compile_quantities",
    "elementwise_function",
    "evaluator",
    "integrand_function",
    "lambdify_numpy",
    "quantities",
    "scalar_function",
    "structure",
]


#: quantity prefix -> attribute of the derived terms (LyapunovTerms, BarrierTerms, SlidingTerms)
_LYAPUNOV = (("a", "a"), ("b", "LgV1"), ("V", "V"), ("V1", "V1"), ("LfV1", "LfV1"), ("DV2", "DV2"),
             ("rho", "rho"), ("gamma_sum", "gamma_sum"), ("scale", "scale"))
_BARRIER = (("h", "h"), ("B", "B"), ("B1", "B1"), ("LfB1", "LfB1"), ("LgB1", "LgB1"), ("DB2", "DB2"),
            ("rhs", "rhs"), ("qp_b", "qp_b"), ("bscale", "scale"))
_SLIDING = (("U", "U"), ("H", "H"), ("F", "F"), ("G", "G"), ("L", "L"))


def quantities(model: Model, names: Sequence[str] | None = None) -> dict[str, sp.Expr | sp.ImmutableMatrix]:
    """The named derived quantities of a model (symbolic, parameters as symbols): all, or ``names``.

    Only the requested ones are built: some are derived lazily (``scale``'s ``Abs`` terms cost
    ~20 ms a functional), and a simulation asks for ``f``, ``g`` and ``V`` alone.  Unknown
    names are left out (:func:`evaluator` reports them).
    """
    want = None if names is None else set(names)
    d = model.derived
    out: dict[str, sp.Expr | sp.ImmutableMatrix] = {}
    for sub in model.subsystems:
        for key, val in ((f"f[{sub.name}]", None), (f"g[{sub.name}]", sub.g)):
            if want is None or key in want:
                out[key] = sp.ImmutableMatrix(sub.f) if val is None else val
    for table, terms in ((_LYAPUNOV, d.lyapunov), (_BARRIER, d.barriers), (_SLIDING, d.sliding)):
        for name, t in terms.items():
            for prefix, attr in table:
                key = f"{prefix}[{name}]"
                if want is None or key in want:
                    out[key] = getattr(t, attr)
    return out


@dataclass(frozen=True, eq=False)
class Evaluator:
    """Batched evaluation of named quantities from feature values.

    Call with an array ``F`` of shape ``(len(features), B)`` (rows in the order of
    :attr:`features`) or a mapping feature symbol → ``(B,)`` array.  Scalars come
    back with shape ``(B,)``, rows ``1 × m`` as ``(B, m)``, columns ``n × 1`` as
    ``(B, n)``, other matrices as ``(B, r, c)``.
    """

    names: tuple[str, ...]
    features: tuple[sp.Symbol, ...]
    shapes: tuple[tuple[int, int] | None, ...]
    _fn: object = field(repr=False)

    @property
    def compiled(self) -> Callable[..., tuple]:
        """The generated function itself: one argument per feature (in :attr:`features` order),
        a tuple of outputs (matrices flattened row by row, in :attr:`names` order).  For callers
        that lay the outputs out themselves, e.g. one history per simulation step."""
        return self._fn  # type: ignore[return-value]

    def __call__(self, F: np.ndarray | Mapping[sp.Symbol, np.ndarray]) -> dict[str, np.ndarray]:
        if isinstance(F, Mapping):
            cols = [np.asarray(F[s], dtype=float) for s in self.features]
            batch = np.broadcast_shapes(*(c.shape for c in cols)) if cols else (1,)
        else:
            F = np.asarray(F, dtype=float)
            if F.ndim != 2 or F.shape[0] != len(self.features):
                raise ValueError(
                    f"expected features of shape ({len(self.features)}, B), got {F.shape}"
                )
            batch = (F.shape[1],)
            # one history (every simulation step): numpy scalars, not 1-element arrays —
            # scalar arithmetic is several times cheaper than array dispatch
            cols = list(F[:, 0]) if F.shape[1] == 1 else list(F)
        with np.errstate(all="ignore"):  # NaN/inf are reported by the consumers, never passed
            flat = self._fn(*cols)  # type: ignore[operator]
            # every output in one fresh buffer (broadcasting constants): outputs never alias
            # the input and no per-output broadcast/stack is needed
            buf = np.empty((len(flat), *batch))
            for k, v in enumerate(flat):
                buf[k] = v
        out: dict[str, np.ndarray] = {}
        pos = 0
        for name, shape in zip(self.names, self.shapes):
            if shape is None:
                out[name] = buf[pos]
                pos += 1
                continue
            r, c = shape
            k = r * c
            if k == 0:
                arr = np.zeros((*batch, r if c == 1 else c) if 1 in (r, c) else (*batch, r, c))
            else:
                blk = buf[pos:pos + k]
                # a transpose for the usual 1-D batch: np.moveaxis's axis normalisation cost
                # ~18 µs per output, which dominated a network's simulation step
                arr = np.ascontiguousarray(blk.T if blk.ndim == 2 else np.moveaxis(blk, 0, -1))
                if r != 1 and c != 1:
                    arr = arr.reshape(*batch, r, c)
            pos += k
            out[name] = arr
        return out


class _NumPyPrinter(NumPyPrinter):
    """lambdify's numpy printer without two costs that dominated compiling derived terms.

    * ``order="none"``: terms are printed in their stored (canonical, deterministic) order
      instead of being re-sorted for display.
    * Rationals print as the nearest double, so the compiled code does no Python
      division per call and no ``evalf`` pass over the tree is needed beforehand.
    """

    def __init__(self) -> None:
        super().__init__({"fully_qualified_modules": False, "inline": True,
                          "allow_unknown_functions": True, "user_functions": {},
                          "order": "none"})

    def _print_Rational(self, expr: sp.Rational) -> str:
        return repr(float(expr))

    def _print_Integer(self, expr: sp.Integer) -> str:
        # beyond 2**53 a Python int would silently become an object-dtype computation
        return str(expr.p) if abs(expr.p) <= 2**53 else repr(float(expr.p))


#: the name lambdify gives the function it generates
_FUNCNAME = "_lambdifygenerated"
#: compiled functions per cache key (one process): identical compilations share one function
_FUNCTIONS: dict[str, object] = {}


def lambdify_numpy(args: Sequence[sp.Symbol], body, *, dummify: bool = False):
    """The one way expressions are compiled: numpy, common subexpressions eliminated, the lean
    printer (:class:`_NumPyPrinter`).  Every evaluator, integrand and stacked group uses it.

    Float inputs give complex values only through a non-real constant (``I``, a fractional
    power of a negative number); such a body is wrapped so that a value with a nonzero
    imaginary part becomes NaN instead of being cast to its real part.

    The generated source is kept in the content-keyed code cache
    (:mod:`certify.numeric.codecache`), so compiling the same body again — later in this
    process or in another one — executes the same code without sympy's code generation."""
    key = codecache.digest("lambdify_numpy", [list(args), _as_list(body), bool(dummify)])
    return _cached_function(key, lambda: _generate(args, body, dummify))


def _as_list(body) -> list:
    return list(body) if isinstance(body, list | tuple) else [body]


def _generate(args: Sequence[sp.Symbol], body, dummify: bool) -> tuple[object, str | None, list[str], bool]:
    """``(function, source, import lines, may be complex)`` from sympy's lambdify.

    The docstring lambdify writes is not wanted (``docstring_limit=0``): rendering it printed
    every expression a second time, a third of the cost of compiling."""
    fn = sp.lambdify(list(args), body, modules="numpy", cse=True, dummify=dummify,
                     printer=_NumPyPrinter(), docstring_limit=0)
    cplx = _may_be_complex(body)
    lines = linecache.cache.get(fn.__code__.co_filename)
    stray = set().union(*(sp.sympify(e).free_symbols for e in _as_list(body))) - set(args)
    if lines is None or stray:  # free names lambdify resolves through its namespace: not cached
        return fn, None, [], cplx
    doc = fn.__doc__ or ""
    imports = doc.split("Imported modules:\n\n", 1)[1].splitlines() if "Imported modules:\n\n" in doc else []
    return fn, "".join(lines[2]), [ln for ln in imports if ln.strip()], cplx


@functools.cache
def _base_namespace() -> dict:
    """The namespace lambdify runs numpy code in (numpy's names, ``builtins``, ``range``)."""
    return dict(sp.lambdify([], sp.Integer(0), modules="numpy", printer=_NumPyPrinter(),
                            docstring_limit=0).__globals__)


def _from_source(source: str, imports: Sequence[str]):
    """The function of cached ``source``, executed as lambdify executes it (its namespace, its
    imports); the source passed :func:`certify.numeric.codecache.load`'s validation."""
    ns = dict(_base_namespace())
    for line in imports:
        exec(line, {}, ns)  # "from numpy import NAME" lines, validated by the cache
    local: dict = {}
    exec(compile(source, "<certify-code-cache>", "exec"), ns, local)
    return local[_FUNCNAME]


def _cached_function(key: str | None, generate, meta: dict | None = None):
    """The compiled function of ``key``: this process's, the disk cache's, or ``generate()``'s
    (``(function, source, imports, may be complex)``), then stored; ``meta`` goes with it."""
    fn = _FUNCTIONS.get(key) if key is not None else None
    if fn is not None:
        return fn
    hit = codecache.load(key)
    if hit is not None:
        source, imports, stored, _ = hit
        fn = _from_source(source, imports)
        fn = _real_valued(fn) if stored.get("complex") else _keep_source(fn, source, imports)
    else:
        raw, source, imports, cplx = generate()
        fn = _real_valued(raw) if cplx else raw
        if source is not None:
            codecache.store(key, source, imports, {"complex": cplx, **(meta or {})}, _FUNCNAME)
            if not cplx:
                fn = _keep_source(fn, source, imports)
    if key is not None:
        codecache.remember(_FUNCTIONS, key, fn)
    return fn


def _keep_source(fn, source: str, imports: Sequence[str]):
    """``fn`` with the code it was executed from, for :func:`scalar_function`."""
    fn.__certify_code__ = (source, tuple(imports))
    return fn


#: numpy functions generated code may call, and their ``math`` twins
_SCALAR_TWINS: dict[str, Callable[..., float]] = {
    "sqrt": math.sqrt, "sin": math.sin, "cos": math.cos, "tan": math.tan, "exp": math.exp,
    "log": math.log, "arcsin": math.asin, "arccos": math.acos, "arctan": math.atan,
    "arctan2": math.atan2, "sinh": math.sinh, "cosh": math.cosh, "tanh": math.tanh,
    "log1p": math.log1p, "expm1": math.expm1,
}
#: ``**`` with an integer exponent (the printer writes negative ones as ``(-2.0)``): a float
#: base gives a float (or raises), never a complex number
_INT_POWER = re.compile(r"\*\*\s*(?:\d+(?:\.0)?(?![\d.])|\(-\d+(?:\.0)?\))")


@functools.cache
def _scalar_twin(name: str) -> Callable[..., float]:
    """``math``'s function for numpy's ``name`` if the two agree bit for bit on a probe of
    values (both call the platform's libm on a float64 scalar where numpy has no SIMD
    loop), else numpy's own function (exact, merely slower)."""
    npf = getattr(np, name)
    mf = _SCALAR_TWINS[name]
    rng = np.random.default_rng(0)
    probe = np.concatenate([np.linspace(-7.0, 7.0, 211), np.geomspace(1e-6, 1e3, 60),
                            rng.standard_normal(2000) * 10.0 ** rng.uniform(-4, 3, 2000)]).tolist()
    args = [(v, w) for v in probe[::40] for w in probe[::41]] if name == "arctan2" else [(v,) for v in probe]
    for a in args:
        try:
            with np.errstate(all="ignore"):
                want = float(npf(*a))
            got = mf(*a)
        except (ArithmeticError, ValueError):
            continue
        if not (want == got or (math.isnan(want) and math.isnan(got))):
            return npf
    return mf


def scalar_function(fn) -> Callable[..., list] | None:
    """The code ``fn`` runs, on Python floats: ``fn``'s numbers for one history, faster.

    Called with Python floats, the generated straight-line code computes what ``fn``
    computes on numpy float64 scalars — the same IEEE operations in the same order (``+``,
    ``*``, ``/``, integer powers, and each function through its ``math`` twin where the two
    agree, :func:`_scalar_twin`) — at a fraction of numpy's per-operation cost.  Where
    numpy would return inf or NaN the floats raise instead (``ArithmeticError``,
    ``ValueError``, ``TypeError``): callers catch those and call ``fn``.  ``None`` when
    the code calls something else (``select``, ``amax``, …), has a non-integer power (a
    negative base would give a complex number, not NaN) or may be complex-valued.
    """
    return _float_version(fn, elementwise=False)


def elementwise_function(fn) -> Callable[..., list] | None:
    """The code ``fn`` runs, on Python floats: ``fn``'s numbers on float64 *arrays*, element
    by element (an integrand at one quadrature node, where the reference path evaluates
    all nodes as one array).

    On arrays numpy computes ``v**2`` as ``v*v`` and ``v**-1`` as ``1/v`` (its fast paths
    for those exponents), where a float64 scalar and a Python float call ``pow``: the two
    differ in the last bit for about one square in a thousand.  So here those powers are
    written as the product and the quotient, other integer powers stay ``pow`` (as numpy's
    array loop), and only ``+``, ``-``, ``*``, ``/``, ``sqrt`` and ``abs`` are allowed
    (IEEE correctly rounded on both sides; numpy's SIMD loops for ``sin``, ``exp``, … need
    not agree with ``math``'s): ``None`` otherwise.  Where numpy would divide by zero the
    floats raise (``ArithmeticError``, ``ValueError``, ``TypeError``).
    """
    return _float_version(fn, elementwise=True)


def _float_version(fn, elementwise: bool) -> Callable[..., list] | None:
    """:func:`_scalar_version` of ``fn``'s kept source, made once per function."""
    code = getattr(fn, "__certify_code__", None)
    if code is None:
        return None
    attr = "__certify_elementwise__" if elementwise else "__certify_scalar__"
    if attr not in fn.__dict__:
        setattr(fn, attr, _scalar_version(code, elementwise=elementwise))
    return fn.__dict__[attr]


class _ArrayPowers(ast.NodeTransformer):
    """``b**2`` → ``b*b`` and ``b**-1`` → ``1.0/b`` where ``b`` reads an argument (an array
    on numpy's side, whose fast paths those are; a constant base is a scalar there, whose
    ``**`` is ``pow`` as here).  ``b`` is evaluated once: a name as it is, an expression
    through an assignment expression."""

    def __init__(self) -> None:
        self.k = 0
        self.live: set[str] = set()  # the arguments and the names assigned from them

    def _reads(self, e: ast.AST) -> bool:
        return any(isinstance(n, ast.Name) and n.id in self.live for n in ast.walk(e))

    def visit_FunctionDef(self, node: ast.FunctionDef) -> ast.AST:
        self.live = {a.arg for a in node.args.args}
        self.generic_visit(node)
        return node

    def visit_Assign(self, node: ast.Assign) -> ast.AST:
        self.generic_visit(node)
        if self._reads(node.value):
            self.live |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        return node

    def _once(self, b: ast.expr) -> tuple[ast.expr, ast.expr]:
        if isinstance(b, ast.Name | ast.Constant):
            return b, b
        self.k += 1
        name = f"_pw{self.k}"
        return ast.NamedExpr(ast.Name(name, ast.Store()), b), ast.Name(name, ast.Load())

    def visit_BinOp(self, node: ast.BinOp) -> ast.AST:
        self.generic_visit(node)
        if isinstance(node.op, ast.Pow) and self._reads(node.left):
            e = node.right
            if (isinstance(e, ast.UnaryOp) and isinstance(e.op, ast.USub)
                    and isinstance(e.operand, ast.Constant)):
                value = -e.operand.value
            elif isinstance(e, ast.Constant):
                value = e.value
            else:
                return node
            if isinstance(value, int | float) and value == 2:
                first, again = self._once(node.left)
                return ast.copy_location(ast.BinOp(first, ast.Mult(), again), node)
            if isinstance(value, int | float) and value == -1:
                return ast.copy_location(ast.BinOp(ast.Constant(1.0), ast.Div(), node.left), node)
        return node


def _scalar_version(code: tuple[str, tuple[str, ...]],
                    elementwise: bool = False) -> Callable[..., list] | None:
    """:func:`scalar_function` (or, ``elementwise``, :func:`elementwise_function`) of the
    code ``(source, imports)``."""
    source, _imports = code
    if source.count("**") != len(_INT_POWER.findall(source)):
        return None
    tree = ast.parse(source)
    bound = {a.arg for node in ast.walk(tree) if isinstance(node, ast.arguments) for a in node.args}
    bound |= {t.id for node in ast.walk(tree) if isinstance(node, ast.Assign) for t in node.targets
              if isinstance(t, ast.Name)}
    base = _base_namespace()
    ns: dict = {}
    for name in {node.id for node in ast.walk(tree) if isinstance(node, ast.Name)} - bound:
        obj = base.get(name)
        if isinstance(obj, float):
            ns[name] = obj  # pi, e, inf, nan
        elif elementwise and name not in ("sqrt", "abs"):
            return None
        elif name in _SCALAR_TWINS:
            ns[name] = math.sqrt if elementwise else _scalar_twin(name)
        elif name == "abs":
            ns[name] = abs
        else:
            return None  # select, amax, ... or a name the code does not define
    if elementwise:
        exps = {float(e.strip("*() ")) for e in _INT_POWER.findall(source)}
        if exps - {2.0, -1.0} and not array_powers_are_pow():
            return None  # numpy's array power is not pow here: no float version
        tree = ast.fix_missing_locations(_ArrayPowers().visit(tree))
    local: dict = {}
    exec(compile(tree, "<certify-scalar-code>", "exec"), ns, local)
    return local[_FUNCNAME]


def _may_be_complex(body) -> bool:
    items = body if isinstance(body, list | tuple) else [body]
    for e in items:
        e = sp.sympify(e)
        if e.has(sp.I) or any(p.base.is_Number and p.base.is_negative and not p.exp.is_Integer
                              for p in e.atoms(sp.Pow)):
            return True
    return False


def _real_valued(fn):
    def real(v):
        if np.iscomplexobj(v):
            v = np.asarray(v)
            return np.where(v.imag == 0, v.real, np.nan)
        return v

    def call(*a):
        out = fn(*a)
        return [real(v) for v in out] if isinstance(out, list | tuple) else real(out)

    return call


def compile_quantities(
    exprs: Mapping[str, sp.Expr | sp.ImmutableMatrix],
    values: Mapping[sp.Symbol, sp.Expr],
    feature_order: Sequence[sp.Symbol],
) -> Evaluator:
    """Compile named expressions (parameters substituted) over the features they use.

    Parameters are substituted and features renamed to safe identifiers in one
    ``xreplace`` pass (each rebuild of a large tree re-runs sympy's constructors).  The key
    of the code cache (:mod:`certify.numeric.codecache`) is taken on these inputs, before
    substituting, so a cached compilation skips the substitution too."""
    items = list(exprs.items())
    shapes = [list(e.shape) if isinstance(e, sp.MatrixBase) else None for _, e in items]
    raw = [list(e) if isinstance(e, sp.MatrixBase) else sp.sympify(e) for _, e in items]
    return compile_lazily("compile_quantities", [[n for n, _ in items], shapes, raw], lambda: exprs,
                          values, feature_order)


def compile_lazily(
    kind: str,
    key_parts: Sequence,
    make: Callable[[], Mapping[str, sp.Expr | sp.ImmutableMatrix]],
    values: Mapping[sp.Symbol, sp.Expr],
    feature_order: Sequence[sp.Symbol],
) -> Evaluator:
    """:func:`compile_quantities` of ``make()``, keyed by ``kind`` and ``key_parts`` (sympy trees,
    lists, plain values that determine ``make()``'s result) with the parameter values and the
    feature order: when the code cache has the key, ``make`` is never called — e.g. a
    constraint's Jacobian is not differentiated again (:class:`~certify.search.project.Constraint`)."""
    pairs = sorted(([k, sp.sympify(v)] for k, v in values.items()), key=lambda kv: str(kv[0]))
    key = codecache.digest(kind, [list(key_parts), pairs, list(feature_order)])
    done = _QUANTITIES.get(key) if key is not None else None
    if done is not None:
        return Evaluator(*done)
    hit = codecache.load(key)
    if hit is not None:
        ev = _evaluator_from_entry(hit, feature_order)
        if ev is not None:
            codecache.remember(_QUANTITIES, key, (ev.names, ev.features, ev.shapes, ev._fn))
            return ev
    exprs = make()
    names, shapes, flat = [], [], []
    rename = {s: sp.Symbol(f"_f{k}") for k, s in enumerate(feature_order)}
    back = {v: k for k, v in rename.items()}
    subs = {**values, **rename}
    for name, e in exprs.items():
        names.append(name)
        if isinstance(e, sp.MatrixBase):
            shapes.append(tuple(e.shape))
            flat.extend(sp.sympify(x).xreplace(subs) for x in e)
        else:
            shapes.append(None)
            flat.append(sp.sympify(e).xreplace(subs))
    used = set().union(*(x.free_symbols for x in flat)) if flat else set()
    missing = [s for s in used if s not in back]
    if missing:
        raise ValueError(f"unknown symbols in expressions: {sorted(map(str, missing))}")
    pos = {s: k for k, s in enumerate(feature_order)}
    feats = tuple(s for s in feature_order if rename[s] in used)
    args = [rename[s] for s in feats]
    meta = {"features": [pos[s] for s in feats], "names": names,
            "shapes": [None if sh is None else list(sh) for sh in shapes]}
    fn = _cached_function(key, lambda: _generate(args, flat, False), meta)
    entry = (tuple(names), feats, tuple(shapes), fn)
    if key is not None:
        codecache.remember(_QUANTITIES, key, entry)
    return Evaluator(*entry)


def _evaluator_from_entry(hit, feature_order: Sequence[sp.Symbol]) -> Evaluator | None:
    """The evaluator of a cache entry of :func:`compile_lazily` (``None`` if its metadata is
    malformed: the caller compiles afresh)."""
    source, imports, meta, _ = hit
    idx, names, shapes = meta.get("features"), meta.get("names"), meta.get("shapes")
    order = list(feature_order)
    if not (isinstance(idx, list) and all(isinstance(k, int) and 0 <= k < len(order) for k in idx)
            and isinstance(names, list) and all(isinstance(n, str) for n in names)
            and isinstance(shapes, list) and len(shapes) == len(names)
            and all(sh is None or (isinstance(sh, list) and len(sh) == 2
                                   and all(isinstance(v, int) and v >= 0 for v in sh)) for sh in shapes)):
        return None
    fn = _from_source(source, imports)
    fn = _real_valued(fn) if meta.get("complex") else _keep_source(fn, source, imports)
    return Evaluator(tuple(names), tuple(order[k] for k in idx),
                     tuple(None if sh is None else (sh[0], sh[1]) for sh in shapes), fn)


#: compile_lazily results per cache key (one process): ``(names, features used, shapes, function)``
_QUANTITIES: dict[str, tuple] = {}


def evaluator(model: Model, names: Sequence[str] | None = None) -> Evaluator:
    """The model's compiled evaluator for ``names`` (default: all), cached on the model."""
    cache: dict = model.__dict__.setdefault("_evaluators", {})
    key = tuple(names) if names is not None else None
    if key not in cache:
        q = quantities(model, names)
        if names is not None:
            unknown = [n for n in names if n not in q]
            if unknown:
                raise KeyError(f"unknown quantities {unknown}; known: {sorted(quantities(model))}")
            q = {n: q[n] for n in names}
        cache[key] = compile_quantities(q, model.values, model.features.symbols())
    return cache[key]


def integrand_function(model: Model, integrand: sp.Expr):
    """Compile an integrand ``q(x(t+θ), θ)`` to ``fn(states_dict, theta) -> array``."""
    q = sp.sympify(integrand).xreplace(model.values)
    free = q.free_symbols  # once: per state it cost ~0.17 s per integral at N = 10⁴
    syms = [s for s in model.state_symbols if s in free]
    fn = lambdify_numpy([*syms, THETA], q, dummify=True)
    names = [str(s) for s in syms]

    def call(values: Mapping[str, np.ndarray], theta: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            return fn(*(values[n] for n in names), theta)

    call.states = tuple(names)  # the states it reads: callers interpolate only these
    return call


def structure(exprs: Sequence[sp.Basic], is_leaf) -> tuple[tuple, list[sp.Basic]]:
    """The shape of ``exprs`` with their leaves numbered, and the leaves in that numbering.

    A preorder walk: every node as its head and number of arguments, numbers and other
    atoms as themselves, a symbol for which ``is_leaf`` holds as ``("leaf", k)`` with
    ``k`` its first appearance.  Two lists of expressions with equal structure are the
    same expressions up to a one-to-one renaming of their leaves — stored arguments in
    the same order — so code compiled from one of them evaluates the other when given the
    other's leaves in the same numbering.  (No sympy expression is rebuilt: a walk costs
    a fraction of the ``xreplace`` that substituting parameters into each of 10⁴
    subsystems' ``𝔞_i`` would.)
    """
    sig: list = []
    local: dict[sp.Basic, int] = {}
    stack = list(reversed(exprs))
    while stack:
        e = stack.pop()
        if e.is_Atom:
            if e.is_Symbol and is_leaf(e):
                k = local.get(e)
                if k is None:
                    k = local[e] = len(local)
                sig.append(("leaf", k))
            else:
                sig.append((type(e), e._hashable_content()) if e.is_Number else e)
        else:
            args = e.args
            sig.append((e.func, len(args)))
            stack.extend(reversed(args))
    return tuple(sig), list(local)


@dataclass(frozen=True, eq=False)
class _Group:
    fn: object  # compiled canonical quantities of one member
    idx: np.ndarray  # (k, g): feature row of each placeholder, per member
    dest: tuple[tuple[str, np.ndarray], ...]  # per output element: (prefix, columns (g,))


class StackedEvaluator:
    """Per-object quantities ``q[o]`` (``f[i]``, ``a[i]``, ``V[i]``, …) for many objects at once.

    ``blocks``: ``[(prefixes, objects), …]``, e.g. ``[(("f", "g"), subsystems)]``.  Objects
    whose quantities have the same :func:`canonical_form` (a family's instances, up to
    the few whose neighbours' names sort differently) are compiled once and evaluated on
    stacked feature rows: one call per group instead of one expression per object, which
    keeps a network's step O(N) with numpy, not Python, doing the N.

    Call with ``F`` ``(len(features), B)``; returns per prefix a ``(B, width)`` array in
    which object ``o``'s entries (a matrix row-major) are columns ``columns[prefix][o]``.
    :meth:`bind` composes a row selection, so a caller holding a larger source array
    skips building ``F``.  The arithmetic is each object's own compiled expression
    (parameters substituted, common subexpressions eliminated per group): it equals
    :class:`Evaluator`'s up to the order in which cse shares
    terms across objects (bit-identical on the models in ``tests/``).

    """

    #: groups smaller than this are evaluated by the model's per-name Evaluator instead
    MIN_GROUP = 16

    def __init__(self, model: Model, blocks: Sequence[tuple[Sequence[str], Sequence[str]]],
                 *, min_group: int | None = None):
        min_group = self.MIN_GROUP if min_group is None else max(1, int(min_group))
        names = [f"{q}[{o}]" for qs, objs in blocks for o in objs for q in qs]
        exprs = quantities(model, names)
        unknown = [n for n in names if n not in exprs]
        if unknown:
            raise KeyError(f"unknown quantities {unknown[:5]}")
        order = model.features.symbols()
        rank = {sym: k for k, sym in enumerate(order)}
        self.columns: dict[str, dict[str, slice]] = {}
        self.width: dict[str, int] = {}
        pending: dict[tuple, list] = {}  # key -> [flat exprs of the first, leaves, columns, names]
        for qs, objs in blocks:
            for q in qs:
                self.columns.setdefault(q, {})
                self.width.setdefault(q, 0)
            for o in objs:
                flat: list[sp.Basic] = []
                cols: list[int] = []
                for q in qs:
                    e = exprs[f"{q}[{o}]"]
                    elems = list(e) if isinstance(e, sp.MatrixBase) else [e]
                    c0 = self.width[q]
                    self.columns[q][o] = slice(c0, c0 + len(elems))
                    self.width[q] = c0 + len(elems)
                    flat.extend(sp.sympify(x) for x in elems)
                    cols.extend(range(c0, c0 + len(elems)))
                sig, leaves = structure(flat, rank.__contains__)
                key = (tuple(q for q in qs for _ in range(self.columns[q][o].stop
                                                           - self.columns[q][o].start)), sig)
                entry = pending.setdefault(key, [flat, [], [], []])
                entry[1].append(leaves)
                entry[2].append(cols)
                entry[3].append([f"{q}[{o}]" for q in qs])
        used = {s for entry in pending.values() for leaves in entry[1] for s in leaves}
        self.features: tuple[sp.Symbol, ...] = tuple(sorted(used, key=rank.__getitem__))
        pos = {s: k for k, s in enumerate(self.features)}
        groups = []
        # objects alike fewer than min_group others: the model's own Evaluator (the same
        # compiled code as any other consumer asking for these quantities — cse shares terms
        # across objects there, which changes the order of some sums — so a model without
        # large families is simulated bit for bit as before; stacking a few objects would
        # not be faster anyway), in the order the blocks list them
        entries = list(pending.values())
        order_of: dict[str, int] = {n: k for k, n in enumerate(names)}
        lone_names = sorted((n for e in entries if len(e[1]) < min_group for member in e[3]
                             for n in member), key=order_of.__getitem__)
        self._lone = None
        if lone_names:
            ev = evaluator(model, lone_names)
            dest = []
            for name in lone_names:
                q, o = name[:name.index("[")], name[name.index("[") + 1:-1]
                dest.append((name, q, self.columns[q][o]))
            self._lone = (ev, np.array([pos[f] for f in ev.features], dtype=np.intp), tuple(dest))
        for (prefixes, _), (flat, members, mcols, _) in pending.items():
            if len(members) < min_group:
                continue
            # the first member's own expressions, compiled as compile_quantities compiles
            # them (parameters substituted and features renamed _f{k} in one xreplace: sympy
            # orders sums by those names), its leaves in their numbering as arguments
            ren = {s: sp.Symbol(f"_f{rank[s]}") for s in members[0]}
            subs = {**model.values, **ren}
            body = [x.xreplace(subs) for x in flat]
            stray = set().union(*(x.free_symbols for x in body)) - set(ren.values())
            if stray:
                raise ValueError(f"unknown symbols in expressions: {sorted(map(str, stray))}")
            fn = lambdify_numpy([ren[s] for s in members[0]], body)
            idx = np.array([[pos[s] for s in leaves] for leaves in members], dtype=np.intp).T
            idx = idx.reshape(len(members[0]), len(members))
            colarr = np.array(mcols, dtype=np.intp).T  # (elements, g)
            groups.append(_Group(fn, idx, tuple(zip(prefixes, colarr))))
        self.groups: tuple[_Group, ...] = tuple(groups)
        self._idx = (*(g.idx for g in self.groups),
                     *((self._lone[1],) if self._lone is not None else ()))

    def bind(self, rows: np.ndarray):
        """``call(src)`` evaluating on ``F = src[rows]`` without forming ``F``."""
        rows = np.asarray(rows, dtype=np.intp)
        idx = tuple(rows[i] for i in self._idx)
        return lambda src: self._run(src, idx)

    def __call__(self, F: np.ndarray) -> dict[str, np.ndarray]:
        F = np.asarray(F, dtype=float)
        if F.ndim != 2 or F.shape[0] != len(self.features):
            raise ValueError(f"expected features of shape ({len(self.features)}, B), got {F.shape}")
        return self._run(F, self._idx)

    def _run(self, src: np.ndarray, idxs) -> dict[str, np.ndarray]:
        B = src.shape[1]
        out = {q: np.empty((B, w)) for q, w in self.width.items()}
        with np.errstate(all="ignore"):  # NaN/inf are reported by the consumers
            for g, idx in zip(self.groups, idxs):
                vals = g.fn(*src[idx])  # type: ignore[operator]
                for v, (q, cols) in zip(vals, g.dest):
                    out[q][:, cols] = v.T if np.ndim(v) == 2 else v
        if self._lone is not None:
            ev, _, dest = self._lone
            vals = ev(src[idxs[-1]])
            for name, q, cols in dest:
                out[q][:, cols] = vals[name].reshape(B, -1)
        return out
