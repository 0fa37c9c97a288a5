"""``certify spectrum MODEL`` — rightmost characteristic roots of the linearization at x*.

The model is linearized at its equilibrium in open loop (u = 0; see
:mod:`certify.spectrum.linearize`), the rightmost roots are computed by the
Breda–Maset–Vermiglio collocation of the infinitesimal generator and refined by Newton on
``det Δ(λ)`` (:mod:`certify.spectrum.roots`), and each root is enclosed in arb
(:mod:`certify.spectrum.enclose`).  ``--certificate FILE`` writes the ``unstable_root``
certificate of the rightmost enclosed root with Re λ > 0 (JSON).

Exit codes: 0 every listed root has Re λ < 0 (numerical evidence, not a proof), 1 a root
with Re λ > 0 is enclosed (proved unstable), 3 neither (a root on or near the axis, or
an enclosure failed).
"""

from __future__ import annotations

import argparse

from rich.console import Console
from rich.table import Table

from certify import _json as strict_json
from certify.cli.args import add_model_arguments, load_from_args
from certify.errors import UsageError
from certify.model.loader import parse_overrides
from certify.spectrum.analysis import analyze

__all__ = ["add_arguments", "run"]

_CODES = {"stable": 0, "unstable": 1, "inconclusive": 3}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_model_arguments(p)
    p.add_argument("--count", type=int, default=8, help="how many rightmost roots to list (default 8)")
    p.add_argument("--N", type=int, default=None,
                   help="collocation degree of the discretization (default: 40, more for large |λ|τ)")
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
    res = analyze(model, count=args.count, N=args.N, overrides=parse_overrides(args.overrides))
    data = res.data
    console = Console()
    console.print(f"[bold]{model.title}[/bold] — linearized at x* = "
                  f"({', '.join(str(e) for e in data.equilibrium)}), {data.inputs}; "
                  f"{len(data.delays)} discrete delay(s), {len(data.kernels)} distributed kernel(s)"
                  + (f" ({res.integrals} integrals)" if res.integrals else "") + f"; N = {res.N}")
    table = Table(title="rightmost characteristic roots (one of each conjugate pair)")
    for col in ("#", "Re λ", "Im λ", "residual", "enclosure"):
        table.add_column(col, justify="right" if col != "enclosure" else "left")
    for k, (r, enc) in enumerate(zip(res.roots, res.enclosures), 1):
        if res.integrals == "Gauss–Legendre":
            status = "—"  # enclosures need closed-form kernel integrals
        else:
            status = f"unique root, box radius {enc['rad']}" if enc else "not enclosed"
        table.add_row(str(k), f"{r.real:+.10f}", f"{r.value.imag:.10f}", f"{r.residual:.1e}", status)
    console.print(table)
    if res.verdict == "unstable":
        console.print(f"[red]unstable[/red]: a root with Re λ ≥ {res.certificate['real_part_lower']} is "
                      "enclosed (Krawczyk, arb) — by linearized stability the equilibrium is unstable")
    elif res.verdict == "stable":
        console.print("every listed root has Re λ < 0 (numerical evidence: no proof of stability)")
    else:
        console.print("[yellow]inconclusive[/yellow]: a root on or near the imaginary axis, or not enclosed")
    if args.certificate:
        if res.certificate is None:
            raise UsageError("no root with Re λ > 0 could be enclosed: no certificate written")
        with open(args.certificate, "w", encoding="utf-8") as fh:
            strict_json.dump(res.certificate, fh, indent=1)
    if args.json_out:
        with open(args.json_out, "w", encoding="utf-8") as fh:
            strict_json.dump({"model": model.name, **res.to_json()}, fh, indent=1)
    if args.plot:
        from certify.spectrum.plots import plot_roots  # matplotlib only when a plot is asked for

        plot_roots(res.roots, args.plot, title=model.title)
    return _CODES[res.verdict]
