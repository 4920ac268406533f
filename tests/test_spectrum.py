"""``hybrid-inverter spectrum``: harmonics of a trace's v_C, THD, the figure."""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr
from conftest import cli

from hybrid_inverter.analysis.spectrum import read_trace, spectrum


def run_cli(*args, cwd=None):
    return cli(*args, cwd=cwd)  # the command line's main, in this process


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
    # THD_F: everything but DC and the fundamental, sqrt((5^2 + 1^2) / 2) / (100 / sqrt 2)
    assert s.thd_f == pytest.approx(np.sqrt(13) / (100 / np.sqrt(2)), rel=1e-6)
    assert s.notes == ()


def test_the_cli_on_a_run_agrees_with_its_thd_metric(tmp_path):
    out = tmp_path / "o"
    # a steady run (it starts on the reference's steady state), every sample recorded
    proc = run_cli("simulate", "--set", "t_end=0.05", "--set", "start=reference",
                   "--save-every", "1", "--out", "r.nc", "--no-figure", "--out-dir", str(out),
                   "--json")
    assert proc.returncode == 0, proc.stderr
    run = json.loads(proc.stdout)
    proc = run_cli("spectrum", str(out / "r.nc"), "--periods", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)
    # the same window and the same fit as the metric's: equal to rounding
    assert rep["thd_f"] == pytest.approx(run["thd"], rel=1e-7)
    assert rep["dc_V"] == pytest.approx(run["dc_error"], abs=1e-9)
    assert rep["notes"] == []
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


def window_metrics(f_s, v_of_t, f=60.0, V_m=177.0, k0=123457):
    """The thd, fundamental_error and dc_error metrics of one tracking window (the
    registry's own row update and result) fed v_C = ``v_of_t(t)`` against the reference
    oscillator, from sample ``k0`` on."""
    from hybrid_inverter.core import metrics as M
    from hybrid_inverter.core.step import NUMPY_OPS

    omega = 2 * np.pi * f
    n, dt = int(np.rint(f_s / f)), 1.0 / f_s
    c, s = np.cos(omega * dt), np.sin(omega * dt)
    z1, z2 = V_m * np.sin(omega * dt * k0), V_m * np.cos(omega * dt * k0)
    rows = M.REGISTRY["thd"].rows
    r = {name: q for q, name in enumerate(rows)}
    X = np.array([[v] for v in M.REGISTRY["thd"].init])
    update = M.REGISTRY["thd"].update(r, NUMPY_OPS)
    for k in range(n):
        update(X, 0, True, v_of_t((k0 + k) * dt), 0.0, z1, z2, 1.0, 1.0)
        z1, z2 = c * z1 + s * z2, c * z2 - s * z1
    ctx = {"n_win": np.array([float(n)]), "n_period": np.array([n]),
           "n_exact": np.array([f_s / f])}
    got = {name: X[q] for name, q in r.items()}
    return {name: float(M.REGISTRY[name].result(got, ctx)[0])
            for name in ("thd", "fundamental_error", "dc_error")}


RATES = (1e6, 1.2e6, 1e5, 5e4)  # windows of 16,667, 20,000, 1,667 and 833 samples


@pytest.mark.parametrize("f_s", RATES)
def test_thd_of_a_pure_sine_has_no_floor(f_s):
    # the old projection over a window that is not a whole period scored 0.447 % at 1 MHz
    w = 2 * np.pi * 60.0
    got = window_metrics(f_s, lambda t: 2.0 + 180.0 * np.sin(w * t + 0.3))
    assert got["thd"] < 1e-6  # 1e-4 %: the one-pass sums' rounding floor is about 2e-8
    assert got["fundamental_error"] == pytest.approx(
        np.hypot(180.0 * np.cos(0.3) - 177.0, 180.0 * np.sin(0.3)), rel=1e-9)
    assert got["dc_error"] == pytest.approx(2.0, rel=1e-9)


@pytest.mark.parametrize("f_s", RATES)
def test_thd_of_one_percent_third_harmonic(f_s):
    w = 2 * np.pi * 60.0
    for k0 in (0, 123457, 777):  # wherever the window starts
        got = window_metrics(f_s, lambda t: 177.0 * (np.sin(w * t) + 0.01 * np.sin(3 * w * t
                                                                                   + 1.0)),
                             k0=k0)
        assert got["thd"] == pytest.approx(0.01, rel=1e-4)


def test_a_window_without_the_first_samples_weight_would_leak():
    """The criterion can fail: the same fit with the window's first sample at weight 1
    (round(f_s / f) samples, not one period) misses the 1e-4 bound at 50 kHz."""
    from hybrid_inverter.core import metrics as M

    assert M.first_weight(833, 5e4 / 60.0) == pytest.approx(1 + 1 / 3)
    w = 2 * np.pi * 60.0
    f_s = 5e4
    n = int(np.rint(f_s / 60.0))
    t = (777 + np.arange(n)) / f_s
    v = 177.0 * (np.sin(w * t) + 0.01 * np.sin(3 * w * t + 1.0))
    basis = np.stack([np.ones(n), np.sin(w * t), np.cos(w * t)], axis=1)
    coef, *_ = np.linalg.lstsq(basis, v, rcond=None)
    thd = np.sqrt(np.mean((v - basis @ coef) ** 2)) / (np.hypot(*coef[1:]) / np.sqrt(2))
    assert abs(thd / 0.01 - 1) > 1e-4


def test_spectrum_notes_what_the_traces_rate_cannot_resolve(tmp_path):
    synthetic(tmp_path / "s.nc", rate=2_000.0)  # Nyquist 1 kHz: harmonics up to 19 of 50 Hz
    s = spectrum(read_trace(tmp_path / "s.nc"), periods=4, harmonics=40)
    assert s.harmonics[-1] == 19 and "resolves harmonics up to 19" in s.notes[0]
    assert s.thd_f > 0
