"""The power-quality metrics of the loop (iec_ratio, h3..h13, current_thd,
current_crest_factor, peak_deviation, recovery_time): exact on known signals, each level
failing alone, the same numbers as the trace's report, asked for in sweeps and the CLI."""

import math

import numpy as np
import pytest
from conftest import cli

from hybrid_inverter import Event, Params, Scenario, run_scenario, simulate
from hybrid_inverter.analysis import pq
from hybrid_inverter.core import metrics as M
from hybrid_inverter.core.step import NUMPY_OPS, Rows
from hybrid_inverter.sweeps.spec import SpecError, SweepSpec, parse_spec

F, V_M, RATE = 60.0, 177.0, 1e5
W = 2 * math.pi * F
OPTIONAL = ("iec_ratio", "current_thd", "peak_deviation", "recovery_time")


def loop_results(names, t, v, i=None, *, window_from=0):
    """Run the loop metrics ``names`` (with what they need) over the samples ``t``, ``v``
    (``i``: the output current) in NumPy rows, the window from sample ``window_from``,
    and return every metric their rows give."""
    names = M.with_needs(names)
    mets = [M.REGISTRY[n] for n in names]
    layout = {r: k for k, r in enumerate(r for m in mets for r in m.rows)}
    X = Rows([np.array([x]) for m in mets for x in m.init])
    layout["z_inv"] = len(X.rows)  # the reference's 1 / |z| (what the harmonics read)
    X.rows.append(np.array([1.0 / V_M]))
    updates = [(m, m.update(m.row_map(layout), NUMPY_OPS)) for m in mets]
    z1, z2 = V_M * np.sin(W * t), V_M * np.cos(W * t)
    i = np.zeros_like(v) if i is None else i
    for k in range(t.size):
        for m, update in updates:
            act = np.array([m.every_sample or k >= window_from])
            update(X, None, act, v[k], i[k], z1[k], z2[k], 0.0, 0.0)
    rows = {r: X[layout[r], None] for r in layout}
    n_exact = RATE / F
    ctx = {"n_win": np.array([float(t.size - window_from)]),
           "n_period": np.array([round(n_exact)]), "n_exact": np.array([n_exact]),
           "V_m": np.array([V_M]), "f_s": np.array([RATE])}
    out = {}
    for name in M.computed(names):
        m = M.REGISTRY[name]
        if m.update is not None or m.needs:  # (the others read the run, not rows)
            out[name] = ctx[name] = float(np.asarray(m.result(rows, ctx))[0])
    return out


def one_period(harmonics, dc=0.0):
    """One reference period at RATE (a fraction of a sample over: 1666.67 samples) of v_C
    with ``harmonics`` (h -> (ratio of V_m, phase))."""
    t = np.arange(round(RATE / F)) / RATE + 0.0123
    v = V_M * np.sin(W * t) + dc
    for h, (r, phi) in harmonics.items():
        v = v + V_M * r * np.sin(h * W * t + phi)
    return t, v


def test_harmonics_of_v_C_over_a_window_that_is_not_a_whole_number_of_samples():
    given = {3: (0.04, 0.3), 5: (0.05, -1.0), 7: (0.02, 2.0), 9: (0.01, 1.1),
             11: (0.003, 0.0), 13: (0.01, -2.5)}
    t, v = one_period(given, dc=2.0)
    out = loop_results(["iec_ratio"], t, v)
    # a projection on the window (the first sample weighted): leakage of O((h w / f_s)^2)
    # of the other components, 2e-7 of V_1 here at 100 kHz (the trace's report fits them)
    for h, (r, _) in given.items():
        assert out[f"h{h}"] == pytest.approx(r, abs=5e-7), h
    thd = math.sqrt(sum(r * r for r, _ in given.values()))
    assert out["thd"] == pytest.approx(thd, rel=1e-5)  # DC is not distortion
    want = max(thd / M.THD_LEVEL, *(r / M.LEVELS[h] for h, (r, _) in given.items()))
    assert out["iec_ratio"] == pytest.approx(want, rel=1e-5) and out["iec_ratio"] < 1


@pytest.mark.parametrize("h, ratio", [(3, 0.055), (9, 0.02), (13, 0.035)])
def test_each_harmonic_level_fails_alone_while_thd_is_within_its_own(h, ratio):
    t, v = one_period({h: (ratio, 0.4)})
    out = loop_results(["iec_ratio"], t, v)
    assert out["thd"] < M.THD_LEVEL  # THD alone would pass
    assert out["iec_ratio"] == pytest.approx(ratio / M.LEVELS[h], rel=1e-5)
    assert out["iec_ratio"] > 1


def test_thd_over_its_level_fails_with_every_odd_harmonic_within_its_own():
    t, v = one_period({2: (0.085, 0.0), 3: (0.01, 0.0)})
    out = loop_results(["iec_ratio"], t, v)
    assert out["iec_ratio"] == pytest.approx(out["thd"] / M.THD_LEVEL)
    assert out["iec_ratio"] > 1
    assert out["h3"] == pytest.approx(0.01, abs=5e-7)


def test_output_current_thd_and_crest_factor():
    t, v = one_period({})
    sine = 3.0 * np.sin(W * t + 0.7)
    out = loop_results(["current_thd"], t, v, sine)
    assert out["current_thd"] < 1e-7
    assert out["current_crest_factor"] == pytest.approx(math.sqrt(2), rel=1e-4)  # sampled peak
    distorted = sine + 0.9 * np.sin(3 * W * t) + 0.6 * np.sin(5 * W * t + 1.0)
    out = loop_results(["current_thd"], t, v, distorted)
    assert out["current_thd"] == pytest.approx(math.hypot(0.9, 0.6) / 3.0, rel=1e-6)
    rms = math.sqrt((3.0**2 + 0.9**2 + 0.6**2) / 2)
    assert out["current_crest_factor"] == pytest.approx(np.max(np.abs(distorted)) / rms,
                                                        rel=1e-6)


