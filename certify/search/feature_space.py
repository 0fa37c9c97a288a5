"""Falsification in feature space: what PC histories with values in the region can reach.

Every margin is a function of finitely many features of a history (DESIGN.md §1): point
values at feature instants and integrals ``I_m = ∫_{a_m}^{b_m} F_m(θ, φ(θ)) dθ``.  For PC
histories with values in the region box ``R``:

* point values at distinct instants are free in ``R`` (a PC function can be changed on a
  null set), independently of each other and of the integrals;
* the vector ``I`` ranges over the convex set ``K = ∫ co F(θ, R) dθ`` (Lyapunov's convexity
  theorem; the Aumann integral of the pointwise range), whose support function is
  ``h_K(c) = ∫ max_{v ∈ R} Σ_m c_m 1[a_m ≤ θ ≤ b_m] F_m(θ, v) dθ``.

:class:`FeatureSpace` discretises this on a fine grid of θ-cells (histories constant on
each cell, values from a candidate set of the box: its vertices, centre and a lattice),
so every point it considers is reached by a concrete history.  :meth:`FeatureSpace.minimise`
searches a margin ``m(p, I)`` over ``R^P × K`` by Frank–Wolfe — the linear minimisation
oracle over ``K`` is the cell-wise maximiser of the support function, so iterates are
convex combinations of extreme points, each a bang-bang history — and
:meth:`FeatureSpace.realize` turns a combination into *one* PC history by interleaving
the extreme histories on sub-cells (Lyapunov's theorem made concrete), refining the
interleaving until the history's features match the target.  Narrow windows of θ where
a weight dips are resolved by the grid (its resolution is stated), not by luck: cells are
split where an integrand varies across them, and halve geometrically towards every cut
(θ = 0, −Δ, integration limits, kinks, feature instants) down to ~10⁻⁹·Δ, so a window next
to a cut — a smooth combined weight Σ c_m F_m that changes sign just inside ``[a_m, b_m]``,
e.g. ``r(θ + 1) − 1 > 0`` only for ``θ > 1/r − 1`` — holds whole cells however narrow it is.

The realized history is an ordinary history: callers evaluate and re-evaluate it
independently like any sampled one, so a "falsified" found here needs no trust in this
module.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import sympy as sp

from certify.conditions.base import CheckSettings, relative_margin
from certify.model.features import THETA, DelayFeature, DoubleIntegralFeature, IntegralFeature, StateFeature
from certify.model.system import Model
from certify.numeric.compile import compile_quantities, integrand_function
from certify.numeric.history import History, concat_histories, evaluate_features, integral_spec, region_box

__all__ = ["FS_ITERATIONS", "MAX_REALIZED_PIECES", "Atom", "FeatureSpace", "SearchResult", "branches",
           "feature_space_text", "guarded_search", "has_integrals", "merge_evidence", "search_feature_space",
           "unsearched_verdict"]

#: Frank–Wolfe steps per start (a step costs one batched evaluation of every start)
FS_ITERATIONS = 40

#: Gauss–Legendre nodes per θ-cell for the cell integrals of the integrands
_NODES = 3
#: θ-cells when no integrand depends on θ
_FLAT_CELLS = 64
#: a cell is split when an integrand varies across it by more than this part of its range
_SPREAD = 0.02
#: integrand evaluations one refinement round may hold (candidates × cells × nodes)
_MAX_EVALS = 20_000_000
#: the shortest difference step of the Frank–Wolfe gradient, in units of 10⁻⁶ of a span
_MIN_STEP = 1e-6
#: a realized history with more pieces is not re-evaluated (40 digits integrate every piece)
MAX_REALIZED_PIECES = 2_000
#: a realized history whose integrals miss the target by more (of the range) did not realize it
_REALIZE_TOL = 1e-6


#: kinks of a weight solved for per integrand (more are ignored: the refinement still applies)
_MAX_KINKS = 64


def _breakpoints(q: sp.Expr, lo: float, unsolved: list[str] | None = None) -> set[float]:
    """The θ in ``[lo, 0]`` where a weight of ``q`` has a kink or a jump: zeros of the arguments
    of ``Abs``, ``Heaviside``, ``sign`` and of the differences of ``Max``/``Min`` arguments that
    depend on θ alone.  As cuts of the grid, a window narrower than a cell lines up with cells
    (its sides are resolved exactly instead of averaged).  Kink arguments sympy cannot solve,
    and those beyond :data:`_MAX_KINKS`, are appended to ``unsolved`` (they are no cuts)."""
    theta = next((x for x in q.free_symbols if x.name == "theta"), None)
    if theta is None:
        return set()
    args: list[sp.Expr] = []
    for node in sp.preorder_traversal(q):
        if isinstance(node, sp.Abs | sp.Heaviside | sp.sign):
            args.append(node.args[0])
        elif isinstance(node, sp.Max | sp.Min):
            args += [x - y for x, y in itertools.combinations(node.args, 2)]
        if len(args) > _MAX_KINKS:
            if unsolved is not None:
                unsolved.append(f"kinks beyond the first {_MAX_KINKS}")
            break
    out: set[float] = set()
    for g in args:
        if g.free_symbols != {theta}:
            continue
        if not g.is_rational_function(theta):
            # sympy's solve is slow on transcendental equations (tens of seconds) and often gives
            # up: their roots are bracketed numerically where g changes sign on a fine grid
            found = _sign_changes(g, theta, lo)
            if found is None and unsolved is not None:
                unsolved.append(f"{sp.sstr(g)} = 0")
            out |= found or set()
            continue
        try:
            roots = sp.solve(sp.Eq(g, 0), theta)
        except (NotImplementedError, ValueError, TypeError):
            if unsolved is not None:
                unsolved.append(f"{sp.sstr(g)} = 0")
            continue
        for r in roots:
            if r.is_real and lo <= float(r) <= 0.0:
                out.add(float(r))
    return out


#: grid points on [lo, 0] where a transcendental kink argument is scanned for sign changes
_KINK_SCAN = 4097


def _sign_changes(g: sp.Expr, theta: sp.Symbol, lo: float) -> set[float] | None:
    """The roots of ``g(θ)`` on ``[lo, 0]`` where it changes sign between points of a fine grid,
    each refined by Brent's method to the float; None if ``g`` cannot be evaluated there (a root
    without a sign change — a double root — is not found: the refinement still applies)."""
    try:
        fn = sp.lambdify(theta, g, "numpy")
        t = np.linspace(lo, 0.0, _KINK_SCAN)
        with np.errstate(all="ignore"):
            v = np.broadcast_to(np.asarray(fn(t), dtype=float), t.shape)
    except (TypeError, ValueError, NameError, ZeroDivisionError):
        return None
    if not np.all(np.isfinite(v)):
        return None
    from scipy.optimize import brentq  # scipy loads only for a transcendental kink

    out = {float(x) for x in t[v == 0.0]}
    for k in np.flatnonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0):
        out.add(float(brentq(lambda th: float(fn(th)), float(t[k]), float(t[k + 1]), xtol=1e-300)))
    return out


#: the geometric cells at a cut stop at this width (times max(1, Δ)): twice the tolerance
#: of :func:`_merge_close`, so none of their edges is merged away
_GRADED_FLOOR = 2e-9


def _graded_edges(cuts: set[float], delta: float, width: float) -> np.ndarray:
    """Edges of cells of widths ``width/2, width/4, …`` down to ``_GRADED_FLOOR·max(1, Δ)`` on both
    sides of every cut, inside ``[-Δ, 0]``.  A window of θ next to a cut (a weight that changes
    sign at ``θ = 0``, at an integration limit, a kink or a feature instant) of any width down to
    the floor then holds whole cells, at least half of its width: it is resolved, not averaged
    into the cell around it.  About ``2·log2(width/floor)`` edges per cut (~34 for 2048 cells)."""
    floor = _GRADED_FLOOR * max(1.0, delta)
    widths: list[float] = []
    w = width / 2
    while w >= floor:
        widths.append(w)
        w /= 2
    if not widths:
        return np.zeros(0)
    ws = np.asarray(widths)
    t = np.asarray(sorted(cuts), float)
    e = np.concatenate([(t[:, None] - ws[None, :]).ravel(), (t[:, None] + ws[None, :]).ravel()])
    return e[(e > -delta) & (e < 0.0)]


def _merge_close(e: np.ndarray, delta: float, keep: set[float]) -> np.ndarray:
    """Sorted unique edges without near-duplicates (the cuts in ``keep`` win)."""
    e = np.unique(e)
    out = [e[0]]
    for x in e[1:]:
        if x - out[-1] > 1e-9 * max(1.0, delta):
            out.append(x)
        elif x in keep:
            out[-1] = x
    out[-1] = 0.0
    return np.asarray(out)


@dataclass(frozen=True)
class Atom:
    """One extreme history of the discretised achievable set: a candidate index per θ-cell."""

    choice: np.ndarray  # (cells,) int
    value: np.ndarray  # (k,) its integral features


@dataclass(frozen=True)
class SearchResult:
    """The best point found: point values, the combination of atoms, and its margin."""

    points: np.ndarray  # (P,)
    weights: np.ndarray  # (L,)
    atoms: tuple[Atom, ...]
    integrals: np.ndarray  # (k,) = Σ weights · atom values
    margin: float


class FeatureSpace:
    """The features of some expressions, and what histories with values in the region reach.

    ``symbols`` are feature symbols of ``model`` (point values and single or double
    integrals; default: all of them); ``box`` the values histories take (default: the
    region box, every state in model order); ``cells`` θ-cells of equal width on ``[-Δ, 0]``
    (split further at every integration limit, kink and feature instant, with cells halving
    in width towards each of these cuts, :func:`_graded_edges`) set the resolution of narrow
    windows.
    """

    def __init__(self, model: Model, symbols: Sequence[sp.Symbol] | None = None, *, cells: int = 2048,
                 refine: int = 4, lattice: int = 5, max_candidates: int = 512,
                 rng: np.random.Generator | None = None,
                 box: tuple[np.ndarray, np.ndarray] | None = None):
        self.model = model
        self.symbols = list(model.features.symbols() if symbols is None else symbols)
        lo, hi = region_box(model) if box is None else box
        self.lo, self.hi = np.asarray(lo, float), np.asarray(hi, float)
        index = {s: k for k, s in enumerate(model.states)}
        self.point_rows: list[int] = []
        self.point_of: list[tuple[int, float]] = []  # (state index, instant)
        self.integral_rows: list[int] = []
        integrals: list[tuple[Callable, tuple[str, ...], float, float]] = []
        kinks: list[sp.Expr] = []
        for r, sym in enumerate(self.symbols):
            feat = model.features.feature(sym)
            if isinstance(feat, StateFeature):
                self.point_rows.append(r)
                self.point_of.append((index[feat.state], 0.0))
            elif isinstance(feat, DelayFeature):
                self.point_rows.append(r)
                self.point_of.append((index[feat.state], -float(feat.tau)))
            elif isinstance(feat, IntegralFeature | DoubleIntegralFeature):
                q, a, b = integral_spec(feat)
                kinks.append(model.numeric(q))
                fn = integrand_function(model, q)
                self.integral_rows.append(r)
                integrals.append((fn, tuple(fn.states), float(a), float(b)))
            else:  # pragma: no cover
                raise TypeError(feat)
        self.k = len(integrals)
        delta = float(model.delta)
        flat = not any(THETA in q.free_symbols for q in kinks)
        if flat:
            # no weight varies in θ: every cell of an interval contributes alike, so a few cells
            # (and mixing, which Frank–Wolfe and the interleaving do) reach the same set
            cells, refine = min(cells, _FLAT_CELLS), 0
        cuts = {-delta, 0.0} | {a for *_, a, _ in integrals} | {b for *_, b in integrals}
        #: kinks of a weight that are no cuts (sympy could not solve for them): their windows
        #: are only as resolved as the cells they fall in
        self.unsolved_kinks: list[str] = []
        cuts |= {t for q in kinks for t in _breakpoints(q, -delta, self.unsolved_kinks)}
        cuts |= {t for _, t in self.point_of}
        cuts = {float(np.clip(t, -delta, 0.0)) for t in cuts}
        graded = np.zeros(0) if flat else _graded_edges(cuts, delta, delta / cells)
        self.edges = _merge_close(np.concatenate([np.linspace(-delta, 0.0, cells + 1), sorted(cuts), graded]),
                                  delta, cuts)
        #: the edges of the geometric cells at the cuts (the other initial edges are the uniform
        #: grid and the cuts; edges outside this set and the initial ones came from refinement)
        self._graded_edges = np.setdiff1d(self.edges, np.concatenate([np.linspace(-delta, 0.0, cells + 1),
                                                                       sorted(cuts)]))
        self._initial_edges = self.edges.copy()
        self.graded_cuts = len(cuts) if graded.size else 0
        #: the states the integrands read (the others do not move any integral)
        self.states = sorted({index[s] for _, sts, *_ in integrals for s in sts})
        self.candidates = self._candidates(lattice, max_candidates, rng or np.random.default_rng(0))
        self._integrals = integrals
        for _ in range(refine):
            if not self._refine():
                break
        self.contrib = self._contributions(integrals)  # (k, C, cells)

    # ------------------------------------------------------------------ discretisation
    @property
    def resolution(self) -> float:
        """The widest θ-cell: windows narrower than this are averaged, not resolved."""
        return float(np.diff(self.edges).max())

    def _graded_cells(self) -> np.ndarray:
        """Which θ-cells are geometric cells at a cut (cells of the initial grid with an edge of
        the grading; refinement splits a cell into cells with a new edge, which are not)."""
        e0, e1 = self.edges[:-1], self.edges[1:]
        initial = np.isin(e0, self._initial_edges) & np.isin(e1, self._initial_edges)
        return initial & (np.isin(e0, self._graded_edges) | np.isin(e1, self._graded_edges))

    @property
    def finest(self) -> float:
        """The narrowest θ-cell apart from the geometric cells at the cuts (where refinement
        resolved a window, or a cut lies close to an edge of the grid)."""
        w = np.diff(self.edges)[~self._graded_cells()]
        return float(w.min()) if w.size else self.resolution

    @property
    def graded(self) -> float | None:
        """The narrowest geometric cell at the cuts (``None``: no grading): a window next to a
        cut at least about this wide holds whole cells (half its width or more)."""
        g = self._graded_cells()
        return float(np.diff(self.edges)[g].min()) if g.any() else None

    def _refine(self) -> bool:
        """Split cells across which some integrand varies by more than _SPREAD of its range."""
        x, _ = np.polynomial.legendre.leggauss(_NODES)
        e0, e1 = self.edges[:-1], self.edges[1:]
        theta = np.concatenate([e0[:, None], ((e0 + e1) / 2)[:, None] + ((e1 - e0) / 2)[:, None] * x,
                                e1[:, None]], axis=1)  # ends and nodes
        split = np.zeros(e0.size, bool)
        names = [self.model.states[j] for j in self.states]
        C = len(self.candidates)
        for fn, sts, a, b in self._integrals:
            vals = {n: np.broadcast_to(self.candidates[:, j][:, None, None], (C, *theta.shape))
                    for j, n in enumerate(names) if n in sts}
            with np.errstate(all="ignore"):
                F = np.broadcast_to(np.asarray(fn(vals, np.broadcast_to(theta[None], (C, *theta.shape))),
                                               float), (C, *theta.shape))
            inside = (e0 >= a - 1e-15) & (e1 <= b + 1e-15)
            if not inside.any():
                continue
            rng_ = np.nanmax(F[:, inside]) - np.nanmin(F[:, inside])
            if not np.isfinite(rng_) or rng_ <= 0:
                continue
            spread = (np.nanmax(F, axis=2) - np.nanmin(F, axis=2)).max(axis=0)
            split |= inside & (spread > _SPREAD * rng_)
        if not split.any():
            return False
        if len(self.candidates) * (e0.size + 3 * int(split.sum())) * (_NODES + 2) > _MAX_EVALS:
            return False  # finer would not fit in memory: the resolution reached is stated
        new = [e0[split] + q * (e1[split] - e0[split]) for q in (0.25, 0.5, 0.75)]
        self.edges = np.unique(np.concatenate([self.edges, *new]))
        return True

    def _candidates(self, lattice: int, cap: int, rng: np.random.Generator) -> np.ndarray:
        """Values the integrand states take on a cell: vertices, centre, a lattice of the box."""
        d = len(self.states)
        lo, hi = self.lo[self.states], self.hi[self.states]
        if d == 0:
            return np.zeros((1, 0))
        pts: list[np.ndarray] = []
        if lattice ** d <= cap:
            axes = [np.linspace(lo[j], hi[j], lattice) for j in range(d)]
            pts.append(np.array(list(itertools.product(*axes))))
        else:
            if 2 ** d <= cap // 2:
                pts.append(np.array(list(itertools.product(*zip(lo, hi)))))
            pts.append(((lo + hi) / 2)[None, :])
            left = cap - sum(len(p) for p in pts)
            if left > 0:
                pts.append(lo + (hi - lo) * rng.random((left, d)))
        return np.unique(np.concatenate(pts), axis=0)

    def _contributions(self, integrals) -> np.ndarray:
        """``∫_cell F_m(θ, v_c) dθ`` for every integral m, candidate c and cell."""
        x, w = np.polynomial.legendre.leggauss(_NODES)
        e0, e1 = self.edges[:-1], self.edges[1:]
        half = (e1 - e0) / 2
        theta = ((e0 + e1) / 2)[:, None] + half[:, None] * x[None, :]  # (cells, nodes)
        C = len(self.candidates)
        out = np.zeros((self.k, C, e0.size))
        names = [self.model.states[j] for j in self.states]
        for m, (fn, sts, a, b) in enumerate(integrals):
            inside = (e0 >= a - 1e-15) & (e1 <= b + 1e-15)  # the cuts make cells nest in [a, b]
            th = theta[inside]
            vals = {n: np.broadcast_to(self.candidates[:, j][:, None, None], (C, *th.shape))
                    for j, n in enumerate(names) if n in sts}
            with np.errstate(all="ignore"):
                F = np.asarray(fn(vals, np.broadcast_to(th[None], (C, *th.shape))), float)
            F = np.broadcast_to(F, (C, *th.shape))
            out[m][:, inside] = (F * w[None, None, :]).sum(axis=2) * half[inside][None, :]
        return out

    # ------------------------------------------------------------------ the achievable set
    def extreme(self, c: np.ndarray) -> Atom:
        """The extreme point of the achievable set in direction ``c``: argmax ``c · I``."""
        # a matrix–vector product on the flattened table: np.tensordot costs ~10³× more here
        shape = self.contrib.shape[1:]
        score = (np.asarray(c, float) @ self.contrib.reshape(self.k, shape[0] * shape[1])).reshape(shape)
        choice = np.argmax(score, axis=0)
        value = self.contrib[:, choice, np.arange(choice.size)].sum(axis=1)
        return Atom(choice, value)

    def support(self, c: np.ndarray) -> float:
        """``h_K(c)`` of the discretised set (a lower bound of the true support function)."""
        return float(np.asarray(c, float) @ self.extreme(c).value)

    # ------------------------------------------------------------------ search
    def features(self, p: np.ndarray, integrals: np.ndarray) -> np.ndarray:
        """Feature matrix ``(len(symbols), B)`` from point values ``(B, P)`` and integrals ``(B, k)``."""
        F = np.empty((len(self.symbols), p.shape[0]))
        F[self.point_rows] = p.T
        F[self.integral_rows] = integrals.T
        return F

    def minimise(self, margin: Callable[[np.ndarray], np.ndarray], rng: np.random.Generator, *,
                 starts: int = 16, iterations: int = 40,
                 start_points: np.ndarray | None = None) -> SearchResult:
        """Minimise ``margin(features (len(symbols), B)) -> (B,)`` over the achievable set.

        Frank–Wolfe in the integrals (oracle :meth:`extreme`), projected steps in the point
        values (the box), a joint line search per step; ``starts`` starts from random
        extreme points and point values (``start_points``, ``(S, P)``, adds given ones).
        NaN margins count as +∞ (never a minimum): NaN is decided by the caller.
        """
        P, k = len(self.point_rows), self.k
        plo = np.array([self.lo[j] for j, _ in self.point_of])
        phi = np.array([self.hi[j] for j, _ in self.point_of])

        def value(p: np.ndarray, integ: np.ndarray) -> np.ndarray:
            with np.errstate(all="ignore"):
                m = np.asarray(margin(self.features(p, integ)), float)
            return np.where(np.isnan(m), np.inf, m)

        p0 = plo + (phi - plo) * rng.random((starts, P))
        if start_points is not None:
            p0 = np.concatenate([np.clip(start_points, plo, phi), p0])
        S = p0.shape[0]
        # the first starts at the extreme points of the sign directions (every face of the
        # feature box a margin can push the integrals to: a narrow window is such a face), the
        # rest in random directions
        signs = [np.array(c, float) for c in itertools.product((-1, 0, 1), repeat=k) if any(c)] \
            if 0 < k <= 4 else []
        dirs = [signs[s] if s < len(signs) else (rng.standard_normal(k) if k else np.zeros(0))
                for s in range(S)]
        atoms = [[self.extreme(d)] for d in dirs]
        weights = [np.ones(1) for _ in range(S)]
        p = p0.copy()
        integ = np.array([a[0].value for a in atoms]).reshape(S, k)
        cur = value(p, integ)
        pspan = np.where(phi > plo, phi - plo, 1.0)
        ispan = np.array([max(self.support(e) + self.support(-e), 1e-12) for e in np.eye(k)]) if k else \
            np.zeros(0)
        gammas = np.array([0.0, 1 / 64, 1 / 16, 1 / 4, 1 / 2, 1.0])
        etas = np.array([0.0, 1e-3, 1e-2, 1e-1, 0.5])
        # the difference step per start, in units of 1e-6 of the spans: a start that stalls
        # tries again with steps 10³ and 10⁶ times shorter.  A relative margin bends on the
        # scale where its terms reach the floor abs_tol/rel_tol, which near a vertex of the
        # set (I = 0) can be far below 10⁻⁶ of the span; a step across the bend skews the
        # gradient's direction, and with it where the oracle's combined weight changes sign
        # (a window of θ as narrow as the skew is then missed)
        hstep = np.ones(S)
        eye = np.eye(P + k)
        for _ in range(iterations):
            # central differences in every coordinate, all starts in one batch
            h = hstep[:, None] * np.concatenate([1e-6 * pspan, 1e-6 * ispan])[None, :]  # (S, P + k)
            base = np.concatenate([p, integ], axis=1)  # (S, P + k)
            step = eye[None] * h[:, :, None]  # (S, P + k, P + k)
            pert = np.concatenate([base[:, None, :] + step, base[:, None, :] - step],
                                  axis=1).reshape(-1, P + k)
            vals = value(pert[:, :P], pert[:, P:]).reshape(S, 2, P + k)
            with np.errstate(invalid="ignore"):  # ∞ − ∞ next to the domain's edge: no gradient there
                grad = (vals[:, 0] - vals[:, 1]) / (2 * h)
            grad = np.where(np.isfinite(grad), grad, 0.0)
            new_atoms = [self.extreme(-grad[s, P:]) if k else None for s in range(S)]
            s_int = np.array([a.value for a in new_atoms]).reshape(S, k) if k else integ
            trial_p = np.clip(p[:, None, :] - etas[None, :, None] * (grad[:, None, :P] * pspan ** 2),
                              plo, phi)  # (S, E, P)
            tp = np.repeat(trial_p, gammas.size, axis=1)  # (S, E·G, P)
            ti = integ[:, None, :] + np.tile(gammas, etas.size)[None, :, None] * (s_int - integ)[:, None, :]
            nt = tp.shape[1]
            tv = value(tp.reshape(S * nt, P), ti.reshape(S * nt, k)).reshape(S, nt)
            best = np.argmin(tv, axis=1)
            with np.errstate(invalid="ignore"):
                improved = tv[np.arange(S), best] < cur - 1e-15 * np.maximum(1.0, np.abs(cur))
            if not improved.any() and (hstep <= _MIN_STEP).all():
                break
            hstep = np.where(improved, hstep, np.maximum(hstep * 1e-3, _MIN_STEP))
            for s in np.flatnonzero(improved):
                g = np.tile(gammas, etas.size)[best[s]]
                p[s] = tp[s, best[s]]
                if k and g > 0:
                    atoms[s].append(new_atoms[s])
                    weights[s] = np.append(weights[s] * (1 - g), g)
                    integ[s] = ti[s, best[s]]
                cur[s] = tv[s, best[s]]
        s = int(np.argmin(cur))
        keep = weights[s] > 0
        at = tuple(a for a, kp in zip(atoms[s], keep) if kp)
        wt = weights[s][keep]
        return SearchResult(p[s].copy(), wt / wt.sum(), at, integ[s].copy(), float(cur[s]))

    # ------------------------------------------------------------------ realization
    def _reduce(self, weights: np.ndarray, atoms: Sequence[Atom]) -> tuple[np.ndarray, list[Atom]]:
        """Carathéodory: the same combination with at most ``k + 1`` atoms."""
        w, at = np.asarray(weights, float).copy(), list(atoms)
        while len(at) > self.k + 1:
            A = np.vstack([np.array([a.value for a in at]).T, np.ones(len(at))])  # (k+1, L)
            z = np.linalg.svd(A)[2][-1]  # A z = 0
            if not np.any(z > 0):
                z = -z
            t = np.min(w[z > 0] / z[z > 0])
            w = w - t * z
            drop = int(np.argmin(np.where(z > 0, w, np.inf)))
            w = np.delete(w, drop)
            at.pop(drop)
            w = np.clip(w, 0.0, None)
        return w / w.sum(), at

    def realize(self, result: SearchResult, *, rel_tol: float = 1e-6,
                max_pieces: int = MAX_REALIZED_PIECES) -> History:
        """One PC history (batch 1) with the result's point values and (nearly) its integrals.

        Cells where every atom takes the same value merge into runs; each run holds the
        atoms interleaved in sub-blocks of widths ∝ their weights, repeated ``reps`` times,
        with ``reps`` doubled until the history's integrals match the target to ``rel_tol``
        of the achievable range (or ``max_pieces`` is reached: the history is returned
        anyway, and the caller's evaluation of it is what counts).
        """
        n = len(self.model.states)
        centre = (self.lo + self.hi) / 2
        w, atoms = self._reduce(result.weights, result.atoms) if self.k else (np.ones(1), [])
        reps = 1
        while True:
            hist = self._interleave(w, atoms, reps, centre, n)
            hist = self._with_points(hist, result.points)
            if not self.k:
                return hist
            got = evaluate_features(self.model, hist, [self.symbols[r] for r in self.integral_rows], nodes=8)
            span = np.array([max(self.support(e) + self.support(-e), 1e-300) for e in np.eye(self.k)])
            err = np.max(np.abs(got[:, 0] - result.integrals) / span)
            #: how far the last realized history's integrals are from the target (of the range)
            self.realized_error = float(err)
            if err <= rel_tol or 2 * (hist.edges.size - 1) > max_pieces:
                return hist
            reps *= 2

    def _interleave(self, w: np.ndarray, atoms: Sequence[Atom], reps: int, centre: np.ndarray,
                    n: int) -> History:
        cells = self.edges.size - 1
        if atoms:
            choices = np.array([a.choice for a in atoms])  # (L, cells)
            change = np.any(choices[:, 1:] != choices[:, :-1], axis=0)
            # refined cells stay pieces of their own: there an integrand varies within a coarse
            # cell, and a long piece across it would be integrated by a few Gauss nodes only
            # (the geometric cells at the cuts are narrow only so that a window next to a cut
            # lines up with cells: they merge into runs like the cells of the grid)
            width = np.diff(self.edges)
            fine = (width < 0.5 * width.max()) & ~self._graded_cells()
            change |= fine[1:] | fine[:-1]
            starts = np.concatenate([[0], np.flatnonzero(change) + 1])
        else:
            choices, starts = np.zeros((1, cells), int), np.array([0])
            w = np.ones(1)
        ends = np.concatenate([starts[1:], [cells]])
        edges: list[float] = [float(self.edges[0])]
        values: list[np.ndarray] = []
        frac = np.concatenate([[0.0], np.cumsum(w)])
        for s, e in zip(starts, ends):
            t0, t1 = self.edges[s], self.edges[e]
            # runs wider than the resolution keep the interleaving as fine as the reps say;
            # the atoms' values are constant on a run by construction
            for r in range(reps):
                a0 = t0 + (t1 - t0) * r / reps
                a1 = t0 + (t1 - t0) * (r + 1) / reps
                for l in range(len(w)):
                    if w[l] <= 0:
                        continue
                    edges.append(float(a0 + (a1 - a0) * frac[l + 1]))
                    v = centre.copy()
                    if self.states:
                        v[self.states] = self.candidates[choices[l, s]]
                    values.append(v)
        e = np.array(edges)
        keep = np.concatenate([[True], np.diff(e) > 0])
        e = e[keep]
        vals = np.array(values)[keep[1:]]
        e[-1] = 0.0
        arr = vals.T[None, :, :]  # (1, n, pieces)
        return History(e, arr, arr.copy())

    def _with_points(self, hist: History, p: np.ndarray) -> History:
        pts: dict[float, np.ndarray] = {}
        for (j, t), v in zip(self.point_of, p):
            if t not in pts:
                pts[t] = hist.value_at(t).copy() if t not in hist.points else hist.points[t].copy()
            pts[t][0, j] = v
        return History(hist.edges, hist.left, hist.right, {**hist.points, **pts})


# --------------------------------------------------------------------------- thin sets
def branches(model: Model, exprs: Sequence[sp.Expr], *, limit: int = 32) -> list[tuple[sp.Expr, ...]]:
    """``{e_1 = 0, …, e_r = 0}`` as a union of branches, one factor of each ``e_k`` per branch.

    Each ``e_k`` (parameters substituted) is put over a common denominator and its numerator
    factored over the rationals; a zero of the denominator is not a zero of ``e_k``.  Factors
    that cannot vanish (constants, factors with no real zero such as ``x² + 1``) are dropped.
    More than ``limit`` branches: the unfactored set, one branch (the caller says so).
    """
    per: list[list[sp.Expr]] = []
    for e in exprs:
        num = sp.fraction(sp.together(model.numeric(e)))[0]
        try:
            _, fl = sp.factor_list(sp.expand(num, power_exp=False, log=False, deep=False))
            fs = [f for f, _ in fl if f.free_symbols and not _never_zero(f)]
        except (sp.PolynomialError, sp.GeneratorsNeeded, NotImplementedError, ValueError):
            fs = [num]
        per.append(fs or [num])
    out: list[tuple[sp.Expr, ...]] = []
    for combo in itertools.product(*per):
        b = tuple(dict.fromkeys(combo))
        if b not in out:
            out.append(b)
        if len(out) > limit:
            return [tuple(sp.sympify(e) for e in exprs)]
    return out


def _never_zero(f: sp.Expr) -> bool:
    """A factor with no real zero (``x² + 1``; the model's symbols are real): its branch is empty."""
    if f.is_positive or f.is_negative:
        return True
    syms = list(f.free_symbols)
    if len(syms) == 1:
        try:
            return sp.Poly(f, syms[0]).count_roots() == 0
        except (sp.PolynomialError, NotImplementedError):
            return False
    return False


def _solve_jointly(model: Model, branch: Sequence[sp.Expr], points: Sequence[sp.Symbol]
                   ) -> dict[sp.Symbol, sp.Expr] | None:
    """Solve a branch that is jointly linear in some point values as a linear system (``b_i``
    of a vector input, ``2(p − q)·g_k(θ)`` for k = 1…m, is linear in ``p`` with coefficients in
    the heading; no single factor has a constant coefficient to solve by), or ``None``."""
    fs = [model.numeric(f) for f in branch]
    used = set().union(*(f.free_symbols for f in fs))
    cand = [v for v in points if v in used
            and all(f.is_polynomial(v) and sp.degree(f, v) <= 1 for f in fs if v in f.free_symbols)]
    if not cand or len(cand) > 8 or len(fs) > 8:
        return None
    try:
        A, rhs = sp.linear_eq_to_matrix(fs, cand)
    except (ValueError, sp.PolynomialError):  # not jointly linear
        return None
    n = len(cand)
    if A.shape[0] < n:
        return None
    # a square subsystem that is regular (its determinant not identically 0), then the other
    # equations must hold at its solution identically (sin² + cos² = 1 is simplified away)
    for rows in itertools.combinations(range(A.shape[0]), n):
        sub = A.extract(list(rows), list(range(n)))
        if sp.simplify(sub.det()) == 0:
            continue
        try:
            x = sub.LUsolve(rhs.extract(list(rows), [0]))
        except (ValueError, ZeroDivisionError, NotImplementedError):
            continue
        x = [sp.simplify(e) for e in x]
        rest = [r for r in range(A.shape[0]) if r not in rows]
        if all(sp.simplify((A.row(r) * sp.Matrix(x))[0] - rhs[r]) == 0 for r in rest):
            return dict(zip(cand, x))
        return None
    return None


def _eliminate(model: Model, branch: Sequence[sp.Expr], points: Sequence[sp.Symbol]
               ) -> dict[sp.Symbol, sp.Expr] | None:
    """Solve each factor of a branch for a point value it is linear in (distinct ones), else the
    branch as a linear system (:func:`_solve_jointly`), or ``None``."""
    sol = _eliminate_each(model, branch, points)
    return sol if sol is not None else _solve_jointly(model, branch, points)


def _eliminate_each(model: Model, branch: Sequence[sp.Expr], points: Sequence[sp.Symbol]
                    ) -> dict[sp.Symbol, sp.Expr] | None:
    """Solve each factor of a branch for a point value it is linear in (distinct ones), or ``None``."""
    sol: dict[sp.Symbol, sp.Expr] = {}
    for f in branch:
        f = model.numeric(f).xreplace(sol)
        for v in points:
            if v in sol or v not in f.free_symbols:
                continue
            try:
                poly = sp.Poly(f, v)
            except sp.PolynomialError:
                continue
            if poly.degree() != 1:
                continue
            c1, c0 = poly.all_coeffs()
            if c1.free_symbols:  # c1 could vanish: the branch would need splitting again
                continue
            sol = {k: e.xreplace({v: -c0 / c1}) for k, e in sol.items()}
            sol[v] = -c0 / c1
            break
        else:
            return None
    return sol


def search_feature_space(model: Model, margin_expr: sp.Expr, scale_expr: sp.Expr, rng: np.random.Generator, *,
            constraint: Sequence[sp.Expr] = (), positive: Sequence[sp.Expr] = (),
            domain: Callable[[History], np.ndarray] | None = None,
            box: tuple[np.ndarray, np.ndarray] | None = None,
            starts: int = 16, iterations: int = 40, keep: int = 4) -> tuple[History | None, dict]:
    """Search the relative margin over the achievable feature set, on every branch of ``constraint = 0``.

    Returns up to ``keep`` realized candidate histories (the lowest margins found, one per
    branch and start, realized as PC histories; ``None`` if nothing was found) and the
    evidence: branches searched, which were searched in feature space and which not (a factor
    not solvable for a point value), the grid's resolution.  The candidates are not verdicts:
    the caller evaluates, projects and re-evaluates them like sampled histories.
    ``positive``: expressions that are ``> 0`` on the domain (e.g. the ``h_k`` of Int(S));
    the search keeps to where they are.  ``box``: the values histories take (default: the
    region box).
    """
    feats = model.features
    m = model.numeric(margin_expr)
    s = model.numeric(scale_expr)
    pos = [model.numeric(e) for e in positive]
    base_syms = [x for x in feats.symbols()
                 if x in set().union(m.free_symbols, s.free_symbols, *(e.free_symbols for e in pos))]
    bs = branches(model, constraint) if constraint else [()]
    found: list[tuple[float, History]] = []
    evidence: dict = {"branches": [], "skipped": []}
    resolution = finest = graded = None
    unsolved: list[str] = []
    for br in bs:
        used = set(base_syms).union(*(model.numeric(f).free_symbols for f in br)) if br else set(base_syms)
        syms = [x for x in feats.symbols() if x in used]
        points = [x for x in syms if isinstance(feats.feature(x), StateFeature | DelayFeature)]
        sol = _eliminate(model, br, points) if br else {}
        label = " ∧ ".join(f"{sp.sstr(f)} = 0" for f in br) if br else "(no constraint)"
        if sol is None:
            evidence["skipped"].append(f"{label}: no factor solvable for a point value")
            continue
        fs = FeatureSpace(model, syms, rng=rng, box=box)
        resolution, finest, graded = fs.resolution, fs.finest, fs.graded
        unsolved += [k for k in fs.unsolved_kinks if k not in unsolved]
        on = _OnBranch(model, fs, m, s, sol, pos)
        objective = on.objective
        res = fs.minimise(objective, rng, starts=starts, iterations=iterations)
        if not np.isfinite(res.margin):
            # every start undefined (NaN) or with an eliminated value outside the region: the
            # branch was not searched, and the evidence must not say it was
            evidence["skipped"].append(f"{label}: the margin was undefined (NaN) or left the region at "
                                       "every start")
            continue
        evidence["branches"].append(label)
        F2, _ = on.complete(fs.features(res.points[None, :], res.integrals[None, :]))
        pts = F2[fs.point_rows, 0]
        hist = fs.realize(SearchResult(pts, res.weights, res.atoms, res.integrals, res.margin),
                          rel_tol=_REALIZE_TOL, max_pieces=MAX_REALIZED_PIECES)
        if hist.edges.size - 1 > MAX_REALIZED_PIECES:
            evidence["skipped"].append(f"{label}: the minimiser (relative margin {res.margin:.3g}) needs "
                                       f"{hist.edges.size - 1} pieces, more than the {MAX_REALIZED_PIECES} "
                                       "a re-evaluation takes")
            if res.margin < 0:  # a violation found and not re-evaluable: not a pass either way
                evidence["unrealized"] = evidence.get("unrealized", 0) + 1
            continue
        if res.margin < 0 and getattr(fs, "realized_error", 0.0) > _REALIZE_TOL:
            # the history missed its target: its own evaluation still counts, but if it passes,
            # the violation the search found was not re-evaluated, and a pass must not say so
            evidence["skipped"].append(f"{label}: the minimiser (relative margin {res.margin:.3g}) was "
                                       f"realized only to {fs.realized_error:.2g} of the feature range")
            evidence["unrealized"] = evidence.get("unrealized", 0) + 1
        if domain is not None and not bool(domain(hist)[0]):
            continue
        found.append((res.margin, hist))
    evidence["resolution"] = resolution
    evidence["finest_cell"] = finest
    evidence["graded_cell"] = graded
    evidence["unsolved_kinks"] = unsolved
    # one branch is the whole set, which the sampled projection searches too; with several,
    # projection lands on some of them only, so a branch not searched here is not searched at all
    evidence["unsearched_branches"] = len(evidence["skipped"]) if len(bs) > 1 else 0
    if not found:
        return None, evidence
    found.sort(key=lambda t: t[0])
    hs = [h for _, h in found[:keep]]
    return concat_histories(hs), evidence


class _OnBranch:
    """A margin on one branch: the eliminated point values computed from the others."""

    def __init__(self, model: Model, fs: FeatureSpace, m: sp.Expr, s: sp.Expr,
                 sol: dict[sp.Symbol, sp.Expr], positive: Sequence[sp.Expr] = ()):
        exprs = {"m": m, "s": s, **{f"e{k}": e for k, e in enumerate(sol.values())},
                 **{f"p{k}": e for k, e in enumerate(positive)}}
        self.n_pos = len(positive)
        self.ev = compile_quantities(exprs, {}, fs.symbols)
        self.row = {x: k for k, x in enumerate(fs.symbols)}
        self.elim = [self.row[v] for v in sol]
        idx = {st: j for j, st in enumerate(model.states)}
        self.box = [(fs.lo[idx[model.features.feature(v).state]], fs.hi[idx[model.features.feature(v).state]])
                    for v in sol]

    def _eval(self, F: np.ndarray) -> dict[str, np.ndarray]:
        return self.ev({x: F[self.row[x]] for x in self.ev.features})

    def complete(self, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Features with the eliminated rows filled in, and where those lie in the region."""
        F = F.copy()
        out = self._eval(F)
        ok = np.ones(F.shape[1], bool)
        for k, r in enumerate(self.elim):
            F[r] = out[f"e{k}"]
            ok &= (self.box[k][0] <= F[r]) & (F[r] <= self.box[k][1])
        return F, ok

    def objective(self, F: np.ndarray) -> np.ndarray:
        """The relative margin (:func:`~certify.conditions.base.relative_margin`, default tolerances) on
        the branch (+∞ where an eliminated value leaves the region)."""
        F2, ok = self.complete(F)
        out = self._eval(F2)
        for k in range(self.n_pos):
            ok &= np.broadcast_to(out[f"p{k}"], ok.shape) > 0
        return np.where(ok, relative_margin(out["m"], out["s"], CheckSettings()), np.inf)


def has_integrals(model: Model, expr: sp.Expr) -> bool:
    """Whether ``expr`` reads an integral feature.  Without one, a feature vector is a vector
    of point values, which sampled histories (independent values at the instants) and the
    local search over them already cover; the feature-space search adds nothing."""
    feats = model.features
    syms = set(model.numeric(expr).free_symbols)
    return any(isinstance(feats.feature(x), IntegralFeature | DoubleIntegralFeature)
               for x in feats.symbols() if x in syms)


def merge_evidence(evidence: Sequence[dict]) -> dict:
    """One evidence dict for several searches of one condition (e.g. one per bound)."""
    if len(evidence) == 1:
        return evidence[0]
    out: dict = {"branches": [], "skipped": [], "searches": len(evidence)}
    errors = [e["error"] for e in evidence if "error" in e]
    if errors:
        out["error"] = "; ".join(errors)
    for e in evidence:
        out["branches"] += e.get("branches", [])
        out["skipped"] += e.get("skipped", [])
        for key in ("unsearched_branches", "unrealized"):
            if e.get(key):
                out[key] = out.get(key, 0) + e[key]
    res = [e["resolution"] for e in evidence if e.get("resolution") is not None]
    fin = [e["finest_cell"] for e in evidence if e.get("finest_cell") is not None]
    gr = [e["graded_cell"] for e in evidence if e.get("graded_cell") is not None]
    out["resolution"] = max(res) if res else None
    out["finest_cell"] = min(fin) if fin else None
    # every search grades the cells at its cuts: the widest of their narrowest cells is what
    # all of them resolve; one that did not grade (no weight varies in θ) has no windows
    out["graded_cell"] = max(gr) if gr else None
    out["unsolved_kinks"] = sorted({k for e in evidence for k in e.get("unsolved_kinks", [])})
    return out


def guarded_search(model: Model, margin_expr: sp.Expr, scale_expr: sp.Expr, rng: np.random.Generator,
                   **kw) -> tuple[History | None, dict]:
    """:func:`search_feature_space` for a condition's check: a failure of the search (an
    expression it cannot factor or compile, memory) is reported in the evidence instead of
    ending the check; the samples and the history search still decide."""
    try:
        return search_feature_space(model, margin_expr, scale_expr, rng, **kw)
    except (ArithmeticError, ValueError, TypeError, NotImplementedError, MemoryError,
            sp.PolynomialError) as exc:
        return None, {"error": f"{type(exc).__name__}: {exc}"[:300]}


def unsearched_verdict(status: str, message: str, evidence: dict | None) -> tuple[str, str]:
    """A *passed* with a branch of the thin set that nothing searched, or with a feature-space
    search that failed, is *inconclusive*: the samples alone do not reach narrow windows and
    corners (module docstring)."""
    if status != "passed" or not evidence:
        return status, message
    if "error" in evidence:
        return "inconclusive", (f"inconclusive: the feature-space search failed ({evidence['error']}), "
                                "so narrow windows, corners and branches were searched only by sampling; "
                                f"{message}")
    if evidence.get("unrealized"):
        return "inconclusive", (f"inconclusive: the feature-space search found a violation it could not "
                                f"realize as a history short enough to re-evaluate "
                                f"({'; '.join(evidence['skipped'])}); {message}")
    n = evidence.get("unsearched_branches")
    if not n:
        return status, message
    return "inconclusive", (f"inconclusive: {n} branch(es) of the constraint set were not searched "
                            f"({'; '.join(evidence['skipped'])}), and projection from samples reaches "
                            f"only some branches; {message}")


def feature_space_text(evidence: dict) -> str:
    """A clause for a condition's message: what the feature-space search covered."""
    if "error" in evidence:
        return f"; the feature-space search failed ({evidence['error']})"
    br = evidence.get("branches", [])
    skipped = evidence.get("skipped", [])
    res = evidence.get("resolution")
    n = evidence.get("searches", 1)
    on = (f"{len(br)} branch{'es' if len(br) != 1 else ''} of the constraint"
          if any(b != "(no constraint)" for b in br) else "the achievable feature set")
    if n > 1:
        on += f" ({n} searches)"
    text = f" + a feature-space search on {on}"
    if res is not None:
        text += f" (θ-cells ≤ {res:.2g} wide, ≥ {evidence.get('finest_cell', res):.2g} where a weight varies"
        if evidence.get("graded_cell") is not None:
            text += (f", halving down to {evidence['graded_cell']:.2g} towards every cut (θ = 0, −Δ, the "
                     "integration limits, the kinks solved for, feature instants), so the search can "
                     "represent a window next to a cut")
        text += ")"
        if evidence.get("unsolved_kinks"):
            text += ("; kinks of a weight not solved for, so no cuts: "
                     f"{'; '.join(evidence['unsolved_kinks'])} (a window next to them is only as "
                     "resolved as its cell)")
    if skipped:
        text += f"; not searched in feature space: {'; '.join(skipped)}"
    return text
