"""The exact ZOH against scipy's expm and a fine high-order integration."""

import numpy as np
import scipy.integrate
import scipy.linalg
from conftest import RTOL_EXPM, RTOL_ODE

from hybrid_inverter.model import closed_form as model
from hybrid_inverter.model import discretize

RNG = np.random.default_rng(7)


def _random_plants(n):
    return (RNG.uniform(1.0, 200.0, n), RNG.uniform(50e-6, 5e-3, n),
            RNG.uniform(50e-6, 10e-3, n), RNG.uniform(100.0, 2000.0, n),
            10.0 ** RNG.uniform(-7, -4, n))


def test_batched_zoh_matches_scipy_expm():
    R, L, C, V_DC, dt = _random_plants(48)
    A = model.A_matrix(R, L, C)
    B = model.B_vector(L, V_DC)
    Ad, Bd = discretize.zoh(A, B, dt)
    assert Ad.shape == (48, 2, 2) and Bd.shape == (48, 2)
    for j in range(48):
        M = np.zeros((3, 3))
        M[:2, :2] = np.asarray(A[j])
        M[:2, 2] = np.asarray(B[j])
        E = scipy.linalg.expm(M * dt[j])
        np.testing.assert_allclose(np.asarray(Ad[j]), E[:2, :2], rtol=RTOL_EXPM, atol=1e-15)
        np.testing.assert_allclose(np.asarray(Bd[j]), E[:2, 2], rtol=RTOL_EXPM,
                                   atol=RTOL_EXPM * np.max(np.abs(E[:2, 2])))


def test_zoh_matches_fine_integration_with_u_held():
    R, L, C, V_DC, dt = 50.0, 450e-6, 2.5e-3, 1200.0, 1e-6
    A = np.asarray(model.A_matrix(R, L, C))
    B = np.asarray(model.B_vector(L, V_DC))
    Ad, Bd = (np.asarray(x) for x in discretize.zoh(A, B, dt))
    x0 = np.array([70.0, -3.0])
    for u in (+1.0, -1.0):
        # 50 samples with u held, integrated as one continuous interval
        n = 50
        sol = scipy.integrate.solve_ivp(lambda t, x, u=u: A @ x + B * u, (0.0, n * dt), x0,
                                        method="DOP853", rtol=1e-13, atol=1e-12)
        x = x0.copy()
        for _ in range(n):
            x = Ad @ x + Bd * u
        np.testing.assert_allclose(x, sol.y[:, -1], rtol=RTOL_ODE)


def test_zoh_is_exact_where_forward_euler_is_not():
    """Over 1 ms at 1 MHz forward Euler drifts measurably; the ZOH agrees with expm."""
    R, L, C, V_DC, dt = 50.0, 450e-6, 2.5e-3, 1200.0, 1e-6
    A = np.asarray(model.A_matrix(R, L, C))
    B = np.asarray(model.B_vector(L, V_DC))
    Ad, Bd = (np.asarray(x) for x in discretize.zoh(A, B, dt))
    x_zoh = np.array([70.0, 0.0])
    x_eul = x_zoh.copy()
    for _ in range(1000):
        x_zoh = Ad @ x_zoh + Bd
        x_eul = x_eul + dt * (A @ x_eul + B)
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = A, B
    exact = (scipy.linalg.expm(M * 1e-3) @ np.array([70.0, 0.0, 1.0]))[:2]
    np.testing.assert_allclose(x_zoh, exact, rtol=1e-11)
    assert np.max(np.abs(x_eul - exact) / np.abs(exact)) > 1e-5


def test_rotation_is_the_exact_oscillator_step():
    w, dt = 120 * np.pi, 1e-6
    c, s = (float(x) for x in discretize.rotation(w, dt))
    E = scipy.linalg.expm(np.asarray(model.Theta_matrix(w)) * dt)
    np.testing.assert_allclose(np.array([[c, s], [-s, c]]), E, rtol=1e-15, atol=1e-18)
