"""The sampled law's sigma is a first-order sigma-delta modulator (DESIGN.md 5.7): the
identity holds at every sample, and the error splits exactly into the reference's periodic
response and a filter of the modulator's rotation sequence."""

import numpy as np
import pytest

from hybrid_inverter import ParameterError, Params, simulate
from hybrid_inverter.analysis import sigma_delta as sd
from hybrid_inverter.analysis.robust_floor import sampled_system


# rel: how close the loop here and the simulator's are.  Where sigma falls within rounding
# of 0, the two (sigma from e here, from x and z there) can decide a sample differently,
# and the rotation's phase is neutral (an isometry): the difference stays (R = 2 ohm).
@pytest.mark.parametrize("kw, rel", [({}, 1e-8), ({"f_s": 1e5, "t_end": 1.0}, 1e-8),
                                     ({"load": "RL", "L_o": 0.02, "t_end": 0.5}, 1e-8),
                                     ({"load": "RLC", "r_L": 0.1, "t_end": 0.5}, 1e-8),
                                     ({"R": 2.0, "t_end": 0.5}, 1e-3)])
def test_the_identity_holds_at_every_sample_and_the_loop_is_the_simulators(kw, rel):
    params = Params.create(**kw)
    r = sd.sigma_delta(params)
    assert 0 <= r.entry < 1000 and r.exits == 0 and r.v_max < 1.0
    assert r.residual < 1e-12  # rho_{k+1} = M(rho_k + g (1 - v_{k-1})): rounding only
    assert -1.0 <= r.rho_range[0] and r.rho_range[1] < 1.0
    # the loop written out here is the simulator's: the same error over the last period
    assert r.error == pytest.approx(float(simulate(params).metrics["tracking_error"]),
                                    rel=rel)
    # the reduction's parts: the periodic response and the rotation's filter, each below
    # what the rotation-blind bound allows
    assert r.error <= r.periodic + r.sawtooth * (1 + 1e-12)
    assert r.sawtooth < r.worst


def test_the_mean_part_is_the_sampled_data_estimate_made_exact():
    # DESIGN.md 5.4's phasor estimate (sigma's mean -tau b Gamma z) and the exact periodic
    # response of the reduced recursion: within 0.1 % at 1 MHz and 100 kHz
    for f_s in (1e6, 1e5):
        params = Params.create(f_s=f_s, t_end=0.05)
        r = sd.sigma_delta(params)
        est = float(simulate(params).metrics["estimated_error_sampled"])
        assert r.periodic == pytest.approx(est, rel=1e-3)


def test_table_one_at_1_MHz_the_rotation_cancels_what_a_rotation_blind_bound_cannot():
    r = sd.sigma_delta(Params.create())  # Fig. 3: 4 s from 70 V
    assert r.error == pytest.approx(0.3847, abs=1e-4)
    assert r.periodic == pytest.approx(0.3506, abs=1e-4)
    assert r.sawtooth < 0.05  # what the rotation leaves after 4 s
    assert 250.0 < r.worst < 256.0  # g sum |G_1|: |rho| < g alone (vacuous)


def test_the_reference_response_solves_its_equation():
    params = Params.create()
    m = sampled_system(params, "test")
    n = m.A.shape[0]
    D, Sd = sd.exact_input(m.A, m.B, m.sol.Gamma, m.omega, 1.0 / m.f_s)
    h = m.K @ (m.Ad - np.eye(n))
    Pi = sd.reference_response(m.Ad, m.Bd, D, Sd, m.K, h, m.g)
    rhs = m.Ad @ Pi + np.outer(m.Bd, m.K @ D - h @ Pi) @ np.linalg.inv(Sd) / m.g - D
    np.testing.assert_allclose(Pi @ Sd, rhs, rtol=0, atol=1e-12 * np.abs(Pi).max())


def test_the_identity_check_fails_where_it_must():
    # a wrong step g: the prediction misses rho by far more than rounding
    import numba as nb

    params = Params.create(t_end=0.01)
    m = sampled_system(params, "test")
    n = m.A.shape[0]
    D, Sd = sd.exact_input(m.A, m.B, m.sol.Gamma, m.omega, 1.0 / m.f_s)
    h = m.K @ (m.Ad - np.eye(n))
    e0 = np.array([70.0, 0.0]) - m.sol.Pi @ np.array([0.0, m.V_m])
    out = nb.njit(sd._orbit)(m.Ad, m.Bd, D, m.K, h, 1.001 * m.g, e0, m.omega,
                             1.0 / m.f_s, m.V_m, 10_000, m.period, np.zeros((2, 2)),
                             sd.companion(m.Ad, m.Bd, h, m.g))
    assert out[3] / m.g > 1e-4
    # beyond the margin (V_m ||Gamma|| > 1) the modulator's input leaves (-1, 1): sigma
    # leaves the band and the identity's condition is reported as failing
    far = sd.sigma_delta(Params.create(V_m=900.0, t_end=0.05))
    assert far.v_max > 1.0 and far.exits > 0


def test_out_of_scope_is_a_one_line_parameter_error():
    for kw, field in [({"delay": 2}, "delay"), ({"load": "rectifier"}, "load"),
                      ({"R_hat": 40.0}, "R_hat")]:
        with pytest.raises(ParameterError, match=field):
            sd.sigma_delta(Params.create(**kw))
    with pytest.raises(ParameterError, match="t_end"):
        sd.sigma_delta(Params.create(), t_end=-1.0)
