"""The measurement noise and the online load estimator (an unknown load)."""

import math

import numpy as np
import pytest

from hybrid_inverter import Params, simulate
from hybrid_inverter.layers import estimator, noise
from hybrid_inverter.sim import program
from hybrid_inverter.sim.scenario import (
    Event,
    Scenario,
    ScenarioError,
    parse_scenario,
    run_scenario,
)

V_M = 177.0
OMEGA = 2 * math.pi * 60


# -- noise ------------------------------------------------------------------------------------

def _splitmix64(z):  # the reference algorithm, in Python integers
    m = 2**64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) % m
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) % m
    return z ^ (z >> 31)


def test_the_hash_is_splitmix64_with_wrapping_arithmetic():
    z = np.array([0, 1, 12345, 2**63 + 5, 2**64 - 1], dtype=np.uint64)
    with np.errstate(over="ignore"):
        got = noise.splitmix64(z)
    assert [int(x) for x in got] == [_splitmix64(int(x)) for x in z]


def test_noise_is_standard_normal_deterministic_per_seed_and_independent_of_the_order():
    k = np.arange(200_000)
    n1, n2 = noise.normals(np.zeros(k.size), k)
    for n in (n1, n2):
        assert abs(n.mean()) < 0.01 and abs(n.std() - 1) < 0.01
    assert abs(np.corrcoef(n1, n2)[0, 1]) < 0.01
    assert abs(np.corrcoef(n1[1:], n1[:-1])[0, 1]) < 0.01  # white
    again = noise.normals(np.zeros(100), k[::-1][:100])  # the same samples, other order
    np.testing.assert_array_equal(again[0], n1[::-1][:100])
    other = noise.normals(np.ones(100), k[:100])
    assert not np.allclose(other[0], n1[:100])


def test_the_law_decides_on_the_noisy_measurement():
    # u_k = -sign(g (x_k + n_k) - h z_k) with n_k the seeded draws, from a trace of every
    # sample: the engine's decisions are the ones computed here from the trace
    p = Params.create(t_end=2e-3, noise_v=3.0, noise_i=0.4, seed=7)
    r = simulate(p, save_every=1, engine="xla")  # (numba = xla: the engines test below)
    prog = program.build(p)
    g0, g1, h1 = (float(prog.k(n)[0]) for n in ("g0", "g1", "h1"))
    h2 = float(prog.x("h2")[0])
    tr = r.trace
    k = tr["k"].values[:-1]
    n1, n2 = noise.normals(np.full(k.size, 7.0), k)
    sigma = (g0 * (tr["v_C"].values[:-1] + 3.0 * n1) + g1 * (tr["i_L"].values[:-1] + 0.4 * n2)
             - h1 * tr["v_C_ref"].values[:-1] - h2 * _z2(tr)[:-1])
    expected = np.where(sigma >= 0, -1, 1)
    np.testing.assert_array_equal(tr["u"].values[:-1], expected)


def _z2(tr):
    # the oscillator's second state V_m cos(omega t), from the recorded reference
    t = tr["t"].values
    return V_M * np.cos(OMEGA * t)


def test_noise_changes_the_run_and_the_same_seed_gives_the_same_run_in_any_batch():
    base = Params.create(t_end=0.05)
    noisy = dict(t_end=0.05, noise_v=2.0, noise_i=0.2, seed=3)
    one = simulate(Params.create(noisy), engine="numba").metrics  # bit for bit in a batch
    batch = simulate(Params.create({**noisy, "R": np.array([30.0, 50.0, 70.0])}),
                     engine="numba").metrics
    for name in ("tracking_error", "switchings", "rms_error"):
        assert np.asarray(batch[name])[1] == one[name]
    assert one["switchings"] != simulate(base, engine="numba").metrics["switchings"]
    assert simulate(Params.create({**noisy, "seed": 4}), engine="numba").metrics[
        "switchings"] != one["switchings"]


def test_engines_agree_with_noise_and_the_estimator():
    p = Params.create(t_end=0.06, noise_v=np.array([0.0, 1.0, 4.0]), noise_i=0.3,
                      estimator="on", R_hat=70.0)
    a = simulate(p, engine="numba").metrics
    b = simulate(p, engine="xla").metrics
    np.testing.assert_allclose(b["tracking_error"], a["tracking_error"], rtol=1e-6)
    np.testing.assert_allclose(b["R_estimated"], a["R_estimated"], rtol=1e-9)
    np.testing.assert_array_equal(b["estimator_updates"], a["estimator_updates"])


# -- the estimator's fit -----------------------------------------------------------------------

