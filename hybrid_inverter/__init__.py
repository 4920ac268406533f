"""hybrid_inverter: batch simulator and certificates for the hybrid switching law
u = -sign(B^T P e) of the half-bridge inverter (Colón-Reyes et al.).

Importing the package turns on float64 in JAX (``jax_enable_x64``).
"""

from . import _x64  # noqa: F401  (must come first: float64 before any array)
from ._version import __version__
from .params import ParameterError, Params
from .simulate import SimulationResult, simulate

__all__ = ["Params", "ParameterError", "SimulationResult", "simulate", "__version__"]
