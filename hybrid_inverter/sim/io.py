"""Writing traces: NetCDF (``.nc``, via xarray and h5netcdf) or CSV (``.csv``)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..util import jsonio, outputs
from ..util.text import printable

__all__ = ["TRACE_SUFFIXES", "check_trace_path", "write_trace", "csv_columns"]

TRACE_SUFFIXES = (".nc", ".csv")


def check_trace_path(path: str | os.PathLike, what: str = "--out") -> Path:
    """Validate a trace path before any work is done; raise ValueError (one line).

    The suffix must be .nc or .csv, and the file must be one the tool may write (new, or
    one it wrote itself: :func:`hybrid_inverter.util.outputs.check_target`).
    """
    path = Path(path)
    if path.suffix.lower() not in TRACE_SUFFIXES:
        raise ValueError(
            f"{what} {printable(path)}: the trace file must end in .nc (NetCDF) or .csv, not "
            f"{printable(repr(path.suffix or 'nothing'), 40)}"
        )
    return outputs.check_target(path, what)


def write_trace(ds, path: str | os.PathLike, what: str = "--out") -> Path:
    """Write a single-system trace dataset; the file appears whole or not at all."""
    path = check_trace_path(path, what)
    if path.suffix.lower() == ".nc":
        # encoded in memory first where xarray can (2025 and later): a full disk is then a
        # plain OSError of one write, not HDF5 failing inside an open file (which can crash
        # the interpreter when it later closes that file)
        try:
            data = ds.to_netcdf(engine="h5netcdf")
        except (TypeError, ValueError, NotImplementedError):
            data = None
        if data is not None:
            return outputs.write_file(path, lambda tmp: tmp.write_bytes(data), what)
        return outputs.write_file(path, lambda tmp: ds.to_netcdf(tmp, engine="h5netcdf"), what)
    return outputs.write_file(path, lambda tmp: _write_csv(ds, tmp), what)


def csv_columns(ds) -> list[str]:
    """The columns of a trace's CSV: ``t``, the sample index ``k``, then every variable
    over time (the NetCDF's: droop, parallel inverters, the load's state), in its order."""
    first = [c for c in ("t", "k") if c in ds.variables]
    return first + [name for name, var in ds.data_vars.items()
                    if var.dims == ("t",) and name not in first]


def _write_csv(ds, path: Path) -> None:
    """A CSV trace: ``#`` lines first (every attribute as ``# name = JSON value``, then
    ``# units:`` and the columns' units), then the header and a row per sample (17
    significant digits: float64 exactly)."""

    if "system" in ds.dims:
        raise ValueError("CSV traces hold one system; use .nc for a batch")
    names = csv_columns(ds)
    cols = [np.asarray(ds[c].values, dtype=np.float64) for c in names]
    with open(path, "w", encoding="utf-8") as fh:
        for key, value in ds.attrs.items():
            value = value.item() if isinstance(value, np.generic) else value
            fh.write(f"# {key} = {jsonio.dumps(value)}\n")
        fh.write("# units: " + ",".join(str(ds[c].attrs.get("units", "1")) for c in names)
                 + "\n")
        fh.write(",".join(names) + "\n")
        np.savetxt(fh, np.column_stack(cols), delimiter=",", fmt="%.17g")
