"""The sampled-data verdict (converged / bounded / lost), its metrics, and the sampled-data
regulator equations."""

import numpy as np
import pytest

from hybrid_inverter import Params, simulate
from hybrid_inverter.core.verdict import NOT_COMPUTED, Verdict, classify
from hybrid_inverter.model import discretize, plant, theory
from hybrid_inverter.model.circuits import circuit_values
from hybrid_inverter.util.status import Status


def test_classify_on_constructed_cases():
    V_m = 100.0
    cases = {  # status, tracking error, previous period's error, fundamental error
        "converged": (Status.OK, 0.5, 0.6, 0.1, Verdict.CONVERGED),
        "bounded ripple": (Status.OK, 20.0, 19.0, 12.0, Verdict.BOUNDED),
        "still converging": (Status.OK, 20.0, 25.0, 15.0, Verdict.BOUNDED),
        "growing": (Status.OK, 40.0, 20.0, 10.0, Verdict.LOST),
        "locked far off": (Status.OK, 150.0, 150.0, 60.0, Verdict.LOST),
        "diverged": (Status.NONFINITE, np.nan, np.nan, np.nan, Verdict.LOST),
        "droop out of range": (Status.DROOP, 5.0, 5.0, 1.0, Verdict.LOST),
        "no whole previous period": (Status.OK, 20.0, np.nan, 10.0, Verdict.BOUNDED),
        "no controller": (Status.NOT_HURWITZ, np.nan, np.nan, np.nan, NOT_COMPUTED),
    }
    cols = list(zip(*cases.values(), strict=True))
    got = classify(*(np.asarray(c) for c in cols[:4]), V_m)
    want = np.asarray(cols[4], np.int8)
    for name, g, w in zip(cases, got, want, strict=True):
        assert g == w, name
    # thresholds move the classes
    assert classify(Status.OK, 20.0, 19.0, 12.0, V_m, converged_below=0.25) == Verdict.CONVERGED
    assert classify(Status.OK, 20.0, 19.0, 12.0, V_m, lost_above=0.1) == Verdict.LOST
    assert classify(Status.OK, 20.0, 15.0, 12.0, V_m, growth=1.2) == Verdict.LOST


def test_verdicts_of_simulated_runs():
    runs = Params.create(t_end=[4.0, 0.5, 0.5], f_s=[1e6, 2e4, 1e6], V_m=[177.0, 177.0, 800.0])
    m = simulate(runs).metrics
    # Fig. 3 converges (0.38 V); at 20 kHz the sampled law keeps a band of tens of volts
    # that does not grow; at V_m = 800 V (margin 1.12) the loop is locked far off
    assert list(m["verdict"]) == [Verdict.CONVERGED, Verdict.BOUNDED, Verdict.LOST]
    assert 10 < m["tracking_error"][1] < 60 and m["fundamental_error"][2] > 400


def test_previous_error_is_the_max_over_the_period_before_the_last():
    p = Params.create(t_end=0.05, f_s=2e5)
    r = simulate(p, save_every=1)
    k = r.trace["k"].values
    e = np.abs(r.trace["v_C"].values - r.trace["v_C_ref"].values)
    n_T = round(2 * np.pi * 2e5 / float(p.reference.omega))
    N = int(p.n_steps)
    last = (k >= N - n_T + 1) & (k <= N)
    prev = (k >= N - 2 * n_T + 1) & (k < N - n_T + 1)
    assert r.metrics["tracking_error"] == pytest.approx(e[last].max(), rel=1e-12)
    assert r.metrics["previous_error"] == pytest.approx(e[prev].max(), rel=1e-12)
    short = simulate(Params.create(t_end=0.02)).metrics  # shorter than two periods
    assert np.isnan(short["previous_error"]) and np.isfinite(short["tracking_error"])


