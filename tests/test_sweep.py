"""Sweeps: specs, chunked resumable stores, agreement with the theorem, plots, CLI."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import cli

from hybrid_inverter import Params, simulate
from hybrid_inverter.sweeps.spec import SpecError, load_spec, parse_spec
from hybrid_inverter.sweeps.sweep import (
    SweepError,
    SweepStore,
    agreement,
    chunk_points_for_budget,
    chunk_shape_for,
    open_sweep,
    run_sweep,
)

SWEEPS = Path(__file__).resolve().parent.parent / "sweeps"


def assert_same_store(path_a, path_b):
    """Every variable of two sweep stores is bit-for-bit equal."""
    a, b = open_sweep(path_a).load(), open_sweep(path_b).load()
    assert set(a.data_vars) == set(b.data_vars)
    for name in a.data_vars:
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)


def small_spec(**fixed):
    data = {"fixed": {"t_end": 0.02, **fixed},
            "axes": {"V_m": {"start": 100, "stop": 900, "num": 5},
                     "omega": [300.0, 377.0, 2500.0]},
            "metrics": {"tracked_below": 0.5}}
    return parse_spec(data)


def test_shipped_specs_load_and_have_the_promised_grids():
    shapes = {p.stem: load_spec(p).shape for p in SWEEPS.glob("*.toml")}
    assert shapes == {"quick": (12, 10), "fig5_top": (91,), "fig5_bottom": (59,),
                      "map_vm_omega": (91, 60), "map_r_omega": (40, 60),
                      "map_r_vm_omega": (5, 10, 12), "fixed_controller_R": (81,),
                      "robustness_R_Rhat": (46, 46), "fig4c": (81,),
                      "droop_kp_flpf": (25, 16), "droop_kp_kq": (25, 21),
                      "map_rl": (30, 30), "law_delay": (13,), "law_dwell": (12,),
                      "sampling_delay": (13, 4), "sampling_dwell": (13, 8),
                      "pareto_law": (3, 7, 6), "map_rlc": (30, 30),
                      "fixed_controller_rl": (86,), "fixed_controller_rlc": (81,),
                      "map_rlc_co": (30, 30), "fig4c_estimated": (81,),
                      "estimator_noise": (7, 6), "fig4c_updated": (81,),
                      "estimator_rl": (6,), "parallel_mismatch": (12, 2),
                      "parallel_lines": (8, 2), "parallel_droop": (9, 5, 2),
                      "parallel_droop_lines": (2, 10), "nonlinear_laws": (5, 2, 2),
                      "rectifier_map": (8, 6, 2), "feedforward_tau": (11, 6),
                      "nonlinear_estimated": (5,), "law_steps": (4, 2, 2),
                      "law_steps_estimated": (4,), "parallel_nonlinear": (3, 2, 2),
                      "certified_r_vm": (40, 40)}
    r = load_spec(SWEEPS / "map_r_omega.toml").axes["R"]
    np.testing.assert_allclose(r[1] / r[0], r[-1] / r[-2])  # log scale


def test_chunk_shapes_are_c_contiguous_blocks():
    assert chunk_shape_for((91, 60), 16384) == (91, 60)
    assert chunk_shape_for((91, 60), 600) == (10, 60)
    assert chunk_shape_for((91, 60), 50) == (1, 50)
    assert chunk_shape_for((5, 10, 12), 30) == (1, 2, 12)
    assert chunk_shape_for((7,), 1) == (1,)
    assert chunk_points_for_budget(16) == 16_384 and chunk_points_for_budget(1e-9) == 1


def test_sweep_values_equal_single_simulate_runs(tmp_path):
    spec = small_spec()
    summary = run_sweep(spec, tmp_path / "s", chunk_points=4)
    assert summary["complete"]
    ds = open_sweep(tmp_path / "s").load()
    assert ds["tracking_error"].dims == ("V_m", "omega")
    np.testing.assert_allclose(ds["omega"].values, [300.0, 377.0, 2500.0])
    for i, j in [(0, 0), (2, 1), (4, 2), (1, 2)]:
        p = Params.create(t_end=0.02, V_m=float(ds["V_m"][i]), omega=float(ds["omega"][j]))
        single = simulate(p).summary()
        for name in ("tracking_error", "rms_error", "switchings", "peak_i_L",
                     "predicted_margin"):
            assert ds[name].values[i, j] == single[name], name
        assert bool(ds["predicted_stable"].values[i, j]) == single["predicted_stable"]
    assert ds["switching_frequency"].values[0, 0] == ds["switchings"].values[0, 0] / 0.02
    spec_attr = json.loads(ds.attrs["spec"])
    assert spec_attr["fixed"] == {"t_end": 0.02}
    assert json.loads(ds.attrs["versions"])["hybrid_inverter"]
    assert ds.attrs["engine"] == "numba" and ds.attrs["device_count"] >= 1


def test_horizon_and_rate_axes_run_their_own_step_counts(tmp_path):
    spec = parse_spec({"axes": {"t_end": [0.005, 0.02], "f_s": [2e5, 1e6]},
                       "fixed": {"V_m": 200.0}})
    run_sweep(spec, tmp_path / "s")
    ds = open_sweep(tmp_path / "s").load()
    np.testing.assert_array_equal(ds["n_steps"].values, [[1000, 5000], [4000, 20000]])
    single = simulate(Params.create(t_end=0.005, f_s=1e6, V_m=200.0)).summary()
    assert ds["tracking_error"].values[0, 1] == single["tracking_error"]


def test_resume_after_a_partial_run_equals_an_uninterrupted_one(tmp_path):
    spec = small_spec()
    full = tmp_path / "full"
    run_sweep(spec, full, chunk_points=3)
    part = tmp_path / "part"
    first = run_sweep(spec, part, chunk_points=3, stop_after_chunks=2)
    assert not first["complete"] and len(SweepStore(part).recorded()) == 2
    with pytest.raises(SweepError, match="computed with engine 'numba'"):
        run_sweep(spec, part, engine="xla")
    second = run_sweep(spec, part, chunk_points=3)
    assert second["complete"]
    assert_same_store(full, part)


@pytest.mark.slow  # over 15 s here: the slow suite (python -m pytest -m slow)
def test_a_sigkilled_sweep_resumes_to_the_same_store(tmp_path):
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text('[fixed]\nt_end = 0.6\n[axes]\nV_m = { start = 100, stop = 900, '
                         'num = 10 }\n')
    cmd = [sys.executable, "-m", "hybrid_inverter", "sweep", str(spec_path), "--no-progress",
           "--chunk-points", "1", "--engine", "xla"]
    env = dict(os.environ, CI="1")
    killed = tmp_path / "killed"
    proc = subprocess.Popen(cmd + ["--out", str(killed)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if len(SweepStore(killed).recorded()) >= 2:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_done = len(SweepStore(killed).recorded())
    assert 2 <= n_done < 10, n_done  # killed mid-way
    resumed = subprocess.run(cmd + ["--out", str(killed)], env=env, capture_output=True,
                             text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    clean = tmp_path / "clean"  # (the same sweep, uninterrupted, in this process)
    run_sweep(load_spec(spec_path), clean, chunk_points=1, engine="xla")
    assert_same_store(clean, killed)


def test_store_from_another_spec_is_refused_unless_overwrite(tmp_path):
    run_sweep(small_spec(), tmp_path / "s")
    before = open_sweep(tmp_path / "s").load()
    with pytest.raises(SweepError, match="different spec"):
        run_sweep(small_spec(V_DC=1000.0), tmp_path / "s")
    after = open_sweep(tmp_path / "s").load()
    np.testing.assert_array_equal(before["tracking_error"].values,
                                  after["tracking_error"].values)
    run_sweep(small_spec(V_DC=1000.0), tmp_path / "s", overwrite=True)
    assert json.loads(open_sweep(tmp_path / "s").attrs["spec"])["fixed"]["V_DC"] == 1000.0
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(SweepError, match="not a sweep store"):
        run_sweep(small_spec(), tmp_path / "other")
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


def test_non_finite_point_is_recorded_and_the_sweep_continues(tmp_path):
    spec = parse_spec({"fixed": {"t_end": 0.005}, "axes": {"L": [450e-6, 1e-300, 1e-3]}})
    summary = run_sweep(spec, tmp_path / "s")
    ds = open_sweep(tmp_path / "s").load()
    np.testing.assert_array_equal(ds["status"].values, [0, 1, 0])
    assert not ds["tracked"].values[1]
    assert summary["complete"]


def test_agreement_counts_and_boundaries():
    import xarray as xr

    V_m = np.array([100.0, 200.0, 300.0, 400.0, 500.0])
    tracked = np.array([True, True, True, False, False])
    margin = np.array([0.2, 0.5, 0.9, 1.1, 1.5])
    ds = xr.Dataset({"tracked": ("V_m", tracked), "predicted_stable": ("V_m", margin < 1),
                     "predicted_margin": ("V_m", margin), "status": ("V_m", np.zeros(5)),
                     "tracking_error": ("V_m", np.ones(5))}, coords={"V_m": V_m})
    a = agreement(ds)["agreement"]
    assert a["confusion"]["predicted_stable_and_tracked"] == 3
    assert a["confusion"]["predicted_unstable_not_tracked"] == 2
    assert a["confusion"]["accuracy"] == 1.0
    b = a["boundaries"]["V_m"]
    assert b["empirical"] == 400.0
    assert b["predicted"] == pytest.approx(350.0)  # margin 0.9 -> 1.1 crosses 1 halfway
    assert b["median_abs_difference_in_steps"] == pytest.approx(0.5)


def test_fig5_top_agrees_with_the_theorem_within_two_grid_steps(tmp_path):
    """The paper's claim of 'very good agreement', in numbers (coarse grid, 4 s)."""
    spec = parse_spec({"fixed": {"omega": 120 * np.pi, "t_end": 4.0},
                       "axes": {"V_m": {"start": 600, "stop": 800, "num": 11}}})
    summary = run_sweep(spec, tmp_path / "s")
    b = summary["agreement"]["boundaries"]["V_m"]
    assert b["predicted"] == pytest.approx(714.2, abs=0.1)
    assert abs(b["empirical"] - b["predicted"]) <= 2 * b["grid_step"]


