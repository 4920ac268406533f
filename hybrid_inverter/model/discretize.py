"""Exact zero-order-hold discretization, batched over parameters.

Between samples the plant is LTI with u held, so over one period dt

    [[A_d, B_d], [0, 1]] = expm([[A, B], [0, 0]] dt)

gives x_{k+1} = A_d x_k + B_d u_k with no integration error.  The oscillator advances by
the exact rotation expm(Theta dt) = [[cos(omega dt), sin(omega dt)], [-sin, cos]].  This is
set-up on the host (SciPy's batched Pade expm, no JAX: a run on the numba engine never
imports JAX).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["zoh", "rotation", "period_samples", "period_exact"]


def zoh(A, B, dt):
    """ZOH of dx/dt = A x + B u over ``dt``.

    Args:
        A: ``S + (n, n)`` state matrices.
        B: ``S + (n,)`` input vectors.
        dt: scalar or ``S`` sampling periods.

    Returns:
        ``(A_d, B_d)`` with shapes ``S + (n, n)`` and ``S + (n,)``.
    """
    from scipy.linalg import expm

    A = np.asarray(A, np.float64)
    B = np.asarray(B, np.float64)
    n = A.shape[-1]
    batch = np.broadcast_shapes(A.shape[:-2], B.shape[:-1], np.shape(dt))
    M = np.zeros(batch + (n + 1, n + 1))
    M[..., :n, :n] = A
    M[..., :n, n] = B
    E = expm(M * np.broadcast_to(np.asarray(dt, np.float64), batch)[..., None, None])
    return E[..., :n, :n], E[..., :n, n]


def rotation(omega, dt):
    """Exact one-step oscillator rotation: ``(cos(omega dt), sin(omega dt))``, shape ``S``."""
    wdt = np.asarray(omega, np.float64) * np.asarray(dt, np.float64)
    return np.cos(wdt), np.sin(wdt)


def period_samples(f_s, omega) -> np.ndarray:
    """Samples per reference period, round(2 pi f_s / omega) (at least 1), int64."""
    return np.maximum(1, np.rint(2.0 * math.pi * np.asarray(f_s) / np.asarray(omega))
                      ).astype(np.int64)


def period_exact(f_s, omega) -> np.ndarray:
    """Samples per reference period, 2 pi f_s / omega, not rounded (the fit's weights)."""
    return 2.0 * math.pi * np.asarray(f_s, np.float64) / np.asarray(omega, np.float64)
