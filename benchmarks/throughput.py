"""Throughput of the sampled-data kernel: ns per system-step, compile time apart.

Workload: a batch of systems with distinct parameters (a grid of R x omega around Table I,
so no coefficient is shared), advanced by the exact 1 MHz kernel with its running metrics.
Every engine available here runs in the same process on the same workload: the default
(``auto``) and the reference (``xla``); ratios are against the reference.

    python benchmarks/throughput.py                 # 4096 systems x 100,000 steps
    python benchmarks/throughput.py --quick         # 512 x 20,000 (CI)
    python benchmarks/throughput.py --systems 65536 --steps 10000 --repeats 5

Prints one JSON object on stdout.  Compile time is the first call's excess over the
median of the timed repeats (numba caches its compiled kernel on disk, so a warm cache
shows ~0); run time is the minimum over repeats (block_until_ready).  The target for the
foundation issue is at most 3 ns per system-step for the default engine on the 2-vCPU CI
machine; the figure is reported, never asserted (shared machines are noisy).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time

import jax
import numpy as np

from hybrid_inverter import Params, __version__, engines, kernel

TARGET_NS = 3.0


def workload(n_systems: int, n_steps: int) -> Params:
    side = int(np.ceil(np.sqrt(n_systems)))
    R = np.linspace(20.0, 80.0, side)
    omega = np.linspace(300.0, 450.0, side)
    RR, WW = (x.reshape(-1)[:n_systems] for x in np.meshgrid(R, omega, indexing="ij"))
    return Params.create(R=RR, omega=WW, t_end=n_steps / 1e6)


def run_once(c, s0, block_steps, engine):
    t0 = time.perf_counter()
    out = engines.integrate(c, s0, engine=engine, block_steps=block_steps)
    jax.block_until_ready(out)
    return time.perf_counter() - t0, out


def measure(c, s0, engine, args):
    first, out = run_once(c, s0, args.block_steps, engine)
    times = [run_once(c, s0, args.block_steps, engine)[0] for _ in range(args.repeats)]
    best = min(times)
    sys_steps = args.systems * args.steps
    m = kernel.finalize(c, out)
    return {
        "engine": engine,
        "ns_per_system_step": best / sys_steps * 1e9,
        "system_steps_per_s": sys_steps / best,
        "run_s_min": best,
        "run_s_median": statistics.median(times),
        "compile_s": max(0.0, first - statistics.median(times)),
        "mean_tracking_error": float(np.mean(np.asarray(m.tracking_error))),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--block-steps", type=int, default=kernel.DEFAULT_BLOCK_STEPS)
    ap.add_argument("--quick", action="store_true", help="512 systems x 20,000 steps")
    args = ap.parse_args(argv)
    if args.quick:
        args.systems, args.steps, args.repeats = 512, 20_000, 2

    params = workload(args.systems, args.steps)
    c = kernel.make_coeffs(params)
    s0 = kernel.init_state(params, c)
    jax.block_until_ready((c, s0))

    default = engines.resolve("auto")
    names = [default] + [e for e in ("xla", "numba") if e != default]
    rows = []
    for name in names:
        try:
            engines.resolve(name)
        except engines.EngineError:
            continue
        rows.append(measure(c, s0, name, args))
    ref = next(r for r in rows if r["engine"] == "xla")
    for r in rows:
        r["speedup_vs_xla"] = ref["run_s_min"] / r["run_s_min"]
    head = rows[0]
    result = {
        "benchmark": "throughput",
        "n_systems": args.systems,
        "n_steps": args.steps,
        "default_engine": default,
        "ns_per_system_step": head["ns_per_system_step"],
        "target_ns_per_system_step": TARGET_NS,
        "meets_target": head["ns_per_system_step"] <= TARGET_NS,
        "engines": rows,
        "device": jax.devices()[0].device_kind,
        "platform": jax.default_backend(),
        "jax": jax.__version__,
        "hybrid_inverter": __version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    json.dump(result, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
