"""What the droop layer costs per step: the same batch with and without droop, one engine.

    python benchmarks/droop_overhead.py [--systems 4096] [--steps 100000] [--engine auto]
    python benchmarks/droop_overhead.py --quick

Both runs integrate the same grid of R x omega (Table I otherwise) over the same steps; the
droop run adds the boxcar sum of v_C every step and, every f_s / f_droop samples, the SOGI,
the power filters, the law and the reference update.  Runs alternate after a warm-up (so
both see the same machine load); the ratio of their medians is the cost.  Target: at most
1.30 (the droop issue's "at most 30 % per step").  Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import jax
import numpy as np

from hybrid_inverter import Params, engines
from hybrid_inverter.simulate import setup

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import alternating_times  # noqa: E402

TARGET = 1.30


def batch(n: int, steps: int, droop: bool, f_droop: float) -> Params:
    side = int(np.ceil(np.sqrt(n)))
    R, omega = np.meshgrid(np.linspace(20, 80, side), np.linspace(300, 450, side))
    values = {"R": R.ravel()[:n], "omega": omega.ravel()[:n], "t_end": steps / 1e6}
    if droop:
        values.update(k_p=0.01, k_q=0.0025, f_droop=f_droop)
    return Params.create(values).broadcast()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--engine", default="auto")
    ap.add_argument("--f-droop", type=float, default=1e4)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="1024 systems x 20,000 steps, 5 repeats")
    args = ap.parse_args(argv)
    if args.quick:
        args.systems, args.steps, args.repeats = 1024, 20_000, 5
    engine = engines.resolve(args.engine)
    runs = {}
    for name, droop in (("plain", False), ("droop", True)):
        c, s, _ = setup(batch(args.systems, args.steps, droop, args.f_droop))
        runs[name] = (c, s)
        engines.integrate(c, s, engine=engine, k_stop=200)  # compile and warm up

    def run(name):
        c, s = runs[name]
        return lambda: jax.block_until_ready(  # xla runs asynchronously
            engines.integrate(c, s, engine=engine))

    times = alternating_times({name: run(name) for name in runs}, args.repeats,
                              warm_up=False)  # warmed up on 200 steps above
    med = {k: statistics.median(v) for k, v in times.items()}
    per = {k: v / (args.systems * args.steps) * 1e9 for k, v in med.items()}
    ratio = med["droop"] / med["plain"]
    json.dump({"benchmark": "droop_overhead", "engine": engine, "systems": args.systems,
               "steps": args.steps, "f_droop": args.f_droop,
               "plain_ns_per_system_step": per["plain"],
               "droop_ns_per_system_step": per["droop"], "ratio": ratio,
               "target_ratio": TARGET, "meets_target": ratio <= TARGET}, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
