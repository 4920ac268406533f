"""Scheduled runs: events at segment boundaries, updated and fixed controllers."""

import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import cli

from hybrid_inverter import Params, simulate
from hybrid_inverter.sim.scenario import ScenarioError, load_scenario, parse_scenario, run_scenario

METRICS = ("tracking_error", "rms_error", "switchings", "peak_i_L", "v_C_final", "i_L_final",
           "status")


def test_no_events_equals_a_plain_run_exactly():
    scn = parse_scenario({"fixed": {"t_end": 0.05, "R": 60.0}})
    a, b = run_scenario(scn).summary(), simulate(Params.create(t_end=0.05, R=60.0)).summary()
    for name in METRICS:
        assert a[name] == b[name], name


def test_an_event_that_changes_nothing_equals_a_plain_run():
    scn = parse_scenario({"fixed": {"t_end": 0.05},
                          "events": [{"t": 0.02, "R": 50.0, "controller": "fixed"}]})
    a, b = run_scenario(scn).summary(), simulate(Params.create(t_end=0.05)).summary()
    for name in METRICS:
        assert a[name] == b[name], name
    traced = run_scenario(scn, save_every=50).summary()  # the traced kernel too
    plain = simulate(Params.create(t_end=0.05), save_every=50).summary()
    for name in METRICS:
        assert traced[name] == plain[name], name


@pytest.mark.parametrize("engine", ["xla", "numba"])
def test_updated_controller_equals_a_fresh_run_from_the_state_at_the_event(engine):
    t_e, t_end = 0.02, 0.05
    scn = parse_scenario({"fixed": {"t_end": t_end},
                          "events": [{"t": t_e, "R": 80.0, "controller": "updated"}]})
    got = run_scenario(scn, engine=engine).summary()
    # the state at the event, from a plain run that stops there
    from hybrid_inverter.sim import engines, program

    head = program.build(Params.create(t_end=t_e))
    at_event = engines.integrate(head, engine=engine)
    # a fresh run of the new system for the rest of the horizon, started from that state
    tail = program.build(Params.create(R=80.0, t_end=t_end - t_e))
    X = np.array(tail.X)
    for name in ("x0", "x1", "z1", "z2", "u_prev", "n_switch", "peak_i_L"):
        X[tail.layout.x[name]] = at_event.x(name)
    m = program.finish(engines.integrate(tail.replace(X=X), engine=engine))
    assert got["v_C_final"] == float(m["v_C_final"][0])
    assert got["i_L_final"] == float(m["i_L_final"][0])
    assert got["tracking_error"] == float(m["tracking_error"][0])
    assert got["switchings"] == int(m["switchings"][0])
    assert got["R_hat"] == 80.0


def test_fixed_and_updated_controllers_after_a_load_step_fig4():
    """Fig. 4 (a)/(b): 50 -> 80 ohm at 1 s; updated keeps tracking, fixed diverges."""
    base = {"fixed": {"t_end": 2.0}}
    up = run_scenario(parse_scenario({**base, "events": [
        {"t": 1.0, "R": 80.0, "controller": "updated"}]})).summary()
    fx = run_scenario(parse_scenario({**base, "events": [
        {"t": 1.0, "R": 80.0, "controller": "fixed"}]})).summary()
    assert up["tracking_error"] < 3.0 and fx["tracking_error"] > 15.0
    assert up["R_hat"] == 80.0 and fx["R_hat"] == 50.0


def test_reference_steps_keep_the_phase_continuous():
    scn = parse_scenario({"fixed": {"t_end": 0.06, "v_C0": 0.0},
                          "events": [{"t": 0.02, "V_m": 250.0}, {"t": 0.04, "f": 50.0}]})
    tr = run_scenario(scn, save_every=1).trace
    t = tr["t"].values
    ref = tr["v_C_ref"].values
    w1, w2 = 2 * np.pi * 60, 2 * np.pi * 50
    phase = np.where(t < 0.04, w1 * t, w1 * 0.04 + w2 * (t - 0.04))
    amp = np.where(t < 0.02, 177.0, 250.0)
    np.testing.assert_allclose(ref, amp * np.sin(phase), atol=1e-8 * 250)


@pytest.mark.parametrize("events, fragment", [
    ([{"t": 0.5, "R": 60.0, "controller": "fixed"}, {"t": 0.2, "R": 70.0,
                                                     "controller": "fixed"}],
     "increasing time order"),
    ([{"t": -0.1, "R": 60.0, "controller": "fixed"}], "events must lie in 0 < t < t_end"),
    ([{"t": 5.0, "R": 60.0, "controller": "fixed"}], "events must lie in 0 < t < t_end"),
    ([{"t": 0.5, "Rload": 60.0}], "unknown field(s) Rload"),
    ([{"t": 0.5, "R": 60.0}], "needs controller"),
    ([{"t": 0.5, "R": 60.0, "controller": "maybe"}],
     "must be \"updated\", \"fixed\" or \"estimated\""),
    ([{"t": 0.5, "R": -60.0, "controller": "fixed"}], "R = -60 is out of range"),
    ([{"R": 60.0, "controller": "fixed"}], "missing t"),
    ([{"t": 0.5, "controller": "fixed"}], "changes nothing"),
])
def test_bad_events_get_one_line_messages(events, fragment):
    with pytest.raises(ScenarioError) as info:
        parse_scenario({"fixed": {"t_end": 1.0}, "events": events})
    assert fragment in str(info.value) and "\n" not in str(info.value)


def test_cli_scenario_and_bad_file(tmp_path):
    scn = tmp_path / "s.toml"
    scn.write_text("[fixed]\nt_end = 0.05\n[[events]]\nt = 0.02\nR = 80.0\n"
                   "controller = \"updated\"\n")
    cmd = ["simulate", "--scenario", scn, "--out-dir", tmp_path, "--json"]
    proc = cli(*cmd)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "s.nc").exists() and (tmp_path / "s.png").exists()
    scn.write_text("[fixed]\nt_end = 0.05\n[[events]]\nt = 0.2\nR = 80.0\n"
                   "controller = \"updated\"\n")
    bad = cli(*cmd)
    assert bad.returncode == 2 and "out of range" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_shipped_scenarios_load():
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent / "scenarios"
    names = {p.stem: load_scenario(p) for p in root.glob("*.toml")}
    assert {"fig4a_80", "fig4b_80", "reference_steps", "estimated_80"} <= set(names)
    assert names["estimated_80"].events[0].controller == "estimated"
    assert names["fig4b_80"].events[0].controller == "fixed"
    assert jnp.isclose(names["reference_steps"].events[1].changes["omega"], 100 * np.pi)


@pytest.mark.slow  # over 15 s here: the slow suite (python -m pytest -m slow)
def test_cli_fig4c_table_and_files(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "hybrid_inverter", "fig4", "c", "--out-dir",
                           str(tmp_path)], capture_output=True, text=True,
                          env=dict(os.environ, CI="1"), timeout=600)
    assert proc.returncode == 0, proc.stderr
    import json

    data = json.loads((tmp_path / "fig4c.json").read_text())
    err = dict(zip(data["R"], data["tracking_error_at_4s"], strict=True))
    assert err[60.0] < 0.01 * 177.0 < err[80.0]  # 60 ohm still tracks, 80 ohm diverges
    assert data["certified_R_max"] == pytest.approx(59.0, rel=1e-4)
    assert (tmp_path / "fig4c.png").read_bytes()[:4] == b"\x89PNG"
    assert "certified" in proc.stdout
