"""Lyapunov-side conditions: ``mclf.bounds[i]`` (Def. 4(i)), ``mclf.decrease[i]`` (Def. 4(ii),
eq. (5)) and ``dscp[i]`` (Def. 5).

Every margin is built from the derived terms of :mod:`certify.model.calculus`
(``a_i``, ``b_i = L_{g_i}V_i1``, ``scale``) and compiled once with
:func:`~certify.numeric.compile.compile_quantities`; nothing is re-derived here.

Strict inequalities (DESIGN.md §1 item 11).  Eq. (5) and Def. 5 are strict, but a PC
history that is nonzero only on a null set away from the feature instants has every
feature zero, so ``<`` would fail trivially; the comparison theorems need only ``≤``.
Every check below therefore tests the non-strict form and counts a sample as violated
only when ``margin < −(abs_tol + rel_tol·scale)`` with ``scale = |L_fV1| + |D⁺V2| +
ρ(V) + Σγ(V_j)`` (plus ``Σ_k ū_k |b_ik|`` with bounded inputs).  Equality within that
tolerance on a nonzero history is reported as a note, never as a failure.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial

import mpmath
import numpy as np
import sympy as sp

from certify.conditions import catalogue
from certify.conditions.asymptotics import dscp_family, ray_limit
from certify.conditions.base import (
    CheckSettings,
    Condition,
    ConditionResult,
    MarginCondition,
    history_counterexample,
    relative_violation,
)
from certify.conditions.bounds_search import bounds_candidates, domain_text, shell_box
from certify.conditions.reeval import history_features_mp, reevaluate, reevaluate_on_set
from certify.conditions.rules import (
    BOUNDS_RAYS,
    BOUNDS_SHELLS,
    BOUNDS_SPHERES,
    DSCP_DELTAS,
    DSCP_RATE,
    bounds_check_scale,
    bounds_checks,
    bounds_equilibrium_fails,
    bounds_radial_growth,
    bounds_sphere_points,
    bounds_strata,
    class_k_defect,
    decrease_falsified_text,
    deviation_norm,
    dscp_curve_text,
    dscp_effort,
    dscp_samples_per_shell,
    dscp_surrogate,
    dscp_verdict,
    fmt,
    is_zero,
    relative_margin,
    where_text,
)
from certify.conditions.verdict import (
    LYAPUNOV_WORDS,
    Findings,
    confirm_first,
    decide,
    equality_cases,
    violations,
)
from certify.model.system import Model, S, Subsystem
from certify.numeric.compile import compile_quantities
from certify.numeric.history import (
    History,
    default_edges,
    evaluate_features,
    region_box,
    sample_histories,
    scaled_about,
)
from certify.search.engine import Engine, Evolution, Minimize, falsify
from certify.search.feature_space import (
    FS_ITERATIONS,
    feature_space_text,
    guarded_search,
    unsearched_verdict,
)
from certify.search.project import Constraint, project

__all__ = ["BoundsCondition", "DSCPCondition", "DecreaseCondition", "conditions"]


def factories(model: Model) -> list[tuple[str, Callable[[], Condition]]]:
    """``(id, build)`` of ``mclf.bounds``, ``mclf.decrease`` and ``dscp`` for every subsystem with a
    ``[[lyapunov]]``, without building them (a worker builds only the conditions it checks)."""
    return [(f"{cls.kind}[{ly.subsystem}]", partial(cls, model, ly.subsystem))
            for ly in model.lyapunov for cls in (BoundsCondition, DecreaseCondition, DSCPCondition)]


def conditions(model: Model) -> list[Condition]:
    """``mclf.bounds``, ``mclf.decrease`` and ``dscp`` for every subsystem with a ``[[lyapunov]]``."""
    return [build() for _, build in factories(model)]


# --------------------------------------------------------------------------- helpers
def _deviation_norm(model: Model, hist: History, states: tuple[str, ...], center: np.ndarray) -> np.ndarray:
    """``sup_θ |φ_S(θ) − x*_S|`` over the given states (:func:`deviation_norm`)."""
    return deviation_norm(hist, [model.states.index(s) for s in states], center)


def _equilibrium(model: Model) -> np.ndarray:
    return np.array([float(model.numeric(e)) for sub in model.subsystems for e in sub.equilibrium])


def _with_instant_points(model: Model, hist: History) -> History:
    """Give every history explicit point values at all feature instants (so search can move them)."""
    pts = dict(hist.points)
    for t in model.features.instants():
        t = float(t)
        if not any(abs(k - t) <= 1e-12 for k in pts):
            pts[t] = hist.value_at(t).copy()
    return History(hist.edges, hist.left, hist.right, pts)


def _same(a: History, b: History) -> bool:
    """Two single histories are the same (pieces and point values)."""
    return (np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
            and a.points.keys() == b.points.keys()
            and all(np.array_equal(a.points[t], b.points[t]) for t in a.points))


@dataclass(frozen=True)
class _Candidate:
    hist: History
    margin: float
    source: str = ""  # what found it, when not the samples or the history search


class _LyapunovCondition(MarginCondition):
    subject_kind = "subsystem"

    def __init__(self, model: Model, subsystem: str):
        super().__init__(model, subsystem)
        self.sub: Subsystem = model.subsystem(subsystem)
        self.terms = model.derived.lyapunov[subsystem]
        self.x_star = _equilibrium(model)
        own = [model.states.index(s) for s in self.sub.states]
        self.out_idx = [model.states.index(s) for s in self.sub.output]
        self.own_idx = own

    def _result(self, status, samples, worst, message, cex=None, evidence=None) -> ConditionResult:
        return ConditionResult(self.id, self.kind, self.ref, self.subject, status, int(samples),
                               None if worst is None else float(worst), message, cex, evidence or {})

    def in_domain(self, hist: History) -> np.ndarray:
        """Domain of (5): ``φ_i ≠ x_i*`` in the output coordinates (on the whole history)."""
        return _deviation_norm(self.model, hist, self.sub.output, self.x_star[self.out_idx]) > 0


# --------------------------------------------------------------------------- decrease
class DecreaseCondition(_LyapunovCondition):
    """Def. 4(ii), eq. (5): ``inf_{u∈U_i} {a_i(φ) + b_i(φ) u} < 0`` for nonzero histories.

    ``a_i = L_fV_i1 + D⁺V_i2 + ρ_i(V_i) − Σ_j γ_ij(V_j)`` (Thm. 1; DESIGN.md correction 2:
    the sum runs over all ``j``).  Margin ``m = −(a_i + inf_u b_i u)``:

    * unbounded inputs: ``inf = −∞`` unless ``b_i = 0``, so ``m = −a_i`` on ``{b_i = 0}`` —
      samples are projected there (:func:`certify.search.project.project`);
    * input box ``[lo_k, hi_k]``: exact support function ``inf_u b u = Σ_k min(lo_k b_k, hi_k b_k)``
      (for a symmetric box ``−Σ_k ū_k |b_k|``);
    * no input, or ``b_i ≡ 0``: ``m = −a_i`` on every history.
    """

    kind = "mclf.decrease"
    ref = catalogue.ref(kind)

    def __init__(self, model: Model, subsystem: str):
        super().__init__(model, subsystem)
        lt = self.terms
        b = [lt.LgV1[0, k] for k in range(lt.LgV1.shape[1])]
        nz = [k for k, bk in enumerate(b) if not is_zero(model, bk)]
        bounds = self.sub.input_bounds
        support = sp.Integer(0)
        extra_scale = sp.Integer(0)
        self.constraint_exprs: tuple[sp.Expr, ...] = ()
        if nz and bounds is None:
            self.constraint_exprs = tuple(b[k] for k in nz)
            self.domain = "{b_i = 0} (unbounded inputs: elsewhere inf_u = −∞)"
        elif nz:
            for k in nz:
                lo, hi = bounds[k]
                support += sp.Min(lo * b[k], hi * b[k])
                extra_scale += sp.Max(sp.Abs(lo), sp.Abs(hi)) * sp.Abs(b[k])
            self.domain = "nonzero histories, inf over the input box (exact support function)"
        else:
            self.domain = "nonzero histories (b_i ≡ 0: no input acts on V_i1)"
        self.m_expr = -(lt.a + support)
        self.scale_expr = lt.scale + extra_scale
        self.ev = compile_quantities({"m": self.m_expr, "scale": self.scale_expr}, model.values,
                                     model.features.symbols())
        #: why {b_i = 0} cannot be reached by moving φ(0) (b_i reads no current state), or None
        self.unreachable: str | None = None
        if self.constraint_exprs and not Constraint.reachable(model, self.constraint_exprs):
            consts = [model.numeric(e) for e in self.constraint_exprs]
            self.unreachable = (
                f"b_i = ({', '.join(map(str, consts))}) is a nonzero constant: {{b_i = 0}} is empty, so with "
                "U_i = R^m inf_u(a_i + b_i u) = −∞ at every history and (5) holds trivially — an exact "
                "observation the checker states but has no certificate for"
                if all(not c.free_symbols for c in consts) else
                "b_i reads no current state, so projection (which moves φ(0)) cannot reach {b_i = 0}; "
                "the set is not sampled")
        self.constraint = (Constraint.build(model, self.constraint_exprs)
                           if self.constraint_exprs and self.unreachable is None else None)

    def evaluate(self, hist: History, nodes: int = 6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(margin, scale, features)`` on a batch (no projection)."""
        F = evaluate_features(self.model, hist, list(self.ev.features), nodes=nodes)
        out = self.ev(F)
        return out["m"], out["scale"], F

    # -- the fuzz protocol (certify.search.fuzz; same as barrier.SampledCondition) -----------
    def margin_expr(self) -> tuple[sp.Expr, sp.Expr]:
        """``(margin, scale)`` as sympy expressions (for independent re-evaluation)."""
        return self.m_expr, self.scale_expr

    def prepare(self, hist: History) -> History:
        """Into the domain of (5): point values at every feature instant, projected onto
        ``{b_i = 0}`` (unbounded inputs; unconverged projections dropped), ``φ_i ≠ x_i*``."""
        h = _with_instant_points(self.model, hist)
        if self.constraint is not None:
            pr = project(self.model, self.constraint, h)
            h = pr.history[np.nonzero(pr.converged)[0]]
        return h[np.nonzero(self.in_domain(h))[0]] if h.batch else h

    def domain_samples(self, n: int, rng: np.random.Generator) -> History:
        """Histories of the region moved into the domain of (5) (:meth:`prepare`)."""
        return self.prepare(sample_histories(self.model, n, rng, box=region_box(self.model)))

    def margin(self, hist: History, *, nodes: int = 6) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised ``(margin, scale)`` on histories already in the domain (:meth:`prepare`)."""
        m, s, _ = self.evaluate(hist, nodes)
        return np.asarray(m, dtype=float), np.asarray(s, dtype=float)

    def _reevaluated(self, h: History, settings: CheckSettings, found: float):
        """Re-evaluate one history: ``(reevaluation, counterexample)`` if it confirms a violation
        in the domain (``φ_i ≠ x_i*``), else ``(None, what the re-evaluation found)``."""
        re = reevaluate_on_set(self.model, self.m_expr, self.scale_expr, h, settings, self.constraint_exprs,
                               self.constraint.variables if self.constraint else ())
        if not re.violated or not self.in_domain(re.history)[0]:
            return None, re.detail
        cex = history_counterexample(self.model, re.history, found, re.hp_margin, re.features,
                                     {"reevaluation": re.detail, "state_40_digits": re.hp_state})
        return (re, cex), re.detail

    def _falsified(self, re, cex, samples: int, worst: float, where: str, evidence: dict) -> ConditionResult:
        return self._result("falsified", samples, worst,
                            decrease_falsified_text(re, self.constraint is not None, where), cex, evidence)

    def confirm(self, h: History, settings: CheckSettings, found: float) -> ConditionResult | None:
        """Falsified with a re-evaluated counterexample, or ``None`` if it does not survive."""
        hit, _ = self._reevaluated(h, settings, found)
        if hit is None:
            return None
        re, cex = hit
        return self._falsified(re, cex, 1, re.hp_margin, "", {"domain": self.domain})

    def _onto(self, hist: History, settings: CheckSettings) -> tuple[History, np.ndarray]:
        if self.constraint is None:
            return hist, np.ones(hist.batch, dtype=bool)
        pr = project(self.model, self.constraint, hist, nodes=settings.nodes)
        return pr.history, pr.converged

    def check(self, settings: CheckSettings) -> ConditionResult:
        model = self.model
        if self.unreachable is not None:
            return self._result("inconclusive", 0, None, f"inconclusive: {self.unreachable}", None,
                                {"domain": self.domain})
        rng = settings.rng(self.id)
        self._fs_evidence: dict | None = None
        box = region_box(model)
        hist = _with_instant_points(model, sample_histories(model, settings.samples, rng, box=box))
        hist, ok = self._onto(hist, settings)
        hist = hist[np.nonzero(ok)[0]]
        n_proj_fail = int((~ok).sum())
        m, scale, F = self.evaluate(hist, settings.nodes)
        nonzero = self.in_domain(hist)
        valid = nonzero
        nan = valid & ~np.isfinite(m)
        samples = int(valid.sum())
        finite = valid & np.isfinite(m)
        worst = float(m[finite].min()) if finite.any() else None
        names = [str(s) for s in self.ev.features]
        rel = np.where(valid & np.isfinite(m), relative_margin(m, scale, settings), np.inf)
        cands: list[_Candidate] = []
        viol = valid & violations(m, scale, settings)
        for k in np.argsort(rel)[:5]:
            if viol[k]:
                cands.append(_Candidate(hist[int(k)], float(m[k])))
        searched = 0
        tried: set[int] = set()
        early_unconfirmed: list[str] = []  # sampled violations not confirmed stay on record
        if settings.search and cands:
            # a sampled violation that re-evaluates settles it; the search could only find a
            # worse one (the message says none ran)
            first = cands[:6]
            tried.update(id(c) for c in first)
            hit, early_unconfirmed = confirm_first(first, lambda c: self._attempt(c, settings))
            if hit is not None:
                c, re, cex = hit
                return self._falsified(re, cex, samples, c.margin,
                                       " at a sampled history (no local search ran)",
                                       {"domain": self.domain, "samples": samples, "search_starts": 0})
        if settings.search and hist.batch:
            starts = hist[np.argsort(rel)[: settings.search_starts]]
            searched = starts.batch

            def objective(h: History) -> np.ndarray:
                mm, ss, _ = self.evaluate(h, settings.nodes)
                bad = ~self.in_domain(h)
                return np.where(bad, np.inf, relative_margin(mm, ss, settings))

            def repair(h: History) -> History:
                if self.constraint is None:
                    return h
                hp, conv = self._onto(h, settings)
                # unconverged projections are not on the set: make them unattractive
                hp.points[0.0][~conv] = np.nan
                return hp

            cur_only = self.constraint is None or all(
                s in set(model.state_symbols)
                for e in self.constraint_exprs for s in model.numeric(e).free_symbols)
            settled: list = []
            attempted: dict[int, tuple[str, History]] = {}

            def settle(k: int, h: History, value: float) -> bool:
                # a start's end point that violates (5) and re-evaluates settles it, as a sampled
                # one does: the other starts could only find a worse one (the message says so)
                if not np.isfinite(value):  # outside the domain: the objective says so
                    return False
                if len(attempted) >= 6:  # as many 40-digit attempts as after the search
                    return False
                hm, hs, _ = self.evaluate(h, settings.nodes)
                if not (np.isfinite(hm[0]) and violations(hm, hs, settings)[0]):
                    return False
                hit, detail = self._attempt(_Candidate(h, float(hm[0])), settings)
                if hit is None:
                    attempted[k] = (detail, h)
                    return False
                settled.append((k, hit))
                return True

            if cur_only:
                # on {b_i = 0} with b_i a function of φ(0) only, holding φ(0) keeps the
                # search on the set while the rest of the history moves
                engine: Engine = Minimize(model, box, hold_current=self.constraint is not None,
                                          features=tuple(self.ev.features), stop=settle)
                self._search_used = "certify.search.optimize.minimize_margin"
            else:
                engine = Evolution(box, repair=repair)
                self._search_used = "lyapunov.local_search (projection after every step)"
            best, bval = falsify(objective, starts, engine, iterations=settings.search_iterations, rng=rng)
            early_unconfirmed += [detail for detail, _ in attempted.values()]
            if settled:
                k, (c, re, cex) = settled[0]
                others = "the other starts and " if k + 1 < searched else ""
                return self._falsified(
                    re, cex, samples, c.margin if worst is None else min(c.margin, worst),
                    f" (found by the local search from start {k + 1} of {searched}; {others}"
                    "the feature-space search did not run)",
                    {"domain": self.domain, "samples": samples, "search_starts": searched,
                     "search_starts_run": k + 1,
                     "feature_space": "not run: a local-search violation re-evaluated"})
            bm, bs, _ = self.evaluate(best, settings.nodes)
            # (a start kept because it beat its end point was not attempted: it stays a candidate)
            local = [_Candidate(best[int(k)], float(bm[k])) for k in np.argsort(bval)
                     if not (int(k) in attempted and _same(best[int(k)], attempted[int(k)][1]))
                     and np.isfinite(bm[k]) and violations(bm[k:k + 1], bs[k:k + 1], settings)[0]]
            # a local-search violation that re-evaluates settles it as a sampled one does:
            # the feature-space search could only find a worse one (the message says it did not run)
            first = sorted([c for c in cands if id(c) not in tried] + local, key=lambda c: c.margin)[:6]
            tried.update(id(c) for c in first)
            hit, more = confirm_first(first, lambda c: self._attempt(c, settings))
            early_unconfirmed += more
            if hit is not None:
                c, re, cex = hit
                return self._falsified(re, cex, samples, c.margin if worst is None else min(c.margin, worst),
                                       " (found by the local search; the feature-space search did not run)",
                                       {"domain": self.domain, "samples": samples, "search_starts": searched,
                                        "feature_space": "not run: a local-search violation re-evaluated"})
            cands += local
            cands += self._feature_space(settings)
            cands.sort(key=lambda c: c.margin)
        kw = int(np.argmin(np.where(finite, m, np.inf))) if finite.any() else None
        where = f" at {where_text(names, F[:, kw])}" if kw is not None else ""
        hit, later = confirm_first([c for c in cands if id(c) not in tried][:6],
                                   lambda c: self._attempt(c, settings))
        if hit is not None:
            c, re, cex = hit
            ev_f = {"domain": self.domain, "samples": samples, "search_starts": searched}
            if c.source:
                ev_f["found_by"] = c.source
                ev_f["feature_space"] = self._fs_evidence
            return self._falsified(re, cex, samples, min(c.margin, worst if worst is not None else c.margin),
                                   f" (found by the {c.source})" if c.source else "", ev_f)
        unconfirmed = early_unconfirmed + later
        search = f" + {searched} local searches × {settings.search_iterations} steps" if searched else ""
        proj = (f" ({n_proj_fail} samples whose projection onto {{b_i = 0}} did not converge were "
                "dropped)" if n_proj_fail else "")
        eq = int((valid & equality_cases(m, scale, settings)).sum())
        ev = {"domain": self.domain, "samples": samples, "search_starts": searched,
              "search": getattr(self, "_search_used", None),
              "equality_cases": eq, "projection_failures": n_proj_fail}
        if self._fs_evidence is not None:
            ev["feature_space"] = self._fs_evidence
            search += feature_space_text(self._fs_evidence)
        krel = int(np.argmin(rel)) if hist.batch else 0
        wrel = float(rel[krel]) if hist.batch else math.nan
        status, message = decide(
            Findings(samples, int(nan.sum()), len(unconfirmed), tuple(unconfirmed), eq), LYAPUNOV_WORDS,
            empty=f"inconclusive: no sample reached the domain {self.domain}{proj}",
            passed=(f"passed: {samples} histories on {self.domain}{search}; worst margin "
                    f"{fmt(worst)}{where}; worst relative margin m/(|scale| + abs_tol/rel_tol) = "
                    f"{fmt(wrel)} at "
                    f"{where_text(names, F[:, krel])}{proj}" if worst is not None else ""))
        status, message = unsearched_verdict(status, message, self._fs_evidence)
        return self._result(status, samples, worst if samples else None, message, None, ev)

    def _feature_space(self, settings: CheckSettings) -> list[_Candidate]:
        """Candidates from the search over the achievable feature set, on every branch of
        ``{b_i = 0}`` (:func:`certify.search.feature_space.search_feature_space`), moved onto
        the set exactly as sampled histories are; its evidence goes to ``_fs_evidence``."""
        hist, self._fs_evidence = guarded_search(
            self.model, self.m_expr, self.scale_expr, settings.rng(self.id + "/feature-space"),
            constraint=self.constraint_exprs, domain=self.in_domain, starts=settings.search_starts,
            iterations=min(FS_ITERATIONS, settings.search_iterations))
        if hist is None:
            return []
        hist, ok = self._onto(hist, settings)
        hist = hist[np.nonzero(ok)[0]]
        if not hist.batch:
            return []
        m, s, _ = self.evaluate(hist, settings.nodes)
        bad = violations(m, s, settings) & self.in_domain(hist)
        return [_Candidate(hist[int(k)], float(m[k]), "feature-space search") for k in np.flatnonzero(bad)]

    def _attempt(self, c: _Candidate, settings: CheckSettings):
        """:func:`confirm_first`'s step: ``((candidate, reevaluation, counterexample), detail)``."""
        hit, detail = self._reevaluated(c.hist, settings, c.margin)
        return (None if hit is None else (c, *hit)), f"{c.margin:.3g} ({detail})"


