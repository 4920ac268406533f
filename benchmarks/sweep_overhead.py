"""What the sweep machinery adds over the bare kernel on the same batch.

    python benchmarks/sweep_overhead.py [--points 2048] [--steps 4000000] [--engine auto]

Times, in one process and after a warm-up of both: (a) the bare engine on the batch
(coefficients, loop, metrics) and (b) ``run_sweep`` of the same grid as one chunk into a
fresh store (spec to parameters, loop, metrics, zarr writes, done markers, agreement).
Prints JSON with the ratio (b) / (a).  Target: at most 1.10.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

from hybrid_inverter.sim import engines, program
from hybrid_inverter.sweeps.spec import parse_spec
from hybrid_inverter.sweeps.sweep import run_sweep

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import alternating_times  # noqa: E402

TARGET = 1.10


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--steps", type=int, default=4_000_000)  # the shipped specs: 4 s
    ap.add_argument("--engine", default="auto")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    side = int(np.sqrt(args.points))
    spec = parse_spec({"fixed": {"t_end": args.steps / 1e6},
                       "axes": {"V_m": {"start": 100, "stop": 1000, "num": side},
                                "omega": {"start": 100, "stop": 3000,
                                          "num": args.points // side}}})

    def bare():
        program.finish(engines.integrate(program.build(spec.params()), engine=args.engine))

    def swept():
        with tempfile.TemporaryDirectory() as tmp:
            run_sweep(spec, f"{tmp}/s", engine=args.engine, chunk_points=spec.n_points,
                      progress=False)

    times = alternating_times({"bare": bare, "sweep": swept}, args.repeats)
    t_bare, t_sweep = times["bare"], times["sweep"]
    ratio = statistics.median(t_sweep) / statistics.median(t_bare)
    json.dump({"benchmark": "sweep_overhead", "n_points": spec.n_points,
               "n_steps": args.steps, "engine": engines.resolve(args.engine),
               "bare_s_median": statistics.median(t_bare),
               "sweep_s_median": statistics.median(t_sweep), "ratio": ratio,
               "target_ratio": TARGET, "meets_target": ratio <= TARGET}, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
