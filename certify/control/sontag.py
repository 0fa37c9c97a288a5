"""Theorem 1's universal formula, eq. (6) (Sontag's formula for MCLFs).

    u_i = κ_i(𝔞_i, 𝔟_iᵀ) = −(𝔞_i + sqrt(𝔞_i² + ‖𝔟_i‖⁴)) / ‖𝔟_i‖² · 𝔟_iᵀ   if φ ≠ 0 and 𝔟_i ≠ 0,
    u_i = 0                                                              otherwise,

with 𝔞_i, 𝔟_i of Theorem 1 (``a[i]``, ``b[i]`` of the compiled evaluator); where one
of them is not finite and φ ≠ 0, neither is u_i (NaN: the caller holds its previous
input).  Along
its outputs ``𝔞_i + 𝔟_i u_i = −sqrt(𝔞_i² + ‖𝔟_i‖⁴) ≤ 0``, which is the closed-loop
decrease (7).

Numerics: with ``β = ‖𝔟‖²`` the gain ``c = (𝔞 + sqrt(𝔞² + β²))/β`` cancels
catastrophically for ``𝔞 < 0`` and ``β → 0``; there we use the algebraically equal
``c = β/(sqrt(𝔞² + β²) − 𝔞)``, and ``hypot`` avoids overflow in ``𝔞²``.  No 0/0
occurs: ``β = 0`` takes the ``otherwise`` branch.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping

import numpy as np

from certify.control._single import single_stacked
from certify.control.inputs import input_slices
from certify.model.system import Model
from certify.numeric.compile import StackedEvaluator, evaluator
from certify.numeric.history import History, evaluate_features

__all__ = ["SontagController", "sontag_gain", "sontag_input", "sontag_inputs", "sontag_row",
           "sontag_row_exact"]


def sontag_gain(a: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """``c(𝔞, β) = (𝔞 + sqrt(𝔞² + β²))/β`` for β > 0 (0 where β = 0), cancellation-free."""
    a = np.asarray(a, dtype=float)
    beta = np.asarray(beta, dtype=float)
    r = np.hypot(a, beta)
    out = np.zeros(np.broadcast(a, beta).shape)
    pos = beta > 0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        neg_branch = beta / (r - a)  # a ≤ 0: r − a ≥ r > 0
        pos_branch = (a + r) / beta  # a > 0: no cancellation
    out = np.where(pos & (a <= 0), neg_branch, out)
    out = np.where(pos & (a > 0), pos_branch, out)
    return out


def sontag_input(a: np.ndarray, b: np.ndarray, at_origin: np.ndarray | None = None) -> np.ndarray:
    """Eq. (6) on a batch: ``a`` (B,), ``b`` (B, m) → ``u`` (B, m).

    Computed as ``u = −(c‖𝔟‖) 𝔟/‖𝔟‖`` with ``‖𝔟‖`` formed after scaling by
    ``max|𝔟_k|``, so neither ``‖𝔟‖²`` nor ``c`` under- or overflows when ``u`` itself
    is representable.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    big = np.abs(b).max(axis=1) if b.shape[1] else np.zeros(len(b))
    live = big > 0
    safe = np.where(live, big, 1.0)
    unit_scaled = b / safe[:, None]
    nb = safe * np.sqrt(np.einsum("bm,bm->b", unit_scaled, unit_scaled))  # ‖𝔟‖
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        beta = nb * nb
        r = np.hypot(a, beta)
        # magnitude c‖𝔟‖: (a + r)/‖𝔟‖ for a > 0; ‖𝔟‖·β/(r − a) = ‖𝔟‖³/(r − a) for a ≤ 0
        mag = np.where(a > 0, (a + r) / np.where(live, nb, 1.0),
                       nb * (nb / np.where(r - a > 0, r - a, 1.0)) * nb)
        direction = b / np.where(live, nb, 1.0)[:, None]
    mag = np.where(live, mag, 0.0)
    if at_origin is not None:
        mag = np.where(at_origin, 0.0, mag)
    # only where a direction component is nonzero: an overflowed magnitude (inf) times an exact
    # zero component would be NaN (and a RuntimeWarning) where eq. (6) gives 0
    direction = np.where(live[:, None], direction, 0.0)
    u = np.multiply(-mag[:, None], direction, out=np.zeros_like(direction), where=direction != 0)
    # (6) of an 𝔞 or 𝔟 that is not a number is not a number either (its formula alone
    # would turn a NaN 𝔞 into a finite input, and a NaN 𝔟 into u = 0)
    undefined = ~(np.isfinite(a) & np.all(np.isfinite(b), axis=1))
    if undefined.any():
        u[undefined] = np.nan
        if at_origin is not None:
            org = np.asarray(at_origin, dtype=bool)
            u[undefined & org] = 0.0  # φ = 0: u = 0 whatever the terms (as sontag_row)
    return u


