"""The nonlinear loads: the rectifier (IEC 62040-3's reference nonlinear load), a
piecewise-linear plant whose mode is decided at the samples, each mode with its exact ZOH;
and the harmonic current source beside R, whose harmonics are exact rotations."""

import math

import numpy as np
import pytest

from hybrid_inverter import ParameterError, Params, simulate
from hybrid_inverter.model import circuits, discretize
from hybrid_inverter.model import plant as plant_mod
from hybrid_inverter.model.params import PARAMETERS
from hybrid_inverter.reports import replay, spice
from hybrid_inverter.sim import program
from hybrid_inverter.sim.engines import pallas_gpu
from hybrid_inverter.util.status import Status

RECT = plant_mod.load_named("rectifier").code


def sized(**kw):
    p = Params.create(load="rectifier", **kw).flat()
    return {k: float(v[0]) for k, v in circuits.circuit_values(p, [0], hat=False).items()}


def test_sized_by_the_standards_rules_from_S_and_kept_where_given():
    v = sized(S=1000.0, V_m=230 * math.sqrt(2), f=50)
    U2 = 230.0**2
    assert v["R_s"] == pytest.approx(0.04 * U2 / 1000)  # 4 % of S in R_s
    assert v["R_1"] == pytest.approx((1.22 * 230) ** 2 / (0.66 * 1000))  # 66 % in R_1
    assert v["C_dc"] == pytest.approx(7.5 / (50 * v["R_1"]))
    given = sized(S=1000.0, R_s=2.0, R_1=100.0, C_dc=1e-3)
    assert (given["R_s"], given["R_1"], given["C_dc"]) == (2.0, 100.0, 1e-3)
    # the default S = 450 VA: the real power 0.7 S of the paper's 50 ohm at 177 V
    assert 0.7 * 450 == pytest.approx(177.0**2 / 2 / 50, rel=0.01)


def test_each_mode_is_the_circuit_it_names():
    v = sized()
    (A1, _, F1, c1, d1), (A2, _, F2, c2, d2) = plant_mod.pieces(
        plant_mod.load_named("rectifier"), {**v, "V_f": 0.7})
    x = np.array([170.0, 3.0, 150.0])
    R_s, C, C_dc = v["R_s"], v["C"], v["C_dc"]
    i_o = (170.0 - 150.0 - 1.4) / R_s  # conducting +: through R_s and two diodes
    np.testing.assert_allclose((A1 @ x + F1)[[0, 2]],
                               [(3.0 - i_o) / C, (i_o - 150.0 / v["R_1"]) / C_dc], rtol=1e-12)
    assert c1 @ x > d1 and not c2 @ x > d2
    x = np.array([-170.0, 3.0, 150.0])
    i_o = (-170.0 + 150.0 + 1.4) / R_s  # conducting -: the current flows back
    np.testing.assert_allclose((A2 @ x + F2)[[0, 2]],
                               [(3.0 - i_o) / C, (-i_o - 150.0 / v["R_1"]) / C_dc], rtol=1e-12)
    assert c2 @ x > d2 and not c1 @ x > d1


def test_a_blocking_bridge_is_the_filter_alone_exactly():
    # v_dc above the peak: the bridge never conducts, the plant is mode 0 (L, C, C_dc
    # discharging into R_1), checked against the exact ZOH of that circuit
    p = Params.create(load="rectifier", v_dc0=400.0, t_end=2e-3, v_C0=10.0)
    tr = simulate(p, save_every=1).trace
    v = sized(v_dc0=400.0)
    A, B = plant_mod.circuit(plant_mod.load_named("rectifier"), v)
    Ad, Bd = discretize.zoh(A, B, 1e-6)
    x = np.array([10.0, 0.0, 400.0])
    for k, u in enumerate(tr["u"].values[:-1]):
        x = Ad @ x + Bd * u
        if k % 400 == 0:
            np.testing.assert_allclose([tr["v_C"][k + 1], tr["i_L"][k + 1], tr["v_dc"][k + 1]],
                                       x, rtol=1e-10, atol=1e-9)
    assert tr["v_dc"].attrs["units"] == "V"


