"""Local checking: each subsystem's conditions from its own neighbourhood only (issue 9).

The paper's conditions are *distributed*: ``mclf.bounds[i]`` (Def. 4(i)) reads only
``V_i``, ``mclf.decrease[i]`` (Def. 4(ii), eq. (5)) and ``dscp[i]`` (Def. 5) only
subsystem ``i``'s dynamics, its functional and the ``V_j`` of the neighbours its gains
``γ_ij`` read.  This module checks them at a cost linear in the number of subsystems:

* **One structure, one evaluator.**  The instances of a family (:mod:`certify.model.family`)
  are translates of one representative ``r``.  Its terms are derived once
  (:func:`certify.model.calculus.lyapunov_terms`, the derivation the full checker's
  ``model.derived`` uses) on a small model of ``r``'s neighbourhood, and the full
  checker's own condition classes (:class:`~certify.conditions.lyapunov.BoundsCondition`,
  :class:`~certify.conditions.lyapunov.DecreaseCondition`,
  :class:`~certify.conditions.lyapunov.DSCPCondition`) are built on that small model once,
  so the margins, scales, constraint sets and domains are *theirs*.  Those expressions are
  compiled once with per-index parameters (``SUB.k`` from arrays) left as *inputs*, and
  every instance is evaluated by the same function on arrays over (instance, sample).
  Instances that are not translates of a representative (explicit tables, families parsed
  instance by instance, per-index parameters inside integrands) are structures of their own.
* **Neighbourhood sampling.**  Histories are drawn only for the states the margin reads
  (the *neighbourhood*: ``x_{i−1}, x_i, x_{i+1}`` for (5) on a ring, ``x_i`` alone for the
  bounds), each in its own instance's region box; other states do not enter the margin,
  so this is the condition on the whole network.  The samplers, domains and verdict rules
  are those of the full checker (see each kind below).
* **Streaming.**  Samples are drawn in fixed *units* (``UNIT_INSTANCES`` instances ×
  ``UNIT_SAMPLES`` sample indices), each from its own generator seeded by ``(seed,
  kind, structure, unit)``; rows are sample-major, so every instance gets its share of
  each history family of :func:`~certify.numeric.history.sample_histories`.  Units are
  reduced exactly (counts, and the best few candidates per instance with ties broken by
  sample index), so memory is bounded by the chunk and results do not depend on the chunk
  size or on where chunks run.
* **Search where the samples are.**  The adversarial (1+λ) search of an *instance block*
  (``UNIT_INSTANCES`` instances) starts from that block's reduced candidates and is seeded
  by ``(seed, kind, structure, block)``: it runs in the task that reduced the block when one
  task held all of the block's units, else as its own task after the block's partials are
  merged — same result either way, in-process or on any number of dask workers
  (:func:`check_family_local` ``map_chunks``).  A violation counts only after
  :func:`certify.conditions.reeval.reevaluate` confirms it (finer quadrature, 40 digits),
  in the parent, in instance order, for at most ``MAX_CONFIRM`` instances per structure.
* **Small gain.**  ``mclf.small_gain`` builds the sparse gain matrix (exact rationals)
  and calls :func:`certify.prove.small_gain.solve_small_gain` (sparse spectral radius /
  LP above its dense limit).

Kinds (:data:`LOCAL_KINDS`), each with the full checker's rules:

* ``mclf.bounds[i]`` — samples as :meth:`BoundsCondition._samples` (half in the region,
  the rest in shells ``|x − x*| ≤ 10⁻³, 10⁻¹, 10``); with ``α1``/``α2``: ``α1 ≤ V_i ≤ α2``;
  without: ``V_i ≥ 0``, ``V_i2 ≥ 0``, ``V_i(x*) = 0`` (40 digits unless both terms are zero
  in floats), ``V_i1 > 0`` on spheres and growth along rays.
* ``mclf.decrease[i]`` — on ``{b_i = 0}`` (unbounded inputs: Gauss–Newton on the current
  state ``φ_i(0)``, a point value independent of the other features) or with the exact
  support function of the input box.
* ``dscp[i]`` — ``sup r_i`` on the shells ``‖φ − x*‖ ∈ [δ/10, δ]``, ``δ = 10⁰ … 10⁻⁸``
  (:data:`~certify.conditions.lyapunov.DSCP_DELTAS`), samples plus a search per shell;
  the norm is over the neighbourhood's states (DESIGN.md correction 3 reads the ball on
  the whole ``φ``; ``r_i`` depends only on the neighbourhood ``N`` and ``‖φ_N‖ ≤ ‖φ‖``, so
  the ball's image is the neighbourhood's ball and ``sup r_i → 0`` is the same statement).
* ``mclf.small_gain`` — network-wide, exact.

The barrier and sliding conditions are not local: their domains are the product sets
``Int(S)``, ``∂S`` of the whole network (DESIGN.md §1 item 9) — see
:mod:`certify.conditions.distributed`, which delegates them to the full checker.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from fractions import Fraction
from typing import Any

import numpy as np
import scipy.sparse as sps
import sympy as sp

from certify.conditions import catalogue
from certify.conditions.base import (
    CheckSettings,
    ConditionResult,
    history_counterexample,
    relative_violation,
    within_tolerance,
)
from certify.conditions.lyapunov import (
    BOUNDS_RAYS,
    BOUNDS_SHELLS,
    BOUNDS_SPHERES,
    DSCP_DELTAS,
    bounds_check_scale,
    bounds_checks,
    bounds_equilibrium_fails,
    bounds_radial_growth,
    bounds_sphere_points,
    bounds_strata,
    deviation_norm,
    dscp_curve_text,
    dscp_effort,
    dscp_epsilon_margin,
    dscp_samples_per_shell,
    dscp_surrogate,
    dscp_verdict,
    relative_margin,
    row_max,
)
from certify.errors import UsageError
from certify.model.calculus import Derived, LyapunovTerms, lyapunov_terms
from certify.model.family import FamilyInfo
from certify.model.features import (
    DelayFeature,
    DoubleIntegralFeature,
    FeatureTable,
    IntegralFeature,
    StateFeature,
    real_symbol,
)
from certify.model.system import Model, S
from certify.numeric.compile import Evaluator, compile_quantities
from certify.numeric.history import History, default_edges, evaluate_features, sample_histories

__all__ = [
    "DEFAULT_KINDS",
    "LOCAL_KINDS",
    "MAX_CONFIRM",
    "UNIT_INSTANCES",
    "UNIT_SAMPLES",
    "Structure",
    "check_family_local",
    "structures",
]

#: condition kinds this module decides (in the full checker's order for one subsystem)
LOCAL_KINDS = catalogue.LOCAL_KINDS
#: what :func:`check_family_local` checks unless told otherwise (the kinds it covered first;
#: :func:`certify.conditions.distributed.check_local_report` and the CLI pass LOCAL_KINDS)
DEFAULT_KINDS = ("mclf.decrease", "mclf.small_gain")
#: a sampling unit: this many instances × this many samples, one generator each
UNIT_INSTANCES = 64
UNIT_SAMPLES = 1024
#: candidates kept per instance (search starts and counterexample candidates)
KEEP = 2
#: the local search: KEEP starts × LAMBDA offspring per instance for at most SEARCH_STEPS
#: steps (``settings.search_iterations`` if fewer; DSCP: a quarter per shell, as the full
#: checker's).  The full checker runs 16 L-BFGS-B starts per condition, far beyond a
#: per-instance budget at 10⁴ instances; a start stops once its step size falls below
#: SIGMA_STOP (converged)
SEARCH_STEPS = 40
LAMBDA = 4
SIGMA_STOP = 1e-5
#: instance blocks searched in one batch by a finishing task (results do not depend on it)
FINISH_BLOCKS = 8
#: instances per structure and kind whose float violations are re-evaluated (40-digit
#: re-evaluation costs ~0.1 s each); further ones are reported inconclusive, saying so
MAX_CONFIRM = 20
_NOKEY = np.iinfo(np.int64).max

#: ``map_chunks(fn, chunks) -> iterable of results`` (e.g. a dask client's map + gather)
MapChunks = Callable[[Callable[[Any], Any], Sequence[Any]], Iterable[Any]]


# --------------------------------------------------------------------------- structures
@dataclass(frozen=True, eq=False)
class Structure:
    """One compiled evaluator of one condition kind shared by ``instances`` (index order).

    ``nbhd`` is a small :class:`Model` over the representative's neighbourhood states
    (its ``derived`` holds the representative's terms only); ``slots[i]`` lists, for
    instance ``i``, the subsystems that play the neighbourhood's subsystems (so regions,
    parameters and names are looked up per instance); ``params`` are the per-index
    parameter symbols left as evaluator inputs, with ``param_values[i]`` their values
    for instance ``i``; ``lo``/``hi``/``x_eq`` are instance ``i``'s region box and
    equilibrium over the neighbourhood's states.  ``exprs`` are the compiled quantities
    (the full checker's condition's), ``evaluator`` computes them.
    """

    kind: str
    key: str
    representative: str
    instances: tuple[str, ...]
    nbhd: Model
    terms: LyapunovTerms
    exprs: Mapping[str, sp.Expr]
    domain: str
    own_states: tuple[str, ...]
    own_output: tuple[int, ...]  # indices of the own output states in nbhd.states
    params: tuple[sp.Symbol, ...]
    param_values: np.ndarray  # (instances, params)
    lo: np.ndarray  # (instances, nbhd states)
    hi: np.ndarray
    x_eq: np.ndarray  # (instances, nbhd states)
    slots: tuple[tuple[str, ...], ...]
    edges: np.ndarray
    instants: tuple[float, ...]
    evaluator: Evaluator = field(repr=False)
    #: decrease: the constraint set {b_i = 0} and its Jacobian in the own current state
    constraint: tuple[sp.Expr, ...] = ()
    jac: Evaluator | None = field(default=None, repr=False)
    #: kind-specific compiled helpers (bounds: V1 on points, α2 of a norm)
    aux: Mapping[str, Evaluator] = field(default_factory=dict, repr=False)
    #: kind-specific settings (bounds: the checks; dscp: nothing)
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def margin(self) -> sp.Expr:
        return self.exprs["m"]

    @property
    def scale(self) -> sp.Expr:
        return self.exprs["scale"]

    @property
    def x_star(self) -> np.ndarray:
        """``(instances, own outputs)``: the equilibrium in the own output coordinates."""
        return self.x_eq[:, list(self.own_output)]

    def renaming(self, k: int) -> dict[str, str]:
        """Representative names → instance ``k``'s names (subsystems)."""
        return {sub.name: name for sub, name in zip(self.nbhd.subsystems, self.slots[k])}


def _family_of(model: Model) -> dict[str, tuple[FamilyInfo, int]]:
    """subsystem name → (its subsystem family, 1-based index)."""
    out = {}
    for fam in model.families:
        if fam.kind == "subsystem":
            for j, n in enumerate(fam.names):
                out[n] = (fam, j + 1)
    return out


def _neighbourhood(model: Model, exprs: Sequence[sp.Expr], own: str) -> tuple[list[str], FeatureTable]:
    """Subsystems whose states ``exprs`` read (own first, then model order), and their feature table."""
    ft = model.features
    syms = set()
    for e in exprs:
        syms.update(ft.of(e))
    owner = model.owner
    used: set[str] = {own}
    for s in syms:
        feat = ft.feature(s)
        if isinstance(feat, StateFeature | DelayFeature):
            used.add(owner[feat.state])
        else:
            for q in feat.integrand.free_symbols:
                if q.name in owner and ft.is_feature(q):
                    used.add(owner[q.name])
    order = {s.name: k for k, s in enumerate(model.subsystems)}
    subs = sorted(used, key=lambda n: (n != own, order[n]))
    table = FeatureTable()
    for n in subs:
        for st in model.subsystem(n).states:
            table.add_state(st)
    for s in ft.of(sum(exprs, sp.Integer(0))):
        feat = ft.feature(s)
        if not isinstance(feat, StateFeature):
            table.intern(feat)
    return subs, table


