"""What a layer, a load type or a law variant costs per step against the plain R run.

    python benchmarks/overhead.py [--systems 4096] [--steps 100000] [--engine auto]
    python benchmarks/overhead.py --quick

Every case integrates the same grid of R x omega (Table I otherwise) over the same steps
with one thing changed: the droop layer (the boxcar sum of v_C every step and, every
f_s / f_droop samples, the SOGI, the power filters, the law and the reference update), the
RL or RLC load (a third state), the rectifier (three modes, each its ZOH, picked by guards
every sample), the rectifier behind a line inductance (four modes of four states) or the
harmonic source (14 states, 52 nonzero terms), two parallel inverters and the rectifier
shared by them (timed against the two on R), a law variant (delay, dwell, hysteresis,
the feedforward law's measured output current), the power-quality metrics (``iec_ratio``:
twelve harmonic sums a sample; ``current_thd``), or a trace recorded at the default
decimation (every 100th sample: ``hybrid-inverter simulate``'s 10 kHz).  Runs alternate
after a warm-up (so all see the same machine load); the ratio of each case's median to
the plain run's is its cost.  Targets: at most 1.30 for the droop layer, each law variant
and the trace (the issues' "at most 30 %"); the loads' and the power-quality metrics'
ratios are reported.  A law variant's cost does not grow with its value (the delay's ring
of sigma: O(1) work per sample): delay = 2000, dwell = 2000 and hysteresis = 50 A are
timed against delay = 1, dwell = 5 and hysteresis = 0.5 A, with the same 1.30 target.
Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import jax
import numpy as np

from hybrid_inverter import Params
from hybrid_inverter.core import metrics
from hybrid_inverter.sim import engines, program

# time what a large run does (windows' bookkeeping only from the earliest window on): a
# small run keeps it on throughout, to compile one kernel instead of two
engines.SPLIT_ABOVE = 0

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import alternating_times  # noqa: E402

TARGET = 1.30
#: The trace's default decimation at 1 MHz (``hybrid-inverter simulate``: 10 kHz).
TRACE_EVERY = 100
#: the metrics the power-quality case asks for beyond the default
PQ_METRICS = ("iec_ratio", "current_thd")
#: case -> (what it changes, whether it has the target, the case it is timed against)
CASES = {
    "plain": ({}, False, "plain"),
    "droop": ({"k_p": 0.01, "k_q": 0.0025}, True, "plain"),
    "RL": ({"load": "RL"}, False, "plain"),
    "RLC": ({"load": "RLC", "r_L": 0.1}, False, "plain"),
    "delay=1": ({"delay": 1}, True, "plain"),
    "dwell=5": ({"dwell": 5}, True, "plain"),
    "hysteresis=0.5A": ({"hysteresis": 0.5}, True, "plain"),
    # the same variants at large values: the cost must not grow with the value
    "delay=2000": ({"delay": 2000}, True, "delay=1"),
    "dwell=2000": ({"dwell": 2000}, True, "dwell=5"),
    "hysteresis=50A": ({"hysteresis": 50.0}, True, "hysteresis=0.5A"),
    f"trace every {TRACE_EVERY}": ({}, True, "plain"),  # recorded inside the engine's loop
    # the nonlinear loads (reported) and the feedforward law (a law variant: the target)
    "rectifier": ({"load": "rectifier"}, False, "plain"),
    "harmonic": ({"load": "harmonic"}, False, "plain"),
    "rectifier_ls": ({"load": "rectifier_ls"}, False, "plain"),
    "power quality": ({}, False, "plain"),  # PQ_METRICS too
    # parallel inverters (the centralised law, r_L > 0) and the bridge they share
    "2 inverters": ({"n_inverters": 2, "coordination": "centralised", "r_L": 0.1}, False,
                    "plain"),
    "2 inverters, rectifier": ({"n_inverters": 2, "coordination": "centralised", "r_L": 0.1,
                                "load": "rectifier"}, False, "2 inverters"),
    "feedforward": ({"controller": "feedforward"}, True, "plain"),
}


def batch(n: int, steps: int, extra: dict, f_droop: float) -> Params:
    side = int(np.ceil(np.sqrt(n)))
    R, omega = np.meshgrid(np.linspace(20, 80, side), np.linspace(300, 450, side))
    values = {"R": R.ravel()[:n], "omega": omega.ravel()[:n], "t_end": steps / 1e6, **extra}
    if "k_p" in extra:
        values["f_droop"] = f_droop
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
    for name, (extra, _, _) in CASES.items():
        prog = program.build(batch(args.systems, args.steps, extra, args.f_droop),
                             metrics=metrics.DEFAULT + PQ_METRICS if name == "power quality"
                             else None)
        runs[name] = prog
        engines.integrate(prog, engine=engine, k_stop=200)  # compile and warm up
        engines.record(prog, save_every=TRACE_EVERY, engine=engine, k_stop=200)

    def run(name):
        if name.startswith("trace"):
            return lambda: engines.record(runs[name], save_every=TRACE_EVERY, engine=engine)
        return lambda: jax.block_until_ready(  # xla runs asynchronously
            engines.integrate(runs[name], engine=engine))

    times = alternating_times({name: run(name) for name in runs}, args.repeats,
                              warm_up=False)  # warmed up on 200 steps above
    med = {k: statistics.median(v) for k, v in times.items()}
    per = {k: v / (args.systems * args.steps) * 1e9 for k, v in med.items()}
    cases = {}
    for name, (_, targeted, against) in CASES.items():
        ratio = med[name] / med[against]
        cases[name] = {"ns_per_system_step": per[name], "ratio": ratio, "against": against}
        if targeted:
            cases[name].update(target_ratio=TARGET, meets_target=ratio <= TARGET)
    json.dump({"benchmark": "overhead", "engine": engine, "systems": args.systems,
               "steps": args.steps, "f_droop": args.f_droop, "cases": cases}, sys.stdout,
              indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
