"""Parallel inverters on one node: the circuit, the theory, the N-bridge simulation."""

import json

import numpy as np
import pytest

from hybrid_inverter import ParameterError, Params, simulate
from hybrid_inverter.analysis.certify import certify_centralised
from hybrid_inverter.model import circuits, plant, theory
from hybrid_inverter.sim import program
from hybrid_inverter.sweeps.spec import parse_spec
from hybrid_inverter.util.status import Status

W = 2 * np.pi * 60


@pytest.mark.parametrize("load", ["R", "RL", "RLC"])
def test_one_inverter_is_the_single_inverter_theory(load):
    values = {"R": 37.0, "L": 450e-6, "C": 2.5e-3, "V_DC": 1200.0, "L_o": 20e-3,
              "C_o": plant.C_O_DEFAULT, "r_L": 0.1}
    A, B = circuits.circuit(1, load=load, **values)
    A1, B1 = plant.circuit(plant.LOADS[plant.LOAD_NAMES.index(load)],
                           {k: np.asarray(v) for k, v in values.items()})
    np.testing.assert_allclose(A, A1, rtol=1e-15)
    np.testing.assert_allclose(B[:, 0], B1, rtol=1e-15)
    sol = circuits.solve(1, load=load, **values)
    one = theory.solve(A1, B1, W)
    np.testing.assert_allclose(sol.Pi, one.Pi, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sol.Gamma[0], one.Gamma, rtol=1e-9)
    np.testing.assert_allclose(sol.margins[0], one.margin(177.0), rtol=1e-9)


@pytest.mark.parametrize("N", [2, 4, 8])
def test_n_identical_inverters_sharing_equally_are_one_inverter_on_n_times_the_load(N):
    # with equal currents, (N C) v' = N i - v / R is C v' = i - v / (N R): each inverter
    # needs the input of one inverter on the load N R
    sol = circuits.solve(N, R=50.0, r_L=0.1)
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
    sol = circuits.solve(3, L=[450e-6, 540e-6, 400e-6], C=[2.5e-3, 2e-3, 3e-3],
                         V_DC=[1200.0, 1100.0, 1250.0], r_L=[0.0, 0.05, 0.1], load="RL",
                         shares=shares)
    S = np.array([[0.0, W], [-W, 0.0]])
    resid = sol.Pi @ S - sol.A @ sol.Pi - sol.B @ sol.Gamma
    assert np.max(np.abs(resid)) < 1e-9 * np.max(np.abs(sol.A @ sol.Pi))
    np.testing.assert_allclose(sol.Pi[0], [1.0, 0.0])
    # each inverter feeds its own capacitor and its share of the rest: the output currents
    # i_Lj - C_j v' (v' = A[0] x) split as the shares
    currents = sol.Pi[[circuits.current_row(3, j) for j in range(3)]]  # RL: i_o is row 2
    dv = sol.A[0] @ sol.Pi
    out = currents - np.array([2.5e-3, 2e-3, 3e-3])[:, None] * dv[None, :]
    np.testing.assert_allclose(out / out.sum(axis=0), np.array(shares)[:, None] *
                               np.ones((1, 2)), rtol=1e-9)


def test_each_margin_is_the_amplitude_of_the_input_its_share_needs():
    # phasors: V = -j V_m (v = V_m sin), inverter j feeds its capacitor and s_j of the load,
    # I_j = V (j omega C_j + s_j / R), and needs u_j = (2 / V_DC) (V + (r_L + j omega L_j)
    # I_j): its amplitude is V_m ||Gamma_j||
    L, C, r_L, R, V_m = [450e-6, 600e-6], [2.5e-3, 2.0e-3], [0.1, 0.2], 25.0, 177.0
    for shares in ([0.5, 0.5], [0.8, 0.2]):
        sol = circuits.solve(2, R=R, L=L, C=C, r_L=r_L, V_m=V_m, shares=shares)
        V = -1j * V_m
        for j in range(2):
            current = V * (1j * W * C[j] + shares[j] / R)
            u = (2 / 1200.0) * (V + (r_L[j] + 1j * W * L[j]) * current)
            np.testing.assert_allclose(sol.margins[j], abs(u), rtol=1e-9)
    assert not circuits.solve(2, R=R, r_L=0.1, V_m=2000.0).predicted_stable


