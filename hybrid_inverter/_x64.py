"""Turn on float64 in JAX before this package makes any array.

The per-step damping of the discretized plant is about 1 - 4e-6 at Table I values; in
float32 that is resolved to a few percent and the oscillator drifts over millions of
rotations, so the package never runs in float32.  Importing any module of the package
runs this first.
"""

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)


def require_float64(*arrays) -> None:
    """Raise RuntimeError if any array is not float64 (float64 was switched off)."""
    for a in arrays:
        dtype = getattr(a, "dtype", None)
        if dtype is not None and jnp.issubdtype(dtype, jnp.floating) and dtype != jnp.float64:
            raise RuntimeError(
                f"hybrid_inverter computes in float64 but got {dtype}: something turned off "
                "jax_enable_x64 after the package was imported"
            )
