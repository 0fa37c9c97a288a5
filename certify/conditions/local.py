"""Local checking: each subsystem's conditions from its own neighbourhood only (issue 9).

The paper's conditions are *distributed*: ``mclf.decrease[i]`` (Def. 4(ii), eq. (5))
involves only subsystem ``i``'s dynamics, its functional and the ``V_j`` of the
neighbours its gains ``γ_ij`` read.  This module checks them at a cost linear in the
number of subsystems:

* **One structure, one evaluator.**  The instances of a family (:mod:`certify.model.family`)
  are translates of one representative ``r``.  Its terms ``a_r, b_r`` are derived once
  (:func:`certify.model.calculus.lyapunov_terms`) and compiled once, with per-index
  parameters (``SUB.k`` from arrays) left as *inputs*; every instance is evaluated by the
  same function on arrays over (instance, sample).  Instances that are not translates of
  a representative (explicit tables, families parsed instance by instance, per-index
  parameters inside integrands) are structures of their own.
* **Neighbourhood sampling.**  Histories are drawn only for the states the margin reads
  (the *neighbourhood*: e.g. ``x_{i−1}, x_i, x_{i+1}`` on a ring), each in its own
  instance's region box; other states do not enter the margin, so this is the condition
  on the whole network.  As in :class:`certify.conditions.lyapunov.DecreaseCondition`,
  with unbounded inputs the samples are moved onto ``{b_i = 0}`` by Gauss–Newton on the
  current state ``φ_i(0)`` (a point value, independent of the other features), with an
  input box the exact support function is used.
* **Streaming.**  Samples are drawn in fixed *units* (``UNIT_INSTANCES`` instances ×
  ``UNIT_SAMPLES`` samples), each from its own generator seeded by ``(seed, structure,
  unit)``; a chunk is a whole number of units and is reduced at once (min, counts and
  the best few candidates per instance, ties broken by sample index).  So memory is
  bounded by the chunk, and results do not depend on the chunk size or on how chunks
  are spread over workers (:func:`check_family_local` ``map_chunks``).
* **Search and re-evaluation.**  From the best candidates of each instance a batched
  (1+λ) evolution strategy minimises the relative margin; a violation counts only after
  :func:`certify.conditions.reeval.reevaluate` confirms it (finer quadrature, 40 digits).
* **Small gain.**  ``mclf.small_gain`` builds the sparse gain matrix (exact rationals)
  and calls :func:`certify.prove.small_gain.solve_small_gain` (sparse spectral radius /
  LP above its dense limit).

Covered: ``mclf.decrease[i]`` and ``mclf.small_gain`` (:data:`LOCAL_KINDS`); the other
conditions of DESIGN.md §1 are left to the full checker.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, fields, replace
from fractions import Fraction
from typing import Any

import numpy as np
import scipy.sparse as sps
import sympy as sp

from certify.conditions.base import (
    CheckSettings,
    ConditionResult,
    history_counterexample,
    relative_violation,
    within_tolerance,
)
from certify.errors import UsageError
from certify.model.calculus import LyapunovTerms, lyapunov_terms
from certify.model.family import FamilyInfo
from certify.model.features import (
    DelayFeature,
    DoubleIntegralFeature,
    FeatureTable,
    IntegralFeature,
    StateFeature,
    real_symbol,
)
from certify.model.system import Model
from certify.numeric.compile import Evaluator, compile_quantities
from certify.numeric.history import History, default_edges, evaluate_features, sample_histories

__all__ = [
    "LOCAL_KINDS",
    "MAX_CONFIRM",
    "UNIT_INSTANCES",
    "UNIT_SAMPLES",
    "Structure",
    "check_family_local",
    "structures",
]

#: condition kinds this module decides
LOCAL_KINDS = ("mclf.decrease", "mclf.small_gain")
#: a sampling unit: this many instances × this many samples, one generator each
UNIT_INSTANCES = 64
UNIT_SAMPLES = 1024
#: candidates kept per instance (search starts and counterexample candidates)
KEEP = 2
#: instances per structure whose float violations are re-evaluated (40-digit re-evaluation
#: costs ~0.1 s each); further ones are reported inconclusive, saying so
MAX_CONFIRM = 20
DECREASE_REF = "Def. 4(ii), eq. (5)"

#: ``map_chunks(fn, chunks) -> iterable of results`` (e.g. a dask client's map + gather)
MapChunks = Callable[[Callable[[Any], Any], Sequence[Any]], Iterable[Any]]


# --------------------------------------------------------------------------- structures
@dataclass(frozen=True, eq=False)
class Structure:
    """One compiled evaluator shared by ``instances`` (subsystem names, index order).

    ``nbhd`` is a small :class:`Model` over the representative's neighbourhood states;
    ``slots[i]`` lists, for instance ``i``, the subsystems that play the neighbourhood's
    subsystems (so regions, parameters and names are looked up per instance);
    ``params`` are the per-index parameter symbols left as evaluator inputs, with
    ``param_values[i]`` their values for instance ``i``.
    """

    key: str
    representative: str
    instances: tuple[str, ...]
    nbhd: Model
    terms: LyapunovTerms
    margin: sp.Expr
    scale: sp.Expr
    constraint: tuple[sp.Expr, ...]
    domain: str
    own_states: tuple[str, ...]
    own_output: tuple[int, ...]  # indices of the own output states in nbhd.states
    params: tuple[sp.Symbol, ...]
    param_values: np.ndarray  # (instances, params)
    lo: np.ndarray  # (instances, nbhd states)
    hi: np.ndarray
    x_star: np.ndarray  # (instances, own outputs)
    slots: tuple[tuple[str, ...], ...]
    evaluator: Evaluator = field(repr=False)
    jac: Evaluator | None = field(repr=False)
    note: str = ""

    def renaming(self, k: int) -> dict[str, str]:
        """Representative names → instance ``k``'s names (subsystems and their states)."""
        out: dict[str, str] = {}
        rep_model_subs = [s for s in self.nbhd.subsystems]
        for sub, name in zip(rep_model_subs, self.slots[k]):
            out[sub.name] = name
        return out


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


