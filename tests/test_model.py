"""The continuous-time model against identities, closed forms and scipy."""

import numpy as np
import pytest
import scipy.linalg
from conftest import RTOL_IDENTITY

from hybrid_inverter.model import closed_form as model

RNG = np.random.default_rng(20260101)


def random_params(n=64):
    return dict(
        R=RNG.uniform(1.0, 200.0, n),
        L=RNG.uniform(50e-6, 5e-3, n),
        C=RNG.uniform(50e-6, 10e-3, n),
        V_DC=RNG.uniform(100.0, 2000.0, n),
        omega=RNG.uniform(10.0, 5000.0, n),
    )


def test_pi_theta_identity_with_corrected_gamma():
    p = random_params()
    A = model.A_matrix(p["R"], p["L"], p["C"])
    B = model.B_vector(p["L"], p["V_DC"])
    Pi = model.Pi_matrix(p["R"], p["C"], p["omega"])
    Th = model.Theta_matrix(p["omega"])
    G = model.Gamma_vector(p["R"], p["L"], p["C"], p["V_DC"], p["omega"])
    lhs = Pi @ Th
    rhs = A @ Pi + B[..., :, None] * G[..., None, :]
    scale = np.max(np.abs(lhs), axis=(-1, -2), keepdims=True)
    np.testing.assert_allclose(lhs / scale, rhs / scale, rtol=0, atol=RTOL_IDENTITY)


def test_printed_gamma_fails_the_identity():
    """The paper's printed Gamma (entries swapped) does not satisfy Pi Theta = A Pi + B Gamma."""
    R, L, C, V_DC, w = 50.0, 450e-6, 2.5e-3, 1200.0, 120 * np.pi
    printed = (2 / V_DC) * np.array([w * L / R, 1 - w**2 * L * C])
    A = np.asarray(model.A_matrix(R, L, C))
    B = np.asarray(model.B_vector(L, V_DC))
    Pi = np.asarray(model.Pi_matrix(R, C, w))
    residual = Pi @ np.asarray(model.Theta_matrix(w)) - (A @ Pi + np.outer(B, printed))
    assert np.max(np.abs(residual)) > 1.0
    # ... while the norm, and so Theorem 1's condition, is the same.
    corrected = np.asarray(model.Gamma_vector(R, L, C, V_DC, w))
    assert np.linalg.norm(printed) == pytest.approx(np.linalg.norm(corrected), rel=1e-15)


def test_gamma_is_the_average_bridge_voltage_the_reference_needs():
    """V_DC/2 Gamma z(t) = L di_ref/dt + v_ref for z = V_m [sin wt, cos wt]."""
    p = random_params(8)
    V_m = 177.0
    t = np.linspace(0.0, 0.05, 101)[:, None]
    w = p["omega"]
    z = V_m * np.stack([np.sin(w * t), np.cos(w * t)], -1)  # (t, n, 2)
    G = np.asarray(model.Gamma_vector(p["R"], p["L"], p["C"], p["V_DC"], w))
    bridge = 0.5 * p["V_DC"] * np.einsum("tni,ni->tn", z, G)
    v_ref = V_m * np.sin(w * t)
    di_ref = V_m * (w * np.cos(w * t) / p["R"] - w**2 * p["C"] * np.sin(w * t))
    needed = p["L"] * di_ref + v_ref
    np.testing.assert_allclose(bridge, needed, rtol=1e-10, atol=1e-9 * V_m)


def test_closed_form_P_solves_the_lyapunov_equation():
    p = random_params()
    alpha = RNG.uniform(0.1, 10.0, p["R"].shape)
    A = np.asarray(model.A_matrix(p["R"], p["L"], p["C"]))
    P = np.asarray(model.P_closed_form(p["R"], p["L"], p["C"], alpha))
    lhs = np.swapaxes(A, -1, -2) @ P + P @ A
    target = -alpha[:, None, None] * np.eye(2)
    scale = np.max(np.abs(np.swapaxes(A, -1, -2)[..., :, :, None] * P[..., None, :, :]),
                   axis=(-1, -2, -3))[:, None, None]
    np.testing.assert_allclose(lhs / scale, target / scale, rtol=0, atol=1e-13)
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_printed_lyapunov_entry_is_wrong():
    """The (2,2) entry of A^T P + P A is 2 p12 / C, not 2 p12 / L as printed."""
    R, L, C = 50.0, 450e-6, 2.5e-3
    P = np.asarray(model.P_closed_form(R, L, C, 1.0))
    A = np.asarray(model.A_matrix(R, L, C))
    M = A.T @ P + P @ A
    assert M[1, 1] == pytest.approx(2 * P[0, 1] / C, rel=1e-12)
    assert abs(M[1, 1] - 2 * P[0, 1] / L) > 1.0


def test_closed_form_P_matches_scipy_lyapunov_solver():
    p = random_params(32)
    for R, L, C in zip(p["R"], p["L"], p["C"], strict=True):
        A = np.asarray(model.A_matrix(R, L, C))
        ref = scipy.linalg.solve_continuous_lyapunov(A.T, -np.eye(2))
        P = np.asarray(model.P_closed_form(R, L, C, 1.0))
        np.testing.assert_allclose(P, ref, rtol=1e-8, atol=1e-12 * np.max(np.abs(ref)))


def test_A_is_hurwitz_for_passive_parameters():
    p = random_params()
    eig = np.linalg.eigvals(np.asarray(model.A_matrix(p["R"], p["L"], p["C"])))
    assert np.all(eig.real < 0)


def test_predicted_margin_table_I_and_cutoffs():
    margin = float(model.predicted_margin(50.0, 450e-6, 2.5e-3, 1200.0, 177.0, 120 * np.pi))
    w = 120 * np.pi
    expected = 177.0 * (2 / 1200.0) * np.hypot(1 - w**2 * 450e-6 * 2.5e-3, w * 450e-6 / 50.0)
    assert margin == pytest.approx(expected, rel=1e-14)
    assert 0.24 < margin < 0.26
    assert bool(model.predicted_stable(50.0, 450e-6, 2.5e-3, 1200.0, 177.0, w))
    # The V_m cutoff at 60 Hz is V_m = 177 / margin (about 714 V).
    cutoff = 177.0 / margin
    assert bool(model.predicted_stable(50.0, 450e-6, 2.5e-3, 1200.0, 0.999 * cutoff, w))
    assert not bool(model.predicted_stable(50.0, 450e-6, 2.5e-3, 1200.0, 1.001 * cutoff, w))


def test_model_functions_batch_and_broadcast():
    R = np.linspace(10, 90, 5)[:, None]
    w = np.linspace(100, 3000, 7)[None, :]
    m = model.predicted_margin(R, 450e-6, 2.5e-3, 1200.0, 177.0, w)
    assert m.shape == (5, 7)
    single = model.predicted_margin(float(R[2, 0]), 450e-6, 2.5e-3, 1200.0, 177.0,
                                    float(w[0, 3]))
    assert float(m[2, 3]) == pytest.approx(float(single), rel=1e-15)
    assert model.P_closed_form(R, 450e-6, 2.5e-3).shape == (5, 1, 2, 2)


def test_switching_gains_are_B_transpose_P():
    g = np.asarray(model.switching_gains(50.0, 450e-6, 2.5e-3, 1200.0, 2.0))
    P = np.asarray(model.P_closed_form(50.0, 450e-6, 2.5e-3, 2.0))
    B = np.asarray(model.B_vector(450e-6, 1200.0))
    np.testing.assert_allclose(g, B @ P, rtol=1e-15)
