"""Interchangeable back ends for the hot loop; every engine gives the reference's metrics.

* ``xla``: the reference, :func:`hybrid_inverter.kernel.integrate` (``vmap`` of the one
  step definition, ``lax.fori_loop`` over time). Runs wherever JAX runs.
* ``numba``: :mod:`hybrid_inverter.engines.numba_cpu`, the time loop inside a compiled
  CPU kernel with blocks of systems in registers; several times faster on CPUs.
* ``pallas``: :mod:`hybrid_inverter.engines.pallas_gpu`, the time loop inside a Pallas
  kernel, one lane per system, for GPUs (where XLA pays microseconds per loop iteration
  from the host).  Off GPU it runs in Pallas' interpret mode (slow: for tests).  Plain
  batches only; droop batches run on ``xla``.
* ``auto`` (default): ``numba`` when JAX's default backend is the CPU and numba imports,
  ``pallas`` on a GPU, otherwise ``xla``.

Engines agree within the tolerances stated in ``tests/test_engines.py``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from .. import _x64, checks, kernel

__all__ = ["ENGINES", "resolve", "integrate"]

ENGINES = ("auto", "xla", "numba", "pallas")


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


def integrate(c, s, *, engine: str = "auto", k_start: int = 0,
              k_stop: int | None = None, block_steps: int = kernel.DEFAULT_BLOCK_STEPS,
              progress: Callable[[int], None] | None = None):
    """Advance a batch with the chosen engine (see :func:`hybrid_inverter.kernel.integrate`).

    ``c, s`` are a plain batch (``Coeffs``, ``State``) or a droop batch (``DroopCoeffs``,
    ``DroopState`` of :mod:`hybrid_inverter.droop`).
    """
    name = resolve(engine)
    block_steps = checks.integer("block_steps", block_steps)
    k_start = checks.integer("k_start", k_start, minimum=0)
    if k_stop is not None:
        k_stop = checks.integer("k_stop", k_stop, minimum=k_start)
    _x64.require_float64(c.a11, s.v_C)
    from ..droop import DroopCoeffs, stepper_for

    stepper = stepper_for(c) if isinstance(c, DroopCoeffs) else kernel.PlainStepper
    if name == "pallas" and stepper is kernel.PlainStepper:
        from . import pallas_gpu

        return pallas_gpu.integrate(c, s, k_start=k_start, k_stop=k_stop,
                                    block_steps=block_steps, progress=progress)
    if name == "numba":
        from . import numba_cpu

        return numba_cpu.integrate(c, s, k_start=k_start, k_stop=k_stop,
                                   block_steps=block_steps, progress=progress)
    n = int(np.shape(c.a11)[0]) if np.ndim(c.a11) else 1
    devices = jax.local_devices()
    if len(devices) == 1 or n < len(devices):
        return kernel.integrate(c, s, k_start=k_start, k_stop=k_stop, block_steps=block_steps,
                                progress=progress, stepper=stepper)
    # Shard the batch across every local device (each system is independent, so the
    # partitioned program computes exactly what one device would).
    if k_stop is None:
        k_stop = int(np.max(np.asarray(c.n_end)))
    pad = -n % len(devices)
    mesh = jax.sharding.Mesh(np.array(devices), ("systems",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("systems"))

    def place(x):
        x = np.asarray(x)
        if pad:
            x = np.concatenate([x, np.repeat(x[-1:], pad)])
        return jax.device_put(x, sharding)

    c2 = jax.tree_util.tree_map(place, c)
    s2 = jax.tree_util.tree_map(place, s)
    out = kernel.integrate(c2, s2, k_start=k_start, k_stop=k_stop, block_steps=block_steps,
                           progress=progress, stepper=stepper)
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], out)