def structures(model: Model) -> list[Structure]:
    """The structures of ``model``'s Lyapunov functionals (one per family of translates)."""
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
            st = _build(model, rep, fam, fam_of)
            if st is not None:
                out.append(st)
                done.update(st.instances)
                continue
        out.append(_build(model, name, None, fam_of))  # type: ignore[arg-type]
        done.add(name)
    return out


def _build(model: Model, rep: str, fam: FamilyInfo | None, fam_of) -> Structure | None:
    terms = lyapunov_terms(model, rep)
    sub = model.subsystem(rep)
    b = [terms.LgV1[0, k] for k in range(terms.LgV1.shape[1])]
    nz = [k for k, bk in enumerate(b) if sp.simplify(model.numeric(bk)) != 0]
    bounds = sub.input_bounds
    support, extra = sp.Integer(0), sp.Integer(0)
    constraint: tuple[sp.Expr, ...] = ()
    if nz and bounds is None:
        constraint = tuple(b[k] for k in nz)
        domain = "{b_i = 0} (unbounded inputs: elsewhere inf_u = −∞)"
    elif nz:
        for k in nz:
            lo, hi = bounds[k]
            support += sp.Min(lo * b[k], hi * b[k])
            extra += sp.Max(sp.Abs(lo), sp.Abs(hi)) * sp.Abs(b[k])
        domain = "nonzero histories, inf over the input box (exact support function)"
    else:
        domain = "nonzero histories (b_i ≡ 0: no input acts on V_i1)"
    margin = -(terms.a + support)
    scale = terms.scale + extra
    exprs = [margin, scale, *constraint]
    slot_subs, table = _neighbourhood(model, exprs, rep)
    note = ""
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
    local = _local_symbols(model, exprs, slot_subs) if fam is not None else []
    # per-index parameters inside an integrand cannot be evaluator inputs (quadrature
    # compiles integrands with values substituted): then each instance is its own structure
    for s in table.symbols():
        feat = table.feature(s)
        if isinstance(feat, IntegralFeature | DoubleIntegralFeature) and feat.integrand.free_symbols & set(
            local
        ):
            return None
    values = {k: v for k, v in model.values.items() if k not in set(local)}
    nbhd_subs = tuple(model.subsystem(n) for n in slot_subs)
    nbhd = replace(
        model,
        subsystems=nbhd_subs,
        lyapunov=(model.lyapunov_of(rep),),
        barriers=(),
        sliding=(),
        features=table,
        families=(),
        qp=None,
        sliding_control=None,
        sontag=False,
    )
    order = [*table.symbols(), *local]
    ev = compile_quantities({"m": margin, "scale": scale}, values, order)
    jac = None
    own_syms = list(sub.symbols)
    if constraint:
        J = sp.ImmutableMatrix([[sp.diff(c, x) for x in own_syms] for c in constraint])
        jac = compile_quantities({"c": sp.ImmutableMatrix(constraint), "J": J}, values, order)
    # per-instance data: local parameter values, region boxes, equilibria
    pv = np.zeros((len(slots), len(local)))
    lo = np.zeros((len(slots), len(table.states)))
    hi = np.zeros_like(lo)
    rep_names = [s.name for s in nbhd_subs]
    out_idx = tuple(list(table.states).index(o) for o in sub.output)
    xs = np.zeros((len(slots), len(out_idx)))
    for k, names in enumerate(slots):
        m = dict(zip(rep_names, names))
        for q, sym in enumerate(local):
            owner, _, lname = sym.name.rpartition(".")
            pv[k, q] = float(model.values[real_symbol(f"{m[owner]}.{lname}")])
        col = 0
        for n in names:
            s_ = model.subsystem(n)
            for a_, b_ in s_.region:
                lo[k, col], hi[k, col] = float(a_), float(b_)
                col += 1
        own_sub = model.subsystem(names[0])
        eq = [float(model.numeric(e)) for e in own_sub.equilibrium]
        xs[k] = [eq[own_sub.states.index(o)] for o in own_sub.output]
    return Structure(
        key=f"{fam.template.where if fam else rep}",
        representative=rep,
        instances=instances,
        nbhd=nbhd,
        terms=terms,
        margin=margin,
        scale=scale,
        constraint=constraint,
        domain=domain,
        own_states=tuple(sub.states),
        own_output=out_idx,
        params=tuple(local),
        param_values=pv,
        lo=lo,
        hi=hi,
        x_star=xs,
        slots=tuple(slots),
        evaluator=ev,
        jac=jac,
        note=note,
    )


