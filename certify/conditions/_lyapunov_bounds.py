"""``mclf.bounds[i]``: Def. 4(i), the bounds (4) on ``V_i``, with the tolerances of
:mod:`certify.conditions.lyapunov` (DESIGN.md §1 item 11)."""

from __future__ import annotations

import math
from dataclasses import replace

import mpmath
import numpy as np
import sympy as sp

from certify.conditions import catalogue
from certify.conditions._lyapunov_common import LyapunovCondition, deviation_norm_of, with_instant_points
from certify.conditions.base import CheckSettings, ConditionResult, history_counterexample, relative_violation
from certify.conditions.bounds_search import bounds_candidates, domain_text, shell_box
from certify.conditions.reeval import history_features_mp, reevaluate
from certify.conditions.rules import (
    BOUNDS_RAYS,
    BOUNDS_SHELLS,
    BOUNDS_SPHERES,
    bounds_check_scale,
    bounds_checks,
    bounds_equilibrium_fails,
    bounds_radial_growth,
    bounds_sphere_points,
    bounds_strata,
    class_k_defect,
    fmt,
    where_text,
)
from certify.model.system import Model, S
from certify.numeric.compile import compile_quantities
from certify.numeric.history import History, default_edges, evaluate_features, sample_histories
from certify.search.feature_space import feature_space_text, unsearched_verdict

__all__ = ["BoundsCondition"]


class BoundsCondition(LyapunovCondition):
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
            N = deviation_norm_of(self.model, hist, self.sub.output, self.x_star[self.out_idx])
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
        hs = [with_instant_points(model, x) for x in h]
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