def test_peak_deviation_and_recovery_time_of_a_decaying_error():
    t = np.arange(round(0.1 * RATE)) / RATE
    v = V_M * np.sin(W * t) + 30.0 * np.exp(-t / 0.01)
    out = loop_results(["peak_deviation", "recovery_time"], t, v)
    assert out["peak_deviation"] == pytest.approx(30.0 / V_M)
    # it leaves the 2 % band for good at 10 ms ln(30 / 3.54), to the sample
    assert out["recovery_time"] == pytest.approx(0.01 * math.log(30 / (M.BAND * V_M)),
                                                 abs=1.5 / RATE)
    never = loop_results(["recovery_time"], t, V_M * np.sin(W * t) + 10.0)
    assert math.isinf(never["recovery_time"])
    inside = loop_results(["recovery_time"], t, V_M * np.sin(W * t) + 1.0)
    assert inside["recovery_time"] == 0.0


def test_the_optional_metrics_are_not_computed_by_default():
    assert not set(OPTIONAL) & set(M.DEFAULT)
    assert set(OPTIONAL) <= set(M.loop())
    assert M.with_needs(["iec_ratio"]) == ("thd", "iec_ratio")
    assert {"h3", "h13", "iec_ratio"} <= set(M.computed(M.with_needs(["iec_ratio"])))
    assert "h3" not in M.computed(M.DEFAULT)


def test_the_loop_gives_the_reports_numbers_on_a_rectifier_and_a_load_step():
    # the paper's law on the bridge: the last period's harmonics as the trace's report has
    # them (its fit over the same period), the output current's crest factor and THD
    p = Params.create(load="rectifier", t_end=0.1)
    r = simulate(p, metrics=M.DEFAULT + OPTIONAL, save_every=1, engine="numba")
    assert set(r.metrics) == set(M.REGISTRY)  # every loop metric asked for: all of them
    rep = pq.report(r.trace, periods=1)
    for h in M.HARMONIC_ORDERS:
        assert float(r.metrics[f"h{h}"]) == pytest.approx(pq.ratio(rep.voltage, h), rel=1e-6)
    assert float(r.metrics["current_crest_factor"]) == pytest.approx(
        pq.crest_factor(rep.current), rel=1e-9)
    # the loop's THD counts all the fit leaves (above the 40th too): at least the report's
    assert float(r.metrics["current_thd"]) >= rep.current.thd * (1 - 1e-9)
    assert float(r.metrics["current_thd"]) == pytest.approx(rep.current.thd, rel=1e-3)
    assert 0 < float(r.metrics["iec_ratio"]) < 1
    # a step onto the bridge and back: each segment's transient as the report's, to the
    # sample; the second step's never settles within 0.05 s: inf in both
    sc = Scenario(values={"t_end": 0.15}, events=(Event(t=0.05, changes={"load": 3.0}),
                                                  Event(t=0.1, changes={"load": 0.0})))
    s = run_scenario(sc, save_every=1, metrics=M.DEFAULT + ("peak_deviation",
                                                            "recovery_time"))
    steps = pq.report(s.trace).transients
    assert len(steps) == 2
    for seg, step in zip(s.segments[1:], steps, strict=True):
        assert float(seg.metrics["peak_deviation"]) == pytest.approx(
            step.peak_deviation / V_M, rel=1e-12)
        assert float(seg.metrics["recovery_time"]) == pytest.approx(step.recovery_time,
                                                                    abs=1e-9)


def test_a_sweep_asks_for_them_and_refuses_an_unknown_one():
    base = {"axes": {"R": [20.0, 50.0]}, "fixed": {"t_end": 0.01}}
    spec = parse_spec({**base, "metrics": {"extra": ["iec_ratio", "recovery_time"]}})
    assert spec.extra == ("iec_ratio", "recovery_time")
    assert {"thd", "iec_ratio", "recovery_time"} <= set(spec.metrics)
    again = SweepSpec.from_canonical(spec.canonical_json())
    assert again.extra == spec.extra
    plain = parse_spec(base)
    assert plain.metrics == M.DEFAULT and "extra" not in plain.canonical()["metrics"]
    for bad in (["tracking_error"], ["nope"], "iec_ratio"):
        with pytest.raises(SpecError, match="metrics.extra"):
            parse_spec({**base, "metrics": {"extra": bad}})


def test_an_event_axis_may_sweep_the_load_type():
    spec = parse_spec({"fixed": {"t_end": 0.02}, "axes": {
        "events.0.load": {"values": ["RL", "rectifier"]}},
        "events": [{"t": 0.01, "controller": "fixed"}]})
    assert spec.axes["events.0.load"].tolist() == [1.0, 3.0]
    with pytest.raises(SpecError, match="events.0.load"):
        parse_spec({"fixed": {"t_end": 0.02}, "axes": {"events.0.load": ["nope"]},
                    "events": [{"t": 0.01}]})


def test_the_command_line_asks_for_them(tmp_path):
    run = cli("simulate", "--metrics", "nope", "--out-dir", tmp_path)
    assert run.returncode == 2 and run.stderr.count("\n") == 1 and "--metrics" in run.stderr
    assert "iec_ratio" in run.stderr and not list(tmp_path.iterdir())
