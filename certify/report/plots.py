"""Deterministic inline-SVG plots for the report (matplotlib, Agg/SVG backend).

Every figure is rendered with ``svg.hashsalt`` fixed and ``metadata={"Date": None}``
so the same data gives byte-identical SVG; the XML prologue is stripped so the SVG
can be embedded inline in ``index.html``.

Obstacles (:func:`disc_obstacles`): a barrier is drawn as a filled disc when its
``h``, with the model's parameters substituted, is exactly a polynomial of the form
``a·((p_x − c_1)² + (p_y − c_2)²) − a·R²`` with ``a > 0`` in the subsystem's two output
coordinates.  The centre and radius are read off the polynomial's coefficients
(``h = a(p_x² + p_y²) + b p_x + c p_y + d`` ⇒ centre ``(−b/2a, −c/2a)``,
``R² = c_1² + c_2² − d/a``) — exact, not a numerical fit.  Any other ``h`` is not drawn
(and the page says so).
"""

from __future__ import annotations

import io
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import sympy as sp

__all__ = [
    "Disc",
    "band_plot",
    "counterexample_plot",
    "disc_obstacles",
    "dscp_plot",
    "histogram_plot",
    "plane_plot",
    "status_plot",
    "time_plot",
    "to_svg",
]

HASHSALT = "certify-report"
_COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


@dataclass(frozen=True)
class Disc:
    """An obstacle read from a barrier: the unsafe disc ``{h < 0}``."""

    barrier: str
    subsystem: str
    cx: float
    cy: float
    r: float


def _figure(w: float = 6.0, h: float = 3.2):
    plt.rcParams["svg.hashsalt"] = HASHSALT
    plt.rcParams["svg.fonttype"] = "path"
    fig, ax = plt.subplots(figsize=(w, h), dpi=100)
    return fig, ax


def to_svg(fig) -> str:
    """The figure as an inline ``<svg>`` string (deterministic); closes the figure."""
    plt.rcParams["svg.hashsalt"] = HASHSALT
    buf = io.StringIO()
    fig.savefig(buf, format="svg", metadata={"Date": None}, bbox_inches="tight")
    plt.close(fig)
    text = buf.getvalue()
    start = text.find("<svg")
    return text[start:] if start >= 0 else text


def disc_obstacles(model) -> tuple[list[Disc], list[str]]:
    """Discs for the barriers whose ``h`` is a circle in the output plane; names of the others."""
    subs = {s.name: s for s in model.subsystems}
    discs: list[Disc] = []
    skipped: list[str] = []
    for bar in model.barriers:
        sub = subs.get(bar.subsystem)
        if sub is None or len(sub.output) != 2:
            skipped.append(bar.name)
            continue
        sym = {str(s): s for s in sub.symbols}
        px, py = sym.get(sub.output[0]), sym.get(sub.output[1])
        try:
            h = sp.expand(sp.sympify(model.numeric(bar.h)))
            poly = sp.Poly(h, px, py)
            if poly.total_degree() != 2 or (h.free_symbols - {px, py}):
                raise ValueError
            a = float(poly.coeff_monomial(px**2))
            a2 = float(poly.coeff_monomial(py**2))
            cxy = float(poly.coeff_monomial(px * py))
            b = float(poly.coeff_monomial(px))
            c = float(poly.coeff_monomial(py))
            d = float(poly.coeff_monomial(1))
            if a <= 0 or not math.isclose(a, a2, rel_tol=1e-12) or cxy != 0:
                raise ValueError
            cx, cy = -b / (2 * a), -c / (2 * a)
            r2 = cx * cx + cy * cy - d / a
            if not (r2 > 0 and math.isfinite(r2)):
                raise ValueError
            discs.append(Disc(bar.name, bar.subsystem, cx, cy, math.sqrt(r2)))
        except (ValueError, TypeError, sp.PolynomialError):
            skipped.append(bar.name)
    return discs, skipped


def plane_plot(paths: Mapping[str, np.ndarray], targets: Mapping[str, Sequence[float]],
               discs: Sequence[Disc], title: str, labels: tuple[str, str] = ("x", "y")) -> str:
    """Trajectories in the plane: obstacles as filled discs, start dots, target crosses."""
    fig, ax = _figure(4.6, 4.6)
    seen: set[tuple[float, float, float]] = set()
    for d in discs:
        key = (round(d.cx, 9), round(d.cy, 9), round(d.r, 9))
        if key in seen:
            continue
        seen.add(key)
        ax.add_patch(plt.Circle((d.cx, d.cy), d.r, color="0.55", alpha=0.6, lw=0))
    for k, (name, xy) in enumerate(paths.items()):
        col = _COLORS[k % len(_COLORS)]
        ok = np.all(np.isfinite(xy), axis=1)
        xy = xy[ok]
        if xy.size == 0:
            continue
        ax.plot(xy[:, 0], xy[:, 1], color=col, lw=1.4, label=name)
        ax.plot(xy[0, 0], xy[0, 1], "o", color=col, ms=6)
        if name in targets:
            tx, ty = targets[name]
            ax.plot(tx, ty, "x", color=col, ms=9, mew=2)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return to_svg(fig)


def time_plot(t: np.ndarray, series: Mapping[str, np.ndarray], ylabel: str, title: str,
              logy: bool = False, zero_line: bool = False) -> str:
    """Curves against time (one per named series)."""
    fig, ax = _figure()
    for k, (name, y) in enumerate(series.items()):
        y = np.asarray(y, dtype=float)
        if logy:
            y = np.where(y > 0, y, np.nan)
        ax.plot(t, y, lw=1.2, color=_COLORS[k % len(_COLORS)], label=name)
    positive = any(np.any(np.asarray(y) > 0) for y in series.values())
    return _time_axes(fig, ax, ylabel, title, logy and positive, zero_line, 8 if len(series) > 1 else None)