def test_the_mode_decided_at_the_samples_errs_like_one_over_f_s_squared():
    # the run's own switch sequence through the circuit with the diodes' changes located
    # in continuous time: the difference is the sampled mode decision's alone
    r = replay.mode_error(Params.create(load="rectifier"), rates=(2e5, 1e5), t_end=0.01)
    fine, coarse = (row["max_abs_v_C_difference"] for row in r["runs"])
    assert 0 < fine < 1e-3 and coarse / fine > 4  # halving dt: at least 1/f_s^2-like
    # and the replay is exact where nothing changes mode (the R load)
    p = Params.create(t_end=2e-3)
    tr = simulate(p, save_every=1).trace
    x = np.stack([tr["v_C"].values, tr["i_L"].values], axis=-1)
    np.testing.assert_allclose(replay.replay(p, tr["u"].values[:-1], x[0]), x, rtol=1e-9,
                               atol=1e-8)


def test_the_engines_agree_and_a_mixed_batch_runs_each_load_as_alone():
    p = Params.create(load=[0, RECT], t_end=0.02, V_f=[0.0, 0.8])
    a, b = simulate(p, engine="numba"), simulate(p, engine="xla")
    for name in ("tracking_error", "rms_error", "thd", "v_C_final", "power"):
        np.testing.assert_allclose(a.metrics[name], b.metrics[name], rtol=1e-9, err_msg=name)
    np.testing.assert_array_equal(a.metrics["switchings"], b.metrics["switchings"])
    alone = simulate(Params.create(t_end=0.02), engine="numba")
    for name in ("tracking_error", "switchings", "v_C_final"):  # the R system, bit for bit
        assert a.metrics[name][0] == alone.metrics[name], name


@pytest.mark.skipif(not pallas_gpu.available(), reason="Pallas does not import")
def test_pallas_runs_the_modes_and_lowers_them_for_cuda():
    p = Params.create(load="rectifier", t_end=0.002)
    a, b = simulate(p, engine="xla"), simulate(p, engine="pallas")
    np.testing.assert_array_equal(a.metrics["switchings"], b.metrics["switchings"])
    np.testing.assert_array_equal(a.metrics["tracking_error"], b.metrics["tracking_error"])
    text = pallas_gpu.lower_for_cuda(program.build(Params.create(load="rectifier",
                                                                 t_end=1e-5)))
    assert pallas_gpu.TRITON_CALL in text


def test_no_theorem_is_claimed_and_the_law_runs_on_its_linear_model():
    r = simulate(Params.create(load="rectifier", t_end=0.1))
    s = r.summary()
    assert s["theory_status"] == Status.NONLINEAR.label and s["status"] == "ok"
    assert s["predicted_margin"] is None and s["estimated_verdict"] is None
    assert s["predicted_stable"] is False  # never "predicted stable" without a theorem
    assert s["sized"] == ["R_s", "R_1", "C_dc"] and s["R_s"] == pytest.approx(1.39, abs=0.01)
    assert s["verdict"] in ("converged", "bounded")  # the simulation's own verdict
    assert s["tracking_error"] < 0.05 * 177


def test_refused_where_it_cannot_run():
    # a diode bridge behind lines has no circuit here (each inverter's own node), nor droop
    # (it measures the R load's power)
    with pytest.raises(ParameterError, match="load = rectifier is out of range with a line"):
        program.build(Params.create(load="rectifier", n_inverters=2, L_line=1e-4,
                                    t_end=1e-3))
    with pytest.raises(ParameterError, match="droop layer measures the power of the R load"):
        program.build(Params.create(load="rectifier", n_inverters=2, k_p=1e-4, t_end=1e-3))
    with pytest.raises(ParameterError, match="V_f"):
        Params.create(load="rectifier", V_f=-1.0)


@pytest.mark.slow
def test_the_estimator_fits_its_fundamental_conductance():
    r = simulate(Params.create(load="rectifier", estimator="on", t_end=0.3))
    s = r.summary()
    assert s["status"] == "ok"
    # the bridge draws its real power at about 50 ohm at V_m (S = 450 VA)
    assert 35 < s["R_estimated"] < 65


def test_the_ngspice_netlist_is_the_bridge_as_drawn():
    text = spice.netlist(Params.create(load="rectifier", f_s=1e5, t_end=1e-3), t_end=1e-3)
    for element in ("D1 na dcp DB", "D2 0 dcp DB", "D3 dcm na DB", "D4 dcm 0 DB",
                    "Cdc dcp dcm", "R2 dcp dcm", ".model DB D(IS=1e-12 N=0.01"):
        assert element in text
    real = spice.netlist(Params.create(load="rectifier", f_s=1e5, t_end=1e-3), t_end=1e-3,
                         diode="real")
    assert f"Rs out na {sized()['R_s'] + 2 * 0.0341512!r}" in real


