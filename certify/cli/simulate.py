"""``certify simulate MODEL [--controller none|sontag|qp|sliding] [--out run.csv] [--json PATH]``.

:func:`certify.simulate` of the closed loop, eq. (1), and a summary: safe (min ``h``),
reached, final distances, max ``|u|``, the controller's status and, for a subsystem that did
not reach its target, why.  Exit code 0 when the run finished safe, 1 when it blew up or
left the safe set, 2 on bad input.
"""

from __future__ import annotations

import argparse

import numpy as np
from rich.console import Console
from rich.markup import escape

from certify import _json as strict_json
from certify.cli.args import add_model_arguments, load_from_args
from certify.errors import UsageError
from certify.simulate import REACH_TOLERANCE, simulate

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_model_arguments(p)
    p.add_argument("--controller", choices=("none", "sontag", "qp", "sliding"), default=None,
                   help="default: the first of the model's [simulation] controllers, else none")
    p.add_argument("--t-final", type=float, default=None)
    p.add_argument("--step", type=float, default=None)
    p.add_argument("--sample-period", type=float, default=None,
                   help="zero-order-hold control at this period (default: the model's "
                        "[simulation] sample_period, else continuous; 0: continuous)")
    p.add_argument("--method", choices=("rk4", "adaptive"), default="rk4")
    p.add_argument("--out", default=None, help="write the trajectory (.csv or .npz)")
    p.add_argument("--json", default=None, help="write the summary as JSON")


def run(args: argparse.Namespace) -> int:
    model = load_from_args(args)
    name = args.controller or (model.simulation.controllers[0] if model.simulation.controllers
                               else "none")
    for what in ("t_final", "step", "sample_period"):
        v = getattr(args, what)
        if what == "sample_period" and v == 0:
            continue  # continuous feedback
        if v is not None and not (v > 0 and np.isfinite(v)):
            raise UsageError(f"--{what.replace('_', '-')}={v!r} must be a positive number")
    res = simulate(model, name, t_final=args.t_final, step=args.step,
                   sample_period=args.sample_period, method=args.method)
    summ = res.summary()
    con = Console()
    con.print(f"[bold]{model.name}[/bold] under [bold]{name}[/bold]: status {summ['status']}, "
              f"{summ['steps']} steps in {summ['wall_s']:.2f} s")
    if summ["safe"] is not None:
        con.print(f"safe: {summ['safe']}  (min h = {summ['min_h']:.4g})")
    con.print(f"reached (within {REACH_TOLERANCE}): {summ['reached']}  final distance: "
              + ", ".join(f"{k} {v:.3g}" for k, v in summ["final_distance"].items()))
    con.print(f"max |u| = {summ['max_input']:.4g}; controller status: {summ['controller_status']}")
    for sub, d in summ["diagnosis"].items():
        if d["reached"]:
            continue
        con.print(f"[bold]{escape(sub)}[/bold] not within {REACH_TOLERANCE} of its target "
                  f"(distance {d['distance']:.3g}): {escape(d['cause'])}", highlight=False)
        for f in d["findings"]:
            con.print(f"  - {escape(f)}", highlight=False)
    if args.out:
        res.write(args.out)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            strict_json.dump(summ, fh, indent=2, default=float)
    ok = res.trajectory.ok and (summ["safe"] is not False)
    return 0 if ok else 1