def test_the_centralised_p_is_certified_by_cvxpy():
    sol = circuits.solve(2, L=[450e-6, 540e-6], r_L=0.1)
    cert = certify_centralised(sol)
    assert cert.certified and cert.relative_difference < 1e-6


def test_bad_circuits_are_errors_or_statuses():
    with pytest.raises(ValueError, match="n_inverters = 9 is out of range"):
        circuits.circuit(9)
    with pytest.raises(ValueError, match="L: 3 values for 2 inverters"):
        circuits.circuit(2, L=[1e-3, 2e-3, 3e-3])
    with pytest.raises(ValueError, match="shares"):
        circuits.solve(2, r_L=0.1, shares=[0.7, 0.7])
    # without resistance in the inductors a current can circulate between two bridges
    # undamped (d/dt (L_1 i_1 - L_2 i_2) depends on the inputs only): A is not Hurwitz,
    # Theorem 1's argument does not apply: a status, no numbers
    sol = circuits.solve(2, r_L=0.0)
    assert sol.status == Status.NOT_HURWITZ and not sol.predicted_stable
    assert np.all(np.isnan(sol.margins))
    assert circuits.solve(2, r_L=[0.0, 0.1]).status == Status.OK


# -- the N-bridge simulation -----------------------------------------------------------------

SAME = ("tracking_error", "previous_error", "rms_error", "thd", "switchings", "peak_i_L",
        "power", "v_C_final", "i_L_final")


@pytest.mark.parametrize("load,N", [("R", 2), ("RL", 3), ("RLC", 2)])
def test_n_identical_inverters_on_the_load_over_n_are_one_inverter_to_rounding(load, N):
    # N equal bridges from equal states (each i_L0, the load's i_o N times one's) on Z / N:
    # each carries what one carries on Z, so every inverter's trajectory is the single
    # inverter's (decentralised: each one's model is one half-bridge on its share, Z, and
    # it measures its share of i_o: the law is the same)
    base = {"load": load, "t_end": 0.02, "r_L": 0.05, "i_L0": 3.0}
    one = simulate(Params.create(R=40.0, L_o=0.02, C_o=plant.C_O_DEFAULT, i_o0=1.0, **base),
                   engine="xla").metrics
    many = simulate(Params.create(R=40.0 / N, L_o=0.02 / N, C_o=plant.C_O_DEFAULT * N,
                                  i_o0=1.0 * N, n_inverters=N, **base), engine="xla").metrics
    for name in SAME:
        np.testing.assert_allclose(many[name], one[name], rtol=1e-9, atol=1e-9, err_msg=name)
    for q in range(1, N):
        assert int(many[f"switchings.{q}"]) == int(one["switchings"])
        np.testing.assert_allclose(many[f"power.{q}"], one["power"], rtol=1e-9)
        np.testing.assert_allclose(many[f"peak_i_L.{q}"], one["peak_i_L"], rtol=1e-9)
    assert float(many["circulating_current"]) < 1e-9
    assert float(many["sharing_error"]) < 1e-9
    # no theorem covers the decentralised law: a status, not a margin
    assert int(many["theory_status"]) == Status.NOT_COVERED
    assert np.isnan(many["predicted_margin"]) and not bool(many["predicted_stable"])


def test_the_centralised_law_tracks_where_the_theorem_says_and_is_lost_past_it():
    # mismatched filters (L differing by 20 %), r_L > 0 (else A is not Hurwitz): margins
    # 0.25, 0.85, 1.27 at V_m = 177, 600, 900 V (the largest of the two inverters')
    V_m = np.array([177.0, 600.0, 900.0])
    p = Params.create(n_inverters=2, R=25.0, r_L=0.1, coordination="centralised", V_m=V_m,
                      t_end=0.3, **{"L.1": 540e-6})
    m = simulate(p, engine="xla").metrics
    margins = [circuits.solve(2, R=25.0, r_L=0.1, L=[450e-6, 540e-6], V_m=v).margins.max()
               for v in V_m]
    np.testing.assert_allclose(m["predicted_margin"], margins, rtol=1e-12)
    np.testing.assert_array_equal(m["predicted_stable"], [True, True, False])
    np.testing.assert_array_equal(m["verdict"], [0, 0, 2])  # converged, converged, lost
    assert np.all(m["tracking_error"][:2] < 0.01 * V_m[:2])
    assert m["tracking_error"][2] > 0.3 * V_m[2]
    # the mismatch shows in the sharing: the larger inductor carries less, within 1 %
    assert np.all((m["sharing_error"][:2] > 1e-3) & (m["sharing_error"][:2] < 0.01))
    assert np.all(m["power"][:2] < m["power.1"][:2])


