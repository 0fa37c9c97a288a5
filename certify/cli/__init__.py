"""The ``certify`` command line.

One module per command (``certify.cli.check``, …), registered in :data:`COMMANDS` and
imported only when that command is selected, so ``certify --help`` and ``certify show`` do
not pay for the checkers and solvers.  Each provides ``add_arguments(parser)`` and
``run(args) -> int``; :mod:`certify.cli.args` holds the arguments several commands share.
The commands call the library's public functions (``certify.check``, …) and print; nothing
in the library imports this package.

Exit codes: 0 success (every checked condition proved or passed), 1 something was
falsified (or a proof failed to verify), 2 bad input or usage, 3 nothing falsified
but something inconclusive.  Any :class:`~certify.errors.CertifyError` becomes a
one-line message on stderr and exit code 2 — never a traceback.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import sys
from collections.abc import Sequence
from typing import NoReturn

from certify import __version__
from certify.errors import CertifyError

__all__ = ["COMMANDS", "build_parser", "main"]

#: name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "show": ("certify.cli.show", "print a model and its derived quantities (a_i, b_i, D⁺V, …)"),
    "prove": ("certify.cli.prove", "prove conditions exactly and write a certify-proof/1 file"),
    "verify": ("certify.cli.verify", "re-check a proof file exactly (no solver, no floats)"),
    "check": ("certify.cli.check", "check every condition of a model (proved/passed/falsified)"),
    "fuzz": ("certify.cli.fuzz", "check's search, then a hypothesis-driven one on the conditions with a "
                                 "margin (mclf.decrease, dscp, mcbf.*, sliding.boundary)"),
    "simulate": ("certify.cli.simulate", "simulate the closed loop (controllers none, sontag, qp, sliding)"),
    "report": ("certify.cli.report", "check, simulate and write an HTML/JSON/Markdown report"),
    "spectrum": ("certify.cli.spectrum", "rightmost characteristic roots of the linearization at x*"),
    "margin": ("certify.cli.margin", "certified unstable end of a delay or gain range"),
    "synthesize": ("certify.cli.synthesize", "find parameter values under which conditions hold (CEGIS)"),
}


_DESCRIPTION = """\
certify checks the hypotheses of multiple control Lyapunov and barrier functionals for
interconnected time-delay systems (Pan, Ren and Sun), condition by condition: proved,
passed (on a stated sample), falsified (with a counterexample history) or inconclusive."""

_EPILOG = """\
examples:
  certify report                              check and simulate the paper's robots, write
                                              certify-report/robots/index.html
  certify check models/scalar_delay.toml      every condition, with its evidence
  certify check models/ring.toml --set p=100 --json result.json
  certify show models/delay_margin.toml       the derived a_i, b_i, D+V2, barrier terms
  certify prove models/platoon.toml --out platoon.proof.json && certify verify platoon.proof.json
  certify simulate models/robots.toml --controller qp --out run.csv

exit codes: 0 all proved/passed, 1 something falsified, 2 bad input or usage,
3 nothing falsified but something inconclusive.
"certify COMMAND --help" describes a command and its flags."""


class _Parser(argparse.ArgumentParser):
    #: command -> its sub-parser (on the top-level parser only)
    commands: dict[str, argparse.ArgumentParser]

    def error(self, message: str) -> NoReturn:  # argparse's own exit code is also 2
        self.print_usage(sys.stderr)
        print(f"certify: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _closest(word: str, options: Sequence[str]) -> str:
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]}?)" if close else ""


def _unknown(parser: argparse.ArgumentParser, extras: Sequence[str]) -> NoReturn:
    """argparse's "unrecognized arguments", from the command's own parser (its usage, not the
    top level's) and with the closest flag of that command for each mistyped one."""
    flags = [o for a in parser._actions for o in a.option_strings]
    hints = "".join(_closest(e.split("=", 1)[0], flags) for e in extras if e.startswith("--"))
    parser.error(f"unrecognized arguments: {' '.join(extras)}{hints}")


def build_parser(selected: str | None = None) -> argparse.ArgumentParser:
    """The parser; only the ``selected`` command's module is imported (fast start-up)."""
    parser = _Parser(prog="certify", description=_DESCRIPTION, epilog=_EPILOG,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"certify {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    parser.commands = {}
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        parser.commands[name] = p
        if name == selected:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    selected = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(selected if selected in COMMANDS else None)
    if selected is not None and selected not in COMMANDS:
        parser.error(f"unknown command {selected!r}{_closest(selected, list(COMMANDS))}; "
                     f"the commands are {', '.join(COMMANDS)}")
    args, extras = parser.parse_known_args(argv)
    if extras:
        _unknown(parser.commands.get(args.command, parser), extras)
    if not getattr(args, "_run", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args._run(args))
    except CertifyError as exc:
        print(f"certify: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print("certify: error: out of memory (a very sharp term of the model, e.g. exp(-1e8*...), can "
              "make sympy's algebra or the arrays explode); try --jobs 1, fewer --samples, or a "
              "smoother model", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("certify: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
