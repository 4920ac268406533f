"""Scheduled runs per segment, and the prediction for a controller model that is not the plant
(hybrid_inverter.model.theory.mismatch)."""

import json

import numpy as np
import pytest

from hybrid_inverter import Params, simulate
from hybrid_inverter.analysis.certify import fixed_controller_range
from hybrid_inverter.model import plant, theory
from hybrid_inverter.model.circuits import circuit_values
from hybrid_inverter.sim import program
from hybrid_inverter.sim.run import SEGMENT_METRICS
from hybrid_inverter.sim.scenario import parse_scenario, run_scenario

WINDOWED = ("tracking_error", "previous_error", "rms_error", "thd", "fundamental_error")
STEPS = {"fixed": {"t_end": 0.12},  # (segments of 2.4 reference periods)
         "events": [{"t": 0.04, "R": 45.0, "controller": "fixed"},
                    {"t": 0.08, "R": 20.0, "controller": "updated"}]}


def mismatch_of(values):
    """theory.mismatch for flat parameters ``values`` (the R load)."""
    p = Params.create(values).flat()
    load = plant.LOADS[int(p.plant.load[0])]
    A, B = plant.circuit(load, circuit_values(p, slice(None), hat=False))
    A_h, B_h = plant.circuit(load, circuit_values(p, slice(None), hat=True))
    model = theory.solve(A_h, B_h, p.reference.omega)
    g, _ = model.gains(B_h)
    return theory.mismatch(A, B, g, model.Pi, p.reference.omega, p.reference.V_m), model


def test_each_segment_reports_its_own_last_period():
    r = run_scenario(parse_scenario(STEPS))
    assert len(r.segments) == 3
    first = simulate(Params.create(t_end=0.04))  # the run up to the first event
    for name in WINDOWED + ("status", "verdict", "predicted_margin", "predicted_stable"):
        assert r.segments[0].metrics[name] == first.metrics[name], name
    for name in WINDOWED:  # the last segment (two periods and more long): the run's
        assert r.segments[-1].metrics[name] == r.metrics[name], name
    counts = [int(s.metrics["switchings"]) for s in r.segments]
    assert sum(counts) == int(r.metrics["switchings"])
    assert counts[0] == int(first.metrics["switchings"])
    assert [s.mode for s in r.segments] == ["start", "fixed", "updated"]
    # each segment has the segment metrics the run computes (the transients only asked for)
    assert {m for m in SEGMENT_METRICS if m in r.metrics} <= set(r.segments[1].metrics)
    assert "peak_deviation" not in r.segments[1].metrics
    table = r.summary()["segments"]
    assert [(s["t_start"], s["t_end"]) for s in table] == [(0, 0.04), (0.04, 0.08), (0.08, 0.12)]
    assert [s["R"] for s in table] == [50.0, 45.0, 20.0]
    assert [s["R_hat"] for s in table] == [50.0, 50.0, 20.0]
    assert [s["model_is_plant"] for s in table] == [True, False, True]
    assert table[1]["predicted_offset"] > 0 and table[2]["predicted_offset"] == 0
    assert "L_o" not in table[0]  # (the R load has none)


def test_a_segment_shorter_than_a_period_has_a_window_of_its_own():
    d = {"fixed": {"t_end": 0.05}, "events": [{"t": 0.045, "V_m": 200.0}]}
    r = run_scenario(parse_scenario(d), save_every=1)
    tr = r.trace
    after = tr["t"].values >= 0.045 - 1e-12
    err = np.abs(tr["v_C"].values - tr["v_C_ref"].values)
    assert r.metrics["tracking_error"] == pytest.approx(err[after].max(), rel=1e-12)
    assert np.isnan(r.metrics["previous_error"])  # no whole period before it in the segment
    for name in ("thd", "fundamental_error", "power"):  # they need a whole period
        assert np.isnan(r.metrics[name]), name
    assert r.summary()["verdict"] != "lost"


