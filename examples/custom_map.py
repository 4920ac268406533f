"""A custom stability map: R x V_m around Table I, stored, checked and drawn.

    python examples/custom_map.py [OUT_DIR]      # default runs/example_map, about 10 s

The grid is a spec built in Python (the same document a TOML spec file holds), run into a
resumable store (run it again: nothing is computed twice), then drawn with the tool's
heatmap and the theorem's boundary.  Start from here for a map of your own: change the
axes, the fixed values, the horizon.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from hybrid_inverter.plot import plot_sweep, save_figure
from hybrid_inverter.sweeps.spec import parse_spec
from hybrid_inverter.sweeps.sweep import open_sweep, run_sweep


def main(out: Path) -> None:
    spec = parse_spec({
        "sweep": {"name": "example R x V_m"},
        "fixed": {"t_end": 0.2, "start": "reference"},  # on the reference from t = 0
        "axes": {"R": {"start": 10.0, "stop": 100.0, "num": 6},
                 "V_m": {"start": 100.0, "stop": 1000.0, "num": 8, "scale": "log"}},
        "metrics": {"tracked_below": 0.02},
    })
    summary = run_sweep(spec, out / "store", progress=False)
    conf = summary["agreement"]["confusion"]
    print(f"{spec.n_points} points; Theorem 1 agrees with the simulation at "
          f"{100 * conf['accuracy']:.0f} % of them")
    ds = open_sweep(out / "store")
    # the largest amplitude tracked at each load, from the stored results
    for R in ds["R"].values:
        row = ds.sel(R=R)
        ok = np.asarray(row["tracked"].values, bool)
        best = row["V_m"].values[ok].max() if ok.any() else float("nan")
        print(f"R = {R:5.1f} ohm: tracked up to V_m = {best:6.1f} V "
              f"(predicted margin there {float(row['predicted_margin'].sel(V_m=best)):.2f})"
              if ok.any() else f"R = {R:5.1f} ohm: nothing tracked")
    fig, _ = plot_sweep(ds, boundaries=summary["agreement"]["boundaries"])
    save_figure(fig, out / "map.png")
    print(f"wrote {out / 'map.png'}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/example_map"))
