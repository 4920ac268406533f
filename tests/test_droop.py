"""The droop layer: power measurement, the droop law, its operating point, engines, CLI."""

import json
import math

import numpy as np
import pytest

from hybrid_inverter import Params, simulate
from hybrid_inverter.cli import main
from hybrid_inverter.layers import droop
from hybrid_inverter.model.params import ParameterError
from hybrid_inverter.sim.engines import numba_cpu
from hybrid_inverter.sim.scenario import ScenarioError, parse_scenario, run_scenario
from hybrid_inverter.util.status import Status

#: The measurement of an exact sinusoid, after the SOGI and the low-pass have settled:
#: exact up to rounding accumulated over the run.
RTOL_MEASUREMENT = 1e-9
#: The settled droop against its closed form after 3 s at Table I: the plant's residual
#: tracking error (~0.3 V on 185 V) makes the measured P differ from V_m^2 / R by ~0.1 %,
#: which moves omega by k_p times that.
RTOL_P_SETTLED = 2e-3

needs_numba = pytest.mark.skipif(not numba_cpu.available(), reason="numba is not installed")
OMEGA = 2 * math.pi * 60


def sinusoids(V, I, psi, seconds=0.5, f_s=1e6):
    k = np.arange(int(seconds * f_s))
    theta = OMEGA * k / f_s
    return V * np.sin(theta), I * np.sin(theta - psi)


# -- the formulas ---------------------------------------------------------------------------

def test_rotation_series_is_exact_to_rounding_in_its_range():
    d = np.linspace(-droop.DELTA_MAX, droop.DELTA_MAX, 2001)
    c, s = droop.delta_rotation(d)
    assert np.max(np.abs(c - np.cos(d))) < 4e-16
    assert np.max(np.abs(s - np.sin(d))) < 4e-16
    c0, s0 = droop.delta_rotation(0.0)
    assert (c0, s0) == (1.0, 0.0)  # exactly: a droop with zero gains is the plain run


def test_boxcar_gain_is_the_mean_of_a_sampled_sinusoid():
    for omega, M in ((OMEGA, 100), (2000.0, 50), (OMEGA, 1)):
        delta = omega * 1e-6
        k = np.arange(M)
        phase = 0.3
        mean = np.mean(np.sin(phase + delta * k))
        G = droop.boxcar_gain(delta, float(M))
        assert mean == pytest.approx(G * np.sin(phase + delta * (M - 1) / 2), rel=1e-13)


@pytest.mark.parametrize("load", ["resistive", "resistive-inductive"])
def test_power_measurement_of_clean_sinusoids_is_exact(load):
    V, R = 177.0, 50.0
    L = 0.0 if load == "resistive" else 0.05  # 50 mH: psi = atan(omega L / R) = 20.7 deg
    Z = complex(R, OMEGA * L)
    I, psi = V / abs(Z), math.atan2(Z.imag, Z.real)
    v, i = sinusoids(V, I, psi)
    m = droop.measure_power(v, i, omega=OMEGA)
    P_exact, Q_exact = V * I * math.cos(psi), V * I * math.sin(psi)
    assert P_exact == pytest.approx(V**2 / R if L == 0 else V * I * math.cos(psi))
    # after 0.5 s: the SOGIs (20 ms) and the 10 Hz low-pass (16 ms time constant) settled
    assert m["P_f"][-1] == pytest.approx(P_exact, rel=RTOL_MEASUREMENT)
    assert abs(m["Q_f"][-1] - Q_exact) < RTOL_MEASUREMENT * P_exact
    # the instantaneous alpha-beta powers carry no 2 omega ripple once settled
    late = m["t"] > 0.2
    assert np.ptp(m["P"][late]) < 1e-8 * P_exact
    if load == "resistive":
        assert abs(m["Q_f"][-1]) < 1e-9