def sontag_row(a: float, b: list[float], at_origin: bool) -> list[float]:
    """:func:`sontag_input` for one row in Python floats: the same IEEE operations in the
    same order (``np.where`` picks a branch: only that branch is computed; ``‖𝔟‖²`` summed
    as numpy's ``einsum`` sums a row — even and odd terms apart, then together — which
    :func:`sontag_row_exact` checks before this is used)."""
    m = len(b)
    if not (math.isfinite(a) and all(map(math.isfinite, b))):
        # as sontag_input: (6) of a non-finite 𝔞 or 𝔟, except at φ = 0 where u = 0
        return [0.0 if at_origin else math.nan] * m
    big = max(abs(x) for x in b) if m else 0.0
    live = big > 0
    safe = big if live else 1.0
    sq = [(x / safe) * (x / safe) for x in b]
    if m > 1:  # (plain left-to-right sums: the builtin sum compensates on Python ≥ 3.12)
        even = odd = 0.0
        for v in sq[0::2]:
            even += v
        for v in sq[1::2]:
            odd += v
        ss = even + odd
    else:
        ss = sq[0] if m else 0.0
    nb = safe * math.sqrt(ss)
    r = float(np.hypot(a, nb * nb))
    den = nb if live else 1.0
    if a > 0:
        mag = (a + r) / den
    else:
        ra = r - a
        mag = nb * (nb / (ra if ra > 0 else 1.0)) * nb
    if not live or at_origin:
        mag = 0.0
    neg = -mag
    return [neg * (x / den) if live and x != 0 else 0.0 for x in b]