# --------------------------------------------------------------------------- DSCP
class DSCPCondition(_LyapunovCondition):
    """Def. 5 (DSCP; DESIGN.md correction 3: the ball is on the whole history φ).

    The min-norm effort ``r_i(φ) = max(a_i, 0)/|b_i|`` must tend to 0 as ``‖φ − x*‖ → 0``.
    On shells ``‖φ − x*‖ ∈ [δ/10, δ]``, ``δ = 10⁰ … 10⁻⁸``, the curve ``δ ↦ sup r_i``
    is estimated by samples plus a local search that maximises ``r_i`` inside each shell.
    ``a_i`` within the tolerance of DESIGN.md §1 item 11 counts as ``≤ 0`` (so ``r_i = 0``).

    Verdict: *passed* when the sup falls by ≥ 10³ from its peak to the smallest shell and
    does not rise over the last three shells; *falsified* when the sup over each of the last
    three shells stays ≥ 1/10 of its value on the first three (bounded away from 0 or
    growing) — then ``ε = ½ min(last three)`` admits no δ, and the worst history in the
    smallest shell is re-evaluated with ``r_i > ε``; otherwise *inconclusive*.
    """

    kind = "dscp"
    ref = catalogue.ref(kind)

    def __init__(self, model: Model, subsystem: str):
        super().__init__(model, subsystem)
        lt = self.terms
        self.a = lt.a
        self.bnorm = sp.sqrt(sum((lt.LgV1[0, k] ** 2 for k in range(lt.LgV1.shape[1])), sp.Integer(0)))
        self.ev = compile_quantities({"a": lt.a, "bn": self.bnorm, "scale": lt.scale}, model.values,
                                     model.features.symbols())

    def effort(self, hist: History, settings: CheckSettings) -> np.ndarray:
        """``r_i`` on a batch (``+inf`` where ``b_i = 0 < a_i``; NaN stays NaN)."""
        F = evaluate_features(self.model, hist, list(self.ev.features), nodes=settings.nodes)
        return dscp_effort(self.ev(F), settings)

    def _surrogate(self, hist: History, settings: CheckSettings) -> np.ndarray:
        F = evaluate_features(self.model, hist, list(self.ev.features), nodes=settings.nodes)
        return dscp_surrogate(self.ev(F), settings)

    def _shell(self, hist: History, lo: float, hi: float, target: np.ndarray | None = None) -> History:
        """Rescale deviations from x* so ``‖φ − x*‖`` lies in ``[lo, hi]`` (``target`` if given)."""
        c = self.x_star
        nrm = _deviation_norm(self.model, hist, self.model.states, c)
        if target is None:
            target = np.clip(nrm, lo, hi)
        t = np.where(nrm > 0, target / np.where(nrm > 0, nrm, 1.0), 0.0)
        L = c[None, :, None] + t[:, None, None] * (hist.left - c[None, :, None])
        R = c[None, :, None] + t[:, None, None] * (hist.right - c[None, :, None])
        pts = {k: c[None, :] + t[:, None] * (v - c[None, :]) for k, v in hist.points.items()}
        return History(hist.edges, L, R, pts)

    # -- the fuzz protocol (certify.search.fuzz) -----------------------------------------
    #: effort level and shell of the fuzzable finite form of Def. 5: ``r_i(φ) ≤ FUZZ_EPSILON``
    #: for ``‖φ − x*‖ ∈ [δ/10, δ]``, ``δ = FUZZ_DELTA``.  A violation there is *not* by itself a
    #: falsification of Def. 5 (some smaller δ might work): :meth:`confirm` requires the
    #: same limit evidence as :meth:`check` — along the ray ``x* + λ(φ − x*)``,
    #: ``λ = 1 … 10⁻⁴``, ``r_i > ε`` at every step, re-evaluated at the smallest.
    FUZZ_EPSILON = 1e-2
    FUZZ_DELTA = 1e-6
    RAY = tuple(10.0 ** -k for k in range(5))

    def margin_expr(self) -> tuple[sp.Expr, sp.Expr]:
        """``ε|b_i| − a_i ≥ 0`` (⇔ ``r_i ≤ ε``) and its scale, ``ε = FUZZ_EPSILON``."""
        eps = sp.Float(self.FUZZ_EPSILON)
        return eps * self.bnorm - self.a, self.terms.scale + eps * self.bnorm

    def prepare(self, hist: History) -> History:
        """Rescale the deviation ``φ − x*`` into the shell ``[δ/10, δ]`` (zero histories dropped)."""
        h = _with_instant_points(self.model, hist)
        nrm = _deviation_norm(self.model, h, self.model.states, self.x_star)
        h = h[np.nonzero(nrm > 0)[0]]
        d = self.FUZZ_DELTA
        return self._shell(h, d / 10, d) if h.batch else h

    def margin(self, hist: History, *, nodes: int = 6) -> tuple[np.ndarray, np.ndarray]:
        F = evaluate_features(self.model, hist, list(self.ev.features), nodes=nodes)
        o = self.ev(F)
        eps = self.FUZZ_EPSILON
        a = np.asarray(o["a"], dtype=float)
        sc = np.asarray(o["scale"], dtype=float) + eps * np.asarray(o["bn"], dtype=float)
        # relative tolerance only, as in effort(): terms are ~δ² ≪ abs_tol in the shell
        a = np.where(np.abs(a) <= self._rel_tol * np.abs(sc), 0.0, a)
        m = eps * np.asarray(o["bn"], dtype=float) - a
        # divide by ‖φ − x*‖² > 0 (sign kept): otherwise the fuzzer's abs_tol would swallow
        # every margin of the shell, whose terms are ~δ²
        n2 = _deviation_norm(self.model, hist, self.model.states, self.x_star) ** 2
        with np.errstate(all="ignore"):
            return m / n2, sc / n2

    _rel_tol = CheckSettings.rel_tol

    def confirm(self, h: History, settings: CheckSettings, found: float) -> ConditionResult | None:
        c = self.x_star
        eps = self.FUZZ_EPSILON
        seq = []
        for lam in self.RAY:
            seq.append(scaled_about(h, c, lam))
        r = [float(self.effort(x, settings)[0]) for x in seq]
        if not all(v > eps for v in r):  # NaN fails, +inf (b_i = 0 < a_i) passes
            return None
        lim = ray_limit(self.model, self.a, self.bnorm, h)  # the limit decides, not a few members
        if not (lim.status == "infinite" or (lim.status == "positive" and (lim.value or 0.0) > eps)):
            return None
        mexpr, sexpr = self.margin_expr()
        re = reevaluate(self.model, mexpr, sexpr, seq[-1], replace(settings, abs_tol=0.0))
        if not re.violated:
            return None
        norms = [float(_deviation_norm(self.model, x, self.model.states, c)[0]) for x in seq]
        txt = ", ".join(f"{n:.1e}:{fmt(v)}" for n, v in zip(norms, r))
        cex = history_counterexample(self.model, re.history, found, re.hp_margin, re.features,
                                     {"reevaluation": re.detail, "epsilon": eps, "ray_norm_r": txt})
        return self._result("falsified", len(seq), re.hp_margin,
                            f"falsified: along x* + λ(φ − x*) the min-norm effort stays above ε = {eps:g} "
                            f"as ‖φ − x*‖ → 0 (‖φ‖:r_i = {txt}; {lim.text()}), so no δ works for this ε "
                            f"({re.detail})", cex)

    def check(self, settings: CheckSettings) -> ConditionResult:
        model = self.model
        rng = settings.rng(self.id)
        unit = (self.x_star - 1.0, self.x_star + 1.0)
        per = dscp_samples_per_shell(settings)
        curve, worst_h, nan_total, total = [], [], 0, 0
        iters = max(1, settings.search_iterations // 4) if settings.search else 0
        for d in DSCP_DELTAS:
            base = _with_instant_points(model, sample_histories(model, per, rng, box=unit,
                                                                edges=default_edges(model)))
            target = d * 10.0 ** (-rng.random(per))  # log-uniform in [δ/10, δ]
            hist = self._shell(base, d / 10, d, target)
            r = self.effort(hist, settings)
            nan_total += int(np.isnan(r).sum())
            total += per
            rr = np.where(np.isnan(r), -np.inf, r)
            best_h, best_r = hist[[int(np.argmax(rr))]], float(rr.max())
            if iters:
                # search on a smooth surrogate of r_i (defined also where a_i ≤ 0, and = relative
                # a_i where b_i ≡ 0), then score the end points with r_i itself
                surrogate = self._surrogate(hist, settings)
                starts = hist[np.argsort(-surrogate)[: max(1, settings.search_starts // 4)]]
                span = (self.x_star - 2 * d, self.x_star + 2 * d)
                sh, _ = falsify(lambda h: -self._surrogate(h, settings), starts,
                                Evolution(span, repair=lambda h, d=d: self._shell(h, d / 10, d)),
                                iterations=iters, rng=rng)
                sr = self.effort(sh, settings)
                sr = np.where(np.isnan(sr), -np.inf, sr)
                k = int(np.argmax(sr))
                if sr[k] > best_r:
                    best_h, best_r = sh[[k]], float(sr[k])
            curve.append(best_r)
            worst_h.append(best_h)
        ev = {"deltas": list(DSCP_DELTAS), "sup_r": curve, "samples_per_shell": per,
              "search_steps_per_shell": iters}
        txt = dscp_curve_text(curve)
        if nan_total:
            return self._result("inconclusive", total, None,
                                f"inconclusive: r_i is NaN on {nan_total} of {total} histories; "
                                f"sup r(δ) = {txt}", None, ev)
        verdict = dscp_verdict(curve)
        # falsified only along a family where the limit is shown (Def. 5 is a limit statement);
        # a curve that passes is still followed along its worst ray: it may bend below 10⁻⁸
        fam = dscp_family(model, self.a, self.bnorm, self.terms.scale,
                          worst_h[::-1][:1 if verdict.status == "passed" else 3], settings)
        ev["rays"] = fam.reason
        if verdict.status == "passed" and not fam.falsified and not fam.blocked:
            return self._result("passed", total, -float(curve[-1]),
                                f"passed: sup r_i over shells ‖φ‖∈[δ/10,δ] falls towards 0 at the rate "
                                f"of a pass ({total} histories, {iters} search steps per shell): {txt}; "
                                f"along the worst ray: {fam.reason}", None, ev)
        if fam.falsified:
            re, k = fam.reevaluation, len(DSCP_DELTAS) - 1 - (fam.index or 0)
            assert re is not None
            cex = history_counterexample(model, re.history, curve[k], re.hp_margin, re.features,
                                         {"reevaluation": re.detail, "epsilon": fam.epsilon, "sup_r": curve,
                                          "ray": fam.reason})
            return self._result(
                "falsified", total, -curve[-1],
                f"falsified: along φ_λ = x* + λ(ψ − x*), ψ the worst history of the shell ‖φ − x*‖ ∈ "
                f"[{DSCP_DELTAS[k] / 10:.0e}, {DSCP_DELTAS[k]:.0e}]: {fam.reason}; ψ itself needs |u| > "
                f"ε = {fam.epsilon:.3g} ({re.detail}), so for this ε no δ works; sup r(δ) = {txt} "
                "(inf: b_i = 0 < a_i)", cex, ev)
        if verdict.status == "passed":  # blocked by a ray whose limit is > 0
            return self._result("inconclusive", total, -curve[-1],
                                f"inconclusive: sup r(δ) = {txt} falls, but along a worst ray the effort "
                                f"tends to a positive limit ({fam.reason})", None, ev)
        if verdict.status == "bounded":
            return self._result("inconclusive", total, -curve[-1],
                                f"inconclusive: sup r(δ) = {txt} looks bounded away from 0, but no family "
                                f"shows it ({fam.reason}); an effort that vanishes slowly looks the same",
                                None, ev)
        return self._result("inconclusive", total, -curve[-1],
                            "inconclusive: sup r_i(δ) neither falls at the rate of a pass "
                            f"(10^-{2 * DSCP_RATE:g} over the last two decades) nor stays bounded away "
                            f"from 0: {txt}; along the worst rays: {fam.reason}", None, ev)


# --------------------------------------------------------------------------- bounds
class BoundsCondition(_LyapunovCondition):
    """Def. 4(i) (DESIGN.md correction 1: ``V_i(‖φ_i‖)`` reads ``V_i(φ_i)``).

    With ``alpha1``/``alpha2`` given: ``α1(|φ_i(0) − x*|) ≤ V_i(φ_i) ≤ α2(‖φ_i − x*‖)`` on
    samples (region and shells 10⁻³…10 around x*), norms in the output coordinates.
    Without: ``V_i ≥ 0`` and ``V_i2 ≥ 0`` on samples (Def. 2: both are ℝ₊-valued),
    ``V_i(x*) = 0`` at the constant equilibrium history (40-digit evaluation),
    ``V_i1 > 0`` on spheres of radius 10⁻²…10³ around x* in the output coordinates
    (positive definiteness), and growth of ``min V_i1`` along rays out to radius 10⁶
    (radial unboundedness; a finite sample cannot prove it, so failure to grow is
    *inconclusive*, never *falsified*).
    """

    kind = "mclf.bounds"
    ref = catalogue.ref(kind)

    def __init__(self, model: Model, subsystem: str):
        super().__init__(model, subsystem)
        ly = model.lyapunov_of(subsystem)
        lt = self.terms
        out_syms = [model.features.states[s] for s in self.sub.output]
        xs = [self.x_star[model.states.index(s)] for s in self.sub.output]
        self.x0norm = sp.sqrt(sum(((s - sp.nsimplify(c)) ** 2 for s, c in zip(out_syms, xs)), sp.Integer(0)))
        self.alpha1, self.alpha2 = ly.alpha1, ly.alpha2
        ex = {"V": lt.V, "V1": lt.V1, "V2": lt.V2, "vscale": sp.Abs(lt.V1) + sp.Abs(lt.V2)}
        if self.alpha1 is not None:
            ex["lo"] = lt.V - self.alpha1.xreplace({S: self.x0norm})
        self.ev = compile_quantities(ex, model.values, model.features.symbols())
        self.a2 = (sp.lambdify([S], model.numeric(self.alpha2), "numpy")
                   if self.alpha2 is not None else None)

    def _eval(self, hist: History, settings: CheckSettings) -> dict[str, np.ndarray]:
        F = evaluate_features(self.model, hist, list(self.ev.features), nodes=settings.nodes)
        out = self.ev(F)
        out["F"] = F
        if self.a2 is not None:
            N = _deviation_norm(self.model, hist, self.sub.output, self.x_star[self.out_idx])
            with np.errstate(all="ignore"):
                out["hi"] = np.asarray(self.a2(N), dtype=float) - out["V"]
            out["N"] = N
        return out

    def _samples(self, settings: CheckSettings, rng: np.random.Generator) -> History:
        model = self.model
        n0, k = bounds_strata(settings.samples)
        h = [sample_histories(model, n0, rng)]
        for r in BOUNDS_SHELLS:
            h.append(sample_histories(model, k, rng, box=shell_box(model, self.x_star, r)))
        hs = [_with_instant_points(model, x) for x in h]
        keys = sorted(hs[0].points)
        return History(hs[0].edges, np.concatenate([x.left for x in hs]),
                       np.concatenate([x.right for x in hs]),
                       {k: np.concatenate([x.points[k] for x in hs]) for k in keys})

    def check(self, settings: CheckSettings) -> ConditionResult:
        for name, alpha in (("α1", self.alpha1), ("α2", self.alpha2)):
            why = None if alpha is None else class_k_defect(self.model, alpha, name)
            if why is not None:  # Def. 4(i) with these α's is false as stated
                return self._result("falsified", 0, None, f"falsified: the given {why}; Def. 4(i) asks for "
                                    "α1, α2 of class K∞", None, {"violation": why})
        rng = settings.rng(self.id)
        hist = self._samples(settings, rng)
        res, msgs, worst, unconfirmed = self._scan(hist, settings)
        if res is not None:
            return res
        n, fs_ev = hist.batch, None
        if settings.search and (self.alpha1 is not None or self.alpha2 is not None):
            lt = self.terms
            lower = None if self.alpha1 is None else lt.V - self.alpha1.xreplace({S: self.x0norm})
            extra, fs_ev = bounds_candidates(
                self.model, self.x_star, self.out_idx, V=lt.V, scale=sp.Abs(lt.V1) + sp.Abs(lt.V2),
                lower=lower, alpha1=self.alpha1, alpha2=self.alpha2,
                rng=settings.rng(self.id + "/feature-space"), starts=settings.search_starts,
                iterations=settings.search_iterations)
            if extra is not None and extra.batch:
                res, _, w2, u2 = self._scan(extra, settings)
                if res is not None:
                    return replace(res, message=res.message + " (a history of the feature-space search)",
                                   evidence={**res.evidence, "feature_space": fs_ev})
                worst, unconfirmed = min(worst, w2), unconfirmed + u2  # ``n`` counts samples only
        if unconfirmed:  # a sampled violation that is neither confirmed nor explained: not a pass
            return self._result("inconclusive", n, worst,
                                "inconclusive: float violations not confirmed by independent "
                                f"re-evaluation: {'; '.join(unconfirmed[:2])}")
        res = self._decided(settings, rng, n, worst, msgs, "" if fs_ev is None else feature_space_text(fs_ev))
        if fs_ev is None:
            return res
        status, message = unsearched_verdict(res.status, res.message, fs_ev)
        return replace(res, status=status, message=message, evidence={**res.evidence, "feature_space": fs_ev})

    def _scan(self, hist: History, settings: CheckSettings
              ) -> tuple[ConditionResult | None, list[str], float, list[str]]:
        """The bounds on a batch: a confirmed violation or an undefined value as a result, or
        ``(None, per-check minima, worst margin, unconfirmed float violations)``."""
        model = self.model
        o = self._eval(hist, settings)
        names = [str(s) for s in self.ev.features]
        lt = self.terms
        exprs = {"V": lt.V, "V2": lt.V2}
        if self.alpha1 is not None:
            exprs["lo"] = lt.V - self.alpha1.xreplace({S: self.x0norm})
        checks: list[tuple[str, np.ndarray, sp.Expr, np.ndarray]] = [
            (label, o[q], exprs[q], bounds_check_scale(q, o))
            for label, q in bounds_checks(self.alpha1, self.alpha2)
            if q != "hi"  # α2 − V_i is last (below): its re-evaluation composes α2 with ‖φ_i−x*‖
        ]
        msgs, worst = [], math.inf
        unconfirmed: list[str] = []  # float violations the re-evaluation did not confirm
        for label, m, expr, sc in checks:
            if not np.all(np.isfinite(m)):
                return self._result("inconclusive", hist.batch, None,
                                    f"inconclusive: {label} is NaN/inf on {int((~np.isfinite(m)).sum())} "
                                    "histories (NaN is never a pass)"), [], math.nan, []
            worst = min(worst, float(m.min()))
            bad = np.nonzero(relative_violation(m, sc, settings))[0]
            for k in bad[np.argsort(m[bad])][:3]:
                re = reevaluate(model, expr, sp.Abs(lt.V1) + sp.Abs(lt.V2), hist[[int(k)]], settings)
                if re.violated:
                    cex = history_counterexample(model, re.history, float(m[k]), re.hp_margin, re.features,
                                                 {"reevaluation": re.detail, "check": f"{label} ≥ 0"})
                    return self._result("falsified", hist.batch, float(m[k]),
                                        f"falsified: {label} = {re.hp_margin:.6g} < 0 "
                                        f"({re.detail}) on {domain_text(model)}", cex), [], math.nan, []
                unconfirmed.append(f"{label} = {float(m[k]):.3g} ({re.detail})")
            k = int(np.argmin(m))
            msgs.append(f"min {label} = {fmt(float(m[k]))} at {where_text(names, o['F'][:, k])}")
        if self.alpha2 is not None:
            m = o["hi"]
            if not np.all(np.isfinite(m)):
                return self._result("inconclusive", hist.batch, None,
                                    "inconclusive: α2(‖φ_i−x*‖) − V_i is NaN/inf on some "
                                    "histories"), [], math.nan, []
            worst = min(worst, float(m.min()))
            bad = np.nonzero(relative_violation(m, bounds_check_scale("hi", o), settings))[0]
            for k in bad[np.argsort(m[bad])][:3]:
                N = sp.Float(float(o["N"][k]), 30)  # the sup norm of a PC-linear history is exact
                expr = self.alpha2.xreplace({S: N}) - lt.V
                re = reevaluate(model, expr, sp.Abs(lt.V1) + sp.Abs(lt.V2), hist[[int(k)]], settings)
                if re.violated:
                    cex = history_counterexample(model, re.history, float(m[k]), re.hp_margin, re.features,
                                                 {"reevaluation": re.detail, "sup_norm": float(N)})
                    return self._result("falsified", hist.batch, float(m[k]),
                                        f"falsified: V_i exceeds α2(‖φ_i−x*‖) by {-re.hp_margin:.6g} "
                                        f"at ‖φ_i−x*‖ = {float(N):.6g} ({re.detail}) on {domain_text(model)}",
                                        cex), [], math.nan, []
                unconfirmed.append(f"α2(‖φ_i−x*‖) − V_i = {float(m[k]):.3g} ({re.detail})")
            msgs.append(f"min α2(‖φ_i−x*‖) − V_i = {fmt(float(m.min()))}")
        return None, msgs, worst, unconfirmed

    def _decided(self, settings: CheckSettings, rng: np.random.Generator, n: int, worst: float,
                 msgs: list[str], searched: str) -> ConditionResult:
        """The verdict once no bound is violated on ``n`` histories (definiteness without α's)."""
        extra = []
        if self.alpha1 is None or self.alpha2 is None:
            res = self._definiteness(settings, rng)
            if isinstance(res, ConditionResult):
                return res
            extra = res
        what = "α1 ≤ V_i ≤ α2" if self.alpha1 is not None and self.alpha2 is not None else \
            "V_i ≥ 0, V_i2 ≥ 0, V_i(x*) = 0, V_i1 positive definite, growth along rays"
        if extra and extra[-1].startswith("inconclusive"):
            return self._result("inconclusive", n, worst, f"{extra[-1]}; other checks passed "
                                f"({'; '.join(msgs + extra[:-1])}){searched}")
        return self._result("passed", n, worst,
                            f"passed ({what}): {n} histories{searched}; " + "; ".join(msgs + extra))

    def _definiteness(self, settings: CheckSettings, rng: np.random.Generator) -> list[str] | ConditionResult:
        model = self.model
        lt = self.terms
        # V_i(x*) = 0 at the constant equilibrium history (40 digits).
        P = default_edges(model).size - 1
        c = np.repeat(self.x_star[None, :, None], P, axis=2)
        eq = History(default_edges(model), c, c)
        with mpmath.workdps(45):
            vals = history_features_mp(model, eq, model.features.of(model.numeric(lt.V)))
            v_eq = sp.sympify(model.numeric(lt.V)).xreplace(
                {s: sp.Float(mpmath.nstr(v, 45), 45) for s, v in vals.items()}).evalf(40)
        if bounds_equilibrium_fails(v_eq, settings):
            return self._result("falsified", 1, -abs(float(v_eq)) if v_eq.is_number else None,
                                f"falsified: V_i(x*) = {v_eq} ≠ 0 at the constant equilibrium history "
                                "(40-digit evaluation)", None, {"violation": f"V_i(x*) = {v_eq}"})
        # V_i1 > 0 on spheres around x* in the output coordinates; other own states free in region.
        v1 = model.numeric(lt.V1)
        own = list(self.sub.symbols)
        fn = sp.lambdify(own, v1, "numpy")
        out_pos = [self.sub.states.index(s) for s in self.sub.output]
        reg = [(float(model.numeric(lo)), float(model.numeric(hi))) for lo, hi in self.sub.region]
        xs_own = self.x_star[self.own_idx]
        k = bounds_sphere_points(settings.samples)
        worst_pd, radii = math.inf, BOUNDS_SPHERES
        for R in radii:
            d = rng.standard_normal((k, len(out_pos)))
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            X = np.empty((k, len(own)))
            for j in range(len(own)):
                X[:, j] = rng.uniform(*reg[j], size=k)
            X[:, out_pos] = xs_own[out_pos] + R * d
            with np.errstate(all="ignore"):
                v = np.broadcast_to(np.asarray(fn(*X.T), dtype=float), (k,))
            if not np.all(np.isfinite(v)):
                return self._result("inconclusive", k, None,
                                    f"inconclusive: V_i1 is NaN/inf at radius {R:g} (NaN is never a pass)")
            for i in np.argsort(v)[:3]:
                if v[i] <= 0:
                    at = {s: sp.Float(float(X[i, j]), 30) for j, s in enumerate(own)}
                    exact = v1.xreplace(at).evalf(30)
                    if exact.is_number and exact <= 0:
                        pt = {str(s): float(X[i, j]) for j, s in enumerate(own)}
                        return self._result(
                            "falsified", k, float(exact),
                            f"falsified: V_i1 = {float(exact):.6g} ≤ 0 at x = {pt} ≠ x* (|x−x*| = {R:g}); "
                            "V_i1 is not positive definite (30-digit evaluation)", None,
                            {"violation": {"x": pt, "V1": float(exact)}})
            worst_pd = min(worst_pd, float((v / R**2).min()))
        # Radial growth: min over directions of V_i1(x* + R d), R = 10⁰ … 10⁶.
        d = rng.standard_normal((k, len(out_pos)))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        growth = []
        for R in BOUNDS_RAYS:
            X = np.repeat(xs_own[None, :], k, axis=0)
            X[:, out_pos] = xs_own[out_pos] + R * d
            with np.errstate(all="ignore"):
                growth.append(float(np.min(np.broadcast_to(np.asarray(fn(*X.T), dtype=float), (k,)))))
        msgs = [f"V_i(x*) = {float(v_eq):.3g}",
                f"V_i1 > 0 on {k}×{len(radii)} points of spheres r = 1e-2…1e3 (min V_i1/r² = {worst_pd:.3g})"]
        g = ", ".join(f"{R:.0e}:{v:.3g}" for R, v in zip(BOUNDS_RAYS, growth))
        if not bounds_radial_growth(growth):
            msgs.append(f"inconclusive: min V_i1 along {k} rays does not grow (R: min V_i1 = {g}); "
                        "radial unboundedness not established")
        else:
            msgs.append(f"min V_i1 grows along {k} rays (R: {g})")
        return msgs