def settled_init(V, R, M=100):
    """The filters' fixed point for V sin(omega t) and a resistor (as the kernels start)."""
    G = droop.boxcar_gain(OMEGA * 1e-6, float(M))
    lag = 0.5 * (M - 1) * OMEGA * 1e-6
    x1, x2 = V * G * math.sin(lag), V * G * math.cos(lag)
    return (x1, x2, x1 / R, x2 / R, V * V / R, 0.0)


def test_measurement_started_on_its_fixed_point_stays_there():
    V, R = 177.0, 50.0
    v, _ = sinusoids(V, V / R, 0.0, seconds=0.05)
    m = droop.measure_power(v, v / R, omega=OMEGA, init=settled_init(V, R))
    np.testing.assert_allclose(m["P"], V * V / R, rtol=1e-12)
    np.testing.assert_allclose(m["P_f"], V * V / R, rtol=1e-12)


def test_kernel_measurement_equals_the_two_channel_measurement_of_its_own_samples():
    # a short droop run with zero gains (fixed reference), every sample traced
    p = Params.create(t_end=0.06, k_p=0.0, k_q=0.0).broadcast()
    r = simulate(p, save_every=1)
    v = np.asarray(r.trace["v_C"].values)[:-1]
    R, V0 = 50.0, 177.0
    init = settled_init(V0, R)
    m = droop.measure_power(v, v / R, omega=OMEGA, init=init)
    # the kernel's P at sample k = jM is the update made at step jM; the trace records
    # the state before step k, so the update at jM shows at sample jM + 1
    P_kernel = np.asarray(r.trace["P"].values)[100 * np.arange(1, m["P_f"].size) + 1]
    np.testing.assert_allclose(P_kernel, m["P_f"][:-1], rtol=1e-12)


# -- the droop law in the loop ------------------------------------------------------------

def fig6_like(**kw):
    values = {"t_end": 0.3, "v_C0": 0.0, "i_L0": 166.8186, "k_p": 0.01, "k_q": 0.0025}
    values.update(kw)
    return values


@pytest.mark.parametrize("engine", ["xla", pytest.param("numba", marks=needs_numba)])
def test_zero_gains_are_the_plain_run(engine):
    # numba: bit for bit (same operations in the same order); xla: the same arithmetic in
    # a different compiled program, where XLA may contract other multiply-adds into FMAs,
    # so equal to a few ulps and with identical switching decisions
    rtol = 0.0 if engine == "numba" else 1e-13
    plain = simulate(Params.create(t_end=0.05, R=[30.0, 50.0, 90.0]), engine=engine)
    d = simulate(Params.create(t_end=0.05, R=[30.0, 50.0, 90.0], k_p=0.0, k_q=0.0),
                 engine=engine)
    np.testing.assert_array_equal(d.metrics["switchings"], plain.metrics["switchings"])
    for name in ("tracking_error", "rms_error", "peak_i_L", "v_C_final", "i_L_final"):
        np.testing.assert_allclose(d.metrics[name], plain.metrics[name], rtol=rtol, atol=0,
                                   err_msg=name)
    assert np.all(d.metrics["omega_final"] == 2 * math.pi * 60)
    assert np.all(d.metrics["droop_settled"])


def test_zero_gains_trace_equals_the_plain_trace():
    a = simulate(Params.create(t_end=0.02), save_every=50)
    b = simulate(Params.create(t_end=0.02, k_p=0.0), save_every=50)
    np.testing.assert_array_equal(b.trace["u"].values, a.trace["u"].values)
    for name in ("v_C", "i_L", "v_C_ref", "i_L_ref"):
        np.testing.assert_allclose(b.trace[name].values, a.trace[name].values, rtol=1e-12,
                                   atol=1e-9, err_msg=name)


#: Engines against the reference under droop.  The switching law is discontinuous (one
#: decision may flip where B^T P e is within rounding of 0) and droop feeds the trajectory
#: back into the reference, so small gains agree as the plain engines do, moderate gains
#: to a looser tolerance, and gains that drive the loop out of range only in their status.
RTOL_ENGINE_BY_GAIN = {0.0: 1e-6, 0.01: 1e-6, 0.5: 1e-4}


