"""Sliding-functional conditions of Theorem 3: eqs. (16), (17) and regularity of (15).

* ``sliding.boundary[i]`` (eq. (16)): ``U_i(φ)² ≥ U_i(ξ)²`` for ``φ ∈ ∂S``, ``ξ`` the
  model's initial history (``Subsystem.initial``; its features are computed by
  adaptive quadrature of the given expressions, not from a sampled grid).  Samples are
  projected onto ``h_j = 0`` (:func:`certify.search.project.project`).  Reciprocal
  barriers make ``U = V + κB`` infinite on ``∂S``: where ``U`` overflows there, the
  margin is taken as ``+inf`` *only* by a stated limit argument (``|U|`` increasing
  and above ``|U(ξ)|`` along ``h_j = 10^{-2}, …, 10^{-12}``); otherwise it is NaN
  (never a pass).
* ``sliding.manifold[i]`` (eq. (17)): ``{φ ∈ S : U_i(φ) = 0} ⊂ Int(S)``.  Roots of
  ``U_i`` are found by projection from samples of ``S``; ``min_j h_j`` is checked there,
  and joint roots of ``U_i = 0 = h_j`` are searched directly: by projecting ``φ(0)``, and
  over the achievable feature set (:mod:`certify.search.feature_space`: point values at every
  instant and integrals, which moving ``φ(0)`` cannot change), minimising
  ``U_i² + (min_j h_j)²``.  A joint root confirmed at 40 digits (Newton in mpmath on
  ``{U_i = 0 = h_j}``, or on a factor of ``U_i`` for a zero of high order,
  :mod:`certify.conditions.reeval`) falsifies; a near-root that 40 digits do not confirm
  leaves (17) inconclusive.  When no root is found the result says the set appears empty.
  Barriers whose ``h_j`` reads no current state cannot be reached by projection: S is
  sampled without its near-∂S share for them and (16) says their pieces were not sampled.
* ``sliding.regularity[i]``: ``G_i(φ) ≠ 0`` on ``S`` so (15) is defined.  Roots of
  ``G_i`` are searched by projection, from the first 1,000 samples and then (when they give
  no root confirmed at 40 digits) from all of them; ``‖G_i‖ / (‖H_i‖‖g_i‖)`` is reported.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from functools import partial

import numpy as np
import scipy.integrate as si
import scipy.optimize as so
import sympy as sp

from certify.conditions import catalogue
from certify.conditions.barrier import (
    GRID,
    SampledCondition,
    in_box,
    interior_samples,
)
from certify.conditions.base import CheckSettings, Condition, ConditionResult, history_counterexample
from certify.conditions.inprocess import InProcessProof, attempt, proof_evidence
from certify.conditions.reeval import point_variables, reevaluate
from certify.model.features import (
    THETA,
    DelayFeature,
    DoubleIntegralFeature,
    IntegralFeature,
    StateFeature,
)
from certify.model.system import Model
from certify.numeric.compile import compile_quantities
from certify.numeric.history import History, concat_histories, evaluate_features, integral_spec
from certify.search.feature_space import (
    FS_ITERATIONS,
    branches,
    feature_space_text,
    guarded_search,
    merge_evidence,
    unsearched_verdict,
)
from certify.search.project import Constraint, project

__all__ = ["SlidingBoundary", "SlidingManifold", "SlidingRegularity", "conditions",
           "initial_features"]


def initial_features(model: Model, symbols: list[sp.Symbol]) -> np.ndarray:
    """Feature values of the initial history ``ξ`` (Thm. 3), ``(len(symbols), 1)``.

    Point values are the given expressions at the instant; integrals use adaptive
    quadrature (:func:`scipy.integrate.quad`) of the integrand with ``ξ`` substituted.
    """
    xi = {sym: e for sub in model.subsystems for sym, e in zip(sub.symbols, sub.initial)}
    out = np.empty((len(symbols), 1))
    for r, sym in enumerate(symbols):
        feat = model.features.feature(sym)
        if isinstance(feat, StateFeature):
            out[r, 0] = float(model.numeric(xi[sym]).subs(THETA, 0))
        elif isinstance(feat, DelayFeature):
            s = model.features.states[feat.state]
            out[r, 0] = float(model.numeric(xi[s]).subs(THETA, -feat.tau))
        else:
            if isinstance(feat, IntegralFeature):
                q, a, b = feat.integrand, feat.a, feat.b
            else:
                assert isinstance(feat, DoubleIntegralFeature)
                q, a, b = (THETA + feat.tau) * feat.integrand, -feat.tau, sp.Integer(0)
            q = model.numeric(q.xreplace(xi))
            fn = sp.lambdify(THETA, q, modules="math")
            val, _err = si.quad(fn, float(a), float(b), epsabs=1e-13, epsrel=1e-12, limit=200)
            out[r, 0] = val
    return out


class _SlidingCondition(SampledCondition):
    subject_kind = "subsystem"

    def __init__(self, model: Model, sub: str):
        super().__init__(model, sub)
        self.terms = model.derived.sliding[sub]
        self.hs = {b.name: b.h for b in model.barriers}
        self.evh = compile_quantities({k: e for k, e in self.hs.items()}, model.values,
                                      model.features.symbols())

    def h_values(self, hist: History) -> np.ndarray:
        """``(B, K)`` values of every barrier's ``h`` (K = 0 without barriers)."""
        if not self.hs:
            return np.zeros((hist.batch, 0))
        out = self.evh(evaluate_features(self.model, hist, self.evh.features))
        return np.stack([np.broadcast_to(out[k], (hist.batch,)) for k in self.hs], axis=1)

    def projectable(self, exprs: Sequence[sp.Expr]) -> bool:
        """Whether ``{exprs = 0}`` can be reached by moving ``φ(0)`` (:meth:`Constraint.reachable`)."""
        return Constraint.reachable(self.model, exprs)

    def in_S(self, hist: History, tol: float = 1e-12) -> np.ndarray:
        h = self.h_values(hist)
        ok = np.all(np.isfinite(h) & (h >= -tol * (1 + np.abs(h))), axis=1)
        return ok & in_box(hist.value_at(0.0), self.box)

    #: Gauss–Newton budget of the projections onto ``{U_i = 0}`` and ``{G_i = 0}`` (stated in
    #: the messages; converging rows converge in a few steps, the others drift for all of it)
    PROJECTION_STEPS = 50

    def s_samples(self, n: int, rng: np.random.Generator) -> History:
        """``n`` samples of ``S`` in ``Int(S)`` (some near ``∂S``) plus ``n/4`` on ``∂S``, split
        evenly over the pieces ``h_k = 0`` (was ``n/4`` per piece: ``5n`` for 20 barriers)."""
        names = [k for k in self.hs if self.projectable([self.hs[k]])]
        # the near-∂S share of interior_samples moves φ(0) to h_k = d for every barrier: a
        # barrier whose h reads no current state cannot be reached so, and S is then sampled
        # without that share (its pieces of ∂S are searched in feature space by (17))
        inner = interior_samples(self.model, n, rng,
                                 **({} if len(names) == len(self.hs) else {"near_fraction": 0.0}))
        parts = [inner]
        on = inner[: max(n // 4, 1)]
        for name, idx in zip(names, np.array_split(np.arange(on.batch), max(len(names), 1))):
            if not idx.size:
                continue
            p = project(self.model, Constraint.build(self.model, [self.hs[name]]), on[idx])
            keep = p.converged & self.in_S(p.history)
            if keep.any():
                parts.append(p.history[np.nonzero(keep)[0]])
        parts = [p for p in parts if p.batch]
        return concat_histories(parts) if parts else inner

    def shared_s_samples(self, settings: CheckSettings) -> History:
        """:meth:`s_samples` from one stream per ``(model, seed, n)``, shared by every
        subsystem's (17) and regularity check (the same set ``S``)."""
        key = (id(self.model), settings.seed, settings.samples)
        hit = _S_SAMPLES.get(key)
        if hit is not None and hit[0]() is self.model:
            return hit[1]
        out = self.s_samples(settings.samples, CheckSettings(seed=settings.seed).rng("S"))
        _S_SAMPLES[key] = (weakref.ref(self.model), out)
        return out


#: S samples per (model, seed, n), shared by every ``sliding.manifold/regularity[i]``
_S_SAMPLES: dict[tuple[int, int, int], tuple[weakref.ref, History]] = {}
#: ∂S samples per (model, seed, n), shared by every ``sliding.boundary[i]`` (same domain)
_BOUNDARY: dict[tuple[int, int, int], tuple[weakref.ref, History]] = {}


class SlidingBoundary(_SlidingCondition):
    """``sliding.boundary[i]``: Thm. 3, eq. (16) on ``∂S``."""

    kind = "sliding.boundary"
    ref = catalogue.ref(kind)
    search_hold_current = True
    empty_message = "no history on ∂S was found in the region (projection onto h = 0 failed)"

    def __init__(self, model: Model, sub: str):
        super().__init__(model, sub)
        U = self.terms.U
        self.evU = compile_quantities({"U": U}, model.values, model.features.symbols())
        F0 = initial_features(model, list(self.evU.features))
        self.U_xi = float(self.evU(F0)["U"][0]) if self.evU.features else float(
            self.evU({})["U"])
        self.limit_notes = 0

    def margin_expr(self) -> tuple[sp.Expr, sp.Expr]:
        c = sp.Float(self.U_xi, 17) ** 2
        return self.terms.U**2 - c, self.terms.U**2 + c

    def margin(self, hist: History, *, nodes: int = 6) -> tuple[np.ndarray, np.ndarray]:
        B = hist.batch
        U = np.broadcast_to(self.evU(evaluate_features(self.model, hist, self.evU.features,
                                                       nodes=nodes))["U"], (B,)).astype(float)
        with np.errstate(all="ignore"):
            m = U**2 - self.U_xi**2
            s = U**2 + self.U_xi**2
        bad = ~np.isfinite(m) | (np.abs(U) > 1e150)
        if bad.any():
            m, s = m.copy(), s.copy()
            lim = self._limit(hist[np.nonzero(bad)[0]])
            m[bad] = np.where(lim, np.inf, np.nan)
            s[bad] = np.where(lim, 0.0, np.nan)
        return m, s

    def _limit(self, hist: History) -> np.ndarray:
        """``|U| → ∞`` approaching ``∂S`` from inside along ``h_j = 10^{-2..-12}``."""
        h = self.h_values(hist)
        j = np.argmin(np.abs(h), axis=1)
        d = 10.0 ** -np.arange(2, 13, 2)
        names = list(self.hs)
        B, D = hist.batch, d.size
        out = np.zeros(B, dtype=bool)
        for jj, name in enumerate(names):  # one batched Newton per barrier
            sel = np.nonzero(j == jj)[0]
            if not sel.size or not self.projectable([self.hs[name]]):
                continue
            seq = hist[np.repeat(sel, D)]
            pr = project(self.model, Constraint.build(self.model, [self.hs[name]]), seq,
                         targets=np.tile(d, sel.size)[:, None], max_step=1.0, tol=1e-12, max_iter=60)
            moved, conv = pr.history, pr.converged
            U = np.abs(self.evU(evaluate_features(self.model, moved, self.evU.features))["U"])
            U = np.broadcast_to(U, (seq.batch,)).reshape(sel.size, D)
            ok = conv.reshape(sel.size, D).all(axis=1) & np.isfinite(U).all(axis=1)
            with np.errstate(invalid="ignore"):  # inf − inf rows are already not ok
                ok &= np.all(np.diff(U, axis=1) > 0, axis=1) & (U[:, 0] >= abs(self.U_xi))
            out[sel] = ok
        self.limit_notes += int(out.sum())
        return out

    def prepare(self, hist: History) -> History:
        parts = self._onto_pieces((h, hist) for h in self.hs.values())
        return concat_histories(parts) if parts else hist[:0]

    def _onto_pieces(self, pieces: Iterable[tuple[sp.Expr, History]]) -> list[History]:
        """Each batch projected onto its piece ``h = 0`` of ``∂S``, kept where it converged in ``S``."""
        parts = []
        for h, hist in pieces:
            if not self.projectable([h]):
                continue  # not reachable by moving φ(0): check() says this piece was not sampled
            p = project(self.model, Constraint.build(self.model, [h]), hist)
            keep = p.converged & self.in_S(p.history)
            if keep.any():
                parts.append(p.history[np.nonzero(keep)[0]])
        return parts

    def domain_samples(self, n: int, rng: np.random.Generator) -> History:
        if not self.hs:
            return interior_samples(self.model, 0, rng)
        return self._split_onto_boundary(interior_samples(self.model, n, rng, near_fraction=0.0))

    def _split_onto_boundary(self, inner: History) -> History:
        """``∂S = ⋃_k {h_k = 0} ∩ S``: the ``n`` samples are split evenly over the ``K``
        pieces, chunk ``k`` projected onto ``h_k = 0`` — ``n`` histories of ``∂S`` in all, the
        stated per-condition budget (projecting every sample onto every piece drew ``K·n``:
        400 000 for the robots' 20 barriers)."""
        names = list(self.hs)
        chunks = np.array_split(np.arange(inner.batch), len(names))
        parts = self._onto_pieces((self.hs[name], inner[idx]) for name, idx in zip(names, chunks) if idx.size)
        return concat_histories(parts) if parts else inner[:0]

    def _domain(self, settings: CheckSettings, rng: np.random.Generator) -> History:
        # ∂S is the same for every subsystem's (16): one stated sample of it per (model, seed, n)
        if not self.hs:
            return interior_samples(self.model, 0, rng)
        key = (id(self.model), settings.seed, settings.samples)
        hit = _BOUNDARY.get(key)
        if hit is not None and hit[0]() is self.model:
            return hit[1]
        inner = interior_samples(self.model, settings.samples, CheckSettings(seed=settings.seed).rng("∂S"),
                                 near_fraction=0.0)
        out = self._split_onto_boundary(inner)
        _BOUNDARY[key] = (weakref.ref(self.model), out)
        return out

    def check(self, settings: CheckSettings) -> ConditionResult:
        if not self.hs:
            return self._result("passed", 0, None, "no barriers: ∂S is empty, (16) holds vacuously")
        self.limit_notes = 0
        res = super().check(settings)
        msg = res.message + f"; U(ξ) = {self.U_xi:.6g}"
        if self.limit_notes:
            msg += (f"; on {self.limit_notes} boundary histories U overflows and the margin is "
                    "+inf by the limit |U| → ∞ (increasing along h = 1e-2 … 1e-12)")
        if self._xi_outside():
            msg += "; note: ξ is not in Int(S) (Thm. 3 assumes it is)"
        unreached = [k for k, h in self.hs.items() if not self.projectable([h])]
        if unreached and res.status in ("passed", "inconclusive"):
            return replace(res, status="inconclusive", message=(
                f"inconclusive: the pieces h = 0 of ∂S for {', '.join(unreached)} were not sampled (their h "
                f"reads no current state, and ∂S is reached by moving φ(0)); on the other pieces: {msg}"))
        return replace(res, message=msg)

    def _xi_outside(self) -> bool:
        ev = self.evh
        F0 = initial_features(self.model, list(ev.features))
        out = ev(F0) if ev.features else ev({})
        return any(not float(np.asarray(out[k]).ravel()[0]) > 0 for k in self.hs)


class SlidingManifold(_SlidingCondition):
    """``sliding.manifold[i]``: Thm. 3, eq. (17): ``{φ ∈ S : U_i = 0} ⊂ Int(S)``."""

    kind = "sliding.manifold"
    ref = catalogue.ref(kind)

    #: starts of :meth:`shared_s_samples` projected onto ``{U_i = 0}`` first.  When none
    #: reaches it in S, the exact argument of :func:`certify.prove.sliding.prove_sliding`
    #: (``U_i > 0`` termwise, or an arb cover showing ``U_i ≠ 0``) runs before the rest; proved
    #: and re-verified, it settles (17) without projecting every start onto ``{U_i = 0}`` and
    #: onto ``{U_i = 0 = h_j}`` for every barrier (21 projections of the whole sample for the
    #: robots, where nothing is there to find).  Otherwise the check runs exactly as without it.
    PROBE = 1000

    #: Gauss–Newton steps of the float refinement of a joint-root candidate onto ``{U_i = 0 = h_j}``
    #: before the 40-digit Newton: at a zero of order m Gauss–Newton is linear (factor (m−1)/m a
    #: step), so a 6th-order zero needs ~200 steps from 0.05 away to reach float round-off
    REFINE_STEPS = 300
    #: 40-digit Newton rounds of :func:`reevaluate` (60 steps each) on a candidate, each from where
    #: the last stopped: a high-order zero converges linearly at 40 digits too
    NEWTON_ROUNDS = 3
    #: candidates (lowest float ‖(U, h_j)‖ first, at most ``LOOSE``) refined at 40 digits
    CONFIRM = 3
    LOOSE = 1e-3
    #: a candidate with ``‖(U, h_j)‖ ≤ NEAR`` (floats, absolute) that 40 digits do not confirm
    #: leaves (17) undecided: a passed would rest on the search missing it
    NEAR = 1e-8
    #: with at most this many barriers each ``h_j`` is also searched on its own
    PER_BARRIER = 4

    def check(self, settings: CheckSettings) -> ConditionResult:
        model, U = self.model, self.terms.U
        base = self.shared_s_samples(settings)
        if not self.hs:
            return self._result("passed", base.batch, None, "no barriers: S is the whole space "
                                "and Int(S) = S, so (17) holds")
        on_U = self.projectable([U])
        if base.batch > self.PROBE and on_U:
            p = project(model, Constraint.build(model, [U]), base[: self.PROBE],
                        max_iter=self.PROJECTION_STEPS)
            if not (p.converged & self.in_S(p.history)).any():
                proof = self._nonvanishing()
                if proof.holds:
                    return self._proved(proof, base)
        roots = self._roots(base) if on_U else base[:0]
        # joint roots U = 0 = h_j, from the samples and from the roots found
        slow: list[tuple[float, str, History]] = []
        for name in self.hs:
            if not self.projectable([U, self.hs[name]]):
                continue  # not reachable by moving φ(0): the feature-space search covers it
            start = concat_histories([base[: min(base.batch, 400)], roots]) if roots.batch else base
            q = project(model, Constraint.build(model, [U, self.hs[name]]), start,
                        max_iter=self.PROJECTION_STEPS)
            cand = np.nonzero(q.converged & self.in_S(q.history))[0]
            for idx in cand[:5]:
                r = reevaluate(model, self.hs[name], sp.Integer(1), q.history[int(idx)], settings,
                               constraint=[U], variables=self._vars(U))
                if r.constraint_residual is not None and abs(r.hp_margin) <= 1e-25:
                    return self._joint_falsified(name, r, base.batch)
            # Newton on U alone keeps h_j at its float value (~1e-17): the joint Newton below
            # puts both at 0 in every point value they read
            slow += [(float(q.residual[k]), name, q.history[int(k)]) for k in cand[:2]]
            # rows still moving after the budget (Gauss–Newton is linear at a high-order zero)
            # are refined further with the feature-space candidates
            res = np.where(~q.converged & self.in_S(q.history, tol=1e-6) & np.isfinite(q.residual),
                           q.residual, np.inf)
            slow += [(float(res[k]), name, q.history[int(k)]) for k in np.argsort(res)[:2]
                     if res[k] <= self.LOOSE]
        # the rows nearest the joint sets only: each is refined and may be re-evaluated
        slow = sorted(slow, key=lambda t: t[0])[: 2 * self.CONFIRM]
        hit, fs, near = self._joint_search([(n, h) for _, n, h in slow], settings, base.batch)
        if hit is not None:
            return hit
        text = feature_space_text(fs) if fs else ""
        if roots.batch == 0:
            status, msg = "passed", (f"no root of U found in S from {base.batch} starts "
                                     f"(≤ {self.PROJECTION_STEPS} Gauss–Newton steps each){text}: the set "
                                     "{U = 0} ∩ S appears empty, (17) holds vacuously on this evidence")
            if not on_U:
                msg = ("U reads no current state, so no start was projected onto {U = 0}; no joint root "
                       f"of U = 0 = h_j found{text}")
            worst, extra = None, {}
        else:
            h = self.h_values(roots).min(axis=1)
            i = int(np.argmin(h))
            status = "passed" if h[i] > 1e-8 else "inconclusive"
            worst, extra = float(h[i]), {"roots": int(roots.batch)}
            found = (f"{roots.batch} roots of U found in S; min_j h_j there = {h[i]:.6g} at "
                     f"φ(0) = {np.array2string(roots.value_at(0.0)[i], precision=6)}")
            msg = found + ("" if status == "passed" else " (too close to ∂S to decide)") + text
        if near:
            # the search came within NEAR of a joint root it could not confirm: not a pass
            status, msg = "inconclusive", (
                f"inconclusive: {near} candidate(s) on ∂S with ‖(U, h_j)‖ ≤ {self.NEAR:g} in floats were not "
                f"confirmed by Newton at 40 digits, so U may vanish on ∂S there (joint roots searched by "
                f"projection{text}); {found if roots.batch else 'no root of U found in S by projection'}")
        status, msg = unsearched_verdict(status, msg, fs)
        extra.update({"feature_space": fs} if fs else {})
        return self._result(status, base.batch, worst, msg, extra)

    def _roots(self, base: History) -> History:
        """The starts projected onto ``{U = 0}`` that converged in S."""
        p = project(self.model, Constraint.build(self.model, [self.terms.U]), base,
                    max_iter=self.PROJECTION_STEPS)
        roots = p.history[np.nonzero(p.converged)[0]] if p.converged.any() else base[:0]
        return roots[np.nonzero(self.in_S(roots))[0]] if roots.batch else roots

    def _joint_falsified(self, name: str, r, drawn: int, joint: bool = False) -> ConditionResult:
        """(17) falsified at a joint root of ``U = 0 = h_j`` confirmed at 40 digits (``joint``:
        ``h_j`` was part of the Newton system, so it is 0 there; else the re-evaluated margin is
        ``h_j``)."""
        hist = r.history
        ce = history_counterexample(self.model, hist, 0.0, r.hp_margin, r.features,
                                    {"U_residual": r.constraint_residual, "barrier": name,
                                     "detail": r.detail}, per_piece=GRID)
        return self._result(
            "falsified", drawn, 0.0,
            f"U = 0 on ∂S: at φ(0) = {np.array2string(hist.value_at(0.0)[0], precision=8)} "
            f"U = 0 (Newton at 40 digits, residual {r.constraint_residual:.1e}) and "
            + (f"h[{name}] = {r.hp_margin:.1e}" if not joint else
               f"h[{name}] = 0 jointly (|U| = {abs(r.hp_margin):.1e} there at 40 digits)")
            + ", so the sliding set is not inside Int(S)",
            {"violation": True}, ce)

    # ------------------------------------------------------------------ joint roots in feature space
    def _searches(self) -> list[tuple[str, sp.Expr, tuple[sp.Expr, ...]]]:
        """``(label, objective, positive)`` of the feature-space searches for ``U = 0 = h_j``.

        ``U² + (min_j h_j)²`` vanishes exactly on ``{U = 0} ∩ ∂S`` (``min_j h_j = 0`` is every
        ``h_j ≥ 0`` with one of them 0), so one search covers every piece of ∂S and its corners;
        with few barriers each ``U² + h_j²`` is searched too, the other ``h_k`` kept ``> 0``."""
        U, hs = self.terms.U, self.hs
        lowest = sp.Min(*hs.values()) if len(hs) > 1 else next(iter(hs.values()))
        out = [("∂S", U**2 + lowest**2, ())]
        if 1 < len(hs) <= self.PER_BARRIER:
            out += [(k, U**2 + h**2, tuple(g for j, g in hs.items() if j != k)) for k, h in hs.items()]
        return out

    def _joint_search(self, slow: list[tuple[str, History]], settings: CheckSettings, drawn: int
                      ) -> tuple[ConditionResult | None, dict, int]:
        """Joint roots of ``U = 0 = h_j``: first the projection rows in ``slow``, then a search over
        the achievable feature set (point values at every instant and integrals,
        :func:`certify.search.feature_space.guarded_search`) — projection moves ``φ(0)`` only, so
        it cannot reach a root that needs an integral or a delayed value elsewhere.  Candidates
        are refined in floats, then confirmed by Newton at 40 digits; ``(falsified, evidence of
        the search (``{}`` when the rows settled it), near-roots not confirmed)``."""
        hit, near = self._confirm_best(slow, settings, drawn)
        if hit is not None:
            return hit, {}, 0
        cands: list[tuple[str, History]] = []
        names, evidence = list(self.hs), []
        for label, objective, positive in self._searches():
            hist, ev = guarded_search(self.model, objective, sp.Integer(1),
                                      settings.rng(f"{self.id}/joint-roots/{label}"), positive=positive,
                                      starts=settings.search_starts,
                                      iterations=min(FS_ITERATIONS, settings.search_iterations))
            evidence.append(ev)
            for k in range(hist.batch if hist is not None else 0):
                one = hist[k]
                name = label if label in self.hs else names[int(np.argmin(np.abs(self.h_values(one)[0])))]
                cands += [(name, v) for v in self._variants(name, one)]
        hit, more = self._confirm_best(cands, settings, drawn)
        return hit, merge_evidence(evidence), (0 if hit is not None else near + more)

    def _confirm_best(self, cands: list[tuple[str, History]], settings: CheckSettings, drawn: int
                      ) -> tuple[ConditionResult | None, int]:
        """The :attr:`CONFIRM` candidates of lowest float ``‖(U, h_j)‖`` after :meth:`_refine_float`
        (at most :attr:`LOOSE`) tried by :meth:`_confirm`: falsified at the first confirmed, and
        how many near-roots (``≤ NEAR``) were not confirmed."""
        scored = []
        for name, h in cands:
            h = self._refine_float(self.terms.U, name, h)
            scored.append((self._joint_residual(name, h), name, h))
        scored.sort(key=lambda t: t[0])
        near = 0
        for res, name, h in scored[: self.CONFIRM]:
            if not res <= self.LOOSE:
                break
            r, moved = self._confirm(name, h, settings)
            if r is not None:
                return self._joint_falsified(name, r, drawn, joint=True), 0
            near += int(min(res, self._joint_residual(name, moved)) <= self.NEAR)
        return None, near

    def _joint_residual(self, name: str, hist: History) -> float:
        """``‖(U, h_j)‖`` in floats at one history (``inf`` outside S or the region)."""
        ev = self._evU()
        U = float(np.asarray(ev(evaluate_features(self.model, hist, ev.features))["U"]).ravel()[0]) \
            if ev.features else float(np.asarray(ev({})["U"]).ravel()[0])
        h = float(self.h_values(hist)[0, list(self.hs).index(name)])
        ok = bool(self.in_S(hist, tol=1e-6)[0]) and self._points_in_box(hist)
        r = float(np.hypot(U, h))
        return r if ok and np.isfinite(r) else np.inf

    def _evU(self):
        ev = getattr(self, "_ev_U", None)
        if ev is None:
            ev = self._ev_U = compile_quantities({"U": self.terms.U}, self.model.values,
                                                 self.model.features.symbols())
        return ev

    def _points_in_box(self, hist: History) -> bool:
        """Every point value of the history in the region (a Newton step may move a delayed one out)."""
        lo, hi = self.box
        return all(bool(np.all((v >= lo) & (v <= hi))) for v in hist.points.values())

    def _refine_float(self, f: sp.Expr, name: str, hist: History) -> History:
        """Gauss–Newton on ``φ(0)`` onto ``{f = 0 = h_j}`` for :attr:`REFINE_STEPS` steps, kept
        whether or not it converged (the 40-digit Newton decides)."""
        cons = [f, self.hs[name]]
        if not self.projectable(cons):
            return hist
        return project(self.model, Constraint.build(self.model, cons), hist,
                       max_iter=self.REFINE_STEPS, box=self.box).history

    def _factors(self) -> list[sp.Expr]:
        """``U`` and, when its numerator factors or has a repeated factor, each real factor:
        a zero of a factor where the denominator is finite is a zero of ``U``, and a factor has
        a zero of lower order (``((x−1)² + y²)³``: Newton on ``U`` is linear with factor 5/6, and
        its Jacobian falls below the 40-digit cut long before ``h_j`` is 10^-25)."""
        out = getattr(self, "_U_factors", None)
        if out is None:
            U = self.terms.U
            out = [U]
            if sp.count_ops(self.model.numeric(U)) <= 400:  # factoring a large U costs more than it finds
                try:
                    out += [b[0] for b in branches(self.model, [U]) if b != (U,)]
                except (sp.PolynomialError, ValueError, TypeError, NotImplementedError):
                    pass
            self._U_factors = out
        return out

    def _confirm(self, name: str, hist: History, settings: CheckSettings):
        """Newton at 40 digits onto ``{f = 0 = h_j}`` for ``f`` = ``U`` or a factor of it
        (:meth:`_factors`), in every point value the two read (current and delayed: a PC
        history's point values are free), :attr:`NEWTON_ROUNDS` rounds; the re-evaluation of ``U``
        when Newton converged and ``U`` is 0 to 10^-25 at 40 digits on a history of S in the region,
        else ``None`` — and the history where the last attempt stopped."""
        r, moved = self._confirm_on(self.terms.U, name, hist, settings)
        # the factors (factoring costs) only when U itself is not confirmed
        for f in self._factors()[1:] if r is None else ():
            r, _ = self._confirm_on(f, name, hist, settings)
            if r is not None:
                return r, r.history
        return (r, r.history) if r is not None else (None, moved)

    def _confirm_on(self, f: sp.Expr, name: str, hist: History, settings: CheckSettings):
        """:meth:`_confirm` with one ``f``: ``(re-evaluation or None, where Newton stopped)``."""
        start = hist if f is self.terms.U else self._refine_float(f, name, hist)
        cons = [f, self.hs[name]]
        variables = point_variables(self.model, cons)
        if not variables:
            return None, start
        cur = start
        for _ in range(self.NEWTON_ROUNDS):
            r = reevaluate(self.model, self.terms.U, sp.Integer(1), cur, settings, constraint=cons,
                           variables=variables)
            cur = r.history
            if r.constraint_residual is not None:
                break
        if (r.constraint_residual is not None and abs(r.hp_margin) <= 1e-25
                and bool(self.in_S(cur)[0]) and self._points_in_box(cur)):
            return r, cur
        return None, cur

    def _variants(self, name: str, hist: History) -> list[History]:
        """The realized history and histories constant on ``[−Δ, 0)``: one with the same
        integrals (the values of the states the integrands read solved by least squares), one
        polished by least squares on ``(U, h_j)`` in those values and the point values, and the
        polished one with its values rounded to the grids ``2^−k``.  The 40-digit Newton moves
        point values only, so where ``U`` vanishes only at an integral value (``(∫x − 1.5)²``) the
        history must meet it exactly: the search meets it to its step, a constant 1.5 exactly."""
        model = self.model
        feats = model.features
        exprs = [self.terms.U, *self.hs.values()]
        used = set().union(*(model.numeric(e).free_symbols for e in exprs))
        ints = [x for x in feats.symbols() if x in used
                and isinstance(feats.feature(x), IntegralFeature | DoubleIntegralFeature)]
        read = set().union(set(), *(model.numeric(integral_spec(feats.feature(x))[0]).free_symbols
                                    for x in ints))
        cols = [j for j, v in enumerate(model.state_symbols) if v in read]
        if not cols:
            return [hist]
        lo, hi = (np.asarray(b, float) for b in self.box)
        n, keys = lo.size, sorted(hist.points)
        centre = (lo + hi) / 2
        k_h = list(self.hs).index(name)
        ev = self._evU()

        def build(z: np.ndarray) -> History:
            x = centre.copy()
            x[cols] = z[: len(cols)]
            arr = np.broadcast_to(x[None, :, None], (1, n, 1))
            pts = {t: z[len(cols) + i * n: len(cols) + (i + 1) * n][None, :] for i, t in enumerate(keys)}
            return History(np.array([float(hist.edges[0]), 0.0]), arr, arr.copy(), pts)

        def integrals(z: np.ndarray) -> np.ndarray:
            return evaluate_features(model, build(z), ints)[:, 0]

        def joint(z: np.ndarray) -> np.ndarray:
            h = build(z)
            U = np.asarray(ev(evaluate_features(model, h, ev.features))["U"], float).ravel()[:1]
            out = np.array([U[0] if U.size else np.nan, self.h_values(h)[0, k_h]])
            return np.where(np.isfinite(out), out, 1e6)

        target = evaluate_features(model, hist, ints)[:, 0]
        p0 = np.concatenate([hist.points[t][0] for t in keys]) if keys else np.zeros(0)
        zlo = np.concatenate([lo[cols], np.tile(lo, len(keys))])
        zhi = np.concatenate([hi[cols], np.tile(hi, len(keys))])
        out = [hist]
        try:
            fit = so.least_squares(lambda v: integrals(np.concatenate([v, p0])) - target, centre[cols],
                                   bounds=(lo[cols], hi[cols]), xtol=1e-15, ftol=1e-15, gtol=1e-15,
                                   max_nfev=100).x
            z0 = np.clip(np.concatenate([fit, p0]), zlo, zhi)
            z = so.least_squares(joint, z0, bounds=(zlo, zhi), xtol=1e-15, ftol=1e-15, gtol=1e-15,
                                 max_nfev=200).x
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            return out
        seen: set[tuple[float, ...]] = set()
        for cand in [z0, z] + [np.concatenate([np.clip(np.round(z[: len(cols)] * 2.0**k) / 2.0**k,
                                                        lo[cols], hi[cols]), z[len(cols):]])
                               for k in (1, 2, 4, 8, 16, 24, 32)]:
            if tuple(cand) not in seen:
                seen.add(tuple(cand))
                out.append(build(cand))
        return out

    def _nonvanishing(self) -> InProcessProof:
        """``{U_i = 0} ∩ S ∩ region = ∅`` by the prover of ``certify prove``, re-verified."""
        # the provers load flint: only when the probe found no root
        from certify.prove.sliding import prove_sliding

        return attempt(self.model, lambda: prove_sliding(self.model, self.subject, [self.kind])[0])

    def _proved(self, proof: InProcessProof, base: History) -> ConditionResult:
        claim, drawn = proof.claim, base.batch
        sampling = (f"the first {self.PROBE} of the {drawn} histories of S were projected onto {{U = 0}} "
                    f"(≤ {self.PROJECTION_STEPS} Gauss–Newton steps each) and none reached it in S; the rest "
                    "were not projected, since the exact argument settles (17)")
        projection = {"histories_projected": self.PROBE, "reached_set": 0,
                      "steps_each": self.PROJECTION_STEPS, "drawn_not_projected": drawn - self.PROBE}
        if "holds vacuously" not in claim.statement:
            # the proof shows U ≠ 0 on ∂S only: whether {U = 0} ∩ S is empty (Theorem 3 then
            # holds only vacuously, a finding of the report) is still the sample's to say
            sampling, projection = self._roots_text(base), None
        return self._result("proved", self.PROBE if projection else drawn, None, (
            f"proved: {claim.statement} — {claim.method} ({claim.reason}), re-verified in this run by "
            f"certify verify's check ({proof.why}); sampling: {sampling}"),
            {"proof": proof_evidence(proof), **({"projection": projection} if projection else {})})

    def _roots_text(self, base: History) -> str:
        """What projecting every start onto ``{U = 0}`` finds in S, in words."""
        roots = self._roots(base)
        if not roots.batch:
            return (f"no root of U found in S from {base.batch} starts (≤ {self.PROJECTION_STEPS} "
                    "Gauss–Newton steps each): the set {U = 0} ∩ S appears empty, (17) holds vacuously on "
                    "this evidence")
        return f"{roots.batch} roots of U found in S; min_j h_j there = {self.h_values(roots).min():.6g}"

    def _vars(self, expr: sp.Expr) -> tuple[sp.Symbol, ...]:
        used = self.model.numeric(expr).free_symbols
        return tuple(v for v in self.model.state_symbols if v in used)


class SlidingRegularity(SlidingManifold):
    """``sliding.regularity[i]``: Thm. 3 assumes ``G_i(φ) ≠ 0`` on ``S`` so (15) is defined."""

    kind = "sliding.regularity"
    ref = catalogue.ref(kind)

    def check(self, settings: CheckSettings) -> ConditionResult:
        model, t = self.model, self.terms
        if t.G.shape[1] == 0:
            return self._result("inconclusive", 0, None,
                                "the subsystem has no inputs: G_i is empty and (15) is undefined")
        base = self.shared_s_samples(settings)
        Gn = sp.sqrt(sum((e**2 for e in t.G), sp.Integer(0)))
        Hg = sp.sqrt(sum((e**2 for e in t.H), sp.Integer(0))) * sp.sqrt(
            sum((e**2 for e in t.g), sp.Integer(0)))
        cons = list(t.G)
        if self.projectable(cons):
            # a confirmed zero settles (15) as undefined: the first PROBE starts are tried
            # first, the whole sample only when they confirm none
            for starts in ([base[: self.PROBE]] if base.batch > self.PROBE else []) + [base]:
                hit = self._confirmed_zero(starts, Gn, Hg, cons, settings)
                if hit is not None:
                    return hit
        elif all(sp.simplify(model.numeric(c)) == 0 for c in cons):
            return self._result("falsified", base.batch, 0.0, "G_i ≡ 0: (15) is undefined everywhere",
                                {"violation": True})
        ev = compile_quantities({"G": Gn, "Hg": Hg}, model.values, model.features.symbols())
        out = ev(evaluate_features(model, base, ev.features))
        with np.errstate(all="ignore"):
            ratio = np.broadcast_to(out["G"], (base.batch,)) / np.broadcast_to(out["Hg"], (base.batch,))
        Gv = np.broadcast_to(out["G"], (base.batch,))
        # ‖G‖ = +inf (a reciprocal barrier at ∂S) is ≠ 0: regular there.
        ratio = np.where(np.isposinf(Gv), np.inf, ratio)
        finite = ratio[~np.isnan(ratio)]
        if finite.size < ratio.size:
            return self._result("inconclusive", base.batch, _min(finite),
                                f"‖G‖/(‖H‖‖g‖) undefined on {ratio.size - finite.size} samples")
        worst = float(finite.min()) if finite.size else float("inf")
        status = "passed" if worst > 1e-8 else "inconclusive"
        return self._result(status, base.batch, worst,
                            f"no root of G_i found in S from {base.batch} starts; min ‖G‖/(‖H‖‖g‖) "
                            f"= {worst:.3g}" + ("" if status == "passed" else " (nearly singular)"))

    def _confirmed_zero(self, starts: History, Gn: sp.Expr, Hg: sp.Expr, cons: list[sp.Expr],
                        settings: CheckSettings) -> ConditionResult | None:
        """``starts`` projected onto ``{G_i = 0}``; the first converged roots in S refined by
        Newton at 40 digits: falsified at one that survives, else None."""
        model = self.model
        p = project(model, Constraint.build(model, cons), starts, max_iter=self.PROJECTION_STEPS)
        cand = np.nonzero(p.converged & self.in_S(p.history))[0]
        for idx in cand[:5]:
            r = reevaluate(model, Gn, Hg, p.history[int(idx)], settings, constraint=cons,
                           variables=self._vars(sum(cons, sp.Integer(0))))
            if r.constraint_residual is not None and abs(r.hp_margin) <= 1e-25 * (1 + abs(r.scale)):
                hist = r.history
                ce = history_counterexample(model, hist, 0.0, -abs(r.hp_margin), r.features,
                                            {"G_norm": r.hp_margin, "H_norm_g_norm": r.scale,
                                             "detail": r.detail}, per_piece=GRID)
                return self._result(
                    "falsified", starts.batch, 0.0,
                    f"G_i = 0 at φ(0) = {np.array2string(hist.value_at(0.0)[0], precision=8)} "
                    f"(Newton at 40 digits, ‖G‖ = {r.hp_margin:.1e}, ‖H‖‖g‖ = {r.scale:.3g}): "
                    "the sliding-mode law (15) is undefined there", {"violation": True}, ce)
        return None


def _min(a: np.ndarray) -> float | None:
    return float(a.min()) if a.size else None


def factories(model: Model) -> list[tuple[str, Callable[[], Condition]]]:
    """``(id, build)`` of (16), (17) and regularity for every sliding functional, in model order,
    without building them."""
    return [(f"{cls.kind}[{sl.subsystem}]", partial(cls, model, sl.subsystem))
            for sl in model.sliding for cls in (SlidingBoundary, SlidingManifold, SlidingRegularity)]


def conditions(model: Model) -> list[Condition]:
    """(16), (17) and regularity for every sliding functional, in model order."""
    return [build() for _, build in factories(model)]
