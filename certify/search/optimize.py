"""Local adversarial search over histories: minimise a condition's margin.

Random sampling misses thin failure sets (DESIGN.md §1: with ``U_i = R^m`` eq. (5)
and eq. (8) bite only on ``{b_i = 0}``; a violation may live in a small corner of
the region).  :func:`minimize_margin` starts from the worst samples and descends on
the margin with :mod:`scipy.optimize`, over a finite-dimensional family of PC
histories:

* one value per piece and state (piecewise constant; ``shape="linear"`` gives the
  two end values of each piece instead), which drive every integral feature, and
* an *independent* point value per state at every feature instant (``0``, each
  ``-τ``, each integral limit).  DESIGN.md §1: a PC function can be changed on a
  null set, so point values at distinct instants are independent of each other and
  of the integrals — the search must be free to move them separately, or it cannot
  reach e.g. ``x(0) = 1, x(t−τ) = −1`` with ``∫ x² = 0``.

All parameters are kept inside ``box`` (L-BFGS-B bounds).  Gradients are forward
differences evaluated in **one batched call** of the margin function per iterate
(``dim + 1`` histories), so a margin built on :class:`~certify.numeric.compile.Evaluator`
costs one vectorised evaluation per gradient.

Moving ``φ(0)`` onto a set ``{c = 0}`` (or ``c = target``) is
:func:`certify.search.project.project` — the one projection implementation.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize as so
import sympy as sp

from certify.errors import UsageError
from certify.model.features import DelayFeature, DoubleIntegralFeature, IntegralFeature, StateFeature
from certify.model.system import Model
from certify.numeric.history import History, integral_spec, region_box

__all__ = ["HistoryParametrisation", "minimize_margin"]

MarginFn = Callable[[History], np.ndarray]


@dataclass(frozen=True, eq=False)
class HistoryParametrisation:
    """Map between a parameter vector ``z`` and single histories (see module docstring).

    ``z = [pieces (n × P or n × 2P), points (n × T)]`` flattened; ``instants`` are the
    feature instants that get independent point values.  ``hold_current`` removes the
    current state ``φ(0)`` from ``z`` (it is then taken from ``held``).
    """

    edges: np.ndarray
    n: int
    instants: tuple[float, ...]
    shape: str
    lo: np.ndarray
    hi: np.ndarray
    hold_current: bool = False

    def __post_init__(self) -> None:
        if self.shape not in ("constant", "linear"):
            raise UsageError(f"shape={self.shape!r} must be 'constant' or 'linear'")
        if self.lo.shape != (self.n,) or self.hi.shape != (self.n,) or np.any(self.lo > self.hi):
            raise UsageError(f"box must be two arrays of shape ({self.n},) with lo <= hi")

    @property
    def pieces(self) -> int:
        return self.edges.size - 1

    @property
    def free_instants(self) -> tuple[float, ...]:
        return tuple(t for t in self.instants if not (self.hold_current and t == 0.0))

    @property
    def dim(self) -> int:
        per = self.pieces * (2 if self.shape == "linear" else 1)
        return self.n * (per + len(self.free_instants))

    def bounds(self) -> list[tuple[float, float]]:
        per = self.pieces * (2 if self.shape == "linear" else 1)
        lo = np.concatenate([np.repeat(self.lo, per), np.tile(self.lo, len(self.free_instants))])
        hi = np.concatenate([np.repeat(self.hi, per), np.tile(self.hi, len(self.free_instants))])
        return list(zip(lo.tolist(), hi.tolist()))

    def encode(self, h: History) -> np.ndarray:
        """Parameters of each history in ``h``: ``(B, dim)`` (pieces averaged if constant)."""
        if self.shape == "linear":
            pieces = np.concatenate([h.left, h.right], axis=2)
        else:
            pieces = 0.5 * (h.left + h.right)
        pts = [h.value_at(t) for t in self.free_instants]
        flat = [pieces.reshape(h.batch, -1)]
        if pts:
            flat.append(np.stack(pts, axis=1).reshape(h.batch, -1))  # (B, T, n)
        z = np.concatenate(flat, axis=1)
        return np.clip(z, *np.array(self.bounds()).T)

    def decode(self, z: np.ndarray, held: np.ndarray | None = None) -> History:
        """Histories for parameter rows ``z`` ``(B, dim)``; ``held`` ``(B, n)`` is ``φ(0)``."""
        z = np.atleast_2d(z)
        B, P, n = z.shape[0], self.pieces, self.n
        per = P * (2 if self.shape == "linear" else 1)
        pieces = z[:, : n * per].reshape(B, n, per)
        if self.shape == "linear":
            left, right = pieces[:, :, :P], pieces[:, :, P:]
        else:
            left = right = pieces
        pts_flat = z[:, n * per:].reshape(B, len(self.free_instants), n)
        points = {t: pts_flat[:, j, :] for j, t in enumerate(self.free_instants)}
        if self.hold_current:
            if held is None:
                raise UsageError("hold_current needs the held current states")
            points[0.0] = np.broadcast_to(np.asarray(held, float), (B, n)).copy()
        return History(self.edges, left, right, points)

    def live(self, model: Model, features: Sequence[sp.Symbol]) -> np.ndarray:
        """``(dim,)`` mask of the coordinates that can change any of ``features`` (feature
        symbols of ``model``): a point value at its instant, the pieces of a state a delayed value
        falls back on, the pieces of the states an integral reads; over-approximated (a state's
        pieces whole), never under."""
        P, n, free = self.pieces, self.n, self.free_instants
        per = P * (2 if self.shape == "linear" else 1)
        mask = np.zeros(self.dim, dtype=bool)
        col = {s: j for j, s in enumerate(model.state_symbols)}
        by_name = {s: j for j, s in enumerate(model.states)}

        def point(j: int, t: float) -> bool:
            for k, u in enumerate(free):
                if abs(u - t) <= 1e-12 * max(1.0, abs(t)):
                    mask[n * per + k * n + j] = True
                    return True
            return self.hold_current and t == 0.0  # φ(0) is held: nothing in z moves it

        for sym in features:
            f = model.features.feature(sym)
            if isinstance(f, StateFeature | DelayFeature):
                j = by_name[f.state]
                if not point(j, 0.0 if isinstance(f, StateFeature) else -float(f.tau)):
                    mask[j * per:(j + 1) * per] = True
            elif isinstance(f, IntegralFeature | DoubleIntegralFeature):
                for s in sp.sympify(integral_spec(f)[0]).free_symbols:
                    if s in col:
                        mask[col[s] * per:(col[s] + 1) * per] = True
            else:
                mask[:] = True
        return mask


def _safe(m: np.ndarray) -> np.ndarray:
    """Non-finite margins (undefined, outside the domain) are never a descent target."""
    m = np.asarray(m, dtype=float)
    return np.where(np.isfinite(m), m, np.inf)


def minimize_margin(
    model: Model,
    margin_fn: MarginFn,
    starts: History,
    box: tuple[np.ndarray, np.ndarray] | None = None,
    *,
    iterations: int = 200,
    rng: np.random.Generator | None = None,
    shape: str = "constant",
    hold_current: bool = False,
    method: str = "auto",
    features: Sequence[sp.Symbol] | None = None,
    stop: Callable[[int, History, float], bool] | None = None,
) -> tuple[History, np.ndarray]:
    """Minimise ``margin_fn`` locally from each history in ``starts``.

    Parameters
    ----------
    model:
        Supplies the feature instants that get independent point values.
    margin_fn:
        ``History (batch B) -> (B,)`` margins, vectorised over the batch.  Lower is
        worse; NaN or ±inf mean "undefined / outside the domain here" and are treated
        as ``+inf`` by the search (never as a good point).  Normalise it (e.g.
        ``m / (1 + scale)``) if raw margins blow up near a boundary.
    starts:
        The starting histories (e.g. the worst samples), batch ``S``; their edge grid
        is used for the search.
    box:
        ``(lo, hi)``, each ``(n,)``: every piece value and point value stays in it
        (default: the model's region, :func:`~certify.numeric.history.region_box`).
    iterations:
        Iteration cap per start (L-BFGS-B ``maxiter``; Nelder–Mead ``maxiter``).
    rng:
        Only used to jitter a start whose finite-difference gradient is exactly zero
        (a flat start, e.g. a constant equilibrium history); seeded ⇒ reproducible.
    shape:
        ``"constant"`` (one value per piece, DESIGN's default family) or ``"linear"``.
    hold_current:
        Keep ``φ(0)`` of each start fixed (only the rest of the history moves) — for
        searching on a set ``{c = 0}`` found by :func:`certify.search.project.project`.
    method:
        ``"L-BFGS-B"`` (forward-difference gradients in one batched call),
        ``"Nelder-Mead"`` (bounded), or ``"auto"``: Nelder–Mead for ``dim ≤ 6``.
    features:
        The feature symbols ``margin_fn`` reads, if known: a coordinate none of them depends
        on (:meth:`HistoryParametrisation.live`) has a forward difference of exactly 0, so it
        is not evaluated (a robot's (5) reads the positions of all four robots, not their angles:
        136 of 204 coordinates).
    stop:
        ``stop(s, end, margin)`` after start ``s`` (in order), with its end point (one history)
        and margin: ``True`` ends the search there (the caller has what it searched for, e.g. a
        violation it confirmed); the starts not run are returned as they were.

    Returns
    -------
    ``(best, margins)``: a History batch of ``S`` histories — for each start, the
    better of the start itself and the optimiser's end point — and their margins
    ``(S,)`` as returned by ``margin_fn`` (non-finite kept as returned).  Same inputs
    and same ``rng`` state ⇒ identical output.  The caller re-evaluates any
    violation independently before reporting it.
    """
    if iterations < 1:
        raise UsageError(f"iterations={iterations!r} must be a positive integer")
    if method not in ("auto", "L-BFGS-B", "Nelder-Mead"):
        raise UsageError(f"method={method!r} must be 'auto', 'L-BFGS-B' or 'Nelder-Mead'")
    lo, hi = region_box(model) if box is None else (np.asarray(box[0], float), np.asarray(box[1], float))
    instants = tuple(sorted({float(t) for t in model.features.instants()}))
    par = HistoryParametrisation(starts.edges, starts.n, instants, shape, lo, hi, hold_current)
    rng = rng if rng is not None else np.random.default_rng(0)
    bounds = par.bounds()
    blo, bhi = np.array(bounds).T
    span = np.maximum(bhi - blo, 1e-12)
    step = 1e-7 * np.maximum(span, 1.0)
    Z0 = par.encode(starts)
    held_all = starts.value_at(0.0)
    start_m = np.asarray(margin_fn(starts), dtype=float)
    meth = method if method != "auto" else ("Nelder-Mead" if par.dim <= 6 else "L-BFGS-B")
    live = np.flatnonzero(par.live(model, features)) if features is not None else np.arange(par.dim)
    out_z = Z0.copy()
    out_m = np.full(starts.batch, np.nan)
    ran = starts.batch
    for s in range(starts.batch):
        held = held_all[s:s + 1]

        def fval(z: np.ndarray, held=held) -> float:
            return float(_safe(margin_fn(par.decode(z[None], held)))[0])

        def fgrad(z: np.ndarray, held=held) -> tuple[float, np.ndarray]:
            # Forward differences, stepping away from the nearer bound, in one batch (the
            # coordinates the margin reads; the others' differences are 0).
            h = np.where(z + step <= bhi, step, -step)[live]
            Z = np.repeat(z[None], live.size + 1, axis=0)
            Z[np.arange(1, live.size + 1), live] += h
            m = _safe(margin_fn(par.decode(Z, np.repeat(held, live.size + 1, axis=0))))
            f0 = m[0]
            g = np.zeros(par.dim)
            if not np.isfinite(f0):
                return 1e300, g
            g[live] = np.where(np.isfinite(m[1:]), (m[1:] - f0) / h, 0.0)
            return float(f0), g

        z0 = Z0[s].copy()
        if meth == "L-BFGS-B":
            f0, g0 = fgrad(z0)
            if np.isfinite(f0) and f0 < 1e300 and not np.any(g0):
                z0 = np.clip(z0 + 1e-3 * span * rng.standard_normal(par.dim), blo, bhi)
            res = so.minimize(fgrad, z0, jac=True, method="L-BFGS-B", bounds=bounds,
                              options={"maxiter": iterations})
        else:
            res = so.minimize(lambda z: min(fval(z), 1e300), z0, method="Nelder-Mead",
                              bounds=bounds, options={"maxiter": iterations, "xatol": 1e-10,
                                                      "fatol": 1e-14})
        z = np.clip(res.x, blo, bhi)
        out_z[s] = z
        end = par.decode(z[None], held)
        out_m[s] = np.asarray(margin_fn(end), dtype=float)[0]
        if stop is not None and stop(s, end, float(out_m[s])):
            ran = s + 1
            break
    best = par.decode(out_z, held_all)
    # Keep a start that is better than where the optimiser ended (the encoding may
    # have averaged its pieces), and every start not run.
    keep_start = (_safe(start_m) < _safe(out_m)) | (np.arange(starts.batch) >= ran)
    if np.any(keep_start):
        left = np.where(keep_start[:, None, None], starts.left, best.left)
        right = np.where(keep_start[:, None, None], starts.right, best.right)
        keys = set(best.points) | set(starts.points)
        pts = {t: np.where(keep_start[:, None], starts.value_at(t), best.value_at(t)) for t in keys}
        best = History(best.edges, left, right, pts)
        out_m = np.where(keep_start, start_m, out_m)
    return best, out_m