@needs_numba
def test_numba_droop_engine_matches_the_reference():
    rng = np.random.default_rng(7)
    n = 37
    k_p = rng.choice([0.0, 0.01, 0.5, 20.0], n)
    p = Params.create(
        R=rng.uniform(20, 90, n), V_m=rng.uniform(100, 300, n), t_end=rng.uniform(0.02, 0.06, n),
        v_C0=rng.uniform(-50, 50, n), k_p=k_p, k_q=rng.uniform(0, 0.01, n),
        Q_star=rng.uniform(-500, 500, n), f_lpf=rng.uniform(5, 100, n),
        f_droop=rng.choice([1e4, 2e4, 5e4], n))
    a = simulate(p, engine="xla")
    b = simulate(p, engine="numba")
    np.testing.assert_array_equal(a.metrics["status"], b.metrics["status"])
    assert np.any(a.metrics["status"] == Status.DROOP)  # k_p = 20 goes out of range
    for gain, rtol in RTOL_ENGINE_BY_GAIN.items():
        sel = (k_p == gain) & (a.metrics["status"] == Status.OK)
        assert sel.sum() >= 5
        for name in ("tracking_error", "rms_error", "omega_final", "V_m_final", "P_final"):
            np.testing.assert_allclose(b.metrics[name][sel], a.metrics[name][sel], rtol=rtol,
                                       err_msg=f"{name} at k_p = {gain}")
        diff = np.abs(a.metrics["switchings"][sel] - b.metrics["switchings"][sel])
        assert np.all(diff <= 4)
    np.testing.assert_array_equal(np.isnan(a.metrics["t_fault"]), np.isnan(b.metrics["t_fault"]))


@pytest.mark.parametrize("case", ["P* held", "Q* offset"])
def test_settled_operating_point_matches_the_closed_form(case):
    values = fig6_like(t_end=3.0)
    if case == "Q* offset":
        values.update(Q_star=2000.0, P_star=700.0)  # V_m = 177 + 5 V, P* below V_m^2 / R
    scn = parse_scenario({"fixed": values, "events": [{"t": 0.2, "V_m": 185.0}]})
    r = run_scenario(scn)
    s = r.summary()
    V_ss = 185.0 + (0.0025 * 2000.0 if case == "Q* offset" else 0.0)
    P_star = 177.0**2 / 50.0 if case == "P* held" else 700.0
    assert s["V_m_ss"] == pytest.approx(V_ss)
    assert s["omega_ss"] == pytest.approx(OMEGA + 0.01 * (P_star - V_ss**2 / 50.0))
    assert s["status"] == "ok" and s["droop_settled"]
    assert s["V_m_final"] == pytest.approx(V_ss, abs=1e-9)  # Q = 0 exactly for a resistor
    assert s["P_final"] == pytest.approx(s["P_ss"], rel=RTOL_P_SETTLED)
    dev = abs(s["omega_ss"] - OMEGA)
    assert abs(s["omega_final"] - s["omega_ss"]) < RTOL_P_SETTLED * s["P_ss"] * 0.01 + 1e-9
    assert dev > 0.1  # the check is not vacuous: droop moved omega


def test_setpoint_event_that_changes_nothing_is_bit_for_bit_no_event():
    base = fig6_like(t_end=0.05)
    a = run_scenario(parse_scenario({"fixed": base}))
    b = run_scenario(parse_scenario({"fixed": base,
                                     "events": [{"t": 0.02345, "P_star": 177.0**2 / 50.0}]}))
    for name in ("tracking_error", "switchings", "omega_final", "P_final", "v_C_final"):
        np.testing.assert_array_equal(b.metrics[name], a.metrics[name], err_msg=name)


