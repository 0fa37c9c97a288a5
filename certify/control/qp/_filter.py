"""The QP safety filter of eq. (11) for one subsystem: solve, verify, fall back.

Every solution is verified here, independently of the solver; what is not verified is
decided between "infeasible" (with a Farkas certificate or an all-zero row that cannot
be met) and "fallback", and the configured policy supplies the input.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from certify.control.qp._backends import CvxpyBackend, DaqpBackend
from certify.control.qp._daqp_direct import DirectDaqp
from certify.control.qp._results import QPResult, StatusLog, readonly, trusted_result
from certify.control.qp._settings import APPLIED, FLAG_OK, STATUSES, QPSettings
from certify.errors import UsageError

__all__ = ["SafetyFilter"]


def _as_bound(value: Any, m: int, name: str, default: float) -> np.ndarray:
    if value is None:
        return np.full(m, default)
    try:
        arr = np.array(np.broadcast_to(np.asarray(value, dtype=float), (m,)))
    except (TypeError, ValueError) as exc:
        raise UsageError(f"{name}={value!r} must be a number or an array of shape ({m},)") from exc
    if np.isnan(arr).any():
        raise UsageError(f"{name}={value!r} contains NaN; use ±inf for an absent bound")
    return arr


def _first_bad(arr: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])


def _norms(A: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...ij,...ij->...i", A, A))


_F64 = np.dtype(np.float64)
_negative, _subtract, _add = np.negative, np.subtract, np.add
_clock = time.perf_counter
try:  # the clip ufunc itself: np.clip wraps it in Python calls costing twice as much
    from numpy._core.umath import clip as _clip_into
except ImportError:  # numpy < 2
    from numpy.core.umath import clip as _clip_into


class SafetyFilter:
    """The QP of eq. (11) for one subsystem: ``m`` inputs, ``k`` barrier rows, a box.

    ``lower``/``upper``: scalars or ``(m,)`` arrays, ``±inf`` for an absent bound.
    Built once (the cvxpy problem, the DAQP buffers) and re-solved on every call; every
    call is appended to :attr:`log`.  See :mod:`certify.control.qp` for the exact meaning of
    status, applied policy and violation.  Not thread-safe (it re-uses buffers).
    """

    def __init__(
        self,
        m: int,
        k: int,
        lower: Any = None,
        upper: Any = None,
        settings: QPSettings | None = None,
        log: StatusLog | None = None,
    ):
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
            raise UsageError(f"m={m!r} must be a positive int (number of inputs)")
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
            raise UsageError(f"k={k!r} must be a non-negative int (number of barrier rows)")
        settings = QPSettings() if settings is None else settings
        if not isinstance(settings, QPSettings):
            raise UsageError(f"settings={settings!r} must be a QPSettings")
        if log is not None and not isinstance(log, StatusLog):
            raise UsageError(f"log={log!r} must be a StatusLog or None")
        self.m, self.k = int(m), int(k)
        self.lower = readonly(_as_bound(lower, self.m, "lower", -np.inf))
        self.upper = readonly(_as_bound(upper, self.m, "upper", np.inf))
        if np.any(self.lower > self.upper) or np.any(self.lower == np.inf) or np.any(self.upper == -np.inf):
            raise UsageError(
                f"input box lower={self.lower.tolist()!r}, upper={self.upper.tolist()!r} is "
                "empty; need lower <= upper, lower < inf and upper > -inf"
            )
        self.settings = settings
        self.log = StatusLog() if log is None else log
        self.solver_name = settings.resolved_solver
        self._policy = APPLIED.index(settings.on_infeasible)
        self._tol = settings.feas_tol
        self._has_box = bool(np.isfinite(self.lower).any() or np.isfinite(self.upper).any())
        if self.k == 0:
            self._backend: Any = None  # no barrier: eq. (11) is the projection onto the box
        elif self.solver_name == "daqp":
            self._backend = DaqpBackend(self.m, self.k, self.lower, self.upper, settings)
        else:
            self._backend = CvxpyBackend(self.m, self.k, self.lower, self.upper, settings)
        self._nan_k = readonly(np.full(self.k, np.nan))
        self._nan_m = readonly(np.full(self.m, np.nan))
        self._daqp = self.solver_name == "daqp" and self.k > 0
        self._nb = self._backend.nb if self._daqp else 0
        self._u_shape, self._A_shape, self._b_shape = (self.m,), (self.k, self.m), (self.k,)

    def __repr__(self) -> str:
        return (
            f"SafetyFilter(m={self.m}, k={self.k}, lower={self.lower.tolist()}, "
            f"upper={self.upper.tolist()}, settings={self.settings!r})"
        )

    # ---------------------------------------------------------------- validation

    def _coerce(self, u_nom: Any, A: Any, b: Any, u_prev: Any, lead: tuple[int, ...]):
        """Arrays of the right dtype and shape (finiteness is checked separately)."""
        m, k = self.m, self.k
        if not (type(u_nom) is np.ndarray and u_nom.dtype == _F64):
            u_nom = np.asarray(u_nom, dtype=float)
        if not (type(A) is np.ndarray and A.dtype == _F64):
            A = np.asarray(A, dtype=float)
        if not (type(b) is np.ndarray and b.dtype == _F64):
            b = np.asarray(b, dtype=float)
        if u_nom.shape != (*lead, m) or A.shape != (*lead, k, m) or b.shape != (*lead, k):
            raise UsageError(
                f"shapes u_nom {u_nom.shape}, A {A.shape}, b {b.shape}; expected "
                f"{(*lead, m)}, {(*lead, k, m)}, {(*lead, k)} for this filter (m={m}, k={k})"
            )
        if u_prev is not None:
            u_prev = np.asarray(u_prev, dtype=float)
            if u_prev.shape != (*lead, m):
                raise UsageError(f"u_prev has shape {u_prev.shape}, expected {(*lead, m)}")
            if not np.isfinite(u_prev).all():
                raise UsageError(f"u_prev is not finite at index {_first_bad(u_prev)}")
        return u_nom, A, b, u_prev

    @staticmethod
    def _require_finite(u_nom: np.ndarray, A: np.ndarray, b: np.ndarray) -> None:
        for name, arr in (("u_nom", u_nom), ("A", A), ("b", b)):
            if not np.isfinite(arr).all():
                bad = _first_bad(arr)
                raise UsageError(
                    f"{name} is not finite at index {bad} (value {arr[bad]!r}): the barrier "
                    "or nominal controller failed to evaluate upstream, and no safe input "
                    "can be derived from it; fix or catch it there"
                )

    # ---------------------------------------------------------------- core, one problem

    def _clip(self, x: np.ndarray) -> np.ndarray:
        if self._has_box:
            _clip_into(x, self.lower, self.upper, out=x)
        return x

    def _feasible(self, A: np.ndarray, b: np.ndarray, u: np.ndarray) -> tuple[bool, float]:
        """Verify ``A u ≤ b`` within ``feas_tol·s_r``; also return the measured violation."""
        r = A @ u
        r -= b
        rmax = float(r.max())
        if rmax <= self._tol:  # s_r ≥ 1: sufficient, and the common case
            return True, max(rmax, 0.0)
        if not math.isfinite(rmax):
            return False, math.inf
        scale = np.abs(A).sum(axis=-1) * float(np.max(np.abs(u)))
        ok = bool(np.all(r <= self._tol * np.maximum(np.maximum(scale, np.abs(b)), 1.0)))
        return ok, rmax

    def _one(self, u_nom: np.ndarray, A: np.ndarray, b: np.ndarray, u_prev: np.ndarray | None):
        """Solve one problem: (u, status, applied, violation, λ, ν, iterations)."""
        if self.k == 0:
            u = self._clip(u_nom.copy())
            # Projection onto the box: ν = 2(u_nom − u) makes stationarity exact.
            return u, 0, 0, 0.0, self._nan_k, 2.0 * (u_nom - u), 0
        x, lam, nu, flag, iters = self._backend.qp(u_nom, A, b)
        if flag == FLAG_OK:
            u = self._clip(x)
            ok, viol = self._feasible(A, b, u)
            if ok:
                return u, 0, 0, viol, lam, nu, iters
        return self._fallback(u_nom, A, b, u_prev, iters)

    def _violation(self, A: np.ndarray, b: np.ndarray, u: np.ndarray) -> float:
        return max(0.0, float(np.max(A @ u - b)))

    def _fallback(self, u_nom, A, b, u_prev, iters):
        """The QP was not solved: decide infeasible vs fallback, then apply the policy."""
        norms = _norms(A)
        zero = norms == 0.0
        safe = np.where(zero, 1.0, norms)
        # An all-zero row with b_r < −tol cannot be met by any u: certainly infeasible.
        certain = bool(np.any(b[zero] < -self._tol * np.maximum(np.abs(b[zero]), 1.0)))
        # The least-violation LP with every row free: t* > tol certifies that no input
        # in the box meets every row.
        x1, lam1, flag, it = self._backend.lp(A, b, np.ones(self.k))
        iters += it
        u_lv = None
        if flag == FLAG_OK:
            u1 = self._clip(x1)
            feasible1, _ = self._feasible(A, b, u1)
            r1 = A @ u1 - b
            if feasible1 and not certain:
                # Feasible after all (the QP solve failed for numerical reasons): re-solve
                # with unit rows, relaxed by at most what u1 already violates (≤ tol), and
                # accept only a verified solution.
                x2, lam, nu, flag2, it2 = self._backend.qp(
                    u_nom, A / safe[:, None], (b + np.maximum(r1, 0.0)) / safe
                )
                iters += it2
                if flag2 == FLAG_OK:
                    u2 = self._clip(x2)
                    ok, viol = self._feasible(A, b, u2)
                    if ok:
                        return u2, 0, 0, viol, lam / safe, nu, iters
                status = 2
                u_lv = u1
            else:
                # "infeasible" needs evidence that does not trust the solver: the LP's
                # row duals as a Farkas certificate (see _infeasibility_bound).
                bound = self._infeasibility_bound(A, b, lam1)
                certified = bound > self._tol * max(1.0, float(np.abs(b).max()))
                status = 1 if (certified or certain) else 2
                if self._policy == 3:
                    u_lv, it = self._least_violating(u_nom, A, b, safe, u1, r1, lam1)
                    iters += it
        else:
            status = 1 if certain else 2
        policy = self._policy
        if policy == 3 and u_lv is None:
            policy = 2  # the LP failed: nominal (clipped), recorded as such
        if policy == 1:
            u = self._clip(np.zeros(self.m) if u_prev is None else u_prev.copy())
        elif policy == 2:
            u = self._clip(u_nom.copy())
        else:
            u = u_lv
        return u, status, policy, self._violation(A, b, u), self._nan_k, self._nan_m, iters

    def _infeasibility_bound(self, A: np.ndarray, b: np.ndarray, y: np.ndarray) -> float:
        """A certified lower bound on ``max_r (a_r·u − b_r)`` over the whole box.

        For weights ``y ≥ 0`` with ``Σ y = 1``: ``max_r (A u − b)_r ≥ yᵀ(A u − b) ≥
        min_{u ∈ box} (Aᵀy)ᵀu − bᵀy``, and the minimum over a box is explicit.  A positive
        value proves the QP infeasible (Farkas), whichever solver produced ``y``.
        Unbounded coordinates need ``(Aᵀy)_j = 0`` up to rounding, else −inf.
        """
        y = np.maximum(np.asarray(y, float), 0.0)
        total = float(y.sum())
        if not (math.isfinite(total) and total > 0.0):
            return -math.inf
        y = y / total
        best = self._bound_for(A, b, y)
        unbounded = ~(np.isfinite(self.lower) & np.isfinite(self.upper))
        if unbounded.any():
            # Duals from DAQP's proximal LP iterations are only ~1e-7 accurate, and an
            # unbounded coordinate needs (Aᵀy)_j = 0: correct y on its support by the
            # least-norm step onto {A_Sᵀy_S = 0 on those coordinates, Σ y_S = 1}.
            S = y > 1e-6 * float(y.max())
            M = np.vstack((A[S][:, unbounded].T, np.ones((1, int(S.sum())))))
            rhs = np.zeros(M.shape[0])
            rhs[-1] = 1.0
            step = np.linalg.lstsq(M, rhs - M @ y[S], rcond=None)[0]
            ys = y[S] + step
            if np.all(ys >= 0.0):
                y2 = np.zeros_like(y)
                y2[S] = ys
                best = max(best, self._bound_for(A, b, y2 / y2.sum()))
        return best

    def _bound_for(self, A: np.ndarray, b: np.ndarray, y: np.ndarray) -> float:
        g = A.T @ y
        noise = 1e-12 * (np.abs(A).T @ y)
        g = np.where(np.abs(g) <= noise, 0.0, g)
        lo, hi = self.lower, self.upper
        with np.errstate(invalid="ignore"):
            terms = np.where(g > 0, g * lo, np.where(g < 0, g * hi, 0.0))
        value = float(terms.sum() - b @ y)
        return value if math.isfinite(value) else -math.inf

    def _least_violating(self, u_nom, A, b, safe, u, r, lam):
        """Lexicographic least violation, then the point closest to ``u_nom``.

        Minimising only the *maximal* violation would let every other row be violated
        as much as the worst one (an all-zero row with b < 0 fixes t* whatever u is).
        So, as in lexicographic min-max: the rows that bind at t* (positive LP dual)
        get their relaxation fixed at t*, and t is minimised again over the remaining
        rows, until the rest can be met.  Finally the QP is solved with every row
        relaxed by what the last LP point ``u`` violates it by (so it is feasible), which
        picks, among the least-violating inputs, the one closest to ``u_nom``.
        Returns (u, iterations); ``u`` is the last LP point if the final QP fails.
        """
        k, tol, iters = self.k, self._tol, 0
        free = np.ones(k, dtype=bool)
        relax = np.zeros(k)
        for _ in range(k):
            t = max(float(r[free].max()), 0.0)
            if t <= tol * max(1.0, float(np.abs(b[free]).max())):
                break
            binding = free & (lam > 1e-9 * max(1.0, float(lam.max())))
            if not binding.any():  # dual degenerate: fix the rows attaining t instead
                binding = free & (r >= t - tol * max(1.0, t))
            relax[binding] = t
            free &= ~binding
            if not free.any():
                break
            x, lam_next, flag, it = self._backend.lp(A, b + relax, free.astype(float))
            iters += it
            if flag != FLAG_OK:
                break
            u_next = self._clip(x)
            r_next = A @ u_next - b
            fixed = ~free
            if np.any(r_next[fixed] > relax[fixed] + tol * np.maximum(1.0, relax[fixed])):
                break  # the LP did not respect the fixed rows: keep the previous point
            u, r, lam = u_next, r_next, lam_next
        bound = b + np.maximum(r, 0.0)  # u meets it: the final QP is feasible
        x2, _, _, flag, it = self._backend.qp(u_nom, A / safe[:, None], bound / safe)
        iters += it
        if flag == FLAG_OK:
            u2 = self._clip(x2)
            r2 = A @ u2 - b
            # Accept only if no row is (beyond rounding) worse than at the LP point.
            if np.all(r2 <= np.maximum(r, 0.0) + tol * np.maximum(1.0, np.abs(bound))):
                return u2, iters
        return u, iters

    # ---------------------------------------------------------------- public

    def solve(self, u_nom: Any, A: Any, b: Any, u_prev: Any = None) -> QPResult:
        """Solve one QP of eq. (11): ``u_nom (m,)``, ``A (k, m)``, ``b (k,)``.

        ``u_prev`` is the last applied input, used by the ``"hold"`` policy (zeros when
        omitted).  Raises :class:`~certify.errors.UsageError` on a wrong shape or on
        non-finite data.
        """
        t0 = _clock()
        # Arrays already of the right type and shape (the controllers' case) skip _coerce.
        if not (
            u_prev is None
            and type(u_nom) is type(A) is type(b) is np.ndarray
            and u_nom.dtype is A.dtype is b.dtype is _F64
            and A.shape == self._A_shape
            and b.shape == self._b_shape
            and u_nom.shape == self._u_shape
        ):
            u_nom, A, b, u_prev = self._coerce(u_nom, A, b, u_prev, ())
        iters = 0
        if self._daqp:
            direct = self._backend.direct
            if type(direct) is DirectDaqp:  # DirectDaqp.solve inlined: its call is ~4 % of this path
                _negative(u_nom, direct.f)
                direct.A[...] = A
                direct._b[...] = b
                direct._call()
                res = direct._result
                flag, iters = res.exitflag, res.iter
            else:
                flag, iters = direct.solve(u_nom, A, b)
            if flag == 1:
                # A fresh u, exactly inside the box (without a box the bounds are ±inf and
                # this is a copy); NaN stays NaN and is caught below.
                u = _clip_into(direct.x, self.lower, self.upper)
                r = A.dot(u)
                _subtract(r, b, r)
                rl = r.tolist()
                rmax = max(rl)
                # The verification of _feasible's common case, with the finiteness of the
                # data *implied* instead of checked up front (about a microsecond): with
                # u finite, a non-finite entry of A's row r or of b_r makes (A u − b)_r
                # NaN or ±inf (inf·0 is NaN), and u_nom enters the sum below; Python's max
                # ignores NaN, hence the sum (which overflows only for |r| ~ 1e308: such a
                # problem takes the careful path).  A non-finite entry of u makes every
                # (A u − b)_r NaN or infinite, so an accepted u is finite.
                if rmax <= self._tol and math.isfinite(sum(rl) + sum(u_nom.tolist())):
                    lam = _add(direct.lam, direct.lam)  # 2λ: DAQP's are for ½‖u‖² − u_nomᵀu
                    nb = self._nb
                    viol = rmax if rmax > 0.0 else 0.0
                    self.log._flat.extend((0, 0, viol, _clock() - t0))
                    # u verified finite, the shapes are the filter's own: no re-validation.
                    return trusted_result((u, "optimal", "qp", viol, lam[nb:],
                                           lam[:nb] if nb else np.zeros(self.m), iters, "daqp"))
        self._require_finite(u_nom, A, b)
        if self._daqp:  # the QP was tried: it failed or did not verify
            res = self._fallback(u_nom, A, b, u_prev, iters)
        else:
            res = self._one(u_nom, A, b, u_prev)
        u, st, ap, viol, lam, nu, iters = res
        self.log._flat.extend((st, ap, viol, _clock() - t0))
        return QPResult(u, STATUSES[st], APPLIED[ap], viol, lam, nu, iters, self.solver_name)

    def solve_batch(self, u_nom: Any, A: Any, b: Any, u_prev: Any = None) -> QPResult:
        """Solve ``B`` independent QPs: ``u_nom (B, m)``, ``A (B, k, m)``, ``b (B, k)``.

        Problem by problem the same result as :meth:`solve`; the fields become arrays
        over the batch.  Each problem is recorded in :attr:`log`.
        """
        t0 = _clock()
        u_nom = np.asarray(u_nom, dtype=float)
        if u_nom.ndim != 2:
            raise UsageError(f"u_nom has shape {u_nom.shape}, expected (B, {self.m})")
        u_nom, A, b, u_prev = self._coerce(u_nom, A, b, u_prev, (u_nom.shape[0],))
        self._require_finite(u_nom, A, b)
        U, st, ap, viol, lam, nu, iters = self._solve_arrays(u_nom, A, b, u_prev, t0)
        table_s, table_a = np.array(STATUSES, dtype=object), np.array(APPLIED, dtype=object)
        return QPResult(
            readonly(U),
            readonly(table_s[st]),
            readonly(table_a[ap]),
            readonly(viol),
            readonly(lam),
            readonly(nu),
            readonly(iters),
            self.solver_name,
        )

    def _solve_arrays(self, u_nom: np.ndarray, A: np.ndarray, b: np.ndarray, u_prev: np.ndarray | None,
                      t0: float, duals: bool = True) -> tuple[np.ndarray, ...]:
        """:meth:`solve_batch` on arrays already of the right dtype, shape and finite (its callers
        check them): ``(u, status code, applied code, violation, λ, ν, iterations)`` per problem,
        recorded in :attr:`log`; ``t0`` the clock at the call.  ``duals=False``: λ and ν of the
        QP's solutions are not read out (left unset; a caller that applies ``u`` only)."""
        n, m, k = u_nom.shape[0], self.m, self.k
        U = np.empty((n, m))
        lam = np.empty((n, k))
        nu = np.empty((n, m))
        st = np.zeros(n, dtype=np.int64)
        ap = np.zeros(n, dtype=np.int64)
        viol = np.empty(n)
        iters = np.zeros(n, dtype=np.int64)
        todo: list[int] = []
        if self._daqp:
            # One DAQP call per problem, everything else vectorised over the batch.
            nb = self._nb
            direct = self._backend.direct
            solve = direct.solve
            ok = np.zeros(n, dtype=bool)
            LAM = np.zeros((n, nb + k))
            for i in range(n):
                flag, iters[i] = solve(u_nom[i], A[i], b[i])
                if flag == 1:
                    U[i] = direct.x
                    if duals:
                        LAM[i] = direct.lam
                    ok[i] = True
            all_ok = bool(ok.all())
            if not all_ok:
                U[~ok] = 0.0
            self._clip(U)
            # Stacked matmul: the same rounding as A[i].dot(U[i]) in solve() (einsum is not).
            r = (A @ U[:, :, None])[:, :, 0] - b
            rmax = r.max(axis=1)
            good = ok & (rmax <= self._tol)
            all_good = all_ok and bool(good.all())  # (the common case: nothing to re-judge)
            if all_good:
                viol = np.maximum(rmax, 0.0)
            else:
                viol[good] = np.maximum(rmax[good], 0.0)
            if duals:
                LAM *= 2.0
                lam[good] = LAM[good, nb:]
                nu[good] = LAM[good, :nb] if nb else 0.0
            if not all_good:
                # Rows within the scaled tolerance of _feasible are re-judged one by one.
                for i in np.flatnonzero(ok & ~good).tolist():
                    feasible, v = self._feasible(A[i], b[i], U[i])
                    if feasible:
                        good[i], viol[i], lam[i] = True, v, LAM[i, nb:]
                        nu[i] = LAM[i, :nb] if nb else 0.0
                todo = np.flatnonzero(~good).tolist()
        else:
            todo = list(range(n))
        for i in todo:
            up = None if u_prev is None else u_prev[i]
            if self._daqp:
                res = self._fallback(u_nom[i], A[i], b[i], up, int(iters[i]))
            else:
                res = self._one(u_nom[i], A[i], b[i], up)
            U[i], st[i], ap[i], viol[i], lam[i], nu[i], iters[i] = res
        self.log._record_batch(st, ap, viol, (_clock() - t0) / max(n, 1))
        return U, st, ap, viol, lam, nu, iters
