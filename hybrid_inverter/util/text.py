"""Text read from files, made safe to echo to a terminal."""

from __future__ import annotations

#: Longest piece of file-derived text echoed in one message.
MAX_ECHO = 200


def printable(text: object, limit: int = MAX_ECHO) -> str:
    """``text`` with control characters escaped (no terminal escapes) and cut to ``limit``.

    A spec's name, a key from a TOML file or an attribute of a store may hold anything,
    ANSI escape sequences included; they are shown as ``\\x1b`` and the like, never sent.
    """
    s = str(text)
    out = []
    for ch in s:
        if ch.isprintable() or ch == " ":
            out.append(ch)
        else:
            out.append(ch.encode("unicode_escape").decode("ascii"))
    s = "".join(out)
    return s if len(s) <= limit else s[: limit - 3] + "..."