# --------------------------------------------------------------------------- evaluation
def _salt(text: str) -> int:
    return sum((i + 1) * ord(c) for i, c in enumerate(text)) % (2**32)


def _unit_histories(
    st: Structure, seed: int, ib: int, sb: int, n_samples: int, edges: np.ndarray
) -> tuple[History, np.ndarray, np.ndarray]:
    """The histories of unit ``(ib, sb)``: ``(hist, instance index, sample index)`` per row."""
    i0, i1 = ib * UNIT_INSTANCES, min((ib + 1) * UNIT_INSTANCES, len(st.instances))
    s0, s1 = sb * UNIT_SAMPLES, min((sb + 1) * UNIT_SAMPLES, n_samples)
    ni, ns = i1 - i0, s1 - s0
    rng = np.random.default_rng([seed, _salt("local:" + st.key), ib, sb])
    n = len(st.nbhd.states)
    unit = (np.zeros(n), np.ones(n))
    h = sample_histories(st.nbhd, ni * ns, rng, box=unit, edges=edges)
    inst = np.repeat(np.arange(i0, i1), ns)
    samp = np.tile(np.arange(s0, s1), ni)
    lo, span = st.lo[inst][:, :, None], (st.hi - st.lo)[inst][:, :, None]
    left, right = lo + span * h.left, lo + span * h.right
    pts = {t: st.lo[inst] + (st.hi - st.lo)[inst] * v for t, v in h.points.items()}
    hist = History(edges, left, right, pts)
    full = dict(pts)
    for t in st.nbhd.features.instants():
        t = float(t)
        if not any(abs(k - t) <= 1e-12 for k in full):
            full[t] = hist.value_at(t).copy()
    return History(edges, left, right, full), inst, samp


def _evaluate(
    st: Structure, hist: History, inst: np.ndarray, nodes: int, project: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, History]:
    """``(margin, scale, features, converged, moved history)`` for rows of ``inst``."""
    fsyms = [s for s in st.evaluator.features if s not in set(st.params)]
    F = evaluate_features(st.nbhd, hist, fsyms, nodes=nodes) if fsyms else np.zeros((0, hist.batch))
    cols = {s: F[k] for k, s in enumerate(fsyms)}
    for q, sym in enumerate(st.params):
        cols[sym] = st.param_values[inst, q]
    ok = np.ones(hist.batch, dtype=bool)
    if project and st.jac is not None:
        ok, cols, hist = _project(st, hist, cols, inst, nodes)
    out = st.evaluator({s: cols[s] for s in st.evaluator.features})
    Fm = np.array([cols[s] for s in fsyms]) if fsyms else F
    return out["m"], out["scale"], Fm, ok, hist


def _project(st: Structure, hist: History, cols: dict, inst: np.ndarray, nodes: int):
    """Gauss–Newton on the own current state onto ``{b_i = 0}`` (a point value at θ = 0)."""
    assert st.jac is not None
    states = list(st.nbhd.states)
    own = [states.index(s) for s in st.own_states]
    own_syms = [st.nbhd.features.states[s] for s in st.own_states]
    for s in own_syms:
        cols.setdefault(s, hist.value_at(0.0)[:, states.index(s.name)].copy())
    needed = {s: cols[s] if s in cols else None for s in st.jac.features}
    missing = [s for s, v in needed.items() if v is None]
    if missing:
        Fm = evaluate_features(st.nbhd, hist, missing, nodes=nodes)
        for k, s in enumerate(missing):
            cols[s] = Fm[k]
    x = np.stack([np.asarray(cols[s], dtype=float).copy() for s in own_syms], axis=1)  # (B, n_own)
    lo, hi = st.lo[inst][:, own], st.hi[inst][:, own]
    ok = np.zeros(hist.batch, dtype=bool)
    for _ in range(30):
        for k, s in enumerate(own_syms):
            cols[s] = x[:, k]
        o = st.jac({s: cols[s] for s in st.jac.features})
        c = np.atleast_2d(o["c"].reshape(hist.batch, -1))
        J = o["J"].reshape(hist.batch, c.shape[1], len(own_syms))
        res = np.abs(c).max(axis=1)
        ok = np.isfinite(res) & (res <= 1e-12 * (1.0 + np.abs(x).max(axis=1)))
        if ok.all():
            break
        with np.errstate(all="ignore"):
            step = np.einsum("bnm,bm->bn", np.linalg.pinv(J), c)
        x = np.where(ok[:, None], x, x - step)
    inside = np.all((x >= lo - 1e-12) & (x <= hi + 1e-12), axis=1)
    ok &= inside & np.all(np.isfinite(x), axis=1)
    for k, s in enumerate(own_syms):
        cols[s] = x[:, k]
    pts = dict(hist.points)
    p0 = hist.value_at(0.0).copy()
    p0[:, own] = x
    pts[0.0] = p0
    return ok, cols, History(hist.edges, hist.left, hist.right, pts)