@functools.cache
def sontag_row_exact(m: int) -> bool:
    """Whether :func:`sontag_row` gives :func:`sontag_input`'s bits for input dimension
    ``m`` on this numpy (a probe of 400 rows over 12 decades, zeros and the origin)."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal(400) * 10.0 ** rng.integers(-6, 6, 400)
    b = rng.standard_normal((400, m)) * 10.0 ** rng.integers(-6, 6, (400, m))
    b[::17] = 0.0
    b[::7, 0] = 0.0
    org = np.zeros(400, dtype=bool)
    org[::23] = True
    with np.errstate(all="ignore"):
        want = sontag_input(a, b, at_origin=org)
        try:
            got = np.array([sontag_row(float(a[i]), b[i].tolist(), bool(org[i])) for i in range(400)])
        except (ArithmeticError, ValueError):
            return False
    return bool(np.array_equal(got.reshape(want.shape), want))


def sontag_inputs(a: np.ndarray, b: np.ndarray, at_origin: np.ndarray | None = None) -> np.ndarray:
    """Eq. (6) for many subsystems of one input dimension at once: ``a`` (B, S), ``b``
    (B, S, m) → ``u`` (B, S, m).

    The rows are stacked into one batch of :func:`sontag_input` (every operation in it
    is per row), so subsystem ``s`` gets exactly the input ``sontag_input(a[:, s],
    b[:, s])`` gives, bit for bit, in one call instead of ``S``.
    """
    b = np.asarray(b, dtype=float)
    B, S, m = b.shape
    a = np.asarray(a, dtype=float).reshape(B * S)
    org = None if at_origin is None else np.asarray(at_origin).reshape(B * S)
    return sontag_input(a, b.reshape(B * S, m), at_origin=org).reshape(B, S, m)


class SontagController:
    """The distributed controller of Theorem 1 for every subsystem with an MCLF.

    ``features`` lists the feature symbols it reads; call it with a feature array
    ``F`` of shape ``(len(features), B)`` (or use :meth:`on_history`).  Returns
    ``{subsystem: u (B, m_i)}``; :meth:`stacked` returns the model's whole input vector
    (``(B, Σ m_i)``, zero for subsystems it does not drive).  The formula ignores
    ``input_bounds``; pass ``saturate=True`` to clip to the box (then (7) is no longer
    guaranteed, and :meth:`decrease` tells by how much).

    ``𝔞_i, 𝔟_i, V_i`` come from one :class:`~certify.numeric.compile.StackedEvaluator`
    and (6) is applied to all subsystems of one input dimension in one
    :func:`sontag_inputs` call: a family of 10⁴ subsystems costs a few numpy calls per
    evaluation, not 10⁴ formula evaluations.
    """

    def __init__(self, model: Model, *, saturate: bool = False, stack_min: int | None = None):
        self.model = model
        self.saturate = saturate
        self.subsystems = tuple(
            s.name for s in model.subsystems if s.name in model.derived.lyapunov and s.m > 0
        )
        blocks = [(("a", "b", "V"), self.subsystems)]
        self._st = StackedEvaluator(model, blocks, min_group=stack_min)
        self._st_call = single_stacked(model, self._st, blocks)  # lean for one history
        self.features = self._st.features
        self.slices, k = input_slices(model)  # the model's input vector: subsystem -> columns
        self.m = k
        lo, hi = np.full(k, -np.inf), np.full(k, np.inf)
        by_m: dict[int, list[str]] = {}
        for name in self.subsystems:
            sub = model.subsystem(name)
            by_m.setdefault(sub.m, []).append(name)
            if saturate and sub.input_bounds is not None:
                lo[self.slices[name]] = [float(a) for a, _ in sub.input_bounds]
                hi[self.slices[name]] = [float(b) for _, b in sub.input_bounds]
        self._box = (lo, hi) if saturate and (np.isfinite(lo).any() or np.isfinite(hi).any()) else None
        cols = self._st.columns
        # per input dimension: columns of a, V (S,), of b (S, m), of u (S, m)
        self._groups = [
            (m, np.array([cols["a"][s].start for s in names], dtype=np.intp),
             np.array([range(cols["b"][s].start, cols["b"][s].stop) for s in names],
                      dtype=np.intp).reshape(len(names), m),
             np.array([range(self.slices[s].start, self.slices[s].stop) for s in names],
                      dtype=np.intp).reshape(len(names), m))
            for m, names in by_m.items()]
        self._ev_full = None
        # one history, in Python floats where that is exact here (sontag_row_exact)
        self._rows = ([(ac.tolist(), bc.tolist(), uc.tolist()) for _m, ac, bc, uc in self._groups]
                      if all(sontag_row_exact(m) for m, *_ in self._groups) else None)
        # where a, b, V sit in the lean call's flat outputs (:meth:`one`)
        flat = getattr(self._st_call, "flat", None)
        self._flat_at = (None if flat is None else
                         tuple(flat.columns[q].tolist() for q in ("a", "b", "V")))
        # a subclass with its own formula is called as it is, never bypassed by the floats
        self._own_formula = (type(self).stacked is SontagController.stacked
                             and type(self).inputs is SontagController.inputs)

    def one(self, F1: list) -> list | None:
        """:meth:`stacked` for one history given as a list of floats (its features), on
        Python floats throughout: the same numbers (the float code and :func:`sontag_row`),
        or None where numpy must do it (no float code, an inf or NaN, a box to clip)."""
        if self._rows is None or self._flat_at is None or self._box is not None \
                or not self._own_formula:
            return None
        vals = self._st_call.flat.floats(F1)
        if vals is None:
            return None
        # (float(): a constant output may be a Python int)
        a, b, V = ([float(vals[p]) for p in at] for at in self._flat_at)
        return self._row_inputs(a, b, V)

    @property
    def _ev(self):
        """The per-quantity evaluator (``terms``/``decrease``), compiled when first asked."""
        if self._ev_full is None:
            names = [f"{q}[{s}]" for s in self.subsystems for q in ("a", "b", "V")]
            self._ev_full = evaluator(self.model, names)
        return self._ev_full

    def terms(self, F: np.ndarray | Mapping) -> dict[str, np.ndarray]:
        return self._ev(F)

    def inputs(self, vals: Mapping[str, np.ndarray]) -> np.ndarray:
        """Eq. (6) from stacked ``a``, ``b``, ``V`` (:class:`StackedEvaluator` output): ``(B, m)``."""
        a, b, V = vals["a"], vals["b"], vals["V"]
        B = a.shape[0]
        if B == 1 and self._rows is not None:
            one = self._one_row(a[0].tolist(), b[0].tolist(), V[0].tolist())
            if one is not None:
                return one
        u = np.zeros((B, self.m))
        for _m, ac, bc, uc in self._groups:
            # φ = 0 (V_i = 0 at the equilibrium) takes the "otherwise" branch of (6).
            u[:, uc] = sontag_inputs(a[:, ac], b[:, bc], at_origin=V[:, ac] == 0)
        if self._box is not None:
            u = np.clip(u, *self._box)
        return u

    def _one_row(self, a: list[float], b: list[float], V: list[float]) -> np.ndarray | None:
        """:meth:`inputs` for one history by :func:`sontag_row` (None: numpy must do it)."""
        u = self._row_inputs(a, b, V)
        if u is None:
            return None
        out = np.array([u])
        return np.clip(out, *self._box) if self._box is not None else out

    def _row_inputs(self, a: list[float], b: list[float], V: list[float]) -> list[float] | None:
        """The input vector of one history from its stacked ``a``, ``b``, ``V`` (lists) by
        :func:`sontag_row`, unclipped; None where a float operation raised."""
        u = [0.0] * self.m
        try:
            for ac, bc, uc in self._rows:  # type: ignore[union-attr]
                for i, bj, uj in zip(ac, bc, uc):
                    row = sontag_row(a[i], [b[j] for j in bj], V[i] == 0)
                    for j, v in zip(uj, row):
                        u[j] = v
        except (ArithmeticError, ValueError):
            return None
        return u

    def stacked(self, F: np.ndarray | Mapping) -> np.ndarray:
        """The model's input vector ``(B, Σ m_i)`` (zero for subsystems without (6))."""
        if isinstance(F, Mapping):
            cols = [np.asarray(F[s], dtype=float) for s in self.features]
            shape = np.broadcast_shapes(*(c.shape for c in cols)) if cols else (1,)
            F = np.stack([np.broadcast_to(c, shape) for c in cols]) if cols else np.zeros((0, 1))
            F = F.reshape(len(self.features), -1)
        return self.inputs(self._st_call(np.asarray(F, dtype=float)))

    def __call__(self, F: np.ndarray | Mapping) -> dict[str, np.ndarray]:
        u = self.stacked(F)
        return {s: u[:, self.slices[s]] for s in self.subsystems}

    def on_history(self, hist: History) -> dict[str, np.ndarray]:
        return self(evaluate_features(self.model, hist, self.features))

    def decrease(self, F: np.ndarray | Mapping) -> dict[str, np.ndarray]:
        """``𝔞_i + 𝔟_i u_i`` along the controller's output (≤ 0 is eq. (7))."""
        vals = self._ev(F)
        u = self(F)
        return {s: vals[f"a[{s}]"] + np.einsum("bm,bm->b", vals[f"b[{s}]"], u[s])
                for s in self.subsystems}
