"""``certify verify PROOF`` — re-check a ``certify-proof/1`` file (DESIGN.md §2).

No solver and no floating point in any decision: the model is rebuilt from the text
stored in the file (its sha256 must match), the margins re-derived symbolically, and
each ``proved`` claim re-checked with exact rationals and arb enclosures
(:func:`certify.verify`).

Stored falsifications (exact counterexample histories, small-gain vectors ``s``) are
re-checked too.  A family's file (``certify prove`` on a model with ``count`` tables) stores one
certificate per class of identical conditions: each member's class is re-derived from the model
(never read from the file), and each class certificate is re-checked once, printed as a line
``class NAME`` (:mod:`certify.prove.classes`).  The ``--set`` values the proof was made with
are stored in it, so ``certify verify X.json --model models/ring.toml`` rebuilds the p = 10⁴
ring of ``certify prove models/ring.toml --set p=10000 --out X.json``; the model line names
them, and with ``--model`` a ``note`` line says the claims are about that file with them.

A file of ``certify spectrum``/``certify margin`` certificates is re-checked
per kind: ``unstable_root`` enclosures in arb, ``lmi_stability`` LMIs rebuilt from the stored
model at the stated parameter value and decided exactly over ℚ.

Exit codes: 0 iff every ``proved`` claim holds (vacuously, with none: the output says so),
1 if some claim fails (each failing claim is printed with the reason), 2 if the file is
malformed (not JSON, wrong format, a certificate that cannot be read).
"""

from __future__ import annotations

import argparse

from certify._api import verify
from certify.prove.certificate import format_overrides

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("proof", help="proof file (certify-proof/1 JSON, e.g. proofs/robots.json) or a file of "
                                 "unstable_root / lmi_stability certificates "
                                 "(certify spectrum/margin --certificate)")
    p.add_argument("--model", metavar="FILE",
                   help="the model file the proof must be about: fails unless the proof stores exactly "
                        "its text (a proof is re-checked against the text it carries)")
    p.add_argument("-q", "--quiet", action="store_true", help="print only failures and the summary")


def run(args: argparse.Namespace) -> int:
    report = verify(args.proof, model=args.model)
    if not report.model_ok:
        print(f"FAIL  model: {report.model_reason}")
    elif not args.quiet:
        print(f"ok    model: {report.model_reason}")
    if report.model_ok and args.model is not None and report.overrides:
        # the text matches the file, but the claims are not about the file as written
        print(f"note  the claims are about {args.model} with {format_overrides(report.overrides)} "
              f"(the values the proof was made with), not about {args.model} as written")
    for c in report.checks:
        if c.ok is None:
            if not args.quiet:
                print(f"--    {c.id}: {c.verdict} (nothing to check)")
        elif c.ok:
            if not args.quiet:
                print(f"ok    {c.id}: {c.reason}")
        else:
            print(f"FAIL  {c.id}: {c.reason}")
    if report.missing and not any(c.verdict == "missing" for c in report.checks):
        print(f"--    not in the file (a partial proof): {', '.join(report.missing)}")
    n = sum(c.ok is not None for c in report.checks)
    good = sum(bool(c.ok) for c in report.checks)
    if n == 0:
        print(f"{args.proof}: the file makes no proved claims; nothing to verify")
    else:
        print(f"{args.proof}: {good}/{n} claims verified (proofs, and stored counterexamples; "
              "exact rationals and arb enclosures, no solver)")
    return report.exit_code
