"""The ``nhcontrol`` command line.

Errors a user can cause (bad values, violated conditions, a diverging run)
print one line to stderr and exit with status 2, never a traceback. Ctrl-C
prints one line and exits with status 130; a failing disk one line and 1.
Each writing command writes one result set (:func:`nhcontrol.io.result_set`).
A plugin that cannot be registered is one warning line, and the command runs; every
warning a command raises is one line.

Only the command being run is imported and given its full parser, so
``nhcontrol --version`` and ``nhcontrol --help`` import no block (nothing
of python-control, numba, matplotlib or dask) and answer at once.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

from . import __version__
from .exceptions import PluginWarning, SimulationError

#: The sub-commands and their one-line help. Each is the module ``nhcontrol.commands.NAME``
#: with ``add_parser(subparsers)`` and ``run(args) -> int``, imported only to run it (its
#: options read the registries, which import the blocks).
COMMANDS = {"simulate": "simulate one closed-loop run",
            "montecarlo": "Monte Carlo robustness study (fast compiled path)",
            "analyze": "linearized HGO poles, closed-loop Hurwitz checks and margins",
            "tune": "robust gain design: an Optuna study against Monte Carlo percentiles",
            "reproduce": "reproduce the paper's figures and tables",
            "export": "export the digital controller and observer as C99",
            "plugins": "list the registered blocks, where each came from, and the plugins "
                       "that failed to load"}


def _join_signed(argv: list[str]) -> list[str]:
    """``--x0 -3,2,-60`` → ``--x0=-3,2,-60`` so argparse does not read a flag."""
    from .commands.args import SIGNED_OPTIONS
    out, i = [], 0
    while i < len(argv):
        if argv[i] in SIGNED_OPTIONS and i + 1 < len(argv):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def _command(argv: list[str]) -> str | None:
    """The sub-command ``argv`` names: its first word (the main options take no value)."""
    word = next((a for a in argv if not a.startswith("-")), None)
    return word if word in COMMANDS else None


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (``prog: error: ...``) and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(commands=tuple(COMMANDS)) -> argparse.ArgumentParser:
    """The parser, with the full parsers of ``commands``; the others are their name and
    help line only (``nhcontrol --help`` lists every command)."""
    parser = OneLineParser(
        prog="nhcontrol",
        description="Robust output-feedback control of a wheeled mobile robot "
                    "(Rabbani et al., Sensors 2024).")
    parser.add_argument("--version", action="version", version=f"nhcontrol {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    for name, help_line in COMMANDS.items():
        if name in commands:
            module = importlib.import_module(f"{__package__}.commands.{name}")
            module.add_parser(sub).set_defaults(run=module.run)
        else:
            sub.add_parser(name, help=help_line)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = _command(argv)
    shown = warnings.showwarning
    warnings.showwarning = _one_line_warning
    try:
        parser = build_parser(() if command is None else (command,))
        try:
            args = parser.parse_args(argv if command is None else _join_signed(argv))
        except SystemExit as exc:  # --help, --version, a usage error: argparse printed it
            return exc.code
        if args.command is None:
            parser.print_help()
            return 0
        return _run(args)
    finally:
        warnings.showwarning = shown


def _run(args) -> int:
    try:
        return args.run(args)
    except (ValueError, SimulationError) as exc:
        print(f"nhcontrol {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # an unfinished result set was discarded: DIR is as it was
        print(f"nhcontrol {args.command}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # the disk, not the user: full, gone, permissions changed
        print(f"nhcontrol {args.command}: error: {exc}", file=sys.stderr)
        return 1


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    """``warnings.showwarning`` while a command runs: each warning one line, ``nhcontrol:
    warning: MESSAGE`` (other libraries' categories named: ``RuntimeWarning: ...``), not
    python's file, line and source line."""
    text = " ".join(str(message).split())
    if not issubclass(category, (UserWarning, PluginWarning)):
        text = f"{category.__name__}: {text}"
    print(f"nhcontrol: warning: {text}", file=sys.stderr if file is None else file)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


if __name__ == "__main__":
    sys.exit(main())
