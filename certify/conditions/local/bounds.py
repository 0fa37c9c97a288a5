"""``mclf.bounds[i]`` (Def. 4(i)) checked locally."""

from __future__ import annotations

import math
from typing import Any

import mpmath
import numpy as np
import sympy as sp

from certify.conditions import rules, verdict
from certify.conditions.base import CheckSettings, ConditionResult, history_counterexample
from certify.conditions.bounds_search import bounds_candidates
from certify.conditions.local import arrays, common
from certify.conditions.reeval import history_features_mp, reevaluate
from certify.model.system import S
from certify.numeric.history import History

# --------------------------------------------------------------------------- mclf.bounds
# shells around x* (BoundsCondition._samples), spheres and rays (its _definiteness): the
# full checker's constants, BOUNDS_SHELLS / BOUNDS_SPHERES / BOUNDS_RAYS


class Bounds:
    """Def. 4(i) by :class:`~certify.conditions.lyapunov.BoundsCondition`'s rules (class docstring)."""

    kind = "mclf.bounds"

    def total(self, settings: CheckSettings) -> int:
        n0, k = rules.bounds_strata(settings.samples)
        return n0 + len(rules.BOUNDS_SHELLS) * k

    def _margins(self, st, hist, inst, settings):
        o, cols = arrays.outputs(st, hist, inst, settings.nodes)
        ms, scs = [], []
        nrm = np.zeros(hist.batch)
        for _, q in st.extra["checks"]:
            if q == "hi":
                nrm = rules.deviation_norm(hist, st.own_output, st.x_star[inst])
                a2in = {S: nrm, **{p: st.param_values[inst, j] for j, p in enumerate(st.params)}}
                with np.errstate(all="ignore"):
                    ms.append(np.asarray(st.aux["a2"]({s: a2in[s] for s in st.aux["a2"].features})["a2"],
                                         dtype=float) - o["V"])
            else:
                ms.append(o[q])
            scs.append(rules.bounds_check_scale(q, o))
        pset = set(st.params)
        F = np.array([cols[s] for s in st.evaluator.features if s not in pset]).T
        return np.array(ms), np.array(scs), F, nrm

    def reduce(self, st, h, inst, samp, units, settings, i0, N) -> arrays.Partial:
        n0, k = rules.bounds_strata(settings.samples)
        g = np.where(samp < n0, 0, 1 + (samp - n0) // k)
        rad = np.array([0.0, *rules.BOUNDS_SHELLS])[g][:, None]
        shell = (g > 0)[:, None]
        # shells cut to the region: the domain of Def. 4(i) (DESIGN.md §1), as in the full checker
        lo = np.where(shell, np.maximum(st.lo[inst], st.x_eq[inst] - rad), st.lo[inst])
        hi = np.where(shell, np.minimum(st.hi[inst], st.x_eq[inst] + rad), st.hi[inst])
        hist = arrays.boxed(h, lo, hi)
        M, SC, F, nrm = self._margins(st, hist, inst, settings)
        C, B = M.shape
        r = inst - i0
        data = {**arrays.hist_data(hist, st.instants), "F": F, "norm": nrm}
        best = arrays.Best.rows(N, C, arrays.KEEP, np.tile(r, C), np.repeat(np.arange(C), B), M.ravel(),
                         np.tile(samp, C), data, src=np.tile(np.arange(B), C), flat={"scale": SC.ravel()})
        return arrays.Partial({"rows": arrays.count_rows(N, r, np.ones(B, bool)),
                        "nonfinite": arrays.count_rows(N, np.tile(r, C), ~np.isfinite(M.ravel()),
                                                np.repeat(np.arange(C), B), C)},
                       {"min": best})

    def finish(self, st, items, settings) -> list[dict[str, np.ndarray]]:
        return [self._finish(st, part, settings, ib) for ib, part in items]

    def _finish(self, st, part, settings, ib) -> dict[str, np.ndarray]:
        i0, N = ib * arrays.UNIT_INSTANCES, part.counts["rows"].size
        out = {"rows": part.counts["rows"], "nonfinite": part.counts["nonfinite"], **{
            f"min_{n}": a for n, a in {"value": part.best["min"].value, **part.best["min"].data}.items()}}
        if not st.extra["definite"]:
            return out
        sl = slice(i0, i0 + N)
        n = len(st.nbhd.states)
        # V_i(x*) at the constant equilibrium history (floats; 40 digits in the parent if needed)
        P = st.edges.size - 1
        c = np.repeat(st.x_eq[sl][:, :, None], P, axis=2)
        eq = arrays.with_points(History(st.edges, c, c), st.instants)
        o, _ = arrays.outputs(st, eq, np.arange(i0, i0 + N), settings.nodes)
        out["veq"] = np.stack([o["V"], o["V1"], o["V2"]], axis=1)
        # V_i1 > 0 on spheres around x* (output coordinates), other own states free in the region
        rngs = [common.instance_rng(settings, st, "definite", i) for i in range(i0, i0 + N)]

        def normal(*shape):  # each instance's numbers from its own stream
            return np.stack([g.standard_normal(shape) for g in rngs])
        kk = rules.bounds_sphere_points(settings.samples)
        outp = list(st.own_output)
        ev1 = st.aux["V1"]
        syms = [st.nbhd.features.states[s] for s in st.nbhd.states]
        pcols = {p: st.param_values[sl, j][:, None] for j, p in enumerate(st.params)}

        def v1(X):
            cols = {s: X[..., j] for j, s in enumerate(syms)} | pcols
            return np.broadcast_to(np.asarray(ev1({s: cols[s] for s in ev1.features})["V1"], dtype=float),
                                   X.shape[:2])

        lo, hi, xe = st.lo[sl][:, None, :], st.hi[sl][:, None, :], st.x_eq[sl][:, None, :]
        nonfin = np.zeros((N, len(rules.BOUNDS_SPHERES)), bool)
        bad_v = np.full((N, len(rules.BOUNDS_SPHERES), 3), np.inf)
        bad_x = np.zeros((N, len(rules.BOUNDS_SPHERES), 3, n))
        worst_pd = np.full(N, np.inf)
        for j, R in enumerate(rules.BOUNDS_SPHERES):
            d = normal(kk, len(outp))
            d /= np.linalg.norm(d, axis=2, keepdims=True)
            X = lo + (hi - lo) * np.stack([g.random((kk, n)) for g in rngs])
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
        d = normal(kk, len(outp))
        d /= np.linalg.norm(d, axis=2, keepdims=True)
        growth = np.zeros((N, len(rules.BOUNDS_RAYS)))
        for j, R in enumerate(rules.BOUNDS_RAYS):
            X = np.repeat(xe, kk, axis=1)
            X[..., outp] = xe[..., outp] + R * d
            growth[:, j] = v1(X).min(axis=1)
        out.update({"sph_nonfinite": nonfin, "sph_bad_v": bad_v, "sph_bad_x": bad_x, "worst_pd": worst_pd,
                    "growth": growth, "kk": np.full(N, kk)})
        return out

    def results(self, model, st, outs, settings) -> list[ConditionResult]:
        o = common.concat(outs)
        lt = st.terms
        checks = st.extra["checks"]
        alpha1, alpha2 = st.extra["alpha1"], st.extra["alpha2"]
        vscale = sp.Abs(lt.V1) + sp.Abs(lt.V2)
        pset = set(st.params)
        fsyms = [s for s in st.evaluator.features if s not in pset]
        budget = common.Budget()
        renames = common.rename_cache(st)
        veq_mp: dict[bytes, sp.Expr] = {}
        kdefect = next((why for nm, a in (("α1", alpha1), ("α2", alpha2)) if a is not None
                        for why in [rules.class_k_defect(st.nbhd, a, nm)] if why is not None), None)
        fs = _ClassSearch(st, settings, alpha1, alpha2, vscale)
        # re-evaluations once per class (its members hold the same candidates and sphere points)
        reevaluated: dict[tuple, Any] = {}
        violated: dict[tuple[float, float], bool] = {}
        models: dict[tuple, Any] = {}
        out = []
        for k, name in enumerate(st.instances):
            key = common.class_key(st, k)
            n = int(o["rows"][k])

            def result(status, n_, worst_, message, cex=None, evidence=None, k=k, name=name, n=n):
                return common.instance_result(st, self.kind, name, k, status, n_, worst_, message, cex,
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
                for j in range(arrays.KEEP):
                    m, sc = float(vals[j]), float(o["min_scale"][k, c, j])
                    if not m < math.inf:
                        continue
                    if (m, sc) not in violated:  # (the same few values for every member of a class)
                        violated[(m, sc)] = bool(verdict.violations(np.array([m]), np.array([sc]),
                                                                    settings)[0])
                    if not violated[(m, sc)]:
                        continue
                    if confirm is None:
                        confirm = budget.take(key)
                    if not confirm:
                        unconfirmed.append(f"{label} = {m:.3g} ({budget.reason})")
                        break
                    nbm = common.instance_model(st, k, models)
                    h = arrays.hist_of({x: o[f"min_{x}"][[k], c, j] for x in ("left", "right", "points")},
                                st.edges, st.instants)
                    if q == "hi":
                        # the sup norm of a PC-linear history is exact
                        N_ = sp.Float(float(o["min_norm"][k, c, j]), 30)
                        expr = alpha2.xreplace({S: N_}) - lt.V
                    else:
                        expr = st.exprs[q]
                    if (key, c, j) not in reevaluated:
                        reevaluated[(key, c, j)] = reevaluate(nbm, expr, vscale, h, settings)
                    re = reevaluated[(key, c, j)]
                    if re.violated:
                        extra = ({"reevaluation": re.detail, "sup_norm": float(N_)} if q == "hi" else
                                 {"reevaluation": re.detail, "check": f"{label} ≥ 0"})
                        cex = history_counterexample(nbm, re.history, m, re.hp_margin, re.features, extra)
                        cex = common.rename_cex(cex, model, st, k, renames)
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
                    msgs.append(f"min α2(‖φ_i−x*‖) − V_i = {rules.fmt(float(vals[0]))}")
                else:
                    if names is None:
                        names = common.feature_names(model, st, k, fsyms, renames)
                    at = rules.where_text(names, o["min_F"][k, c, 0])
                    msgs.append(f"min {label} = {rules.fmt(float(vals[0]))} at {at}")
            if res is None and kdefect is not None:
                res = result("falsified", n, None, f"falsified: the given {kdefect}; Def. 4(i) asks for α1, "
                             "α2 of class K∞", None, {"violation": kdefect})
            fs_ev = None
            if res is None and settings.search and (alpha1 is not None or alpha2 is not None):
                hit, fs_ev, fs_unconfirmed = fs.search(k)
                unconfirmed += fs_unconfirmed
                if hit is not None:
                    re, nbm_k, msg = hit
                    cex = history_counterexample(nbm_k, re.history, re.fine_margin, re.hp_margin, re.features,
                                                 {"reevaluation": re.detail})
                    res = result("falsified", n, re.hp_margin,
                                 msg + " (a history of the feature-space search of its class)",
                                 common.rename_cex(cex, model, st, k, renames), {"feature_space": fs_ev})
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
                        nbm = common.instance_model(st, k)
                        P = st.edges.size - 1
                        c_ = np.repeat(st.x_eq[[k]][:, :, None], P, axis=2)
                        eq = History(st.edges, c_, c_)
                        with mpmath.workdps(45):
                            vs = history_features_mp(nbm, eq, nbm.features.of(nbm.numeric(lt.V)))
                            veq_mp[keyb] = sp.sympify(nbm.numeric(lt.V)).xreplace(
                                {s: sp.Float(mpmath.nstr(v, 45), 45) for s, v in vs.items()}).evalf(40)
                    v_eq, how = veq_mp[keyb], "40 digits"
                if rules.bounds_equilibrium_fails(v_eq, settings):
                    res = result("falsified", 1, -abs(float(v_eq)) if v_eq.is_number else None,
                                 f"falsified: V_i(x*) = {v_eq} ≠ 0 at the constant equilibrium history "
                                 "(40-digit evaluation)", None, {"violation": f"V_i(x*) = {v_eq}"})
                kk = int(o["kk"][k])
                for j, R in enumerate(rules.BOUNDS_SPHERES):
                    if res is not None:
                        break
                    if o["sph_nonfinite"][k, j]:
                        res = result("inconclusive", kk, None,
                                     f"inconclusive: V_i1 is NaN/inf at radius {R:g} (NaN is never a pass)")
                        break
                    for q_ in range(3):
                        if not o["sph_bad_v"][k, j, q_] <= 0:
                            continue
                        nbm = common.instance_model(st, k, models)
                        own = [nbm.features.states[s] for s in st.nbhd.states]
                        X = o["sph_bad_x"][k, j, q_]
                        at = {s: sp.Float(float(X[i]), 30) for i, s in enumerate(own)}
                        if (key, j, q_) not in reevaluated:
                            reevaluated[(key, j, q_)] = nbm.numeric(lt.V1).xreplace(at).evalf(30)
                        exact = reevaluated[(key, j, q_)]
                        if exact.is_number and exact <= 0:
                            smap = common.instance_names(model, st, k)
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
                             f"V_i1 > 0 on {kk}×{len(rules.BOUNDS_SPHERES)} points of spheres r = 1e-2…1e3 "
                             f"(min V_i1/r² = {float(o['worst_pd'][k]):.3g})"]
                    gt = ", ".join(f"{R:.0e}:{v:.3g}" for R, v in zip(rules.BOUNDS_RAYS, g))
                    if not rules.bounds_radial_growth(g):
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


class _ClassSearch(common.PerClass):
    """The feature-space search of Def. 4(i) with given α's
    (:func:`certify.conditions.bounds_search.bounds_candidates`) per class of instances;
    ``search(k)`` gives ``(hit, evidence, unconfirmed)``, ``hit = (re-evaluation, instance
    model, message)``."""

    def __init__(self, st, settings: CheckSettings, alpha1, alpha2, vscale):
        super().__init__(st, settings)
        self.alpha1, self.alpha2, self.vscale = alpha1, alpha2, vscale

    def _run(self, k: int, key: tuple):
        st, settings, lt = self.st, self.settings, self.st.terms
        nbm = common.instance_model(st, k)
        x_star = st.x_star[k]  # the own output coordinates
        hist, ev = bounds_candidates(
            nbm, st.x_eq[k], st.own_output, V=lt.V, scale=self.vscale, lower=st.exprs.get("lo"),
            alpha1=self.alpha1, alpha2=self.alpha2,
            rng=settings.rng(f"local bounds/{st.representative}/{key!r}"),
            starts=settings.search_starts, iterations=settings.search_iterations)
        unconfirmed: list[str] = []
        if hist is None:
            return None, ev, unconfirmed
        for i in range(hist.batch):
            h = hist[[i]]
            tries = []
            if self.alpha1 is not None:
                tries.append((st.exprs["lo"], "V_i − α1(|φ_i(0)−x*|)"))
            if self.alpha2 is not None:
                N = sp.Float(float(rules.deviation_norm(h, st.own_output, x_star)[0]), 30)
                tries.append((self.alpha2.xreplace({S: N}) - lt.V,
                              f"α2(‖φ_i−x*‖) − V_i at ‖φ_i−x*‖ = {float(N):.6g}"))
            for expr, label in tries:
                re = reevaluate(nbm, expr, self.vscale, h, settings)
                if re.violated:
                    msg = f"falsified: {label} = {re.hp_margin:.6g} < 0 ({re.detail})"
                    return (re, nbm, msg), ev, unconfirmed
                if re.fine_margin < -re.tolerance:
                    unconfirmed.append(f"{label} = {re.fine_margin:.3g} (feature-space search; {re.detail})")
        return None, ev, unconfirmed
