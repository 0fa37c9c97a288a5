"""Barrier conditions of Def. 6 (i)–(ii): ``mcbf.bounds[k]`` and ``mcbf.decrease[k]``.

Domain: ``Int(S)`` with ``S = ∏ S_i`` (DESIGN.md §1 item 9), i.e. every barrier's
``h_j(φ) > 0``.  Samples are drawn in the model's region, kept where every ``h_j > 0``,
and a share of them is moved (:func:`certify.search.project.project` with ``targets``)
to *log-spaced distances* ``h_j = d``, ``d ∈ [10⁻⁸, 1]·scale``, because reciprocal
barriers ``B = 1/h`` make the terms of eq. (8) blow up like ``1/h²`` exactly there.

``mcbf.decrease[k]`` (eq. (8)), with the non-strict reading of DESIGN.md §1 item 11::

    margin = η_k(h_k) − Σ_j χ_kj(h_j) − L_f B1 − D⁺B2 − inf_{u ∈ U_i} L_{g_i}B1 · u ≥ 0

* ``input_bounds`` given: ``inf_u`` is exact over the box, ``Σ_r min(A_r lo_r, A_r hi_r)``.
* ``U_i = R^m`` and ``L_{g_i}B1 ≢ 0``: the infimum is ``−∞`` (the condition holds)
  wherever ``L_{g_i}B1 ≠ 0``; the check runs on ``{L_{g_i}B1 = 0}``, reached by projecting
  samples there (:func:`certify.search.project.project`), the rest of the history free.
  When projection finds no history of that set in Int(S), sampling cannot say more; the
  check then runs the exact emptiness argument (:mod:`certify.prove.emptiness`: an arb
  interval cover of ``Σ_j N_j² > 0`` on region ∩ {h_k ≥ 0} for the numerators ``N_j`` of
  ``L_gB1``), re-verifies the claim with the verifier of ``certify verify``
  (:func:`certify.prove.certificate.verify_claim`, after a JSON round trip) and reports the
  condition **proved** — (8) holds trivially because the set it bites on is empty — with
  the cover's size in the evidence.  Like the exact small-gain certificate, the proof is
  cheap (≈ 0.3 s per robots barrier) and rigorous, so the plain check does not withhold it.
  Schedule (:attr:`BarrierDecrease.PROBE`): a probe of histories of Int(S), drawn from a copy
  of the condition's stream, is projected first; if none of it reaches the set, the argument
  runs before the sample is drawn, and a proof (re-verified) settles the condition without
  it — the evidence then says how many histories were projected and that the sample was not
  drawn.  Otherwise the whole sample is drawn and projected, exactly as without the probe.
* No input (or ``L_{g_i}B1 ≡ 0``): the margin is ``rhs − L_f B1 − D⁺B2`` everywhere.

Besides the random sample, (8) is evaluated on constant histories at structured points of the
region box (:func:`box_lattice`: vertices, edge midpoints, face centres, centre over the states
the margin reads; moved onto ``{L_gB1 = 0}`` like the samples when ``U_i = R^m``).  They are
drawn from no stream, so every seed has them: a violation confined to a small neighbourhood of
a corner (where a bounded input's exact infimum and the dynamics are both extreme) was found or
missed by the seed, and the local search is flat away from it.  The message says they were used.
The message of a pass also says what the feature-space search covered and at what θ resolution
(:func:`~certify.search.feature_space.feature_space_text`): a window of θ narrower than its
cells is not resolved, and the pass claims no more than that.

A violation counts only beyond ``abs_tol + rel_tol·(|L_fB1| + |D⁺B2| + |η| + |Σχ| +
|inf term|)`` and only after :func:`certify.conditions.reeval.reevaluate` confirms it.
"""

from __future__ import annotations

import copy
import itertools
import weakref
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial

import numpy as np
import sympy as sp

from certify.conditions import catalogue
from certify.conditions.base import (
    CheckSettings,
    Condition,
    ConditionResult,
    MarginCondition,
    history_counterexample,
    relative_violation,
)
from certify.conditions.inprocess import InProcessProof, attempt, proof_evidence
from certify.conditions.reeval import reevaluate_on_set
from certify.conditions.rules import class_k_defect, is_zero
from certify.conditions.verdict import (
    SAMPLED_WORDS,
    Findings,
    confirm_first,
    decide,
    equality_cases,
    finite_scale,
    violations,
)
from certify.model.features import DelayFeature, DoubleIntegralFeature, IntegralFeature, StateFeature
from certify.model.system import Model, S
from certify.numeric.compile import compile_quantities
from certify.numeric.history import (
    History,
    concat_histories,
    default_edges,
    evaluate_features,
    integral_spec,
    region_box,
    sample_histories,
)
from certify.search.engine import Minimize, falsify
from certify.search.feature_space import (
    FS_ITERATIONS,
    feature_space_text,
    guarded_search,
    has_integrals,
    merge_evidence,
    unsearched_verdict,
)
from certify.search.project import Constraint, project

__all__ = ["GRID", "LATTICE_FULL", "LATTICE_VERTICES", "BarrierBounds", "BarrierDecrease", "InteriorDraw",
           "SampledCondition", "box_lattice", "conditions", "in_box", "interior_samples", "read_states",
           "shared_interior_samples"]

#: Log-spaced distances to ``∂S`` used for near-boundary samples and limit checks.
LOG_DIST = (-8.0, 0.0)
#: counterexamples of the barrier and sliding conditions list this many values per piece
GRID = 8


# --------------------------------------------------------------------------- sampling
def _h_all(model: Model) -> dict[str, sp.Expr]:
    return {b.name: b.h for b in model.barriers}