def test_a_model_mismatch_shows_in_the_margin_offset_and_stability():
    scn = {"fixed": {"t_end": 1.4},
           "events": [{"t": 1.0, "R": 80.0, "controller": "fixed"}]}  # Fig. 4 (b)
    r = run_scenario(parse_scenario(scn))
    last = r.summary()["segments"][-1]
    assert not last["model_is_plant"] and last["predicted_stable"] is False
    assert r.summary()["predicted_stable"] is False  # the run's prediction too
    assert last["previous_error"] < last["tracking_error"]  # and the error grows


@pytest.mark.parametrize("R", [10.0, 20.0])
def test_the_predicted_offset_is_the_fixed_controllers_steady_error(R):
    """A smaller load than the model's: the error settles at the sliding law's offset (the
    sampled law at 1 MHz within 10 %)."""
    s = simulate(Params.create(R=R, R_hat=50.0, t_end=0.5)).summary()
    assert s["predicted_stable"] is True
    assert s["fundamental_error"] == pytest.approx(s["predicted_offset"], rel=0.1)


def test_mismatch_is_theorem_1_for_the_plant_and_its_edge_the_certificate():
    (margin, offset, stable), model = mismatch_of({"R": [30.0, 50.0, 90.0]})
    np.testing.assert_allclose(margin, model.margin(177.0 * np.ones(3)), rtol=1e-9)
    np.testing.assert_allclose(offset, 0.0, atol=1e-9)
    assert stable.all()
    R_max = fixed_controller_range(50.0).R_max  # where P_hat stops certifying the plant
    (_, offset, stable), _ = mismatch_of({"R": [0.999 * R_max, 1.001 * R_max],
                                          "R_hat": 50.0})
    assert stable.tolist() == [True, False] and np.all(offset > 0)


