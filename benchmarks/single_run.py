"""A single run costs one system, not a block of them: the engine's time for one system
against a full block of its lanes, over the same steps.

    python benchmarks/single_run.py [--steps 1000000] [--check]

The numba engine steps systems in blocks of ``LANES`` (32 for the paper's layout); a
block's loops run over the systems it holds, so one system (``hybrid-inverter simulate``)
takes about a block's time divided by the lanes, not the whole block's.  Both runs
alternate after a warm-up (so both see the same machine load); the ratio of their medians
is one system's time over the block's.  Target: at most 0.25 (before, one system took a
whole block's time: 1.0).  With ``--check`` the exit status is 1 where it misses.  Prints
JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from hybrid_inverter import Params
from hybrid_inverter.sim import engines, program
from hybrid_inverter.sim.engines import numba_cpu

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import alternating_times  # noqa: E402

TARGET = 0.25


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--check", action="store_true", help="exit 1 where the target is missed")
    args = ap.parse_args(argv)
    one = program.build(Params.create(t_end=args.steps / 1e6))
    lanes = numba_cpu.lanes(one.layout)
    block = program.build(Params.create(R=[50.0 + i for i in range(lanes)],
                                        t_end=args.steps / 1e6).broadcast())
    runs = {"one": lambda: engines.integrate(one, engine="numba"),
            "block": lambda: engines.integrate(block, engine="numba")}
    times = alternating_times(runs, args.repeats)
    med = {k: statistics.median(v) for k, v in times.items()}
    ratio = med["one"] / med["block"]
    json.dump({"benchmark": "single_run", "engine": "numba", "steps": args.steps,
               "lanes": lanes, "seconds": med,
               "ns_per_step": {"one": med["one"] / args.steps * 1e9,
                               "block_per_system": med["block"] / args.steps / lanes * 1e9},
               "ratio_one_to_block": ratio, "target_ratio": TARGET,
               "meets_target": ratio <= TARGET}, sys.stdout, indent=2)
    print()
    return 1 if args.check and ratio > TARGET else 0


if __name__ == "__main__":
    sys.exit(main())
