"""Reading a sweep store with plain xarray and plotting it your own way.

    python examples/read_store.py [STORE] [OUT_DIR]

STORE is any store ``hybrid-inverter sweep`` wrote (default: it runs the shipped "quick"
spec, shortened, into runs/example_quick first).  The store is zarr v3 with consolidated
metadata and CF attributes: ``xr.open_zarr`` reads it lazily, coded variables carry
``flag_values`` / ``flag_meanings``.  Here: the share of tracked points per frequency and
the error against the theorem's margin, in a figure of your own, and a CSV table.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402


def main(store: Path, out: Path) -> None:
    if not (store / "results.zarr").exists():
        subprocess.run([sys.executable, "-m", "hybrid_inverter", "sweep", "quick", "--out",
                        str(store), "--fixed", "t_end=0.1", "--fixed", "start=reference",
                        "-q"], check=True)
    ds = xr.open_zarr(store / "results.zarr")
    print(ds.attrs["title"], "|", ds.attrs["source"], "|", ds.attrs["history"])
    meanings = dict(zip(ds["status"].attrs["flag_values"],
                        ds["status"].attrs["flag_meanings"].split(), strict=True))
    codes, counts = np.unique(ds["status"].values, return_counts=True)
    print("status:", ", ".join(f"{meanings[int(c)]} {n}" for c, n in zip(codes, counts,
                                                                           strict=True)))
    dims = list(ds["tracking_error"].dims)
    share = ds["tracked"].astype(float).mean([d for d in dims if d != dims[-1]])
    out.mkdir(parents=True, exist_ok=True)
    fig, (a, b) = plt.subplots(1, 2, figsize=(7.0, 2.8), layout="constrained")
    a.plot(share[dims[-1]].values, 100 * share.values, marker="o")
    a.set_xlabel(f"{dims[-1]} ({ds[dims[-1]].attrs.get('units', '')})")
    a.set_ylabel("tracked (%)")
    margin = ds["predicted_margin"].values.ravel()
    err = ds["tracking_error"].values.ravel()
    b.loglog(margin, np.maximum(err, 1e-3), ".", ms=4)
    b.axvline(1.0, color="k", ls=":", lw=1)
    b.set_xlabel(r"$V_m\,\|\Gamma\|$")
    b.set_ylabel("tracking error (V)")
    fig.savefig(out / "read_store.png", dpi=150)
    ds[["tracking_error", "predicted_margin", "tracked"]].to_dataframe().to_csv(
        out / "read_store.csv")
    print(f"wrote {out / 'read_store.png'} and {out / 'read_store.csv'}")


if __name__ == "__main__":
    args = sys.argv[1:]
    main(Path(args[0]) if args else Path("runs/example_quick"),
         Path(args[1]) if len(args) > 1 else Path("runs/example_read"))
