"""The on-disk result set of one sweep: identity, one writer at a time, self-verifying chunks.

A store is a folder ``DIR`` that holds

* ``hybrid_inverter_store.json``: the store's identity (format, a random ``store_id``, the
  version that made it), written *first*, before anything else;
* ``results.zarr/``: a zarr v3 group, one array per metric and one per axis (the same
  ``store_id`` in its attributes, with the spec, the engine and the versions);
* ``chunks_done/N.json``: the completion record of chunk N, written *after* its data: the
  SHA-256 of every variable's region of that chunk, as read back from disk;
* ``.hybrid-inverter.lock``: the advisory lock (``fcntl.flock``) of the one process
  writing the store;
* ``.hybrid-inverter-outputs.json``: records of the figures ``plot`` wrote here
  (:mod:`hybrid_inverter.util.outputs`).

Nothing is trusted because a marker says so.  :meth:`SweepStore.verify` reads every chunk
that has a record and compares its checksums; a chunk whose data is missing, truncated or
changed counts as not done and is computed again.  The axes' coordinates are compared with
the spec and rewritten from it where they differ.  Metadata that cannot be read is an error
that names the file.

A folder is replaced (``--overwrite``) only when it is a store, or empty, and then only the
entries listed above are removed; anything else in it (a file the tool did not write) makes
the overwrite a refusal that names it.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import json
import os
import re
import shutil
import socket
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._version import __version__
from ..model.params import PARAMETERS, axis_parameter
from ..sim import cf
from ..util import jsonio, outputs
from ..util.text import printable
from .spec import SweepSpec
from .variables import variables_of

__all__ = ["SweepError", "StoreBusy", "SweepStore", "Verification", "MARKER", "digest"]

MARKER = "hybrid_inverter_store.json"
ZARR = "results.zarr"
RECORDS = "chunks_done"
LOCK = ".hybrid-inverter.lock"
FORMAT = "hybrid_inverter sweep store"
FORMAT_VERSION = 7  # 3: thd, theory_status, the load types and law variants; 4: verdict,
#   previous_error, fundamental_error and the verdict's thresholds; 5: error_decay_rate;
#   6: predicted_offset (and predicted_margin, predicted_stable with a model mismatch);
#   7: thd and fundamental_error by a least-squares fit (no leakage floor), dc_error
#: Entries of a store folder that the tool owns (besides the figures it recorded).
_OWN = (MARKER, ZARR, RECORDS, LOCK, outputs.MANIFEST)
#: A temporary file of the tool's left by a killed process: the identity being replaced, or
#: :func:`hybrid_inverter.util.outputs.write_file`'s ``.STEM.PID.partialSUFFIX`` (then only for a
#: file the manifest records, see :meth:`SweepStore._is_partial`).
_MARKER_TMP = re.compile(r"^\." + re.escape(MARKER) + r"\.\d+\.tmp$")
_PARTIAL = re.compile(r"^\.(?P<stem>.+)\.\d+\.partial(?P<suffix>\.[A-Za-z0-9]+)?$")
CERTIFICATES_RECORD = "certificates.json"


class SweepError(ValueError):
    """A sweep or store that cannot be used as asked (one-line message)."""


class StoreBusy(SweepError):
    """Another process holds the store's lock."""


def digest(values: np.ndarray) -> str:
    """SHA-256 of an array's dtype, shape and bytes (hex)."""
    a = np.ascontiguousarray(values)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


@dataclass
class Verification:
    """What :meth:`SweepStore.verify` found."""

    n_chunks: int
    good: set[int] = field(default_factory=set)
    bad: dict[int, str] = field(default_factory=dict)  # chunk -> why (recorded, not intact)
    coordinates_rewritten: list[str] = field(default_factory=list)
    certificates: str | None = None  # None: none stored; "ok"; or what is wrong