def _time_axes(fig, ax, ylabel: str, title: str, logy: bool, zero_line: bool, legend: int | None) -> str:
    """The common finish of the plots against time (``legend``: its font size, None for none)."""
    if logy:
        ax.set_yscale("log")
    if zero_line:
        ax.axhline(0.0, color="red", lw=0.8, ls="--")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if legend is not None:
        ax.legend(loc="best", fontsize=legend)
    return to_svg(fig)


def band_plot(t: np.ndarray, values: np.ndarray, shown: Mapping[str, np.ndarray], ylabel: str,
              title: str, logy: bool = False, zero_line: bool = False) -> str:
    """Many curves at once: their envelope, 5–95 % band and median, plus a few drawn individually.

    ``values`` is ``(curves, len(t))`` (NaN where a history stopped, ignored per instant);
    ``shown`` the curves drawn on top, by name.  The figure's size does not grow with the
    number of curves, which is the point: a family of 10⁴ subsystems is one band.
    """
    fig, ax = _figure()
    v = np.asarray(values, dtype=float)
    if logy:
        v = np.where(v > 0, v, np.nan)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN instants after every stop
        lo, hi = np.nanmin(v, axis=0), np.nanmax(v, axis=0)
        p5, p50, p95 = np.nanpercentile(v, [5.0, 50.0, 95.0], axis=0)
    ax.fill_between(t, lo, hi, color="0.85", lw=0, label=f"min–max of {v.shape[0]}")
    ax.fill_between(t, p5, p95, color="0.65", lw=0, label="5–95 %")
    ax.plot(t, p50, color="0.3", lw=1.0, ls="--", label="median")
    for k, (name, y) in enumerate(shown.items()):
        y = np.asarray(y, dtype=float)
        if logy:
            y = np.where(y > 0, y, np.nan)
        ax.plot(t, y, lw=1.2, color=_COLORS[k % len(_COLORS)], label=name)
    return _time_axes(fig, ax, ylabel, title, logy and bool(np.any(np.isfinite(v))), zero_line, 7)


def status_plot(t: np.ndarray, codes: np.ndarray, names: Mapping[int, str], title: str) -> str:
    """Controller (QP) status code against time, y ticks labelled with the status names."""
    fig, ax = _figure(6.0, 2.4)
    codes = np.asarray(codes, dtype=float)
    codes = np.where(codes >= 0, codes, np.nan)
    ax.step(t, codes, where="post", lw=1.2)
    ks = sorted(names)
    ax.set_yticks(ks, [names[k] for k in ks])
    ax.set_ylim(min(ks) - 0.5, max(ks) + 0.5)
    ax.set_xlabel("t [s]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    return to_svg(fig)


def dscp_plot(deltas: Sequence[float], sup_r: Sequence[float | None], title: str) -> str:
    """The DSCP curve δ ↦ sup r(δ) on log-log axes (zeros and infinities marked separately)."""
    fig, ax = _figure()
    d = np.asarray(deltas, dtype=float)
    r = np.asarray([np.nan if v is None else v for v in sup_r], dtype=float)
    pos = np.isfinite(r) & (r > 0)
    ax.set_xscale("log")
    if np.any(pos):
        ax.plot(d[pos], r[pos], "o-", label="sup r over shell [δ/10, δ]")
        ax.set_yscale("log")
        floor = float(np.min(r[pos])) / 10
    else:
        floor = 1.0
        ax.set_yscale("log")
        ax.set_ylim(floor / 100, floor * 100)
    zero = np.isfinite(r) & (r <= 0)
    if np.any(zero):
        ax.plot(d[zero], np.full(int(zero.sum()), floor), "v", color="green",
                label="sup r = 0 (plotted at the floor)")
    bad = ~np.isfinite(r)
    if np.any(bad):
        ax.plot(d[bad], np.full(int(bad.sum()), floor * 10), "^", color="red",
                label="sup r = ∞ or undefined")
    ax.set_xlabel("δ (shell radius)")
    ax.set_ylabel("sup r_i")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return to_svg(fig)


def histogram_plot(values: np.ndarray, title: str) -> str:
    """Histogram of finite margins (the violated side, < 0, in red)."""
    fig, ax = _figure(6.0, 2.6)
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size:
        lo, hi = float(v.min()), float(v.max())
        if lo == hi:
            lo, hi = lo - 0.5, hi + 0.5
        bins = np.linspace(lo, hi, 41)
        ax.hist(v[v >= 0], bins=bins, color="tab:green", label="margin ≥ 0")
        if np.any(v < 0):
            ax.hist(v[v < 0], bins=bins, color="tab:red", label="margin < 0")
        ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("normalised margin m/(1+|scale|)")
    ax.set_ylabel("histories")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    return to_svg(fig)


def counterexample_plot(theta: Sequence[float], states: Mapping[str, Sequence[float]],
                        title: str) -> str:
    """A counterexample history φ(θ), θ ∈ [−Δ, 0] (jumps show as repeated θ)."""
    fig, ax = _figure()
    th = np.asarray(theta, dtype=float)
    for k, (name, vals) in enumerate(states.items()):
        ax.plot(th, np.asarray(vals, dtype=float), lw=1.3, color=_COLORS[k % len(_COLORS)],
                label=name, marker=".", ms=3)
    ax.set_xlabel("θ")
    ax.set_ylabel("φ(θ)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return to_svg(fig)
