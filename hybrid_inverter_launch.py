"""The console script ``hybrid-inverter``: the command line of :mod:`hybrid_inverter.cli`,
with ``--help`` and ``--version`` answered without importing the package.

Importing :mod:`hybrid_inverter` takes a second or more (NumPy, the models, the engines);
``--help`` should take a fraction of that.  So this module, outside the package, answers
the help's forms (no arguments, ``-h`` / ``--help``, ``COMMAND -h`` / ``COMMAND --help``,
``--version``) from what the real command line printed the first time it was asked the
same: a cache entry keyed on everything that output can depend on (the arguments, the
terminal's width, the Python version, and the text of every file of the installed
package, hashed at each call: an edit or an upgrade of any of them misses the cache and
the real parser answers again).  Anything else, and every miss, runs
:func:`hybrid_inverter.cli.main` itself.

The cache lives in ``$HYBRID_INVERTER_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/
hybrid_inverter`` (``~/.cache/hybrid_inverter``), in ``help/`` (an absolute path only:
never the current folder); it holds only what this module wrote there.  Where there is no
such place, or it cannot be written, every call runs the real command line.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import shutil
import sys
from importlib.util import find_spec
from pathlib import Path

__all__ = ["main", "asks_help", "help_key", "cache_dir"]

HELP = ("-h", "--help")


def asks_help(argv: list[str]) -> bool:
    """Whether ``argv`` is one of the help's forms (answered from the cache)."""
    if argv in ([], ["--version"]) or (len(argv) == 1 and argv[0] in HELP):
        return True
    return (len(argv) == 2 and argv[1] in HELP and bool(argv[0])
            and not argv[0].startswith("-"))


def package_dir() -> Path | None:
    """The installed package's folder, found without importing it."""
    spec = find_spec("hybrid_inverter")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0])


def help_key(argv: list[str], package: Path) -> str:
    """The cache key of ``argv``'s output: the arguments, what the help's layout reads
    (the terminal's width, colour settings, whether standard output is a terminal), the
    Python version and every file of ``package`` (its path and its bytes)."""
    h = hashlib.sha256()
    columns = shutil.get_terminal_size((100, 24)).columns
    isatty = sys.stdout.isatty() if hasattr(sys.stdout, "isatty") else False
    env = [os.environ.get(k, "") for k in ("PYTHON_COLORS", "NO_COLOR", "FORCE_COLOR")]
    h.update(json.dumps([argv, columns, isatty, env, sys.version]).encode())
    for path in sorted(p for p in package.rglob("*")
                       if p.is_file() and "__pycache__" not in p.parts):
        h.update(str(path.relative_to(package)).encode() + b"\0")
        h.update(path.read_bytes() + b"\0")
    return h.hexdigest()


def cache_dir() -> Path | None:
    """Where the help's answers are kept (see the module's docstring); None where there is
    no such place (no home folder: nothing is written into the current one)."""
    base = os.environ.get("HYBRID_INVERTER_CACHE_DIR")
    if not base:
        xdg = os.environ.get("XDG_CACHE_HOME")
        if not xdg:
            home = os.path.expanduser("~")
            if home.startswith("~"):
                return None
            xdg = os.path.join(home, ".cache")
        base = os.path.join(xdg, "hybrid_inverter")
    if not os.path.isabs(base):
        return None
    return Path(base) / "help"


def _cached(path: Path) -> dict | None:
    try:
        entry = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(entry, dict) or not {"code", "stdout", "stderr"} <= set(entry):
        return None
    return entry


def _store(path: Path, entry: dict) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(entry), encoding="utf-8")
        os.replace(tmp, path)
    except OSError:  # nowhere writable: the next call asks the real command line again
        pass


def _run(argv: list[str]) -> dict:
    """What :func:`hybrid_inverter.cli.main` prints and returns for ``argv``."""
    from hybrid_inverter.cli import main as cli_main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli_main(argv)
        except SystemExit as exc:  # argparse's --help and --version exit
            code = exc.code
    code = 0 if code is None else code if isinstance(code, int) else 1
    return {"code": code, "stdout": out.getvalue(), "stderr": err.getvalue()}


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    package = package_dir() if asks_help(argv) else None
    folder = cache_dir() if package is not None else None
    if folder is None:
        from hybrid_inverter.cli import main as cli_main

        return cli_main(argv)
    path = folder / f"{help_key(argv, package)}.json"
    entry = _cached(path)
    if entry is None:
        entry = _run(argv)
        _store(path, entry)
    sys.stdout.write(entry["stdout"])
    sys.stderr.write(entry["stderr"])
    sys.stdout.flush()
    return int(entry["code"])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
