"""Command line: ``hybrid-inverter`` (also ``python -m hybrid_inverter``).

The CLI is thin: one module per command group parses its arguments, calls the library and
prints (``simulate``; ``sweep`` and ``plot``; ``certify``; the paper's ``fig4``, ``fig6``,
``reproduce`` and ``validate``; ``info``).  It validates everything before any work starts, writes
files atomically, and exits 0 on success, 2 on bad input, 1 on a failure found while
running.  Errors are one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from .._version import __version__
from ..model.params import ParameterError
from ..plot.style import figure_style
from ..sim import cf
from ..util.text import printable
from . import certify, info, paper, simulate, spectrum, sweep
from ._common import FIGURE_COMMANDS, PROG, Parser, UsageError, add_width_flag

__all__ = ["main", "PROG", "UsageError"]

#: The command groups, in the order ``--help`` lists them.
GROUPS = (simulate, sweep, certify, paper, spectrum, info)


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command."""

    parser = Parser(prog=PROG, description="Batch simulator for the hybrid control law of "
                    "the half-bridge inverter (Colón-Reyes et al.).")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for group in GROUPS:
        group.register(sub)
    for name in FIGURE_COMMANDS:  # one --width for every command that draws
        add_width_flag(sub.choices[name])
    # -q / -v before the command or after it (a command's own default must not reset the
    # main parser's value: SUPPRESS)
    for p, default in [(parser, None)] + [(c, argparse.SUPPRESS) for c in sub.choices.values()]:
        group = p.add_mutually_exclusive_group()
        group.add_argument("-q", "--quiet", action="store_true",
                           default=False if default is None else default,
                           help="print nothing but errors and warnings (and what --json "
                                "asks for); no progress bar")
        group.add_argument("-v", "--verbose", action="count",
                           default=0 if default is None else default,
                           help="say what is done on the way (a sweep's chunks) on stderr; "
                                "-vv also each batch")
    return parser


class _Stderr(logging.StreamHandler):
    """A handler writing to whatever ``sys.stderr`` is when a message is logged."""

    def __init__(self):
        super().__init__()

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):  # StreamHandler sets it; the current stderr is always used
        pass


def _configure_output(args) -> None:
    """-q / -v: the package's log level (its messages go to stderr, one line each), and
    under -q no progress bar and no standard output unless --json asked for it."""
    log = logging.getLogger("hybrid_inverter")
    if not any(isinstance(h, _Stderr) for h in log.handlers):
        handler = _Stderr()
        handler.setFormatter(logging.Formatter(f"{PROG}: %(message)s"))
        log.addHandler(handler)
    verbose, quiet = getattr(args, "verbose", 0), getattr(args, "quiet", False)
    log.setLevel(logging.ERROR if quiet else logging.WARNING if not verbose
                 else logging.INFO if verbose == 1 else logging.DEBUG)
    if quiet:
        if hasattr(args, "progress"):
            args.progress = False
        if not getattr(args, "json", False):
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - restored by main


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    # zarr reads chunks in its own asyncio loop; when one read fails (a damaged chunk,
    # reported in one line) its sibling reads are dropped at exit, and asyncio would log
    # "Task was destroyed but it is pending!" for each of them
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)

    parser = build_parser()
    cf.set_command(list(sys.argv[1:] if argv is None else argv))
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 2
        stdout = sys.stdout
        _configure_output(args)

        try:
            with figure_style(getattr(args, "width", None)):  # only a drawing command's
                return args.func(args)
        finally:
            if sys.stdout is not stdout:
                sys.stdout.close()
                sys.stdout = stdout
    except (UsageError, ParameterError, ValueError) as exc:  # incl. Spec/Scenario errors
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into head & co.
        return 0
    except OSError as exc:  # a full disk, a folder that vanished, a permission taken away
        where = f" ({printable(exc.filename)})" if exc.filename else ""
        why = printable(exc.strerror or exc, 160)
        print(f"{PROG}: failed: {why}{where}; files already written are kept", file=sys.stderr)
        return 1
    except Exception as exc:  # a bug or an environment problem: one line unless debugging
        if os.environ.get("HYBRID_INVERTER_DEBUG"):
            raise
        print(f"{PROG}: failed: {type(exc).__name__}: {exc} "
              "(set HYBRID_INVERTER_DEBUG=1 for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
