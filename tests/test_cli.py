"""The installed command line, run as a user would."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr
from conftest import cli

SCRIPT = shutil.which("hybrid-inverter") or os.path.join(os.path.dirname(sys.executable),
                                                         "hybrid-inverter")


def run(*args, cwd=None, script=False):
    """The installed console script in a process of its own, or (``script`` False) the
    command line's main in this process (:func:`conftest.cli`)."""
    if not script:
        return cli(*args, cwd=cwd)
    env = dict(os.environ, CI="1")
    return subprocess.run([SCRIPT, *args], cwd=cwd, capture_output=True, text=True, env=env,
                          timeout=600)


def test_default_run_is_fig3_and_writes_figure_and_trace(tmp_path):
    """The main job: no flags, the installed console script, files in the current folder."""
    proc = run("simulate", cwd=tmp_path, script=True)
    assert proc.returncode == 0, proc.stderr
    assert "tracking error" in proc.stdout and "predicted stable" in proc.stdout
    png = tmp_path / "fig3.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ds = xr.open_dataset(tmp_path / "fig3.nc", engine="h5netcdf")
    for name in ("v_C", "i_L", "v_C_ref", "i_L_ref", "u"):
        assert name in ds
    assert ds["t"].values[-1] == pytest.approx(4.0)
    assert ds.attrs["R"] == 50.0 and ds.attrs["v_C0"] == 70.0 and ds.attrs["f_s"] == 1e6
    assert ds["v_C"].values[0] == 70.0
    assert np.abs(ds["v_C"] - ds["v_C_ref"]).values[-100:].max() < 2.0
    ds.close()


def test_json_output_and_csv_trace(tmp_path):
    proc = run("simulate", "--set", "t_end=0.02", "--set", "R=60", "--json",
               "--out-dir", str(tmp_path / "out"), "--out", "tr.csv", "--save-every", "10")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    for key in ("tracking_error", "rms_error", "switchings", "peak_i_L", "status", "R", "V_m",
                "omega", "f_s", "t_end", "predicted_margin"):
        assert key in data
    assert data["R"] == 60.0 and data["R_hat"] == 60.0 and data["status"] == "ok"
    lines = (tmp_path / "out" / "tr.csv").read_text().splitlines()
    header = [ln for ln in lines if not ln.startswith("#")][0]
    assert header == "t,k,v_C,i_L,v_C_ref,i_L_ref,u,i_out"
    assert "# R = 60.0" in lines and "# Conventions = \"CF-1.10\"" in lines
    assert "# units: s,1,V,A,V,A,1,A" in lines
    rows = [ln for ln in lines if not ln.startswith("#")][1:]
    assert len(rows) == 20_000 // 10 + 1
    assert (tmp_path / "out" / "simulate.png").exists()


def test_csv_trace_has_every_variable_of_the_netcdf_and_json_attributes(tmp_path):
    import xarray as xr

    from hybrid_inverter import Params, simulate
    from hybrid_inverter.sim.io import write_trace

    out = tmp_path / "out"  # in this process: one compilation of the droop's trace kernel
    trace = simulate(Params.create(t_end=0.02, k_p=1e-4), save_every=100).trace
    write_trace(trace, out / "tr.nc")
    write_trace(trace, out / "tr.csv")
    ds = xr.load_dataset(out / "tr.nc")
    lines = (out / "tr.csv").read_text().splitlines()
    attrs = {ln[2:].split(" = ", 1)[0]: json.loads(ln.split(" = ", 1)[1])
             for ln in lines if ln.startswith("# ") and " = " in ln}
    assert attrs["k_p"] == 1e-4 and attrs["source"].startswith("hybrid_inverter ")
    header = [ln for ln in lines if not ln.startswith("#")][0].split(",")
    assert set(ds.data_vars) <= set(header) and "omega_ref" in header and "P" in header
    skip = sum(ln.startswith("#") for ln in lines)
    table = np.genfromtxt(out / "tr.csv", delimiter=",", skip_header=skip, names=True)
    for name in ds.data_vars:
        np.testing.assert_array_equal(table[name], ds[name].values.astype(np.float64))


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--set", "R=-5"], "R = -5 is out of range"),
        (["--set", "V_m=abc"], "V_m = 'abc' is not a number"),
        (["--set", "Rload=3"], "unknown parameter 'Rload'"),
        (["--set", "R"], "expected NAME=VALUE"),
        (["--set", "f=50", "--set", "omega=300"], "either omega or f"),
        (["--set", "t_end=inf"], "t_end = inf is out of range"),
        (["--save-every", "0"], "--save-every 0"),
        (["--out", "trace.txt"], "must end in .nc"),
        (["--figure", "fig.jpg"], "must end in .png, .svg or .pdf"),
        (["--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_bad_input_is_one_line_exit_2_no_traceback(tmp_path, args, fragment):
    proc = run("simulate", *args, cwd=tmp_path)
    assert proc.returncode == 2
    assert fragment in proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_bad_input_does_not_touch_existing_results(tmp_path):
    (tmp_path / "fig3.nc").write_text("earlier result")
    proc = run("simulate", "--set", "C=0", cwd=tmp_path)
    assert proc.returncode == 2
    assert (tmp_path / "fig3.nc").read_text() == "earlier result"


def test_help_has_examples():
    proc = run("simulate", "--help")
    assert proc.returncode == 0
    assert "examples:" in proc.stdout and "--set NAME=VALUE" in proc.stdout
    top = run("--help", script=True)
    assert top.returncode == 0 and "simulate" in top.stdout


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["simulate", "--help"],
                                  ["simulate", "--set", "R=-1"], ["simulate", "--set", "Rx=1"],
                                  ["sweep", "no_such_spec.toml", "--out", "never"]])
def test_help_version_and_a_rejected_input_answer_without_loading_jax(args):
    """JAX costs about a second to import, numba a third, xarray (with pandas) and scipy's
    optimize half a second each: none of these may wait for them."""
    heavy = {"jax", "numba", "xarray", "pandas", "scipy", "matplotlib", "cvxpy", "zarr"}
    code = (f"import sys\nfrom hybrid_inverter.cli import main\ntry:\n    main({args!r})\n"
            f"except SystemExit:\n    pass\nprint(sorted({heavy!r} & set(sys.modules)) or "
            "'heavy not loaded', file=sys.stderr)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.stderr.strip().endswith("heavy not loaded"), proc.stderr
