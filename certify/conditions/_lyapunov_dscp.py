"""``dscp[i]``: Def. 5, the small-control property, in the non-strict reading of
:mod:`certify.conditions.lyapunov` (DESIGN.md §1 item 11)."""

from __future__ import annotations

from dataclasses import replace
from fractions import Fraction

import numpy as np
import sympy as sp

from certify.conditions import catalogue
from certify.conditions._lyapunov_common import LyapunovCondition, deviation_norm_of, with_instant_points
from certify.conditions.asymptotics import dscp_family, ray_limit
from certify.conditions.base import CheckSettings, ConditionResult, history_counterexample
from certify.conditions.reeval import reevaluate
from certify.conditions.rules import (
    DSCP_DELTAS,
    DSCP_RATE,
    dscp_curve_text,
    dscp_effort,
    dscp_samples_per_shell,
    dscp_surrogate,
    dscp_verdict,
    fmt,
)
from certify.model.features import DelayFeature, StateFeature
from certify.model.system import Model
from certify.numeric.compile import compile_quantities
from certify.numeric.history import (
    History,
    concat_histories,
    default_edges,
    evaluate_features,
    sample_histories,
    scaled_about,
)
from certify.search.engine import Evolution, falsify
from certify.search.project import Constraint, project

__all__ = ["DSCPCondition"]

#: at most this many zero sets of sub-expressions of ``b_i`` are projected onto per shell
_MAX_SETS = 8
#: histories projected onto each set per shell
_PROJ_PER_SET = 128


def _zero_set_exprs(model: Model, bs: list[sp.Expr]) -> list[sp.Expr]:
    """Sub-expressions of ``b_i`` whose zero sets are where ``|b_i|`` can be small: ``b_i``'s
    components, their factors, the arguments of ``Abs`` and the bases of powers (recursively),
    each reading a current state (projection moves ``φ(0)``) and not constant."""
    out: list[sp.Expr] = []
    seen: set[sp.Expr] = set()

    def cand(e: sp.Expr) -> None:
        e = sp.sympify(e)
        if e.is_Symbol or e.is_number or e in seen or -e in seen:
            return
        try:
            if not Constraint.reachable(model, [e]):
                return
        except Exception:  # a set we cannot read is just not sampled
            return
        seen.add(e)
        out.append(e)

    def visit(e: sp.Expr) -> None:
        if not e.free_symbols:
            return
        if isinstance(e, sp.Abs):
            cand(e.args[0])
        elif e.is_Pow:
            cand(e.base)
        elif e.is_Mul:
            for f in e.args:
                cand(f)
        for arg in e.args:
            visit(arg)

    for b in bs:
        b = model.numeric(b)
        cand(b)
        visit(b)
    out.sort(key=sp.count_ops)
    return out[:_MAX_SETS]


