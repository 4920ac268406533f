"""A documented command's first run against its second: the cost of compiling its kernels.

    python benchmarks/cold_start.py [--commands simulate,quick] [--pairs N] [--out FILE] [--check]

Each command runs twice, as a user would run it, in a process of its own and an empty
folder of its own: first with an empty numba cache (a fresh ``NUMBA_CACHE_DIR``: every
kernel the command uses compiles), then again with the cache the first run filled (the
kernels load).  The ratio of the two wall-clock times is the cold start's cost; the issue's
target is at most 1.5.  Both runs are in this job, one after the other, so they see the
same machine; with ``--pairs N`` the command runs N cold/warm pairs in turns (each cold run
with a fresh cache) and the median ratio is reported (a single pair's ratio moved from 1.66
to 2.09 between pairs minutes apart on this 2-vCPU machine).  Also reported: the kernels
the first run compiled (numba's index files in the cache) and how long each run took.

The commands (``--commands``, comma-separated):

* ``simulate``: ``hybrid-inverter simulate`` (Fig. 3: the run, its trace and its figure);
* ``quick``: ``hybrid-inverter reproduce --quick`` (every claim of the paper, coarse grids);
* ``reproduce``: ``hybrid-inverter reproduce`` (the full grids: minutes);
* ``beyond``: ``hybrid-inverter reproduce --beyond --quick`` (tens of minutes cold);
* ``help``: ``hybrid-inverter --help`` through the console script (its launcher answers from
  its own cache, ``HYBRID_INVERTER_CACHE_DIR``, here a fresh one: the first call asks the
  command line, the next ones do not import the package); the warm time is the median of
  five calls, the target under 0.2 s.

With ``--check`` the exit status is 1 where a ratio is above ``--max-ratio`` (default:
the target, 1.5).  Prints a table and writes JSON (``--out``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET = 1.5
HELP_TARGET_S = 0.2
COMMANDS = {"simulate": ["simulate"], "quick": ["reproduce", "--quick"],
            "reproduce": ["reproduce"], "beyond": ["reproduce", "--beyond", "--quick"],
            "help": ["--help"]}


def timed_run(argv: list[str], folder: Path, cache: Path) -> float:
    """Seconds ``hybrid-inverter argv`` takes in ``folder`` with numba's cache (and the
    launcher's) in ``cache``: the console script beside this Python, in its own process (a
    failure stops the benchmark with the command's output)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache),
               HYBRID_INVERTER_CACHE_DIR=str(cache / "launcher"))
    folder.mkdir(parents=True)
    script = Path(sys.executable).with_name("hybrid-inverter")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "hybrid_inverter"]
    t0 = time.perf_counter()
    proc = subprocess.run(command + argv, cwd=folder, env=env, capture_output=True,
                          text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"cold_start: hybrid-inverter {' '.join(argv)} failed "
                 f"(exit {proc.returncode}): {proc.stderr.strip()[-500:]}")
    return seconds


def kernels(cache: Path) -> int:
    """The step kernels in numba's cache ``cache`` (one index file each)."""
    return sum(1 for path in cache.rglob("*.nbi") if ".run_" in path.name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--commands", default="simulate,quick",
                    help=f"comma-separated, of {', '.join(COMMANDS)} (default simulate,quick)")
    ap.add_argument("--out", type=Path, help="write the results as JSON here")
    ap.add_argument("--check", action="store_true", help="exit 1 where a ratio is too high")
    ap.add_argument("--max-ratio", type=float, default=TARGET)
    ap.add_argument("--pairs", type=int, default=1,
                    help="cold and warm runs in turns, each cold one with a fresh cache: "
                         "the median ratio of the pairs (default 1)")
    args = ap.parse_args(argv)
    if args.pairs < 1:
        ap.error(f"--pairs {args.pairs}: must be an integer >= 1")
    names = [c.strip() for c in args.commands.split(",") if c.strip()]
    unknown = [c for c in names if c not in COMMANDS]
    if unknown or not names:
        ap.error(f"--commands: {', '.join(unknown) or 'none given'}: choose among "
                 f"{', '.join(COMMANDS)}")
    rows = []
    with tempfile.TemporaryDirectory(prefix="cold-start-") as tmp:
        for name in names:
            pairs = []
            for p in range(args.pairs):
                cache = Path(tmp) / name / f"numba-cache{p}"
                cache.mkdir(parents=True)
                cold = timed_run(COMMANDS[name], Path(tmp) / name / f"cold{p}", cache)
                compiled = kernels(cache)
                repeats = 5 if name == "help" else 1
                warm = statistics.median(
                    timed_run(COMMANDS[name], Path(tmp) / name / f"warm{p}.{i}", cache)
                    for i in range(repeats))
                pairs.append((cold, warm))
            ratio = statistics.median(c / w for c, w in pairs)
            cold = statistics.median(c for c, _ in pairs)
            warm = statistics.median(w for _, w in pairs)
            row = {"command": "hybrid-inverter " + " ".join(COMMANDS[name]), "cold_s": cold,
                   "warm_s": warm, "ratio": ratio, "kernels_compiled": compiled,
                   "pairs": [{"cold_s": c, "warm_s": w} for c, w in pairs]}
            if name == "help":  # a time, not a ratio: the launcher's cache is the point
                row.update(target_warm_s=HELP_TARGET_S, meets_target=warm < HELP_TARGET_S)
            else:
                row.update(target_ratio=TARGET, meets_target=ratio <= TARGET)
            rows.append(row)
            print(f"{row['command']}: cold {cold:.2f} s, warm {warm:.2f} s, ratio "
                  f"{ratio:.2f}" + (f" (median of {len(pairs)} pairs: "
                                    + ", ".join(f"{c / w:.2f}" for c, w in pairs) + ")"
                                    if len(pairs) > 1 else "")
                  + f", {compiled} kernels compiled", flush=True)
    result = {"benchmark": "cold_start", "rows": rows, "machine": platform.machine(),
              "processor": platform.processor(), "cpu_count": os.cpu_count(),
              "python": platform.python_version()}
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    if args.pairs > 1:
        print(f"medians of {args.pairs} cold/warm pairs:")
    print("| command | cold (s) | warm (s) | cold / warm | kernels compiled |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| `{r['command']}` | {r['cold_s']:.2f} | {r['warm_s']:.2f} | "
              f"{r['ratio']:.2f} | {r['kernels_compiled']} |")
    return 1 if args.check and any(r["ratio"] > args.max_ratio for r in rows
                                   if "target_ratio" in r) else 0


if __name__ == "__main__":
    sys.exit(main())
