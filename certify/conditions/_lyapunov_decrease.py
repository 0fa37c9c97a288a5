"""``mclf.decrease[i]``: Def. 4(ii), eq. (5), in the non-strict reading of
:mod:`certify.conditions.lyapunov` (DESIGN.md §1 item 11)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import sympy as sp

from certify.conditions import catalogue
from certify.conditions._lyapunov_common import LyapunovCondition, with_instant_points
from certify.conditions.base import CheckSettings, ConditionResult, history_counterexample
from certify.conditions.reeval import reevaluate_on_set
from certify.conditions.rules import decrease_falsified_text, fmt, is_zero, relative_margin, where_text
from certify.conditions.verdict import (
    LYAPUNOV_WORDS,
    Findings,
    confirm_first,
    decide,
    equality_cases,
    violations,
)
from certify.model.system import Model
from certify.numeric.compile import compile_quantities
from certify.numeric.history import History, evaluate_features, region_box, sample_histories
from certify.search.engine import Engine, Evolution, Minimize, falsify
from certify.search.feature_space import FS_ITERATIONS, feature_space_text, guarded_search, unsearched_verdict
from certify.search.project import Constraint, project

__all__ = ["DecreaseCondition"]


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


class DecreaseCondition(LyapunovCondition):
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
        h = with_instant_points(self.model, hist)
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
        hist = with_instant_points(model, sample_histories(model, settings.samples, rng, box=box))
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
