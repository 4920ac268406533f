"""The command line's parser for the CLI reference (sphinx-argparse).

``parser()`` is ``hybrid_inverter.cli.build_parser()`` with each description and epilog
of more than one line shown as ``--help`` prints it (an rST literal block): they are
preformatted text (aligned panels, example commands), which rST would otherwise read as
definition lists and block quotes.  Nothing else changes: the options, their help and
defaults are the parser's own.
"""

from __future__ import annotations

import argparse


def _preformatted(text: str | None) -> str | None:
    if not text or "\n" not in text.strip():
        return text
    body = "\n".join(f"   {line}" if line.strip() else "" for line in text.strip("\n").split("\n"))
    return f"::\n\n{body}\n"


def _walk(parser: argparse.ArgumentParser) -> None:
    parser.description = _preformatted(parser.description)
    parser.epilog = _preformatted(parser.epilog)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):  # aliases: once
                _walk(sub)


def parser() -> argparse.ArgumentParser:
    """The parser of every command, for the CLI reference."""
    from hybrid_inverter.cli import build_parser

    built = build_parser()
    _walk(built)
    return built


def commands() -> list[str]:
    """The names of the commands (``simulate``, ``sweep``, ...), in the parser's order."""
    from hybrid_inverter.cli import build_parser

    for action in build_parser()._actions:
        if isinstance(action, argparse._SubParsersAction):
            return list(action.choices)
    return []
