"""The ``certify`` command line.

Subcommands are registered in :data:`COMMANDS` as ``module:function`` pairs and
imported lazily, so ``certify show`` does not pay for cvxpy.  Each module provides
``add_arguments(parser)`` and ``run(args) -> int``.

Exit codes: 0 success (every checked condition proved or passed), 1 something was
falsified (or a proof failed to verify), 2 bad input or usage, 3 nothing falsified
but something inconclusive.  Any :class:`~certify.errors.CertifyError` becomes a
one-line message on stderr and exit code 2 — never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from certify import __version__
from certify.errors import CertifyError

__all__ = ["COMMANDS", "main"]

#: name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "show": ("certify.model.show", "print a model and its derived quantities (a_i, b_i, D⁺V, …)"),
    "prove": ("certify.prove.prove_cmd", "prove conditions exactly and write a certify-proof/1 file"),
    "verify": ("certify.prove.verify_cmd", "re-check a proof file exactly (no solver, no floats)"),
    "check": ("certify.conditions.check_cmd", "check every condition of a model (proved/passed/falsified)"),
    "fuzz": ("certify.search.fuzz_cmd", "hypothesis-driven search for violations (barrier, sliding)"),
    "simulate": ("certify.simulate", "simulate the closed loop (controllers none, sontag, qp, sliding)"),
    "report": ("certify.report.build", "check, simulate and write an HTML/JSON/Markdown report"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own exit code is also 2
        self.print_usage(sys.stderr)
        print(f"certify: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def add_model_arguments(p: argparse.ArgumentParser, optional: bool = False) -> None:
    """MODEL plus the repeatable ``--set NAME=VALUE`` every model command takes."""
    if optional:
        p.add_argument("model", nargs="?", help="model file (.toml)")
    else:
        p.add_argument("model", help="model file (.toml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="override a parameter (repeatable)")


def load_from_args(args: argparse.Namespace):
    from certify.model.loader import load_model, parse_overrides

    return load_model(args.model, overrides=parse_overrides(args.overrides))


def build_parser(selected: str | None = None) -> argparse.ArgumentParser:
    """The parser; only the ``selected`` command's module is imported (fast start-up)."""
    parser = _Parser(prog="certify", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"certify {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name == selected:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    selected = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(selected if selected in COMMANDS else None)
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args._run(args))
    except CertifyError as exc:
        print(f"certify: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("certify: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
