"""The feedforward law (DESIGN.md 5.6): the measured output current as the current
reference, sigma = lambda e_1 + e_2 with lambda = C / tau; no load model."""

import numpy as np
import pytest

from hybrid_inverter import ParameterError, Params, simulate
from hybrid_inverter.model import plant as plant_mod
from hybrid_inverter.sim import program
from hybrid_inverter.util.status import Status

LOADS = [plant_mod.load_named(n).code for n in ("R", "RL", "rectifier", "harmonic")]


@pytest.mark.slow  # (30 s: one 14-state kernel; reproduce --beyond --quick checks it too)
def test_it_tracks_every_load_type_without_a_model_of_it():
    # one batch: the R and RL loads, the diode bridge and the harmonic source, each with a
    # controller model that is wrong (R_hat = 10 ohm: the paper's law would not track)
    p = Params.create(load=LOADS, controller="feedforward", R_hat=10.0, t_end=0.1)
    r = simulate(p)
    assert np.all(r.metrics["status"] == Status.OK)
    assert np.all(r.metrics["tracking_error"] < 0.5)  # volts, on 177 V
    assert np.all(r.metrics["thd"] < 1e-3)
    s = r.summary(0)
    assert s["theory_status"] == Status.NOT_COVERED.label  # Theorem 1 is the paper's law's
    assert s["verdict"] == "converged"
    paper = simulate(Params.create(load=LOADS[:2], R_hat=10.0, t_end=0.1))
    assert np.all(paper.metrics["tracking_error"] > 10 * r.metrics["tracking_error"][:2])


def test_on_its_surface_the_voltage_error_decays_with_tau():
    tau = 2e-3
    tr = simulate(Params.create(controller="feedforward", tau=tau, t_end=0.02),
                  save_every=100).trace
    e = np.abs(tr["v_C"].values - tr["v_C_ref"].values)
    t = tr["t"].values
    a, b = np.searchsorted(t, 0.002), np.searchsorted(t, 0.008)
    # from the 70 V start: reached at once, then e_1' = -e_1 / tau (measured 4 % faster
    # at 1 MHz: the sampled surface's chatter is not centred)
    rate = np.log(e[a] / e[b]) / (t[b] - t[a])
    assert rate == pytest.approx(1.0 / tau, rel=0.1)


def test_its_criterion_fails_where_the_bridge_cannot_supply_the_reference():
    # V_m ||Gamma|| > 1: the needed duty exceeds the bridge's, any law loses the reference
    r = simulate(Params.create(controller="feedforward", V_m=[177.0, 800.0], t_end=0.05))
    assert r.summary(0)["verdict"] == "converged"
    assert r.summary(1)["verdict"] != "converged"
    assert r.metrics["tracking_error"][1] > 0.05 * 800


def test_the_law_is_its_rows_and_the_delay_and_noise_act_on_it():
    p = Params.create(controller=["model", "feedforward"], tau=1e-3, t_end=1e-3)
    prog = program.build(p)
    lam = 2.5e-3 / 1e-3
    assert prog.k("g0")[1] == lam and prog.k("g1")[1] == 1.0 and prog.k("h1")[1] == lam
    assert prog.x("h2")[1] == pytest.approx(2 * np.pi * 60 * 2.5e-3)
    assert prog.k("ff").tolist() == [0.0, 1.0]
    base = simulate(Params.create(controller="feedforward", t_end=0.02))
    for kw in ({"delay": 3}, {"noise_v": 0.5, "noise_i": 0.5}):
        other = simulate(Params.create(controller="feedforward", t_end=0.02, **kw))
        assert other.metrics["switchings"] != base.metrics["switchings"], kw
        assert other.summary()["verdict"] in ("converged", "bounded"), kw  # it tracks


def test_refused_where_it_does_not_run():
    for kw, match in (({"n_inverters": 2}, "n_inverters"), ({"estimator": "on"}, "estimator"),
                      ({"k_p": 0.01}, "droop")):
        with pytest.raises(ParameterError, match=match):
            program.build(Params.create(controller="feedforward", t_end=1e-3, **kw))
    with pytest.raises(ParameterError, match="tau"):
        Params.create(tau=0.0)


def test_its_trace_shows_its_own_reference_current():
    p = Params.create(controller=["model", "feedforward"], t_end=0.005)
    tr = simulate(p, save_every=10).trace
    ff, paper = tr.isel(system=1), tr.isel(system=0)
    wC = 2 * np.pi * 60 * 2.5e-3
    z2 = np.sqrt(177.0**2 - ff["v_C_ref"].values ** 2) * np.sign(
        np.cos(2 * np.pi * 60 * ff["t"].values))
    np.testing.assert_allclose(ff["i_L_ref"].values, wC * z2 + ff["i_out"].values,
                               rtol=0, atol=1e-6)
    # the paper's law: its model's (Pi z)_2 = v_ref / R + omega C z_2
    np.testing.assert_allclose(paper["i_L_ref"].values,
                               paper["v_C_ref"].values / 50.0 + wC * z2, rtol=0, atol=1e-6)


def test_its_output_current_sensor_noise_is_seeded_and_leaves_the_other_draws_alone():
    from hybrid_inverter.layers import noise
    from hybrid_inverter.sim.engines import pallas_gpu

    # noise_o: the sensor reads i_o + noise_o n3, n3 from the counter k + 2^62 (the draws
    # of v_C and i_L are those of a run without it)
    p = Params.create(controller="feedforward", t_end=0.02, noise_v=0.2, seed=7,
                      noise_o=[0.0, 0.5, 2.0])
    a, b = simulate(p, engine="numba"), simulate(p, engine="xla")
    np.testing.assert_array_equal(a.metrics["switchings"], b.metrics["switchings"])
    np.testing.assert_allclose(a.metrics["tracking_error"], b.metrics["tracking_error"],
                               rtol=1e-9)
    alone = simulate(Params.create(controller="feedforward", t_end=0.02, noise_v=0.2, seed=7),
                     engine="numba")
    for name in ("switchings", "tracking_error", "thd"):  # noise_o = 0: the same run
        assert a.metrics[name][0] == alone.metrics[name], name
    assert a.metrics["switchings"][1] != a.metrics["switchings"][0]
    n1, _ = noise.normals(7.0, np.arange(5) + noise.OUTPUT_OFFSET)
    m1, _ = noise.normals(7.0, np.arange(5))
    assert not np.any(n1 == m1)
    prog = program.build(p)
    assert "noise_o_k" in prog.layout.x and "noise_o_k" not in program.build(
        Params.create(controller="feedforward", noise_v=0.2, t_end=1e-3)).layout.x
    if pallas_gpu.available():  # the same draw on the Pallas engine (interpreted on CPU)
        c = simulate(Params.create(controller="feedforward", t_end=0.002, noise_o=1.0,
                                   seed=7), engine="pallas")
        d = simulate(Params.create(controller="feedforward", t_end=0.002, noise_o=1.0,
                                   seed=7), engine="xla")
        np.testing.assert_array_equal(c.metrics["switchings"], d.metrics["switchings"])
    with pytest.raises(ParameterError, match="noise_o is out of range with a law that "
                                             "measures no output current"):
        program.build(Params.create(noise_o=1.0, t_end=1e-3))