@pytest.mark.skipif(spice.available() is None, reason="ngspice is not installed")
def test_ngspice_with_a_diode_bridge_agrees():
    r = spice.validate(Params.create(load="rectifier", f_s=1e5), t_end=0.005)
    assert r["max_abs_v_C_difference"] < 0.05  # volts, on a 177 V wave
    assert r["max_abs_v_dc_difference"] < 0.05  # the ideal diodes' 2 x 8 mV drop


HARM = plant_mod.load_named("harmonic").code
W = 2 * math.pi * 60


def source(t, h):
    """The default harmonic source of order h at times t."""
    return (PARAMETERS[f"I{h}"].default
            * np.sin(h * W * t + np.radians(PARAMETERS[f"phi{h}"].default)))


def test_the_harmonic_sources_are_exact_rotations_and_their_terms_only_where_nonzero():
    p = Params.create(load="harmonic", t_end=0.05)
    r = simulate(p, save_every=50)
    t = r.trace["t"].values
    for h in plant_mod.HARMONICS:
        np.testing.assert_allclose(r.trace[f"i_h{h}"].values, source(t, h), rtol=0,
                                   atol=1e-9, err_msg=str(h))
    lay = program.layout_of(p)
    # v_C and i_L see every state, each source pair only itself: 14 x 14 - 2 x 14 - 6 x 4
    assert len(lay.zeros) == 14 * 14 - 2 * 14 - 6 * 4
    assert r.summary()["theory_status"] == Status.NONLINEAR.label


def test_a_pattern_that_hides_a_nonzero_term_is_refused():
    import dataclasses

    load = plant_mod.load_named("harmonic")
    plant_mod.LOADS[load.code] = dataclasses.replace(
        load, pattern=lambda: np.eye(load.n, dtype=bool))
    try:
        with pytest.raises(AssertionError, match="is not zero where the layout leaves it"):
            program.build(Params.create(load="harmonic", t_end=1e-3))
    finally:
        plant_mod.LOADS[load.code] = load


def test_a_mixed_batch_runs_each_load_as_alone():
    p = Params.create(load=[0, HARM], t_end=0.01)
    a = simulate(p, engine="numba")
    alone = simulate(Params.create(t_end=0.01), engine="numba")
    assert a.metrics["tracking_error"][0] == alone.metrics["tracking_error"]
    harm = simulate(Params.create(load="harmonic", t_end=0.01), engine="numba")
    assert a.metrics["tracking_error"][1] == harm.metrics["tracking_error"]


@pytest.mark.slow  # (XLA compiles the 14-state plant in about 30 s here)
def test_the_engines_agree_on_the_harmonic_load():
    p = Params.create(load="harmonic", t_end=0.01)
    a, b = simulate(p, engine="numba"), simulate(p, engine="xla")
    for name in ("tracking_error", "thd", "v_C_final"):
        np.testing.assert_allclose(a.metrics[name], b.metrics[name], rtol=1e-9, err_msg=name)
    np.testing.assert_array_equal(a.metrics["switchings"], b.metrics["switchings"])


def test_a_scheduled_step_to_the_harmonic_load_starts_its_sources_at_the_event():
    from hybrid_inverter import Event, Scenario, run_scenario

    sc = Scenario(values={"t_end": 0.04}, events=(Event(t=0.02, changes={"load": HARM}),))
    r = run_scenario(sc, save_every=100)
    t = r.trace["t"].values
    i3 = r.trace["i_h3"].values
    assert np.all(i3[t < 0.02] == 0)  # the R load has none
    after = t >= 0.02
    np.testing.assert_allclose(i3[after], source(t[after], 3), rtol=0, atol=1e-9)


LS = plant_mod.load_named("rectifier_ls").code


def test_the_line_inductance_is_sized_as_a_three_percent_reactance_or_kept():
    p = Params.create(load="rectifier_ls").flat()
    v = circuits.circuit_values(p, [0], hat=False)
    U2 = 177.0**2 / 2
    assert float(v["L_s"][0]) == pytest.approx(0.03 * U2 / (2 * math.pi * 60 * 450.0))
    kept = circuits.circuit_values(Params.create(load="rectifier_ls", L_s=1e-4).flat(), [0],
                                   hat=False)
    assert float(kept["L_s"][0]) == 1e-4 and float(kept["R_s"][0]) == pytest.approx(
        0.04 * U2 / 450)