def test_without_resistance_the_centralised_law_has_no_controller_and_no_numbers():
    # in a batch, the system without a controller is a status (the other runs)
    m = simulate(Params.create(n_inverters=2, R=25.0, coordination="centralised",
                               r_L=[0.0, 0.1], t_end=1e-3), engine="xla").metrics
    assert int(m["status"][0]) == Status.NOT_HURWITZ == int(m["theory_status"][0])
    for name in ("tracking_error", "power", "power.1", "circulating_current"):
        assert np.isnan(m[name][0]), name
    assert int(m["switchings.1"][0]) == -1
    assert int(m["status"][1]) == Status.OK and m["switchings.1"][1] > 0
    # alone it is refused before any work
    with pytest.raises(ParameterError, match="r_L = 0 is out of range for the centralised law"):
        simulate(Params.create(n_inverters=2, R=25.0, coordination="centralised",
                               t_end=1e-3), engine="xla")


def test_a_batch_may_mix_inverter_counts_and_absent_inverters_have_no_results():
    N = np.array([1, 2, 3])
    m = simulate(Params.create(n_inverters=N, R=30.0 / N, t_end=0.02), engine="xla").metrics
    one = simulate(Params.create(R=30.0, t_end=0.02), engine="xla").metrics  # (a period)
    for name in SAME:  # every system is the single inverter on 30 ohm
        np.testing.assert_allclose(m[name], np.full(3, one[name]), rtol=1e-9, atol=1e-9,
                                   err_msg=name)
    np.testing.assert_array_equal(m["switchings.1"], [-1, one["switchings"], one["switchings"]])
    np.testing.assert_array_equal(m["switchings.2"][:2], [-1, -1])
    assert np.isnan(m["power.2"][0]) and np.isnan(m["power.2"][1])
    assert np.all(m["sharing_error"] < 1e-9)
    # the single inverter keeps the theorem's margin
    assert m["theory_status"][0] == Status.OK and np.isfinite(m["predicted_margin"][0])


def test_unequal_shares_are_the_decentralised_models_loads():
    # weights 2 : 1 - inverter 1 is designed for 3/2 of R's conductance share, inverter 2
    # for 1/3: the first carries more
    m = simulate(Params.create(n_inverters=2, R=25.0, share=2.0, t_end=0.05),
                 engine="xla").metrics
    assert float(m["power"]) > 1.5 * float(m["power.1"])


def test_what_parallel_inverters_do_not_run_with_is_a_one_line_error():
    for kw, match in (({"k_p": 0.01, "coordination": "centralised", "r_L": 0.1},
                       "coordination = centralised .* droop"), ({"estimator": "on"}, "estimator"),
                      ({"noise_v": 1.0}, "noise_v"), ({"L_hat": 5e-4}, "L_hat")):
        with pytest.raises(ParameterError, match=match):
            simulate(Params.create(n_inverters=2, t_end=1e-4, **kw), engine="xla")
    with pytest.raises(ParameterError, match="n_inverters = 9 is out of range: .* >= 1 and <= 8"):
        Params.create(n_inverters=9)
    with pytest.raises(ParameterError, match="unknown parameter 'L.8'.*L.q"):
        Params.create(**{"L.8": 1e-3})
    with pytest.raises(ParameterError, match=r"L\.1 = -1 is out of range"):
        Params.create(n_inverters=2, **{"L.1": -1.0})