def test_simulate_scenario_prints_and_stores_the_segments(tmp_path, capsys):
    from hybrid_inverter import cli

    path = tmp_path / "steps.toml"
    path.write_text('[fixed]\nt_end = 0.12\n[[events]]\nt = 0.04\nR = 45.0\n'
                    'controller = "fixed"\n[[events]]\nt = 0.08\nR = 20.0\n'
                    'controller = "updated"\n')
    code = cli.main(["simulate", "--scenario", str(path), "--out-dir", str(tmp_path),
                     "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and len(out["segments"]) == 3
    assert out["segments"][1]["controller"] == "fixed"
    import xarray as xr

    with xr.open_dataset(tmp_path / "steps.nc") as tr:
        assert json.loads(tr.attrs["segments"]) == out["segments"]
    assert (tmp_path / "steps.png").exists()
    cli.main(["simulate", "--scenario", str(path), "--out-dir", str(tmp_path / "b"),
              "--no-figure"])
    text = capsys.readouterr().out
    assert "per segment" in text and "2: 0.08 to 0.12 s, updated: R = 20 (model 20)" in text


def same(a, b):
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=np.asarray(a).dtype.kind == "f")


@pytest.mark.parametrize("values", [{}, {"k_p": 0.01, "k_q": 0.0025, "v_C0": 0.0,
                                         "i_L0": 166.8186}], ids=["plain", "droop"])
def test_horizons_report_the_error_there_and_leave_the_run_as_it_is(values):
    p = Params.create(t_end=0.11, **values)
    plain = simulate(p)
    split = simulate(p, horizons=[0.04, 0.07505])  # (not a multiple of the droop's rate)
    for name, value in plain.metrics.items():
        assert same(split.metrics[name], value), name
    assert [s.mode for s in split.segments] == ["start", "horizon", "horizon"]
    early = simulate(Params.create(t_end=0.04, **values))  # the run stopped at a horizon
    for name in WINDOWED:
        assert same(split.segments[0].metrics[name], early.metrics[name]), name
    assert [s["t_end"] for s in split.segment_table()] == [0.04, 0.07505, 0.11]


@pytest.mark.parametrize("horizons, message", [
    ("0.5,5", "0 < t < t_end"), ("0.2,0.1", "increasing"), ("x", "comma-separated"),
    ("0", "0 < t < t_end"), ("0.5,0.52", "two reference periods"),
    ("0.99", "two reference periods")])
def test_bad_horizons_are_one_line_errors(tmp_path, capsys, horizons, message):
    from hybrid_inverter import cli

    code = cli.main(["simulate", "--set", "t_end=1", "--horizons", horizons,
                     "--out-dir", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_horizons_in_a_scheduled_run():
    scn = parse_scenario(STEPS)
    plain = run_scenario(scn)
    split = run_scenario(scn, horizons=[0.005])
    assert [s.mode for s in split.segments] == ["start", "horizon", "fixed", "updated"]
    for name, value in plain.metrics.items():
        assert same(split.metrics[name], value), name
    with pytest.raises(ValueError, match="before the next horizon, event or t_end"):
        run_scenario(scn, horizons=[0.035])  # 5 ms before the event at 0.04 s
    faster = parse_scenario({"fixed": {"t_end": 0.3}, "events": [{"t": 0.2, "f": 120.0}]})
    with pytest.raises(ValueError, match="two reference periods"):  # (of 60 Hz, before it)
        run_scenario(faster, horizons=[0.18])


def test_the_prediction_follows_the_estimated_model():
    r = simulate(Params.create(R=20.0, R_hat=50.0, estimator="on", t_end=0.2))
    assert r.metrics["estimator_updates"] > 0
    assert r.metrics["R_estimated"] == pytest.approx(20.0, rel=1e-3)
    assert r.metrics["predicted_offset"] < 0.01  # the model it reached, not R_hat's 5.6 V
    fixed = simulate(Params.create(R=20.0, R_hat=50.0, t_end=0.2))
    assert fixed.metrics["predicted_offset"] > 5.0
    split = simulate(Params.create(R=20.0, R_hat=50.0, estimator="on", t_end=0.2),
                     horizons=[0.1])
    for name, value in r.metrics.items():
        assert same(split.metrics[name], value), name


@pytest.mark.slow  # over 15 s here: the slow suite (python -m pytest -m slow)
def test_parallel_inverters_with_a_model_mismatch_have_no_offset_prediction():
    r = simulate(Params.create(R=80.0, R_hat=50.0, n_inverters=2, t_end=0.01))
    assert np.isnan(r.metrics["predicted_offset"])
    assert simulate(Params.create(n_inverters=2, t_end=0.01)).metrics["predicted_offset"] == 0


def test_one_loop_metric_alone_and_choice_attributes_by_name():
    """The README's ``simulate(p, metrics=["tracking_error"])``: the metrics that need
    others (switching_frequency needs switchings) are left out, not a KeyError; a trace's
    choice parameters are attributes by name."""
    r = simulate(Params.create(t_end=0.02), metrics=["tracking_error"], save_every=100)
    assert "tracking_error" in r.metrics and "switching_frequency" not in r.metrics
    assert r.metrics["tracking_error"] == simulate(Params.create(t_end=0.02)).metrics[
        "tracking_error"]
    assert (r.trace.attrs["load"], r.trace.attrs["estimator"], r.trace.attrs["start"]) == (
        "R", "off", "given")


@pytest.mark.parametrize("droop", [{}, {"k_p": 0.01, "k_q": 0.05, "Q_star": 200.0}])
def test_the_references_inverse_amplitude_follows_every_rescale(droop):
    # z_inv = 1 / |z| is what the phase z / |z| of the circulating current and the
    # harmonics multiplies by (no division per sample): the host sets it at the start and
    # where an event changes V_m (from 0 too: the phase rebuilt), the droop at each update
    # (with Q* = 200 its amplitude moves every period: without the droop's update this
    # fails)
    from hybrid_inverter.core import metrics
    from hybrid_inverter.sim import run as run_mod

    first = [177.0, 60.0 if droop else 0.0, 120.0]
    a = Params.create(t_end=0.02, V_m=first, **droop)
    b = Params.create(t_end=0.02, V_m=[120.0, 150.0, 120.0], **droop)
    # (a layout holds the row where something reads it: the harmonics do)
    assert "z_inv" not in program.build(a).layout.x
    out = run_mod.run([(0, a), (10_000, b)], engine="numba", metrics=metrics.loop())
    X, x = out.program.X, out.program.layout.x
    np.testing.assert_allclose(X[x["z_inv"]] * np.hypot(X[x["z1"]], X[x["z2"]]), 1.0,
                               rtol=0, atol=1e-11)
