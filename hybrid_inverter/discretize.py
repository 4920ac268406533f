"""Exact zero-order-hold discretization, batched over parameters.

Between samples the plant is LTI with u held, so over one period dt

    [[A_d, B_d], [0, 1]] = expm([[A, B], [0, 0]] dt)

gives x_{k+1} = A_d x_k + B_d u_k with no integration error.  The oscillator advances by
the exact rotation expm(Theta dt) = [[cos(omega dt), sin(omega dt)], [-sin, cos]].
"""

from __future__ import annotations

import jax.numpy as jnp
from jax.scipy.linalg import expm

from . import _x64  # noqa: F401

__all__ = ["zoh", "rotation"]


def zoh(A, B, dt):
    """ZOH of dx/dt = A x + B u over ``dt``.

    Args:
        A: ``S + (n, n)`` state matrices.
        B: ``S + (n,)`` input vectors.
        dt: scalar or ``S`` sampling periods.

    Returns:
        ``(A_d, B_d)`` with shapes ``S + (n, n)`` and ``S + (n,)``.
    """
    A = jnp.asarray(A, jnp.float64)
    B = jnp.asarray(B, jnp.float64)
    n = A.shape[-1]
    batch = jnp.broadcast_shapes(A.shape[:-2], B.shape[:-1], jnp.shape(dt))
    A = jnp.broadcast_to(A, batch + (n, n))
    B = jnp.broadcast_to(B, batch + (n,))
    dt = jnp.broadcast_to(jnp.asarray(dt, jnp.float64), batch)
    M = jnp.zeros(batch + (n + 1, n + 1), jnp.float64)
    M = M.at[..., :n, :n].set(A).at[..., :n, n].set(B)
    E = expm(M * dt[..., None, None])
    return E[..., :n, :n], E[..., :n, n]


def rotation(omega, dt):
    """Exact one-step oscillator rotation: ``(cos(omega dt), sin(omega dt))``, shape ``S``."""
    wdt = jnp.asarray(omega, jnp.float64) * jnp.asarray(dt, jnp.float64)
    return jnp.cos(wdt), jnp.sin(wdt)
