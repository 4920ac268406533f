"""Reading the project's TOML files (sweep specs, scenarios) with one-line errors."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any


def read_toml(path: str | Path, error: type[Exception], what: str) -> dict[str, Any]:
    """Parse ``path``; a missing, unreadable or malformed file raises ``error`` (one line)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{path}: no such {what} file") from None
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: malformed TOML: {exc}") from None


def load_toml(path: str | Path, error: type[Exception], what: str,
              parse: Callable[..., Any], **kwargs) -> Any:
    """Read ``path`` and ``parse(data, source=path, **kwargs)``; errors name the file."""
    path = Path(path)
    data = read_toml(path, error, what)
    try:
        return parse(data, source=str(path), **kwargs)
    except error as exc:
        raise error(f"{path}: {exc}") from None
