"""``certify margin MODEL --param NAME`` — the certified unstable end of a delay or gain.

Scans ``NAME`` over ``[--lo, --hi]`` and brackets each crossing of the rightmost root
(:mod:`certify.spectrum.margin`): the unstable end carries an ``unstable_root``
certificate (a Krawczyk enclosure in arb of a root with Re λ > 0: by linearized stability
the equilibrium is unstable there); the stable end is the spectrum's evidence only — the
proved end needs a synthesized certificate, which this command does not attempt.

Exit codes: 0 at least one crossing was bracketed, 3 none found on the scan.
"""

from __future__ import annotations

import argparse

from rich.console import Console
from rich.table import Table

from certify import _json as strict_json
from certify.cli.args import add_model_arguments, load_from_args
from certify.errors import ModelError, UsageError
from certify.model.loader import loads_model, parse_overrides
from certify.spectrum.margin import margin

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_model_arguments(p)
    p.add_argument("--param", required=True, help="the parameter to vary (a delay or a gain)")
    p.add_argument("--lo", type=float, default=None, help="lower end of the scan (default: value/4)")
    p.add_argument("--hi", type=float, default=None,
                   help="upper end of the scan (default 4·value, for a delay at most delay_bound)")
    p.add_argument("--tol", type=float, default=1e-5, help="bracket width (default 1e-5)")
    p.add_argument("--scan", type=int, default=41, help="scan grid points (default 41)")
    p.add_argument("--plot", metavar="OUT.png", help="plot the rightmost Re λ over the scan")
    p.add_argument("--certificate", metavar="FILE.json",
                   help="write the certificates of the unstable ends (a JSON list)")


def run(args: argparse.Namespace) -> int:
    model = load_from_args(args)
    overrides = {k: v for k, v in parse_overrides(args.overrides).items() if k != args.param}
    sym = next((s for s in model.values if s.name == args.param), None)
    if sym is None:
        raise UsageError(f"--param {args.param!r} is not a parameter of {model.source}")
    value = float(model.values[sym])
    lo = args.lo if args.lo is not None else value / 4
    hi = args.hi if args.hi is not None else _default_hi(model, args.param, value, overrides)
    res = margin(model, args.param, lo, hi, tol=args.tol, scan=args.scan, overrides=overrides)
    console = Console()
    table = Table(title=f"{model.title}: crossings of {args.param} on [{lo:g}, {hi:g}]")
    for col in ("direction", "stable (evidence)", "unstable (certified)", "gap", "crossing ≈",
                "rightmost λ at the unstable end"):
        table.add_column(col)
    for c in res.crossings:
        table.add_row(c.direction, f"{c.stable_value:.8g}", f"{c.unstable_value:.8g}", f"{c.gap:.1e}",
                      f"{c.estimate:.8g}", f"{c.unstable_root.real:+.3e} {c.unstable_root.imag:+.6f}j")
    console.print(table)
    if not res.crossings:
        console.print(f"no crossing found on the {args.scan}-point scan")
    else:
        console.print("unstable ends: a root with Re λ > 0 enclosed in arb (unstable_root certificate); "
                      "stable ends: the spectrum's rightmost root (numerical evidence, not a proof)")
    if args.certificate:
        with open(args.certificate, "w", encoding="utf-8") as fh:
            strict_json.dump([c.certificate for c in res.crossings], fh, indent=1)
    if args.plot:
        from certify.spectrum.plots import plot_margin  # matplotlib only when a plot is asked for

        plot_margin(res, args.plot, model.title)
    return 0 if res.crossings else 3


def _default_hi(model, name: str, value: float, overrides: dict) -> float:
    """4·value, or the delay bound Δ when the parameter is a delay that 4·value would exceed."""
    hi = 4 * value if value > 0 else 1.0
    try:
        loads_model(model.text, source=model.source, overrides={**overrides, name: hi})
    except ModelError:
        hi = min(hi, float(model.delta))
    return hi