def test_behind_L_s_the_bridge_conducts_one_way_at_a_time_and_turns_off_at_zero_current():
    # the guards: the line current one step ahead flows the mode's way; both never hold
    v = circuits.circuit_values(Params.create(load="rectifier_ls", L_s=1e-4, V_f=0.7).flat(),
                                [0], hat=False)
    plus, minus, blocking = plant_mod.pieces(plant_mod.load_named("rectifier_ls"), v)
    rng = np.random.default_rng(1)
    X = rng.normal(size=(20000, 4)) * [200, 50, 200, 30]
    X[:, 2] = np.abs(X[:, 2])  # v_dc >= 0
    assert not np.any((X @ plus[3][0] > plus[4][0]) & (X @ minus[3][0] > minus[4][0]))
    assert blocking[4][0] == -np.inf  # blocking where neither holds
    # a run: i_s flows one way per half period, 0 while the bridge blocks (its reset), and
    # the sampled decision never chatters (two current pulses a period)
    r = simulate(Params.create(load="rectifier_ls", L_s=1e-4, t_end=0.1), save_every=1)
    i_s = np.asarray(r.trace["i_s"].values).ravel()[-16667:]  # the last period
    on = np.abs(i_s) > 0
    starts = np.count_nonzero(on[1:] & ~on[:-1])
    assert starts == 2 and np.count_nonzero(i_s == 0) > 1000
    pulses = np.split(i_s, np.nonzero(np.diff(on.astype(int)))[0] + 1)
    for pulse in pulses:  # each pulse one sign, but for its last sample at most
        nz = pulse[pulse != 0]
        assert nz.size == 0 or np.all(np.sign(nz[:-1]) == np.sign(nz[0]))


def test_as_L_s_goes_to_zero_it_becomes_the_rectifier():
    base = simulate(Params.create(load="rectifier", t_end=0.05), save_every=1).trace
    diff = []
    for L_s in (1e-4, 1e-5):
        tr = simulate(Params.create(load="rectifier_ls", L_s=L_s, t_end=0.05),
                      save_every=1).trace
        diff.append(float(np.max(np.abs(tr["v_C"].values - base["v_C"].values))))
    assert diff[1] < 0.2 and diff[0] / diff[1] > 5  # about linear in L_s


def test_the_engines_agree_on_the_line_inductance():
    p = Params.create(load=[0, LS], t_end=0.01)
    a, b = simulate(p, engine="numba"), simulate(p, engine="xla")
    np.testing.assert_array_equal(a.metrics["switchings"], b.metrics["switchings"])
    for name in ("tracking_error", "v_C_final", "power"):
        np.testing.assert_allclose(a.metrics[name], b.metrics[name], rtol=1e-9, err_msg=name)
    if pallas_gpu.available():
        c = simulate(Params.create(load="rectifier_ls", t_end=0.002), engine="pallas")
        d = simulate(Params.create(load="rectifier_ls", t_end=0.002), engine="xla")
        np.testing.assert_array_equal(c.metrics["switchings"], d.metrics["switchings"])


@pytest.mark.slow
def test_behind_L_s_the_sampled_mode_errs_less_than_a_sample_and_ngspice_agrees():
    # the replay locates the turn-off (i_s reaching 0) and the turn-on in continuous time
    r = replay.mode_error(Params.create(load="rectifier_ls", L_s=1e-4), rates=(2e5, 1e5),
                          t_end=0.01)
    fine, coarse = (row["max_abs_v_C_difference"] for row in r["runs"])
    assert 0 < fine < coarse < 0.05
    text = spice.netlist(Params.create(load="rectifier_ls", f_s=1e5, t_end=1e-3), t_end=1e-3)
    assert "Ls nl na" in text and "Rs out nl" in text
    if spice.available() is not None:
        v = spice.validate(Params.create(load="rectifier_ls", f_s=1e5), t_end=0.005)
        assert v["max_abs_v_C_difference"] < 0.1 and v["max_abs_v_dc_difference"] < 0.1


# -- parallel inverters on one node with a nonlinear load ------------------------------------

