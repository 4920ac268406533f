"""What scheduled events cost: a run with events against the same run without.

    python benchmarks/events_overhead.py [--events 3] [--t-end 4.0] [--engine auto]

Events are handled at segment boundaries (coefficients swapped between kernel calls), so
the step itself has no branch for them.  Both runs are warmed up, then timed (median of
repeats).  Prints JSON with the ratio; target at most 1.10.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from hybrid_inverter.sim.scenario import parse_scenario, run_scenario

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import alternating_times  # noqa: E402

TARGET = 1.10


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=3)
    ap.add_argument("--t-end", type=float, default=4.0)
    ap.add_argument("--engine", default="auto")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    plain = parse_scenario({"fixed": {"t_end": args.t_end}})
    times = [args.t_end * (j + 1) / (args.events + 1) for j in range(args.events)]
    loads = [60.0, 50.0, 70.0, 55.0]
    events = [{"t": t, "R": loads[j % 4], "controller": "updated" if j % 2 else "fixed"}
              for j, t in enumerate(times)]
    scheduled = parse_scenario({"fixed": {"t_end": args.t_end}, "events": events})

    times = alternating_times({"plain": lambda: run_scenario(plain, engine=args.engine),
                               "scheduled": lambda: run_scenario(scheduled,
                                                                 engine=args.engine)},
                              args.repeats)
    a, b = times["plain"], times["scheduled"]
    ratio = statistics.median(b) / statistics.median(a)
    json.dump({"benchmark": "events_overhead", "events": args.events, "t_end": args.t_end,
               "plain_s_median": statistics.median(a),
               "scheduled_s_median": statistics.median(b), "ratio": ratio,
               "target_ratio": TARGET, "meets_target": ratio <= TARGET}, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