def _deviation(st: Structure, hist: History, inst: np.ndarray) -> np.ndarray:
    """``sup_θ |φ_i(θ) − x_i*|`` over the own output states (domain of (5): nonzero)."""
    idx = list(st.own_output)
    c = st.x_star[inst][:, :, None]
    ends = [hist.left[:, idx, :] - c, hist.right[:, idx, :] - c]
    out = np.maximum(*(np.sqrt((e**2).sum(axis=1)).max(axis=1) for e in ends))
    for v in hist.points.values():
        out = np.maximum(out, np.sqrt(((v[:, idx] - c[:, :, 0]) ** 2).sum(axis=1)))
    return out


# --------------------------------------------------------------------------- reduction
@dataclass
class _Partial:
    """Exact per-instance reduction of some units (order-independent)."""

    valid: np.ndarray
    nan: np.ndarray
    projfail: np.ndarray
    equal: np.ndarray
    worst: np.ndarray  # min margin over valid finite samples
    worst_key: np.ndarray  # its sample index (ties: smallest)
    cand_rel: np.ndarray  # (N, KEEP) relative margins, +inf = empty
    cand_key: np.ndarray  # (N, KEEP) sample index
    cand_left: np.ndarray  # (N, KEEP, n, P)
    cand_right: np.ndarray
    cand_points: np.ndarray  # (N, KEEP, T, n) at the instants `instants`
    #: row 0 is instance ``start``: a chunk's partial covers only its own instance range, so
    #: allocating and merging it costs O(chunk), not O(N) (which made streaming O(N²))
    start: int = 0

    @classmethod
    def empty(cls, N: int, n: int, P: int, T: int) -> _Partial:
        return cls(
            np.zeros(N, int),
            np.zeros(N, int),
            np.zeros(N, int),
            np.zeros(N, int),
            np.full(N, np.inf),
            np.full(N, np.iinfo(np.int64).max),
            np.full((N, KEEP), np.inf),
            np.full((N, KEEP), np.iinfo(np.int64).max),
            np.zeros((N, KEEP, n, P)),
            np.zeros((N, KEEP, n, P)),
            np.zeros((N, KEEP, T, n)),
        )

    def absorb(self, other: _Partial) -> None:
        """Merge ``other`` (any instance range inside this one) into this partial, in place."""
        s = slice(other.start - self.start, other.start - self.start + other.valid.size)
        names = [f.name for f in fields(self) if f.name != "start"]
        sub = _Partial(*(getattr(self, f)[s] for f in names), start=other.start).merge(other)
        for f in names:
            getattr(self, f)[s] = getattr(sub, f)

    def merge(self, other: _Partial) -> _Partial:
        if other.start != self.start or other.valid.size != self.valid.size:
            raise ValueError("merge needs partials over the same instances (use absorb)")
        better = (other.worst < self.worst) | (
            (other.worst == self.worst) & (other.worst_key < self.worst_key)
        )
        rel = np.concatenate([self.cand_rel, other.cand_rel], axis=1)
        key = np.concatenate([self.cand_key, other.cand_key], axis=1)
        order = np.lexsort((key, rel))[:, :KEEP] if rel.size else np.zeros((0, KEEP), int)
        take = np.take_along_axis

        def pick(a, b):
            both = np.concatenate([a, b], axis=1)
            shp = (*order.shape, *([1] * (both.ndim - 2)))
            return take(both, order.reshape(shp), axis=1)

        return _Partial(
            self.valid + other.valid,
            self.nan + other.nan,
            self.projfail + other.projfail,
            self.equal + other.equal,
            np.where(better, other.worst, self.worst),
            np.where(better, other.worst_key, self.worst_key),
            take(rel, order, axis=1),
            take(key, order, axis=1),
            pick(self.cand_left, other.cand_left),
            pick(self.cand_right, other.cand_right),
            pick(self.cand_points, other.cand_points),
            self.start,
        )


