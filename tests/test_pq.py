"""The power-quality report: IEC 61000-2-2's levels, crest factor, load-step transients."""

import json
import math

import numpy as np
import pytest
import xarray as xr
from conftest import cli

from hybrid_inverter import Event, Params, Scenario, run_scenario, simulate
from hybrid_inverter.analysis import pq

F, V_M = 60.0, 177.0


def synthetic(harmonics, *, rate=1e5, t_end=0.3, current=None, events=(), error=None):
    """A trace of v = V_m sin(w t) + sum V_m r_h sin(h w t + phi_h) (``harmonics``: h ->
    (ratio, phi))."""
    t = np.arange(int(round(t_end * rate)) + 1) / rate
    w = 2 * math.pi * F
    ref = V_M * np.sin(w * t)
    v = ref.copy()
    for h, (r, phi) in harmonics.items():
        v += V_M * r * np.sin(h * w * t + phi)
    if error is not None:
        v += error(t)
    data = {"v_C": ("t", v), "v_C_ref": ("t", ref)}
    if current is not None:
        data["i_out"] = ("t", current(t))
    return xr.Dataset(data, coords={"t": t},
                      attrs={"omega": w, "V_m": V_M, "f_s": rate,
                             "events": json.dumps(list(events))})


def test_known_harmonics_are_found_and_judged_against_each_level():
    ok = synthetic({3: (0.04, 0.3), 5: (0.05, -1.0), 7: (0.02, 2.0), 13: (0.01, 0.0)})
    rep = pq.report(ok)
    assert pq.ratio(rep.voltage, 3) == pytest.approx(0.04, rel=1e-9)
    assert pq.ratio(rep.voltage, 5) == pytest.approx(0.05, rel=1e-9)
    assert rep.voltage.thd == pytest.approx(math.sqrt(0.04**2 + 0.05**2 + 0.02**2 + 0.01**2),
                                            rel=1e-9)
    assert rep.meets_iec_61000_2_2 and rep.voltage.periods == 12  # 200 ms at 60 Hz
    # each level can fail alone: h5 at 7 % (its level 6 %), h9 at 2 % (1.5 %), THD at 9 %
    for bad, name in (({5: (0.07, 0.0)}, "h5"), ({9: (0.02, 0.0)}, "h9"),
                      ({2: (0.09, 0.0)}, "THD")):
        rep = pq.report(synthetic(bad))
        failed = [c["name"] for c in rep.checks if not c["holds"]]
        assert failed == [name] and not rep.meets_iec_61000_2_2


def test_crest_factor_and_current_thd():
    sine = synthetic({}, current=lambda t: 3.0 * np.sin(2 * math.pi * F * t))
    rep = pq.report(sine)
    assert pq.crest_factor(rep.current) == pytest.approx(math.sqrt(2), rel=1e-3)
    assert rep.current.thd < 1e-9
    square = synthetic({}, current=lambda t: np.sign(np.sin(2 * math.pi * F * t + 1e-3)))
    rep = pq.report(square)  # a square wave: V_h = V_1 / h for odd h, to the 40th
    assert pq.crest_factor(rep.current) == pytest.approx(1.0, rel=1e-2)
    want = math.sqrt(sum(1 / h**2 for h in range(3, 41, 2)))
    assert rep.current.thd == pytest.approx(want, rel=0.01)


def test_a_load_steps_peak_deviation_and_recovery():
    # an error of 30 V at t = 0.1 s decaying with 10 ms: it leaves the 2 % band (3.54 V)
    # for the last time at 10 ms ln(30 / 3.54) = 21.4 ms
    def err(t):
        return np.where(t >= 0.1, 30.0 * np.exp(-(t - 0.1) / 0.01), 0.0)

    tr = synthetic({}, error=err, events=[{"t": 0.1, "changes": {"R": 80.0}}])
    (step,) = pq.report(tr).transients
    assert step.peak_deviation == pytest.approx(30.0, rel=1e-6)
    assert step.peak_deviation_pct == pytest.approx(100 * 30 / V_M)
    assert step.recovery_time == pytest.approx(0.01 * math.log(30 / (0.02 * V_M)), abs=2e-5)
    never = synthetic({}, error=lambda t: np.where(t >= 0.1, 10.0, 0.0),
                      events=[{"t": 0.1, "changes": {}}])
    assert math.isinf(pq.report(never).transients[0].recovery_time)  # never settles


def test_refused_cleanly():
    with pytest.raises(pq.PQError, match="no whole period"):
        pq.report(synthetic({}, t_end=0.01))
    with pytest.raises(pq.PQError, match="no v_C_ref"):
        pq.report(synthetic({}).drop_vars("v_C_ref"))


def test_the_rectifier_under_both_laws_and_a_step_onto_it():
    # the paper's law distorts v_C with the bridge's harmonics (still within the levels);
    # the feedforward law, measuring the bridge's current, leaves almost none
    p = Params.create(load="rectifier", controller=["model", "feedforward"], t_end=0.3)
    r = simulate(p, save_every=1)
    paper, ff = (pq.report(r.trace.isel(system=i)) for i in (0, 1))
    assert paper.meets_iec_61000_2_2 and ff.meets_iec_61000_2_2
    assert pq.ratio(paper.voltage, 3) > 100 * pq.ratio(ff.voltage, 3)
    assert 2.3 < pq.crest_factor(paper.current) < 3.0  # a capacitive rectifier's
    sc = Scenario(values={"t_end": 0.4, "load": "rectifier"},
                  events=(Event(t=0.2, changes={"load": 0.0}),))
    (step,) = pq.report(run_scenario(sc, save_every=10).trace).transients
    assert step.changes == {"load": "R"} and step.peak_deviation > 0


def test_the_command(tmp_path):
    tr = synthetic({5: (0.07, 0.0)})
    path = tmp_path / "t.nc"
    tr.to_netcdf(path, engine="h5netcdf")
    run = cli("pq", path, "--json", "--no-figure")
    assert run.returncode == 1, run.stderr  # h5 over its level: exit status 1
    d = json.loads(run.stdout)
    assert not d["meets_iec_61000_2_2"] and d["voltage"]["harmonics"]["h5"] == pytest.approx(0.07)
    run = cli("pq", path, "--band", "2")
    assert run.returncode == 2 and run.stderr.count("\n") == 1 and "--band" in run.stderr
    run = cli("pq", path)
    assert (tmp_path / "t.pq.png").exists() and "h5" in run.stdout and "EXCEEDED" in run.stdout