@pytest.mark.parametrize("dims", [1, 2, 3])
def test_plots_of_1d_2d_3d_sweeps(tmp_path, dims):
    import matplotlib

    matplotlib.use("Agg")
    from hybrid_inverter.plot import plot_sweep, save_figure

    axes = {"V_m": [100.0, 500.0, 900.0], "omega": [300.0, 1000.0, 2500.0],
            "R": [20.0, 50.0]}
    names = list(axes)[:dims]
    spec = parse_spec({"fixed": {"t_end": 0.005}, "axes": {k: axes[k] for k in names}})
    run_sweep(spec, tmp_path / "s")
    fig, panels = plot_sweep(open_sweep(tmp_path / "s").load())
    assert len(panels) == (1 if dims < 3 else 3)
    for ax in panels:
        assert ax.get_xlabel().endswith(")")  # units on the axis
    save_figure(fig, tmp_path / "map.png")
    assert (tmp_path / "map.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("[axes]\nQ = [1.0]\n", "unknown parameter 'Q'"),
        ("[axes]\nR = [10.0, -5.0]\n", "axes.R: R = -5 (at index 1) is out of range"),
        ("[fixed]\nC = 0.0\n[axes]\nR = [1.0]\n", "[fixed] C = 0 is out of range"),
        ("[axes]\nR = { start = 1, stop = 10, num = 0 }\n", "num = 0 must be an integer >= 1"),
        ("[axes]\nR = []\n", "the list of values is empty"),
        ("[axes]\nR = { start = 1, stop = nan, num = 3 }\n", "must be finite"),
        ("[axes]\nR = { start = 0, stop = 10, num = 3, scale = \"log\" }\n", "needs start > 0"),
        ("[axes\nR = [1.0]\n", "malformed TOML"),
        ("[fixed]\nt_end = 1.0\n", "[axes] is empty"),
        ("[axes]\nf = [50.0]\n[fixed]\nomega = 300.0\n", "either omega or f"),
        ("[axis]\nR = [1.0]\n", "unknown section"),
        ("[axes]\nR = [1.0]\n[metrics]\ntracked_below = -1\n", "tracked_below = -1"),
    ],
)
def test_bad_specs_get_one_line_messages(tmp_path, text, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    assert fragment in str(info.value)
    assert "\n" not in str(info.value)


def run_cli(*args, cwd=None):
    return cli(*args, cwd=cwd)  # the command line's main, in this process


def test_cli_sweep_and_plot(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text("[fixed]\nt_end = 0.01\n[axes]\nV_m = [100.0, 800.0]\n"
                    "omega = [377.0, 2000.0]\n")
    proc = run_cli("sweep", str(spec), "--out", str(tmp_path / "r"), "--set", "R=40")
    assert proc.returncode == 0, proc.stderr
    assert "predicted stable" in proc.stdout and "agreement" in proc.stdout
    proc = run_cli("plot", str(tmp_path / "r"), "--out", str(tmp_path / "m.svg"))
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "m.svg").read_text().lstrip().startswith("<?xml")
    assert json.loads(open_sweep(tmp_path / "r").attrs["fixed"]) == {"t_end": 0.01, "R": 40.0}


@pytest.mark.parametrize(
    "extra, fragment",
    [
        (["--set", "V_m=3"], "V_m is an axis of this sweep"),
        (["--set", "R=-1"], "R = -1 is out of range"),
        (["--chunk-points", "0"], "--chunk-points 0"),
        (["--memory-budget", "-1"], "--memory-budget -1"),
        (["--engine", "gpu"], "invalid choice: 'gpu'"),
    ],
)
def test_cli_sweep_bad_input_is_one_line_exit_2_and_store_untouched(tmp_path, extra, fragment):
    spec = tmp_path / "s.toml"
    spec.write_text("[fixed]\nt_end = 0.002\n[axes]\nV_m = [100.0, 800.0]\n")
    ok = run_cli("sweep", str(spec), "--out", str(tmp_path / "r"))
    assert ok.returncode == 0, ok.stderr
    before = sorted(p.name for p in (tmp_path / "r").rglob("*"))
    proc = run_cli("sweep", str(spec), "--out", str(tmp_path / "r"), *extra)
    assert proc.returncode == 2
    assert fragment in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in (tmp_path / "r").rglob("*")) == before


