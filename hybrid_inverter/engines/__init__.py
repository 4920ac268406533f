"""Interchangeable back ends that execute a :class:`~hybrid_inverter.program.Program`.

Every engine runs the one step of :mod:`hybrid_inverter.step`; they differ in how they loop:

* ``xla``: the reference, :mod:`hybrid_inverter.engines.xla` (the step traced by JAX over
  rows of the whole batch, ``lax.fori_loop`` over time). Runs wherever JAX runs.
* ``numba``: :mod:`hybrid_inverter.engines.numba_cpu`, the step compiled by numba, the time
  loop inside the kernel with blocks of systems in registers; several times faster on CPUs.
* ``pallas``: :mod:`hybrid_inverter.engines.pallas_gpu`, the JAX-traced step inside a
  Pallas kernel with the time loop inside, one lane per system, for GPUs (where XLA pays
  microseconds per loop iteration from the host).  Off GPU it runs in Pallas' interpret
  mode (slow: for tests).
* ``auto`` (default): ``numba`` when JAX's default backend is the CPU and numba imports,
  ``pallas`` on a GPU, otherwise ``xla``.

The blocked driver is written once, here (:func:`integrate`): blocks of ``block_steps``
samples (progress between blocks), each split where the tracking window starts (spans
before every window skip its bookkeeping), systems grouped by their droop period M.
Engines agree within the tolerances stated in ``tests/test_engines.py``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from .. import checks
from ..step import K_WIN

__all__ = ["ENGINES", "DEFAULT_BLOCK_STEPS", "resolve", "integrate", "block_plan",
           "window_split"]

ENGINES = ("auto", "xla", "numba", "pallas")

#: Default number of steps per block (about 0.1 s of simulated time at 1 MHz).
DEFAULT_BLOCK_STEPS = 1 << 17


class EngineError(checks.ArgumentError):
    """An unknown or unavailable engine (one-line message)."""


def resolve(engine: str = "auto") -> str:
    """The concrete engine ``engine`` stands for on this machine."""
    from . import numba_cpu, pallas_gpu

    if engine not in ENGINES:
        raise EngineError(f"engine {engine!r} is unknown: choose one of {', '.join(ENGINES)}")
    if engine == "auto":
        backend = jax.default_backend()
        if backend == "cpu" and numba_cpu.available():
            return "numba"
        gpu_ok = backend == "gpu" and pallas_gpu.available() and pallas_gpu.works()
        return "pallas" if gpu_ok else "xla"
    if engine == "numba" and not numba_cpu.available():
        raise EngineError("engine 'numba' needs the numba package (pip install numba)")
    return engine


def _module(name: str):
    from . import numba_cpu, pallas_gpu, xla

    return {"xla": xla, "numba": numba_cpu, "pallas": pallas_gpu}[name]


def block_plan(n_total: int, block_steps: int) -> tuple[int, int]:
    """Split ``n_total`` items into equal blocks of at most ``block_steps``.

    Returns ``(n_blocks, per_block)``; the last block may be shorter.
    """
    n_blocks = max(1, -(-n_total // max(1, block_steps)))
    return n_blocks, -(-n_total // n_blocks)


def window_split(a: int, b: int, first_win: int) -> list[tuple[int, int, bool]]:
    """Samples [a, b) as spans ``(start, stop, window)``: window bookkeeping only from
    ``first_win`` (the earliest window of the batch) on."""
    if b <= first_win:
        return [(a, b, False)]
    if a >= first_win:
        return [(a, b, True)]
    return [(a, first_win, False), (first_win, b, True)]


def groups_of(prog) -> list[tuple[slice | np.ndarray, int]]:
    """Systems by droop period M: ``(columns, M)`` per group (one group: every column)."""
    Ms = np.unique(prog.M)
    if Ms.size == 1:
        return [(slice(None), int(Ms[0]))]
    return [(np.nonzero(prog.M == m)[0], int(m)) for m in Ms]


def integrate(prog, *, engine: str = "auto", k_start: int = 0, k_stop: int | None = None,
              block_steps: int = DEFAULT_BLOCK_STEPS,
              progress: Callable[[int], None] | None = None):
    """Advance a program from sample ``k_start`` to ``k_stop`` (default: the largest N).

    Returns the program with its state rows ``X``, ``E`` at ``k_stop`` (systems with a
    smaller N are frozen at their own N).  Results do not depend on ``block_steps``.
    """
    name = resolve(engine)
    block_steps = checks.integer("block_steps", block_steps)
    k_start = checks.integer("k_start", k_start, minimum=0)
    if k_stop is None:
        k_stop = int(prog.n_end.max())
    k_stop = checks.integer("k_stop", k_stop, minimum=k_start)
    mod = _module(name)
    parts = [(cols, mod.prepare(prog.layout, M, prog.K[:, cols], prog.X[:, cols],
                                prog.E[:, cols])) for cols, M in groups_of(prog)]
    first_win = int(prog.E[K_WIN].min())
    k = k_start
    while k < k_stop:
        k_next = min(k_stop, k + max(1, block_steps))
        for a, b, window in window_split(k, k_next, first_win):
            for _, runner in parts:
                runner.span(a, b, window)
        if progress is not None:
            progress(k_next - k)
        k = k_next
    if len(parts) == 1:
        X, E = parts[0][1].result()
    else:
        X, E = np.array(prog.X), np.array(prog.E)
        for cols, runner in parts:
            X[:, cols], E[:, cols] = runner.result()
    return prog.replace(X=X, E=E)
