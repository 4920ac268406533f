"""The quasi-sliding band's certified bound (hybrid_inverter.analysis.band): its lemmas
checked on their own, the bound against every sample of runs, and the cases where it must
fail or say it has no certificate."""

import dataclasses

import numpy as np
import pytest

from hybrid_inverter import ParameterError, Params
from hybrid_inverter.analysis import band as bd
from hybrid_inverter.analysis import sigma_delta as sd
from hybrid_inverter.analysis.robust_floor import sampled_system
from hybrid_inverter.model import certificate


def _M(y, g):  # y reduced into [-g, g) modulo 2g
    return y - 2.0 * g * np.floor((y + g) / (2.0 * g))


def test_a_pair_of_the_rotation_sums_to_at_most_g_times_one_plus_v():
    rng = np.random.default_rng(3)
    g = 2.5
    rho = rng.uniform(-g, g, 200_000)
    v = rng.uniform(-0.999, 0.999, rho.size)
    nxt = _M(rho + g * (1.0 - v), g)
    ratio = np.abs(rho + nxt) / (g * (1.0 + np.abs(v)))
    assert ratio.max() <= 1.0 + 1e-12
    assert ratio.max() > 0.999  # and it is reached: the lemma is sharp


def test_the_error_splits_exactly_into_the_transient_and_the_filter_of_rho():
    # Lemma 1 along a run, against the loop written out here: eps_k = Y_k + sum r rho
    params = Params.create(R=10.0)
    m, D, h, Pi_s, C = sd.reduction(params, "test")
    n = m.A.shape[0]
    steps, dt = 3000, 1.0 / m.f_s
    z = m.V_m * np.stack([np.sin(m.omega * dt * np.arange(steps)),
                          np.cos(m.omega * dt * np.arange(steps))], axis=1)
    e = np.zeros((steps, n))
    e[0] = np.array([70.0, 0.0]) - m.sol.Pi @ z[0]
    for k in range(steps - 1):
        u = -1.0 if m.K @ e[k] >= 0 else 1.0
        e[k + 1] = m.Ad @ e[k] + m.Bd * u - D @ z[k]
    sigma = e @ m.K
    v = (z @ D.T @ m.K - e @ h) / m.g
    rho = np.r_[np.nan, sigma[1:] + m.g * v[:-1]]
    eps = e - z @ Pi_s.T
    k0 = 5
    r = np.zeros((steps, n))  # the filter: response to rho = delta_0
    r[0] = m.Bd / m.g
    X = C @ np.r_[r[0], np.zeros(n)] - np.r_[m.Bd / m.g, np.zeros(n)]
    for j in range(1, steps):
        r[j] = X[:n]
        X = C @ X
    Y = C @ np.r_[eps[k0], eps[k0 - 1]] - np.r_[m.Bd / m.g, np.zeros(n)] * rho[k0]
    worst = 0.0
    for k in range(k0 + 1, steps):
        conv = sum(r[k - i] * rho[i] for i in range(k0 + 1, k + 1))
        worst = max(worst, np.abs(eps[k] - Y[:n] - conv).max())
        Y = C @ Y
    assert worst <= 1e-9 * np.abs(eps).max()


def test_the_tail_from_the_eigenvalues_matches_the_long_sum():
    m, _, h, _, C = sd.reduction(Params.create(), "test")
    b = bd.band_bound(Params.create())
    slow = 1.0 - np.sort(np.abs(np.linalg.eigvals(C)))[-2]
    N = int(40.0 / slow)
    head, _ = sd.jit(sd.impulse_sums)(m.Ad, m.Bd, h, m.g, N + N % 2)
    long = {"S": head[0, 1], "S'": head[0, 2], "S_h": head[1, 1], "S'_h": head[1, 2]}
    for key, value in long.items():
        assert value <= b.sums[key]  # the certificate's sum (head + tail) bounds it
        assert b.sums[key] == pytest.approx(value, rel=1e-6)


