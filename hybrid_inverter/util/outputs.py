"""Files the tool writes, and only those: nothing else is ever replaced.

Every file a command writes (a trace, a figure, a report) goes through :func:`write_file`:
written to a hidden temporary sibling, renamed into place (so it appears whole or not at
all), and recorded with its SHA-256 in the folder's manifest, ``.hybrid-inverter-outputs.json``.
An existing file is replaced only when that manifest records it *and* its content still has
the recorded checksum.  A file the tool did not write, or one changed since (a figure edited
by hand), is refused with one line naming it; so is a folder where a file should go.

:func:`check_target` does the same checks without writing, so that a command can check all
of its outputs before any work starts.  The manifest is updated under an advisory lock
(``fcntl.flock``), so commands writing into one folder at the same time do not lose records.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path

from .text import printable

__all__ = ["MANIFEST", "OutputError", "check_folder", "check_space", "check_target",
           "owned_files",
           "is_owned", "write_file", "write_text", "forget", "file_sha256"]

MANIFEST = ".hybrid-inverter-outputs.json"
_TAG = "hybrid_inverter outputs"


class OutputError(ValueError):
    """An output location that cannot or must not be written (one-line message)."""


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_folder(folder: str | os.PathLike, what: str = "--out-dir") -> Path:
    """``folder`` is a folder, or can be created: its nearest existing ancestor is a
    folder where a file can be made.  Creates nothing that stays.  Raises OutputError.

    Writability is tried, not inferred from permissions (which say nothing for root, a
    read-only mount or /proc): an anonymous temporary file is made there and dropped.
    """
    import tempfile

    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{what} {printable(folder)}: exists and is not a folder")
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise OutputError(f"{what} {printable(folder)}: {printable(base)} is not a folder")
    try:
        with tempfile.TemporaryFile(dir=base):
            pass
    except OSError as exc:
        raise OutputError(f"{what} {printable(folder)}: cannot write in {printable(base)} "
                          f"({exc.strerror or exc})") from None
    return folder


def check_space(folder: str | os.PathLike, needed: int, what: str = "--out-dir") -> None:
    """Refuse (OutputError) a folder whose file system has less than ``needed`` bytes free
    (checked before a run, so that a full disk is found before the work, not after)."""
    import shutil

    base = _nearest_existing(Path(folder))
    try:
        free = shutil.disk_usage(base).free
    except OSError:
        return  # no figure for this file system: the write itself will tell
    if needed > free:
        raise OutputError(f"{what} {printable(folder)}: the outputs need about "
                          f"{needed / 2**20:,.1f} MiB and only {free / 2**20:,.1f} MiB are free")


def _read_manifest(folder: Path) -> dict[str, dict]:
    try:
        data = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}  # no manifest, or an unreadable one: nothing here is known to be ours
    if not isinstance(data, dict) or data.get("format") != _TAG:
        return {}
    files = data.get("files")
    if not isinstance(files, dict):
        return {}
    # plain names of this folder only: a record can never point elsewhere
    return {k: v for k, v in files.items() if isinstance(k, str) and k not in ("", ".", "..")
            and "/" not in k and (os.altsep is None or os.altsep not in k) and os.sep not in k}


def owned_files(folder: str | os.PathLike) -> dict[str, dict]:
    """The manifest's records of ``folder``: file name -> {"sha256": ...}."""
    return _read_manifest(Path(folder))


def is_owned(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a regular file the tool wrote and nobody changed since."""
    path = Path(path)
    rec = _read_manifest(path.parent).get(path.name)
    if not isinstance(rec, dict) or not path.is_file() or path.is_symlink():
        return False
    try:
        return rec.get("sha256") == file_sha256(path)
    except OSError:
        return False


def check_target(path: str | os.PathLike, what: str = "--out") -> Path:
    """``path`` may be written: it does not exist, or it is a file the tool wrote and nobody
    changed since; and its folder exists or can be created.  Raises OutputError."""
    path = Path(path)
    shown = printable(path)
    if path.is_symlink():
        raise OutputError(f"{what} {shown}: is a symbolic link; give the file's own path")
    if path.exists():
        if path.is_dir():
            raise OutputError(f"{what} {shown}: is a folder, not a file")
        if not path.is_file():
            raise OutputError(f"{what} {shown}: exists and is not a regular file")
        if not is_owned(path):
            raise OutputError(f"{what} {shown}: exists and was not written by hybrid-inverter "
                              "(or was changed since): remove it or choose another name")
    check_folder(path.parent, what=f"{what} {shown}: folder")
    return path


@contextlib.contextmanager
def _locked_manifest(folder: Path) -> Iterator[dict[str, dict]]:
    """The manifest's records, locked; changes to the yielded dict are written back."""
    fd = os.open(folder / MANIFEST, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0),
                 0o644)
    try:
        try:
            import fcntl

            fcntl.flock(fd, fcntl.LOCK_EX)
        except ImportError:  # pragma: no cover - not POSIX: no lock
            pass
        files = _read_manifest(folder)
        yield files
        text = json.dumps({"format": _TAG, "files": files}, indent=1, sort_keys=True)
        os.lseek(fd, 0, os.SEEK_SET)
        os.ftruncate(fd, 0)
        os.write(fd, text.encode("utf-8"))
        os.fsync(fd)
    finally:
        os.close(fd)


def write_file(path: str | os.PathLike, write: Callable[[Path], None],
               what: str = "--out") -> Path:
    """Write ``path`` through ``write(tmp_path)``, atomically, and record it as the tool's.

    ``write`` gets a temporary path in the same folder with the same suffix (so libraries
    that pick a format from it pick the right one).  Raises OutputError where
    :func:`check_target` does; nothing is left behind when ``write`` fails.
    """
    path = check_target(path, what)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.partial{path.suffix}")
    try:
        write(tmp)
        digest = file_sha256(tmp)
        with _locked_manifest(path.parent) as files:
            if path.exists() and not is_owned(path):  # appeared while we were writing
                raise OutputError(f"{what} {printable(path)}: was created by someone else "
                                  "while hybrid-inverter was writing it: left untouched")
            os.replace(tmp, path)
            files[path.name] = {"sha256": digest}
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
    return path


def write_text(path: str | os.PathLike, text: str, what: str = "--out") -> Path:
    """:func:`write_file` for a text file (UTF-8)."""
    return write_file(path, lambda p: p.write_text(text, encoding="utf-8"), what)


def forget(folder: str | os.PathLike, names: list[str]) -> None:
    """Drop manifest records (the files themselves were removed by the caller)."""
    folder = Path(folder)
    if not (folder / MANIFEST).exists():
        return
    with _locked_manifest(folder) as files:
        for name in names:
            files.pop(name, None)
