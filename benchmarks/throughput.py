"""Throughput of the engines against the peers a user would write, in one process.

Workload: a batch of systems with distinct parameters (a grid of R x omega around Table I,
so no coefficient is shared), advanced by the exact 1 MHz update with its running metrics.
Rows: the project's engines (``numba``, the CPU default; ``xla``, the reference; ``pallas``
where a GPU is present), the default engine on the RL and RLC loads and with each law
variant on (``numba:RL``, ...), the default engine computing the tracking error only
(``numba:tracking_error``), the peers of ``benchmarks/peers.py`` (a NumPy per-step loop,
plain ``vmap`` + ``lax.scan``, a blocked numba kernel, a lean one keeping max |e| only), and
one short single run of the same circuit in ngspice where it is installed.

    python benchmarks/throughput.py                  # 4096 systems x 400,000 steps
    python benchmarks/throughput.py --quick          # 512 x 20,000, no variant rows (CI)
    python benchmarks/throughput.py --quick --check  # and fail on a ratio (CI's gate)
    python benchmarks/throughput.py --inverters 2,4,8  # with N parallel inverters (default)
    python benchmarks/throughput.py --systems 4096 --steps 50000 --ratios  # ratios alone

Prints a Markdown table and writes the JSON (``--out``, default ``throughput.json``).
Per row: ns per system-step (best of the repeats), system-steps per second, compile time
(the first call's excess over the median repeat), the peak resident memory the run added
(sampled from /proc every 5 ms) and the ratio of its time per system-step to the fastest
peer's.  The NumPy loop runs ``--numpy-steps`` steps only (its cost is linear in steps), and
plain ``vmap`` + ``lax.scan`` ``--scan-steps`` (it keeps the whole carry per step in
memory traffic): their rates are per system-step all the same.  Before timing, every row is
checked against the reference engine on a small batch (tracking error to 1e-6 relative,
switchings to 4).

``--check`` fails (exit 1) only on ratios measured in this same run, never on a time: the
default engine must be at least ``--min-vs-numpy`` times faster than the NumPy loop and at
most ``--max-vs-blocked`` times slower than the blocked numba kernel.  The ratios of the
fast and exact arithmetic and of the lean kernels (``ratios`` in the JSON; ``--ratios``
computes them alone) come from alternating calls, not from the rows' best times.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import threading
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import alternating_times  # noqa: E402
from peers import PEERS  # noqa: E402

from hybrid_inverter import Params, __version__
from hybrid_inverter.sim import engines, program  # noqa: E402

# time what a large run does (windows' bookkeeping only from the earliest window on): a
# small run keeps it on throughout, to compile one kernel instead of two
engines.SPLIT_ABOVE = 0

#: Floating-point operations of one system-step of the update: the switching function
#: (4 multiplies, 3 adds), the plant (4 multiplies, 4 adds), the oscillator (4 multiplies,
#: 2 adds); the metrics are compares and selects, not counted.
FLOPS_PER_SYSTEM_STEP = 21
#: CI's gate (ratios in one run): default engine vs the NumPy loop, and vs the blocked kernel.
MIN_SPEEDUP_VS_NUMPY = 5.0
MAX_SLOWDOWN_VS_BLOCKED = 1.5
#: Target (reported, not gated: two kernels this close swap places under machine noise):
#: the default engine computing only the tracking error vs the lean kernel, from
#: alternating runs (``ratios.tracking_error_only_vs_lean_time``).
MAX_VS_LEAN = 1.2
#: Target (reported, not gated, as MAX_VS_LEAN): the default engine with ``precision =
#: fast`` computing only the tracking error vs the lean kernel with fast-math
#: (``ratios.fast_tracking_error_only_vs_lean_fast_time``).
MAX_FAST_VS_LEAN_FAST = 1.0


#: The same workload with another load type or a law variant (rows "ENGINE:LABEL", timed in
#: the same run; benchmarks/overhead.py gives their ratios from alternating runs).
VARIANTS = {"RL": {"load": "RL"}, "RLC": {"load": "RLC", "r_L": 0.1}, "delay=1": {"delay": 1},
            "dwell=5": {"dwell": 5}, "hysteresis=0.5A": {"hysteresis": 0.5}}


def workload(n_systems: int, n_steps: int, **extra) -> Params:
    side = int(np.ceil(np.sqrt(n_systems)))
    R = np.linspace(20.0, 80.0, side)
    omega = np.linspace(300.0, 450.0, side)
    RR, WW = (x.reshape(-1)[:n_systems] for x in np.meshgrid(R, omega, indexing="ij"))
    return Params.create(R=RR, omega=WW, t_end=n_steps / 1e6, **extra)


def _rss_mib() -> float:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class PeakRSS:
    """Peak resident memory above the level at entry, sampled every 5 ms (MiB)."""

    def __enter__(self):
        self.base = self.peak = _rss_mib()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self):
        while not self._stop.wait(0.005):
            self.peak = max(self.peak, _rss_mib())

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, _rss_mib())
        self.added = self.peak - self.base


def _runner(name, c, s, n_steps, block_steps):
    if name in PEERS:
        return lambda: PEERS[name](c, s, n_steps)

    def run():
        return engines.integrate(c, engine=name.split(":")[0], k_stop=n_steps,
                                 block_steps=block_steps)
    return run


#: What the peers compute: the engines are timed on the same metrics (``thd``, which adds a
#: square root and a division per sample of the tracking window, is left out; the short
#: workload's window is most of the run, a real run's is its last reference period).
PEER_METRICS = ("tracking_error", "rms_error", "switchings", "peak_i_L")


def measure(name, kind, params, n_steps, repeats, block_steps, metrics=PEER_METRICS):
    c = s = program.build(params, metrics=metrics)
    run = _runner(name, c, s, n_steps, block_steps)
    with PeakRSS() as mem:
        t0 = time.perf_counter()
        run()
        first = time.perf_counter() - t0
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            run()
            times.append(time.perf_counter() - t0)
    n_sys = c.n
    best = min(times)
    return {"name": name, "kind": kind, "n_systems": n_sys, "n_steps": n_steps,
            "ns_per_system_step": best / (n_sys * n_steps) * 1e9,
            "system_steps_per_s": n_sys * n_steps / best, "run_s_min": best,
            "gflops": FLOPS_PER_SYSTEM_STEP * n_sys * n_steps / best / 1e9,
            "compile_s": max(0.0, first - statistics.median(times)),
            "peak_rss_added_mib": mem.added}


def agreement(name, block_steps, **extra) -> dict:
    """The row's tracking error and switchings against the reference on a small batch
    (``extra``: the row's parameters beyond the workload's; the reference runs exact)."""
    p = workload(64, 5000, **extra)
    c = s = program.build(p)
    ref = program.finish(engines.integrate(program.build(workload(64, 5000)), engine="xla"))
    if name in PEERS:
        err, nsw = PEERS[name](c, s, 5000)
        if nsw is None:  # the lean kernel counts no switchings
            nsw = ref["switchings"]
    else:
        m = program.finish(engines.integrate(c, engine=name, block_steps=block_steps))
        err, nsw = m["tracking_error"], m["switchings"]
    rel = np.max(np.abs(err - ref["tracking_error"]) / np.abs(ref["tracking_error"]))
    dsw = int(np.max(np.abs(np.asarray(nsw) - ref["switchings"])))
    return {"max_rel_tracking_error_diff": float(rel), "max_switchings_diff": dsw,
            "agrees": bool(rel <= 1e-6 and dsw <= 4)}


def alternating_ratio(first, second, repeats) -> float:
    """The median of ``first``'s time over ``second``'s, from calls that alternate (each
    pair sees the same machine load): at least ``repeats`` pairs, more where a pair is
    short (as many as fill about two seconds, at most 41: a pair of 512 x 20,000 runs takes
    15 ms, and five of them gave ratios from 1.0 to 1.5 under the same load)."""
    runs = {"first": first, "second": second}
    once = alternating_times(runs, 1)
    pair = once["first"][0] + once["second"][0]
    times = alternating_times(runs, max(repeats, min(41, int(2.0 / pair))), warm_up=False)
    return statistics.median(a / b for a, b in zip(times["first"], times["second"],
                                                    strict=True))


def lean_ratio(default, params, n_steps, repeats, block_steps, lean="lean_numba") -> float:
    """The default engine computing the tracking error only over the lean kernel (or
    another peer ``lean``), from alternating runs (:func:`alternating_ratio`)."""
    prog = program.build(params, metrics=("tracking_error",))
    return alternating_ratio(_runner(default, prog, prog, n_steps, block_steps),
                             _runner(lean, prog, prog, n_steps, block_steps), repeats)


def fast_vs_exact(default, n_systems, n_steps, repeats, block_steps) -> float:
    """The engine's time with ``precision = fast`` over its exact time, on the peers'
    metrics, from alternating runs."""
    run = {}
    for precision in ("fast", "exact"):
        prog = program.build(workload(n_systems, n_steps, precision=precision),
                             metrics=PEER_METRICS)
        run[precision] = _runner(default, prog, prog, n_steps, block_steps)
    return alternating_ratio(run["fast"], run["exact"], repeats)


def alternating_ratios(default, args) -> dict:
    """The three ratios from alternating calls (None unless ``default`` is numba: the lean
    kernels and the fast arithmetic are numba's): the tracking error alone against the
    lean kernel, exact and fast, and fast against exact."""
    keys = ("tracking_error_only_vs_lean_time", "fast_tracking_error_only_vs_lean_fast_time",
            "fast_vs_exact_time")
    if default != "numba":
        return dict.fromkeys(keys)
    reps = max(5, args.repeats)
    fast = workload(args.systems, args.steps, precision="fast")
    return dict(zip(keys, (
        lean_ratio(default, workload(args.systems, args.steps), args.steps, reps,
                   args.block_steps),
        lean_ratio(default, fast, args.steps, reps, args.block_steps, "lean_numba_fast"),
        fast_vs_exact(default, args.systems, args.steps, reps, args.block_steps)),
        strict=True))


def ratios_only(args) -> int:
    """``--ratios``: the three alternating ratios of the numba engine alone (no table)."""
    out = {"n_systems": args.systems, "n_steps": args.steps,
           **alternating_ratios("numba", args)}
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"{args.systems} x {args.steps:,}: the tracking error alone "
          f"{out['tracking_error_only_vs_lean_time']:.2f}x the lean kernel's time (target "
          f"<= {MAX_VS_LEAN}), fast {out['fast_tracking_error_only_vs_lean_fast_time']:.2f}"
          f"x the lean fast-math kernel's (target <= {MAX_FAST_VS_LEAN_FAST}); fast "
          f"{out['fast_vs_exact_time']:.2f}x exact's time; JSON in {args.out}")
    return 0


def ngspice_row(n_steps: int = 2000) -> dict:
    """One short single run of the same circuit in ngspice, if it is installed."""
    from hybrid_inverter.reports import spice

    if spice.available() is None:
        return {"name": "ngspice", "kind": "peer", "skipped": "ngspice is not installed"}
    r = spice.run_ngspice(Params.create(t_end=n_steps / 1e6), t_end=n_steps / 1e6)
    return {"name": "ngspice", "kind": "peer (1 system, own process)", "n_systems": 1,
            "n_steps": n_steps, "ns_per_system_step": r["elapsed_s"] / n_steps * 1e9,
            "system_steps_per_s": n_steps / r["elapsed_s"], "run_s_min": r["elapsed_s"],
            "gflops": None, "compile_s": 0.0, "peak_rss_added_mib": None}


def table(rows) -> str:
    out = ["| row | kind | systems x steps | ns per system-step | system-steps per s | "
           "compile (s) | peak memory added (MiB) | vs fastest peer |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "skipped" in r:
            out.append(f"| {r['name']} | {r['kind']} | - | - | - | - | - | {r['skipped']} |")
            continue
        mem = "-" if r["peak_rss_added_mib"] is None else f"{r['peak_rss_added_mib']:.0f}"
        out.append(f"| {r['name']} | {r['kind']} | {r['n_systems']:,} x {r['n_steps']:,} | "
                   f"{r['ns_per_system_step']:.3g} | {r['system_steps_per_s']:.3g} | "
                   f"{r['compile_s']:.2f} | {mem} | {r['vs_fastest_peer']:.2f}x |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=400_000)
    ap.add_argument("--numpy-steps", type=int, default=2_000)
    ap.add_argument("--scan-steps", type=int, default=50_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--block-steps", type=int, default=engines.DEFAULT_BLOCK_STEPS)
    ap.add_argument("--quick", action="store_true", help="512 systems x 20,000 steps")
    ap.add_argument("--inverters", default=None, metavar="N,N,...",
                    help="parallel inverter counts to time besides one (default 2,4,8; "
                         "none with --quick: their first compilation takes minutes)")
    ap.add_argument("--out", default="throughput.json", metavar="FILE")
    ap.add_argument("--check", action="store_true", help="fail on the ratios (CI)")
    ap.add_argument("--min-vs-numpy", type=float, default=MIN_SPEEDUP_VS_NUMPY)
    ap.add_argument("--max-vs-blocked", type=float, default=MAX_SLOWDOWN_VS_BLOCKED)
    ap.add_argument("--ratios", action="store_true",
                    help="only the numba engine's alternating ratios: the tracking error "
                         "alone vs the lean kernel, exact and fast, and fast vs exact")
    args = ap.parse_args(argv)
    if args.quick:
        args.systems, args.steps, args.repeats = 512, 20_000, 3
        args.numpy_steps, args.scan_steps = 500, 5_000
    if args.ratios:
        return ratios_only(args)
    inverters = ([int(x) for x in args.inverters.split(",") if x.strip()]
                 if args.inverters is not None else [] if args.quick else [2, 4, 8])
    params = workload(args.systems, args.steps)
    default = engines.resolve("auto")
    names = [default] + [e for e in ("xla", "numba", "pallas") if e != default]
    if jax.default_backend() != "gpu":
        names = [n for n in names if n != "pallas"]  # interpret mode: a test, not a rate
    rows = []
    for name in names:
        try:
            engines.resolve(name)
        except engines.EngineError:
            continue
        rows.append({**measure(name, "engine" + (" (default)" if name == default else ""),
                               params, args.steps, args.repeats, args.block_steps),
                     **agreement(name, args.block_steps)})
    # the variants' rows (not with --quick: benchmarks/overhead.py gates their cost as
    # ratios from alternating runs, and each row here compiles a kernel of its own)
    for label, extra in ({} if args.quick else VARIANTS).items():
        rows.append(measure(f"{default}:{label}", "engine, variant",
                            workload(args.systems, args.steps, **extra), args.steps,
                            args.repeats, args.block_steps))
    for N in inverters:  # N bridges in parallel on the same loads (r_L > 0: centralised
        # needs it; the decentralised law runs here)
        rows.append(measure(f"{default}:N={N}", "engine, parallel inverters",
                            workload(args.systems, args.steps, n_inverters=N, r_L=0.01),
                            args.steps, args.repeats, args.block_steps))
    # the default engine asked for the tracking error only, against the lean kernel
    rows.append(measure(f"{default}:tracking_error", "engine, one metric", params,
                        args.steps, args.repeats, args.block_steps,
                        metrics=("tracking_error",)))
    # and with the fast arithmetic (precision = fast: numba's alone)
    fast = workload(args.systems, args.steps, precision="fast")
    if default == "numba":
        rows.append({**measure(f"{default}:fast", "engine, precision = fast", fast,
                               args.steps, args.repeats, args.block_steps),
                     **agreement(default, args.block_steps, precision="fast")})
    peer_steps = {"numpy_loop": min(args.steps, args.numpy_steps),
                  "vmap_scan": min(args.steps, args.scan_steps), "blocked_numba": args.steps,
                  "lean_numba": args.steps, "lean_numba_fast": args.steps}
    for name in PEERS:
        rows.append({**measure(name, "peer", params, peer_steps[name], args.repeats,
                               args.block_steps), **agreement(name, args.block_steps)})
    rows.append(ngspice_row())
    fastest = min(r["ns_per_system_step"] for r in rows
                  if r["kind"].startswith("peer") and "skipped" not in r)
    for r in rows:
        if "skipped" not in r:
            r["vs_fastest_peer"] = r["ns_per_system_step"] / fastest
    by = {r["name"]: r for r in rows}
    d = by[default]["ns_per_system_step"]
    ratios = {"default_vs_numpy_loop_speedup": by["numpy_loop"]["ns_per_system_step"] / d,
              "default_vs_blocked_numba_time": d / by["blocked_numba"]["ns_per_system_step"],
              "default_vs_vmap_scan_speedup": by["vmap_scan"]["ns_per_system_step"] / d,
              **alternating_ratios(default, args),  # both numba kernels on a CPU
              # cost per system-step of N parallel inverters over one inverter's
              "inverters_time_vs_one": {str(N): by[f"{default}:N={N}"]["ns_per_system_step"] / d
                                        for N in inverters}}
    ok = (ratios["default_vs_numpy_loop_speedup"] >= args.min_vs_numpy
          and ratios["default_vs_blocked_numba_time"] <= args.max_vs_blocked
          and all(r.get("agrees", True) for r in rows))
    lean = ratios["tracking_error_only_vs_lean_time"]
    lean_ok = None if lean is None else lean <= MAX_VS_LEAN
    lean_fast = ratios["fast_tracking_error_only_vs_lean_fast_time"]
    lean_fast_ok = None if lean_fast is None else lean_fast <= MAX_FAST_VS_LEAN_FAST
    result = {"benchmark": "throughput", "n_systems": args.systems, "n_steps": args.steps,
              "default_engine": default, "rows": rows, "ratios": ratios,
              "gate": {"min_speedup_vs_numpy_loop": args.min_vs_numpy,
                       "max_time_vs_blocked_numba": args.max_vs_blocked, "passed": ok},
              "targets": {"max_tracking_error_only_vs_lean": MAX_VS_LEAN,
                          "met": lean_ok,
                          "max_fast_tracking_error_only_vs_lean_fast": MAX_FAST_VS_LEAN_FAST,
                          "fast_met": lean_fast_ok},
              "device": jax.devices()[0].device_kind, "platform": jax.default_backend(),
              "cpu_count": os.cpu_count(), "jax": jax.__version__,
              "hybrid_inverter": __version__, "python": platform.python_version(),
              "machine": platform.machine()}
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(table(rows))
    print(f"\ndefault engine {default}: {by[default]['gflops']:.1f} GFLOP/s "
          f"({FLOPS_PER_SYSTEM_STEP} flops per system-step), "
          f"{ratios['default_vs_numpy_loop_speedup']:.1f}x the "
          f"NumPy loop, {ratios['default_vs_vmap_scan_speedup']:.1f}x vmap + scan, "
          f"{ratios['default_vs_blocked_numba_time']:.2f}x the blocked kernel's time; "
          + ("" if lean is None else f"the tracking error alone {lean:.2f}x the lean "
             f"kernel's time (target <= {MAX_VS_LEAN}); ")
          + ("" if lean_fast is None else f"precision = fast {ratios['fast_vs_exact_time']:.2f}"
             f"x exact's time, its tracking error alone {lean_fast:.2f}x the lean fast-math "
             f"kernel's (target <= {MAX_FAST_VS_LEAN_FAST}); ") + f"JSON in {args.out}")
    if inverters:
        print("parallel inverters, time per system-step over one inverter's: "
              + ", ".join(f"N = {N}: {v:.2f}x ({v / float(N):.2f}x per inverter)"
                          for N, v in ratios["inverters_time_vs_one"].items()))
    if args.check and not ok:
        print(f"benchmark gate failed: need >= {args.min_vs_numpy}x the NumPy loop, <= "
              f"{args.max_vs_blocked}x the blocked kernel's time, and every row agreeing "
              "with the reference", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
