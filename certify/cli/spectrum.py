"""``certify spectrum MODEL`` — rightmost characteristic roots of the linearization at x*.

The model is linearized at its equilibrium in open loop (u = 0; see
:mod:`certify.spectrum.linearize`), the rightmost roots are computed by the
Breda–Maset–Vermiglio collocation of the infinitesimal generator and refined by Newton on
``det Δ(λ)`` (:mod:`certify.spectrum.roots`), and each root with ``Re λ > 0`` is enclosed
in arb (:mod:`certify.spectrum.enclose`).  ``--certificate FILE`` writes the first such
root's ``unstable_root`` certificate (JSON).

Exit codes: 0 every listed root has Re λ < 0 (numerical evidence, not a proof), 1 a root
with Re λ > 0 is enclosed (proved unstable), 3 neither (a root on or near the axis, or
an enclosure failed).
"""

from __future__ import annotations

import argparse
import json

from rich.console import Console
from rich.table import Table

from certify.cli import add_model_arguments, load_from_args
from certify.errors import UsageError
from certify.model.loader import parse_overrides
from certify.spectrum.enclose import data_to_json, enclose_root, stability_verdict
from certify.spectrum.linearize import linearize
from certify.spectrum.roots import default_N, rightmost_roots

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_model_arguments(p)
    p.add_argument("--count", type=int, default=8, help="how many rightmost roots to list (default 8)")
    p.add_argument("--N", type=int, default=None,
                   help="collocation degree of the discretization (default 40)")
    p.add_argument("--plot", metavar="OUT.png", help="plot the roots in the complex plane")
    p.add_argument("--certificate", metavar="FILE.json",
                   help="write an unstable_root certificate for the rightmost unstable root")
    p.add_argument("--json", dest="json_out", metavar="FILE", help="write the roots as JSON")


def run(args: argparse.Namespace) -> int:
    if args.count < 1:
        raise UsageError(f"--count={args.count!r} must be positive")
    if args.N is not None and args.N < 4:
        raise UsageError(f"--N={args.N!r} must be at least 4")
    model = load_from_args(args)
    data = linearize(model)
    roots = rightmost_roots(data, count=args.count, N=args.N)
    ch = data_to_json(data) if all(k.poly_exp for k in data.kernels) else None
    console = Console()
    quad = "closed form" if all(k.poly_exp for k in data.kernels) else "Gauss–Legendre"
    console.print(f"[bold]{model.title}[/bold] — linearized at x* = "
                  f"({', '.join(str(e) for e in data.equilibrium)}), {data.inputs}; "
                  f"{len(data.delays)} discrete delay(s), {len(data.kernels)} distributed kernel(s)"
                  + (f" ({quad} integrals)" if data.kernels else "")
                  + f"; N = {args.N or default_N(data)}")
    table = Table(title="rightmost characteristic roots (one of each conjugate pair)")
    for col in ("#", "Re λ", "Im λ", "residual", "enclosure"):
        table.add_column(col, justify="right" if col != "enclosure" else "left")
    rows = []
    for k, r in enumerate(roots, 1):
        enc = enclose_root(ch, r.value) if ch is not None else None
        status = "—" if ch is None else ("unique root, box radius " + enc["rad"]
                                         if enc else "not enclosed")
        table.add_row(str(k), f"{r.real:+.10f}", f"{r.value.imag:.10f}", f"{r.residual:.1e}", status)
        rows.append({"re": r.real, "im": r.value.imag, "residual": r.residual, "enclosed": enc is not None})
    console.print(table)
    verdict, cert = stability_verdict(data, roots, model=model,
                                      overrides=parse_overrides(args.overrides))
    if verdict == "unstable":
        console.print(f"[red]unstable[/red]: a root with Re λ ≥ {cert['real_part_lower']} is enclosed "
                      "(Krawczyk, arb) — by linearized stability the equilibrium is unstable")
        code = 1
    elif verdict == "stable":
        console.print("every listed root has Re λ < 0 (numerical evidence: no proof of stability)")
        code = 0
    else:
        console.print("[yellow]inconclusive[/yellow]: a root on or near the imaginary axis, or not enclosed")
        code = 3
    if args.certificate:
        if cert is None:
            raise UsageError("no root with Re λ > 0 could be enclosed: no certificate written")
        with open(args.certificate, "w", encoding="utf-8") as fh:
            json.dump(cert, fh, indent=1)
    if args.json_out:
        with open(args.json_out, "w", encoding="utf-8") as fh:
            json.dump({"model": model.name, "roots": rows, "certificate": cert}, fh, indent=1)
    if args.plot:
        plot_roots(roots, args.plot, title=model.title)
    return code


def plot_roots(roots, path: str, title: str = "") -> None:
    """Roots (and their conjugates) in the complex plane, the imaginary axis marked."""
    import matplotlib  # heavy optional dependency: imported only when a plot is asked for

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