@pytest.mark.parametrize("kw", [
    {"t_end": 0.5},  # Fig. 3's start, 70 V
    {"t_end": 0.3, "start": "reference"},
    {"R": 2.0, "t_end": 0.3},
    {"load": "RL", "t_end": 0.3},
    {"load": "RLC", "r_L": 0.1, "t_end": 0.3},
    {"f_s": 1e7, "t_end": 0.03},
    {"V_m": 17.7, "t_end": 0.3},
    {"R": 2.0, "V_m": 300.0, "t_end": 0.3},
])
def test_the_bound_holds_at_every_sample_of_a_run(kw):
    c = bd.band_check(Params.create(**kw))
    assert c.k0 >= 1 and c.exits == 0
    assert c.v_max <= c.v_bar < 1.0
    assert c.excess <= c.bound and c.holds


def test_the_check_fails_a_bound_too_small_and_where_there_is_no_certificate():
    params = Params.create(R=2.0, t_end=0.2)
    b = bd.band_bound(params)
    small = dataclasses.replace(b, periodic=0.0, sums={**b.sums, "S": 0.0, "S'": 0.0,
                                                        "G*": 0.0})
    c = bd.band_check(params, band=small)
    assert c.excess > c.bound and not c.holds
    # at 100 kHz and 20 kHz the modulator's input is not proved to stay below 1: no bound
    for f_s in (1e5, 2e4):
        none = bd.band_bound(Params.create(f_s=f_s))
        assert none.status == "not certified" and none.v_bar >= 1.0
        assert not np.isfinite(none.error) and "|v|" in none.reason
        assert not bd.band_check(Params.create(f_s=f_s, t_end=0.05), band=none).holds


def test_the_bound_is_sharper_than_the_lyapunov_certificate_and_certifies_more():
    table = {(): (199.0, 201.0), (("R", 2.0),): (9.2, 9.4),
             (("load", "RLC"), ("r_L", 0.1)): (10.8, 11.0), (("f_s", 1e7),): (26.0, 26.7)}
    for kw, (lo, hi) in table.items():
        params = Params.create(**dict(kw))
        b = bd.band_bound(params)
        assert lo <= b.error <= hi
        m = sampled_system(params, "test")
        lyap = certificate.sampled_bound(m.A[None], m.B[None], m.sol.P[None], m.u_bar,
                                         1.0 / m.f_s).error[0]
        assert b.error < lyap / 4
    assert bd.band_bound(Params.create()).status == "vacuous"  # 200 V > V_m = 177 V
    assert bd.band_bound(Params.create(f_s=1e7)).status == "certified"


# a reviewer's counterexamples: an eigenvalue at -1.0000015 (behind the eigenvalue 1 in the
# sorted moduli), and g = K B_d < 0; both were "certified" with a negative bound
_UNSTABLE = dict(load="R", R=0.6495927943669765, L=4.986958728378778e-05,
                 C=6.556180068420559e-05, f_s=908.2208857728311, alpha=0.14322716445927897,
                 V_m=209.67598534838578)
_NEGATIVE_G = dict(load="RL", R=440.52412786142196, L=1.4816945909489823e-05,
                   C=0.00030067982011612175, f_s=2386.5364161745815,
                   alpha=0.9669833179949968, V_m=64.73644565897266,
                   L_o=0.0010763299706772827)


@pytest.mark.parametrize("kw, why", [(_UNSTABLE, "not stable"), (_NEGATIVE_G, "not positive")])
def test_no_certificate_where_the_recursion_is_unstable_or_g_is_negative(kw, why):
    b = bd.band_bound(Params.create(**kw))
    assert b.status == "not certified" and why in b.reason and not np.isfinite(b.error)
    assert not bd.band_check(Params.create(**kw, t_end=0.05), band=b).certified


@pytest.mark.parametrize("kw, field", [({"delay": 1}, "delay"), ({"dwell": 3}, "dwell"),
                                       ({"load": "rectifier"}, "load"),
                                       ({"R_hat": 40.0}, "R_hat")])
def test_out_of_scope_is_a_one_line_parameter_error(kw, field):
    with pytest.raises(ParameterError, match=field):
        bd.band_bound(Params.create(**kw))