def _reduce_chunk(
    st: Structure,
    units: Sequence[tuple[int, int]],
    seed: int,
    n_samples: int,
    settings: CheckSettings,
    edges: np.ndarray,
    instants: Sequence[float],
) -> _Partial:
    """Draw, evaluate and reduce a chunk (whole units): a pure function of its arguments."""
    n, P, T = len(st.nbhd.states), edges.size - 1, len(instants)
    hs, insts, samps = [], [], []
    for ib, sb in units:
        h, i_, s_ = _unit_histories(st, seed, ib, sb, n_samples, edges)
        hs.append(h)
        insts.append(i_)
        samps.append(s_)
    hist = History(
        edges,
        np.concatenate([h.left for h in hs]),
        np.concatenate([h.right for h in hs]),
        {t: np.concatenate([h.points[t] for h in hs]) for t in hs[0].points},
    )
    inst, samp = np.concatenate(insts), np.concatenate(samps)
    m, scale, _, ok, moved = _evaluate(st, hist, inst, settings.nodes)
    nonzero = _deviation(st, moved, inst) > 0
    i0 = int(inst.min())
    N = int(inst.max()) - i0 + 1
    inst = inst - i0  # rows of this chunk's partial
    valid = ok & nonzero
    finite = valid & np.isfinite(m)
    part = _Partial.empty(N, n, P, T)
    part.start = i0
    np.add.at(part.valid, inst, valid)
    np.add.at(part.nan, inst, valid & ~np.isfinite(m))
    np.add.at(part.projfail, inst, ~ok)
    np.add.at(part.equal, inst, valid & within_tolerance(m, scale, settings))
    # per-instance min with the smallest sample index on ties: sort by (inst, m, sample)
    mm = np.where(finite, m, np.inf)
    order = np.lexsort((samp, mm, inst))
    first = order[np.r_[True, inst[order][1:] != inst[order][:-1]]]
    part.worst[inst[first]] = mm[first]
    part.worst_key[inst[first]] = np.where(np.isfinite(mm[first]), samp[first], np.iinfo(np.int64).max)
    with np.errstate(all="ignore"):
        rel = np.where(finite, m / np.maximum(np.abs(scale), 1e-300), np.inf)
    order = np.lexsort((samp, rel, inst))
    si = inst[order]
    start = np.r_[0, np.nonzero(si[1:] != si[:-1])[0] + 1]
    for k in range(KEEP):
        rows = start + k
        keep = rows < np.r_[start[1:], order.size]
        rows = order[rows[keep]]
        ii = inst[rows]
        good = np.isfinite(rel[rows])
        rows, ii = rows[good], ii[good]
        part.cand_rel[ii, k] = rel[rows]
        part.cand_key[ii, k] = samp[rows]
        part.cand_left[ii, k] = moved.left[rows]
        part.cand_right[ii, k] = moved.right[rows]
        for q, t in enumerate(instants):
            part.cand_points[ii, k, q] = moved.value_at(t)[rows]
    return part


# --------------------------------------------------------------------------- search
def _search(
    st: Structure, cand: _Partial, edges, instants, settings: CheckSettings, seed: int
) -> tuple[History, np.ndarray, np.ndarray]:
    """Batched (1+λ)-ES from every instance's candidates; returns ``(best, instance, rel)``."""
    has = np.isfinite(cand.cand_rel)
    ii, kk = np.nonzero(has)
    if ii.size == 0:
        return (
            History(
                edges,
                np.zeros((0, len(st.nbhd.states), edges.size - 1)),
                np.zeros((0, len(st.nbhd.states), edges.size - 1)),
            ),
            ii,
            np.zeros(0),
        )
    rng = np.random.default_rng([seed, _salt("local-search:" + st.key)])
    iters = min(settings.search_iterations, 40)
    lam = 4

    def hist_of(L, R, P):
        return History(edges, L, R, {t: P[:, q] for q, t in enumerate(instants)})

    def objective(L, R, P, inst):
        h = hist_of(L, R, P)
        m, scale, _, ok, _ = _evaluate(st, h, inst, settings.nodes)
        with np.errstate(all="ignore"):
            v = m / np.maximum(np.abs(scale), 1e-300)
        good = ok & (_deviation(st, h, inst) > 0) & np.isfinite(v)
        return np.where(good, v, np.inf)

    L, R, P = cand.cand_left[ii, kk], cand.cand_right[ii, kk], cand.cand_points[ii, kk]
    val = objective(L, R, P, ii)
    lo, hi = st.lo[ii], st.hi[ii]
    span = hi - lo
    sigma = np.full(ii.size, 0.1)
    for _ in range(iters if settings.search else 0):
        rep = np.repeat(np.arange(ii.size), lam)
        sg = sigma[rep]
        sp_ = span[rep]
        lo_r, hi_r = lo[rep][:, :, None], hi[rep][:, :, None]
        Lp = np.clip(L[rep] + (sg[:, None] * sp_)[:, :, None] * rng.standard_normal(L[rep].shape), lo_r, hi_r)
        Rp = np.clip(R[rep] + (sg[:, None] * sp_)[:, :, None] * rng.standard_normal(R[rep].shape), lo_r, hi_r)
        Pp = np.clip(
            P[rep] + (sg[:, None] * sp_)[:, None, :] * rng.standard_normal(P[rep].shape),
            lo[rep][:, None, :],
            hi[rep][:, None, :],
        )
        pv = objective(Lp, Rp, Pp, ii[rep]).reshape(ii.size, lam)
        best = pv.argmin(axis=1)
        bv = pv[np.arange(ii.size), best]
        better = bv < val
        idx = np.arange(ii.size) * lam + best
        L = np.where(better[:, None, None], Lp[idx], L)
        R = np.where(better[:, None, None], Rp[idx], R)
        P = np.where(better[:, None, None], Pp[idx], P)
        val = np.where(better, bv, val)
        sigma = np.clip(np.where(better, sigma * 1.5, sigma * 0.8), 1e-9, 0.5)
    return hist_of(L, R, P), ii, val


