"""``certify fuzz MODEL [--seconds S] [--examples N] [--seed S] [--json PATH]``."""

from __future__ import annotations

import argparse

from certify import _json as strict_json
from certify.cli.args import add_model_arguments, load_from_args
from certify.search.fuzz import fuzz

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_model_arguments(p)
    p.add_argument("--seconds", type=float, default=30.0, help="time budget (default 30)")
    p.add_argument("--examples", type=int, default=None,
                   help="exact number of examples per condition (reproducible on any machine)")
    p.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    p.add_argument("--json", dest="json_path", default=None, help="write the report as JSON")


def run(args: argparse.Namespace) -> int:
    model = load_from_args(args)
    rep = fuzz(model, seconds=args.seconds, examples=args.examples, seed=args.seed)
    for o in rep.outcomes:
        worst = "n/a" if o.worst_margin is None else f"{o.worst_margin:.6g}"
        status = "falsified" if o.result is not None else "no violation"
        print(f"{o.id:32s} {status:13s} examples={o.examples:<6d} worst(normalised)={worst}"
              + (f"  {o.note}" if o.note else ""))
        if o.result is not None:
            print(f"    {o.result.message}")
    if args.json_path:
        with open(args.json_path, "w", encoding="utf-8") as fh:
            strict_json.dump(rep.to_json(), fh, indent=2)
    return rep.exit_code
