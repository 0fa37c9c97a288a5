"""``certify simulate MODEL [--controller NAME] [--out run.csv] [--json PATH] [--step-check]``.

:func:`certify.simulate` of the closed loop, eq. (1), and a summary: safe (min ``h``),
reached, final distances, max ``|u|``, the controller's status and, for a subsystem that did
not reach its target, why.  Exit code 0 when the run finished safe and no subsystem diverged,
1 when it blew up, left the safe set or diverged — some subsystem's V_i grew over the final
stretch of the run, or it was moving away from its target there (:func:`diverging`): the
closed loop is not converging on the simulated horizon, or (``--step-check``) the same run at
half the step disagrees on safe, reached or how it ended — 2 on bad input (checked before the
run, output file names included).
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
from rich.console import Console
from rich.markup import escape

from certify import _json as strict_json
from certify._step_check import step_check
from certify.cli.args import add_model_arguments, load_from_args, out_dir_exists
from certify.errors import UsageError
from certify.simulate import REACH_TOLERANCE, simulate

__all__ = ["add_arguments", "diverging", "run"]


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
    p.add_argument("--out", default=None, metavar="PATH",
                   help="write the trajectory: .csv (t, states, inputs, V_i, h_k of the first history) "
                        "or .npz (everything)")
    p.add_argument("--json", default=None, metavar="PATH", help="write the summary as JSON")
    p.add_argument("--step-check", action="store_true",
                   help="run again with every step halved and compare (the state's change, safe, "
                        "reached, how the run ended, the final distances); exit 1 when the step does "
                        "not resolve the run: the two disagree on safe, reached or how they ended, or "
                        "the state moves by more than 10%% of its size (rk4 only; about 3x the time)")


def diverging(summary: dict[str, Any]) -> dict[str, str]:
    """Subsystem -> why its run diverges, from the diagnosis of :meth:`SimulationResult.summary`:
    ``V_i`` larger at the end than at the start of the final stretch by more than 0.1 %, or the
    distance to the target growing there.  A stalled or slowly converging subsystem is not
    diverging (it is reported, exit 0)."""
    out: dict[str, str] = {}
    for sub, d in summary["diagnosis"].items():
        ev = d.get("evidence", {})
        v0, v1 = ev.get("V_at_window_start"), ev.get("V_at_t_end")
        if v0 is not None and v1 is not None and v1 > v0 * (1 + 1e-3) + 1e-12:
            out[sub] = f"V_{sub} grew from {v0:.3g} to {v1:.3g} over t ∈ [{ev['window'][0]:.3g}, " \
                       f"{ev['window'][1]:.3g}]"
        elif ev.get("distance_motion") == "receding":
            out[sub] = f"moving away from its target over t ∈ [{ev['window'][0]:.3g}, {ev['window'][1]:.3g}]"
    return out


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
    if args.out:
        if not args.out.endswith((".csv", ".npz")):
            raise UsageError(f"--out {args.out!r}: use a .csv or .npz file name")
        out_dir_exists("--out", args.out)
    if args.json:
        out_dir_exists("--json", args.json)
    if args.step_check and args.method != "rk4":
        raise UsageError("--step-check compares fixed-step runs: use --method rk4 (the adaptive "
                         "method controls its own error)")
    check = None
    if args.step_check:
        check = step_check(model, name, t_final=args.t_final, step=args.step,
                           sample_period=args.sample_period)
        res = check.coarse
    else:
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
    diverged = diverging(summ) if res.trajectory.ok else {}
    for sub, why in diverged.items():
        con.print(f"[bold red]{escape(sub)} diverges[/bold red]: {escape(why)} — the closed loop is not "
                  "converging on this horizon", highlight=False)
    if check is not None:
        style = "bold" if check.resolved else "bold red"
        con.print(f"[{style}]step check[/{style}] (the same run with every step halved, h = "
                  f"{check.half_step:.3g}):")
        for f in check.findings():
            con.print(f"  - {escape(f)}", highlight=False)
    if args.out:
        res.write(args.out)
        what = "t, states, inputs, V_i, h_k of the first history" if args.out.endswith(".csv") \
            else "every history, input, controller status and monitor"
        con.print(f"trajectory written to {escape(args.out)} ({what})", highlight=False)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            strict_json.dump(summ, fh, indent=2, default=float)
        con.print(f"summary written to {escape(args.json)}", highlight=False)
    ok = (res.trajectory.ok and (summ["safe"] is not False) and not diverged
          and (check is None or check.resolved))
    return 0 if ok else 1