# --------------------------------------------------------------------------- results
def _fmt(x: float) -> str:
    return f"{x:.3g}" if math.isfinite(x) else str(x)


def _instance_model(st: Structure, k: int) -> Model:
    """The neighbourhood model with instance ``k``'s per-index parameter values substituted."""
    vals = dict(st.nbhd.values)
    for q, sym in enumerate(st.params):
        vals[sym] = sp.Rational(repr(float(st.param_values[k, q])))
    return replace(st.nbhd, values=vals)


def _confirm(st: Structure, k: int, hist: History, settings: CheckSettings):
    from certify.conditions.reeval import reevaluate

    nb = _instance_model(st, k)
    own_syms = [nb.features.states[s] for s in st.own_states]
    return nb, reevaluate(
        nb,
        st.margin,
        st.scale,
        hist,
        settings,
        constraint=st.constraint,
        variables=own_syms if st.constraint else (),
    )


def _rename_cex(cex, mapping: dict[str, str], model: Model, st: Structure):
    """Counterexample keys in the instance's own names (states and feature labels)."""
    from certify.model.family import Renamer

    smap = {}
    for rep, inst in mapping.items():
        smap[rep] = inst
        for a, b in zip(model.subsystem(rep).states, model.subsystem(inst).states):
            smap[a] = b
    R = Renamer(model.features, smap)
    feats = {}
    for s in st.nbhd.features.symbols():
        feats[str(s)] = str(R.expr(s))
    return replace(
        cex,
        states={smap.get(k, k): v for k, v in cex.states.items()},
        points={t: {smap.get(k, k): v for k, v in d.items()} for t, d in cex.points.items()},
        features={feats.get(k, smap.get(k, k)): v for k, v in cex.features.items()},
        extra={
            **cex.extra,
            "neighbourhood": [smap.get(s, s) for s in st.nbhd.states],
            "note": "states outside the neighbourhood do not enter this margin",
        },
    )