#: the harmonic source's currents, scaled with the load below
HARMONIC_CURRENTS = tuple(f"I{h}" for h in plant_mod.HARMONICS)


@pytest.mark.parametrize("load,N", [("rectifier", 2), ("rectifier_ls", 3), ("harmonic", 2)])
def test_n_identical_inverters_on_an_n_times_larger_load_are_one_inverter_to_rounding(load, N):
    # the load sized N times (a rectifier for N S: R_s / N, R_1 / N, C_dc N, L_s / N; the
    # source's currents N times): each decentralised inverter, whose model is one
    # half-bridge on its share (R_hat N / N), carries what one carries on the load, so the
    # node, the bridge's modes and every inverter are the single inverter's
    base = {"load": load, "t_end": 0.02, "r_L": 0.05, "i_L0": 3.0}
    one = simulate(Params.create(R=40.0, R_hat=40.0, **base), engine="xla").metrics
    scaled = {name: N * PARAMETERS[name].default for name in HARMONIC_CURRENTS}
    many = simulate(Params.create(R=40.0 / N, R_hat=40.0 / N, S=450.0 * N, n_inverters=N,
                                  **scaled, **base), engine="xla").metrics
    assert float(one["tracking_error"]) > 1.0  # (the loads' own distortion, not a tracking run)
    for name in ("tracking_error", "rms_error", "thd", "switchings", "power", "v_C_final",
                 "i_L_final"):
        np.testing.assert_allclose(many[name], one[name], rtol=1e-10, err_msg=name)
    for q in range(1, N):
        assert int(many[f"switchings.{q}"]) == int(one["switchings"])
    assert float(many["sharing_error"]) < 1e-9
    assert int(many["theory_status"]) == Status.NONLINEAR  # no theorem: a status
    assert np.isnan(many["predicted_margin"])


def _two_on_the_bridge(v, L2, r2):
    """The circuit of two half-bridges (filters L, r_L and L2, r2, capacitors C each) on the
    rectifier, written out here: states v_C, i_L1, v_dc, i_L2; per mode (blocking, s = +1,
    s = -1) A, B (4 x 2) and F, and the conducting guards s v_C - v_dc > 2 V_f."""
    C, L, r1, V = 2 * v["C"], v["L"], v["r_L"], v["V_DC"]
    R_s, C_dc, R_1, drop = v["R_s"], v["C_dc"], v["R_1"], 2 * v["V_f"]
    out = []
    for s in (0.0, 1.0, -1.0):
        A, B, F = np.zeros((4, 4)), np.zeros((4, 2)), np.zeros(4)
        A[0, 1] = A[0, 3] = 1 / C  # C v' = i_1 + i_2 - i_o
        A[1, 0], A[1, 1], B[1, 0] = -1 / L, -r1 / L, V / (2 * L)
        A[3, 0], A[3, 3], B[3, 1] = -1 / L2, -r2 / L2, V / (2 * L2)
        A[2, 2] = -1 / (R_1 * C_dc)
        if s:  # i_o = (v_C - s v_dc - s drop) / R_s, into C_dc as s i_o
            A[0, 0], A[0, 2], F[0] = -1 / (R_s * C), s / (R_s * C), s * drop / (R_s * C)
            A[2, 0], A[2, 2] = s / (R_s * C_dc), A[2, 2] - 1 / (R_s * C_dc)
            F[2] = -drop / (R_s * C_dc)
        out.append((A, B, F))
    return out


