"""The paper's three controllers behind one interface, for the simulator and for users.

``make_controller(model, name)`` returns a :class:`Controller`: it lists the
features it reads (``.features``) and maps a feature batch ``F`` (shape
``(len(features), B)``) to the stacked input ``u`` of every subsystem plus a per-history
status code.  Names: ``none`` (open loop, u = 0), ``sontag`` (Theorem 1, eq. (6)),
``qp`` (the safety filter (11) around the nominal (6)), ``sliding`` (Theorem 3, (15)).

Status codes (worst over the subsystems of a history): 0 ok, 1 QP infeasible, 2 QP
fallback (solver failed), 3 sliding law singular (‖G_i‖ tiny), 4 saturated (the
output was clipped to the model's ``input_bounds`` — every controller's output is, as
an actuator would), 5 non-finite controller terms (the previous input, or 0 clipped to
the box, was held; the QP filter still filters it where its barrier rows are finite).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import sympy as sp

from certify.control._single import FlatOutputs, single_evaluator
from certify.control.inputs import input_slices
from certify.control.qp import QPSettings, SafetyFilter, StatusLog
from certify.control.qp._settings import STATUSES
from certify.control.sliding_mode import SATURATED, SINGULAR, SlidingModeController
from certify.control.sontag import (
    SontagController,
    sontag_input,
    sontag_inputs,
    sontag_row,
    sontag_row_exact,
)
from certify.errors import UsageError
from certify.model.system import Model
from certify.numeric.compile import StackedEvaluator, evaluator, structure

__all__ = ["CONTROLLER_NAMES", "STATUS_NAMES", "ControlOutput", "Controller", "StackedEvaluator",
           "make_controller", "structure"]

CONTROLLER_NAMES = ("none", "sontag", "qp", "sliding")
OK, QP_INFEASIBLE, QP_FALLBACK, SLIDING_SINGULAR, SLIDING_SATURATED, NONFINITE = range(6)
STATUS_NAMES = {OK: "ok", QP_INFEASIBLE: "qp-infeasible", QP_FALLBACK: "qp-fallback",
                SLIDING_SINGULAR: "sliding-singular", SLIDING_SATURATED: "saturated",
                NONFINITE: "non-finite"}
#: the filter's status codes (:data:`~certify.control.qp._settings.STATUSES`) as controller statuses
_QP_STATUS = np.array([{"optimal": OK, "infeasible": QP_INFEASIBLE, "fallback": QP_FALLBACK}[x]
                       for x in STATUSES], dtype=np.int8)


@dataclass(frozen=True)
class ControlOutput:
    u: np.ndarray  # (B, m_total), subsystems in model order
    status: np.ndarray  # (B,) int8


class Controller:
    """Base: open loop (u = 0)."""

    name = "none"

    def __init__(self, model: Model):
        self.model = model
        self.slices, k = input_slices(model)
        self.m = k
        self.features: tuple[sp.Symbol, ...] = ()
        # Actuator limits: the model's input_bounds, applied to every controller's output.
        lo = [-np.inf] * k
        hi = [np.inf] * k
        for sub in model.subsystems:
            if sub.input_bounds is not None:
                sl = self.slices[sub.name]
                lo[sl] = [float(a) for a, _ in sub.input_bounds]
                hi[sl] = [float(b) for _, b in sub.input_bounds]
        self.lower, self.upper = np.array(lo), np.array(hi)
        self.bounded = bool(np.isfinite(self.lower).any() or np.isfinite(self.upper).any())

    def input_limits(self) -> dict[str, tuple[np.ndarray, np.ndarray, float | None]]:
        """Per subsystem: its input box ``(lower, upper)`` (±inf: none) and the limit on
        ``‖u_i‖`` (None: none) — what "saturated" means for this controller's output."""
        return {name: (self.lower[sl], self.upper[sl], None) for name, sl in self.slices.items()}

    def _saturate(self, u: np.ndarray, status: np.ndarray) -> ControlOutput:
        """Clip to the input box; histories whose input was clipped get status ``saturated``."""
        if self.bounded:
            clipped = np.clip(u, self.lower, self.upper)
            hit = np.any(clipped != u, axis=1) & (status == OK)
            status = np.where(hit, SLIDING_SATURATED, status).astype(np.int8)
            u = clipped
        return ControlOutput(u, status)

    def __call__(self, F: np.ndarray, u_prev: np.ndarray | None = None) -> ControlOutput:
        B = F.shape[1] if F.ndim == 2 else 1
        # u = 0 as the actuator can apply it (a box that excludes 0 clips it, and says so)
        return self._saturate(np.zeros((B, self.m)), np.zeros(B, dtype=np.int8))

    def one(self, F1: list, u_prev: np.ndarray | None = None) -> tuple[np.ndarray, int] | None:
        """``self(F)`` for one history given as a list of floats: ``(u (1, m), status)``,
        the same numbers, or None where the batch call must do it."""
        if type(self).__call__ is Controller.__call__ and not self.bounded:  # the open loop: u = 0
            return np.zeros((1, self.m)), OK
        return None

    def _stack(self, parts: Mapping[str, np.ndarray], B: int) -> np.ndarray:
        u = np.zeros((B, self.m))
        for name, val in parts.items():
            u[:, self.slices[name]] = val
        return u


