"""The witness of how sharp a disturbance-robust certificate of the sampled law can be
(DESIGN.md 5.7): a held disturbance within the certificate's bound |w| <= V_m ||Gamma||
that drives the sampled loop's error far above what the true reference gives."""

import numpy as np
import pytest
from scipy.linalg import expm, solve_continuous_lyapunov

from hybrid_inverter import ParameterError, Params, simulate
from hybrid_inverter.analysis.robust_floor import LEVEL, robust_floor


def test_table_one_admits_a_disturbance_within_the_bound_that_holds_the_error_near_149_V():
    r = robust_floor(Params.create(f_s=1e5), t_end=1.5)
    assert r.w_max <= r.u_bar * (1 + 1e-15)  # the disturbance keeps the certificate's bound
    assert r.u_bar == pytest.approx(0.2478, abs=1e-4)
    assert 140.0 < r.floor < 160.0
    np.testing.assert_allclose(r.per_period[-10:], r.floor, rtol=1e-4)  # settled there
    # with the true reference (a sinusoid, not the worst disturbance) the same law at the
    # same rate stays far below it (4.9 V; at 1 MHz 0.68 V against the same floor)
    true = simulate(Params.create(f_s=1e5, t_end=0.3, start="reference")).metrics
    assert float(true["tracking_error"]) < r.floor / 20


def test_the_floor_scales_with_the_bound_and_reaches_the_law_at_any_rate():
    base = robust_floor(Params.create(f_s=1e5), t_end=1.5).floor
    small = robust_floor(Params.create(f_s=1e5, V_m=17.7), t_end=1.5).floor
    assert small == pytest.approx(base / 10, rel=0.01)
    assert robust_floor(Params.create(f_s=2e5), t_end=1.5).floor == pytest.approx(base,
                                                                                rel=1e-3)


def test_its_trajectory_is_the_sampled_loop_written_out_here():
    # the same witness with scipy's expm and NumPy, sample by sample (1,000 periods' worth
    # would take minutes: 0.05 s at 100 kHz), to 1e-9
    R, L, C, V, f_s = 50.0, 450e-6, 2.5e-3, 1200.0, 1e5
    A = np.array([[-1 / (R * C), 1 / C], [-1 / L, 0.0]])
    B = np.array([0.0, V / (2 * L)])
    P = solve_continuous_lyapunov(A.T, -np.eye(2))
    K = B @ P
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = A, B
    E = expm(M / f_s)
    Ad, Bd = E[:2, :2], E[:2, 2]
    g = K @ Bd
    omega = 2 * np.pi * 60
    u_bar = 177.0 * np.linalg.norm(2 / V * np.array([1 - omega**2 * L * C, omega * L / R]))
    r = robust_floor(Params.create(f_s=f_s), t_end=0.05)
    e, peak = np.zeros(2), np.zeros(r.per_period.size + 1)
    period = round(f_s / 60)
    for k in range(int(0.05 * f_s)):
        s = K @ e
        u = -1.0 if s >= 0 else 1.0
        y = Ad @ e + Bd * u
        target = (LEVEL - 1) * g if s >= 0 else LEVEL * g
        e = y - Bd * np.clip((K @ y - target) / g, -u_bar, u_bar)
        peak[k // period] = max(peak[k // period], abs(e[0]))
    np.testing.assert_allclose(r.per_period, peak[:r.per_period.size], rtol=1e-9)


@pytest.mark.parametrize("kw,field", [({"delay": 1}, "delay"), ({"load": "rectifier"}, "load"),
                                      ({"R_hat": 80.0}, "R_hat"), ({"noise_v": 1.0}, "noise_v"),
                                      ({"controller": "feedforward"}, "controller"),
                                      ({"n_inverters": 2}, "n_inverters"),
                                      ({"R": [40.0, 50.0]}, "one system")])
def test_what_it_does_not_cover_is_a_one_line_error(kw, field):
    with pytest.raises(ParameterError, match=field) as err:
        robust_floor(Params.create(f_s=1e5, **kw), t_end=0.01)
    assert "\n" not in str(err.value)
