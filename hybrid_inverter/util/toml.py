"""Reading the project's TOML files (sweep specs, scenarios) with one-line errors.

A spec or scenario is given as a path, or by the name of one shipped inside the package
(``quick`` or ``quick.toml`` for the spec ``sweeps/quick.toml``), so that an installed
wheel can run every shipped file from any folder.  Only regular files are read (not a
folder, a FIFO or a device), at most :data:`MAX_BYTES` of them.
"""

from __future__ import annotations

import os
import stat
import tomllib
from collections.abc import Callable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .text import printable

__all__ = ["MAX_BYTES", "shipped", "resolve", "read_toml", "load_toml", "require_table",
           "reject_unknown", "number", "dumps"]

#: Largest spec or scenario file read (explicit axis lists of a million values fit).
MAX_BYTES = 64 * 2**20

#: The shipped folders inside the package, by what they hold.
_FOLDERS = {"spec": "sweeps", "scenario": "scenarios"}


def shipped(what: str) -> dict[str, Any]:
    """The shipped files of a kind (``"spec"`` or ``"scenario"``): stem -> resource."""
    folder = resources.files("hybrid_inverter") / "data" / _FOLDERS[what]
    return {p.name[:-5]: p for p in folder.iterdir() if p.name.endswith(".toml")}


def resolve(path: str | os.PathLike, what: str) -> Path:
    """``path`` itself when it exists; else the shipped file of that name, if any."""
    p = Path(path)
    if os.path.lexists(p) or os.sep in str(path) or (os.altsep and os.altsep in str(path)):
        return p
    name = p.name[:-5] if p.name.endswith(".toml") else p.name
    files = shipped(what)
    if name in files:
        with resources.as_file(files[name]) as real:
            return Path(real)
    return p


def read_toml(path: str | Path, error: type[Exception], what: str) -> dict[str, Any]:
    """Parse ``path``; a missing, unreadable or malformed file raises ``error`` (one line)."""
    path = Path(path)
    shown = printable(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        names = ", ".join(sorted(shipped(what)))
        raise error(f"{shown}: no such {what} file (shipped {what}s, usable by name: "
                    f"{names})") from None
    except IsADirectoryError:
        raise error(f"{shown}: is a folder, not a {what} file") from None
    except OSError as exc:
        raise error(f"{shown}: cannot read ({exc.strerror})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
            raise error(f"{shown}: is {kind}, not a {what} file")
        if st.st_size > MAX_BYTES:
            raise error(f"{shown}: {st.st_size:,} bytes is too large for a {what} file "
                        f"(at most {MAX_BYTES:,})")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            raw = fh.read(MAX_BYTES + 1)
    except OSError as exc:
        raise error(f"{shown}: cannot read ({exc.strerror})") from None
    finally:
        os.close(fd)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise error(f"{shown}: is not UTF-8 text (a TOML {what} file is)") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{shown}: malformed TOML: {printable(exc)}") from None


def load_toml(path: str | Path, error: type[Exception], what: str,
              parse: Callable[..., Any], **kwargs) -> Any:
    """Read ``path`` (or a shipped file of that name) and ``parse(data, source=path, ...)``;
    errors name the file."""
    path = resolve(path, what)
    data = read_toml(path, error, what)
    try:
        return parse(data, source=str(path), **kwargs)
    except error as exc:
        raise error(f"{printable(path)}: {exc}") from None


def require_table(value: Any, where: str, error: type[Exception]) -> Mapping[str, Any]:
    """``value`` must be a TOML table."""
    if not isinstance(value, Mapping):
        raise error(f"{where} must be a table, got {printable(repr(value), 60)}")
    return value


def reject_unknown(table: Mapping[str, Any], allowed, where: str,
                   error: type[Exception]) -> None:
    """Unknown keys of a table are an error naming them and the allowed ones."""
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise error(f"{where}: unknown key(s) {', '.join(printable(k, 40) for k in unknown)}: "
                    f"allowed are {', '.join(allowed)}")


def number(value: Any, where: str, error: type[Exception]) -> float:
    """A TOML number (integer or float) as a float; a string, a boolean or an integer
    beyond float64 is an error naming ``where``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise error(f"{where} = {printable(repr(value), 60)} must be a number")
    try:
        return float(value)
    except OverflowError:  # TOML integers have no bound in Python's parser
        raise error(f"{where} = {printable(repr(value), 60)} is too large for a "
                    "float64") from None


def _key(name: str) -> str:
    import re

    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else json_string(name)


def json_string(text: str) -> str:
    """``text`` as a TOML basic string (JSON's escapes are TOML's)."""
    import json

    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")  # TOML: no DEL


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json_string(value)
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return repr(float(value))  # shortest round-trip form; inf and nan are TOML's too
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in value.items()) + " }"
    if isinstance(value, list | tuple | np.ndarray):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {type(value).__name__}")


def dumps(data: Mapping[str, Any], header: str = "") -> str:
    """The TOML text of ``data``: top-level tables of values (numbers, strings, lists,
    inline tables) and arrays of tables (a list of tables, as ``[[events]]``), in order.
    ``tomllib.loads(dumps(data)) == data`` for such data."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    for section, table in data.items():
        if isinstance(table, list):
            for entry in table:
                lines += ["", f"[[{_key(section)}]]"]
                lines += [f"{_key(k)} = {_value(v)}" for k, v in entry.items()]
            continue
        lines += ["", f"[{_key(section)}]"]
        lines += [f"{_key(k)} = {_value(v)}" for k, v in table.items()]
    return "\n".join(lines).lstrip("\n") + "\n"