class SontagModelController(Controller):
    name = "sontag"

    def __init__(self, model: Model, stack_min: int | None = None):
        super().__init__(model)
        self.inner = SontagController(model, stack_min=stack_min)
        self.features = self.inner.features

    def __call__(self, F, u_prev=None):
        B = F.shape[1]
        u = self.inner.stacked(F)  # (B, m): every driven subsystem's (6), zero elsewhere
        bad = ~np.all(np.isfinite(u), axis=1)
        status = np.zeros(B, dtype=np.int8)
        if np.any(bad):
            u[bad] = 0.0 if u_prev is None else u_prev[bad]
            status[bad] = NONFINITE
        # (6) ignores input bounds; the actuator does not, and the record says so.
        return self._saturate(u, status)

    def one(self, F1, u_prev=None):
        if type(self).__call__ is not SontagModelController.__call__:
            return None  # a subclass's own call is what the run must use
        u = self.inner.one(F1)
        if u is None or not all(map(math.isfinite, u)):
            return None  # the batch call holds the previous input and says so
        if self.bounded:
            out = self._saturate(np.array([u]), np.zeros(1, dtype=np.int8))
            return out.u, int(out.status[0])
        return np.array([u]), OK


class QPModelController(Controller):
    """Eq. (11) per subsystem: ``min ‖u − u_nom‖²`` s.t. ``L_gB1 u ≤ b`` (corrected b) and the box.

    The nominal input (6) and the QP rows come from one compiled evaluator (one call per
    control evaluation instead of two), and subsystems whose QPs have the same shape and
    box are solved in one :meth:`SafetyFilter.solve_batch` call (the robots' four QPs are
    one batch of 4 B problems).  Problem by problem the result is the same.
    """

    name = "qp"

    def __init__(self, model: Model, settings: QPSettings | None = None):
        super().__init__(model)
        cfg = model.qp
        if settings is None:
            settings = QPSettings(solver=cfg.solver if cfg else "auto",
                                  on_infeasible=cfg.on_infeasible if cfg else "least-violation")
        use_nominal = cfg is None or cfg.nominal == "sontag"
        # the subsystems eq. (6) drives (as SontagController: an MCLF and inputs)
        self.nominal_subs = tuple(
            s.name for s in model.subsystems
            if use_nominal and s.name in model.derived.lyapunov and s.m > 0)
        self.log = StatusLog()
        self.barriers = {sub.name: [b.name for b in model.barriers if b.subsystem == sub.name]
                         for sub in model.subsystems}
        names = [f"{q}[{s}]" for s in self.nominal_subs for q in ("a", "b", "V")]
        names += [f"{q}[{k}]" for ks in self.barriers.values() for k in ks for q in ("LgB1", "qp_b")]
        self._ev = evaluator(model, names)
        self._ev_call = single_evaluator(self._ev)  # lean for one history (every simulation step)
        self.features = self._ev.features
        self.filters = {}
        groups: dict[tuple, list[str]] = {}
        for sub in model.subsystems:
            if sub.m == 0:
                continue
            lo = None if sub.input_bounds is None else [float(lo) for lo, _ in sub.input_bounds]
            hi = None if sub.input_bounds is None else [float(hi) for _, hi in sub.input_bounds]
            key = (sub.m, len(self.barriers[sub.name]), None if lo is None else tuple(lo),
                   None if hi is None else tuple(hi))
            groups.setdefault(key, []).append(sub.name)
            if len(groups[key]) == 1:
                self.filters[sub.name] = SafetyFilter(sub.m, len(self.barriers[sub.name]), lo, hi,
                                                      settings, log=self.log)
        # one filter per group, solving the group's subsystems stacked along the batch
        self.groups = [(self.filters[names_[0]], names_) for names_ in groups.values()]
        self._flat = FlatOutputs(self._ev)
        self._one = [self._gathers(filt, subs) for filt, subs in self.groups]

    def _gathers(self, filt: SafetyFilter, subs: list[str]):
        """For one history: where a group's QP data sit in the evaluator's flat outputs."""
        off = self._flat.offsets

        def at(name: str, size: int) -> list[int]:
            start, k = off[name]
            assert k == size
            return list(range(start, start + k))

        m, k = filt.m, filt.k
        nom = [r for r, name in enumerate(subs) if name in self.nominal_subs]
        a_idx = np.array([at(f"a[{subs[r]}]", 1) for r in nom], dtype=np.intp).reshape(len(nom))
        b_idx = np.array([at(f"b[{subs[r]}]", m) for r in nom], dtype=np.intp).reshape(len(nom), m)
        v_idx = np.array([at(f"V[{subs[r]}]", 1) for r in nom], dtype=np.intp).reshape(len(nom))
        A_idx = np.array([[at(f"LgB1[{kk}]", m) for kk in self.barriers[name]] for name in subs],
                         dtype=np.intp).reshape(len(subs), k, m)
        q_idx = np.array([[at(f"qp_b[{kk}]", 1)[0] for kk in self.barriers[name]] for name in subs],
                         dtype=np.intp).reshape(len(subs), k)
        u_idx = np.array([list(range(self.slices[name].start, self.slices[name].stop))
                          for name in subs], dtype=np.intp).reshape(len(subs), m)
        return np.array(nom, dtype=np.intp), a_idx, b_idx, v_idx, A_idx, q_idx, u_idx

    def _solve_group(self, filt: SafetyFilter, u_nom, A, b, prev):
        """The group's stacked QPs: (applied u, status).  A non-finite nominal is replaced by the
        held input (the previous one, or 0 clipped to the box), which is filtered where the
        barrier rows are finite and applied as it is where they are not; status non-finite.

        The filter's core (the arrays of :meth:`SafetyFilter.solve_batch`, integer status codes, no
        duals): the rows passed are finite float arrays of the filter's shapes."""
        if np.isfinite(u_nom).all() and np.isfinite(A).all() and np.isfinite(b).all():  # the rule
            U, code, *_ = filt._solve_arrays(u_nom, A, b, prev, time.perf_counter(), duals=False)
            return U, _QP_STATUS[code]
        # the held input: the previous one where it is finite, else 0 clipped to the box
        zero = np.zeros((len(u_nom), filt.m))
        filt._clip(zero)
        held = zero if prev is None else np.where(np.all(np.isfinite(prev), axis=1)[:, None], prev, zero)
        nom_ok = np.all(np.isfinite(u_nom), axis=1)
        # finite constraints are enforced whatever the nominal: an undefined nominal is
        # replaced by the held input (or 0), and filtered like any other
        good = np.all(np.isfinite(A), axis=(1, 2)) & np.all(np.isfinite(b), axis=1)
        uu = held.copy()
        st = np.full(len(good), NONFINITE, dtype=np.int8)  # the held input, unfiltered
        if np.any(good):
            nominal = np.where(nom_ok[:, None], u_nom, held)
            U, code, *_ = filt._solve_arrays(nominal[good], A[good], b[good],
                                             None if prev is None else prev[good], time.perf_counter(),
                                             duals=False)
            uu[good] = U
            st[good] = np.where(nom_ok[good], _QP_STATUS[code], NONFINITE)
        return uu, st

    def _call_one(self, F: np.ndarray, u_prev: np.ndarray | None) -> ControlOutput:
        """One history (every simulation step): the same data, u and status as the general path,
        gathered from the evaluator's flat outputs instead of stacked per subsystem."""
        arr = self._flat(F[:, 0])
        u = np.zeros((1, self.m))
        status = np.zeros(1, dtype=np.int8)
        for (filt, _subs), (nom, a_idx, b_idx, v_idx, A_idx, q_idx, u_idx) in zip(self.groups,
                                                                                 self._one):
            u_nom = np.zeros((len(u_idx), filt.m))
            if nom.size:
                # eq. (6) row by row, as sontag_input per subsystem (sontag_inputs: same bits)
                u_nom[nom] = self._nominal(filt.m, arr, a_idx, b_idx, v_idx)
            prev = None if u_prev is None else u_prev[0, u_idx]
            uu, st = self._solve_group(filt, u_nom, arr[A_idx], arr[q_idx], prev)
            u[0, u_idx] = uu
            status = np.maximum(status, st.max(initial=0))
        return ControlOutput(u, status)

    @staticmethod
    def _nominal(m: int, arr: np.ndarray, a_idx: np.ndarray, b_idx: np.ndarray,
                 v_idx: np.ndarray) -> np.ndarray:
        """Eq. (6) for a group's rows of one history: in Python floats where that gives
        :func:`sontag_input`'s bits (:func:`sontag_row_exact`), else by :func:`sontag_inputs`."""
        if sontag_row_exact(m):
            a, b, v = arr[a_idx].tolist(), arr[b_idx].tolist(), arr[v_idx].tolist()
            try:
                return np.array([sontag_row(ai, bi, vi == 0) for ai, bi, vi in zip(a, b, v)])
            except (ArithmeticError, ValueError):
                pass
        return sontag_inputs(arr[a_idx][None, :], arr[b_idx][None, :, :],
                             at_origin=(arr[v_idx] == 0)[None, :])[0]

    def __call__(self, F, u_prev=None):
        B = F.shape[1]
        if B == 1 and F.shape[0] == self._flat.n_features and F.dtype == np.float64:
            return self._call_one(F, u_prev)
        vals = self._ev_call(F)
        u = np.zeros((B, self.m))
        status = np.zeros(B, dtype=np.int8)
        for filt, subs in self.groups:
            parts = []
            for name in subs:
                sl = self.slices[name]
                ks = self.barriers[name]
                if name in self.nominal_subs:
                    # eq. (6); φ = 0 (V_i = 0) takes its "otherwise" branch
                    u_nom = sontag_input(vals[f"a[{name}]"], vals[f"b[{name}]"],
                                         at_origin=vals[f"V[{name}]"] == 0)
                else:
                    u_nom = np.zeros((B, filt.m))
                A = (np.stack([vals[f"LgB1[{k}]"] for k in ks], axis=1) if ks
                     else np.zeros((B, 0, filt.m)))
                b = np.stack([vals[f"qp_b[{k}]"] for k in ks], axis=1) if ks else np.zeros((B, 0))
                prev = None if u_prev is None else u_prev[:, sl]
                parts.append((sl, u_nom, A, b, prev))
            u_nom = np.concatenate([p[1] for p in parts])
            A = np.concatenate([p[2] for p in parts])
            b = np.concatenate([p[3] for p in parts])
            prev = None if u_prev is None else np.concatenate([p[4] for p in parts])
            uu, st = self._solve_group(filt, u_nom, A, b, prev)
            for k, (sl, *_rest) in enumerate(parts):
                u[:, sl] = uu[k * B:(k + 1) * B]
                status = np.maximum(status, st[k * B:(k + 1) * B])
        return ControlOutput(u, status)