def _atomic_json(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(jsonio.dumps(data, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)


class SweepStore:
    """The on-disk result set of one sweep (see the module's docstring for the layout)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.zarr_path = self.path / ZARR
        self.marker_path = self.path / MARKER
        self.records_path = self.path / RECORDS
        self.shown = printable(self.path)

    # -- what the folder is -------------------------------------------------------------
    def kind(self) -> str:
        """``missing``, ``not-folder``, ``empty``, ``store``, ``legacy`` (a store of
        hybrid_inverter < 0.2, without identity or checksums) or ``foreign``."""
        if not os.path.lexists(self.path):
            return "missing"
        if self.path.is_symlink() or not self.path.is_dir():
            return "not-folder"
        if self.marker_path.is_file():
            return "store"
        if self._legacy():
            return "legacy"
        if all(p.name in (LOCK, outputs.MANIFEST) for p in self.path.iterdir()):
            return "empty"  # nothing in it but what a run that wrote nothing left behind
        return "foreign"

    def _legacy(self) -> bool:
        try:
            meta = json.loads((self.zarr_path / "zarr.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return False
        attrs = meta.get("attributes", {}) if isinstance(meta, dict) else {}
        return (isinstance(attrs, dict) and "spec" in attrs
                and "hybrid_inverter" in str(attrs.get("versions", "")))

    def foreign_entries(self, limit: int | None = None) -> list[str]:
        """Names in the folder the tool did not write (or that changed since it did)."""
        owned = outputs.owned_files(self.path)
        out = []
        for p in sorted(self.path.iterdir()):
            if p.name in _OWN or self._is_partial(p.name, owned):
                continue
            if p.name in owned and outputs.is_owned(p):
                continue
            out.append(p.name)
            if limit is not None and len(out) >= limit:
                break
        return out

    @staticmethod
    def _is_partial(name: str, owned) -> bool:
        """A temporary file the tool left (killed mid-write), by the tool's own names."""
        if _MARKER_TMP.match(name):
            return True
        m = _PARTIAL.match(name)
        return bool(m) and f"{m['stem']}{m['suffix'] or ''}" in owned

    def check_usable(self, replacing: bool = True, what: str = "--out") -> None:
        """Refuse (SweepError) a folder that is not missing, empty or a store; and, when
        ``replacing``, a store that holds anything the tool did not write."""
        kind = self.kind()
        if kind == "not-folder":
            raise SweepError(f"{what} {self.shown}: exists and is not a folder: choose another "
                             f"{what}")
        here = Path.cwd().resolve()
        if self.path.resolve() in (here, *here.parents):
            raise SweepError(f"{what} {self.shown}: is the current folder or one of its "
                             f"parents: a sweep store is a folder of its own; choose another "
                             f"{what}")
        if kind == "missing":  # it will be created: try where (an OutputError otherwise)
            outputs.check_folder(self.path, what)
        if kind == "foreign" or (replacing and kind in ("store", "legacy")):
            foreign = self.foreign_entries(limit=4)
            if kind == "foreign" and not foreign:  # only names a store has, but no store
                foreign = sorted(p.name for p in self.path.iterdir())[:4]
            if foreign:
                names = ", ".join(printable(n, 60) for n in foreign[:3]) + (
                    ", ..." if len(foreign) > 3 else "")
                what_is = ("is not a sweep store" if kind == "foreign"
                           else "holds files hybrid-inverter did not write")
                raise SweepError(f"{what} {self.shown}: {what_is} ({names}): it is never "
                                 f"replaced or deleted; choose another {what}")

    # -- identity -----------------------------------------------------------------------
    def identity(self) -> dict[str, Any]:
        """The marker's content. Raises SweepError naming the file when it is corrupt."""
        try:
            data = json.loads(self.marker_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise SweepError(f"{self.shown} is not a sweep store (no {MARKER} in it)") from None
        except (OSError, ValueError) as exc:
            raise SweepError(f"{printable(self.marker_path)}: unreadable ({printable(exc, 80)})"
                             ": the store cannot be trusted; start again with --overwrite"
                             ) from None
        if (not isinstance(data, dict) or data.get("format") != FORMAT
                or not isinstance(data.get("store_id"), str)):
            raise SweepError(f"{printable(self.marker_path)}: not a {FORMAT} marker: start "
                             "again with --overwrite")
        if data.get("format_version") != FORMAT_VERSION:
            raise SweepError(f"{self.shown}: store format {data.get('format_version')!r}, this "
                             f"version reads format {FORMAT_VERSION}: start again with "
                             "--overwrite")
        return data

    # -- one writer at a time -------------------------------------------------------------
    @contextlib.contextmanager
    def lock(self, shared: bool = False) -> Iterator[None]:
        """Hold the store's advisory lock (exclusive to write, shared to read).

        Raises StoreBusy when another process holds it.  The kernel releases it when the
        holder exits, however it exits (a killed sweep never leaves a stale lock).
        """
        import fcntl

        self.path.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path / LOCK, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0),
                     0o644)
        try:
            try:
                fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip()
                raise StoreBusy(f"{self.shown} is in use by another hybrid-inverter process"
                                f"{' (' + printable(holder, 120) + ')' if holder else ''}: "
                                "wait for it to finish, or stop it, then run again") from None
            if not shared:
                now = datetime.datetime.now().isoformat(timespec="seconds")
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()} since {now}\n"
                          .encode(), 0)
            yield
        finally:
            os.close(fd)

    def holder(self) -> str | None:
        """Who holds the lock now (its pid line), or None; creates nothing."""
        import fcntl

        try:
            fd = os.open(self.path / LOCK, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        except OSError:
            return None
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "unknown"
            return None
        finally:
            os.close(fd)

    def check_usable_or_busy(self, replacing: bool, what: str = "--out") -> None:
        """:meth:`check_usable`, but a folder another process is changing right now (mid
        creation or removal) is reported as busy (StoreBusy), not as something else."""
        try:
            self.check_usable(replacing, what)
        except SweepError:
            holder = self.holder() if self.path.is_dir() else None
            if holder is not None:
                raise StoreBusy(f"{self.shown} is in use by another hybrid-inverter process "
                                f"({printable(holder, 120)}): wait for it to finish, or stop "
                                "it, then run again") from None
            raise

    # -- creation and removal (the caller holds the lock) -----------------------------------
    def clear(self) -> None:
        """Remove the store's own entries (never anything else: refused if there is)."""
        self.check_usable(replacing=True)
        # the records first, the identity last: killed half-way, what is left is a store
        # with no records, which is never trusted and is made again on the next run
        for name in (RECORDS, ZARR):
            p = self.path / name
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            elif os.path.lexists(p):
                p.unlink()
        owned = outputs.owned_files(self.path)
        removed = []
        for name in owned:
            p = self.path / name
            if outputs.is_owned(p):
                p.unlink()
                removed.append(name)
        for p in self.path.iterdir():
            if p.name != MARKER and self._is_partial(p.name, owned) and p.is_file():
                p.unlink()
        outputs.forget(self.path, removed)
        with contextlib.suppress(FileNotFoundError):
            self.marker_path.unlink()

    def create(self, spec, chunk: tuple[int, ...], engine: str, spec_text: str = "") -> None:
        """A new, empty store for ``spec`` (the marker first, then the zarr group)."""
        import jax
        import zarr


        store_id = uuid.uuid4().hex
        self.path.mkdir(parents=True, exist_ok=True)
        _atomic_json(self.marker_path, {
            "format": FORMAT, "format_version": FORMAT_VERSION, "store_id": store_id,
            "created": datetime.datetime.now().isoformat(timespec="seconds"),
            "hybrid_inverter": __version__})
        group = zarr.open_group(str(self.zarr_path), mode="w", zarr_format=3)
        dims = list(spec.axes)
        for name, values in spec.axes.items():
            info = PARAMETERS[axis_parameter(name)]  # "events.I.R" describes R after event I
            long_name = info.description + (
                f" after event {name.split('.')[1]}" if name.startswith("events.") else "")
            attributes = {"units": info.unit, "long_name": long_name}
            if info.choices is not None:  # the index of a name: say which is which
                attributes["choices"] = list(info.choices)
            arr = group.create_array(name, shape=values.shape, chunks=values.shape, dtype="f8",
                                     dimension_names=[name], attributes=attributes)
            arr[:] = values
        for name, (dtype, fill, units, desc) in variables_of(spec).items():
            group.create_array(name, shape=spec.shape, chunks=chunk, dtype=dtype,
                               fill_value=fill, dimension_names=dims,
                               attributes={"units": units, "long_name": desc,
                                           **cf.flag_attributes(name)})
        self.records_path.mkdir(exist_ok=True)
        # last: a group with these attributes is a store whose creation completed
        group.update_attributes({
            **cf.global_attributes(f"hybrid_inverter sweep: {spec.name or spec.source}"),
            "store_id": store_id,
            "spec": spec.canonical_json(),
            "spec_toml": spec_text,
            "spec_source": spec.source,
            "versions": jsonio.dumps(_versions()),
            "engine": engine,
            "device_count": jax.local_device_count(),
            "devices": str(jax.devices()[0].platform),
            "chunk_shape": jsonio.dumps(list(chunk)),
            "tracked_below": spec.tracked_below,
            "fixed": jsonio.dumps(spec.fixed),
        })
        self.consolidate()

    # -- metadata -------------------------------------------------------------------------
    def group(self, mode: str = "r"):
        """The zarr group, its metadata checked. Raises SweepError naming a bad file."""
        import zarr

        meta = self.zarr_path / "zarr.json"
        if not meta.is_file():
            raise SweepError(f"{printable(meta)}: missing: the store's metadata is gone; start "
                             "again with --overwrite")
        try:
            # the tool reads every array's own metadata, never the consolidated copy (a
            # missing or damaged file must be seen)
            group = zarr.open_group(str(self.zarr_path), mode=mode, use_consolidated=False)
            attrs = dict(group.attrs)
        except Exception as exc:  # noqa: BLE001 - zarr raises many kinds on bad metadata
            raise SweepError(f"{printable(meta)}: corrupt metadata ({printable(exc, 80)}): "
                             "start again with --overwrite") from None
        if any(key not in attrs for key in ("spec", "chunk_shape", "engine")):
            raise SweepError(f"{printable(meta)}: not a sweep's metadata (no spec): start "
                             "again with --overwrite")
        return group

    def array(self, group, name: str):
        """One array of the group, its metadata checked."""
        meta = self.zarr_path / name / "zarr.json"
        try:
            return group[name]
        except Exception as exc:  # noqa: BLE001
            why = "missing" if not meta.exists() else f"corrupt ({printable(exc, 80)})"
            raise SweepError(f"{printable(meta)}: {why}: the store cannot be repaired in "
                             "place; start again with --overwrite") from None

    def spec(self):
        """The spec the store was made from (SweepSpec)."""

        attrs = self.group().attrs
        return SweepSpec.from_canonical(attrs["spec"], source=attrs.get("spec_source", ""))

    def set_attrs(self, **attrs) -> None:
        self.group("r+").update_attributes(attrs)
        self.consolidate()

    def consolidate(self) -> None:
        """Consolidate the metadata (every array's and the group's, in the group's
        ``zarr.json``), so that ``xr.open_zarr`` reads it in one go without a warning; done
        after every change of metadata (chunks of data do not change it)."""
        import warnings

        import zarr

        with warnings.catch_warnings():  # zarr: "not part of the Zarr format 3 spec (yet)"
            warnings.filterwarnings("ignore", message="Consolidated metadata",
                                    category=UserWarning)
            zarr.consolidate_metadata(str(self.zarr_path))

    # -- chunks -----------------------------------------------------------------------------
    def recorded(self) -> set[int]:
        """Chunks with a completion record file (unverified: see :meth:`verify`)."""
        d = self.records_path
        if not d.is_dir():
            return set()
        return {int(p.name[:-5]) for p in d.iterdir()
                if p.name.endswith(".json") and p.name[:-5].isdigit()}

    def write_chunk(self, index: int, region: tuple[slice, ...],
                    values: dict[str, np.ndarray]) -> None:
        """Write a chunk's values, read them back, then record their checksums."""
        import zarr

        group = self.group("r+")
        # every chunk is written, even one equal to the fill value (all NaN, say): its bytes
        # then read back exactly as computed, and a missing chunk file is always damage
        with zarr.config.set({"array.write_empty_chunks": True}):
            for name, v in values.items():
                self.array(group, name)[region] = v
        checksums = {}
        for name, v in values.items():
            back = np.asarray(self.array(group, name)[region])
            checksums[name] = digest(back)
            if back.shape != v.shape or checksums[name] != digest(np.asarray(v, back.dtype)):
                raise SweepError(f"{self.shown}: chunk {index} of {name} did not read back as "
                                 "written (a disk or file-system fault): not recorded")
        store_id = self.identity()["store_id"]
        self.records_path.mkdir(exist_ok=True)  # a store whose records folder was removed
        _atomic_json(self.records_path / f"{index}.json", {
            "chunk": index, "store_id": store_id,
            "region": [[r.start, r.stop] for r in region], "checksums": checksums})

    def _check_record(self, group, index: int, region, names) -> str | None:
        """Why chunk ``index``'s record does not vouch for its data (None: it does)."""
        path = self.records_path / f"{index}.json"
        try:
            rec = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return "its completion record is unreadable"
        if (not isinstance(rec, dict) or rec.get("chunk") != index
                or rec.get("store_id") != self._store_id
                or rec.get("region") != [[r.start, r.stop] for r in region]
                or not isinstance(rec.get("checksums"), dict)):
            return "its completion record is not this store's"
        for name in names:
            want = rec["checksums"].get(name)
            if want is None:
                return f"{name} has no checksum"
            try:
                got = digest(np.asarray(self.array(group, name)[region]))
            except SweepError:
                raise
            except Exception as exc:  # noqa: BLE001 - a truncated or garbled chunk file
                return f"{name} is unreadable ({printable(exc, 60)})"
            if got != want:
                return f"{name} differs from its checksum (missing or changed)"
        return None

    def verify(self, chunks, variables) -> Verification:
        """Check every recorded chunk, the coordinates and the certificates.

        ``chunks`` are the sweep's chunks (objects with ``index`` and ``region``),
        ``variables`` the names every chunk must hold.  Coordinates that differ from the
        spec are rewritten (they are the spec's values); nothing else is changed.
        """
        ident = self.identity()
        self._store_id = ident["store_id"]
        group = self.group()
        if group.attrs.get("store_id") != self._store_id:
            raise SweepError(f"{printable(self.zarr_path)}: belongs to another store than "
                             f"{MARKER} says: start again with --overwrite")
        result = Verification(n_chunks=len(chunks))
        spec = self.spec()
        for name, values in spec.axes.items():
            arr = self.array(group, name)
            try:
                ok = np.array_equal(np.asarray(arr[:]), values)
            except Exception:  # noqa: BLE001 - unreadable coordinate chunk
                ok = False
            if not ok:
                self.array(self.group("r+"), name)[:] = values
                result.coordinates_rewritten.append(name)
        for name in variables:
            self.array(group, name)  # metadata of every variable, before any chunk
        recorded = self.recorded()
        for ch in chunks:
            if ch.index not in recorded:
                continue
            why = self._check_record(group, ch.index, ch.region, variables)
            if why is None:
                result.good.add(ch.index)
            else:
                result.bad[ch.index] = why
        result.certificates = self._check_certificates(group)
        return result

    def drop_records(self, indices) -> None:
        """Forget chunks found damaged (their records are the tool's own)."""
        for i in indices:
            with contextlib.suppress(FileNotFoundError):
                (self.records_path / f"{i}.json").unlink()

    # -- certificate maps ---------------------------------------------------------------------
    def record_certificates(self, names) -> None:
        group = self.group()
        _atomic_json(self.records_path / CERTIFICATES_RECORD, {
            "store_id": self.identity()["store_id"],
            "checksums": {n: digest(np.asarray(self.array(group, n)[...])) for n in names}})

    def _check_certificates(self, group) -> str | None:
        path = self.records_path / CERTIFICATES_RECORD
        if not path.exists():
            return None
        try:
            rec = json.loads(path.read_text(encoding="utf-8"))
            for name, want in rec["checksums"].items():
                if digest(np.asarray(self.array(group, name)[...])) != want:
                    return f"{name} differs from its checksum"
        except SweepError as exc:
            return str(exc)
        except Exception as exc:  # noqa: BLE001
            return f"unreadable ({printable(exc, 60)})"
        return "ok"

    # -- reading ----------------------------------------------------------------------------
    def load(self, names: list[str]):
        """Some variables, read straight into memory with zarr (an ``xarray.Dataset``)."""
        import xarray as xr

        group = self.group()
        dims = [name for name, _ in json.loads(group.attrs["spec"])["axes"]]
        try:
            coords = {d: self.array(group, d)[:] for d in dims}
            data = {n: (dims, self.array(group, n)[...]) for n in names}
        except SweepError:
            raise
        except Exception as exc:  # noqa: BLE001 - a damaged chunk file
            raise SweepError(f"{self.shown}: a chunk cannot be read ({printable(exc, 80)}): "
                             f"run 'hybrid-inverter sweep --verify {self.shown}'") from None
        return xr.Dataset(data, coords=coords)

    def load_all(self):
        """Every variable and the attributes (an ``xarray.Dataset`` in memory)."""
        group = self.group()
        dims = [name for name, _ in json.loads(group.attrs["spec"])["axes"]]
        names = [n for n in group.array_keys() if n not in dims]
        ds = self.load(names)
        for n in names:
            ds[n].attrs.update(dict(self.array(group, n).attrs))
        for d in dims:
            ds[d].attrs.update(dict(self.array(group, d).attrs))
        ds.attrs.update(dict(group.attrs))
        return ds


def _versions() -> dict[str, str]:
    import sys

    import jax
    import numpy
    import xarray
    import zarr


    v = {"hybrid_inverter": __version__, "jax": jax.__version__, "numpy": numpy.__version__,
         "xarray": xarray.__version__, "zarr": zarr.__version__,
         "python": sys.version.split()[0]}
    try:
        import numba

        v["numba"] = numba.__version__
    except ImportError:  # pragma: no cover
        pass
    return v