def _translate(model: Model, fam_of, slot_names: Sequence[str], d: int) -> tuple[str, ...] | None:
    """The slot subsystems translated by ``d`` indices (``None`` if a slot's family does not wrap)."""
    out = []
    for n in slot_names:
        if n not in fam_of:
            out.append(n)  # a fixed subsystem (e.g. a hub) is the same for every instance
            continue
        fam, j = fam_of[n]
        if fam.count == 1:
            out.append(n)
            continue
        if not fam.template.wrap:
            return None
        out.append(fam.names[(j - 1 + d) % fam.count])
    return tuple(out)


def _shareable(model: Model, lfam: FamilyInfo, slot_names: Sequence[str], fam_of) -> str:
    """Why the instances of ``lfam`` are *not* translates of the representative ('' if they are)."""
    if lfam.representative is None:
        return "the family was parsed instance by instance (its generated names clash)"
    fams = {id(fam_of[n][0]): fam_of[n][0] for n in slot_names if n in fam_of and fam_of[n][0].count > 1}
    for fam in fams.values():
        if fam.count != lfam.count:
            return f"neighbour family of {fam.count} instances differs from the {lfam.count} functionals"
        if fam.representative is None:
            return "a neighbour family was parsed instance by instance"
        if not fam.template.wrap:
            return "a neighbour family does not wrap (wrap = false)"
    # literal references to family members would not move with the index
    generated = set()
    for fam in model.families:
        if fam.count > 1:
            generated.update(fam.names)
            if fam.kind == "subsystem":
                generated.update(st for n in fam.names for st in model.subsystem(n).states)
    for fam in [lfam, *fams.values()]:
        clash = fam.template.literals & generated
        if clash:
            return f"the template names instance {sorted(clash)[0]!r} literally"
    # aligned indices: functional j sits on subsystem j (+ a constant shift)
    own_fam = fam_of.get(lfam.names[0])
    if own_fam is None:
        return "the functionals' subsystems are not a family"
    f0, j0 = own_fam
    for j, n in enumerate(lfam.names):
        if fam_of.get(n, (None, 0))[0] is not f0 or (fam_of[n][1] - 1 - j) % f0.count != (j0 - 1) % f0.count:
            return "functional and subsystem indices are not aligned"
    return ""


def _local_symbols(model: Model, exprs: Sequence[sp.Expr], slot_subs: Sequence[str]) -> list[sp.Symbol]:
    """Local parameter symbols ``SUB.k`` of the neighbourhood's subsystems used in ``exprs``."""
    free = set().union(*(sp.sympify(e).free_symbols for e in exprs))
    out = []
    for n in slot_subs:
        for sym in model.subsystem(n).parameters.values():
            if sym in free:
                out.append(sym)
    return out


def structures(model: Model, kind: str = "mclf.decrease") -> list[Structure]:
    """The structures of ``kind`` for ``model``'s Lyapunov functionals (one per family of translates)."""
    if kind not in _KINDS:
        raise UsageError(f"kind={kind!r} must be one of {', '.join(_KINDS)}")
    fam_of = _family_of(model)
    lfams = {}
    for fam in model.families:
        if fam.kind == "lyapunov":
            for n in fam.names:
                lfams[n] = fam
    done: set[str] = set()
    out: list[Structure] = []
    for ly in model.lyapunov:
        name = ly.subsystem
        if name in done:
            continue
        fam = lfams.get(name)
        if fam is not None and fam.representative is not None:
            rep = fam.names[fam.representative - 1]
            st = _build(model, rep, fam, fam_of, kind)
            if st is not None:
                out.append(st)
                done.update(st.instances)
                continue
        st = _build(model, name, None, fam_of, kind)
        assert st is not None
        out.append(st)
        done.add(name)
    return out


def _nbhd_model(model: Model, rep: str, subs: Sequence[str], table: FeatureTable,
                terms: LyapunovTerms) -> Model:
    """The representative's neighbourhood as a model of its own, its terms already derived.

    ``derived`` is seeded with ``terms`` (from :func:`lyapunov_terms`, the same derivation
    ``Model.derived`` runs for every functional): the neighbours' functionals are not part
    of this model, and deriving ``r``'s terms again would only repeat the work.
    """
    nbhd = replace(
        model,
        subsystems=tuple(model.subsystem(n) for n in subs),
        lyapunov=(model.lyapunov_of(rep),),
        barriers=(),
        sliding=(),
        features=table,
        families=(),
        qp=None,
        sliding_control=None,
        sontag=False,
    )
    nbhd.__dict__["derived"] = Derived({rep: terms}, {}, {})  # the cached_property's slot
    return nbhd


def _condition(kind: str, nbhd: Model, rep: str):
    """The full checker's condition object of ``kind`` for ``rep``, on the neighbourhood model."""
    from certify.conditions import lyapunov as L

    cls = {"mclf.bounds": L.BoundsCondition, "mclf.decrease": L.DecreaseCondition, "dscp": L.DSCPCondition}
    return cls[kind](nbhd, rep)


def _kind_exprs(kind: str, cond) -> tuple[dict[str, sp.Expr], dict[str, Any]]:
    """The quantities the local evaluator computes for ``kind``: the condition's own.

    Decrease: ``m_expr``/``scale_expr`` (margin of (5) with the support function or on
    ``{b_i = 0}``).  DSCP: ``a``, ``bnorm`` and the terms' scale (``r_i = max(a_i, 0)/|b_i|``).
    Bounds: ``V``, ``V1``, ``V2``, their size and ``V − α1(|φ(0) − x*|)`` exactly as
    :meth:`BoundsCondition.__init__` composes them (``x0norm``, ``alpha1``, ``alpha2``).
    """
    lt = cond.terms
    if kind == "mclf.decrease":
        return {"m": cond.m_expr, "scale": cond.scale_expr}, {}
    if kind == "dscp":
        return {"a": cond.a, "bn": cond.bnorm, "scale": lt.scale}, {}
    ex = {"V": lt.V, "V1": lt.V1, "V2": lt.V2, "vscale": sp.Abs(lt.V1) + sp.Abs(lt.V2)}
    if cond.alpha1 is not None:
        ex["lo"] = lt.V - cond.alpha1.xreplace({S: cond.x0norm})
    checks = bounds_checks(cond.alpha1, cond.alpha2)  # (label, quantity), BoundsCondition's order
    return ex, {"checks": tuple(checks), "alpha1": cond.alpha1, "alpha2": cond.alpha2,
                "definite": cond.alpha1 is None or cond.alpha2 is None}


def _build(model: Model, rep: str, fam: FamilyInfo | None, fam_of, kind: str) -> Structure | None:
    terms = lyapunov_terms(model, rep)
    sub = model.subsystem(rep)
    # the states the kind's quantities can read: V_i alone for the bounds, a_i and b_i else
    reads = [terms.V1, terms.V2] if kind == "mclf.bounds" else [terms.a, terms.scale, *terms.LgV1]
    slot_subs, table = _neighbourhood(model, reads, rep)
    if fam is not None:
        why = _shareable(model, fam, slot_subs, fam_of)
        r = fam.names.index(rep) + 1
        slots = []
        if not why:
            for i in range(1, fam.count + 1):
                t = _translate(model, fam_of, slot_subs, i - r)
                if t is None or t[0] != fam.names[i - 1]:
                    why = "the neighbourhood does not translate with the index"
                    break
                slots.append(t)
        if why:
            return None
        instances = tuple(fam.names)
    else:
        slots = [tuple(slot_subs)]
        instances = (rep,)
    nbhd = _nbhd_model(model, rep, slot_subs, table, terms)
    cond = _condition(kind, nbhd, rep)
    exprs, extra = _kind_exprs(kind, cond)
    constraint = tuple(getattr(cond, "constraint_exprs", ())) if kind == "mclf.decrease" else ()
    alpha2 = extra.get("alpha2")
    used = [*exprs.values(), *constraint, *([alpha2] if alpha2 is not None else [])]
    local = _local_symbols(model, used, slot_subs) if fam is not None else []
    # per-index parameters inside an integrand cannot be evaluator inputs (quadrature
    # compiles integrands with values substituted): then each instance is its own structure
    for s in table.symbols():
        feat = table.feature(s)
        if isinstance(feat, IntegralFeature | DoubleIntegralFeature) and feat.integrand.free_symbols & set(
            local
        ):
            return None
    inputs = set(local)
    values = {k: v for k, v in model.values.items() if k not in inputs}
    order = [*table.symbols(), *local]
    ev = compile_quantities(exprs, values, order)
    own_syms = list(sub.symbols)
    jac = None
    if constraint:
        J = sp.ImmutableMatrix([[sp.diff(c, x) for x in own_syms] for c in constraint])
        jac = compile_quantities({"c": sp.ImmutableMatrix(constraint), "J": J}, values, order)
    aux: dict[str, Evaluator] = {}
    if kind == "mclf.bounds":
        aux["V1"] = compile_quantities({"V1": terms.V1}, values, [*own_syms, *local])
        if alpha2 is not None:
            aux["a2"] = compile_quantities({"a2": alpha2}, values, [S, *local])
    # per-instance data: local parameter values, region boxes, equilibria
    states = list(table.states)
    pv = np.zeros((len(slots), len(local)))
    lo = np.zeros((len(slots), len(states)))
    hi = np.zeros_like(lo)
    xe = np.zeros_like(lo)
    rep_names = [s.name for s in nbhd.subsystems]
    eq_cache: dict[str, list[float]] = {}
    for k, names in enumerate(slots):
        m = dict(zip(rep_names, names))
        for q, sym in enumerate(local):
            owner, _, lname = sym.name.rpartition(".")
            pv[k, q] = float(model.values[real_symbol(f"{m[owner]}.{lname}")])
        col = 0
        for n in names:
            s_ = model.subsystem(n)
            if n not in eq_cache:
                eq_cache[n] = [float(model.numeric(e)) for e in s_.equilibrium]
            for j, (a_, b_) in enumerate(s_.region):
                lo[k, col], hi[k, col] = float(a_), float(b_)
                xe[k, col] = eq_cache[n][j]
                col += 1
    if kind == "mclf.bounds" and extra["alpha1"] is not None and len(slots) > 1 and \
            not np.all(xe == xe[0]):
        # α1(|φ_i(0) − x*|) is composed with the representative's x* (BoundsCondition.x0norm)
        return None
    out_idx = tuple(states.index(o) for o in sub.output)
    return Structure(
        kind=kind,
        # names the structure in the random streams: not the file path (fam.template.where
        # starts with it), so the same model gives the same result wherever it is loaded from
        key=f"[[{fam.kind}]] #{fam.table}" if fam else rep,
        representative=rep,
        instances=instances,
        nbhd=nbhd,
        terms=terms,
        exprs=exprs,
        domain=getattr(cond, "domain", ""),
        own_states=tuple(sub.states),
        own_output=out_idx,
        params=tuple(local),
        param_values=pv,
        lo=lo,
        hi=hi,
        x_eq=xe,
        slots=tuple(slots),
        edges=default_edges(nbhd),
        instants=tuple(float(t) for t in nbhd.features.instants()),
        evaluator=ev,
        constraint=constraint,
        jac=jac,
        aux=aux,
        extra=extra,
    )


# --------------------------------------------------------------------------- evaluation
def _salt(text: str) -> int:
    return sum((i + 1) * ord(c) for i, c in enumerate(text)) % (2**32)


def _fmt(x: float) -> str:
    return f"{x:.3g}" if math.isfinite(x) else str(x)


