"""The sliding-mode law of Theorem 3, eqs. (12)–(15).

``U_i = ψ_i(V_i, B)`` (12) has ``D⁺U_i = F_i + G_i u_i + L_i`` (13).  With
``J_i1, J_i2`` of the paper, ``H J_2 Hᵀ = F`` and ``H J_1 Hᵀ = 0``, so

    ū_i = −G_iᵀ (H_i J_i2 H_iᵀ + L_i)/‖G_i‖²,     u_i = ū_i − G_iᵀ K_i/‖G_i‖²    (15)

equals ``u_i = −G_iᵀ (F_i + L_i + K_i)/‖G_i‖²`` with
``K_i = 𝖪_i U_i/(|U_i| + ϖ_i)``.  The controller computes the second form;
:func:`sliding_input_j_form` computes the first (tests compare them).

Where ``‖G_i‖`` is below ``g_min`` the law is undefined (the paper assumes
``G_i ≠ 0``): those calls are reported with status ``singular`` and return the
held or zero input rather than inf/NaN; ``saturation`` optionally clips ``‖u_i‖``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from certify.errors import UsageError
from certify.model.system import Model
from certify.numeric.compile import evaluator
from certify.numeric.history import History, evaluate_features

__all__ = [
    "SlidingModeController",
    "SlidingOutput",
    "j_matrices",
    "sliding_input",
    "sliding_input_j_form",
]

OK, SINGULAR, SATURATED = 0, 1, 2
STATUS_NAMES = {OK: "ok", SINGULAR: "singular", SATURATED: "saturated"}


def sliding_input(F, G, L, U, K: float, varpi: float) -> np.ndarray:
    """``u = −Gᵀ(F + L + K U/(|U| + ϖ))/‖G‖²`` on a batch (G: (B, m)); no singularity guard."""
    G = np.asarray(G, dtype=float)
    g2 = np.einsum("bm,bm->b", G, G)
    Kt = K * U / (np.abs(U) + varpi)
    with np.errstate(divide="ignore", invalid="ignore"):
        return -G * ((F + L + Kt) / g2)[:, None]


def j_matrices(f, g, G) -> tuple[np.ndarray, np.ndarray]:
    """``J_i1, J_i2`` of Section IV (one history; f (n,), g (n, m), G (m,))."""
    f = np.asarray(f, float).reshape(-1, 1)
    g = np.asarray(g, float)
    Gr = np.asarray(G, float).reshape(1, -1)
    g2 = float((Gr @ Gr.T)[0, 0])
    J1 = (g @ Gr.T @ f.T - f @ Gr @ g.T) / (2 * g2)
    J2 = (g @ Gr.T @ f.T + f @ Gr @ g.T) / (2 * g2)
    return J1, J2


def sliding_input_j_form(f, g, H, G, L, U, K: float, varpi: float) -> np.ndarray:
    """Eq. (15) literally, through J_i2 (one history; f (n,), g (n, m), H (n,), G (m,))."""
    f = np.asarray(f, float).reshape(-1, 1)
    g = np.asarray(g, float)
    H = np.asarray(H, float).reshape(1, -1)
    Gr = np.asarray(G, float).reshape(1, -1)
    g2 = float((Gr @ Gr.T)[0, 0])
    _, J2 = j_matrices(f, g, G)
    ubar = -Gr.T[:, 0] * (float((H @ J2 @ H.T)[0, 0]) + L) / g2
    Kt = K * U / (abs(U) + varpi)
    return ubar - Gr.T[:, 0] * Kt / g2


@dataclass(frozen=True)
class SlidingOutput:
    u: dict[str, np.ndarray]  # subsystem -> (B, m)
    status: dict[str, np.ndarray]  # subsystem -> (B,) int: 0 ok, 1 singular, 2 saturated
    U: dict[str, np.ndarray]
    G_norm: dict[str, np.ndarray]


class SlidingModeController:
    """Theorem 3's controller (15) for every subsystem with a ``[[sliding]]`` table."""

    def __init__(self, model: Model, *, K: Mapping[str, float] | None = None,
                 varpi: Mapping[str, float] | None = None, g_min: float | None = None,
                 saturation: float | None = None):
        cfg = model.sliding_control
        self.subsystems = tuple(model.derived.sliding)
        if not self.subsystems:
            raise UsageError(f"model {model.name!r} has no [[sliding]] tables; (15) needs U_i")
        self.model = model
        self.K = dict(K) if K is not None else (dict(cfg.K) if cfg else dict.fromkeys(self.subsystems, 1.0))
        self.varpi = (dict(varpi) if varpi is not None
                      else (dict(cfg.varpi) if cfg else dict.fromkeys(self.subsystems, 0.01)))
        self.g_min = g_min if g_min is not None else (cfg.g_min if cfg else 1e-9)
        self.saturation = saturation if saturation is not None else (cfg.saturation if cfg else None)
        for s in self.subsystems:
            if not (self.K.get(s, 0) > 0 and self.varpi.get(s, 0) > 0):
                raise UsageError(f"K and varpi for {s!r} must be positive (Theorem 3)")
        names = [f"{q}[{s}]" for s in self.subsystems for q in ("F", "G", "L", "U")]
        self._ev = evaluator(model, names)
        self.features = self._ev.features

    def __call__(self, F, u_hold: Mapping[str, np.ndarray] | None = None) -> SlidingOutput:
        vals = self._ev(F)
        us, status, Us, norms = {}, {}, {}, {}
        for s in self.subsystems:
            G = vals[f"G[{s}]"]
            gn = np.sqrt(np.einsum("bm,bm->b", G, G))
            U = vals[f"U[{s}]"]
            u = sliding_input(vals[f"F[{s}]"], G, vals[f"L[{s}]"], U, self.K[s], self.varpi[s])
            st = np.zeros(len(gn), dtype=np.int8)
            bad = ~(gn > self.g_min) | ~np.all(np.isfinite(u), axis=1)
            if np.any(bad):
                hold = np.zeros_like(u) if u_hold is None else np.asarray(u_hold[s], float)
                u = np.where(bad[:, None], hold, u)
                st[bad] = SINGULAR
            if self.saturation is not None:
                nrm = np.linalg.norm(u, axis=1)
                over = nrm > self.saturation
                u = np.where(over[:, None], u * (self.saturation / np.maximum(nrm, 1e-300))[:, None], u)
                st[over & (st == OK)] = SATURATED
            us[s], status[s], Us[s], norms[s] = u, st, U, gn
        return SlidingOutput(us, status, Us, norms)

    def on_history(self, hist: History) -> SlidingOutput:
        return self(evaluate_features(self.model, hist, self.features))
