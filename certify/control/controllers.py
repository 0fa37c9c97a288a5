"""The paper's three controllers behind one interface, for the simulator and for users.

``make_controller(model, name)`` returns a :class:`Controller`: it lists the
features it reads (``.features``) and maps a feature batch ``F`` (shape
``(len(features), B)``) to the stacked input ``u`` of every subsystem plus a per-history
status code.  Names: ``none`` (open loop, u = 0), ``sontag`` (Theorem 1, eq. (6)),
``qp`` (the safety filter (11) around the nominal (6)), ``sliding`` (Theorem 3, (15)).

Status codes (worst over the subsystems of a history): 0 ok, 1 QP infeasible, 2 QP
fallback (solver failed), 3 sliding law singular (‖G_i‖ tiny), 4 saturated (the
output was clipped to the model's ``input_bounds`` — every controller's output is, as
an actuator would), 5 non-finite controller terms (the previous input was held).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import sympy as sp

from certify.control.qp import QPSettings, SafetyFilter, StatusLog
from certify.control.sliding_mode import SATURATED, SINGULAR, SlidingModeController
from certify.control.sontag import SontagController, sontag_input
from certify.errors import UsageError
from certify.model.system import Model
from certify.numeric.compile import _NumPyPrinter, evaluator, quantities

__all__ = ["CONTROLLER_NAMES", "STATUS_NAMES", "ControlOutput", "Controller", "StackedEvaluator",
           "make_controller", "structure"]

CONTROLLER_NAMES = ("none", "sontag", "qp", "sliding")
OK, QP_INFEASIBLE, QP_FALLBACK, SLIDING_SINGULAR, SLIDING_SATURATED, NONFINITE = range(6)
STATUS_NAMES = {OK: "ok", QP_INFEASIBLE: "qp-infeasible", QP_FALLBACK: "qp-fallback",
                SLIDING_SINGULAR: "sliding-singular", SLIDING_SATURATED: "saturated",
                NONFINITE: "non-finite"}


def structure(exprs: Sequence[sp.Basic], is_leaf) -> tuple[tuple, list[sp.Basic]]:
    """The shape of ``exprs`` with their leaves numbered, and the leaves in that numbering.

    A preorder walk: every node as its head and number of arguments, numbers and other
    atoms as themselves, a symbol for which ``is_leaf`` holds as ``("leaf", k)`` with
    ``k`` its first appearance.  Two lists of expressions with equal structure are the
    same expressions up to a one-to-one renaming of their leaves — stored arguments in
    the same order — so code compiled from one of them evaluates the other when given the
    other's leaves in the same numbering.  (No sympy expression is rebuilt: a walk costs
    a fraction of the ``xreplace`` that substituting parameters into each of 10⁴
    subsystems' ``𝔞_i`` would.)
    """
    sig: list = []
    local: dict[sp.Basic, int] = {}
    stack = list(reversed(exprs))
    while stack:
        e = stack.pop()
        if e.is_Atom:
            if e.is_Symbol and is_leaf(e):
                k = local.get(e)
                if k is None:
                    k = local[e] = len(local)
                sig.append(("leaf", k))
            else:
                sig.append((type(e), e._hashable_content()) if e.is_Number else e)
        else:
            args = e.args
            sig.append((e.func, len(args)))
            stack.extend(reversed(args))
    return tuple(sig), list(local)


@dataclass(frozen=True, eq=False)
class _Group:
    fn: object  # compiled canonical quantities of one member
    idx: np.ndarray  # (k, g): feature row of each placeholder, per member
    dest: tuple[tuple[str, np.ndarray], ...]  # per output element: (prefix, columns (g,))


class StackedEvaluator:
    """Per-object quantities ``q[o]`` (``f[i]``, ``a[i]``, ``V[i]``, …) for many objects at once.

    ``blocks``: ``[(prefixes, objects), …]``, e.g. ``[(("f", "g"), subsystems)]``.  Objects
    whose quantities have the same :func:`canonical_form` (a family's instances, up to
    the few whose neighbours' names sort differently) are compiled once and evaluated on
    stacked feature rows: one call per group instead of one expression per object, which
    keeps a network's step O(N) with numpy, not Python, doing the N.

    Call with ``F`` ``(len(features), B)``; returns per prefix a ``(B, width)`` array in
    which object ``o``'s entries (a matrix row-major) are columns ``columns[prefix][o]``.
    :meth:`bind` composes a row selection, so a caller holding a larger source array
    skips building ``F``.  The arithmetic is each object's own compiled expression
    (parameters substituted, common subexpressions eliminated per group): it equals
    :class:`~certify.numeric.compile.Evaluator`'s up to the order in which cse shares
    terms across objects (bit-identical on the models in ``tests/``).

    (It belongs next to :class:`~certify.numeric.compile.Evaluator`; it lives here,
    with its consumers, for now.)
    """

    #: groups smaller than this are evaluated by the model's per-name Evaluator instead
    MIN_GROUP = 16

    def __init__(self, model: Model, blocks: Sequence[tuple[Sequence[str], Sequence[str]]],
                 *, min_group: int | None = None):
        min_group = self.MIN_GROUP if min_group is None else max(1, int(min_group))
        names = [f"{q}[{o}]" for qs, objs in blocks for o in objs for q in qs]
        exprs = quantities(model, names)
        unknown = [n for n in names if n not in exprs]
        if unknown:
            raise KeyError(f"unknown quantities {unknown[:5]}")
        order = model.features.symbols()
        rank = {sym: k for k, sym in enumerate(order)}
        self.columns: dict[str, dict[str, slice]] = {}
        self.width: dict[str, int] = {}
        pending: dict[tuple, list] = {}  # key -> [flat exprs of the first, leaves, columns, names]
        for qs, objs in blocks:
            for q in qs:
                self.columns.setdefault(q, {})
                self.width.setdefault(q, 0)
            for o in objs:
                flat: list[sp.Basic] = []
                cols: list[int] = []
                for q in qs:
                    e = exprs[f"{q}[{o}]"]
                    elems = list(e) if isinstance(e, sp.MatrixBase) else [e]
                    c0 = self.width[q]
                    self.columns[q][o] = slice(c0, c0 + len(elems))
                    self.width[q] = c0 + len(elems)
                    flat.extend(sp.sympify(x) for x in elems)
                    cols.extend(range(c0, c0 + len(elems)))
                sig, leaves = structure(flat, rank.__contains__)
                key = (tuple(q for q in qs for _ in range(self.columns[q][o].stop
                                                           - self.columns[q][o].start)), sig)
                entry = pending.setdefault(key, [flat, [], [], []])
                entry[1].append(leaves)
                entry[2].append(cols)
                entry[3].append([f"{q}[{o}]" for q in qs])
        used = {s for entry in pending.values() for leaves in entry[1] for s in leaves}
        self.features: tuple[sp.Symbol, ...] = tuple(sorted(used, key=rank.__getitem__))
        pos = {s: k for k, s in enumerate(self.features)}
        groups = []
        # objects alike fewer than min_group others: the model's own Evaluator (the same
        # compiled code as any other consumer asking for these quantities — cse shares terms
        # across objects there, which changes the order of some sums — so a model without
        # large families is simulated bit for bit as before; stacking a few objects would
        # not be faster anyway), in the order the blocks list them
        entries = list(pending.values())
        order_of: dict[str, int] = {n: k for k, n in enumerate(names)}
        lone_names = sorted((n for e in entries if len(e[1]) < min_group for member in e[3]
                             for n in member), key=order_of.__getitem__)
        self._lone = None
        if lone_names:
            ev = evaluator(model, lone_names)
            dest = []
            for name in lone_names:
                q, o = name[:name.index("[")], name[name.index("[") + 1:-1]
                dest.append((name, q, self.columns[q][o]))
            self._lone = (ev, np.array([pos[f] for f in ev.features], dtype=np.intp), tuple(dest))
        for (prefixes, _), (flat, members, mcols, _) in pending.items():
            if len(members) < min_group:
                continue
            # the first member's own expressions, compiled as compile_quantities compiles
            # them (parameters substituted and features renamed _f{k} in one xreplace: sympy
            # orders sums by those names), its leaves in their numbering as arguments
            ren = {s: sp.Symbol(f"_f{rank[s]}") for s in members[0]}
            subs = {**model.values, **ren}
            body = [x.xreplace(subs) for x in flat]
            stray = set().union(*(x.free_symbols for x in body)) - set(ren.values())
            if stray:
                raise ValueError(f"unknown symbols in expressions: {sorted(map(str, stray))}")
            fn = sp.lambdify([ren[s] for s in members[0]], body, modules="numpy", cse=True,
                             dummify=False, printer=_NumPyPrinter())
            idx = np.array([[pos[s] for s in leaves] for leaves in members], dtype=np.intp).T
            idx = idx.reshape(len(members[0]), len(members))
            colarr = np.array(mcols, dtype=np.intp).T  # (elements, g)
            groups.append(_Group(fn, idx, tuple(zip(prefixes, colarr))))
        self.groups: tuple[_Group, ...] = tuple(groups)
        self._idx = (*(g.idx for g in self.groups),
                     *((self._lone[1],) if self._lone is not None else ()))

    def bind(self, rows: np.ndarray):
        """``call(src)`` evaluating on ``F = src[rows]`` without forming ``F``."""
        rows = np.asarray(rows, dtype=np.intp)
        idx = tuple(rows[i] for i in self._idx)
        return lambda src: self._run(src, idx)

    def __call__(self, F: np.ndarray) -> dict[str, np.ndarray]:
        F = np.asarray(F, dtype=float)
        if F.ndim != 2 or F.shape[0] != len(self.features):
            raise ValueError(f"expected features of shape ({len(self.features)}, B), got {F.shape}")
        return self._run(F, self._idx)

    def _run(self, src: np.ndarray, idxs) -> dict[str, np.ndarray]:
        B = src.shape[1]
        out = {q: np.empty((B, w)) for q, w in self.width.items()}
        with np.errstate(all="ignore"):  # NaN/inf are reported by the consumers
            for g, idx in zip(self.groups, idxs):
                vals = g.fn(*src[idx])  # type: ignore[operator]
                for v, (q, cols) in zip(vals, g.dest):
                    out[q][:, cols] = v.T if np.ndim(v) == 2 else v
        if self._lone is not None:
            ev, _, dest = self._lone
            vals = ev(src[idxs[-1]])
            for name, q, cols in dest:
                out[q][:, cols] = vals[name].reshape(B, -1)
        return out


@dataclass(frozen=True)
class ControlOutput:
    u: np.ndarray  # (B, m_total), subsystems in model order
    status: np.ndarray  # (B,) int8


def input_slices(model: Model) -> tuple[dict[str, slice], int]:
    """Each subsystem's columns of the model's input vector (model order), and its length."""
    slices: dict[str, slice] = {}
    k = 0
    for sub in model.subsystems:
        slices[sub.name] = slice(k, k + sub.m)
        k += sub.m
    return slices, k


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
        return ControlOutput(np.zeros((B, self.m)), np.zeros(B, dtype=np.int8))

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

    def __call__(self, F, u_prev=None):
        B = F.shape[1]
        vals = self._ev(F)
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
            good = (np.all(np.isfinite(u_nom), axis=1) & np.all(np.isfinite(A), axis=(1, 2))
                    & np.all(np.isfinite(b), axis=1))
            uu = np.zeros((len(good), filt.m)) if prev is None else prev.copy()
            st = np.zeros(len(good), dtype=np.int8)
            st[~good] = NONFINITE  # the previous input (or 0) is held
            if np.any(good):
                res = filt.solve_batch(u_nom[good], A[good], b[good],
                                       None if prev is None else prev[good])
                uu[good] = res.u
                st[good] = np.where(res.status == "infeasible", QP_INFEASIBLE,
                                    np.where(res.status == "fallback", QP_FALLBACK, OK))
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