def test_two_inverters_on_the_bridge_follow_its_circuits_exact_hold_at_every_sample():
    # the centralised law on mismatched filters: every sample's step is the exact ZOH
    # (scipy's expm, not the tool's) of the mode the sampled state is in, with the first
    # inverter's recorded u and the second's one of +-1 (the only one that fits)
    from scipy.linalg import expm

    L2, r2 = 1.2 * 450e-6, 0.08
    p = Params.create(load="rectifier", n_inverters=2, coordination="centralised",
                      r_L=0.05, **{"L.1": L2, "r_L.1": r2}, V_f=0.7, t_end=0.025, f_s=2e5)
    tr = simulate(p, save_every=1, engine="xla").trace  # (the one step every engine runs)
    v = sized(V_f=0.7, r_L=0.05)
    dt = 1 / 2e5
    hold = []
    for A, B, F in _two_on_the_bridge(v, L2, r2):
        M = np.zeros((8, 8))
        M[:4, :4], M[:4, 4:6], M[:4, 6] = A, B, F
        E = expm(M * dt)
        hold.append((E[:4, :4], E[:4, 4:6], E[:4, 6]))
    X = np.stack([tr[k].values for k in ("v_C", "i_L", "v_dc", "i_L.1")], axis=-1)
    drop = 2 * 0.7
    seen = set()
    for k in range(X.shape[0] - 1):
        x = X[k]
        mode = 1 if x[0] - x[2] > drop else 2 if -x[0] - x[2] > drop else 0
        seen.add(mode)
        Ad, Bd, Fd = hold[mode]
        fits = [Ad @ x + Bd @ [tr["u"].values[k], u2] + Fd for u2 in (-1.0, 1.0)]
        err = min(np.max(np.abs(y - X[k + 1]) / (1 + np.abs(X[k + 1]))) for y in fits)
        assert err < 1e-9, (k, mode, err)
    assert seen == {0, 1, 2}  # the bridge blocked and conducted both ways
    assert float(tr["i_L.1"].std()) > 1.0


#: two mismatched inverters on the bridge, under either law
PARALLEL_NONLINEAR = {"load": "rectifier", "n_inverters": 2,
                      "coordination": ["centralised", "decentralised"],
                      "r_L": 0.05, "L.1": 540e-6, "r_L.1": 0.08}


@pytest.mark.parametrize("loads", [
    PARALLEL_NONLINEAR,
    # numba compiles these for a minute and more (the harmonic source on two inverters: 15
    # states; behind L_s: four modes), each its own kernel (the three in one batch would
    # make one of 15 states and four modes, minutes): slow tests
    pytest.param({**PARALLEL_NONLINEAR, "load": "rectifier_ls"}, marks=pytest.mark.slow),
    pytest.param({**PARALLEL_NONLINEAR, "load": "harmonic"}, marks=pytest.mark.slow)])
def test_the_engines_agree_on_parallel_inverters_with_a_nonlinear_load(loads):
    p = Params.create(**loads, t_end=0.004)
    a, b = simulate(p, engine="numba").metrics, simulate(p, engine="xla").metrics
    for name in ("switchings", "switchings.1"):
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert np.all(a["switchings.1"] > 100)
    for name in ("tracking_error", "v_C_final", "power", "power.1", "circulating_current"):
        np.testing.assert_allclose(a[name], b[name], rtol=1e-9, err_msg=name)


@pytest.mark.slow  # the interpreter takes about 20 s for these 100 steps
@pytest.mark.skipif(not pallas_gpu.available(), reason="Pallas does not import")
def test_pallas_runs_parallel_inverters_with_a_nonlinear_load_and_lowers_them_for_cuda():
    p = Params.create(**{**PARALLEL_NONLINEAR, "load": ["rectifier", "rectifier_ls"]},
                      start="reference", t_end=1e-4)
    b, c = simulate(p, engine="xla").metrics, simulate(p, engine="pallas").metrics
    assert np.all(b["switchings.1"] > 0)
    for name in ("switchings", "switchings.1", "tracking_error", "v_C_final", "i_L_final"):
        np.testing.assert_array_equal(c[name], b[name], err_msg=name)
    text = pallas_gpu.lower_for_cuda(program.build(Params.create(
        load="rectifier_ls", n_inverters=3, r_L=0.1, t_end=1e-5)))
    assert pallas_gpu.TRITON_CALL in text


def test_certify_gives_the_p_of_the_laws_linear_model_and_refuses_ranges_over_the_bridge():
    from hybrid_inverter.analysis import certify

    one = certify.report(Params.create(load="rectifier"))
    assert one["certified"]  # the R_hat = 50 ohm model's P (the bridge's mode 0 has none)
    np.testing.assert_allclose(one["P_closed_form"],
                               certify.report(Params.create(load="R"))["P_closed_form"],
                               rtol=1e-9)
    two = certify.report(Params.create(load="rectifier_ls", n_inverters=2, r_L=0.1))
    assert two["certified"] and np.shape(two["P_certified"]) == (3, 3)  # v_C, i_L1, i_L2 of R_hat
    for kw in ({"largest_range": True}, {"robust": [("R", 30.0, 80.0)]},
               {"fixed_R_hat": 50.0}):
        with pytest.raises(certify.CertifyError, match="not with load = rectifier"):
            certify.report(Params.create(load="rectifier"), **kw)
