"""``certify prove MODEL [--out FILE] [--set NAME=VALUE] [--no-barriers]``.

:func:`certify.prove` of every condition it has a method for (:mod:`certify.prove.model`),
one line per attempted condition as it is decided (a family: one line per class of identical
conditions, proved once for all its members, :mod:`certify.prove.classes`), and the
``certify-proof/1`` file — by
default ``NAME.proof.json`` in the working directory, so that running it in a checkout never
overwrites a committed ``proofs/NAME.json`` (write there with ``--out`` on purpose).  Exit
code 0 when the file was written (whatever was proved), 2 on bad input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from certify.cli.args import add_model_arguments, load_from_args, need_functionals
from certify.errors import UsageError
from certify.model.loader import parse_overrides
from certify.prove.certificate import Claim, NotAttempted
from certify.prove.model import prove

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_model_arguments(p)
    p.add_argument("--out", metavar="FILE",
                   help="proof file to write (default NAME.proof.json in the working directory)")
    p.add_argument("--no-barriers", action="store_true", help="skip the interval covers of mcbf.bounds")


def _show(r: Claim | NotAttempted) -> None:
    if isinstance(r, Claim):
        print(f"{r.id:32s} {r.verdict:11s} {r.method:18s} {r.seconds:7.2f}s  {r.reason[:120]}")
        sys.stdout.flush()


def run(args: argparse.Namespace) -> int:
    model = load_from_args(args)
    if model.text is None:
        raise UsageError("certify prove needs a model file (its text is stored in the proof)")
    out = Path(args.out) if args.out else Path(f"{model.name}.proof.json")
    need_functionals(model, "prove")
    proof = prove(model, out=out, overrides=parse_overrides(args.overrides),
                  barriers=not args.no_barriers, progress=_show)
    n = sum(c.verdict == "proved" for c in proof.claims)
    by = f" ({len(proof.classes)} classes of identical conditions, each proved once)" if proof.classes else ""
    print(f"wrote {out}: {n} proved, {len(proof.claims) - n} attempted but not proved, "
          f"{len(proof.not_attempted)} not attempted (see the file){by}")
    return 0
