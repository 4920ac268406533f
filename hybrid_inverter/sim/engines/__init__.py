"""Interchangeable back ends that execute a :class:`~hybrid_inverter.sim.program.Program`.

Every engine runs the one step of :mod:`hybrid_inverter.core.step`; they differ in how they loop:

* ``xla``: the reference, :mod:`hybrid_inverter.sim.engines.xla` (the step traced by JAX over
  rows of the whole batch, ``lax.fori_loop`` over time). Runs wherever JAX runs.
* ``numba``: :mod:`hybrid_inverter.sim.engines.numba_cpu`, the step compiled by numba, the time
  loop inside the kernel with blocks of systems in registers; several times faster on CPUs.
* ``pallas``: :mod:`hybrid_inverter.sim.engines.pallas_gpu`, the JAX-traced step inside a
  Pallas kernel with the time loop inside, one lane per system, for GPUs (where XLA pays
  microseconds per loop iteration from the host).  Off GPU it runs in Pallas' interpret
  mode (slow: for tests).
* ``auto`` (default): ``numba`` when JAX's default backend is the CPU and numba imports,
  ``pallas`` on a GPU, otherwise ``xla``.

The blocked driver is written once, here (:func:`integrate`): blocks of ``block_steps``
samples (progress between blocks), each split where the earliest window starts (the
reference period before the tracking window; spans before it skip the windows'
bookkeeping; a small run, :data:`SPLIT_ABOVE`, does not split), systems grouped by their
control period M (a layer's control hook runs at its multiples).
Engines agree within the tolerances stated in ``tests/test_engines.py``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ...core.step import K_PREV, decide_at, trace_rows
from ...util import checks
from . import numba_cpu
from .spans import DEFAULT_BLOCK_STEPS, multiples

__all__ = ["ENGINES", "DEFAULT_BLOCK_STEPS", "resolve", "integrate", "record", "block_plan",
           "window_split", "multiples", "SPLIT_ABOVE"]

ENGINES = ("auto", "xla", "numba", "pallas")



class EngineError(checks.ArgumentError):
    """An unknown or unavailable engine (one-line message)."""


def resolve(engine: str = "auto") -> str:
    """The concrete engine ``engine`` stands for on this machine."""
    if engine not in ENGINES:
        raise EngineError(f"engine {engine!r} is unknown: choose one of {', '.join(ENGINES)}")
    if engine == "auto":
        return explain_auto()[0]
    if engine == "numba" and not numba_cpu.available():
        raise EngineError("engine 'numba' needs the numba package (pip install numba)")
    return engine


def explain_auto() -> tuple[str, str]:
    """The engine ``auto`` picks here, and why (one sentence)."""
    backend = default_backend()
    if backend == "cpu":
        if numba_cpu.available():
            return "numba", "JAX would run on the CPU and numba imports: the compiled step"
        return "xla", "JAX runs on the CPU and numba is not installed"
    if backend != "gpu":
        return "xla", f"JAX's default backend is {backend!r} (not a GPU)"
    from . import pallas_gpu

    if pallas_gpu.available() and pallas_gpu.works():
        return "pallas", "a GPU, and the Pallas kernel compiles and runs on it"
    return "xla", "a GPU, but the Pallas kernel does not run on it (see the warning)"


def gpu_plugins() -> list[str]:
    """The JAX plugins installed here (found without importing JAX or them): the
    ``jax_plugins`` namespace packages and the ``jax_plugins`` entry points, as JAX finds
    them (the CUDA and ROCm wheels are such plugins)."""
    import importlib.metadata
    import importlib.util
    import pkgutil

    out = []
    try:
        spec = importlib.util.find_spec("jax_plugins")
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.submodule_search_locations:
        out += [m.name for m in pkgutil.iter_modules(spec.submodule_search_locations)]
    out += [ep.name for ep in importlib.metadata.entry_points(group="jax_plugins")]
    return sorted(set(out))


def default_backend() -> str:
    """JAX's default backend, without importing JAX where it can only be the CPU.

    JAX is imported (a second) only if it already is, or a JAX plugin (CUDA, ROCm) or
    libtpu is installed, or ``JAX_PLATFORMS`` names something other than the CPU: otherwise
    JAX would run on the CPU, and ``auto`` picks numba without paying for JAX.
    """
    import importlib.util
    import os
    import sys

    platforms = os.environ.get("JAX_PLATFORMS", "").strip().lower()
    if "jax" not in sys.modules and platforms in ("", "cpu") and (
            platforms == "cpu" or not (gpu_plugins() or importlib.util.find_spec("libtpu"))):
        return "cpu"
    import jax

    return jax.default_backend()


def _module(name: str):
    import importlib

    module = {"xla": "xla", "numba": "numba_cpu", "pallas": "pallas_gpu"}[name]
    return importlib.import_module(f"{__name__}.{module}")


def block_plan(n_total: int, block_steps: int) -> tuple[int, int]:
    """Split ``n_total`` items into equal blocks of at most ``block_steps``.

    Returns ``(n_blocks, per_block)``; the last block may be shorter.
    """
    n_blocks = max(1, -(-n_total // max(1, block_steps)))
    return n_blocks, -(-n_total // n_blocks)


#: A run of at most this much work (systems x samples) keeps the windows' bookkeeping on
#: from its start instead of splitting where the earliest window begins: one compiled
#: kernel per layout instead of two.  There the bookkeeping costs a fraction of a second,
#: a second kernel's first compilation (numba) ten seconds to a minute.  The numbers are
#: the same either way (before its window a system's bookkeeping changes nothing).
SPLIT_ABOVE = 5e8


def window_split(a: int, b: int, first_win: int) -> list[tuple[int, int, bool]]:
    """Samples [a, b) as spans ``(start, stop, window)``: window bookkeeping only from
    ``first_win`` (the earliest window of the batch) on."""
    if b <= first_win:
        return [(a, b, False)]
    if a >= first_win:
        return [(a, b, True)]
    return [(a, first_win, False), (first_win, b, True)]


def precision_of(prog) -> np.ndarray:
    """Per system: whether its run asks for the fast arithmetic (``precision = fast``)."""
    p = prog.info.get("params") if isinstance(prog.info, dict) else None
    if p is None:
        return np.zeros(prog.n, bool)
    return np.broadcast_to(np.asarray(p.run.precision) == 1, (prog.n,))


def groups_of(prog) -> list[tuple[slice | np.ndarray, int, bool]]:
    """Systems by control period M and precision: ``(columns, M, fast)`` per group (one
    group: every column)."""
    fast = precision_of(prog)
    M = np.asarray(prog.M, np.int64)
    # (M, fast) in order as one integer each, found by NumPy: a set of Python tuples took
    # 2 ms at 4,096 systems, on every call
    keys = np.unique(2 * M + fast)
    if len(keys) == 1:
        return [(slice(None), int(keys[0]) // 2, bool(keys[0] % 2))]
    return [(np.nonzero((M == m) & (fast == f))[0], m, f)
            for m, f in ((int(k) // 2, bool(k % 2)) for k in keys)]


def _drive(prog, name: str, k_start: int, k_stop: int, block_steps: int, progress, span):
    """The blocked loop every run goes through: ``span(runner, cols, a, b, window)`` for
    each group, span of the window split and block; returns the runners' final rows."""
    mod = _module(name)
    groups = groups_of(prog)
    if name != "numba" and any(fast for _, _, fast in groups):
        raise EngineError(f"precision = fast is out of range for engine {name}: only the "
                          "numba engine has the fast arithmetic (precision must be exact)")
    parts = [(cols, mod.prepare(prog.layout, M, prog.K[:, cols], prog.X[:, cols],
                                prog.E[:, cols], **({"fast": True} if fast else {})))
             for cols, M, fast in groups]
    first_win = int(prog.E[K_PREV].min())  # the earliest window (the previous period's)
    if prog.n * (k_stop - k_start) <= SPLIT_ABOVE:  # small: the window kernel throughout
        first_win = k_start
    k = k_start
    while k < k_stop:
        k_next = min(k_stop, k + max(1, block_steps))
        for a, b, window in window_split(k, k_next, first_win):
            for cols, runner in parts:
                span(runner, cols, a, b, window)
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