def in_box(x: np.ndarray, box: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    return np.all((x >= box[0]) & (x <= box[1]), axis=1)


def interior_samples(
    model: Model,
    n: int,
    rng: np.random.Generator,
    *,
    near_fraction: float = 0.4,
    box: tuple[np.ndarray, np.ndarray] | None = None,
) -> History:
    """Up to ``n`` histories in ``Int(S)`` (every ``h_j > 0`` at the history), a share
    ``near_fraction`` of them at log-spaced distances ``h_j = d`` from ``∂S`` (DESIGN.md
    §1 item 9).  Fewer than ``n`` come back when the region is mostly outside ``S``."""
    return InteriorDraw(model, n, rng, near_fraction=near_fraction, box=box).samples(rng)


class InteriorDraw:
    """:func:`interior_samples` in its two stages, so a caller can look at the first before
    paying for the second: the draws kept in ``Int(S)`` (:attr:`far`, the leading rows of
    the result) and the histories moved to ``h_j = d`` (:meth:`samples`, which continues
    the same stream ``rng`` — the result is the one :func:`interior_samples` returns)."""

    def __init__(self, model: Model, n: int, rng: np.random.Generator, *, near_fraction: float = 0.4,
                 box: tuple[np.ndarray, np.ndarray] | None = None):
        self.model, self.n = model, n
        self.box = region_box(model) if box is None else box
        self.hs = _h_all(model)
        self.ev = compile_quantities({f"h[{k}]": e for k, e in self.hs.items()}, model.values,
                                     model.features.symbols())
        self.draws = sample_histories(model, max(2 * n, 8), rng, box=self.box)
        ev = self.ev
        self.vals = ev(evaluate_features(model, self.draws, ev.features)) if ev.features else {}
        self.ok = (self._inside(self.vals, self.draws.batch) if self.hs
                   else np.ones(self.draws.batch, dtype=bool))
        self.pool = self.draws[np.nonzero(self.ok)[0]] if self.ok.any() else self.draws[:0]
        self.n_near = round(near_fraction * n) if self.hs else 0
        #: the histories of ``Int(S)`` kept as drawn: the leading rows of :meth:`samples`
        self.far = self.pool[: max(n - self.n_near, 0)]
        self._samples: History | None = None

    def _inside(self, out: dict[str, np.ndarray], B: int) -> np.ndarray:
        ok = np.ones(B, dtype=bool)
        for k in self.hs:
            ok &= np.isfinite(out[f"h[{k}]"]) & (out[f"h[{k}]"] > 0)
        return ok

    def samples(self, rng: np.random.Generator) -> History:
        """:attr:`far` followed by the near-boundary histories (drawn from ``rng`` once)."""
        if self._samples is None:
            self._samples = self._with_near(rng)
        return self._samples

    def _with_near(self, rng: np.random.Generator) -> History:
        model, box, hs, pool, n_near = self.model, self.box, self.hs, self.pool, self.n_near
        parts = [self.far]
        if n_near and pool.batch:
            names = list(hs)
            src = pool[rng.integers(0, pool.batch, n_near)]
            which = rng.integers(0, len(names), n_near)
            hscale = np.array([np.median(np.abs(self.vals[f"h[{k}]"][self.ok])) for k in names])
            d = 10.0 ** rng.uniform(*LOG_DIST, n_near) * hscale[which]
            for j, name in enumerate(names):
                sel = np.nonzero(which == j)[0]
                # an h that reads no current state: moving φ(0) cannot bring it to d
                if not sel.size or not Constraint.reachable(model, [hs[name]]):
                    continue
                span = float(np.max(np.asarray(box[1]) - np.asarray(box[0])))
                pr = project(model, Constraint.build(model, [hs[name]]), src[sel], targets=d[sel, None],
                             box=box, max_step=span, tol=1e-12, max_iter=60)
                moved, conv = pr.history, pr.converged
                out = self.ev(evaluate_features(model, moved, self.ev.features))
                good = conv & self._inside(out, moved.batch) & in_box(moved.value_at(0.0), box)
                if good.any():
                    parts.append(moved[np.nonzero(good)[0]])
        parts = [p for p in parts if p.batch]
        if not parts:
            return self.draws[:0]
        return concat_histories(parts)


#: the structured histories of :func:`box_lattice`: a full 3-level lattice up to this many
#: points; beyond it the vertices (up to :data:`LATTICE_VERTICES` of them), the face centres
#: and the centre
LATTICE_FULL = 243
LATTICE_VERTICES = 256


def read_states(model: Model, symbols) -> list[int]:
    """Indices (model order) of the states the feature ``symbols`` read: the state of a point
    value, the states of an integrand."""
    index = {name: k for k, name in enumerate(model.states)}
    out: set[int] = set()
    for sym in symbols:
        feat = model.features.feature(sym)
        if isinstance(feat, StateFeature | DelayFeature):
            out.add(index[feat.state])
        elif isinstance(feat, IntegralFeature | DoubleIntegralFeature):
            q = sp.sympify(integral_spec(feat)[0]).xreplace(model.values)
            out |= {index[str(x)] for x in q.free_symbols if str(x) in index}
    return sorted(out)


def box_lattice(model: Model, states: list[int], box: tuple[np.ndarray, np.ndarray] | None = None
                ) -> tuple[History, str]:
    """Constant histories at structured points of the region box, seed-independent, and what
    they are: every point of ``{lo, centre, hi}^d`` over the ``d`` states read (the vertices,
    edge midpoints, face centres and centre) when there are at most :data:`LATTICE_FULL`;
    otherwise the vertices (all, or :data:`LATTICE_VERTICES` of them from a fixed stream),
    the ``2d`` face centres and the centre.  The other states sit at the centre.

    A violation confined to a small neighbourhood of a corner or a face of the region (e.g.
    where a bounded input's exact infimum and the dynamics are both extreme) is a thin set
    for the random sample (hit or missed by the seed) and flat for the local search away
    from it; these points put a history there on every seed."""
    lo, hi = region_box(model) if box is None else (np.asarray(box[0], float), np.asarray(box[1], float))
    mid = (lo + hi) / 2
    d = len(states)
    if d == 0:
        pts, what = mid[None, :], "the centre of the region box"
    else:
        levels = [(lo[j], mid[j], hi[j]) for j in states]
        if 3 ** d <= LATTICE_FULL:
            grid = np.array(list(itertools.product(*levels)))
            what = ("the points of {lo, centre, hi}^d of the region box (vertices, edge midpoints, "
                    "face centres, centre)")
        else:
            if 2 ** d <= LATTICE_VERTICES:
                verts = np.array(list(itertools.product(*[(a, b) for a, _, b in levels])))
                vtext = f"its {2 ** d} vertices"
            else:
                bits = np.random.default_rng(0).integers(0, 2, (LATTICE_VERTICES, d)).astype(bool)
                verts = np.where(bits, hi[states], lo[states])
                vtext = f"{LATTICE_VERTICES} of its 2^{d} vertices (a fixed choice)"
            faces = np.repeat(mid[states][None, :], 2 * d, axis=0)
            faces[np.arange(d), np.arange(d)] = lo[states]
            faces[d + np.arange(d), np.arange(d)] = hi[states]
            grid = np.concatenate([verts, faces, mid[states][None, :]])
            what = f"{vtext}, its {2 * d} face centres and its centre"
        pts = np.repeat(mid[None, :], grid.shape[0], axis=0)
        pts[:, states] = grid
        pts = np.unique(pts, axis=0)
        what += f", d = {d} state{'s' if d != 1 else ''} the margin reads"
    e = default_edges(model)
    vals = np.repeat(pts[:, :, None], e.size - 1, axis=2)
    inst = [float(t) for t in model.features.instants()]
    return History(e, vals, vals.copy(), {t: pts.copy() for t in inst}), what


#: :func:`shared_interior_samples` results per (model, seed, n) — see there.
_SHARED: dict[tuple[int, int, int], tuple[weakref.ref, History]] = {}


def shared_interior_samples(model: Model, n: int, seed: int) -> History:
    """:func:`interior_samples` from one stream per ``(seed, n)``, computed once per model.

    Every ``mcbf.bounds[k]`` has the same domain ``Int(S)`` (DESIGN.md §1 item 9), so they
    are checked on the same ``n`` samples of it instead of drawing (and projecting to
    ``h_j = d``) ``n`` fresh ones each.  (``mcbf.decrease[k]`` keeps its own stream: its
    samples are then projected onto its own ``{L_gB1 = 0}``.)  Each condition still sees
    ``n`` histories of its domain (the evidence it states); the stream is
    ``CheckSettings(seed).rng("Int(S)")``, so the samples do not depend on which conditions
    run or in which order.  Callers must not modify the returned batch (projections and
    searches build new ones).
    """
    key = (id(model), int(seed), int(n))
    hit = _SHARED.get(key)
    if hit is not None and hit[0]() is model:
        return hit[1]
    hist = interior_samples(model, n, CheckSettings(seed=int(seed)).rng("Int(S)"))
    _SHARED[key] = (weakref.ref(model), hist)
    return hist


# --------------------------------------------------------------------------- base
class SampledCondition(MarginCondition):
    """A margin condition (:class:`~certify.conditions.base.MarginCondition`) decided by
    sampling its domain, adversarial search and re-evaluation.

    Subclasses implement the protocol's hooks: :meth:`domain_samples` (histories of the
    domain, already on any constraint set), :meth:`margin` (``+inf`` where the condition
    holds by an argument, NaN where undefined) and :meth:`margin_expr` for re-evaluation;
    :mod:`certify.search.fuzz` drives the same :meth:`prepare` + :meth:`margin` pair.
    """

    model: Model

    search_hold_current: bool = False
    empty_message: str = "no histories of the domain were found in the region"

    # -- the decision ---------------------------------------------------------
    def _normalised(self, nodes: int) -> Callable[[History], np.ndarray]:
        def fn(h: History) -> np.ndarray:
            m, s = self.margin(h, nodes=nodes)
            with np.errstate(all="ignore"):
                return m / (1.0 + np.abs(s))
        return fn

    def _domain(self, settings: CheckSettings, rng: np.random.Generator) -> History:
        """The samples :meth:`check` decides on (default: :meth:`domain_samples`)."""
        return self.domain_samples(settings.samples, rng)

    def check(self, settings: CheckSettings) -> ConditionResult:
        rng = settings.rng(self.id)
        return self.check_samples(self._domain(settings, rng), settings, rng)

    def check_samples(self, hist: History, settings: CheckSettings, rng: np.random.Generator
                      ) -> ConditionResult:
        """The decision on the domain samples ``hist``: margins, local search from the worst
        of them (continuing ``rng``), the feature-space search, re-evaluation."""
        if hist.batch == 0:
            return self._result("inconclusive", 0, None, self.empty_message)
        m, s = self.margin(hist, nodes=settings.nodes)
        searched = 0
        if settings.search and hist.batch and relative_violation(
                np.where(np.isnan(m), 0.0, m), np.where(np.isfinite(s), s, 0.0), settings).any():
            # a sampled violation that re-evaluates settles it: the search could only find
            # a worse one (the message says no search ran)
            res = self.decide(hist, m, s, settings, 0)
            if res.status == "falsified":
                return replace(res, message=res.message + "; a sampled history, so no local search ran")
        if settings.search and hist.batch:
            norm = np.where(np.isnan(m), np.inf, m / (1.0 + np.abs(s)))
            order = np.argsort(norm, kind="stable")[: settings.search_starts]
            order = order[np.isfinite(norm[order])]
            if order.size:
                best, _ = falsify(self._normalised(settings.nodes), hist[order],
                                  Minimize(self.model, self.box, hold_current=self.search_hold_current),
                                  iterations=settings.search_iterations, rng=rng)
                bm, bs = self.margin(best, nodes=settings.nodes)
                searched = best.batch
                hist = concat_histories([hist, best])
                m, s = np.concatenate([m, bm]), np.concatenate([s, bs])
        fs, fs_found = None, 0
        if settings.search and hist.batch:
            extra, fs = self.feature_space_candidates(settings)
            if extra is not None and extra.batch:
                em, es = self.margin(extra, nodes=settings.nodes)
                fs_found = extra.batch
                searched += extra.batch
                hist = concat_histories([hist, extra])
                m, s = np.concatenate([m, em]), np.concatenate([s, es])
        # the message says what the feature-space search covered (θ resolution included): a
        # window narrower than its cells is not searched, and a pass must not read as if it were
        res = self.decide(hist, m, s, settings, searched, fs_found=fs_found,
                          search_text=feature_space_text(fs) if fs is not None else "")
        if fs is None:
            return res
        status, message = unsearched_verdict(res.status, res.message, fs)
        return replace(res, status=status, message=message,
                       evidence={**res.evidence, "feature_space": fs, "feature_space_candidates": fs_found})

    def feature_space_candidates(self, settings: CheckSettings) -> tuple[History | None, dict | None]:
        """Histories from the search over the achievable feature set, already in the domain,
        and the search's evidence (default: no search; a condition whose margin is a function
        of features overrides it)."""
        return None, None

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        return region_box(self.model)

    def decide(self, hist: History, m: np.ndarray, s: np.ndarray, settings: CheckSettings,
               searched: int, *, fs_found: int = 0, search_text: str = "") -> ConditionResult:
        """The verdict of :mod:`certify.conditions.verdict` on the margins of ``hist``.

        ``+inf`` is a margin that holds by an argument (outside the domain, or off the set
        the condition bites on); ``−inf`` with a non-finite scale is undefined, like NaN.
        ``searched``: the trailing rows of ``hist`` that are search results, of which the last
        ``fs_found`` came from the feature-space search; ``search_text`` says what that search
        covered (:func:`~certify.search.feature_space.feature_space_text`).
        """
        total = hist.batch
        nan = np.isnan(m) | (np.isinf(m) & (m < 0) & ~np.isfinite(s))
        bad = violations(np.where(nan, 0.0, m), s, settings)
        evidence: dict = {"samples": total - searched, "search_results": searched}
        n_bad = int(bad.sum())
        if n_bad:
            with np.errstate(all="ignore"):
                norm = np.where(bad, m / (1.0 + np.abs(finite_scale(s))), np.inf)
            order = [int(i) for i in np.argsort(norm, kind="stable")[:min(5, n_bad)]]
            res, _ = confirm_first(order, lambda i: (self.confirm(hist[i], settings, float(m[i])), ""))
            if res is not None:
                return res
        worst = _finite_min(m)
        where, at = "", None
        if worst is not None:
            at = hist.value_at(0.0)[int(np.nanargmin(np.where(np.isfinite(m), m, np.inf)))]
            where = f" at φ(0) = {np.array2string(at, precision=4)}"
        local = searched - fs_found
        found = (f", {local} local searches and {fs_found} feature-space candidate"
                 f"{'s' if fs_found != 1 else ''}" if fs_found else f" and {local} local searches")
        passed = (f"no violation in {total - searched} samples{found}{search_text}; "
                  + ("margin +inf on every sample (holds by the argument stated)" if worst is None
                     else f"worst margin {worst:.6g}{where}"))
        status, message = decide(
            Findings(total, int(nan.sum()), n_bad, (), int(equality_cases(m, s, settings).sum())),
            SAMPLED_WORDS, passed=passed, empty=self.empty_message)
        if status == "passed" and at is not None:
            evidence["worst_current_state"] = at.tolist()
        return self._result(status, total, float(np.min(m[bad])) if n_bad else worst, message, evidence)

    def confirm(self, h: History, settings: CheckSettings, found: float) -> ConditionResult | None:
        mexpr, sexpr = self.margin_expr()
        variables = ()
        if self.constraint_exprs:
            used = set().union(*(self.model.numeric(c).free_symbols for c in self.constraint_exprs))
            variables = tuple(v for v in self.model.state_symbols if v in used)
        r = reevaluate_on_set(self.model, mexpr, sexpr, h, settings, self.constraint_exprs, variables)
        if not r.violated:
            return None
        ce = history_counterexample(self.model, r.history, found, r.hp_margin, r.features,
                                    {"detail": r.detail, "fine_margin": r.fine_margin,
                                     "tolerance": r.tolerance, **self.extra_info(r.history)}, per_piece=GRID)
        return self._result("falsified", 1, r.hp_margin,
                            f"violated: margin {r.hp_margin:.6g} < −{r.tolerance:.3g} at "
                            f"φ(0) = {np.array2string(r.history.value_at(0.0)[0], precision=6)}; "
                            + r.detail, {"violation": True}, ce)

    def extra_info(self, h: History) -> dict:
        return {}

    def _result(self, status, samples, worst, message, evidence=None, ce=None) -> ConditionResult:
        return ConditionResult(id=self.id, kind=self.kind, ref=self.ref, subject=self.subject,
                               status=status, samples=int(samples), worst_margin=worst,
                               message=message, counterexample=ce, evidence=evidence or {},
                               subject_kind=self.subject_kind)


def _finite_min(m: np.ndarray) -> float | None:
    f = m[np.isfinite(m)]
    return float(f.min()) if f.size else None


# --------------------------------------------------------------------------- conditions
def _numeric_zero(model: Model, M: sp.ImmutableMatrix) -> bool:
    return all(is_zero(model, e) for e in M)  # random points first, simplify only if needed


class _BarrierCondition(SampledCondition):
    subject_kind = "barrier"

    def __init__(self, model: Model, name: str):
        super().__init__(model, name)
        self.terms = model.derived.barriers[name]
        self.others = _h_all(model)

    def margin_expr(self) -> tuple[sp.Expr, sp.Expr]:
        return self._m, self._s

    def _evaluate(self, hist: History, nodes: int) -> tuple[dict, np.ndarray, np.ndarray]:
        """The compiled margin terms on ``hist``: (all outputs, margin, scale)."""
        out = self.ev(evaluate_features(self.model, hist, self.ev.features, nodes=nodes))
        B = hist.batch
        m = np.broadcast_to(out["m"], (B,)).astype(float)
        s = np.broadcast_to(out["s"], (B,)).astype(float)
        return out, m, s

    def _interior_mask(self, out: dict, B: int) -> np.ndarray:
        ok = np.ones(B, dtype=bool)
        for k in self.others:
            h = np.broadcast_to(out[f"h[{k}]"], (B,))
            ok &= np.isfinite(h) & (h > 0)
        return ok


class BarrierDecrease(_BarrierCondition):
    """``mcbf.decrease[k]``: Def. 6(ii), eq. (8), non-strict with tolerance (DESIGN.md §1 item 11)."""

    kind = "mcbf.decrease"
    ref = catalogue.ref(kind)
    #: Gauss–Newton budget of the projection onto ``{L_gB1 = 0}`` (a row that converges does
    #: so quadratically in a few steps; the rest drift for the whole budget — 300 steps cost
    #: 6× as much on the robots and converged no more histories)
    PROJECTION_STEPS = 50
    #: with ``U_i = R^m``, histories of Int(S) projected onto ``{L_gB1 = 0}`` first, drawn from a
    #: copy of the condition's stream.  When none reaches the set, the exact emptiness argument
    #: runs before the sample is drawn; if it proves the set empty the condition is proved and
    #: the sample is never built.  Otherwise (the probe reached the set, or no proof) the whole
    #: sample is drawn and projected as without the probe, so such a condition gets the same
    #: samples and the same document; the probe costs ≈ 5 % of the check once more.
    PROBE = 1000
    #: ``(histories kept, what they are)`` of :func:`box_lattice` in the last check (None before
    #: the sample is drawn)
    _lattice_used: tuple[int, str] | None = None
    _lattice_what: str = ""

    def __init__(self, model: Model, name: str):
        super().__init__(model, name)
        t = self.terms
        sub = model.subsystem(t.subsystem)
        self.bounds = sub.input_bounds
        self.unbounded_bite = (sub.m > 0 and self.bounds is None and not _numeric_zero(model, t.LgB1))
        base = t.rhs - t.LfB1 - t.DB2
        if self.bounds is not None and sub.m:
            inf_u = sum((sp.Min(t.LgB1[0, r] * lo, t.LgB1[0, r] * hi)
                         for r, (lo, hi) in enumerate(self.bounds)), sp.Integer(0))
            self._m = base - inf_u
            self._s = t.scale + sp.Abs(inf_u)
        else:
            self._m, self._s = base, t.scale
        if self.unbounded_bite:
            self.constraint_exprs = tuple(t.LgB1)
            self._constraint = Constraint.build(model, list(t.LgB1))
            self.search_hold_current = True
        exprs = {"m": self._m, "s": self._s, **{f"h[{k}]": e for k, e in self.others.items()}}
        if sub.m:
            exprs["A"] = t.LgB1
        self.ev = compile_quantities(exprs, model.values, model.features.symbols())

    def margin(self, hist: History, *, nodes: int = 6) -> tuple[np.ndarray, np.ndarray]:
        out, m, s = self._evaluate(hist, nodes)
        B = hist.batch
        inside = self._interior_mask(out, B)
        m = np.where(inside, m, np.inf)  # outside Int(S): not in the domain
        if self.unbounded_bite:
            if B == 0:  # an empty batch (an empty domain): nothing to reshape
                return np.zeros(0), np.zeros(0)
            A = out["A"].reshape(B, -1)
            with np.errstate(all="ignore"):
                on_set = np.linalg.norm(A, axis=1) <= 1e-10 * (1.0 + np.abs(s))
            m = np.where(on_set, m, np.inf)  # inf_u = −∞ off {L_gB1 = 0}: holds there
        return m, s

    def prepare(self, hist: History) -> History:
        if not self.unbounded_bite:
            return hist
        # clipped to the region: only histories in the region are kept anyway, and without the
        # box Gauss–Newton chases L_gB1 → 0 at infinity (B = 1/h) for hundreds of steps
        box = self.box
        span = float(np.max(box[1] - box[0]))
        p = project(self.model, self._constraint, hist, box=box, max_step=span,
                    max_iter=self.PROJECTION_STEPS)
        return p.history[np.nonzero(p.converged)[0]] if p.converged.any() else hist[:0]

    def domain_samples(self, n: int, rng: np.random.Generator) -> History:
        return self._onto_set(interior_samples(self.model, n, rng))

    def _domain(self, settings: CheckSettings, rng: np.random.Generator) -> History:
        """The random sample (:meth:`domain_samples`, the stream ``rng``) followed by the
        structured histories of :func:`box_lattice` in the domain (moved onto ``{L_gB1 = 0}``
        like the samples when ``U_i = R^m``): seed-independent, drawn from no stream, so the
        random part is the one drawn without them.  (The input box needs no such points: its
        infimum in (8) is exact, ``Σ_r min(A_r lo_r, A_r hi_r)``.)"""
        hist = self.domain_samples(settings.samples, rng)
        lat = self._lattice()
        self._lattice_used = (lat.batch, self._lattice_what)
        if not lat.batch:
            return hist
        return concat_histories([hist, lat]) if hist.batch else lat

    def _lattice(self) -> History:
        """:func:`box_lattice` over the states (8) reads, kept in the domain."""
        lat, self._lattice_what = box_lattice(self.model, read_states(self.model, self.ev.features), self.box)
        if self.unbounded_bite:
            return self._onto_set(lat)
        out = self.ev(evaluate_features(self.model, lat, self.ev.features))
        keep = self._interior_mask(out, lat.batch)
        return lat[np.nonzero(keep)[0]] if keep.any() else lat[:0]

    def _onto_set(self, hist: History) -> History:
        if self.unbounded_bite and hist.batch:
            hist = self.prepare(hist)
            # projection may leave Int(S) or the region; keep only the domain
            out = self.ev(evaluate_features(self.model, hist, self.ev.features))
            keep = self._interior_mask(out, hist.batch) & in_box(hist.value_at(0.0), self.box)
            hist = hist[np.nonzero(keep)[0]] if keep.any() else hist[:0]
        return hist

    def feature_space_candidates(self, settings: CheckSettings) -> tuple[History | None, dict | None]:
        """The margin of (8) searched over the achievable feature set, on every branch of
        ``{L_gB1 = 0}`` and inside Int(S) (:func:`certify.search.feature_space.guarded_search`),
        then moved onto the set and filtered to the domain as sampled histories are."""
        hist, ev = guarded_search(
            self.model, self._m, self._s, settings.rng(self.id + "/feature-space"),
            constraint=self.constraint_exprs if self.unbounded_bite else (),
            positive=tuple(self.others.values()), starts=settings.search_starts,
            iterations=min(FS_ITERATIONS, settings.search_iterations))
        return (None if hist is None else self._onto_set(hist)), ev

    @property
    def empty_message(self) -> str:  # type: ignore[override]
        if self.unbounded_bite:
            return ("no history of Int(S) in the region with L_gB1 = 0 was found by projection "
                    f"(≤ {self.PROJECTION_STEPS} Gauss–Newton steps from each sample); "
                    "the set may be empty (then (8) holds trivially with U_i = R^m), but the "
                    "search cannot show it")
        return "no history of Int(S) was found in the region"

    def _noted(self, res: ConditionResult) -> ConditionResult:
        note = (" (U_i = R^m: checked on {L_gB1 = 0}, reached by projection; elsewhere "
                "inf_u = −∞)" if self.unbounded_bite else
                " (exact infimum over the input box)" if self.bounds is not None else "")
        used = self._lattice_used
        ev = res.evidence
        if used is not None and res.status != "falsified":
            kept, what = used
            where = "moved onto {L_gB1 = 0} and " if self.unbounded_bite else ""
            note += (f"; the samples include {kept} constant histories at {what} ({where}kept in Int(S)), "
                     "the same on every seed")
            ev = {**ev, "structured_samples": {"histories": kept, "points": what}}
        return replace(res, message=res.message + note, evidence=ev)

    def check(self, settings: CheckSettings) -> ConditionResult:
        """Eq. (8) on the samples; with ``U_i = R^m`` the probe schedule of :attr:`PROBE`."""
        self._lattice_used = None  # set by _domain when the sample is drawn
        if not self.unbounded_bite:
            return self._noted(super().check(settings))
        rng = settings.rng(self.id)
        # the probe draws its own histories from a copy of the stream: without a proof the
        # check below runs on the stream untouched, exactly as without the probe
        proof = None
        if settings.samples > self.PROBE:
            probe = InteriorDraw(self.model, self.PROBE, copy.deepcopy(rng), near_fraction=0.0).far
            if probe.batch == self.PROBE and not self._onto_set(probe).batch:
                proof = self._emptiness()
                if proof.proof.holds:
                    return self._prove_empty(self._probe_result(settings), proof)
        res = self._noted(self.check_samples(self._domain(settings, rng), settings, rng))
        if res.status == "inconclusive" and res.samples == 0:
            return self._prove_empty(res, proof if proof is not None else self._emptiness())
        return res

    def histogram_note(self, result: ConditionResult) -> str | None:
        """Why the report draws no histogram of (8) when the check proved its domain empty."""
        if self.unbounded_bite and result.status == "proved" and "proof" in result.evidence:
            return ("its domain {L_gB1 = 0} ∩ Int(S) ∩ region is empty (proved by the interval cover "
                    "of the check): no history to draw")
        return None

    def _probe_result(self, settings: CheckSettings) -> ConditionResult:
        """What sampling saw when the probe alone ran: :attr:`PROBE` histories of Int(S) projected,
        none on the set; the sample itself not drawn."""
        return self._noted(self._result("inconclusive", 0, None, (
            f"a probe of {self.PROBE} histories drawn in Int(S) (from a copy of the condition's stream) "
            f"was projected onto {{L_gB1 = 0}} (≤ {self.PROJECTION_STEPS} Gauss–Newton steps each) and "
            f"none reached it; the sample of {settings.samples} histories was neither drawn nor "
            "projected, since the exact argument settles (8)"),
            {"projection": {"histories_projected": self.PROBE, "reached_set": 0,
                            "steps_each": self.PROJECTION_STEPS, "sample_not_drawn": settings.samples}}))

    def _emptiness(self) -> _Emptiness:
        """The exact argument that ``{L_gB1 = 0} ∩ Int(S) ∩ region = ∅`` (module docstring),
        with the claim re-verified by ``certify verify``'s own per-claim check."""
        # the provers load flint: only when sampling found the set empty
        from certify.prove.emptiness import prove_barrier_decrease

        proof = attempt(self.model, lambda: prove_barrier_decrease(self.model, self.subject))
        cover = {}
        if proof.proved:
            st = proof.claim.certificate["cover"]["stats"] if proof.claim.certificate else {}
            cover = {"leaves_certified": st.get("leaves_certified"),
                     "leaves_outside": st.get("leaves_outside"),
                     "boxes_processed": st.get("boxes_processed")}
        return _Emptiness(proof, cover)

    def _prove_empty(self, res: ConditionResult, emptiness: _Emptiness) -> ConditionResult:
        """Sampling found ``{L_gB1 = 0} ∩ Int(S)`` empty: ``res`` with the exact argument's outcome."""
        proof, cover = emptiness.proof, emptiness.cover
        claim, why = proof.claim, proof.why
        if not proof.proved:
            reason = claim.reason if claim is not None else why
            ev = {**res.evidence, "emptiness_proof": {"verdict": "not_proved", "reason": reason}}
            return replace(res, evidence=ev, message=res.message + "; the exact emptiness argument "
                           f"did not succeed: {reason}")
        if not proof.reverified:
            ev = {**res.evidence, "emptiness_proof": {"verdict": "proved", "reverified": False,
                                                      "verify": why, **cover}}
            return replace(res, evidence=ev, message=res.message + "; an emptiness cover was built "
                           f"but did NOT re-verify ({why}), so it is ignored")
        pev = proof_evidence(proof, cover=cover)
        n = (cover["leaves_certified"] or 0) + (cover["leaves_outside"] or 0)
        return replace(res, status="proved", evidence={**res.evidence, "proof": pev}, message=(
            "proved: (8) holds trivially with U_i = R^m because {L_gB1 = 0} ∩ Int(S) ∩ region = ∅ "
            f"— an arb interval cover ({n} leaves, {cover['boxes_processed']} boxes) shows "
            f"Σ_j N_j² > 0 for the numerators N_j of L_gB1 on the region box where "
            f"h_{self.subject} ≥ 0, re-verified in this run by certify verify's check ({why}); "
            f"sampling: {res.message}"))


@dataclass(frozen=True)
class _Emptiness:
    """The outcome of :meth:`BarrierDecrease._emptiness`, computed at most once per check."""

    proof: InProcessProof
    cover: dict  # the cover's size


class BarrierBounds(_BarrierCondition):
    """``mcbf.bounds[k]``: Def. 6(i), ``α_1(h) ≤ 1/B ≤ α_2(h)`` on ``Int(S)``.

    Without α's: ``B > 0`` on ``Int(S)`` (margin ``B``; ``B = 0`` is a violation since
    ``1/B`` is undefined) and ``1/B → 0`` at ``∂S_k``, checked along sequences
    ``h_k = 10^{-1}, …, 10^{-10}`` approaching the boundary from sampled histories.
    """

    kind = "mcbf.bounds"
    ref = catalogue.ref(kind)

    def __init__(self, model: Model, name: str):
        super().__init__(model, name)
        bar = model.barrier(name)
        t = self.terms
        self.given = bar.alpha1 is not None or bar.alpha2 is not None
        if self.given:
            inv = 1 / t.B
            parts, scale = [], sp.Abs(inv)
            if bar.alpha1 is not None:
                a1 = bar.alpha1.xreplace({S: t.h})
                parts.append(inv - a1)
                scale += sp.Abs(a1)
            if bar.alpha2 is not None:
                a2 = bar.alpha2.xreplace({S: t.h})
                parts.append(a2 - inv)
                scale += sp.Abs(a2)
            self._m = sp.Min(*parts) if len(parts) > 1 else parts[0]
            self._s = scale
            self._parts = tuple(parts)
        else:
            self._m, self._s = t.B, sp.Abs(t.B)
            self._parts = (t.B,)
        exprs = {"m": self._m, "s": self._s, "B": t.B, "h": t.h,
                 **{f"h[{k}]": e for k, e in self.others.items()}}
        self.ev = compile_quantities(exprs, model.values, model.features.symbols())

    def margin(self, hist: History, *, nodes: int = 6) -> tuple[np.ndarray, np.ndarray]:
        out, m, s = self._evaluate(hist, nodes)
        B = hist.batch
        if not self.given:
            # B > 0 is strict: B = 0 exactly is a violation (1/B undefined), shown as −0 → −tiny.
            m = np.where(m == 0.0, -np.inf, m)
            s = np.where(m == -np.inf, 0.0, s)
        return np.where(self._interior_mask(out, B), m, np.inf), s

    def _domain(self, settings: CheckSettings, rng: np.random.Generator) -> History:
        return shared_interior_samples(self.model, settings.samples, settings.seed)

    def feature_space_candidates(self, settings: CheckSettings) -> tuple[History | None, dict | None]:
        """Each bound of Def. 6(i) searched on its own over the achievable feature set inside
        Int(S): the point value ``h`` and the integrals of ``B2`` are independent, so a
        violation can sit in a corner of the feature box; searching ``min`` of the two bounds
        instead is drawn to wherever the *other* bound is tight (e.g. ``1/B = h`` at ``B2 = 0``)."""
        found, evidence = [], []
        rng = settings.rng(self.id + "/feature-space")
        for part in self._parts:
            if not has_integrals(self.model, part):
                continue
            hist, ev = guarded_search(self.model, part, self._s, rng, positive=tuple(self.others.values()),
                                      starts=settings.search_starts,
                                      iterations=min(FS_ITERATIONS, settings.search_iterations))
            evidence.append(ev)
            if hist is not None and hist.batch:
                found.append(hist)
        if not evidence:
            return None, None
        return (concat_histories(found) if found else None), merge_evidence(evidence)

    def domain_samples(self, n: int, rng: np.random.Generator) -> History:
        return interior_samples(self.model, n, rng)

    def check(self, settings: CheckSettings) -> ConditionResult:
        bar = self.model.barrier(self.subject)
        for name, alpha in (("α1", bar.alpha1), ("α2", bar.alpha2)):
            why = None if alpha is None else class_k_defect(self.model, alpha, name)
            if why is not None:  # Def. 6(i) with these α's is false as stated
                return self._result("falsified", 0, None, f"falsified: the given {why}; Def. 6(i) asks for "
                                    "α1, α2 of class K", {"violation": why})
        res = super().check(settings)
        if self.given or res.status != "passed":
            return res
        return self._limit(settings, res)

    def _limit(self, settings: CheckSettings, res: ConditionResult) -> ConditionResult:
        """``1/B → 0`` at ``∂S_k`` along ``h_k = 10^{-j}``, ``j = 1..10``, from a few starts."""
        rng = settings.rng(self.id + "/limit")
        starts = interior_samples(self.model, 32, rng, near_fraction=0.0)
        d = 10.0 ** -np.arange(1, 11)
        ratios, finals = [], []
        h_expr = self.terms.h
        if not Constraint.reachable(self.model, [h_expr]):
            starts = starts[:0]  # moving φ(0) cannot bring such an h to d: inconclusive below
        for i in range(min(starts.batch, 8)):
            seq = starts[np.full(d.size, i)]
            pr = project(self.model, Constraint.build(self.model, [h_expr]), seq, targets=d[:, None],
                         max_step=1.0, tol=1e-12, max_iter=60)
            moved, conv = pr.history, pr.converged
            if not conv.all():
                continue
            out = self.ev(evaluate_features(self.model, moved, self.ev.features))
            with np.errstate(all="ignore"):
                inv = 1.0 / out["B"]
            if not np.all(np.isfinite(inv)):
                continue
            ratios.append(abs(inv[-1]) / max(abs(inv[0]), 1e-300))
            finals.append((float(inv[-1]), float(inv[-2]), moved[d.size - 1]))
        if not ratios:
            return replace(res, **{"status": "inconclusive",
                                      "message": res.message + "; could not approach ∂S to check "
                                      "1/B → 0 (projection onto h = d failed)"})
        worst = int(np.argmax(ratios))
        r = ratios[worst]
        inv_last, inv_prev, hlast = finals[worst]
        if r <= 0.1 and all(abs(f[0]) <= abs(f[1]) for f in finals):
            return replace(res, **{"message": res.message
                                      + f"; 1/B → 0 at ∂S: |1/B| shrinks by ≥ {1 / r:.3g}× from "
                                      "h = 1e-1 to h = 1e-10 on every sequence tried"})
        stalled = abs(inv_last - inv_prev) <= 1e-3 * abs(inv_last)
        if stalled and r > 0.5:
            ce = history_counterexample(self.model, hlast, -abs(inv_last), -abs(inv_last), {},
                                        {"h": 1e-10, "inv_B": inv_last,
                                         "detail": "1/B stays away from 0 as h → 0 (limit failure)"},
                                        per_piece=GRID)
            return self._result("falsified", res.samples, -abs(inv_last),
                                f"1/B does not tend to 0 at ∂S: 1/B = {inv_last:.6g} at h = 1e-10 "
                                f"and {inv_prev:.6g} at h = 1e-9 (Def. 6(i) needs 1/B ≤ α_2(h) → 0)",
                                {"violation": True}, ce)
        return replace(res, **{"status": "inconclusive",
                                  "message": res.message + f"; 1/B decays only by {1 / r:.3g}× "
                                  "from h = 1e-1 to 1e-10: cannot decide whether 1/B → 0"})


def factories(model: Model) -> list[tuple[str, Callable[[], Condition]]]:
    """``(id, build)`` of ``mcbf.bounds[k]`` and ``mcbf.decrease[k]`` for every barrier, in model
    order, without building them."""
    return [(f"{cls.kind}[{bar.name}]", partial(cls, model, bar.name))
            for bar in model.barriers for cls in (BarrierBounds, BarrierDecrease)]


def conditions(model: Model) -> list[Condition]:
    """``mcbf.bounds[k]`` and ``mcbf.decrease[k]`` for every barrier, in model order."""
    return [build() for _, build in factories(model)]