def test_per_inverter_values_in_a_spec_are_lists_or_dotted_keys():
    import tomllib

    spec = parse_spec(tomllib.loads(
        '[fixed]\nn_inverters = 3\nL = [450e-6, 540e-6, 500e-6]\nC.2 = 2e-3\nt_end = 0.01\n'
        '[axes]\nR = [10.0, 20.0]\n"r_L.1" = [0.0, 0.1]\n'))
    p = spec.params().flat()
    assert float(p.plant.L[0]) == 450e-6 and float(p.parallel.L_1[0]) == 540e-6
    assert float(p.parallel.L_2[0]) == 500e-6 and float(p.parallel.C_2[0]) == 2e-3
    assert float(p.parallel.C_1[0]) == 2.5e-3  # follows C
    np.testing.assert_array_equal(np.unique(p.parallel.r_L_1), [0.0, 0.1])
    from hybrid_inverter.sweeps.variables import variables_of

    names = variables_of(spec)
    assert {"power.1", "power.2", "switchings.2", "sharing_error",
            "circulating_current"} <= set(names)
    with pytest.raises(Exception, match="fixed.L: 9 values"):
        parse_spec(tomllib.loads("[fixed]\nL = [" + ", ".join(["1e-3"] * 9) + "]\n"
                                 "[axes]\nR = [1.0]\n"))


MISMATCHED = {"n_inverters": 2, "R": 25.0, "r_L": 0.1, "L.1": 540e-6, "C.1": 2e-3,
              "hysteresis": 0.5, "delay": 1}


LINES = {"L_line": 1e-4, "R_line": 0.05, "L_line.1": 3e-4}


