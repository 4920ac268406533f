"""CF-style global attributes of what the tool writes (traces, sweep stores).

``Conventions``, ``title``, ``history`` (when and by which command, or the Python API),
``source`` (the tool and its version) and ``references`` (the paper), as the CF
conventions name them (https://cfconventions.org, "Description of file contents"); and the
``flag_values`` / ``flag_meanings`` of a coded variable (status, verdict).
"""

from __future__ import annotations

import datetime
from typing import Any

from .._version import __version__
from ..core.verdict import Verdict
from ..util.status import Status

__all__ = ["CONVENTIONS", "REFERENCES", "global_attributes", "flag_attributes",
           "as_words", "set_command"]

CONVENTIONS = "CF-1.10"
REFERENCES = ("G. E. Colón-Reyes, K. C. Stocking et al., Stability and Robustness of a "
              "Hybrid Control Law for the Half-bridge Inverter")

#: The command line that is running (set by the CLI's entry point), for ``history``.
_COMMAND: str | None = None


def set_command(argv: list[str]) -> None:
    """Record the command line of this process (``history`` names it)."""
    import shlex

    global _COMMAND
    _COMMAND = shlex.join(["hybrid-inverter", *argv])


def global_attributes(title: str) -> dict[str, Any]:
    """The CF global attributes of a file or store titled ``title``."""

    now = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    how = _COMMAND if _COMMAND is not None else f"hybrid_inverter {__version__} (Python API)"
    return {"Conventions": CONVENTIONS, "title": title, "history": f"{now}: {how}",
            "source": f"hybrid_inverter {__version__}", "references": REFERENCES}


def _enum(name: str):

    return {"status": Status, "theory_status": Status, "verdict": Verdict,
            "estimated_verdict": Verdict}.get(name)


def as_words(name: str, codes, missing: str | None = "not_computed"):
    """A coded result's values as its words (``ok``, ``converged``, ...; -1 as
    ``missing``); other results as they are."""
    enum = _enum(name)
    if enum is None:
        return codes
    return [_word(enum(int(c))) if int(c) >= 0 else missing for c in codes]


def _word(code) -> str:
    """A code's label as one word (``non_finite``, ``droop_out_of_range``)."""
    return "_".join(code.label.replace("-", "_").split())


def flag_attributes(name: str) -> dict[str, Any]:
    """``flag_values`` and ``flag_meanings`` of a coded result (``status``,
    ``theory_status``, ``verdict``, ``estimated_verdict``; -1: not computed); {} for
    another name."""
    enum = _enum(name)
    if enum is None:
        return {}
    words = ["not_computed"] + [_word(e) for e in enum]
    return {"flag_values": [-1] + [int(e) for e in enum], "flag_meanings": " ".join(words)}
