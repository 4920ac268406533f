"""What a user checks first on a new machine: versions, JAX's devices, the engine ``auto``
picks and why, the numba cache, and whether the GPU kernel lowers for CUDA here.

:func:`info` returns a JSON-ready dict (``hybrid-inverter info --json`` prints it; its keys
are listed in the README).  Nothing here needs a GPU.
"""

from __future__ import annotations

import os
import platform
import sys
from typing import Any

from .._version import __version__
from . import engines
from .engines import numba_cpu

__all__ = ["info", "PACKAGES", "format_info"]

#: Distributions whose versions are reported (None where not installed).
PACKAGES = ("jax", "jaxlib", "numpy", "scipy", "numba", "cvxpy", "matplotlib", "xarray",
            "zarr", "h5netcdf", "dask", "jax-cuda12-plugin", "jax-cuda13-plugin")


def _version(dist: str) -> str | None:
    import importlib.metadata

    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _numba_cache() -> dict[str, Any]:
    out: dict[str, Any] = {"available": numba_cpu.available(),
                           "source_key": numba_cpu.core_key(), "dir": None,
                           "writable": False, "kernels": 0, "stale_kernels": 0}
    if not out["available"]:
        return out
    path = numba_cpu.cache_dir()
    if path is None:  # numba found no writable place: kernels compile in every process
        return out
    files = [f for f in os.listdir(path) if f.startswith("numba_cpu.run_")] \
        if os.path.isdir(path) else []
    key = numba_cpu.core_key()  # (a kernel's name ends in it and its layers' key)
    current = {f.split(".py")[0] for f in files if key in f}
    stale = {f.split(".py")[0] for f in files if key not in f}
    out.update(dir=str(path), writable=True, kernels=len(current), stale_kernels=len(stale))
    return out


def info(*, lowering: bool = True) -> dict[str, Any]:
    """The report (see the module's docstring); ``lowering`` False skips the CUDA check."""
    import jax


    engine, why = engines.explain_auto()
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        affinity = os.cpu_count()
    out: dict[str, Any] = {
        "hybrid_inverter": __version__,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpus": affinity,
        "packages": {name: _version(name) for name in PACKAGES},
        "jax": {"backend": jax.default_backend(),
                "devices": [f"{d.platform}:{d.id} {d.device_kind}" for d in jax.devices()],
                # the xla and pallas engines shard a batch over these (every local device)
                "local_devices": jax.local_device_count(),
                "float64": bool(jax.config.read("jax_enable_x64")),
                "plugins": engines.gpu_plugins()},
        "engine": {"auto": engine, "why": why,
                   "threads": numba_cpu.threads() if numba_cpu.available() else 1},
        "numba_cache": _numba_cache(),
    }
    if lowering:
        from .engines import pallas_gpu

        out["pallas_cuda"] = pallas_gpu.lowering_report()
    return out


def format_info(rep: dict[str, Any]) -> str:
    """The report as lines of text."""
    pk = ", ".join(f"{k} {v}" for k, v in rep["packages"].items() if v is not None)
    missing = [k for k, v in rep["packages"].items() if v is None]
    j, e, nc = rep["jax"], rep["engine"], rep["numba_cache"]
    lines = [f"hybrid-inverter {rep['hybrid_inverter']} on Python {rep['python']}, "
             f"{rep['platform']}, {rep['cpus']} CPUs",
             f"packages: {pk}" + (f" (not installed: {', '.join(missing)})" if missing else ""),
             f"JAX: backend {j['backend']}, devices {', '.join(j['devices'])}, float64 "
             f"{'on' if j['float64'] else 'OFF'}"
             + (f", plugins {', '.join(j['plugins'])}" if j["plugins"] else ""),
             f"engine auto -> {e['auto']}: {e['why']}",
             f"the xla and pallas engines shard a batch over {j['local_devices']} local "
             f"device{'s' if j['local_devices'] != 1 else ''}; numba runs "
             f"{e['threads']} thread{'s' if e['threads'] != 1 else ''}"]
    if nc["available"]:
        if nc["writable"]:
            lines.append(f"numba cache: {nc['dir']} ({nc['kernels']} kernels of these "
                         f"sources, {nc['stale_kernels']} of older ones)")
        else:
            lines.append("numba cache: none (no writable place; set NUMBA_CACHE_DIR): the "
                         "kernels compile in every process")
    else:
        lines.append("numba: not installed (the CPU runs the xla engine)")
    if "pallas_cuda" in rep:
        pc = rep["pallas_cuda"]
        lines.append("Pallas kernel for CUDA: " + (
            f"lowers to one Triton kernel ({pc['kernel']}, with and without a trace)"
            if pc["lowers"] else f"does NOT lower: {pc['error'] or 'no Triton kernel'}"))
    return "\n".join(lines)