def test_fundamental_error_is_the_phasor_distance_from_the_reference():
    """The error's fundamental by a least-squares fit over the last period (its first
    sample weighted so that the window spans one period exactly), from the trace."""
    p = Params.create(t_end=0.05, f_s=2e5)
    w = float(p.reference.omega)
    r = simulate(p, save_every=1)
    n_T = round(2 * np.pi * 2e5 / w)
    v = r.trace["v_C"].values[-n_T:]
    z1 = r.trace["v_C_ref"].values[-n_T:]
    t = r.trace["t"].values[-n_T:]
    weight = np.ones(n_T)
    weight[0] = 1 + 2 * np.pi * 2e5 / w - n_T
    basis = np.stack([np.ones(n_T), np.sin(w * t), np.cos(w * t)], axis=1)
    sw = np.sqrt(weight)
    (dc, a, b), *_ = np.linalg.lstsq(basis * sw[:, None], (v - z1) * sw, rcond=None)
    assert r.metrics["fundamental_error"] == pytest.approx(np.hypot(a, b), rel=1e-6)
    assert r.metrics["dc_error"] == pytest.approx(dc, rel=1e-6)
    # the old projection (2/n sum over round(f_s / f) samples) is off by its leakage
    a_old, b_old = 2 * np.mean(v * z1 / 177.0), 2 * np.mean(v * np.cos(w * t))
    assert abs(np.hypot(a_old - 177.0, b_old) / np.hypot(a, b) - 1) > 1e-6


def plant_of(p):
    A, B = plant.circuit(plant.LOADS[0], circuit_values(p.flat(), np.array([0]), hat=False))
    return A[0], B[0]


def test_sampled_regulator_is_exact_for_the_zoh_map_and_tends_to_the_continuous_one():
    p = Params.create()
    A, B = plant_of(p)
    w = float(p.reference.omega)
    _, G, _ = theory.regulator(A, B, w)
    diffs = []
    for f_s in (1e4, 1e5, 1e6):
        dt = 1.0 / f_s
        Ad, Bd = discretize.zoh(A, B, dt)
        c, s = discretize.rotation(w, dt)
        Pi_d, G_d, ok = theory.regulator_sampled(Ad, Bd, c, s)
        assert ok
        S_d = np.array([[c, s], [-s, c]])
        np.testing.assert_allclose(Pi_d @ S_d, Ad @ Pi_d + np.outer(Bd, G_d), atol=1e-9)
        # the reference state is exactly invariant under u_k = Gamma_d z_k
        z = np.array([0.0, 177.0])
        x = Pi_d @ z
        for _ in range(50):
            x, z = Ad @ x + Bd * (G_d @ z), S_d @ z
        np.testing.assert_allclose(x, Pi_d @ z, rtol=1e-9, atol=1e-9)
        diffs.append(np.linalg.norm(G_d - G) / np.linalg.norm(G))
    assert diffs[0] > diffs[1] > diffs[2] and diffs[2] < 1e-3  # Gamma_d -> Gamma as dt -> 0
    m = simulate(Params.create(t_end=0.01, f_s=[1e4, 1e6])).metrics
    assert np.all(np.abs(m["predicted_margin_sampled"] - m["predicted_margin"]) < 1e-3)


@pytest.mark.slow  # CI checks the sampling verdicts in reproduce --beyond --quick (.ci/run)
def test_a_sampling_rate_sweep_reports_verdicts_per_f_s(tmp_path):
    from hybrid_inverter.sweeps.spec import parse_spec
    from hybrid_inverter.sweeps.sweep import open_sweep, run_sweep

    spec = parse_spec({"fixed": {"t_end": 1.0, "v_C0": 0.0},
                       "axes": {"f_s": [1e4, 2e4, 2e6], "delay": [0, 3]}})
    summary = run_sweep(spec, tmp_path / "s")
    ds = open_sweep(tmp_path / "s")
    v = np.asarray(ds["verdict"].values)
    assert v.shape == (3, 2) and v[2, 0] == Verdict.CONVERGED and v[1, 0] == Verdict.BOUNDED
    assert v[0, 1] == Verdict.LOST  # 10 kHz with a 3-sample delay: locked far off
    per = summary["verdicts"]["per_f_s"]
    assert [row["f_s"] for row in per] == [1e4, 2e4, 2e6]
    assert per[0]["lost"] == 1 and per[2]["estimate_agrees"] == 1.0
    assert np.asarray(ds["estimated_verdict"].values)[2, 0] == Verdict.CONVERGED
    assert summary["verdicts"]["all"]["converged"] + summary["verdicts"]["all"]["bounded"] \
        + summary["verdicts"]["all"]["lost"] == 6