def _trusted(edges: np.ndarray, left: np.ndarray, right: np.ndarray,
             points: Mapping[float, np.ndarray] | None = None) -> History:
    """A :class:`History` of arrays this module built from validated ones, not validated again.

    ``History.__post_init__`` checks the edges and every shape and converts to float arrays
    (no copies for float64 input); the batches built here (slices, boxes, search proposals
    of validated histories) already satisfy it, and the checks ran on every search step.
    ``tests/test_local_speed_equivalence.py`` checks that this gives what the validating
    constructor gives."""
    h = object.__new__(History)
    object.__setattr__(h, "edges", edges)
    object.__setattr__(h, "left", left)
    object.__setattr__(h, "right", right)
    object.__setattr__(h, "points", {} if points is None else dict(points))
    return h


def _with_points(h: History, instants: Sequence[float]) -> History:
    """Explicit point values at every feature instant (so search can move them independently)."""
    pts = dict(h.points)
    for t in instants:
        if not any(abs(k - t) <= 1e-12 for k in pts):
            pts[t] = h.value_at(t).copy()
    return _trusted(h.edges, h.left, h.right, pts)


def _box(span: np.ndarray, lo: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``lo + span·u`` in one fresh array (the product's; the sum in place — same floats)."""
    out = span * u
    out += lo
    return out


def _boxed(h: History, lo: np.ndarray, hi: np.ndarray) -> History:
    """A unit-box batch mapped row by row into the boxes ``[lo, hi]`` (``(B, n)`` each)."""
    span = hi - lo
    s3, l3 = span[:, :, None], lo[:, :, None]
    return _trusted(h.edges, _box(s3, l3, h.left), _box(s3, l3, h.right),
                    {t: _box(span, lo, v) for t, v in h.points.items()})


def _nonzero(st: Structure, hist: History, inst: np.ndarray) -> np.ndarray:
    """Domain of (5): ``φ_i ≠ x_i*`` in the own output coordinates (on the whole history)."""
    return deviation_norm(hist, st.own_output, st.x_star[inst]) > 0


def _columns(st: Structure, hist: History, inst: np.ndarray, nodes: int, ev: Evaluator
             ) -> tuple[dict, list[sp.Symbol]]:
    """The evaluator's inputs on rows of instances ``inst``: features, and per-index parameters."""
    pset = set(st.params)
    fsyms = [s for s in ev.features if s not in pset]
    F = evaluate_features(st.nbhd, hist, fsyms, nodes=nodes) if fsyms else np.zeros((0, hist.batch))
    cols = {s: F[k] for k, s in enumerate(fsyms)}
    for q, sym in enumerate(st.params):
        cols[sym] = st.param_values[inst, q]
    return cols, fsyms


def _outputs(st: Structure, hist: History, inst: np.ndarray, nodes: int
             ) -> tuple[dict[str, np.ndarray], dict]:
    """``(evaluator outputs, input columns)`` on rows of instances ``inst``."""
    cols, _ = _columns(st, hist, inst, nodes, st.evaluator)
    return st.evaluator({s: cols[s] for s in st.evaluator.features}), cols


def _evaluate(
    st: Structure, hist: History, inst: np.ndarray, nodes: int, project: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray, History]:
    """Decrease: ``(margin, scale, converged, moved history)`` for rows of ``inst``."""
    cols, _ = _columns(st, hist, inst, nodes, st.evaluator)
    ok = np.ones(hist.batch, dtype=bool)
    if project and st.jac is not None:
        ok, cols, hist = _project(st, hist, cols, inst, nodes)
    out = st.evaluator({s: cols[s] for s in st.evaluator.features})
    return out["m"], out["scale"], ok, hist


def _project(st: Structure, hist: History, cols: dict, inst: np.ndarray, nodes: int,
             max_iter: int = 300, tol: float = 1e-13, step_tol: float = 1e-12):
    """Gauss–Newton on the own current state onto ``{b_i = 0}`` (a point value at θ = 0).

    The stopping rule of :func:`certify.search.project.project`, which the full checker
    uses (that one compiles the constraint with one instance's parameter values): converged
    means ``‖c‖ ≤ tol·(1 + ‖c(start)‖)`` *and* a last step ``≤ step_tol·(1 + ‖x‖)`` (degenerate
    zeros such as ``c = x⁴`` converge only linearly), a row whose residual does not halve in
    ten steps is stuck.  Each row moves on its own, so results do not depend on the batch.
    """
    assert st.jac is not None
    states = list(st.nbhd.states)
    own = [states.index(s) for s in st.own_states]
    own_syms = [st.nbhd.features.states[s] for s in st.own_states]
    for s in own_syms:
        cols.setdefault(s, hist.value_at(0.0)[:, states.index(s.name)].copy())
    missing = [s for s in st.jac.features if s not in cols]
    if missing:
        Fm = evaluate_features(st.nbhd, hist, missing, nodes=nodes)
        for k, s in enumerate(missing):
            cols[s] = Fm[k]
    B, K = hist.batch, len(own_syms)
    x = np.stack([np.asarray(cols[s], dtype=float).copy() for s in own_syms], axis=1)  # (B, K)
    base = {s: np.asarray(cols[s], dtype=float) for s in st.jac.features}

    def cj(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sub = {s: v[rows] for s, v in base.items()}
        for k, s in enumerate(own_syms):
            if s in sub:
                sub[s] = x[rows, k]
        o = st.jac(sub)
        c = np.asarray(o["c"], dtype=float).reshape(rows.size, -1)
        return c, np.asarray(o["J"], dtype=float).reshape(rows.size, c.shape[1], K)

    act = np.arange(B)
    c, J = cj(act)
    c, J = c.copy(), J.copy()
    with np.errstate(over="ignore", invalid="ignore"):
        c0 = np.sqrt((c**2).sum(axis=1))
    thresh = tol * (1.0 + np.where(np.isfinite(c0), c0, 0.0))
    last = np.full(B, np.inf)
    checkpoint = np.full(B, np.inf)
    stuck = np.zeros(B, dtype=bool)
    for it in range(1, max_iter + 1):
        with np.errstate(over="ignore", invalid="ignore"):
            res = np.sqrt((c[act] ** 2).sum(axis=1))
            xn = np.sqrt((x[act] ** 2).sum(axis=1))
            if it % 10 == 1:
                stuck[act] |= (~(res <= 0.5 * checkpoint[act]) & np.isfinite(checkpoint[act])
                               & (res > thresh[act]))
                checkpoint[act] = res
        done = (res <= thresh[act]) & (last[act] <= step_tol * (1.0 + xn))
        act = act[~done & ~stuck[act]]
        if not act.size:
            break
        fin = np.isfinite(c[act]).all(axis=1) & np.isfinite(J[act]).all(axis=(1, 2))
        stuck[act[~fin]] = True
        idx = act[fin]
        if not idx.size:
            continue
        with np.errstate(all="ignore"):
            if c.shape[1] == 1:  # pinv of a row g is gᵀ/|g|² (as project(); the SVD was most of it)
                g = J[idx, 0, :]
                nn = (g * g).sum(axis=1)
                step = np.where((nn > 0)[:, None], g * (c[idx, 0] / np.where(nn > 0, nn, 1.0))[:, None], 0.0)
            else:
                step = np.einsum("bkr,br->bk", np.linalg.pinv(J[idx], rcond=1e-13), c[idx])
        step[~np.isfinite(step)] = 0.0
        x[idx] -= step
        last[idx] = np.sqrt((step**2).sum(axis=1))
        c[idx], J[idx] = cj(idx)
    with np.errstate(over="ignore", invalid="ignore"):
        res = np.sqrt((c**2).sum(axis=1))
        xn = np.sqrt((x**2).sum(axis=1))
    ok = (res <= thresh) & (last <= step_tol * (1.0 + xn)) & np.all(np.isfinite(x), axis=1)
    for k, s in enumerate(own_syms):
        cols[s] = x[:, k]
    pts = dict(hist.points)
    p0 = hist.value_at(0.0).copy()
    p0[:, own] = x
    pts[0.0] = p0
    return ok, cols, _trusted(hist.edges, hist.left, hist.right, pts)


# --------------------------------------------------------------------------- reduction
def _hist_data(h: History, instants: Sequence[float], rows: np.ndarray | None = None
               ) -> dict[str, np.ndarray]:
    """A history batch as arrays: ``left``/``right`` ``(B, n, P)``, ``points`` ``(B, T, n)``."""
    pts = np.stack([h.value_at(t) for t in instants], axis=1)
    if rows is None:
        return {"left": h.left, "right": h.right, "points": pts}
    return {"left": h.left[rows], "right": h.right[rows], "points": pts[rows]}


def _hist_of(d: Mapping[str, np.ndarray], edges: np.ndarray, instants: Sequence[float]) -> History:
    P = d["points"]
    return _trusted(edges, d["left"], d["right"], {t: P[:, q] for q, t in enumerate(instants)})


def _smallest(cell: np.ndarray, value: np.ndarray, key: np.ndarray, K: int
              ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per cell its ``K`` rows of smallest ``(value, key, row)`` among ``value < inf``.

    Returns ``(cells, rows)`` per rank ``0 … K−1``: the order of
    ``np.lexsort((key, value, cell))`` (ties in value by key, then by row), by segment
    minima over the rows sorted by cell — a stable integer sort and a few passes per rank
    instead of sorting the floats (``−inf`` is a value; ``-0.0`` ties ``0.0`` as in a
    comparison sort)."""
    r0 = np.nonzero(value < np.inf)[0]
    if not r0.size:
        return [(r0, r0)] * K
    o = r0[np.argsort(cell[r0], kind="stable")]  # by cell, rows in order within a cell
    cs = cell[o]
    first = np.r_[0, np.nonzero(cs[1:] != cs[:-1])[0] + 1]
    seg = np.repeat(np.arange(first.size), np.diff(np.r_[first, o.size]))
    v, kk, at = value[o], key[o], np.arange(o.size)
    out = []
    for _ in range(K):
        m = np.minimum.reduceat(v, first)
        cand = v == m[seg]
        cand &= kk == np.minimum.reduceat(np.where(cand, kk, _NOKEY), first)[seg]
        pos = np.minimum.reduceat(np.where(cand, at, o.size), first)[m < np.inf]
        out.append((cs[pos], o[pos]))
        v[pos] = np.inf  # (v is this function's copy)
    return out


@dataclass
class _Best:
    """The ``K`` smallest ``(value, key)`` per (instance, group) with their data; order-independent.

    ``value`` ``(N, G, K)`` (``+inf`` = empty slot; ``−inf`` is a value), ``key`` the sample
    index (ties: the smaller wins), ``data[name]`` ``(N, G, K, …)``.
    """

    value: np.ndarray
    key: np.ndarray
    data: dict[str, np.ndarray]

    @classmethod
    def rows(cls, N: int, G: int, K: int, inst: np.ndarray, grp: np.ndarray | int, value: np.ndarray,
             key: np.ndarray, data: Mapping[str, np.ndarray], src: np.ndarray | None = None,
             flat: Mapping[str, np.ndarray] | None = None) -> _Best:
        """From rows: instance (relative to the block), group, value, key and data.

        ``data[name][src[row]]`` is the row's data (``src`` default: the identity), so one
        history batch can serve several groups without being copied for each;
        ``flat[name][row]`` is data given per row."""
        flat = flat or {}
        grp = np.broadcast_to(np.asarray(grp), inst.shape)
        value = np.where(np.isnan(value), np.inf, value)
        out_v = np.full((N * G, K), np.inf)
        out_k = np.full((N * G, K), _NOKEY, dtype=np.int64)
        out_d = {n: np.zeros((N * G, K, *a.shape[1:])) for n, a in [*data.items(), *flat.items()]}
        cell = inst * G + grp
        for k, (c, rows) in enumerate(_smallest(cell, value, key, K)):
            if rows.size:
                out_v[c, k] = value[rows]
                out_k[c, k] = key[rows]
                for n, a in data.items():
                    out_d[n][c, k] = a[rows if src is None else src[rows]]
                for n, a in flat.items():
                    out_d[n][c, k] = a[rows]
        return cls(out_v.reshape(N, G, K), out_k.reshape(N, G, K),
                   {n: a.reshape(N, G, K, *a.shape[2:]) for n, a in out_d.items()})

    def merge(self, other: _Best) -> _Best:
        K = self.value.shape[2]
        v = np.concatenate([self.value, other.value], axis=2)
        k = np.concatenate([self.key, other.key], axis=2)
        order = np.lexsort((k, v), axis=-1)[..., :K]

        def take(a, b):
            both = np.concatenate([a, b], axis=2)
            return np.take_along_axis(both, order.reshape(*order.shape, *([1] * (both.ndim - 3))), axis=2)

        return _Best(np.take_along_axis(v, order, axis=2), np.take_along_axis(k, order, axis=2),
                     {n: take(a, other.data[n]) for n, a in self.data.items()})


@dataclass
class _Partial:
    """The exact reduction of some units of one instance block: counts and best candidates."""

    counts: dict[str, np.ndarray]
    best: dict[str, _Best]

    def merge(self, other: _Partial) -> _Partial:
        return _Partial({n: a + other.counts[n] for n, a in self.counts.items()},
                        {n: b.merge(other.best[n]) for n, b in self.best.items()})


def _count(N: int, inst: np.ndarray, mask: np.ndarray, grp: np.ndarray | None = None, G: int = 1
           ) -> np.ndarray:
    """Per instance (and group) counts of ``mask``."""
    if grp is None:
        return np.bincount(inst, weights=mask, minlength=N).astype(np.int64)
    return np.bincount(inst * G + grp, weights=mask, minlength=N * G).astype(np.int64).reshape(N, G)


# --------------------------------------------------------------------------- search
def _es(objective, L, R, P, lo, hi, streams, iters: int, lam: int = LAMBDA, repair=None, centre=None):
    """Batched (1+λ) evolution strategy on history arrays, one box per row; lower is better.

    ``L``/``R`` ``(B, n, P)``, ``P`` ``(B, T, n)`` point values, ``lo``/``hi`` ``(B, n)``;
    ``objective(L, R, P, rows)`` gives a value per row (``rows`` index the starts);
    ``repair(L, R, P, rows)`` maps proposals back into the domain (it may work in place:
    the arrays it is given are this function's own).  Step sizes follow the
    1/5 rule as :func:`certify.conditions.lyapunov.local_search`; a row whose step size has
    shrunk below ``SIGMA_STOP`` (about 45 failures in a row) has converged and is no longer
    evaluated.  ``streams`` are ``(generator, rows)`` for consecutive row ranges (instance
    blocks): each range draws its perturbations from its own generator, for every row
    whether it is still searching or not, so several blocks searched in one batch give
    exactly what each would give alone.

    Every step draws into the same buffers and builds its proposals in the same buffers
    (no temporaries of the proposals' size besides the repair's and the objective's).
    """
    B = L.shape[0]
    rows0 = np.arange(B)
    L, R, P = L.copy(), R.copy(), P.copy()
    if repair is not None:
        L, R, P = repair(L, R, P, rows0)
    val = objective(L, R, P, rows0)
    span = hi - lo
    sigma = np.full(B, 0.1)
    # single precision: drawing the normals was a fifth of a search; a step's direction
    # needs no more digits (the histories themselves stay float64).  Each stream fills its
    # rows of one buffer per array, in the order L, R, P (one generator call per stream and
    # array, as np.concatenate of per-stream draws had it: the same numbers), then the
    # centre step's state and factor
    tails = (L.shape[1:], R.shape[1:], P.shape[1:])
    pbuf = [np.empty((B, lam, *t)) for t in tails]
    n = L.shape[1]
    # two sets of noise buffers: step k+1's numbers are drawn into one while step k reads
    # the other
    nbufs = [[np.empty((B * lam, *t), dtype=np.float32) for t in tails] for _ in range(2)]

    def draw(k):
        out = []
        for buf, tail in zip(nbufs[k % 2], tails):
            pos = 0
            for rg, nb in streams:
                rg.standard_normal(out=buf[pos:pos + nb * lam], dtype=np.float32)
                pos += nb * lam
            out.append(buf.reshape(B, lam, *tail))
        if centre is not None:
            # the first offspring of each row instead shrinks one state's whole history towards
            # the equilibrium by a random factor: V_j → 0 is a direction margins care about and
            # Gaussian steps in n·(2P + T) coordinates find only slowly
            out.append(np.concatenate([rg.integers(0, n, nb) for rg, nb in streams]))
            out.append(np.concatenate([rg.random(nb) for rg, nb in streams]))
        return out

    with _prefetch(draw, iters) as draws:
        return _es_steps(objective, L, R, P, lo, hi, val, span, sigma, draws, iters, lam, repair, centre,
                         pbuf)


@contextmanager
def _prefetch(fn, count: int):
    """``fn(0), fn(1), …, fn(count − 1)`` as an iterator, each computed while the caller uses the last.

    The search's random numbers (a fifth of it) are drawn in a helper thread while the
    caller evaluates the previous step (numpy's generators release the GIL while filling).
    Each generator is used by that thread alone and in the original order, so the numbers
    are the same; the thread may run one call further than the caller consumes (a search
    that converged early) — the generators are the search's own and are then discarded.
    """
    if count <= 0:
        yield iter(())
        return
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="certify-local-draw") as ex:
        pending = [ex.submit(fn, 0)]

        def gen():
            for k in range(count):
                res = pending.pop().result()
                if k + 1 < count:
                    pending.append(ex.submit(fn, k + 1))
                yield res

        yield gen()


def _es_steps(objective, L, R, P, lo, hi, val, span, sigma, draws, iters, lam, repair, centre, pbuf):
    """The steps of :func:`_es` (``draws`` yields each step's random numbers)."""
    B = L.shape[0]
    for drawn in draws:
        if centre is not None:
            nL, nR, nP, pick, fac = drawn
        else:
            nL, nR, nP = drawn
        act = np.nonzero(sigma > SIGMA_STOP)[0]
        if not act.size:
            break
        A = act.size
        full = A == B  # every row still searching: slices instead of gathered copies
        rep = np.repeat(act, lam)
        sg = (sigma[act][:, None] * span[act])[:, None]  # (A, 1, n)
        lo_a, hi_a = lo[act][:, None], hi[act][:, None]
        # x + σ·span·N, clipped to the box: the product in the proposal buffer, then in place
        # (the same floats as the expression's temporaries).  With a centre, offspring 0 is
        # the centre step instead (written below, over the whole offspring): not computed
        g0 = 0 if centre is None else 1
        props = []
        for X, N_, buf, s_, l_, h_ in ((L, nL, pbuf[0], sg[..., None], lo_a[..., None], hi_a[..., None]),
                                       (R, nR, pbuf[1], sg[..., None], lo_a[..., None], hi_a[..., None]),
                                       (P, nP, pbuf[2], sg[:, :, None, :], lo_a[:, :, None, :],
                                        hi_a[:, :, None, :])):
            whole = buf[:A]
            out = whole[:, g0:]
            np.multiply(s_, N_[:, g0:] if full else N_[act, g0:], out=out)
            out += (X if full else X[act])[:, None]
            np.clip(out, l_, h_, out=out)
            props.append(whole)
        Lp, Rp, Pp = props
        if centre is not None:
            a_ = np.arange(A)
            j_, f_, c_ = pick[act], fac[act], centre[act, pick[act]]
            for X, src in ((Lp, L), (Rp, R)):
                X[:, 0] = src[act]
                X[a_, 0, j_] = c_[:, None] + f_[:, None] * (src[act, j_] - c_[:, None])
            Pp[:, 0] = P[act]
            Pp[a_, 0, :, j_] = c_[:, None] + f_[:, None] * (P[act, :, j_] - c_[:, None])
        Lp, Rp, Pp = (x.reshape(A * lam, *x.shape[2:]) for x in (Lp, Rp, Pp))
        if repair is not None:
            Lp, Rp, Pp = repair(Lp, Rp, Pp, rep)
        pv = objective(Lp, Rp, Pp, rep).reshape(A, lam)
        best = pv.argmin(axis=1)
        bv = pv[np.arange(A), best]
        better = bv < val[act]
        idx = np.arange(A) * lam + best
        win = act[better]
        L[win], R[win], P[win] = Lp[idx[better]], Rp[idx[better]], Pp[idx[better]]
        val[win] = bv[better]
        sigma[act] = np.clip(np.where(better, sigma[act] * 1.5, sigma[act] * 0.8), 1e-9, 0.5)
    return L, R, P, val


def _block_rng(settings: CheckSettings, st: Structure, what: str, ib: int) -> np.random.Generator:
    return np.random.default_rng([settings.seed, _salt(f"local-{what}:{st.kind}:{st.key}"), ib])


# --------------------------------------------------------------------------- results helpers
def _instance_model(st: Structure, k: int) -> Model:
    """The neighbourhood model with instance ``k``'s per-index parameter values substituted."""
    if not st.params:
        return st.nbhd
    vals = dict(st.nbhd.values)
    for q, sym in enumerate(st.params):
        vals[sym] = sp.Rational(repr(float(st.param_values[k, q])))
    return replace(st.nbhd, values=vals)


def _mapping(model: Model, st: Structure, k: int) -> dict[str, str]:
    """Representative subsystem and state names → instance ``k``'s."""
    smap: dict[str, str] = {}
    for rep, inst in st.renaming(k).items():
        smap[rep] = inst
        for a, b in zip(model.subsystem(rep).states, model.subsystem(inst).states):
            smap[a] = b
    return smap


def _rename_cache(st: Structure):
    """A :class:`~certify.model.family.RenameCache` shared by the renamers of ``st``'s instances.

    Their mappings (:func:`_mapping`) all have the representative's names as keys, which is
    what the cache asks; without one every instance re-derived every rule and shape (the
    labels in the bounds' messages took ~10 s at p = 10⁴)."""
    from certify.model.family import RenameCache

    return RenameCache()


def _feature_names(model: Model, st: Structure, k: int, syms: Sequence[sp.Symbol], cache=None) -> list[str]:
    """Feature labels in instance ``k``'s own names (messages; ``cache``: :func:`_rename_cache`)."""
    from certify.model.family import Renamer

    R = Renamer(model.features, _mapping(model, st, k), cache=cache)
    return [str(R.expr(s)) for s in syms]


def _rename_cex(cex, model: Model, st: Structure, k: int, cache=None):
    """Counterexample keys in the instance's own names (states and feature labels)."""
    from certify.model.family import Renamer

    smap = _mapping(model, st, k)
    R = Renamer(model.features, smap, cache=cache)
    feats = {str(s): str(R.expr(s)) for s in st.nbhd.features.symbols()}
    return replace(
        cex,
        states={smap.get(k_, k_): v for k_, v in cex.states.items()},
        points={t: {smap.get(k_, k_): v for k_, v in d.items()} for t, d in cex.points.items()},
        features={feats.get(k_, smap.get(k_, k_)): v for k_, v in cex.features.items()},
        extra={
            **cex.extra,
            "neighbourhood": [smap.get(s, s) for s in st.nbhd.states],
            "note": "states outside the neighbourhood do not enter this margin",
        },
    )


def _where(names: Sequence[str], vals: np.ndarray, limit: int = 4) -> str:
    """As :func:`certify.conditions.lyapunov._where`: the first few features of a history."""
    parts = [f"{n}={_fmt(float(v))}" for n, v in zip(names[:limit], vals[:limit])]
    return ", ".join(parts) + (", …" if len(names) > limit else "")


def _concat(outs: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {n: np.concatenate([o[n] for o in outs]) for n in outs[0]}


class _Budget:
    """At most ``MAX_CONFIRM`` instances of a structure get 40-digit re-evaluations (in index order)."""

    def __init__(self) -> None:
        self.left = MAX_CONFIRM

    def take(self) -> bool:
        if self.left <= 0:
            return False
        self.left -= 1
        return True

    reason = (f"re-evaluation budget of {MAX_CONFIRM} instances spent; this instance's float "
              "violation was not re-evaluated")


def _result(st: Structure, kind: str, name: str, k: int, status, n, worst, message, cex=None,
            evidence=None) -> ConditionResult:
    ev = {**(evidence or {}), "neighbourhood": list(st.slots[k]), "structure": st.representative,
          "checker": "local"}
    return ConditionResult(f"{kind}[{name}]", kind, catalogue.ref(kind), name, status, int(n),
                           None if worst is None or not math.isfinite(worst) else float(worst),
                           message, cex, ev)


def _draw(st: Structure, settings: CheckSettings, ib: int, sbs: Sequence[int], total: int):
    """Unit-box histories of units ``(ib, sb)``: ``(hist, instance, sample index, units)``.

    ``units`` are ``(generator, rows)`` per unit, for draws that continue a unit's stream.

    Rows are sample-major within a unit, so :func:`sample_histories`' contiguous family
    blocks ("constant", …, "spikes") are spread over every instance of the block.
    """
    i0, i1 = ib * UNIT_INSTANCES, min((ib + 1) * UNIT_INSTANCES, len(st.instances))
    n = len(st.nbhd.states)
    unit = (np.zeros(n), np.ones(n))
    hs, insts, samps, rngs = [], [], [], []
    for sb in sbs:
        s0, s1 = sb * UNIT_SAMPLES, min((sb + 1) * UNIT_SAMPLES, total)
        rng = np.random.default_rng([settings.seed, _salt(f"local:{st.kind}:{st.key}"), ib, sb])
        hs.append(_with_points(sample_histories(st.nbhd, (i1 - i0) * (s1 - s0), rng, box=unit,
                                                edges=st.edges), st.instants))
        insts.append(np.tile(np.arange(i0, i1), s1 - s0))
        samps.append(np.repeat(np.arange(s0, s1), i1 - i0))
        rngs.append((rng, (i1 - i0) * (s1 - s0)))
    if len(hs) == 1:  # one unit (every kind's usual case: ≤ UNIT_SAMPLES samples): no copies
        return hs[0], insts[0], samps[0], rngs
    h = _trusted(st.edges, np.concatenate([x.left for x in hs]), np.concatenate([x.right for x in hs]),
                 {t: np.concatenate([x.points[t] for x in hs]) for t in hs[0].points})
    return h, np.concatenate(insts), np.concatenate(samps), rngs


# --------------------------------------------------------------------------- mclf.decrease
class _Decrease:
    """Def. 4(ii), eq. (5), with :class:`~certify.conditions.lyapunov.DecreaseCondition`'s margin."""

    kind = "mclf.decrease"

    def total(self, settings: CheckSettings) -> int:
        return settings.samples

    def reduce(self, st, h, inst, samp, units, settings, i0, N) -> _Partial:
        hist = _boxed(h, st.lo[inst], st.hi[inst])
        m, scale, ok, moved = _evaluate(st, hist, inst, settings.nodes)
        valid = ok & _nonzero(st, moved, inst)
        finite = valid & np.isfinite(m)
        r = inst - i0
        rel = np.where(finite, relative_margin(m, scale), np.inf)
        return _Partial(
            {"valid": _count(N, r, valid), "nan": _count(N, r, valid & ~np.isfinite(m)),
             "projfail": _count(N, r, ~ok),
             "equal": _count(N, r, valid & within_tolerance(m, scale, settings))},
            {"worst": _Best.rows(N, 1, 1, r, 0, np.where(finite, m, np.inf), samp, {}),
             "cand": _Best.rows(N, 1, KEEP, r, 0, rel, samp, _hist_data(moved, st.instants))},
        )

    def finish(self, st, items, settings) -> list[dict[str, np.ndarray]]:
        """Re-check the kept samples and search from them, for the blocks ``items`` at once."""
        ds, insts, streams = [], [], []
        for ib, part in items:
            cand = part.best["cand"]
            ii, kk = np.nonzero(cand.value[:, 0, :] < np.inf)
            ds.append({n: a[:, 0][ii, kk] for n, a in cand.data.items()})
            insts.append(ii + ib * UNIT_INSTANCES)
            streams.append((_block_rng(settings, st, "search", ib), ii.size))
        d = {n: np.concatenate([x[n] for x in ds]) for n in ("left", "right", "points")}
        inst = np.concatenate(insts)
        found: list[tuple[np.ndarray, dict]] = []  # (instances, history data) to confirm
        if inst.size:  # the kept samples, re-evaluated as they were stored (already on the set)
            h = _hist_of(d, st.edges, st.instants)
            m, s, ok, _ = _evaluate(st, h, inst, settings.nodes, project=False)
            v = np.nonzero(ok & relative_violation(m, s, settings))[0]
            found.append((inst[v], {n: a[v] for n, a in d.items()}))
        searching = bool(settings.search and inst.size)
        if searching:

            def objective(L, R, P, rows):
                hh = _hist_of({"left": L, "right": R, "points": P}, st.edges, st.instants)
                m, sc, ok, _ = _evaluate(st, hh, inst[rows], settings.nodes)
                v = relative_margin(m, sc)
                return np.where(ok & _nonzero(st, hh, inst[rows]) & np.isfinite(v), v, np.inf)

            L, R, P, _ = _es(objective, d["left"], d["right"], d["points"], st.lo[inst], st.hi[inst],
                             streams, min(settings.search_iterations, SEARCH_STEPS), centre=st.x_eq[inst])
            best = _hist_of({"left": L, "right": R, "points": P}, st.edges, st.instants)
            m, s, ok, moved = _evaluate(st, best, inst, settings.nodes)
            viol = ok & np.isfinite(m) & relative_violation(m, s, settings) & _nonzero(st, moved, inst)
            v = np.nonzero(viol)[0]
            found.append((inst[v], _hist_data(moved, st.instants, v)))
        vi = np.concatenate([f[0] for f in found]) if found else np.zeros(0, np.int64)
        order = np.argsort(vi, kind="stable")  # per instance: sampled first, then searched
        vi = vi[order]
        vd = {n: np.concatenate([f[1][n] for f in found])[order] for n in ("left", "right", "points")} \
            if found else {}
        outs = []
        for ib, part in items:
            i0 = ib * UNIT_INSTANCES
            N = part.counts["valid"].size
            sel = (vi >= i0) & (vi < i0 + N)
            mine = inst[(inst >= i0) & (inst < i0 + N)] - i0
            outs.append({
                "valid": part.counts["valid"], "nan": part.counts["nan"], "projfail": part.counts["projfail"],
                "equal": part.counts["equal"], "worst": part.best["worst"].value[:, 0, 0],
                "wrel": part.best["cand"].value[:, 0, 0],
                "searched": (np.bincount(mine, minlength=N).astype(np.int64) if searching
                             else np.zeros(N, np.int64)),
                "viol_inst": vi[sel], **{f"viol_{n}": a[sel] for n, a in vd.items()}})
        return outs

    def results(self, model, st, outs, settings) -> list[ConditionResult]:
        o = _concat(outs)
        viol = {}
        if o["viol_inst"].size:
            for r, k in enumerate(o["viol_inst"]):
                viol.setdefault(int(k), []).append(r)
        budget = _Budget()
        renames = _rename_cache(st)
        out = []
        for k, name in enumerate(st.instances):
            samples = int(o["valid"][k])
            worst = float(o["worst"][k]) if np.isfinite(o["worst"][k]) else None
            nb = ", ".join(st.slots[k])
            ev = {"domain": st.domain, "samples": samples, "search_starts": int(o["searched"][k]),
                  "search": "conditions.local (1+λ)-ES, batched over an instance block",
                  "equality_cases": int(o["equal"][k]), "projection_failures": int(o["projfail"][k])}

            def result(status, n, worst_, message, cex=None, k=k, name=name, ev=ev):
                return _result(st, self.kind, name, k, status, n, worst_, message, cex, ev)

            res = None
            unconfirmed = []
            rows = viol.get(k, [])[:4]
            if rows and not budget.take():
                unconfirmed.append(budget.reason)
                rows = []
            for r in rows:
                h = _hist_of({n: o[f"viol_{n}"][[r]] for n in ("left", "right", "points")}, st.edges,
                             st.instants)
                nbm = _instance_model(st, k)
                own_syms = [nbm.features.states[s] for s in st.own_states]
                from certify.conditions.reeval import reevaluate

                re = reevaluate(nbm, st.margin, st.scale, h, settings, constraint=st.constraint,
                                variables=own_syms if st.constraint else ())
                if re.violated:
                    cex = history_counterexample(nbm, re.history, float(re.fine_margin), re.hp_margin,
                                                 re.features, {"reevaluation": re.detail})
                    on = " on {b_i = 0}" if st.constraint else ""
                    res = result("falsified", samples,
                                 min(re.hp_margin, worst if worst is not None else re.hp_margin),
                                 f"falsified: inf_u(a_i + b_i u) = {-re.hp_margin:.6g} > 0{on} "
                                 f"(tolerance {re.tolerance:.3g}) on a history of the neighbourhood "
                                 f"({nb}); {re.detail}", _rename_cex(cex, model, st, k, renames))
                    break
                unconfirmed.append(re.detail)
            if res is None:
                pf = int(o["projfail"][k])
                proj = (f" ({pf} samples whose projection onto {{b_i = 0}} did not converge were dropped)"
                        if pf else "")
                if unconfirmed:
                    res = result("inconclusive", samples, worst, "inconclusive: float violations not "
                                 f"confirmed by independent re-evaluation: {unconfirmed[0]}")
                elif o["nan"][k]:
                    res = result("inconclusive", samples, worst, f"inconclusive: margin is NaN/inf on "
                                 f"{int(o['nan'][k])} of {samples} histories (NaN is never a pass)")
                elif samples == 0:
                    res = result("inconclusive", 0, None,
                                 f"inconclusive: no sample reached the domain {st.domain}{proj}")
                else:
                    eq = int(o["equal"][k])
                    note = (f"; note: equality within tolerance on {eq} nonzero histories — the non-strict "
                            "form of (5) is checked (DESIGN.md §1 item 11)" if eq else "")
                    search = (f" + {int(o['searched'][k])} local searches × "
                              f"{min(settings.search_iterations, SEARCH_STEPS)} steps"
                              if settings.search and o["searched"][k] else "")
                    res = result("passed", samples, worst,
                                 f"passed: {samples} histories of the neighbourhood ({nb}) on {st.domain}"
                                 f"{search}; worst margin {_fmt(worst)}; worst relative margin m/scale = "
                                 f"{_fmt(float(o['wrel'][k]))}{proj}{note}")
            out.append(res)
        return out


# --------------------------------------------------------------------------- mclf.bounds
# shells around x* (BoundsCondition._samples), spheres and rays (its _definiteness): the
# full checker's constants, BOUNDS_SHELLS / BOUNDS_SPHERES / BOUNDS_RAYS


class _Bounds:
    """Def. 4(i) by :class:`~certify.conditions.lyapunov.BoundsCondition`'s rules (class docstring)."""

    kind = "mclf.bounds"

    def total(self, settings: CheckSettings) -> int:
        n0, k = bounds_strata(settings.samples)
        return n0 + len(BOUNDS_SHELLS) * k

    def _margins(self, st, hist, inst, settings):
        o, cols = _outputs(st, hist, inst, settings.nodes)
        ms, scs = [], []
        nrm = np.zeros(hist.batch)
        for _, q in st.extra["checks"]:
            if q == "hi":
                nrm = deviation_norm(hist, st.own_output, st.x_star[inst])
                a2in = {S: nrm, **{p: st.param_values[inst, j] for j, p in enumerate(st.params)}}
                with np.errstate(all="ignore"):
                    ms.append(np.asarray(st.aux["a2"]({s: a2in[s] for s in st.aux["a2"].features})["a2"],
                                         dtype=float) - o["V"])
            else:
                ms.append(o[q])
            scs.append(bounds_check_scale(q, o))
        pset = set(st.params)
        F = np.array([cols[s] for s in st.evaluator.features if s not in pset]).T
        return np.array(ms), np.array(scs), F, nrm

    def reduce(self, st, h, inst, samp, units, settings, i0, N) -> _Partial:
        n0, k = bounds_strata(settings.samples)
        g = np.where(samp < n0, 0, 1 + (samp - n0) // k)
        rad = np.array([0.0, *BOUNDS_SHELLS])[g][:, None]
        shell = (g > 0)[:, None]
        lo = np.where(shell, st.x_eq[inst] - rad, st.lo[inst])
        hi = np.where(shell, st.x_eq[inst] + rad, st.hi[inst])
        hist = _boxed(h, lo, hi)
        M, SC, F, nrm = self._margins(st, hist, inst, settings)
        C, B = M.shape
        r = inst - i0
        data = {**_hist_data(hist, st.instants), "F": F, "norm": nrm}
        best = _Best.rows(N, C, KEEP, np.tile(r, C), np.repeat(np.arange(C), B), M.ravel(),
                          np.tile(samp, C), data, src=np.tile(np.arange(B), C), flat={"scale": SC.ravel()})
        return _Partial({"rows": _count(N, r, np.ones(B, bool)),
                         "nonfinite": _count(N, np.tile(r, C), ~np.isfinite(M.ravel()),
                                             np.repeat(np.arange(C), B), C)},
                        {"min": best})

    def finish(self, st, items, settings) -> list[dict[str, np.ndarray]]:
        return [self._finish(st, part, settings, ib) for ib, part in items]

    def _finish(self, st, part, settings, ib) -> dict[str, np.ndarray]:
        i0, N = ib * UNIT_INSTANCES, part.counts["rows"].size
        out = {"rows": part.counts["rows"], "nonfinite": part.counts["nonfinite"], **{
            f"min_{n}": a for n, a in {"value": part.best["min"].value, **part.best["min"].data}.items()}}
        if not st.extra["definite"]:
            return out
        sl = slice(i0, i0 + N)
        n = len(st.nbhd.states)
        # V_i(x*) at the constant equilibrium history (floats; 40 digits in the parent if needed)
        P = st.edges.size - 1
        c = np.repeat(st.x_eq[sl][:, :, None], P, axis=2)
        o, _ = _outputs(st, _with_points(History(st.edges, c, c), st.instants), np.arange(i0, i0 + N),
                        settings.nodes)
        out["veq"] = np.stack([o["V"], o["V1"], o["V2"]], axis=1)
        # V_i1 > 0 on spheres around x* (output coordinates), other own states free in the region
        rng = _block_rng(settings, st, "definite", ib)
        kk = bounds_sphere_points(settings.samples)
        outp = list(st.own_output)
        ev1 = st.aux["V1"]
        syms = [st.nbhd.features.states[s] for s in st.nbhd.states]
        pcols = {p: st.param_values[sl, j][:, None] for j, p in enumerate(st.params)}

        def v1(X):
            cols = {s: X[..., j] for j, s in enumerate(syms)} | pcols
            return np.broadcast_to(np.asarray(ev1({s: cols[s] for s in ev1.features})["V1"], dtype=float),
                                   X.shape[:2])

        lo, hi, xe = st.lo[sl][:, None, :], st.hi[sl][:, None, :], st.x_eq[sl][:, None, :]
        nonfin = np.zeros((N, len(BOUNDS_SPHERES)), bool)
        bad_v = np.full((N, len(BOUNDS_SPHERES), 3), np.inf)
        bad_x = np.zeros((N, len(BOUNDS_SPHERES), 3, n))
        worst_pd = np.full(N, np.inf)
        for j, R in enumerate(BOUNDS_SPHERES):
            d = rng.standard_normal((N, kk, len(outp)))
            d /= np.linalg.norm(d, axis=2, keepdims=True)
            X = lo + (hi - lo) * rng.random((N, kk, n))
            X[..., outp] = xe[..., outp] + R * d
            v = v1(X)
            nonfin[:, j] = ~np.all(np.isfinite(v), axis=1)
            low = np.argsort(v, axis=1)[:, :3]
            lv = np.take_along_axis(v, low, axis=1)
            bad = lv <= 0
            bad_v[:, j, : low.shape[1]] = np.where(bad, lv, np.inf)
            bad_x[:, j, : low.shape[1]] = np.take_along_axis(X, low[:, :, None], axis=1)
            with np.errstate(all="ignore"):
                worst_pd = np.minimum(worst_pd, (v / R**2).min(axis=1))
        d = rng.standard_normal((N, kk, len(outp)))
        d /= np.linalg.norm(d, axis=2, keepdims=True)
        growth = np.zeros((N, len(BOUNDS_RAYS)))
        for j, R in enumerate(BOUNDS_RAYS):
            X = np.repeat(xe, kk, axis=1)
            X[..., outp] = xe[..., outp] + R * d
            growth[:, j] = v1(X).min(axis=1)
        out.update({"sph_nonfinite": nonfin, "sph_bad_v": bad_v, "sph_bad_x": bad_x, "worst_pd": worst_pd,
                    "growth": growth, "kk": np.full(N, kk)})
        return out

    def results(self, model, st, outs, settings) -> list[ConditionResult]:
        import mpmath

        from certify.conditions.reeval import history_features_mp, reevaluate

        o = _concat(outs)
        lt = st.terms
        checks = st.extra["checks"]
        alpha1, alpha2 = st.extra["alpha1"], st.extra["alpha2"]
        vscale = sp.Abs(lt.V1) + sp.Abs(lt.V2)
        pset = set(st.params)
        fsyms = [s for s in st.evaluator.features if s not in pset]
        budget = _Budget()
        renames = _rename_cache(st)
        veq_mp: dict[bytes, sp.Expr] = {}
        out = []
        for k, name in enumerate(st.instances):
            n = int(o["rows"][k])

            def result(status, n_, worst_, message, cex=None, evidence=None, k=k, name=name, n=n):
                return _result(st, self.kind, name, k, status, n_, worst_, message, cex,
                               {"samples": n, **(evidence or {})})

            res = None
            msgs, worst = [], math.inf
            unconfirmed: list[str] = []
            names = None
            confirm = None  # None: not asked yet; True/False: this instance's budget
            for c, (label, q) in enumerate(checks):
                if o["nonfinite"][k, c]:
                    res = result("inconclusive", n, None,
                                 "inconclusive: α2(‖φ_i−x*‖) − V_i is NaN/inf on some histories" if q == "hi"
                                 else f"inconclusive: {label} is NaN/inf on {int(o['nonfinite'][k, c])} "
                                 "histories (NaN is never a pass)")
                    break
                vals = o["min_value"][k, c]
                worst = min(worst, float(vals[0]))
                for j in range(KEEP):
                    m, sc = float(vals[j]), float(o["min_scale"][k, c, j])
                    if not (m < math.inf and relative_violation(np.array([m]), np.array([sc]), settings)[0]):
                        continue
                    if confirm is None:
                        confirm = budget.take()
                    if not confirm:
                        unconfirmed.append(f"{label} = {m:.3g} ({budget.reason})")
                        break
                    nbm = _instance_model(st, k)
                    h = _hist_of({x: o[f"min_{x}"][[k], c, j] for x in ("left", "right", "points")},
                                 st.edges, st.instants)
                    if q == "hi":
                        # the sup norm of a PC-linear history is exact
                        N_ = sp.Float(float(o["min_norm"][k, c, j]), 30)
                        expr = alpha2.xreplace({S: N_}) - lt.V
                    else:
                        expr = st.exprs[q]
                    re = reevaluate(nbm, expr, vscale, h, settings)
                    if re.violated:
                        extra = ({"reevaluation": re.detail, "sup_norm": float(N_)} if q == "hi" else
                                 {"reevaluation": re.detail, "check": f"{label} ≥ 0"})
                        cex = history_counterexample(nbm, re.history, m, re.hp_margin, re.features, extra)
                        cex = _rename_cex(cex, model, st, k, renames)
                        msg = (f"falsified: V_i exceeds α2(‖φ_i−x*‖) by {-re.hp_margin:.6g} at ‖φ_i−x*‖ = "
                               f"{float(N_):.6g} ({re.detail})" if q == "hi" else
                               f"falsified: {label} = {re.hp_margin:.6g} < 0 ({re.detail})")
                        res = result("falsified", n, m, msg, cex)
                        break
                    unconfirmed.append(f"{label} = {m:.3g} ({re.detail})" if q != "hi" else
                                       f"α2(‖φ_i−x*‖) − V_i = {m:.3g} ({re.detail})")
                if res is not None:
                    break
                if q == "hi":
                    msgs.append(f"min α2(‖φ_i−x*‖) − V_i = {_fmt(float(vals[0]))}")
                else:
                    if names is None:
                        names = _feature_names(model, st, k, fsyms, renames)
                    at = _where(names, o["min_F"][k, c, 0])
                    msgs.append(f"min {label} = {_fmt(float(vals[0]))} at {at}")
            if res is None and unconfirmed:
                res = result("inconclusive", n, worst, "inconclusive: float violations not confirmed by "
                             f"independent re-evaluation: {'; '.join(unconfirmed[:2])}")
            extra: list[str] = []
            if res is None and st.extra["definite"]:
                # V_i(x*) = 0 (DESIGN.md §2: 40 digits; both terms exactly 0 in floats need none)
                vf, v1f, v2f = (float(x) for x in o["veq"][k])
                if np.isfinite(vf) and abs(v1f) + abs(v2f) <= 0.1 * settings.abs_tol:
                    v_eq: Any = sp.Float(vf)
                    how = "float"
                else:
                    keyb = np.concatenate([st.x_eq[k], st.param_values[k]]).tobytes()
                    if keyb not in veq_mp:
                        nbm = _instance_model(st, k)
                        P = st.edges.size - 1
                        c_ = np.repeat(st.x_eq[[k]][:, :, None], P, axis=2)
                        eq = History(st.edges, c_, c_)
                        with mpmath.workdps(45):
                            vs = history_features_mp(nbm, eq, nbm.features.of(nbm.numeric(lt.V)))
                            veq_mp[keyb] = sp.sympify(nbm.numeric(lt.V)).xreplace(
                                {s: sp.Float(mpmath.nstr(v, 45), 45) for s, v in vs.items()}).evalf(40)
                    v_eq, how = veq_mp[keyb], "40 digits"
                if bounds_equilibrium_fails(v_eq, settings):
                    res = result("falsified", 1, -abs(float(v_eq)) if v_eq.is_number else None,
                                 f"falsified: V_i(x*) = {v_eq} ≠ 0 at the constant equilibrium history "
                                 "(40-digit evaluation)", None, {"violation": f"V_i(x*) = {v_eq}"})
                kk = int(o["kk"][k])
                for j, R in enumerate(BOUNDS_SPHERES):
                    if res is not None:
                        break
                    if o["sph_nonfinite"][k, j]:
                        res = result("inconclusive", kk, None,
                                     f"inconclusive: V_i1 is NaN/inf at radius {R:g} (NaN is never a pass)")
                        break
                    for q_ in range(3):
                        if not o["sph_bad_v"][k, j, q_] <= 0:
                            continue
                        nbm = _instance_model(st, k)
                        own = [nbm.features.states[s] for s in st.nbhd.states]
                        X = o["sph_bad_x"][k, j, q_]
                        at = {s: sp.Float(float(X[i]), 30) for i, s in enumerate(own)}
                        exact = nbm.numeric(lt.V1).xreplace(at).evalf(30)
                        if exact.is_number and exact <= 0:
                            smap = _mapping(model, st, k)
                            pt = {smap.get(str(s), str(s)): float(X[i]) for i, s in enumerate(own)}
                            res = result("falsified", kk, float(exact),
                                         f"falsified: V_i1 = {float(exact):.6g} ≤ 0 at x = {pt} ≠ x* "
                                         f"(|x−x*| = {R:g}); V_i1 is not positive definite (30-digit "
                                         "evaluation)", None,
                                         {"violation": {"x": pt, "V1": float(exact)}})
                            break
                if res is None:
                    g = o["growth"][k]
                    extra = [f"V_i(x*) = {float(v_eq):.3g}" + ("" if how == "float" else f" ({how})"),
                             f"V_i1 > 0 on {kk}×{len(BOUNDS_SPHERES)} points of spheres r = 1e-2…1e3 "
                             f"(min V_i1/r² = {float(o['worst_pd'][k]):.3g})"]
                    gt = ", ".join(f"{R:.0e}:{v:.3g}" for R, v in zip(BOUNDS_RAYS, g))
                    if not bounds_radial_growth(g):
                        extra.append(f"inconclusive: min V_i1 along {kk} rays does not grow (R: min V_i1 = "
                                     f"{gt}); radial unboundedness not established")
                    else:
                        extra.append(f"min V_i1 grows along {kk} rays (R: {gt})")
            if res is None:
                what = ("α1 ≤ V_i ≤ α2" if alpha1 is not None and alpha2 is not None else
                        "V_i ≥ 0, V_i2 ≥ 0, V_i(x*) = 0, V_i1 positive definite, growth along rays")
                if extra and extra[-1].startswith("inconclusive"):
                    res = result("inconclusive", n, worst,
                                 f"{extra[-1]}; other checks passed ({'; '.join(msgs + extra[:-1])})")
                else:
                    res = result("passed", n, worst, f"passed ({what}): {n} histories of {st.slots[k][0]}; "
                                 + "; ".join(msgs + extra))
            out.append(res)
        return out


# --------------------------------------------------------------------------- dscp
def _shell(L, R, P, c, lo, hi, target=None, inplace=False):
    """Rescale deviations from ``c`` (``(B, n)``) so ``‖φ − c‖ ∈ [lo, hi]`` (``target`` if given).

    :meth:`DSCPCondition._shell` with a centre per row, on the arrays of a batch (this runs
    on every sample and every search proposal): ``inplace`` overwrites ``L``, ``R``, ``P``
    (fresh arrays of the caller's) instead of allocating deviation arrays — the same floats."""
    cc, cp = c[:, :, None], c[:, None, :]
    if inplace:
        L -= cc
        R -= cc
        P -= cp
        dL, dR, dP = L, R, P
    else:
        dL, dR, dP = L - cc, R - cc, P - cp
    # the largest squared norm of the pieces' ends and the point values (maxima are exact:
    # one over both end arrays, by column halves — see row_max)
    n2 = row_max(np.maximum(np.einsum("bnp,bnp->bp", dL, dL), np.einsum("bnp,bnp->bp", dR, dR)))
    n2 = np.maximum(n2, row_max(np.einsum("btn,btn->bt", dP, dP)))
    nrm = np.sqrt(n2)
    if target is None:
        target = np.clip(nrm, lo, hi)
    t = np.where(nrm > 0, target / np.where(nrm > 0, nrm, 1.0), 0.0)
    for d, cen in ((dL, cc), (dR, cc), (dP, cp)):
        if d.flags.c_contiguous:  # one factor per row over a row's n·P values (a faster loop)
            d2 = d.reshape(d.shape[0], math.prod(d.shape[1:]))
            d2 *= t[:, None]
        else:
            d *= t[:, None, None]
        d += cen
    return dL, dR, dP


class _DSCP:
    """Def. 5 by :class:`~certify.conditions.lyapunov.DSCPCondition`'s rules (class docstring)."""

    kind = "dscp"

    @staticmethod
    def per(settings: CheckSettings) -> int:
        return dscp_samples_per_shell(settings)

    def total(self, settings: CheckSettings) -> int:
        return self.per(settings) * len(DSCP_DELTAS)

    @staticmethod
    def starts(settings: CheckSettings) -> int:
        return min(KEEP, max(1, settings.search_starts // 4))

    @staticmethod
    def iters(settings: CheckSettings) -> int:
        return max(1, min(settings.search_iterations, SEARCH_STEPS) // 4) if settings.search else 0

    def _eval(self, st, L, R, P, inst, settings):
        h = _hist_of({"left": L, "right": R, "points": P}, st.edges, st.instants)
        o, _ = _outputs(st, h, inst, settings.nodes)
        return o

    def reduce(self, st, h, inst, samp, units, settings, i0, N) -> _Partial:
        per, G = self.per(settings), len(DSCP_DELTAS)
        g = samp // per
        d = np.asarray(DSCP_DELTAS)[g]
        base = _boxed(h, st.x_eq[inst] - 1.0, st.x_eq[inst] + 1.0)
        # log-uniform radius in [δ/10, δ]: each unit's generator continues after its histories
        u = np.concatenate([rg.random(size) for rg, size in units])
        target = d * 10.0 ** (-u)
        d0 = _hist_data(base, st.instants)  # fresh arrays (the boxed batch's), rescaled in place
        L, R, P = _shell(d0["left"], d0["right"], d0["points"], st.x_eq[inst], d / 10, d, target,
                         inplace=True)
        o = self._eval(st, L, R, P, inst, settings)
        r = dscp_effort(o, settings)
        rr = np.where(np.isnan(r), -np.inf, r)
        rel = inst - i0
        data = {"left": L, "right": R, "points": P}
        return _Partial({"nan": _count(N, rel, np.isnan(r)), "rows": _count(N, rel, np.ones(r.size, bool))},
                        {"rmax": _Best.rows(N, G, 1, rel, g, -rr, samp, data),
                         "sur": _Best.rows(N, G, self.starts(settings), rel, g, -dscp_surrogate(o, settings),
                                           samp, data)})

    def finish(self, st, items, settings) -> list[dict[str, np.ndarray]]:
        """Search every shell of the blocks ``items`` in one batch (each block its own stream)."""
        deltas = np.asarray(DSCP_DELTAS)
        G = deltas.size
        curves = [-part.best["rmax"].value[:, :, 0] for _, part in items]  # empty shell: −inf
        lasts = [{n: a[:, -1, 0].copy() for n, a in part.best["rmax"].data.items()} for _, part in items]
        iters = self.iters(settings)
        if iters:
            rows: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]] = []  # (instance, shell, slot, block)
            streams = []
            for b, (ib, part) in enumerate(items):
                ii, gg, kk = np.nonzero(part.best["sur"].value < np.inf)
                rows.append((ii, gg, kk, b))
                streams.append((_block_rng(settings, st, "search", ib), ii.size))
            blk = np.concatenate([np.full(r[0].size, r[3]) for r in rows])
            if blk.size:
                loc = np.concatenate([r[0] for r in rows])  # instance within its block
                g = np.concatenate([r[1] for r in rows])
                inst = loc + np.asarray([items[b][0] for b in range(len(items))])[blk] * UNIT_INSTANCES
                data = {n: np.concatenate([items[b][1].best["sur"].data[n][ii, gg, kk]
                                           for ii, gg, kk, b in rows])
                        for n in ("left", "right", "points")}
                c, d = st.x_eq[inst], deltas[g]

                def objective(L, R, P, rws):
                    v = -dscp_surrogate(self._eval(st, L, R, P, inst[rws], settings), settings)
                    return np.where(np.isnan(v), np.inf, v)

                def repair(L, R, P, rws):  # _es hands over arrays of its own
                    return _shell(L, R, P, c[rws], d[rws] / 10, d[rws], inplace=True)

                L, R, P, _ = _es(objective, data["left"], data["right"], data["points"], c - 2 * d[:, None],
                                 c + 2 * d[:, None], streams, iters, repair=repair, centre=c)
                sr = dscp_effort(self._eval(st, L, R, P, inst, settings), settings)
                sr = np.where(np.isnan(sr), -np.inf, sr)
                # per (instance, shell), its best search end (first on ties), kept if strictly better
                cell = inst * G + g
                order = np.lexsort((np.arange(cell.size), -sr, cell))
                first = order[np.r_[True, cell[order][1:] != cell[order][:-1]]]
                for r in first:
                    b, i, gi = int(blk[r]), int(loc[r]), int(g[r])
                    if sr[r] > curves[b][i, gi]:
                        curves[b][i, gi] = sr[r]
                        if gi == G - 1:
                            for n, a in (("left", L), ("right", R), ("points", P)):
                                lasts[b][n][i] = a[r]
        return [{"curve": cv, "nan": part.counts["nan"], "rows": part.counts["rows"],
                 **{f"last_{n}": a for n, a in last.items()}}
                for cv, last, (_, part) in zip(curves, lasts, items)]

    def results(self, model, st, outs, settings) -> list[ConditionResult]:
        from certify.conditions.reeval import reevaluate

        o = _concat(outs)
        lt = st.terms
        per, iters = self.per(settings), self.iters(settings)
        budget = _Budget()
        renames = _rename_cache(st)
        out = []
        for k, name in enumerate(st.instances):
            cv = o["curve"][k]
            curve = [float(x) for x in cv]
            total, nan_total = int(o["rows"][k]), int(o["nan"][k])
            nb = ", ".join(st.slots[k])
            ev = {"deltas": list(DSCP_DELTAS), "sup_r": curve, "samples_per_shell": per,
                  "search_steps_per_shell": iters}

            def result(status, n_, worst_, message, cex=None, k=k, name=name, ev=ev):
                return _result(st, self.kind, name, k, status, n_, worst_, message, cex, ev)

            txt = dscp_curve_text(curve)
            if nan_total:
                out.append(result("inconclusive", total, None, f"inconclusive: r_i is NaN on {nan_total} of "
                                  f"{total} histories; sup r(δ) = {txt}"))
                continue
            verdict = dscp_verdict(curve)  # DSCPCondition's rule on the curve
            if verdict.status == "passed":
                out.append(result("passed", total, -float(cv[-1]),
                                  f"passed: sup r_i over shells ‖φ‖∈[δ/10,δ] of the neighbourhood ({nb}) "
                                  f"falls towards 0 ({total} histories, {iters} search steps per shell): "
                                  f"{txt}"))
                continue
            if verdict.status == "bounded":
                eps = verdict.epsilon
                assert eps is not None
                if not budget.take():
                    out.append(result("inconclusive", total, -curve[-1], f"inconclusive: sup r(δ) = {txt} "
                                      f"looks bounded away from 0; {budget.reason}"))
                    continue
                margin, scale = dscp_epsilon_margin(eps, st.exprs["a"], st.exprs["bn"], lt.scale)
                nbm = _instance_model(st, k)
                h = _hist_of({n: o[f"last_{n}"][[k]] for n in ("left", "right", "points")}, st.edges,
                             st.instants)
                # relative tolerance only, as in effort(): terms are ~δ² ≪ abs_tol in the last shell
                re = reevaluate(nbm, margin, scale, h, replace(settings, abs_tol=0.0))
                if re.violated:
                    cex = history_counterexample(nbm, re.history, curve[-1], re.hp_margin, re.features,
                                                 {"reevaluation": re.detail, "epsilon": eps, "sup_r": curve})
                    cex = _rename_cex(cex, model, st, k, renames)
                    out.append(result(
                        "falsified", total, -curve[-1],
                        f"falsified: sup r_i(δ) stays bounded away from 0 as δ → 0: {txt} (inf: b_i = 0 < "
                        f"a_i); for ε = {eps:.3g} no δ works — at ‖φ‖ ≤ 1e-8 a history of the neighbourhood "
                        f"({nb}) needs |u| > ε ({re.detail})", cex))
                    continue
                out.append(result("inconclusive", total, -curve[-1], f"inconclusive: sup r(δ) = {txt} "
                                  "looks bounded away from 0 but the worst history was not confirmed "
                                  f"({re.detail})"))
                continue
            out.append(result("inconclusive", total, -curve[-1], "inconclusive: sup r_i(δ) neither falls by "
                              f"10³ nor stays bounded away from 0: {txt}"))
        return out


_KINDS = {"mclf.bounds": _Bounds(), "mclf.decrease": _Decrease(), "dscp": _DSCP()}


# --------------------------------------------------------------------------- orchestration
def _blocks(st: Structure) -> int:
    return -(-len(st.instances) // UNIT_INSTANCES)


def _plan(st: Structure, total: int, chunk: int) -> tuple[list[list[tuple[int, int]]], int]:
    """Chunks of whole units (block-major) and the number of sample units per block."""
    nsb = -(-total // UNIT_SAMPLES)
    units = [(ib, sb) for ib in range(_blocks(st)) for sb in range(nsb)]
    per = max(1, chunk // (UNIT_INSTANCES * min(UNIT_SAMPLES, total)))
    return [units[k : k + per] for k in range(0, len(units), per)], nsb


@dataclass(frozen=True, eq=False)
class _Task:
    """Picklable ``job → [(structure, block, finished, payload)]`` (for process or dask workers).

    ``("reduce", j, units)`` draws and reduces the units of structure ``j``; a block whose
    units are all in the job is finished at once (its search, definiteness checks), the
    others are returned as partials.  ``("finish", j, [(ib, partial), …])`` finishes blocks
    whose partials were merged by the caller.  A pure function of its arguments: blocks
    finished together give what each gives alone (:func:`_es`'s streams).
    """

    sts: tuple[Structure, ...]
    settings: CheckSettings

    def __call__(self, job):
        if job[0] == "finish":
            _, j, items = job
            st = self.sts[j]
            outs = _KINDS[st.kind].finish(st, items, self.settings)
            return [(j, ib, True, o) for (ib, _), o in zip(items, outs)]
        _, j, units = job
        st = self.sts[j]
        kind = _KINDS[st.kind]
        total = kind.total(self.settings)
        nsb = -(-total // UNIT_SAMPLES)
        by_block: dict[int, list[int]] = {}
        for ib, sb in units:
            by_block.setdefault(ib, []).append(sb)
        out, complete = [], []
        for ib, sbs in by_block.items():
            i0 = ib * UNIT_INSTANCES
            N = min(UNIT_INSTANCES, len(st.instances) - i0)
            h, inst, samp, us = _draw(st, self.settings, ib, sbs, total)
            part = kind.reduce(st, h, inst, samp, us, self.settings, i0, N)
            if len(set(sbs)) == nsb:
                complete.append((ib, part))
            else:
                out.append((j, ib, False, part))
        if complete:  # every unit of these blocks is here: search them now, in one batch
            outs = kind.finish(st, complete, self.settings)
            out += [(j, ib, True, o) for (ib, _), o in zip(complete, outs)]
        return out


def check_family_local(
    model: Model,
    settings: CheckSettings,
    *,
    kinds: Sequence[str] = DEFAULT_KINDS,
    chunk: int = 1 << 16,
    map_chunks: MapChunks | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> list[ConditionResult]:
    """The conditions of ``kinds`` (:data:`LOCAL_KINDS`) for every Lyapunov functional, checked locally.

    ``settings.samples`` is the number of histories *per subsystem* and condition, drawn
    from that subsystem's neighbourhood as the full checker draws them for the condition
    (``mclf.bounds``: half in the region, the rest near ``x*``; ``dscp``:
    ``max(64, samples/9)`` per shell).  ``chunk`` bounds the histories evaluated at once
    (memory); results do not depend on it nor on ``map_chunks`` (default: in-process
    ``map``; pass e.g. a dask client's map/gather to spread the chunks — sampling and
    search — over workers).  Results are in the full checker's order (per functional:
    bounds, decrease, dscp; then ``mclf.small_gain``), with its ids (``mclf.decrease[n17]``).
    """
    if not isinstance(chunk, int) or chunk < 1:
        raise UsageError(f"chunk={chunk!r} must be a positive integer")
    bad = [k for k in kinds if k not in LOCAL_KINDS]
    if bad:
        raise UsageError(f"kinds={list(kinds)!r}: {bad[0]!r} is not a local kind ({', '.join(LOCAL_KINDS)})")
    if not model.lyapunov:
        return []
    mapper = map_chunks or (lambda fn, xs: map(fn, xs))
    sts = tuple(st for kind in LOCAL_KINDS if kind in kinds and kind in _KINDS
                for st in structures(model, kind))
    jobs: list[Any] = []
    for j, st in enumerate(sts):
        chunks, _ = _plan(st, _KINDS[st.kind].total(settings), chunk)
        jobs += [("reduce", j, c) for c in chunks]
    task = _Task(sts, settings)
    done: dict[tuple[int, int], Any] = {}
    parts: dict[tuple[int, int], _Partial] = {}
    n_jobs = len(jobs)
    for n, res in enumerate(mapper(task, jobs)):
        for j, ib, finished, payload in res:
            if finished:
                done[(j, ib)] = payload
            elif (j, ib) in parts:
                parts[(j, ib)] = parts[(j, ib)].merge(payload)
            else:
                parts[(j, ib)] = payload
        if progress is not None:
            progress(f"local checking: {n + 1}/{n_jobs} chunks", n, n_jobs + len(sts))
    # blocks split over several chunks: their search runs as tasks of their own
    fin: list[Any] = []
    for j, ib in sorted(parts):
        if fin and fin[-1][1] == j and len(fin[-1][2]) < FINISH_BLOCKS:
            fin[-1][2].append((ib, parts[(j, ib)]))
        else:
            fin.append(("finish", j, [(ib, parts[(j, ib)])]))
    parts.clear()
    for res in mapper(task, fin):
        for j, ib, _, payload in res:
            done[(j, ib)] = payload
    results: dict[str, ConditionResult] = {}
    for n, (j, st) in enumerate(enumerate(sts)):
        if progress is not None:
            progress(f"local {st.kind}: results of {st.representative} ({len(st.instances)} instances)",
                     n_jobs + n, n_jobs + len(sts))
        outs = [done[(j, ib)] for ib in range(_blocks(st))]
        for r in _KINDS[st.kind].results(model, st, outs, settings):
            results[r.id] = r
    ordered = [results[f"{kind}[{ly.subsystem}]"] for ly in model.lyapunov for kind in LOCAL_KINDS
               if kind in kinds and kind in _KINDS]
    if "mclf.small_gain" in kinds:
        ordered.append(_small_gain(model))
    return ordered


def _small_gain(model: Model) -> ConditionResult:
    """``mclf.small_gain`` on the sparse gain matrix (exact rationals; Def. 4(iii))."""
    from certify.conditions.small_gain import linear_coefficient
    from certify.prove.small_gain import solve_small_gain

    def result(status: str, margin: float | None, message: str, evidence: dict) -> ConditionResult:
        return ConditionResult("mclf.small_gain", "mclf.small_gain", "Def. 4(iii)", "", status, 0,
                               margin, message, None, evidence, "network")

    idx = {ly.subsystem: k for k, ly in enumerate(model.lyapunov)}
    labels = list(idx)
    # a family's 10⁴ functionals share a few gain expressions: each is read (and made a
    # Fraction) once
    cache: dict[sp.Expr, Fraction | None] = {}

    def coef(e: sp.Expr) -> Fraction | None:
        if e not in cache:
            c = linear_coefficient(model.numeric(e))
            cache[e] = None if c is None else Fraction(int(c.p), int(c.q))
        return cache[e]

    rho, rows, cols, vals = [], [], [], []
    nonlinear = None
    for ly in model.lyapunov:
        c = coef(ly.rho)
        if c is None:
            nonlinear = f"ρ of {ly.subsystem}"
            break
        if c == 0:
            return result("falsified", None,
                f"falsified: ρ_{ly.subsystem}(s) ≡ 0 is not of class K, and ∫₀^∞ ζ(ρ(s)) ds "
                "= 0 for every positive definite ζ, so item (iii) fails exactly",
                {"violation": f"ρ_{ly.subsystem} ≡ 0"})
        rho.append(c)
        for j, g in ly.gamma.items():
            cg = coef(g)
            if cg is None:
                nonlinear = f"γ of {ly.subsystem} on {j}"
                break
            if cg != 0:
                rows.append(idx[ly.subsystem])
                cols.append(idx[j])
                vals.append(cg)
        if nonlinear:
            break
    if nonlinear:
        return result("inconclusive", None,
            f"inconclusive: {nonlinear} is not linear; the local checker decides linear "
            "gains only (use the full checker's ray search)",
            {})
    p = len(labels)
    # scipy.sparse holds no exact rationals: scale every gain by the common denominator D
    # (M_ij = γ̄_ij/ρ̃_j is invariant) so the matrix is an exact integer one.
    distinct = {*rho, *vals}  # (lcm and max over the distinct values: the same numbers)
    D = math.lcm(*(v.denominator for v in distinct))
    big = max((abs(v) * D for v in distinct), default=0)
    if big < 2**62:
        scaled = {v: int(v * D) for v in distinct}
        rho_in: list = [scaled[v] for v in rho]
        data = np.array([scaled[v] for v in vals], dtype=np.int64)
        exact = "exact integers (gains × their common denominator)"
    else:  # pragma: no cover - huge denominators
        rho_in = list(rho)
        data = np.array([float(v) for v in vals], dtype=float)
        exact = "binary floats (the common denominator overflows int64)"
    G = sps.coo_matrix(
        (data, (np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64))), shape=(p, p)
    ).tocsr()
    r = solve_small_gain(rho_in, G)
    ev = {
        "certificate_summary": {"status": r.status, "spectral_radius": r.spectral_radius},
        "spectral_radius": r.spectral_radius,
        "gains": "linear",
        "sparse": True,
        "nonzeros": len(vals),
        "p": p,
        "entries": exact,
    }
    if r.status == "proved":
        return result("proved", r.min_slack,
            f"proved: exact rational ζ > 0 with ζᵀ(I − M) > 0 for the sparse {p}×{p} gain "
            f"matrix ({len(vals)} nonzeros); spectral radius ρ(M) ≈ "
            f"{r.spectral_radius:.6g} < 1. {r.message}",
            ev)
    if r.status == "falsified":
        ev["violation"] = {"s_nonzeros": int(sum(1 for v in (r.violating_s or ()) if v))}
        return result("falsified", None,
            f"falsified: an exact s ≥ 0, s ≠ 0 with Γ(A⁻¹(s)) ≥ s; spectral radius ρ(M) ≈ "
            f"{r.spectral_radius:.6g} ≥ 1. {r.message}",
            ev)
    return result("inconclusive", None,
        f"inconclusive: {r.message}",
        ev)