def _sums(v, i_L, theta, V_m=V_M):
    z1, z2 = V_m * np.sin(theta), V_m * np.cos(theta)
    return {"est_vz1": np.sum(v * z1), "est_vz2": np.sum(v * z2),
            "est_iz1": np.sum(i_L * z1), "est_iz2": np.sum(i_L * z2),
            "est_z11": np.sum(z1 * z1), "est_z12": np.sum(z1 * z2), "est_z22": np.sum(z2 * z2)}


@pytest.mark.parametrize("load", ["R", "RL", "RLC"])
def test_the_fit_recovers_a_load_from_a_window_of_sinusoids(load):
    # v_C = A sin(theta + phi), i_L = i_o + C dv/dt with the load's current at omega: the
    # window's least-squares fit gives back the load (any phase, a window not a whole
    # number of periods)
    C, R, L_o, C_o = 2.5e-3, 37.0, 15e-3, 120e-6
    Y = {"R": 1 / R, "RL": 1 / (R + 1j * OMEGA * L_o),
         "RLC": 1 / R + 1 / (1j * OMEGA * L_o) + 1j * OMEGA * C_o}[load]
    theta = OMEGA * np.arange(25_000) / 1e6
    V = 160.0 * np.exp(0.3j)
    v = np.real(V * np.exp(1j * theta))
    i_L = np.real((Y + 1j * OMEGA * C) * V * np.exp(1j * theta))
    got_Y = estimator.admittance({k: np.asarray(x) for k, x in _sums(v, i_L, theta).items()},
                                 OMEGA, C)
    np.testing.assert_allclose(got_Y, Y, rtol=1e-9)
    fit = estimator.fit(load, np.asarray([got_Y]), OMEGA, L_o)
    np.testing.assert_allclose(fit["R"], R, rtol=1e-9)
    if load == "RL":
        np.testing.assert_allclose(fit["L_o"], L_o, rtol=1e-9)
    if load == "RLC":
        np.testing.assert_allclose(fit["C_o"], C_o, rtol=1e-9)


def test_a_fit_that_is_not_physical_is_nan_and_an_empty_window_gives_no_admittance():
    assert np.isnan(estimator.fit("R", np.array([-0.01 + 0j]), OMEGA, 0.02)["R"][0])
    assert np.isnan(estimator.fit("RL", np.array([1 / (5 - 3j)]), OMEGA, 0.02)["L_o"][0])
    empty = {r: np.zeros(1) for r in estimator.X_ROWS}
    assert np.isnan(estimator.admittance(empty, OMEGA, 2.5e-3)[0])


# -- the estimated controller on load steps ----------------------------------------------------

def _step(values, change, mode="estimated"):
    return run_scenario(Scenario(values={"t_end": 4.0, **values},
                                 events=(Event(1.0, change, mode),)), engine="numba")


@pytest.mark.slow  # over 15 s here; its claim is checked by reproduce --beyond --quick in CI
def test_the_estimated_controller_tracks_after_unannounced_load_steps():
    # 50 -> 20, 80, 120 ohm at t = 1 s, the estimator on from t = 0: tracked again by
    # t = 4 s (the fixed controller loses 80 and 120 ohm: Fig. 4 (b))
    loads = np.array([20.0, 80.0, 120.0])
    r = _step({"estimator": 1.0}, {"R": loads})
    m = r.metrics
    assert np.all(m["tracking_error"] < 0.01 * V_M), m["tracking_error"]
    np.testing.assert_allclose(m["R_estimated"], loads, rtol=2e-3)
    # every period from the first steady window (the 70 V start is a transient until about
    # 0.39 s) to the last, which ends at 4.00002 s: after the run
    assert np.all(m["estimator_updates"] == 216)
    fixed = _step({}, {"R": loads}, "fixed").metrics["tracking_error"]
    assert np.all(fixed[1:] > 0.2 * V_M)


@pytest.mark.slow  # its own kernels (RL + estimator); reproduce --beyond checks it too
def test_the_estimated_controller_follows_an_rl_load_stepping_its_inductance():
    L_after = np.array([5e-3, 60e-3])
    m = _step({"estimator": 1.0, "load": 1.0}, {"L_o": L_after}).metrics
    assert np.all(m["tracking_error"] < 0.01 * V_M), m["tracking_error"]
    # the impedance R + j omega L_o to 1 % (L_o alone is ill-conditioned where omega L_o
    # is small beside R: 1.9 ohm at 5 mH)
    Z = 50.0 + 1j * OMEGA * L_after
    Z_est = m["R_estimated"] + 1j * OMEGA * m["L_o_estimated"]
    assert np.all(np.abs(Z_est - Z) / np.abs(Z) < 0.01), Z_est
    np.testing.assert_allclose(m["L_o_estimated"], L_after, rtol=0.1)


