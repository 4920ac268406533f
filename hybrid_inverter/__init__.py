"""hybrid_inverter: batch simulator and certificates for the hybrid switching law
u = -sign(B^T P e) of the half-bridge inverter (Colón-Reyes et al.).

Importing the package turns on float64 in JAX (``jax_enable_x64``).  The names below are
loaded on first use, so the command line's ``--help`` does not wait for JAX.
"""

from . import _x64  # noqa: F401  (must come first: float64 before any array)
from ._version import __version__

__all__ = ["Params", "ParameterError", "SimulationResult", "simulate", "__version__"]

_LAZY = {"Params": "params", "ParameterError": "params", "SimulationResult": "simulate",
         "simulate": "simulate"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
