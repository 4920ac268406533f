"""Writing traces: NetCDF (``.nc``, via xarray and h5netcdf) or CSV (``.csv``)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["TRACE_SUFFIXES", "check_trace_path", "write_trace"]

TRACE_SUFFIXES = (".nc", ".csv")
_CSV_COLUMNS = ("t", "v_C", "i_L", "v_C_ref", "i_L_ref", "u")


def check_trace_path(path: str | os.PathLike) -> Path:
    """Validate a trace path before any work is done; raise ValueError (one line)."""
    path = Path(path)
    if path.suffix.lower() not in TRACE_SUFFIXES:
        raise ValueError(
            f"--out {path}: the trace file must end in .nc (NetCDF) or .csv, not "
            f"{path.suffix or 'nothing'!r}"
        )
    if path.parent and not path.parent.exists():
        raise ValueError(f"--out {path}: folder {str(path.parent)!r} does not exist")
    return path


def write_trace(ds, path: str | os.PathLike) -> Path:
    """Write a single-system trace dataset; the file appears whole or not at all."""
    path = check_trace_path(path)
    tmp = path.with_name(path.name + ".partial")
    if path.suffix.lower() == ".nc":
        ds.to_netcdf(tmp, engine="h5netcdf")
    else:
        _write_csv(ds, tmp)
    os.replace(tmp, path)
    return path


def _write_csv(ds, path: Path) -> None:
    if "system" in ds.dims:
        raise ValueError("CSV traces hold one system; use .nc for a batch")
    cols = [np.asarray(ds[c].values, dtype=np.float64) for c in _CSV_COLUMNS]
    with open(path, "w", encoding="utf-8") as fh:
        for key, value in ds.attrs.items():
            fh.write(f"# {key} = {value!r}\n")
        fh.write(",".join(_CSV_COLUMNS) + "\n")
        np.savetxt(fh, np.column_stack(cols), delimiter=",", fmt="%.17g")
