"""Deterministic inline-SVG plots for the report (matplotlib, Agg/SVG backend).

Every figure is rendered with ``svg.hashsalt`` fixed and ``metadata={"Date": None}``
so the same data gives byte-identical SVG; the XML prologue is stripped so the SVG
can be embedded inline in ``index.html``.  Text stays text (``svg.fonttype = "none"``:
a glyph drawn as paths costs kilobytes per label), and curves of more than
:data:`MAX_POINTS` instants are thinned to the minimum and maximum of each bucket, which
keeps every excursion (a chattering input stays a band) at a fraction of the size.
Curves get distinct colours *and* dash patterns (:func:`style`), so two that coincide
stay distinguishable; legends sit outside the axes.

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
from matplotlib.figure import Figure

__all__ = [
    "Disc",
    "band_plot",
    "counterexample_plot",
    "disc_obstacles",
    "dscp_plot",
    "histogram_plot",
    "multiples_plot",
    "plane_plot",
    "status_plot",
    "style",
    "thin",
    "time_plot",
    "to_svg",
]

HASHSALT = "certify-report"
_COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]
_DASHES = ("-", "--", "-.", ":")
#: a curve with more instants is thinned to the min and max of MAX_POINTS/2 buckets
MAX_POINTS = 800


def style(k: int) -> dict:
    """Colour and dash pattern of curve ``k``: 40 distinct combinations before one repeats."""
    return {"color": _COLORS[k % len(_COLORS)], "ls": _DASHES[(k // len(_COLORS)) % len(_DASHES)]}


def _dashed(k: int) -> dict:
    """Like :func:`style`, but the dash pattern changes first: for curves that may coincide."""
    return {"color": _COLORS[k % len(_COLORS)], "ls": _DASHES[k % len(_DASHES)]}


def thin(t: np.ndarray, y: np.ndarray, n: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most ``n`` points of the curve ``(t, y)``: per bucket its minimum and maximum, in order.

    NaN is ignored within a bucket (``nanargmin``'s rule: the first of equal extremes); a bucket
    without a finite value keeps its first point."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    if t.size <= n:
        return t, y
    edges = np.linspace(0, t.size, n // 2 + 1).astype(int)
    starts, sizes = edges[:-1], np.diff(edges)  # every bucket has ≥ 2 points (t.size > n)
    # the buckets as rows, padded at the end with what neither extreme can pick
    cols = np.arange(int(sizes.max()))
    inside = cols[None, :] < sizes[:, None]
    rows = np.where(inside, starts[:, None] + cols[None, :], 0)
    seg = np.where(inside, y[rows], np.nan)
    finite = np.isfinite(seg).any(axis=1)
    i = starts + np.argmin(np.where(np.isnan(seg), np.inf, seg), axis=1)
    j = starts + np.argmax(np.where(np.isnan(seg), -np.inf, seg), axis=1)
    lo = np.where(finite, np.minimum(i, j), starts)
    hi = np.maximum(i, j)
    both = np.stack([lo, hi], axis=1)
    keep = np.stack([np.ones_like(finite), finite & (i != j)], axis=1)
    idx = both[keep]
    return t[idx], y[idx]


def _legend_outside(ax, fontsize: int = 8) -> None:
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=fontsize, frameon=False)


@dataclass(frozen=True)
class Disc:
    """An obstacle read from a barrier: the unsafe disc ``{h < 0}``."""

    barrier: str
    subsystem: str
    cx: float
    cy: float
    r: float


def _figure(w: float = 4.6, h: float = 2.6):
    plt.rcParams["svg.hashsalt"] = HASHSALT
    plt.rcParams["svg.fonttype"] = "none"
    # (a Figure of its own, not pyplot's: nothing to register and close, the same drawing)
    fig = Figure(figsize=(w, h), dpi=100)
    return fig, fig.subplots()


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
    fig, ax = _figure(4.0, 4.0)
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
        if len(xy) > MAX_POINTS:  # a smooth path: every k-th point, the end kept
            xy = np.vstack([xy[:: -(-len(xy) // MAX_POINTS)], xy[-1:]])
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
        ax.plot(*thin(t, y), lw=1.2, label=name, **_dashed(k))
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
        _legend_outside(ax, legend)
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
        ax.plot(*thin(t, y), lw=1.2, label=name, **style(k))
    return _time_axes(fig, ax, ylabel, title, logy and bool(np.any(np.isfinite(v))), zero_line, 7)


def status_plot(t: np.ndarray, codes: np.ndarray, names: Mapping[int, str], title: str) -> str:
    """Controller (QP) status code against time, y ticks labelled with the status names."""
    fig, ax = _figure(4.6, 2.2)
    codes = np.asarray(codes, dtype=float)
    codes = np.where(codes >= 0, codes, np.nan)
    ax.step(*thin(t, codes), where="post", lw=1.2)
    ks = sorted(names)
    ax.set_yticks(ks, [names[k] for k in ks])
    ax.set_ylim(min(ks) - 0.5, max(ks) + 0.5)
    ax.set_xlabel("t [s]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    return to_svg(fig)


def dscp_plot(curves: Mapping[str, tuple[Sequence[float], Sequence[float | None]]], title: str) -> str:
    """DSCP curves δ ↦ sup r_i(δ) on log-log axes, one per condition (Def. 5 needs them → 0).

    A shell where sup r_i = 0 cannot sit on a log axis: it is marked on the bottom edge of
    the axes, and one where it is ∞ or undefined on the top edge — where the legend says.
    """
    fig, ax = _figure(5.0, 2.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    edge = matplotlib.transforms.blended_transform_factory(ax.transData, ax.transAxes)
    zeros: list[float] = []
    infs: list[float] = []
    drawn = False
    for k, (name, (deltas, sup_r)) in enumerate(curves.items()):
        d = np.asarray(deltas, dtype=float)
        r = np.asarray([np.nan if v is None else v for v in sup_r], dtype=float)
        pos = np.isfinite(r) & (r > 0)
        if np.any(pos):
            ax.plot(d[pos], r[pos], marker="o", ms=3, lw=1.2, label=name, **style(k))
            drawn = True
        zeros += list(d[np.isfinite(r) & (r <= 0)])
        infs += list(d[~np.isfinite(r)])
    if not drawn:
        ax.set_ylim(1e-2, 1e2)
    if zeros:
        ax.plot(zeros, np.full(len(zeros), 0.03), "v", color="green", transform=edge, clip_on=False,
                label="sup r = 0 (on the bottom edge)")
    if infs:
        ax.plot(infs, np.full(len(infs), 0.97), "^", color="red", transform=edge, clip_on=False,
                label="sup r = ∞ or undefined (on the top edge)")
    ax.set_xlabel("δ (shell ‖φ‖ ∈ [δ/10, δ])")
    ax.set_ylabel("sup r_i (min-norm effort)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    _legend_outside(ax)
    return to_svg(fig)


def histogram_plot(series: Mapping[str, np.ndarray], title: str) -> str:
    """Histograms of finite normalised margins, one outline per condition (< 0 = violated, shaded)."""
    fig, ax = _figure(5.0, 2.4)
    arrays = {k: np.asarray(v, dtype=float) for k, v in series.items()}
    finite = {k: v[np.isfinite(v)] for k, v in arrays.items()}
    allv = np.concatenate([v for v in finite.values() if v.size] or [np.zeros(0)])
    if allv.size:
        lo, hi = float(allv.min()), float(allv.max())
        if lo == hi:
            lo, hi = lo - 0.5, hi + 0.5
        bins = np.linspace(lo, hi, 41)
        if lo < 0:
            ax.axvspan(lo, min(0.0, hi), color="tab:red", alpha=0.12, lw=0, label="violated side (< 0)")
        for k, (name, v) in enumerate(finite.items()):
            if v.size:
                ax.hist(v, bins=bins, histtype="step", lw=1.3, label=name, **style(k))
        _legend_outside(ax)
    ax.set_xlabel("normalised margin m/(1+|scale|)")
    ax.set_ylabel("histories")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    return to_svg(fig)


def multiples_plot(t: np.ndarray, series: Mapping[str, np.ndarray], ylabel: str, title: str,
                   zero_line: bool = False) -> str:
    """Small multiples: one panel per series on a shared time axis (curves that coincide
    would hide each other on one axes)."""
    plt.rcParams["svg.hashsalt"] = HASHSALT
    plt.rcParams["svg.fonttype"] = "none"
    n = max(len(series), 1)
    cols = 2 if n > 1 else 1
    rows = -(-n // cols)
    fig = Figure(figsize=(5.0, 0.5 + 1.1 * rows), dpi=100)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    for k, (name, y) in enumerate(series.items()):
        ax = axes[k // cols][k % cols]
        ax.plot(*thin(t, np.asarray(y, dtype=float)), lw=1.1, color=_COLORS[k % len(_COLORS)])
        if zero_line:
            ax.axhline(0.0, color="red", lw=0.8, ls="--")
        ax.set_title(name, fontsize=8, pad=2)
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
    for k in range(len(series), rows * cols):
        axes[k // cols][k % cols].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]", fontsize=8)
    fig.supylabel(ylabel, fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return to_svg(fig)


def counterexample_plot(theta: Sequence[float], states: Mapping[str, Sequence[float]], title: str,
                        units: Mapping[str, str] | None = None,
                        points: Mapping[float, Mapping[str, float]] | None = None,
                        ylabel: str = "φ(θ)") -> str:
    """A counterexample history φ(θ), θ ∈ [−Δ, 0] (jumps show as repeated θ), one distinct
    curve per state; ``points``: point values at feature instants, drawn as dots (a PC history
    may differ there from its pieces); ``units``: a unit per state name where the model gives one."""
    fig, ax = _figure(4.8, 2.5)
    th = np.asarray(theta, dtype=float)
    units = dict(units or {})
    for k, (name, vals) in enumerate(states.items()):
        label = f"{name} [{units[name]}]" if units.get(name) else name
        st = _dashed(k)
        ax.plot(th, np.asarray(vals, dtype=float), lw=1.3, label=label, **st)
        for t, vals_at in (points or {}).items():
            if name in vals_at:
                ax.plot([t], [vals_at[name]], "o", ms=5, color=st["color"], mec="black", mew=0.5)
    ax.set_xlabel("θ [s]")
    common = {units.get(n) for n in states}
    ax.set_ylabel(f"{ylabel} [{common.pop()}]" if len(common) == 1 and None not in common else ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    _legend_outside(ax)
    return to_svg(fig)