def test_the_circulating_current_is_the_fundamental_of_each_bridges_excess_from_its_trace():
    # d_q = i_oq - s_q sum_k i_ok over the last reference period (n_T = 16,667 samples up to
    # sample N), i_oq = i_Lq - C_q v_C' on one node (v_C' = (sum i_L - v_C / R) / sum C);
    # its fundamental on the reference's phase, RMS, the largest over the bridges (the run
    # projects on z / |z| at each sample, this on sin, cos of omega t)
    p = Params.create(coordination="centralised", t_end=0.02, **MISMATCHED)
    r = simulate(p, save_every=1)
    T = r.trace
    v, i0, i1 = T.v_C.values, T.i_L.values, T["i_L.1"].values
    R, C0, C1 = MISMATCHED["R"], float(p.plant.C), MISMATCHED["C.1"]
    vdot = (i0 + i1 - v / R) / (C0 + C1)
    theta = W * T.t.values
    w = slice(len(v) - 16_667, None)
    fundamental, rms = [], []
    for d in (i0 - C0 * vdot - 0.5 * v / R, i1 - C1 * vdot - 0.5 * v / R):
        a, b = (2.0 / 16_667 * np.sum(d[w] * f(theta[w])) for f in (np.sin, np.cos))
        fundamental.append(np.sqrt(0.5 * (a * a + b * b)))
        rms.append(np.sqrt(np.mean(d[w] ** 2)))
    assert max(fundamental) > 1e-3  # mismatched bridges: a current circulates
    np.testing.assert_allclose(float(r.metrics["circulating_current"]), max(fundamental),
                               rtol=1e-9)
    np.testing.assert_allclose(float(r.metrics["circulating_rms"]), max(rms), rtol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("lines", [{}, LINES])
def test_numba_and_xla_agree_on_parallel_inverters(lines):
    p = Params.create(coordination=["decentralised", "centralised"], t_end=0.01, **MISMATCHED,
                      **lines)
    a = simulate(p, engine="xla").metrics
    b = simulate(p, engine="numba").metrics
    for name in SAME + ("switchings.1", "power.1", "circulating_current", "sharing_error"):
        np.testing.assert_allclose(b[name], a[name], rtol=1e-9, atol=1e-9, err_msg=name)


@pytest.mark.parametrize("lines", [{}, LINES])
def test_pallas_runs_parallel_inverters_as_xla_and_lowers_them_for_cuda(lines):
    from hybrid_inverter.sim.engines import pallas_gpu

    if not pallas_gpu.available():
        pytest.skip("Pallas does not import")
    p = Params.create(coordination=["decentralised", "centralised"], t_end=2e-4,
                      **MISMATCHED, **lines)
    a = simulate(p, engine="xla").metrics
    b = simulate(p, engine="pallas").metrics  # interpret mode on the CPU: XLA's arithmetic
    for name in SAME + ("switchings.1", "power.1", "circulating_current"):
        np.testing.assert_array_equal(b[name], a[name], err_msg=name)
    text = pallas_gpu.lower_for_cuda(program.build(Params.create(
        t_end=1e-5, n_inverters=3, r_L=0.1, **lines)))
    assert text.count("stablehlo.custom_call") == 1


# -- line impedance: each inverter its own node and line to the load -----------------------

def test_with_lines_the_centralised_margin_is_the_input_its_share_needs_through_its_line():
    # phasors, R load: V_o = -j V_m on the load, line j carries s_j V_o / R, its capacitor
    # sits at V_Cj = V_o + Z_line,j I_j, its inductor carries I_j + j omega C_j V_Cj, and the
    # bridge needs u_j = (2 / V_DC) (V_Cj + (r_L + j omega L_j) I_Lj)
    L, C, r_L, Rl, Ll = [450e-6, 600e-6], [2.5e-3, 2e-3], [0.1, 0.2], [0.05, 0.1], [1e-4, 3e-4]
    R, V_m = 25.0, 177.0
    sol = circuits.solve(2, R=R, L=L, C=C, r_L=r_L, R_line=Rl, L_line=Ll, V_m=V_m)
    assert sol.status == Status.OK
    V = -1j * V_m
    for j in range(2):
        current = 0.5 * V / R
        Vc = V + (Rl[j] + 1j * W * Ll[j]) * current
        iL = current + 1j * W * C[j] * Vc
        u = (2 / 1200.0) * (Vc + (r_L[j] + 1j * W * L[j]) * iL)
        np.testing.assert_allclose(sol.margins[j], abs(u), rtol=1e-9)
    S = np.array([[0.0, W], [-W, 0.0]])
    resid = sol.Pi @ S - sol.A @ sol.Pi - sol.B @ sol.Gamma
    assert np.max(np.abs(resid)) < 1e-9 * np.max(np.abs(sol.A @ sol.Pi))
    circ = circuits.circuit(2, R=R, L=L, C=C, r_L=r_L, R_line=Rl, L_line=Ll)
    np.testing.assert_allclose(circ.v_load @ sol.Pi, [1.0, 0.0], atol=1e-12)
    assert certify_centralised(sol).certified
    for load in ("RL", "RLC"):  # every load type with lines: Hurwitz, solvable, certified
        s = circuits.solve(3, load=load, R=20.0, r_L=0.1, L_line=2e-4, R_line=0.02)
        assert s.status == Status.OK and s.predicted_stable, load


def test_a_system_without_lines_in_a_batch_with_lines_runs_as_alone():
    # the layout keeps each inverter's capacitor voltage, line current and the load's voltage
    # in rows of their own; a system on one node mirrors them (its own states untouched)
    kw = dict(R=25.0, n_inverters=2, r_L=0.1, t_end=0.01, **{"L.1": 540e-6})
    for co in ("decentralised", "centralised"):
        alone = simulate(Params.create(coordination=co, **kw), engine="xla").metrics
        mixed = simulate(Params.create(coordination=co, L_line=[0.0, 1e-4],
                                       R_line=[0.0, 0.05], **kw), engine="xla").metrics
        for name in SAME + ("switchings.1", "power.1", "circulating_current",
                            "sharing_error"):
            np.testing.assert_allclose(mixed[name][0], alone[name], rtol=1e-12, atol=1e-12,
                                       err_msg=f"{co} {name}")
        assert np.isnan(alone.get("capacitor_error", np.nan))  # no lines: no such output
        np.testing.assert_allclose(mixed["capacitor_error"][0], alone["tracking_error"],
                                   rtol=1e-12)


def test_the_decentralised_load_voltage_drops_by_the_line_the_centralised_holds_it():
    # each decentralised law holds its own capacitor on the reference; the load sees that
    # minus the line's drop, V_m |Z_line / (R / s + Z_line)| (give or take the sampled
    # law's own fundamental error, 0.35 V here); the centralised law regulates the load's
    # voltage itself
    W_ = 2 * np.pi * 60
    L_line = np.array([1e-3, 3e-3])
    base = dict(n_inverters=2, R=25.0, r_L=0.1, L_line=L_line, R_line=0.05, t_end=0.3)
    dec = simulate(Params.create(**base), engine="xla").metrics
    cen = simulate(Params.create(coordination="centralised", **base), engine="xla").metrics
    Z = 0.05 + 1j * W_ * L_line
    drop = 177.0 * np.abs(Z / (50.0 + Z))
    assert np.all(np.abs(dec["fundamental_error"] - drop) < 0.5)
    assert np.all(dec["capacitor_error"] < 0.01 * 177.0)
    assert np.all(cen["fundamental_error"] < 0.5)
    assert np.all(cen["capacitor_error"] > dec["capacitor_error"])  # it pushes its nodes
    assert np.all(cen["predicted_stable"])


def test_one_inverter_may_have_a_line_and_then_runs_as_a_parallel_circuit():
    m = simulate(Params.create(L_line=[1e-3, 3e-3], r_L=0.1, t_end=0.3), engine="xla").metrics
    drop = 177.0 * np.abs(1j * 2 * np.pi * 60 * np.array([1e-3, 3e-3])
                          / (50.0 + 1j * 2 * np.pi * 60 * np.array([1e-3, 3e-3])))
    assert np.all(np.abs(m["fundamental_error"] - drop) < 0.5)
    assert np.all(m["capacitor_error"] < 0.01 * 177.0)
    for kw, match in (({"k_p": 0.01, "coordination": "centralised", "r_L": 0.1},
                       "coordination = centralised .* droop"), ({"estimator": "on"}, "estimator"),
                      ({"noise_i": 0.1}, "noise_v")):
        with pytest.raises(ParameterError, match=match):
            simulate(Params.create(L_line=1e-3, t_end=1e-4, **kw), engine="xla")


def test_a_line_needs_inductance():
    with pytest.raises(ParameterError, match="L_line.1 = 0 is out of range"):
        simulate(Params.create(n_inverters=2, R_line=0.1, L_line=1e-4, t_end=1e-4,
                               **{"L_line.1": 0.0}), engine="xla")
    with pytest.raises(ValueError, match="L_line"):
        circuits.circuit(2, R_line=0.1)


# -- each inverter its own droop layer --------------------------------------------------------

#: Two inverters, the second's filter inductor 20 % larger, gains 2 : 1 with P* = 0: the
#: droop alone sets the split (P_q in proportion to 1 / k_p,q).  The hybrid law's output
#: impedance is capacitive (about 1 / (j omega C)), so on one node the droop that
#: synchronises is the reversed one (k_p < 0); through 5 mH lines (inductive overall) the
#: conventional one.
DROOP_PAIR = {"n_inverters": 2, "R": 25.0, "r_L": 0.1, "L.1": 540e-6, "P_star": 0.0,
              "k_p": np.array([-2e-4, 2e-4]), "k_p.1": np.array([-4e-4, 4e-4]),
              "L_line": np.array([0.0, 5e-3]), "R_line": np.array([0.0, 0.05])}


@pytest.mark.slow  # over 15 s here; its claim is checked by reproduce --beyond --quick in CI
def test_droop_shares_the_load_as_its_closed_form_says_with_mismatched_filters():
    m = simulate(Params.create(t_end=1.0, **DROOP_PAIR), engine="xla").metrics
    assert np.all(m["status"] == Status.OK) and np.all(m["droop_settled"])
    # the closed form: one frequency, P_q = P*_q - (omega - omega*) / k_p,q
    np.testing.assert_allclose(m["P_ss"] / m["P_ss.1"], 2.0, rtol=1e-12)
    assert np.all(m["droop_sharing_error"] < 0.01), m["droop_sharing_error"]
    np.testing.assert_allclose(m["power"] / (m["power"] + m["power.1"]), 2 / 3, rtol=0.01)
    # both inverters settle at the closed form's frequency, together
    np.testing.assert_allclose(m["omega_final"], m["omega_ss"], rtol=1e-6)
    np.testing.assert_allclose(m["omega_final.1"], m["omega_ss"], rtol=1e-6)
    # the measured powers (alpha-beta: twice the mean power) are the closed form's too
    np.testing.assert_allclose(m["P_final"], m["P_ss"], rtol=0.01)
    np.testing.assert_allclose(m["P_final.1"], m["P_ss.1"], rtol=0.01)


def test_the_parallel_droops_closed_form():
    from hybrid_inverter.layers.droop import operating_point_parallel

    def point(**kw):
        p = Params.create(n_inverters=3, R=20.0, V_m=200.0, **kw).flat()
        return {k: v[0] for k, v in operating_point_parallel(p, circuits.counts(p), 3).items()}

    P = 200.0 ** 2 / 20.0  # the load's alpha-beta power
    o = point(k_p=1e-4, **{"k_p.1": 2e-4, "k_p.2": 4e-4, "P_star": 0.0})
    w = np.array([1e4, 5e3, 2.5e3]) / 1.75e4  # in proportion to 1 / k_p
    for q, sfx in enumerate(("", ".1", ".2")):
        np.testing.assert_allclose(o[f"P_ss{sfx}"], w[q] * P, rtol=1e-12)
    np.testing.assert_allclose(o["omega_ss"], W - P / 1.75e4, rtol=1e-12)
    # default setpoints: each its share of V_m^2 / R, at omega*
    o = point(k_p=1e-4, share=2.0)
    np.testing.assert_allclose([o["P_ss"], o["P_ss.1"], o["P_ss.2"]], [P / 2, P / 4, P / 4])
    np.testing.assert_allclose(o["omega_ss"], W, rtol=1e-15)
    # one isochronous inverter (k_p = 0) takes what the others' setpoints leave
    o = point(k_p=0.0, **{"k_p.1": 1e-4, "k_p.2": 1e-4, "P_star": 100.0})
    np.testing.assert_allclose([o["P_ss"], o["P_ss.1"], o["P_ss.2"]], [P - 200, 100, 100])
    assert np.isnan(point(k_p=0.0, **{"k_p.1": 0.0, "k_p.2": 1e-4})["P_ss"])  # split unknown


@pytest.mark.slow
def test_numba_and_xla_agree_on_parallel_droop():
    p = Params.create(t_end=0.01, **DROOP_PAIR)
    a = simulate(p, engine="xla").metrics
    b = simulate(p, engine="numba").metrics
    for name in SAME + ("power.1", "circulating_current", "omega_final", "omega_final.1",
                        "P_final", "P_final.1", "V_m_final.1"):
        np.testing.assert_allclose(b[name], a[name], rtol=1e-9, atol=1e-9, err_msg=name)


def test_pallas_runs_parallel_droop_as_xla_and_lowers_it_for_cuda():
    from hybrid_inverter.sim.engines import pallas_gpu

    if not pallas_gpu.available():
        pytest.skip("Pallas does not import")
    p = Params.create(t_end=3e-4, **DROOP_PAIR)  # three droop updates
    a = simulate(p, engine="xla").metrics
    b = simulate(p, engine="pallas").metrics
    for name in SAME + ("power.1", "omega_final", "omega_final.1", "P_final.1"):
        np.testing.assert_array_equal(b[name], a[name], err_msg=name)
    text = pallas_gpu.lower_for_cuda(program.build(Params.create(
        t_end=1e-5, n_inverters=3, r_L=0.1, k_p=-1e-4, L_line=1e-3)))
    assert text.count("stablehlo.custom_call") == 1


def test_certify_gives_the_centralised_p_of_parallel_inverters(tmp_path, capsys):
    from hybrid_inverter.cli import main

    rc = main(["certify", "--set", "n_inverters=2", "--set", "r_L=0.1", "--set", "L.1=540e-6",
               "--set", "R=25", "--json"])
    out = json.loads(capsys.readouterr().out)
    sol = circuits.solve(2, L=[450e-6, 540e-6], r_L=0.1, R=25.0)
    assert rc == 0 and out["certified"] and out["parameters"]["n_inverters"] == 2
    np.testing.assert_allclose(out["P_certified"], sol.P, rtol=1e-6)
    np.testing.assert_allclose([out["parameters"]["margin"], out["parameters"]["margin.1"]],
                               sol.margins, rtol=1e-12)
    assert main(["certify", "--set", "n_inverters=2"]) == 1  # lossless: not Hurwitz
    assert "not Hurwitz" in capsys.readouterr().out
    assert main(["certify", "--set", "n_inverters=2", "--set", "r_L=0.1",
                 "--robust", "R=20:30"]) == 2
    assert "not with n_inverters >= 2" in capsys.readouterr().err


def test_a_sweeps_agreement_leaves_out_the_points_no_theorem_covers(tmp_path):
    from hybrid_inverter.sweeps.sweep import run_sweep

    spec = parse_spec({"sweep": {"name": "t"}, "fixed": {"n_inverters": 2, "r_L": 0.1,
                                                          "t_end": 0.005},
                       "axes": {"coordination": ["decentralised", "centralised"],
                                "R": [25.0, 50.0]}})
    conf = run_sweep(spec, tmp_path / "s", engine="xla", progress=False)["agreement"][
        "confusion"]
    assert conf["not_covered"] == 2  # the decentralised law's two points
    assert sum(v for k, v in conf.items() if k.startswith("predicted_")) == 2