class SlidingModelController(Controller):
    name = "sliding"

    def __init__(self, model: Model):
        super().__init__(model)
        self.inner = SlidingModeController(model)
        self.features = self.inner.features

    def input_limits(self):
        norm = self.inner.saturation
        return {name: (lo, hi, norm if name in self.inner.subsystems else None)
                for name, (lo, hi, _) in super().input_limits().items()}

    def __call__(self, F, u_prev=None):
        B = F.shape[1]
        hold = None
        if u_prev is not None:
            hold = {s: u_prev[:, self.slices[s]] for s in self.inner.subsystems}
        out = self.inner(F, u_hold=hold)
        u = self._stack(out.u, B)
        status = np.zeros(B, dtype=np.int8)
        for st in out.status.values():
            status = np.maximum(status, np.where(st == SINGULAR, SLIDING_SINGULAR,
                                                 np.where(st == SATURATED, SLIDING_SATURATED, OK)))
        return self._saturate(u, status.astype(np.int8))


def make_controller(model: Model, name: str, **options) -> Controller:
    """The controller called ``name`` (one of :data:`CONTROLLER_NAMES`) for ``model``."""
    if name == "none":
        return Controller(model)
    if name == "sontag":
        if not model.derived.lyapunov:
            raise UsageError(f"controller 'sontag' needs a [[lyapunov]] table in {model.source}")
        return SontagModelController(model, **options)
    if name == "qp":
        if not model.barriers:
            raise UsageError(f"controller 'qp' needs [[barrier]] tables in {model.source}")
        return QPModelController(model, **options)
    if name == "sliding":
        return SlidingModelController(model)
    raise UsageError(f"controller={name!r} must be one of {', '.join(CONTROLLER_NAMES)}")
