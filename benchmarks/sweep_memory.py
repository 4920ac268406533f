"""Peak resident memory of a 1,000,000-point sweep (short horizon): bounded by the chunk.

    python benchmarks/sweep_memory.py [--points-per-axis 1000] [--t-end 1e-4]

Runs ``hybrid-inverter sweep`` in a child process on a V_m x omega grid and reports the
child's peak resident set size (ru_maxrss) and the time, as JSON.  Target: under 2 GiB.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_GIB = 2.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points-per-axis", type=int, default=1000)
    ap.add_argument("--t-end", type=float, default=1e-4)
    ap.add_argument("--chunk-points", type=int, default=None)
    args = ap.parse_args(argv)
    n = args.points_per_axis
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "big.toml"
        spec.write_text(f"[fixed]\nt_end = {args.t_end!r}\n[axes]\n"
                        f"V_m = {{ start = 100, stop = 1000, num = {n} }}\n"
                        f"omega = {{ start = 100, stop = 3000, num = {n} }}\n")
        cmd = [sys.executable, "-m", "hybrid_inverter", "sweep", str(spec), "--out",
               str(Path(tmp) / "out"), "--yes", "--no-progress", "--json"]
        if args.chunk_points:
            cmd += ["--chunk-points", str(args.chunk_points)]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True,
                              env=dict(os.environ, CI="1"))
        elapsed = time.perf_counter() - t0
        if proc.returncode != 0:
            print(proc.stderr, file=sys.stderr)
            return 1
        summary = json.loads(proc.stdout)
    peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    result = {
        "benchmark": "sweep_memory",
        "n_points": n * n,
        "t_end": args.t_end,
        "peak_rss_gib": peak_kib / 2**20,
        "target_gib": TARGET_GIB,
        "meets_target": peak_kib / 2**20 < TARGET_GIB,
        "wall_s": elapsed,
        "complete": summary["complete"],
        "accuracy": summary["agreement"]["confusion"]["accuracy"],
    }
    json.dump(result, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
