"""Timing shared by the overhead benchmarks: runs alternate, so each sees the same load."""

from __future__ import annotations

import time
from collections.abc import Callable


def alternating_times(runs: dict[str, Callable[[], object]], repeats: int, *,
                      warm_up: bool = True) -> dict[str, list[float]]:
    """Seconds per call of each run over ``repeats`` rounds, the runs taking turns.

    With ``warm_up`` every run is called once first (compilation, caches), untimed.
    """
    if warm_up:
        for run in runs.values():
            run()
    times: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(repeats):
        for name, run in runs.items():
            t0 = time.perf_counter()
            run()
            times[name].append(time.perf_counter() - t0)
    return times