def _decrease_results(
    model: Model, st: Structure, part: _Partial, settings: CheckSettings, edges, instants, n_samples: int
) -> list[ConditionResult]:
    best, bi, _bval = _search(st, part, edges, instants, settings, settings.seed)
    searched = np.bincount(bi, minlength=len(st.instances)) if bi.size else np.zeros(len(st.instances), int)
    # candidates to confirm per instance: sampled violations and searched ones
    to_check: dict[int, list[History]] = {}
    ci, cc = np.nonzero(np.isfinite(part.cand_rel))
    if ci.size:  # the kept samples, re-evaluated as they were stored (already on the set)
        h = History(
            edges,
            part.cand_left[ci, cc],
            part.cand_right[ci, cc],
            {t: part.cand_points[ci, cc, q] for q, t in enumerate(instants)},
        )
        m, s, _, ok, _ = _evaluate(st, h, ci, settings.nodes, project=False)
        for r in np.nonzero(ok & relative_violation(m, s, settings))[0]:
            to_check.setdefault(int(ci[r]), []).append(h[int(r)])
    if best.batch:
        m, s, _, ok, moved = _evaluate(st, best, bi, settings.nodes)
        viol = ok & np.isfinite(m) & relative_violation(m, s, settings) & (_deviation(st, moved, bi) > 0)
        for r in np.nonzero(viol)[0]:
            to_check.setdefault(int(bi[r]), []).append(moved[int(r)])
    out = []
    budget = [MAX_CONFIRM]
    rep_names = [s.name for s in st.nbhd.subsystems]
    for k, name in enumerate(st.instances):
        cid = f"mclf.decrease[{name}]"
        samples = int(part.valid[k])
        worst = float(part.worst[k]) if np.isfinite(part.worst[k]) else None
        nb = ", ".join(st.slots[k])
        ev = {
            "domain": st.domain,
            "samples": samples,
            "search_starts": int(searched[k]),
            "search": "conditions.local (1+λ)-ES, batched over instances",
            "equality_cases": int(part.equal[k]),
            "projection_failures": int(part.projfail[k]),
            "neighbourhood": list(st.slots[k]),
            "structure": st.representative,
            "checker": "local",
        }
        def result(status, n, worst_, message, cex=None, cid=cid, name=name, ev=ev):
            return ConditionResult(cid, "mclf.decrease", DECREASE_REF, name, status, n, worst_,
                                   message, cex, ev)

        res = None
        unconfirmed = []
        cands = to_check.get(k, [])[:4]
        if cands and budget[0] <= 0:
            unconfirmed.append(
                f"re-evaluation budget of {MAX_CONFIRM} instances spent; this instance's "
                "float violation was not re-evaluated"
            )
            cands = []
        elif cands:
            budget[0] -= 1
        for h in cands:
            nbm, re = _confirm(st, k, h, settings)
            if re.violated:
                cex = history_counterexample(
                    nbm,
                    re.history,
                    float(re.fine_margin),
                    re.hp_margin,
                    re.features,
                    {"reevaluation": re.detail},
                )
                cex = _rename_cex(cex, dict(zip(rep_names, st.slots[k])), model, st)
                on = " on {b_i = 0}" if st.constraint else ""
                res = result(
                    "falsified",
                    samples,
                    min(re.hp_margin, worst if worst is not None else re.hp_margin),
                    f"falsified: inf_u(a_i + b_i u) = {-re.hp_margin:.6g} > 0{on} "
                    f"(tolerance {re.tolerance:.3g}) on a history of the neighbourhood "
                    f"({nb}); {re.detail}",
                    cex,
                )
                break
            unconfirmed.append(re.detail)
        if res is None:
            proj = (
                f" ({int(part.projfail[k])} samples whose projection onto {{b_i = 0}} did not "
                "converge were dropped)"
                if part.projfail[k]
                else ""
            )
            if unconfirmed:
                res = result(
                    "inconclusive",
                    samples,
                    worst,
                    "inconclusive: float violations not confirmed by independent "
                    f"re-evaluation: {unconfirmed[0]}",
                )
            elif part.nan[k]:
                res = result(
                    "inconclusive",
                    samples,
                    worst,
                    f"inconclusive: margin is NaN/inf on {int(part.nan[k])} of {samples} "
                    "histories (NaN is never a pass)",
                )
            elif samples == 0:
                res = result(
                    "inconclusive",
                    0,
                    None,
                    f"inconclusive: no sample reached the domain {st.domain}{proj}",
                )
            else:
                wrel = float(part.cand_rel[k, 0])
                note = (
                    f"; note: equality within tolerance on {int(part.equal[k])} nonzero histories — "
                    "the non-strict form of (5) is checked (DESIGN.md §1 item 11)"
                    if part.equal[k]
                    else ""
                )
                search = (
                    f" + {int(searched[k])} local searches × {min(settings.search_iterations, 40)} steps"
                    if settings.search and searched[k]
                    else ""
                )
                res = result(
                    "passed",
                    samples,
                    worst,
                    f"passed: {samples} histories of the neighbourhood ({nb}) on "
                    f"{st.domain}{search}; worst margin {_fmt(worst)}; worst relative "
                    f"margin m/scale = {_fmt(wrel)}{proj}{note}",
                )
        out.append(res)
    return out


