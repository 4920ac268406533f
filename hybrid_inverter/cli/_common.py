"""What every command module shares: errors, the parser class, common arguments."""

from __future__ import annotations

import argparse
import shutil
import textwrap
from pathlib import Path

from ..model.params import MAX_INVERTERS, PARAMETERS, parse_value
from ..plot.style import WIDTHS, parse_width
from ..util import outputs

__all__ = ["PROG", "UsageError", "Parser", "parse_sets", "param_table", "add_progress_flags",
           "FIGURE_SUFFIXES", "FIGURE_COMMANDS", "add_width_flag", "check_out_dir",
           "parse_range"]

PROG = "hybrid-inverter"


class UsageError(Exception):
    """Bad input from the command line (exit status 2)."""


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage first otherwise)
        raise UsageError(f"{message} (see {self.prog} --help)")


def parse_sets(items: list[str]) -> dict[str, float]:
    values: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise UsageError(f"--set {item!r}: expected NAME=VALUE, e.g. --set R=60")
        values[name] = parse_value(name, text.strip())
    return values


def param_table(width: int | None = None) -> str:
    """The parameters of ``--set`` as ``--help`` lists them, from the parameter table: one
    row each (its description, unit and default), the parallel inverters' own values once
    as ``NAME.q``, wrapped to the terminal (at most 100 columns)."""
    if width is None:
        width = min(shutil.get_terminal_size((100, 24)).columns, 100)
    rows, per = [], []
    for p in PARAMETERS.values():
        base, dot, q = p.name.partition(".")
        unit = f" [{p.unit}]" if p.unit else ""
        if dot:  # one row for inverters 2 .. N: NAME.q
            if q != "1":
                continue
            default = {"share": "1", "P_star": "its share of V_m^2 / R, or P_star where "
                       "given"}.get(base, base)
            text = (f"{base} of inverter q + 1{unit} (default: {default})" if base != "share"
                    else f"inverter q + 1's intended share of the load, as a weight "
                         f"(default {default})")
            per.append((f"{base}.q", text))
            continue
        if p.choices is not None:
            default = f" (default {p.choices[int(p.default)]})"
        elif p.default is not None:
            default = f" (default {p.default:g})"
        else:  # the model's values follow the plant's; P_star says its own
            default = " (default: the plant's)" if p.name.endswith("_hat") else ""
        rows.append((p.name, p.description + unit + default))
    out = []
    for name, text in rows + per:
        out.append(textwrap.fill(text, width, initial_indent=f"  {name:<12} ",
                                 subsequent_indent=" " * 15, break_on_hyphens=False))
    out.append(f"  (NAME.q, q = 1 .. {MAX_INVERTERS - 1}: inverter q + 1's own value, with "
               "n_inverters >= q + 1)")
    return "\n".join(out)


def add_progress_flags(parser: argparse.ArgumentParser, help_text: str) -> None:
    """--progress / --no-progress into ``args.progress`` (None: decide by the terminal)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--progress", dest="progress", action="store_true", default=None,
                       help=help_text)
    group.add_argument("--no-progress", dest="progress", action="store_false")


FIGURE_SUFFIXES = (".png", ".svg", ".pdf")

#: The commands that draw figures: each takes --width.
FIGURE_COMMANDS = ("simulate", "plot", "fig4", "fig6", "reproduce", "spectrum", "pq")


def _width(text: str) -> float:

    try:
        return parse_width(text)
    except ValueError as exc:  # argparse prints "argument --width: <this>", exit 2
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_width_flag(parser: argparse.ArgumentParser) -> None:
    """--width into ``args.width`` (inches; the presets single and double)."""

    parser.add_argument("--width", type=_width, default="double", metavar="IN",
                        help=f"figure width in inches (1 to 20), or single "
                             f"({WIDTHS['single']:g} in, a journal column) or double "
                             f"({WIDTHS['double']:g} in, a page width; the default); the "
                             "height follows each figure's aspect ratio, text stays at "
                             "print sizes (8 pt)")


def check_out_dir(path: Path) -> Path:
    return outputs.check_folder(path, "--out-dir")


def parse_range(text: str, what: str) -> tuple[str, float, float]:
    name, sep, rng = text.partition("=")
    lo_txt, sep2, hi_txt = rng.partition(":")
    if not sep or not sep2:
        raise UsageError(f"{what} {text!r}: expected NAME=LOW:HIGH, e.g. R=30:80")
    name = name.strip()
    if name not in ("R", "L", "C"):
        raise UsageError(f"{what} {text!r}: ranges are for R, L or C")
    lo, hi = parse_value(name, lo_txt), parse_value(name, hi_txt)
    if not (0 < lo <= hi < float("inf")):
        raise UsageError(f"{what} {text!r}: need 0 < LOW <= HIGH (finite)")
    return name, lo, hi
