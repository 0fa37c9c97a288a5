"""Plots of a spectrum and of a margin scan (matplotlib, Agg backend)."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # after the backend is chosen: no display needed

from certify.spectrum.margin import MarginResult
from certify.spectrum.roots import Root

__all__ = ["plot_margin", "plot_roots"]


def plot_roots(roots: Sequence[Root], path: str, title: str = "") -> None:
    """Roots and their conjugates in the complex plane; Re λ > 0 in red, the axis marked."""
    fig, ax = plt.subplots(figsize=(5, 4))
    re = [r.real for r in roots] * 2
    im = [r.value.imag for r in roots] + [-r.value.imag for r in roots]
    ax.axvline(0.0, color="0.5", lw=0.8)
    ax.axhline(0.0, color="0.85", lw=0.6)
    ax.scatter(re, im, c=["tab:red" if x > 0 else "tab:blue" for x in re], s=18, zorder=3)
    ax.set_xlabel("Re λ")
    ax.set_ylabel("Im λ")
    ax.set_title(title or "characteristic roots")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_margin(res: MarginResult, path: str, title: str = "") -> None:
    """The rightmost Re λ over the scan, each certified unstable end as a dashed line."""
    pts = [(v, r.real) for v, r in res.scan if r is not None]
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    ax.plot([p[0] for p in pts], [p[1] for p in pts], ".-", lw=1)
    ax.axhline(0.0, color="0.5", lw=0.8)
    for c in res.crossings:
        ax.axvline(c.unstable_value, color="tab:red", lw=0.8, ls="--")
    ax.set_xlabel(res.param)
    ax.set_ylabel("max Re λ")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