class DSCPCondition(LyapunovCondition):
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
        # where |b_i| is small: the zero sets of b_i's sub-expressions (random shell samples
        # never land on such thin sets; DSCP fails there first), projected onto per shell
        self.zero_sets: list[tuple[sp.Expr, Constraint]] = []
        for e in _zero_set_exprs(model, [lt.LgV1[0, k] for k in range(lt.LgV1.shape[1])]):
            try:
                self.zero_sets.append((e, Constraint.build(model, [e])))
            except Exception:  # a set that cannot be compiled is not sampled
                continue
        self._linear = [x for x in (self._linear_form(e) for e, _ in self.zero_sets) if x is not None]

    def _linear_form(self, e: sp.Expr):
        """``(e, [(feature symbol, coefficient, state index, θ)], moving index)`` where ``e`` is
        linear in point values of the deviation from ``x*`` with rational coefficients (a cone about
        ``x*``, so the ray of a history on it stays on it), else None."""
        model = self.model
        feats = model.features
        syms = sorted(e.free_symbols, key=str)
        if not syms:
            return None
        index = {st: j for j, st in enumerate(model.states)}
        centre = [model.numeric(c) for sub in model.subsystems for c in sub.equilibrium]
        rows = []
        try:
            for x in syms:
                f = feats.feature(x)
                if not isinstance(f, StateFeature | DelayFeature):
                    return None
                rows.append((x, index[f.state], 0.0 if isinstance(f, StateFeature) else -float(f.tau)))
            poly = sp.Poly(e, *syms)
            if poly.total_degree() != 1:
                return None
            at_centre = e.xreplace({x: centre[j] for x, j, _ in rows})
            if sp.simplify(at_centre) != 0:
                return None
            coefs = [poly.coeff_monomial(x) for x in syms]
            if not all(isinstance(c, sp.Rational) for c in coefs):
                return None
        except Exception:  # an expression sympy cannot read as a polynomial is not linear
            return None
        moving = [k for k, (x, j, th) in enumerate(rows) if th == 0.0 and coefs[k] != 0]
        if not moving:
            return None
        cen = [Fraction(int(sp.Rational(c).p), int(sp.Rational(c).q)) if sp.Rational(c) == c else None
               for c in centre]
        terms = [(x, Fraction(int(c.p), int(c.q)), j, th) for (x, j, th), c in zip(rows, coefs)]
        return e, terms, moving[0], cen

    def _snap(self, h: History) -> History | None:
        """``h`` (one history) moved by ~10⁻⁶ relatively so that it lies *exactly* (as the rationals
        its floats are) on a linear zero set of a sub-expression of ``b_i`` that it is near — the
        ray of a float point merely near the set leaves it (its limit is that of a generic ray).
        None where no set applies or the snapped values are not exact floats."""
        best = None
        for e, terms, mv, cen in self._linear:
            if any(cen[j] is None for _, _, j, _ in terms):
                continue
            dev = [float(h.value_at(th)[0, j]) - float(cen[j]) for _, _, j, th in terms]
            alpha = terms[mv][1]
            resid = abs(sum(float(c) * d for (_, c, _, _), d in zip(terms, dev)))
            size = max(abs(d) for d in dev) or 1.0
            if best is not None and resid / size >= best[0]:
                continue
            others = [k for k in range(len(terms)) if k != mv]
            Q = 1
            for k in others:
                Q = Q * terms[k][1].denominator // np.gcd(Q, terms[k][1].denominator)
            K = abs(alpha.numerator) * Q
            big = max([abs(dev[k]) for k in others] + [abs(dev[mv]) * float(abs(alpha))])
            if big == 0.0:
                continue
            s = Fraction(2) ** (int(np.floor(np.log2(big))) - 24)
            newdev = {}
            for k in others:
                n = round(Fraction(dev[k]) / (K * s))
                newdev[k] = K * n * s
            newdev[mv] = -sum(terms[k][1] * newdev[k] for k in others) / alpha
            vals = {k: cen[terms[k][2]] + v for k, v in newdev.items()}
            if any(Fraction(float(v)) != v for v in vals.values()):
                continue
            pts = {k: v.copy() for k, v in h.points.items()}
            ok = True
            for k, v in vals.items():
                _, _, j, th = terms[k]
                key = next((t for t in pts if abs(t - th) <= 1e-12 * max(1.0, abs(th))), None)
                if key is None:
                    ok = False
                    break
                pts[key][0, j] = float(v)
            if not ok:
                continue
            hs = History(h.edges, h.left, h.right, pts)
            exact = e.xreplace({x: sp.Rational(float(hs.value_at(th)[0, j])) for x, _, j, th in terms})
            if exact != 0:
                continue
            best = (resid / size, hs)
        return None if best is None else best[1]

    def _projected(self, hist: History, lo: float, hi: float) -> History | None:
        """Histories of the shell ``[lo, hi]`` moved onto the zero sets of :attr:`zero_sets`
        (Gauss–Newton on ``φ(0)``, rescaled into the shell, projected again); converged rows in
        the shell only."""
        got = []
        for _, con in self.zero_sets:
            h = hist
            try:
                for _ in range(2):
                    pr = project(self.model, con, h, max_iter=100)
                    h = pr.history[np.nonzero(pr.converged)[0]]
                    if not h.batch:
                        break
                    h = self._shell(h, lo, hi)
                if not h.batch:
                    continue
                pr = project(self.model, con, h, max_iter=100)
            except Exception:  # a projection that fails samples nothing
                continue
            h = pr.history
            nrm = deviation_norm_of(self.model, h, self.model.states, self.x_star)
            keep = np.nonzero(pr.converged & (nrm >= lo * (1 - 1e-6)) & (nrm <= hi * (1 + 1e-6)))[0]
            if keep.size:
                got.append(h[keep])
        if not got:
            return None
        return concat_histories(got)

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
        nrm = deviation_norm_of(self.model, hist, self.model.states, c)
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
        h = with_instant_points(self.model, hist)
        nrm = deviation_norm_of(self.model, h, self.model.states, self.x_star)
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
        n2 = deviation_norm_of(self.model, hist, self.model.states, self.x_star) ** 2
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
        norms = [float(deviation_norm_of(self.model, x, self.model.states, c)[0]) for x in seq]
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
        proj_best: list[tuple[float, History, int]] = []
        iters = max(1, settings.search_iterations // 4) if settings.search else 0
        for d in DSCP_DELTAS:
            base = with_instant_points(model, sample_histories(model, per, rng, box=unit,
                                                                edges=default_edges(model)))
            target = d * 10.0 ** (-rng.random(per))  # log-uniform in [δ/10, δ]
            hist = self._shell(base, d / 10, d, target)
            r = self.effort(hist, settings)
            nan_total += int(np.isnan(r).sum())
            total += per
            rr = np.where(np.isnan(r), -np.inf, r)
            best_h, best_r = hist[[int(np.argmax(rr))]], float(rr.max())
            # the thin sets where |b_i| is small: shell histories projected onto the zero sets
            # of b_i's sub-expressions (the shell's sup is taken over them too)
            proj = self._projected(hist[: min(per, _PROJ_PER_SET)], d / 10, d) if self.zero_sets else None
            if proj is not None and proj.batch:
                pr_r = self.effort(proj, settings)
                nan_total += int(np.isnan(pr_r).sum())
                total += proj.batch
                pr_rr = np.where(np.isnan(pr_r), -np.inf, pr_r)
                k = int(np.argmax(pr_rr))
                proj_best.append((float(pr_rr[k]), proj[[k]], len(curve)))
                if pr_rr[k] > best_r:
                    best_h, best_r = proj[[k]], float(pr_rr[k])
            if iters:
                # search on a smooth surrogate of r_i (defined also where a_i ≤ 0, and = relative
                # a_i where b_i ≡ 0), then score the end points with r_i itself; started from the
                # projected histories too
                pool = hist if proj is None or not proj.batch else concat_histories([hist, proj])
                surrogate = self._surrogate(pool, settings)
                surrogate = np.where(np.isnan(surrogate), -np.inf, surrogate)
                starts = pool[np.argsort(-surrogate)[: max(1, settings.search_starts // 4)]]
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
        # the rays followed: the worst histories of the last three shells and the worst projected
        # ones (snapped exactly onto a linear zero set where one applies: the ray of a point merely
        # near the set leaves it), worst first — never only a ray that is not the worst found
        n = len(DSCP_DELTAS)
        cands = [(curve[n - 1 - k], worst_h[n - 1 - k], n - 1 - k) for k in range(3)]
        for rv, h, shell in proj_best:
            if shell >= n - 4:
                snapped = self._snap(h)
                if snapped is not None:
                    cands.append((rv, snapped, shell))
        # worst first (+inf before any finite value), the smaller shell first among equals
        cands.sort(key=lambda t: (-(t[0] if not np.isnan(t[0]) else -np.inf), -t[2]))
        cands = cands[:6]
        fam_h = [h for _, h, _ in cands]
        fam = dscp_family(model, self.a, self.bnorm, self.terms.scale, fam_h, settings)
        ev["rays"] = fam.reason
        # a sup that is +inf (b_i = 0 < a_i) or non-finite on some shell is never a pass: smaller
        # shells that read 0 may read it under the tolerance
        nonfinite = [DSCP_DELTAS[k] for k, c in enumerate(curve) if not np.isfinite(c)]
        if verdict.status == "passed" and nonfinite and not fam.falsified:
            return self._result("inconclusive", total, None,
                                f"inconclusive: sup r(δ) = {txt} reads +inf (b_i = 0 < a_i, or both below "
                                "the tolerance) on the shells δ = "
                                f"{', '.join(f'{x:.0e}' for x in nonfinite)}; "
                                f"smaller shells reading less is no limit (along the rays: {fam.reason})",
                                None, ev)
        if verdict.status == "passed" and not fam.falsified and not fam.blocked:
            return self._result("passed", total, -float(curve[-1]),
                                f"passed: sup r_i over shells ‖φ‖∈[δ/10,δ] falls towards 0 at the rate "
                                f"of a pass ({total} histories, {iters} search steps per shell): {txt}; "
                                f"along the worst ray: {fam.reason}", None, ev)
        if fam.falsified:
            re, k = fam.reevaluation, cands[fam.index or 0][2]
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
