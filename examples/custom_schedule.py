"""A custom schedule: a load step the controller is told about, then a reference step.

    python examples/custom_schedule.py [OUT_DIR]     # default runs/example_schedule, ~5 s

A scenario is a start and a list of events, each changing plant or reference values at a
time t (``controller = "updated"``: the controller is redesigned for the new plant;
``"fixed"``: it keeps its model).  The run records a trace; this script prints each
segment's results (its own last period, and the prediction for its plant), the error two
periods after each event, and draws v_C against its reference around them.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hybrid_inverter.sim.scenario import parse_scenario, run_scenario  # noqa: E402


def main(out: Path) -> None:
    scn = parse_scenario({
        "scenario": {"name": "example: 50 -> 30 ohm, then V_m 177 -> 250 V"},
        "fixed": {"t_end": 0.3, "start": "reference"},
        "events": [{"t": 0.1, "R": 30.0, "controller": "updated"},
                   {"t": 0.2, "V_m": 250.0}],
    })
    result = run_scenario(scn, save_every=10)
    tr = result.trace
    t, err = tr["t"].values, np.abs(tr["v_C"].values - tr["v_C_ref"].values)
    period = 1 / 60.0
    for seg in result.segment_table():  # each segment over its own last period
        print(f"{seg['t_start']:.2f} to {seg['t_end']:.2f} s ({seg['controller']}): R = "
              f"{seg['R']:g} ohm, V_m = {seg['V_m']:g} V, tracking error "
              f"{seg['tracking_error']:.3f} V, predicted margin {seg['predicted_margin']:.3f}")
    for ev in scn.events:  # and from the trace: two periods after each event
        after = err[(t > ev.t + 2 * period) & (t <= ev.t + 3 * period)].max()
        print(f"event at {ev.t:.2f} s {dict(ev.changes)}: {after:.2f} V two periods after")
    m = result.summary()
    print(f"last period: tracking error {m['tracking_error']:.3f} V, "
          f"{m['switching_frequency'] / 1e3:.1f} kHz mean switching")
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(len(scn.events), 1, figsize=(6.5, 4.5), layout="constrained")
    for ax, ev in zip(np.atleast_1d(axes), scn.events, strict=True):
        w = (t > ev.t - 2 * period) & (t < ev.t + 3 * period)
        ax.plot(t[w], tr["v_C"].values[w], lw=0.8, label=r"$v_C$")
        ax.plot(t[w], tr["v_C_ref"].values[w], "--", lw=0.8, label=r"$v_{C,\mathrm{ref}}$")
        ax.axvline(ev.t, color="k", lw=0.6)
        ax.set_ylabel("V")
        ax.set_title(f"event at t = {ev.t:g} s", fontsize="small")
    axes[-1].set_xlabel("t (s)")
    axes[0].legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False)
    fig.savefig(out / "schedule.png", dpi=150)
    print(f"wrote {out / 'schedule.png'}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/example_schedule"))
