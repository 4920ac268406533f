"""``hybrid-inverter spectrum``: harmonics of a trace's v_C, THD, the figure."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

from hybrid_inverter.spectrum import read_trace, spectrum


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "hybrid_inverter", *args], cwd=cwd,
                          capture_output=True, text=True, env=dict(os.environ, CI="1"),
                          timeout=600)


def synthetic(path, f=50.0, rate=20_000.0, periods=6.3):
    t = np.arange(int(periods / f * rate)) / rate
    w = 2 * np.pi * f
    v = 2.0 + 100 * np.sin(w * t + 0.3) + 5 * np.sin(3 * w * t) + 1 * np.cos(7 * w * t)
    xr.Dataset({"v_C": ("t", v)}, coords={"t": t}, attrs={"omega": w}).to_netcdf(
        path, engine="h5netcdf")


def test_harmonics_of_a_known_signal(tmp_path):
    synthetic(tmp_path / "s.nc")
    s = spectrum(read_trace(tmp_path / "s.nc"), periods=4, harmonics=10)
    assert s.f == pytest.approx(50.0)
    np.testing.assert_allclose(s.amplitude[[0, 2, 6]], [100.0, 5.0, 1.0], rtol=1e-9)
    assert np.degrees(0.3) == pytest.approx(s.phase[0], abs=1e-7)
    assert s.phase[6] == pytest.approx(90.0, abs=1e-7) and s.dc == pytest.approx(2.0)
    assert s.thd == pytest.approx(np.hypot(5.0, 1.0) / 100.0, rel=1e-9)
    # THD_F counts the DC too: sqrt(2^2 + (5^2 + 1^2) / 2) / (100 / sqrt 2)
    assert s.thd_f == pytest.approx(np.sqrt(4 + 13) / (100 / np.sqrt(2)), rel=1e-6)


def test_the_cli_on_a_run_agrees_with_its_thd_metric(tmp_path):
    out = tmp_path / "o"
    proc = run_cli("simulate", "--set", "t_end=0.05", "--save-every", "1", "--out", "r.nc",
                   "--no-figure", "--out-dir", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    thd = json.loads(proc.stdout)["thd"]
    proc = run_cli("spectrum", str(out / "r.nc"), "--periods", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)
    assert rep["thd_f"] == pytest.approx(thd, rel=0.01)  # the same window, the metric's
    assert rep["harmonics"][0]["amplitude_V"] == pytest.approx(177.0, rel=0.01)
    assert (out / "r.spectrum.png").exists() and rep["figure"].endswith("r.spectrum.png")
    for args, fragment in ((["--periods", "99"], "the trace covers"),
                           (["--periods", "0"], "--periods 0"),
                           (["--out", "x.jpg"], "must end in .png")):
        bad = run_cli("spectrum", str(out / "r.nc"), *args)
        assert bad.returncode == 2 and fragment in bad.stderr
        assert len(bad.stderr.strip().splitlines()) == 1
    missing = run_cli("spectrum", str(tmp_path / "none.csv"))
    assert missing.returncode == 2 and "no such trace file" in missing.stderr


def test_a_csv_trace_reads_as_its_netcdf(tmp_path):
    out = tmp_path / "o"
    for name in ("r.nc", "r.csv"):
        assert run_cli("simulate", "--set", "t_end=0.05", "--out", name, "--no-figure",
                       "--out-dir", str(out)).returncode == 0
    a = spectrum(read_trace(out / "r.nc"), periods=2)
    b = spectrum(read_trace(out / "r.csv"), periods=2)
    np.testing.assert_array_equal(a.amplitude, b.amplitude)