def _small_gain(model: Model) -> ConditionResult:
    """``mclf.small_gain`` on the sparse gain matrix (exact rationals; Def. 4(iii))."""
    from certify.conditions.small_gain import linear_coefficient
    from certify.prove.small_gain import solve_small_gain

    idx = {ly.subsystem: k for k, ly in enumerate(model.lyapunov)}
    labels = list(idx)
    cache: dict[sp.Expr, sp.Rational | None] = {}

    def coef(e: sp.Expr):
        if e not in cache:
            cache[e] = linear_coefficient(model.numeric(e))
        return cache[e]

    rho, rows, cols, vals = [], [], [], []
    nonlinear = None
    for ly in model.lyapunov:
        c = coef(ly.rho)
        if c is None:
            nonlinear = f"ρ of {ly.subsystem}"
            break
        if c == 0:
            return ConditionResult(
                "mclf.small_gain",
                "mclf.small_gain",
                "Def. 4(iii)",
                "",
                "falsified",
                0,
                None,
                f"falsified: ρ_{ly.subsystem}(s) ≡ 0 is not of class K, and ∫₀^∞ ζ(ρ(s)) ds "
                "= 0 for every positive definite ζ, so item (iii) fails exactly",
                None,
                {"violation": f"ρ_{ly.subsystem} ≡ 0"},
                "network",
            )
        rho.append(Fraction(int(c.p), int(c.q)))
        for j, g in ly.gamma.items():
            cg = coef(g)
            if cg is None:
                nonlinear = f"γ of {ly.subsystem} on {j}"
                break
            if cg != 0:
                rows.append(idx[ly.subsystem])
                cols.append(idx[j])
                vals.append(Fraction(int(cg.p), int(cg.q)))
        if nonlinear:
            break
    if nonlinear:
        return ConditionResult(
            "mclf.small_gain",
            "mclf.small_gain",
            "Def. 4(iii)",
            "",
            "inconclusive",
            0,
            None,
            f"inconclusive: {nonlinear} is not linear; the local checker decides linear "
            "gains only (use the full checker's ray search)",
            None,
            {},
            "network",
        )
    p = len(labels)
    # scipy.sparse holds no exact rationals: scale every gain by the common denominator D
    # (M_ij = γ̄_ij/ρ̃_j is invariant) so the matrix is an exact integer one.
    D = math.lcm(*(v.denominator for v in [*rho, *vals]))
    big = max((abs(v) * D for v in [*rho, *vals]), default=0)
    if big < 2**62:
        rho_in: list = [int(v * D) for v in rho]
        data = np.array([int(v * D) for v in vals], dtype=np.int64)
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
        return ConditionResult(
            "mclf.small_gain",
            "mclf.small_gain",
            "Def. 4(iii)",
            "",
            "proved",
            0,
            r.min_slack,
            f"proved: exact rational ζ > 0 with ζᵀ(I − M) > 0 for the sparse {p}×{p} gain "
            f"matrix ({len(vals)} nonzeros); spectral radius ρ(M) ≈ "
            f"{r.spectral_radius:.6g} < 1. {r.message}",
            None,
            ev,
            "network",
        )
    if r.status == "falsified":
        ev["violation"] = {"s_nonzeros": int(sum(1 for v in (r.violating_s or ()) if v))}
        return ConditionResult(
            "mclf.small_gain",
            "mclf.small_gain",
            "Def. 4(iii)",
            "",
            "falsified",
            0,
            None,
            f"falsified: an exact s ≥ 0, s ≠ 0 with Γ(A⁻¹(s)) ≥ s; spectral radius ρ(M) ≈ "
            f"{r.spectral_radius:.6g} ≥ 1. {r.message}",
            None,
            ev,
            "network",
        )
    return ConditionResult(
        "mclf.small_gain",
        "mclf.small_gain",
        "Def. 4(iii)",
        "",
        "inconclusive",
        0,
        None,
        f"inconclusive: {r.message}",
        None,
        ev,
        "network",
    )


def _chunks(st: Structure, n_samples: int, chunk: int) -> list[list[tuple[int, int]]]:
    nib = -(-len(st.instances) // UNIT_INSTANCES)
    nsb = -(-n_samples // UNIT_SAMPLES)
    units = [(ib, sb) for ib in range(nib) for sb in range(nsb)]
    per = max(1, chunk // (UNIT_INSTANCES * min(UNIT_SAMPLES, n_samples)))
    return [units[k : k + per] for k in range(0, len(units), per)]


def check_family_local(
    model: Model,
    settings: CheckSettings,
    *,
    chunk: int = 1 << 16,
    map_chunks: MapChunks | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> list[ConditionResult]:
    """``mclf.decrease[i]`` for every Lyapunov functional and ``mclf.small_gain``, checked locally.

    ``settings.samples`` is the number of histories *per subsystem* (each drawn from that
    subsystem's neighbourhood).  ``chunk`` bounds the histories evaluated at once (memory);
    results do not depend on it nor on ``map_chunks`` (default: in-process ``map``; pass
    e.g. a dask client's map/gather to spread chunks over workers).  Results are in model
    order, with the ids of the full checker (``mclf.decrease[n17]``, ``mclf.small_gain``).
    """
    if not isinstance(chunk, int) or chunk < 1:
        raise UsageError(f"chunk={chunk!r} must be a positive integer")
    if not model.lyapunov:
        return []
    mapper = map_chunks or (lambda fn, xs: map(fn, xs))
    results: dict[str, ConditionResult] = {}
    sts = structures(model)
    for n_st, st in enumerate(sts):
        edges = default_edges(st.nbhd)
        instants = [float(t) for t in st.nbhd.features.instants()]
        chunks = _chunks(st, settings.samples, chunk)
        if progress is not None:
            progress(f"structure {st.representative} ({len(st.instances)} instances)", n_st, len(sts))
        fn = _ChunkTask(st, settings, edges, instants)
        N, n, P, T = len(st.instances), len(st.nbhd.states), edges.size - 1, len(instants)
        part = _Partial.empty(N, n, P, T)
        for p in mapper(fn, chunks):
            part.absorb(p)
        for r in _decrease_results(model, st, part, settings, edges, instants, settings.samples):
            results[r.id] = r
    ordered = [results[f"mclf.decrease[{ly.subsystem}]"] for ly in model.lyapunov]
    return [*ordered, _small_gain(model)]


@dataclass(frozen=True, eq=False)
class _ChunkTask:
    """A picklable ``chunk → _Partial`` (for process or dask workers)."""

    st: Structure
    settings: CheckSettings
    edges: np.ndarray
    instants: list[float]

    def __call__(self, units: Sequence[tuple[int, int]]) -> _Partial:
        return _reduce_chunk(
            self.st,
            units,
            self.settings.seed,
            self.settings.samples,
            self.settings,
            self.edges,
            self.instants,
        )
