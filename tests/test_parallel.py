"""Parallel inverters on one node: the circuit and the centralised law's theory."""

import numpy as np
import pytest

from hybrid_inverter import parallel, plant, theory
from hybrid_inverter.status import Status

W = 2 * np.pi * 60


@pytest.mark.parametrize("load", ["R", "RL", "RLC"])
def test_one_inverter_is_the_single_inverter_theory(load):
    values = {"R": 37.0, "L": 450e-6, "C": 2.5e-3, "V_DC": 1200.0, "L_o": 20e-3,
              "C_o": plant.C_O_DEFAULT, "r_L": 0.1}
    A, B = parallel.circuit(1, load=load, **values)
    A1, B1 = plant.circuit(plant.LOADS[plant.LOAD_NAMES.index(load)],
                           {k: np.asarray(v) for k, v in values.items()})
    np.testing.assert_allclose(A, A1, rtol=1e-15)
    np.testing.assert_allclose(B[:, 0], B1, rtol=1e-15)
    sol = parallel.solve(1, load=load, **values)
    one = theory.solve(A1, B1, W)
    np.testing.assert_allclose(sol.Pi, one.Pi, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sol.Gamma[0], one.Gamma, rtol=1e-9)
    np.testing.assert_allclose(sol.margins[0], one.margin(177.0), rtol=1e-9)


@pytest.mark.parametrize("N", [2, 4, 8])
def test_n_identical_inverters_sharing_equally_are_one_inverter_on_n_times_the_load(N):
    # with equal currents, (N C) v' = N i - v / R is C v' = i - v / (N R): each inverter
    # needs the input of one inverter on the load N R
    sol = parallel.solve(N, R=50.0, r_L=0.1)
    one = theory.solve(*plant.circuit(plant.LOADS[0], {
        "R": np.asarray(50.0 * N), "L": np.asarray(450e-6), "C": np.asarray(2.5e-3),
        "V_DC": np.asarray(1200.0), "L_o": np.asarray(0.02), "C_o": np.asarray(1e-4),
        "r_L": np.asarray(0.1)}), W)
    for j in range(N):
        np.testing.assert_allclose(sol.Gamma[j], one.Gamma, rtol=1e-9)
        np.testing.assert_allclose(sol.Pi[1 + j], one.Pi[1], rtol=1e-9)
    assert sol.predicted_stable


def test_the_regulator_equations_hold_with_unequal_filters_and_shares():
    shares = [0.5, 0.3, 0.2]
    sol = parallel.solve(3, L=[450e-6, 540e-6, 400e-6], C=[2.5e-3, 2e-3, 3e-3],
                         V_DC=[1200.0, 1100.0, 1250.0], r_L=[0.0, 0.05, 0.1], load="RL",
                         shares=shares)
    S = np.array([[0.0, W], [-W, 0.0]])
    resid = sol.Pi @ S - sol.A @ sol.Pi - sol.B @ sol.Gamma
    assert np.max(np.abs(resid)) < 1e-9 * np.max(np.abs(sol.A @ sol.Pi))
    np.testing.assert_allclose(sol.Pi[0], [1.0, 0.0])
    currents = sol.Pi[1:4]
    np.testing.assert_allclose(currents / currents.sum(axis=0), np.array(shares)[:, None] *
                               np.ones((1, 2)), rtol=1e-9)


def test_each_margin_is_the_amplitude_of_the_input_its_share_needs():
    # phasors: V = -j V_m (v = V_m sin), the node draws I = V (1/R + j omega sum C), inverter
    # j carries s_j I and needs u_j = (2 / V_DC) (V + (r_L + j omega L_j) s_j I): its
    # amplitude is V_m ||Gamma_j|| (a larger share needs more capacitive current, which
    # lowers |u_j| at Table I: 1 - omega^2 L C)
    L, C, r_L, R, V_m = [450e-6, 600e-6], [2.5e-3, 2.0e-3], [0.1, 0.2], 25.0, 177.0
    for shares in ([0.5, 0.5], [0.8, 0.2]):
        sol = parallel.solve(2, R=R, L=L, C=C, r_L=r_L, V_m=V_m, shares=shares)
        V = -1j * V_m
        current = V * (1 / R + 1j * W * sum(C))
        for j in range(2):
            u = (2 / 1200.0) * (V + (r_L[j] + 1j * W * L[j]) * shares[j] * current)
            np.testing.assert_allclose(sol.margins[j], abs(u), rtol=1e-9)
    assert not parallel.solve(2, R=R, r_L=0.1, V_m=2000.0).predicted_stable


def test_the_centralised_p_is_certified_by_cvxpy():
    sol = parallel.solve(2, L=[450e-6, 540e-6], r_L=0.1)
    cert = parallel.certify(sol)
    assert cert.certified and cert.relative_difference < 1e-6


def test_bad_circuits_are_errors_or_statuses():
    with pytest.raises(ValueError, match="n_inverters = 9 is out of range"):
        parallel.circuit(9)
    with pytest.raises(ValueError, match="L: 3 values for 2 inverters"):
        parallel.circuit(2, L=[1e-3, 2e-3, 3e-3])
    with pytest.raises(ValueError, match="shares"):
        parallel.solve(2, r_L=0.1, shares=[0.7, 0.7])
    # without resistance in the inductors a current can circulate between two bridges
    # undamped (d/dt (L_1 i_1 - L_2 i_2) depends on the inputs only): A is not Hurwitz,
    # Theorem 1's argument does not apply: a status, no numbers
    sol = parallel.solve(2, r_L=0.0)
    assert sol.status == Status.NOT_HURWITZ and not sol.predicted_stable
    assert np.all(np.isnan(sol.margins))
    assert parallel.solve(2, r_L=[0.0, 0.1]).status == Status.OK