@pytest.mark.slow  # over 15 s here: the slow suite (python -m pytest -m slow)
def test_the_estimated_controller_tracks_with_measurement_noise():
    m = _step({"estimator": 1.0, "noise_v": 2.0, "noise_i": 0.5, "seed": 1},
              {"R": np.array([20.0, 80.0, 120.0])}).metrics
    assert np.all(m["tracking_error"] < 0.01 * V_M), m["tracking_error"]
    np.testing.assert_allclose(m["R_estimated"], [20.0, 80.0, 120.0], rtol=0.03)


def test_an_estimated_event_starts_the_estimator_and_a_fixed_one_stops_it():
    # estimating from the event at t = 0.5 s only: at most the 30 windows after it (those
    # still in the start's transient are skipped); a fixed event at 0.75 s stops it at 15
    # windows after the first; the model stays the estimate
    def run(*events):
        return run_scenario(Scenario(values={"t_end": 1.0}, events=events),
                            engine="numba").metrics

    on = run(Event(0.5, {"R": 30.0}, "estimated"))
    assert 10 <= int(on["estimator_updates"]) <= 30
    assert abs(float(on["R_estimated"]) - 30.0) < 0.1
    stopped = run(Event(0.5, {"R": 30.0}, "estimated"), Event(0.75, {"R": 60.0}, "fixed"))
    assert 0 < int(stopped["estimator_updates"]) <= 15
    assert int(stopped["estimator_updates"]) < int(on["estimator_updates"])
    assert abs(float(stopped["R_estimated"]) - 30.0) < 0.5  # not told of the 60 ohm
    assert "estimator_updates" not in run(Event(0.5, {"R": 30.0}, "fixed"))


def test_the_estimator_skips_transients_and_keeps_its_windows_through_reference_events():
    # the 70 V start is a transient (a 150 Hz oscillation beside the 60 Hz fit): no update
    # until the fit explains 95 % of v_C's energy; a reference-only event (no controller
    # field) leaves the estimator on, and restarts its window at the new reference
    m = run_scenario(parse_scenario({"fixed": {"t_end": 2.0, "estimator": "on",
                                               "R_hat": 70.0},
                                     "events": [{"t": 1.0, "V_m": 150.0}]}),
                     engine="numba").metrics
    # 59 windows before the event, 59 after it (the one across it is dropped), minus the
    # transient start
    assert 60 <= int(m["estimator_updates"]) < 118
    assert abs(float(m["R_estimated"]) - 50.0) < 0.1
    assert m["tracking_error"] < 0.01 * 150.0


def test_estimator_inputs_are_checked():
    with pytest.raises(ScenarioError, match="must be \"updated\", \"fixed\" or \"estimated\""):
        parse_scenario({"events": [{"t": 1.0, "R": 30.0, "controller": "guessed"}]})
    with pytest.raises(ScenarioError, match="estimated.*droop"):
        parse_scenario({"fixed": {"k_p": 0.01},
                        "events": [{"t": 1.0, "R": 30.0, "controller": "estimated"}]})
    from hybrid_inverter.model.params import ParameterError

    with pytest.raises(ParameterError, match="estimator = 'maybe' is unknown"):
        Params.create(estimator="maybe")
    with pytest.raises(ParameterError, match="est_periods = 0.5 is out of range"):
        Params.create(est_periods=0.5)
    with pytest.raises(ParameterError, match="noise_v = -1 is out of range"):
        Params.create(noise_v=-1.0)
    with pytest.raises(ParameterError, match="droop"):
        simulate(Params.create(estimator="on", k_p=0.01, t_end=1e-3))


def test_a_window_ending_at_an_event_or_at_the_end_is_fitted_and_batch_mates_do_not_matter():
    # at 50 Hz a window is 20,000 samples: the event at 0.5 s ends one exactly; it is
    # fitted on the old load (not merged with the next window across the step)
    def run(t_event, t_end=0.7, **values):
        return run_scenario(Scenario(values={"t_end": t_end, "f": 50.0, "estimator": 1.0,
                                             **values},
                                     events=(Event(t_event, {"R": 20.0}, "estimated"),)),
                            engine="numba").metrics

    on, off = run(0.5), run(0.5005)
    assert int(on["estimator_updates"]) == int(off["estimator_updates"])
    assert abs(float(on["R_estimated"]) - 20.0) < 0.02
    # a system's estimate does not depend on a longer batch mate
    alone = run(0.5, t_end=0.9)
    both = run(0.5, t_end=np.array([0.9, 1.3]))
    assert int(both["estimator_updates"][0]) == int(alone["estimator_updates"])
    assert float(both["R_estimated"][0]) == float(alone["R_estimated"])