def _bounds(prog, engine, k_start, k_stop, block_steps):
    block_steps = checks.integer("block_steps", block_steps)
    k_start = checks.integer("k_start", k_start, minimum=0)
    if k_stop is None:
        k_stop = int(prog.n_end.max())
    return resolve(engine), k_start, checks.integer("k_stop", k_stop, minimum=k_start), \
        block_steps


def integrate(prog, *, engine: str = "auto", k_start: int = 0, k_stop: int | None = None,
              block_steps: int = DEFAULT_BLOCK_STEPS,
              progress: Callable[[int], None] | None = None):
    """Advance a program from sample ``k_start`` to ``k_stop`` (default: the largest N).

    Returns the program with its state rows ``X``, ``E`` at ``k_stop`` (systems with a
    smaller N are frozen at their own N).  Results do not depend on ``block_steps``.
    """
    name, k_start, k_stop, block_steps = _bounds(prog, engine, k_start, k_stop, block_steps)
    return _drive(prog, name, k_start, k_stop, block_steps, progress,
                  lambda runner, cols, a, b, window: runner.span(a, b, window))


def record(prog, *, save_every: int, engine: str = "auto", k_start: int = 0,
           k_stop: int | None = None, block_steps: int = DEFAULT_BLOCK_STEPS,
           progress: Callable[[int], None] | None = None, include_final: bool = True):
    """:func:`integrate`, recording a trace on the way (inside the engine's loop).

    Samples are the k in [k_start, k_stop) that are multiples of ``save_every`` (the grid
    of a whole run, so segments of a scheduled run line up): the rows of
    :func:`hybrid_inverter.core.step.trace_rows` before the sample's step and ``u`` (the
    decision held from it) after; then, with ``include_final``, the sample ``k_stop``
    itself (a run's last sample N: its rows, and the decision the law would take there).
    Every engine records the same samples; the trace does not depend on ``block_steps``.

    Returns:
        The program at ``k_stop`` and a trace: ``k`` (``(m,)``), each of the trace rows
        and ``u`` (``(m, n)``).
    """

    name, k_start, k_stop, block_steps = _bounds(prog, engine, k_start, k_stop, block_steps)
    every = checks.integer("save_every", save_every)
    first, n_saves = multiples(k_start, k_stop, every)
    rows = trace_rows(prog.layout)
    # slot, row, system (C order: a span's slots are one block the engine fills in place),
    # with a slot for the last sample N
    out = np.zeros((n_saves + bool(include_final), len(rows) + 1, prog.n))

    def span(runner, cols, a, b, window):
        f, count = multiples(a, b, every)
        s0 = (f - first) // every
        if not count:
            runner.span(a, b, window)
        elif isinstance(cols, slice):  # one group: the engine writes into the trace itself
            runner.record(a, b, window, every, out[s0:s0 + count])
        else:
            part = np.empty((count, len(rows) + 1, len(cols)))
            runner.record(a, b, window, every, part)
            out[s0:s0 + count, :, cols] = part

    prog = _drive(prog, name, k_start, k_stop, block_steps, progress, span)
    ks = first + np.arange(n_saves, dtype=np.int64) * every
    if include_final:
        for q, r in enumerate(rows):  # the rows at k_stop (a run's last sample N)
            out[n_saves, q] = prog.x(r)
        out[n_saves, len(rows)] = decide_at(prog.layout, prog.K, prog.X, prog.E, k_stop)
        ks = np.append(ks, np.int64(k_stop))
    trace = {name: out[:, q] for q, name in enumerate(rows + ("u",))}  # views, no copies
    trace["k"] = ks
    return prog, trace
