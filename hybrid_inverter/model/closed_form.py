"""The paper's continuous-time model, in closed form, batched over parameter arrays.

State x = [v_C, i_L], input u in {+1, -1}, oscillator z = V_m [sin(omega t), cos(omega t)]:

    dx/dt = A x + B u,      dz/dt = Theta z,      x_ref = Pi z,
    Pi Theta = A Pi + B Gamma,                    e = x - x_ref,
    de/dt = A e + B (u - Gamma z).

Every function takes scalars or arrays that broadcast together and returns arrays with
the batch shape ``S`` in front: matrices are ``S + (2, 2)``, vectors ``S + (2,)``.

Errata corrected here (see the README):

* Gamma = (2 / V_DC) [1 - omega^2 L C, omega L / R]; the paper prints the entries swapped.
* The (2,2) entry of A^T P + P A is 2 p12 / C (printed 2 p12 / L); the closed-form P is right.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..util import x64 as _x64  # noqa: F401  (float64 before any array is made)

__all__ = [
    "A_matrix",
    "B_vector",
    "Theta_matrix",
    "Pi_matrix",
    "Gamma_vector",
    "P_closed_form",
    "switching_gains",
    "predicted_margin",
    "predicted_stable",
]


def _f64(*xs):
    xs = [jnp.asarray(x, dtype=jnp.float64) for x in xs]
    return jnp.broadcast_arrays(*xs)


def _mat(a11, a12, a21, a22):
    return jnp.stack([jnp.stack([a11, a12], -1), jnp.stack([a21, a22], -1)], -2)


def A_matrix(R, L, C):
    """Plant matrix A = [[-1/(R C), 1/C], [-1/L, 0]], shape ``S + (2, 2)``."""
    R, L, C = _f64(R, L, C)
    return _mat(-1.0 / (R * C), 1.0 / C, -1.0 / L, jnp.zeros_like(R))


def B_vector(L, V_DC):
    """Input vector B = [0, V_DC / (2 L)], shape ``S + (2,)``."""
    L, V_DC = _f64(L, V_DC)
    return jnp.stack([jnp.zeros_like(L), V_DC / (2.0 * L)], -1)


def Theta_matrix(omega):
    """Oscillator generator Theta = [[0, omega], [-omega, 0]], shape ``S + (2, 2)``."""
    (omega,) = _f64(omega)
    zero = jnp.zeros_like(omega)
    return _mat(zero, omega, -omega, zero)


def Pi_matrix(R, C, omega):
    """Reference map x_ref = Pi z, Pi = [[1, 0], [1/R, omega C]], shape ``S + (2, 2)``."""
    R, C, omega = _f64(R, C, omega)
    return _mat(jnp.ones_like(R), jnp.zeros_like(R), 1.0 / R, omega * C)


def Gamma_vector(R, L, C, V_DC, omega):
    """Corrected Gamma = (2/V_DC) [1 - omega^2 L C, omega L / R], shape ``S + (2,)``.

    It is the unique row with Pi Theta = A Pi + B Gamma; V_DC/2 * Gamma z is the average
    bridge voltage the reference needs, L di_ref/dt + v_ref.
    """
    R, L, C, V_DC, omega = _f64(R, L, C, V_DC, omega)
    k = 2.0 / V_DC
    return jnp.stack([k * (1.0 - omega**2 * L * C), k * omega * L / R], -1)


def P_closed_form(R, L, C, alpha=1.0):
    """Closed-form solution of A^T P + P A = -alpha I, shape ``S + (2, 2)``.

    P = alpha/2 [[R C + R C^2 / L, -C], [-C, R L + L / R + R C]].
    """
    R, L, C, alpha = _f64(R, L, C, alpha)
    h = 0.5 * alpha
    p11 = h * (R * C + R * C**2 / L)
    p12 = -h * C
    p22 = h * (R * L + L / R + R * C)
    return _mat(p11, p12, p12, p22)


def switching_gains(R_hat, L_hat, C_hat, V_DC, alpha=1.0):
    """Row g = B^T P of the controller's model, shape ``S + (2,)``.

    The switching law is u = -sign(g e) with sign(0) = +1; since g is a positive
    multiple of [p12, p22], alpha scales g and leaves every decision unchanged.
    """
    P = P_closed_form(R_hat, L_hat, C_hat, alpha)
    B = B_vector(L_hat, V_DC)
    return jnp.einsum("...i,...ij->...j", B, P)


def predicted_margin(R, L, C, V_DC, V_m, omega):
    """Theorem 1's quantity V_m ||Gamma||_2: the peak duty the reference needs, shape ``S``."""
    G = Gamma_vector(R, L, C, V_DC, omega)
    (V_m,) = _f64(V_m)
    return V_m * jnp.linalg.norm(G, axis=-1)


def predicted_stable(R, L, C, V_DC, V_m, omega):
    """Theorem 1's sufficient condition (A is Hurwitz for R, L, C > 0): margin < 1."""
    return predicted_margin(R, L, C, V_DC, V_m, omega) < 1.0