@pytest.mark.parametrize("metrics, fragment", [
    ({"lost_above": 0}, "metrics.lost_above = 0 must be a number > 0"),
    ({"growth": 1.0}, "metrics.growth = 1.0 must be a number > 1"),
    ({"growth": True}, "metrics.growth = True must be"),
])
def test_bad_verdict_thresholds_are_one_line_errors(metrics, fragment):
    from hybrid_inverter.sweeps.spec import SpecError, parse_spec

    with pytest.raises(SpecError, match=fragment):
        parse_spec({"axes": {"f_s": [1e5, 1e6]}, "metrics": metrics})


def test_predicted_sampling_error_matches_the_simulated_fundamental_without_delay():
    # tau = 1 / f_s: the prediction is within 10 % of the simulated fundamental error from
    # 10 kHz to 1 MHz (2 s from rest, Table I); with a delay it overestimates, at most 2x
    p = Params.create(t_end=2.0, v_C0=0.0, f_s=[1e4, 1e5, 1e6, 1e5], delay=[0, 0, 0, 2])
    m = simulate(p).metrics
    ratio = m["estimated_error_sampled"] / m["fundamental_error"]
    assert np.all(np.abs(ratio[:3] - 1) < 0.1), ratio
    assert 1.0 < ratio[3] < 2.0, ratio
    assert list(m["estimated_verdict"]) == list(m["verdict"]) == [
        Verdict.BOUNDED, Verdict.BOUNDED, Verdict.CONVERGED, Verdict.BOUNDED]
    # no prediction where it does not apply
    q = simulate(Params.create(t_end=0.01, dwell=3)).metrics
    assert np.isnan(q["estimated_error_sampled"]) and q["estimated_verdict"] == NOT_COMPUTED


def test_clipping_loss_and_the_prediction_past_the_bridge_limit():
    from hybrid_inverter.core.verdict import predict
    from hybrid_inverter.model.theory import clipping_loss

    loss = clipping_loss(np.array([0.5, 1.0, 2.0, np.nan]))
    assert loss[0] == loss[1] == 0.0 and np.isnan(loss[3])
    # the fundamental of clip(2 sin) from its Fourier integral
    t = np.linspace(0.0, 2 * np.pi, 200001)[:-1]
    f1 = 2 * np.mean(np.clip(2 * np.sin(t), -1, 1) * np.sin(t))
    assert loss[2] == pytest.approx(1 - f1 / 2, rel=1e-6)
    # past the limit the estimate says lost, however small its clipping loss (the estimate
    # of the error is several times low there: at V_m = 900 V it gave 100 V where the
    # simulation has 745 V, and called it bounded)
    assert predict(0.997, 0.5, 177.0) == Verdict.CONVERGED
    assert predict(1.003, 0.5 + 177.0 * clipping_loss(1.003), 177.0) == Verdict.LOST
    assert predict(3.0, 177.0 * clipping_loss(3.0), 177.0) == Verdict.LOST
    assert predict(1.26, 100.0, 900.0) == Verdict.LOST
    # a controller model that is not the plant: no prediction
    m = simulate(Params.create(t_end=0.01, R=60.0, R_hat=50.0)).metrics
    assert m["estimated_verdict"] == NOT_COMPUTED


def test_a_large_offset_of_v_C_is_lost_even_where_its_fundamental_tracks():
    # the paper's law on a light rectifier with a 50-ohm model drifted onto a 460 V DC
    # offset with its fundamental 10 V off: that is not "bounded"
    V_m = 177.0
    assert classify(Status.OK, 473.0, 472.8, 10.2, V_m, dc_error=459.9) == Verdict.LOST
    assert classify(Status.OK, 473.0, 472.8, 10.2, V_m, dc_error=-459.9) == Verdict.LOST
    assert classify(Status.OK, 3.0, 3.0, 1.0, V_m, dc_error=1.0) == Verdict.BOUNDED
    # DC and fundamental each under the bound, their sum (the fit's peak error) over it
    assert classify(Status.OK, 95.0, 95.0, 50.0, V_m, dc_error=45.0) == Verdict.LOST
