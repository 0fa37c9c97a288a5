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

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import sympy as sp
from sympy.printing.numpy import NumPyPrinter

from certify.model.system import Model

__all__ = ["Evaluator", "compile_quantities", "evaluator", "integrand_function", "quantities"]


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


def compile_quantities(
    exprs: Mapping[str, sp.Expr | sp.ImmutableMatrix],
    values: Mapping[sp.Symbol, sp.Expr],
    feature_order: Sequence[sp.Symbol],
) -> Evaluator:
    """Compile named expressions (parameters substituted) over the features they use.

    Parameters are substituted and features renamed to safe identifiers in one
    ``xreplace`` pass (each rebuild of a large tree re-runs sympy's constructors)."""
    rename = {s: sp.Symbol(f"_f{k}") for k, s in enumerate(feature_order)}
    back = {v: k for k, v in rename.items()}
    subs = {**values, **rename}
    names, shapes, flat = [], [], []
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
    feats = tuple(s for s in feature_order if rename[s] in used)
    fn = sp.lambdify([rename[s] for s in feats], flat, modules="numpy", cse=True,
                     dummify=False, printer=_NumPyPrinter())
    return Evaluator(tuple(names), feats, tuple(shapes), fn)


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
    from certify.model.features import THETA

    q = sp.sympify(integrand).xreplace(model.values)
    free = q.free_symbols  # once: per state it cost ~0.17 s per integral at N = 10⁴
    syms = [s for s in model.state_symbols if s in free]
    fn = sp.lambdify([*syms, THETA], q, modules="numpy", cse=True, dummify=True,
                     printer=_NumPyPrinter())
    names = [str(s) for s in syms]

    def call(values: Mapping[str, np.ndarray], theta: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            return fn(*(values[n] for n in names), theta)

    call.states = tuple(names)  # the states it reads: callers interpolate only these
    return call