def test_setpoint_step_moves_the_reference_at_once_with_continuous_phase():
    scn = parse_scenario({"fixed": fig6_like(t_end=0.25),
                          "events": [{"t": 0.2, "V_m": 185.0}]})
    r = run_scenario(scn, save_every=10)
    t = np.asarray(r.trace["t"].values)
    amp = np.asarray(r.trace["V_m_ref"].values)
    assert amp[t < 0.2][-1] == pytest.approx(177.0) and amp[t >= 0.2][0] == pytest.approx(185.0)
    ref = np.asarray(r.trace["v_C_ref"].values)
    # the reference is continuous in phase: its sample-to-sample step stays tiny
    assert np.max(np.abs(np.diff(ref))) < 185.0 * OMEGA * 10e-6 * 1.01


def test_large_gain_goes_out_of_range_and_says_when():
    r = simulate(Params.create(t_end=0.2, k_p=50.0))  # 70 V offset: P far from P*
    s = r.summary()
    assert s["status"] == "droop out of range"
    assert 0 < s["t_fault"] < 0.2 and not s["droop_settled"]


# -- validation and the command line ------------------------------------------------------

@needs_numba
def test_engines_agree_on_droop_scenarios_whatever_the_block_and_trace_grid():
    # an event off every grid (sample 1501) and blocks that do not divide the segments
    scn = parse_scenario({"fixed": fig6_like(t_end=0.004, k_p=0.5),
                          "events": [{"t": 0.001501, "V_m": 185.0, "P_star": 500.0}]})
    ref = run_scenario(scn, engine="numba")
    for kw in ({"engine": "xla", "block_steps": 1000}, {"engine": "xla", "block_steps": 333},
               {"save_every": 7}, {"save_every": 100, "block_steps": 250}):
        other = run_scenario(scn, **kw)
        # rounding-level differences only (XLA's FMAs); a boxcar sum that took in samples
        # beyond a segment's end moved omega by ~1e-6 relative
        for name in ("omega_final", "P_final", "tracking_error", "v_C_final"):
            np.testing.assert_allclose(other.metrics[name], ref.metrics[name], rtol=1e-9,
                                       err_msg=f"{name} with {kw}")


def test_scenario_and_spec_events_are_validated_with_every_segment():
    with pytest.raises(ScenarioError, match=r"events\[0\] \(t = 0.5 s\): f_droop"):
        parse_scenario({"fixed": {"k_p": 0.01}, "events": [{"t": 0.5, "omega": 6000.0}]})
    with pytest.raises(ScenarioError, match="V_m = 0 is out of range"):
        parse_scenario({"fixed": {"k_p": 0.01}, "events": [{"t": 0.5, "V_m": 0.0}]})
    from hybrid_inverter.sweeps.spec import SpecError, parse_spec

    with pytest.raises(SpecError, match="needs the droop layer"):
        parse_spec({"axes": {"R": [40.0, 50.0]}, "events": [{"t": 0.5, "P_star": 100.0}]})


def test_bad_droop_parameters_are_one_line_errors():
    with pytest.raises(ParameterError, match="k_q = -1 is out of range"):
        Params.create(k_q=-1.0)
    with pytest.raises(ParameterError, match="k_p = nan is not a finite number|k_p = nan is"):
        Params.create(k_p=float("nan"))
    assert float(Params.create(k_p=-1e-4).droop.k_p) == -1e-4  # the reversed droop
    with pytest.raises(ParameterError, match="f_droop = 300000 Hz is out of range"):
        Params.create(k_p=0.01, f_droop=3e5)
    with pytest.raises(ParameterError, match="at least 2 omega"):
        Params.create(k_p=0.01, f_droop=500.0)
    with pytest.raises(ScenarioError, match="needs the droop layer"):
        parse_scenario({"events": [{"t": 0.5, "P_star": 100.0}]})
    with pytest.raises(ParameterError, match="with droop the amplitude setpoint must be > 0"):
        Params.create(k_p=0.01, V_m=0.0)
    assert Params.create().droop is None  # droop only when asked for


def test_p_star_defaults_to_the_resistive_load_power():
    p = Params.create(k_p=0.01, V_m=200.0, R=40.0)
    assert float(p.droop.P_star) == pytest.approx(200.0**2 / 40.0)


