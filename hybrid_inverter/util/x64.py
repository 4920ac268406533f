"""Turn on float64 in JAX before this package makes any array.

The per-step damping of the discretized plant is about 1 - 4e-6 at Table I values; in
float32 that is resolved to a few percent and the oscillator drifts over millions of
rotations, so the package never runs in float32.  Importing any module of the package
runs this first.  JAX itself is not imported here (it costs a second that ``--help`` and
a rejected input should not pay): where JAX is already loaded its config is switched,
otherwise ``JAX_ENABLE_X64`` is set, which JAX reads when it is imported.
"""

import os
import sys

if "jax" in sys.modules:
    sys.modules["jax"].config.update("jax_enable_x64", True)
else:
    os.environ["JAX_ENABLE_X64"] = "1"


def require_float64(*arrays) -> None:
    """Raise RuntimeError if any array is not float64 (float64 was switched off)."""
    import jax.numpy as jnp

    for a in arrays:
        dtype = getattr(a, "dtype", None)
        if dtype is not None and jnp.issubdtype(dtype, jnp.floating) and dtype != jnp.float64:
            raise RuntimeError(
                f"hybrid_inverter computes in float64 but got {dtype}: something turned off "
                "jax_enable_x64 after the package was imported"
            )