def test_cli_refuses_a_huge_grid_without_yes(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text("[axes]\nV_m = { start = 1, stop = 2, num = 1000 }\n"
                    "omega = { start = 100, stop = 200, num = 1000 }\n")
    proc = run_cli("sweep", str(spec), "--out", str(tmp_path / "r"))
    assert proc.returncode == 2
    assert "1,000,000 points" in proc.stderr and "--yes" in proc.stderr
    assert not (tmp_path / "r").exists()
    missing = run_cli("sweep", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "r"))
    assert missing.returncode == 2 and "no such spec file" in missing.stderr


def test_dask_executor_equals_the_local_one(tmp_path):
    pytest.importorskip("dask.distributed")
    spec = small_spec()
    run_sweep(spec, tmp_path / "local", chunk_points=4)
    summary = run_sweep(spec, tmp_path / "dask", chunk_points=4, executor="dask", workers=2)
    assert summary["complete"]
    assert_same_store(tmp_path / "local", tmp_path / "dask")


def test_two_virtual_devices_equal_one(tmp_path):
    """The xla engine shards each chunk across local devices; results are identical."""
    spec = tmp_path / "s.toml"
    spec.write_text("[fixed]\nt_end = 0.01\n[axes]\nV_m = [100.0, 300.0, 500.0, 900.0, 700.0]\n"
                    "omega = [377.0, 2000.0, 300.0]\n")
    outs = {}
    for n in (1, 2):
        env = dict(os.environ, CI="1",
                   XLA_FLAGS=f"--xla_force_host_platform_device_count={n}")
        proc = subprocess.run([sys.executable, "-m", "hybrid_inverter", "sweep", str(spec),
                               "--out", str(tmp_path / f"d{n}"), "--engine", "xla",
                               "--chunk-points", "7"], env=env, capture_output=True,
                              text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr
        outs[n] = open_sweep(tmp_path / f"d{n}").attrs["device_count"]
    assert outs == {1: 1, 2: 2}
    assert_same_store(tmp_path / "d1", tmp_path / "d2")


def test_axis_order_is_part_of_the_spec(tmp_path):
    a = parse_spec({"axes": {"V_m": [100.0, 200.0], "omega": [300.0, 400.0, 500.0]}})
    b = parse_spec({"axes": {"omega": [300.0, 400.0, 500.0], "V_m": [100.0, 200.0]}})
    assert a.canonical_json() != b.canonical_json()
    assert a.shape == (2, 3) and b.shape == (3, 2)


def test_event_values_as_axes_equal_scheduled_runs(tmp_path):
    from hybrid_inverter.sim.scenario import parse_scenario, run_scenario

    spec = parse_spec({"fixed": {"t_end": 0.03},
                       "events": [{"t": 0.01, "controller": "fixed"},
                                  {"t": 0.02, "V_m": 200.0}],
                       "axes": {"events.0.R": [40.0, 80.0], "V_m": [150.0, 177.0]}})
    run_sweep(spec, tmp_path / "s")
    ds = open_sweep(tmp_path / "s").load()
    assert ds["tracking_error"].dims == ("events.0.R", "V_m")
    for i, R in enumerate([40.0, 80.0]):
        for j, V in enumerate([150.0, 177.0]):
            one = run_scenario(parse_scenario({"fixed": {"t_end": 0.03, "V_m": V}, "events": [
                {"t": 0.01, "R": R, "controller": "fixed"}, {"t": 0.02, "V_m": 200.0}]}))
            assert ds["tracking_error"].values[i, j] == one.summary()["tracking_error"]
            assert ds["switchings"].values[i, j] == one.summary()["switchings"]


@pytest.mark.parametrize("data, fragment", [
    ({"events": [{"t": 0.5, "controller": "fixed"}], "axes": {"events.1.R": [1.0]}},
     "an event axis is named events.I.FIELD"),
    ({"events": [{"t": 0.5, "controller": "fixed"}], "axes": {"events.0.Q": [1.0]}},
     "an event axis is named events.I.FIELD"),
    ({"events": [{"t": 0.5, "R": 60.0, "controller": "fixed"}], "axes": {"t_end": [1.0, 2.0]}},
     "cannot have t_end or f_s as an axis"),
    ({"events": [{"t": 9.0, "controller": "fixed"}], "axes": {"events.0.R": [60.0]}},
     "0 < t < t_end"),
    ({"events": [{"t": 0.5, "controller": "fixed"}], "axes": {"events.0.R": [-1.0]}},
     "R = -1 is out of range"),
])
def test_bad_event_sweeps(data, fragment):
    with pytest.raises(SpecError) as info:
        parse_spec({"fixed": {"t_end": 1.0}, **data})
    assert fragment in str(info.value)


def test_axes_from_the_command_line_equal_the_spec_they_save(tmp_path):
    import tomllib

    from hybrid_inverter.sweeps.spec import parse_spec, spec_data
    from hybrid_inverter.util import toml as _toml

    out, saved = tmp_path / "cli", tmp_path / "cli.toml"
    proc = run_cli("sweep", "--axis", "R=10:200:3", "--axis", "V_m=100:1000:2:log",
                   "--axis", "load=R,RL", "--fixed", "t_end=0.002", "--out", str(out),
                   "--save-spec", str(saved), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert "12 points (3 R x 2 V_m x 2 load)" in proc.stdout
    text = saved.read_text()
    assert 'V_m = { start = 100, stop = 1000, num = 2, scale = "log" }' in text
    again = run_cli("sweep", str(saved), "--out", str(tmp_path / "file"))
    assert again.returncode == 0, again.stderr
    a, b = open_sweep(out), open_sweep(tmp_path / "file")
    assert a.attrs["spec"] == b.attrs["spec"]
    np.testing.assert_array_equal(a["tracking_error"].values, b["tracking_error"].values)
    np.testing.assert_allclose(a["V_m"].values, np.geomspace(100, 1000, 2))
    # a shipped spec with an axis replaced, one added and a fixed value: the TOML written
    # reads back as the same document
    data = spec_data(tomllib.loads(Path(_toml.resolve("quick", "spec")).read_text()),
                     axes=["omega=377,754", "R=20:40:3"], fixed=["t_end=0.5"])
    assert list(data["axes"]) == ["V_m", "omega", "R"] and data["fixed"]["t_end"] == 0.5
    assert tomllib.loads(_toml.dumps(data)) == data
    spec = parse_spec(data)
    assert spec.shape == (12, 2, 3)


@pytest.mark.parametrize("args, fragment", [
    (["--axis", "R"], "--axis R: expected NAME=START:STOP:NUM"),
    (["--axis", "R=1:2:3.5"], "NUM = 3.5 must be an integer"),
    (["--axis", "nope=1:2:3"], "unknown parameter 'nope'"),
    (["--axis", "R=1,x"], "value 2: 'x' is not a number"),
    (["--axis", "R=-1:2:3"], "axes.R: R = -1"),
    (["--fixed", "t_end=1"], "give the grid's axes"),
    (["--axis", "R=1:2:3", "--fixed", "load=RX"], "load = 'RX' is unknown"),
])
def test_bad_command_line_axes_are_one_line_errors(tmp_path, args, fragment):
    proc = run_cli("sweep", *args, "--out", str(tmp_path / "r"), "--save-spec",
                   str(tmp_path / "s.toml"))
    assert proc.returncode == 2
    assert fragment in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists() and not (tmp_path / "s.toml").exists()


def test_save_spec_never_overwrites_a_file_it_did_not_write(tmp_path):
    mine = tmp_path / "mine.toml"
    mine.write_text("# my notes\n")
    proc = run_cli("sweep", "--axis", "R=10:20:2", "--save-spec", str(mine))
    assert proc.returncode == 2 and "was not written by hybrid-inverter" in proc.stderr
    assert mine.read_text() == "# my notes\n"


def test_progress_advances_within_a_chunk(tmp_path, monkeypatch):
    import hybrid_inverter.sweeps.sweep as sweep_mod
    from hybrid_inverter.sweeps.spec import parse_spec

    spec = parse_spec({"fixed": {"t_end": 0.02}, "axes": {"R": [20.0, 40.0, 60.0]}})
    seen = []

    class Spy(sweep_mod._Progress):
        def within(self, points):
            seen.append(points)
            super().within(points)

    monkeypatch.setattr(sweep_mod, "_Progress", Spy)
    sweep_mod.run_sweep(spec, tmp_path / "r", progress=None, block_steps=2000)  # lines
    # one chunk of 3 points, 20,000 samples in blocks of 2,000: reports adding up to it
    assert len(seen) >= 10 and abs(sum(seen) - 3.0) < 1e-9


@pytest.mark.slow  # over 15 s here: the slow suite (python -m pytest -m slow)
def test_quiet_verbose_and_a_rerun_that_finds_everything_done(tmp_path):
    out = str(tmp_path / "r")
    args = ("sweep", "--axis", "R=20,40", "--fixed", "t_end=0.002", "--out", out)
    quiet = run_cli("-q", *args)
    assert quiet.returncode == 0 and quiet.stdout == "" and quiet.stderr == ""
    again = run_cli(*args, "-v")
    assert again.returncode == 0, again.stderr
    assert "was already computed and verified: nothing to run" in again.stdout
    assert "1 stored and verified, 0 damaged, 0 to compute" in again.stderr
    as_json = run_cli(*args, "-q", "--json")  # what --json asks for is still printed
    assert json.loads(as_json.stdout)["computed_chunks"] == 0
    both = run_cli(*args, "-q", "-v")
    assert both.returncode == 2 and "not allowed with argument" in both.stderr


def test_store_has_cf_attributes_flags_and_consolidated_metadata(tmp_path):
    import warnings

    import xarray as xr

    out = tmp_path / "r"
    proc = run_cli("sweep", "--axis", "R=20,40", "--fixed", "t_end=0.002", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "unconsolidated metadata" warning
        ds = xr.open_zarr(out / "results.zarr")
    assert ds.attrs["Conventions"] == "CF-1.10" and "sweep" in ds.attrs["title"]
    assert ds.attrs["history"].endswith(f"hybrid-inverter sweep --axis R=20,40 --fixed "
                                        f"t_end=0.002 --out {out}")
    assert ds.attrs["source"].startswith("hybrid_inverter ")
    assert ds["status"].attrs["flag_values"][:2] == [-1, 0]
    assert ds["status"].attrs["flag_meanings"].split()[:3] == ["not_computed", "ok",
                                                               "non_finite"]
    assert ds["verdict"].attrs["flag_meanings"] == "not_computed converged bounded lost"
    assert bool(ds.attrs["complete"])  # the attributes set at the end are consolidated too


def test_export_csv_and_parquet_tables_of_a_store(tmp_path, capsys):
    import pandas as pd

    out = tmp_path / "r"
    assert run_cli("sweep", "--axis", "R=20,40", "--axis", "V_m=100,200,300", "--fixed",
                   "t_end=0.002", "--out", str(out)).returncode == 0
    ds = open_sweep(out)
    proc = run_cli("export", str(out))
    assert proc.returncode == 0 and "6 rows" in proc.stdout, proc.stderr
    table = pd.read_csv(out / "metrics.csv", comment="#")
    assert list(table.columns[:2]) == ["R", "V_m"] and len(table) == 6
    assert set(table["status"]) == {"ok"}
    np.testing.assert_array_equal(table["tracking_error"].to_numpy(),
                                  ds["tracking_error"].values.reshape(-1))
    from hybrid_inverter.cli import main

    assert main(["export", str(out), "--out", str(tmp_path / "t.parquet")]) == 0
    pq = pd.read_parquet(tmp_path / "t.parquet")
    np.testing.assert_array_equal(pq["switchings"].to_numpy(),
                                  ds["switchings"].values.reshape(-1))
    assert pq.attrs["Conventions"] == "CF-1.10"
    from hybrid_inverter.cli import main  # in this process (each CLI start costs)

    assert main(["export", str(out), "--out", str(tmp_path / "t.txt")]) == 2
    assert "must end in .csv" in capsys.readouterr().err
    assert main(["export", str(out)]) == 0  # its own file: replaced; a user's: refused
    (tmp_path / "mine.csv").write_text("x\n")
    assert main(["export", str(out), "--out", str(tmp_path / "mine.csv")]) == 2
    assert (tmp_path / "mine.csv").read_text() == "x\n"


def test_results_as_an_xarray_dataset_and_a_dataframe():
    from hybrid_inverter import Params, simulate

    r = simulate(Params.create(R=[[20.0], [50.0]], V_m=[177.0, 900.0], t_end=0.02))
    ds = r.to_xarray()
    assert ds.sizes["system"] == 4 and ds.attrs["batch_shape"] == [2, 2]
    np.testing.assert_array_equal(ds["R"].values, [20.0, 20.0, 50.0, 50.0])
    np.testing.assert_array_equal(ds["tracking_error"].values,
                                  r.metrics["tracking_error"].reshape(-1))
    assert ds["tracking_error"].attrs["units"] == "V" and ds["load"].values[0] == "R"
    np.testing.assert_array_equal(ds["tracked"].values, r.tracked().reshape(-1))
    assert "predicted_stable" in ds and ds["status"].attrs["flag_values"][0] == -1
    df = r.to_dataframe(tracked_below=0.5)
    assert len(df) == 4 and set(df["status"]) == {"ok"}
    assert list(df["tracked"]) == list(r.tracked(0.5).reshape(-1))
    assert list(df["verdict"])[0] in ("converged", "bounded", "lost")


def test_plot_any_variable_along_chosen_axes(tmp_path, capsys):
    out = tmp_path / "r"
    assert run_cli("sweep", "--axis", "R=20,40,60", "--axis", "V_m=100,900", "--fixed",
                   "t_end=0.002", "--out", str(out), "-q").returncode == 0
    import matplotlib

    matplotlib.use("Agg")
    from hybrid_inverter.plot import plot_sweep

    ds = open_sweep(out)
    fig, (ax,) = plot_sweep(ds.transpose("V_m", "R"), var="switching_frequency")
    assert ax.get_xlabel() == r"$R$ ($\Omega$)" and ax.get_ylabel() == "$V_m$ (V)"
    assert fig.axes[-1].get_ylabel() == "switching frequency (Hz)"  # the colour scale
    fig, (ax,) = plot_sweep(ds, var="verdict")
    words = [t.get_text() for t in fig.axes[-1].get_yticklabels()]
    codes = set(np.unique(ds["verdict"].values))
    assert words == [w for c, w in ((0, "converged"), (1, "bounded"), (2, "lost"))
                     if c in codes]
    proc = run_cli("plot", str(out), "--var", "status", "--x", "V_m", "--out",
                   str(tmp_path / "f.png"))
    assert proc.returncode == 0 and (tmp_path / "f.png").exists(), proc.stderr
    from hybrid_inverter.cli import main  # the rest in this process (each CLI start costs)

    for i, args in enumerate((["--var", "tracked"], ["--x", "V_m", "--y", "R"])):
        assert main(["plot", str(out), *args, "--out", str(tmp_path / f"f{i}.png")]) == 0
    for args, fragment in ((["--var", "nope"], "--var nope: not a variable"),
                           (["--x", "L"], "--x L: not an axis of this sweep"),
                           (["--x", "R", "--y", "R"], "both R")):
        assert main(["plot", str(out), *args, "--out", str(tmp_path / "g.png")]) == 2
        assert fragment in capsys.readouterr().err
    assert not (tmp_path / "g.png").exists()


def test_command_line_values_replace_every_spelling_of_a_per_inverter_value(tmp_path):
    import tomllib

    from hybrid_inverter.sweeps.spec import parse_spec, spec_data
    from hybrid_inverter.util import toml as _toml

    dotted = tomllib.loads('[fixed]\nn_inverters = 2\nL.1 = 5e-4\n[axes]\nR = [20.0, 30.0]\n')
    spec = parse_spec(spec_data(dotted, axes=["L.1=4e-4,6e-4"]))
    assert "L.1" in spec.axes and "L.1" not in spec.fixed
    listed = tomllib.loads('[fixed]\nn_inverters = 2\nL = [4e-4, 5e-4]\n[axes]\nR = [20.0]\n')
    data = spec_data(listed, fixed=["L=6e-4,7e-4", "t_end=0.01"])
    assert data["fixed"]["L"] == 6e-4 and data["fixed"]["L.1"] == 7e-4
    assert (parse_spec(tomllib.loads(_toml.dumps(data))).canonical_json()
            == parse_spec(data).canonical_json())
    named = spec_data(None, axes=["R=1,2"], name="a\x7fb \"q\" \u03a9")
    assert tomllib.loads(_toml.dumps(named))["sweep"]["name"] == "a\x7fb \"q\" \u03a9"
    # --set over a spec file, saved: the saved spec is the run's
    path = tmp_path / "s.toml"
    path.write_text('[fixed]\nn_inverters = 2\nL = [4e-4, 5e-4]\nt_end = 0.002\n'
                    '[axes]\nR = [20.0, 30.0]\n')
    saved = tmp_path / "saved.toml"
    proc = run_cli("sweep", str(path), "--set", "L=6e-4", "--save-spec", str(saved))
    assert proc.returncode == 0, proc.stderr
    from hybrid_inverter.sweeps.spec import load_spec

    assert (load_spec(saved).canonical_json()
            == load_spec(path, overrides={"L": 6e-4}).canonical_json())


def test_a_reference_start_under_droop_needs_the_nominal_setpoints():
    from hybrid_inverter import Params, simulate
    from hybrid_inverter.model.params import ParameterError

    ok = simulate(Params.create(k_p=1e-4, t_end=0.05, start="reference"))
    assert ok.metrics["tracking_error"] < 0.01 * 177.0
    with pytest.raises(ParameterError, match="start = reference is out of range with droop"):
        simulate(Params.create(k_p=1e-4, P_star=300.0, t_end=0.05, start="reference"))