def test_cli_fig6_writes_figure_trace_and_report(tmp_path, capsys):
    rc = main(["fig6", "--set", "t_end=0.4", "--out-dir", str(tmp_path)])
    assert rc == 0
    rep = json.loads((tmp_path / "fig6.json").read_text())
    assert rep["closed_form"]["V_m"] == pytest.approx(185.0)
    assert rep["status"] == "ok"
    assert (tmp_path / "fig6.png").stat().st_size > 10_000
    assert (tmp_path / "fig6.nc").exists()
    assert "closed form" in capsys.readouterr().out


def test_cli_simulate_with_droop_reports_the_droop(tmp_path, capsys):
    rc = main(["simulate", "--set", "k_p=0.01", "--set", "t_end=0.05", "--out-dir",
               str(tmp_path), "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert {"omega_final", "omega_ss", "droop_settled", "P_star"} <= set(s)
    assert (tmp_path / "simulate.png").exists()


def test_cli_fig6_without_an_operating_point_reports_it(tmp_path, capsys):
    # k_p = 7: omega* + k_p (P* - V_m^2 / R) < 0, so there is no operating point
    rc = main(["fig6", "--set", "k_p=7", "--set", "t_end=0.3", "--out-dir", str(tmp_path)])
    assert rc == 1
    rep = json.loads((tmp_path / "fig6.json").read_text())  # valid JSON: no NaN, no inf
    assert rep["closed_form"]["omega"] is None and rep["status"] == "droop out of range"
    assert "n/a" in capsys.readouterr().out


def test_cli_prints_a_non_finite_plain_run(tmp_path, capsys):
    rc = main(["simulate", "--set", "L=1e-300", "--set", "t_end=1e-3", "--no-figure",
               "--out-dir", str(tmp_path)])
    assert rc == 1
    out = capsys.readouterr().out
    assert "status = non-finite" in out and "n/a" in out


def test_cli_rejects_a_non_droop_scenario_for_fig6(tmp_path, capsys):
    f = tmp_path / "plain.toml"
    f.write_text("[fixed]\nt_end = 0.1\n")
    assert main(["fig6", "--scenario", str(f), "--out-dir", str(tmp_path)]) == 2
    assert "needs a droop scenario" in capsys.readouterr().err


def test_shipped_fig6_scenario_is_the_embedded_default():
    from pathlib import Path

    from hybrid_inverter.reports import paper
    from hybrid_inverter.sim.scenario import load_scenario

    root = Path(__file__).resolve().parents[1]
    shipped = load_scenario(root / "scenarios" / "fig6_droop.toml")
    embedded = paper.fig6_scenario()
    assert shipped.values == embedded.values
    assert [(e.t, e.changes) for e in shipped.events] == [
        (e.t, e.changes) for e in embedded.events]


def test_settling_time():
    t = np.linspace(0, 1, 1001)
    x = np.exp(-t / 0.1)
    ts = droop.settling_time(t, x, 0.0, fraction=0.02)
    assert ts == pytest.approx(-0.1 * math.log(0.02), abs=2e-3)
    assert math.isinf(droop.settling_time(t, 1 + 0 * t, 0.0, band=0.5))


@pytest.mark.parametrize("engine", ["xla", pytest.param("numba", marks=needs_numba)])
def test_systems_with_different_droop_periods_run_as_they_would_alone(engine):
    """The driver groups a batch by droop period M; each group is what it is alone."""
    f_droop = np.array([1e4, 5e3, 1e4])
    p = Params.create(t_end=0.0123, k_p=[0.01, 0.5, 0.2], v_C0=[0.0, 40.0, 10.0],
                      f_droop=f_droop)
    both = simulate(p, engine=engine, block_steps=997)
    for j in range(3):
        alone = simulate(p[j], engine=engine)
        for name in ("v_C_final", "omega_final", "switchings"):
            assert both.metrics[name][j] == alone.metrics[name], (j, name)
        # XLA may fuse (and round) the window's error differently in a batch of another size
        assert both.metrics["tracking_error"][j] == pytest.approx(
            alone.metrics["tracking_error"], rel=1e-12)
