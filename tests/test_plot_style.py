"""The figures' print style (issue 17, part 2): mathtext labels with units, --width, titles,
legends outside the data, labelled colour scales.  Tiny synthetic data sets and traces,
drawn in this process: no simulation."""

from __future__ import annotations

import json

import matplotlib
import numpy as np
import pytest
import xarray as xr

matplotlib.use("Agg")

from hybrid_inverter import plot
from hybrid_inverter.cli import main  # noqa: E402
from hybrid_inverter.plot import style  # noqa: E402

#: How far (inches) a legend may reach into an axes' box and still count as outside it
#: (anti-aliasing of the frame; a legend over the data overlaps by far more).
OVERLAP_IN = 0.02


def _map(x=("V_m", [100.0, 400.0, 700.0, 1000.0], "V"),
         y=("R", [20.0, 40.0, 60.0], "ohm"), spec=None):
    """A 2-D sweep data set as the store gives it (y, x), errors rising along x."""
    (xn, xv, xu), (yn, yv, yu) = x, y
    X, Y = np.meshgrid(np.linspace(0, 1, len(xv)), np.linspace(0, 1, len(yv)))
    err = 0.1 * np.exp(5 * X) * (1 + Y)  # 0.1 to 30 V: converged, bounded and lost points
    margin = 1.4 * X
    dims = (yn, xn)
    ds = xr.Dataset(
        {"tracking_error": (dims, err, {"units": "V"}),
         "status": (dims, np.zeros(err.shape, np.int8), {"units": "1"}),
         "predicted_margin": (dims, margin, {"units": "1"}),
         "tracked": (dims, err < 1.77, {"units": "1"}),
         "verdict": (dims, np.where(err < 1.77, 0, np.where(err < 20, 1, 2)).astype(np.int8),
                     {"units": "1"}),
         "switching_frequency": (dims, 8e5 / (1 + 3 * X), {"units": "Hz"})},
        coords={xn: (xn, np.asarray(xv), {"units": xu}), yn: (yn, np.asarray(yv), {"units": yu})})
    if spec is not None:
        ds.attrs["spec"] = json.dumps(spec)
    return ds


def _line(name="V_m", values=(100.0, 300.0, 500.0, 700.0, 900.0), units="V"):
    x = np.asarray(values)
    err = 0.2 * np.exp(x / 150.0)
    return xr.Dataset(
        {"tracking_error": (name, err, {"units": "V"}), "tracked": (name, err < 1.77),
         "status": (name, np.zeros(x.size, np.int8)),
         "predicted_margin": (name, x / 714.0),
         "switching_frequency": (name, 8e5 / (1 + x / 100), {"units": "Hz"})},
        coords={name: (name, x, {"units": units})})


def _droop_trace(n=4000, t_end=2.0):
    t = np.linspace(0.0, t_end, n)
    amp = np.where(t < 0.2, 177.0, 185.0)
    omega = 376.99 - 0.5 * (t > 0.2)
    v_ref = amp * np.sin(omega * t)
    v = v_ref + 0.3 * np.sin(50 * omega * t)
    return xr.Dataset({"v_C": ("t", v), "v_C_ref": ("t", v_ref), "V_m_ref": ("t", amp),
                       "v_C_amplitude": ("t", amp + 0.2), "omega_ref": ("t", omega)},
                      coords={"t": t}, attrs={"R": 50.0, "k_p": 0.01, "k_q": 0.0025,
                                              "f_lpf": 10.0, "f_s": 1e6})


def _outside(fig, legend) -> bool:
    """Whether ``legend`` lies outside the data area of every visible axes of ``fig``."""
    fig.draw_without_rendering()  # the constrained layout places the legend
    box = legend.get_window_extent()
    for ax in fig.axes:
        if not ax.get_visible() or ax.get_label() == "<colorbar>":
            continue
        a = ax.get_window_extent()
        dx = min(box.x1, a.x1) - max(box.x0, a.x0)
        dy = min(box.y1, a.y1) - max(box.y0, a.y0)
        if min(dx, dy) > OVERLAP_IN * fig.dpi:
            return False
    return True


def _legends(fig):
    return list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]


def test_labels_are_mathtext_with_units():
    assert style.label("R", "ohm") == r"$R$ ($\Omega$)"
    assert style.label("omega", "rad/s") == r"$\omega$ (rad/s)"
    assert style.label("V_m", "V") == "$V_m$ (V)"
    assert style.label("L.1", "H") == "$L_{2}$ (H)"
    assert style.label("events.0.R", "ohm") == r"$R$ after event 1 ($\Omega$)"
    assert style.label("delay", "samples") == "delay $d$ (samples)"
    assert style.label("predicted_margin") == r"$V_m\|\Gamma\|$"
    assert style.label("no_such_name", "V") == "no_such_name (V)"  # unknown: as it is
    assert style.quantity("f_s", 1e6) == "$f_s$ = 1 MHz"
    assert style.quantity("L", 450e-6) == "$L$ = 450 μH"
    assert style.quantity("R", [60.0, 80.0]) == r"$R$ = 60, 80 $\Omega$"


def test_a_map_is_labelled_in_mathtext_its_colour_scale_with_units_legend_outside():
    spec = {"name": "map_test", "axes": [["R", [20, 40, 60]], ["V_m", [100, 1000]]],
            "fixed": {"t_end": 4.0}, "events": []}
    fig, (ax,) = plot.plot_sweep(_map(spec=spec))
    assert ax.get_xlabel() == "$V_m$ (V)" and ax.get_ylabel() == r"$R$ ($\Omega$)"
    bar = fig.axes[-1]
    assert bar.get_ylabel() == "tracking error (V)"  # the colour scale: quantity and units
    title = ax.get_title()
    assert title.startswith("map_test: ") and "$f_s$ = 1 MHz" in title
    assert "$R$ =" not in title  # an axis is no fixed parameter
    for word in ("ohm", "omega", "Gamma", "V_m||"):  # no plain-text symbols anywhere
        texts = [t.get_text() for t in fig.findobj(matplotlib.text.Text)]
        assert not any(word in t and "$" not in t for t in texts), word
    (legend,) = _legends(fig)
    assert _outside(fig, legend)
    omega = _map(x=("omega", [100.0, 1000.0, 3000.0], "rad/s"))
    fig2, (ax2,) = plot.plot_sweep(omega, var="switching_frequency")
    assert ax2.get_xlabel() == r"$\omega$ (rad/s)"
    assert fig2.axes[-1].get_ylabel() == "switching frequency (Hz)"


@pytest.mark.parametrize("draw", ["sweep_1d", "law_1d", "droop", "fig4c", "pareto",
                                  "sweeps_1d", "map_3d"])
def test_every_legend_lies_outside_the_data(draw):
    if draw == "sweep_1d":
        fig, _, _ = plot.plot_sweep_1d(_line(), boundary=714.2)
    elif draw == "law_1d":  # a right axis too
        fig, _ = plot.plot_sweep(_line("delay", (0.0, 1.0, 2.0, 3.0), "samples"))
    elif draw == "droop":
        fig, _ = plot.plot_droop(_droop_trace(), t_event=0.2, omega_ss=376.5, V_m_ss=185.0,
                                 title="Fig. 6")
    elif draw == "fig4c":
        R = np.linspace(10.0, 90.0, 9)
        fig, _, _ = plot.plot_fig4c({"R": R, "tracking_error": 0.01 * R ** 2, "V_m": 177.0,
                                     "certified_R_max": 59.0})
    elif draw == "pareto":
        ds = _map(x=("hysteresis", [0.0, 1.0, 4.0], "A"), y=("f_s", [1e5, 1e6], "Hz"))
        fig, _, _ = plot.plot_pareto(ds)
    elif draw == "sweeps_1d":
        fig, _ = plot.plot_sweeps_1d({"R load": _line(), "RL load": _line()})
    else:
        ds = xr.concat([_map(), _map()], dim=xr.DataArray([10.0, 20.0], dims="L_o",
                                                          attrs={"units": "H"}))
        fig, axes = plot.plot_sweep(ds.transpose("L_o", "R", "V_m"))
        assert axes[0].get_title() == "$L_o$ = 10 H"
    legends = _legends(fig)
    assert legends, "nothing labelled"
    for legend in legends:
        assert _outside(fig, legend)


def test_droop_middle_panel_shows_the_error_per_period_not_a_band():
    fig, axes = plot.plot_droop(_droop_trace(), t_event=0.2, omega_ss=376.5, V_m_ss=185.0)
    mid = axes[1]
    lines = [line for line in mid.get_lines() if not line.get_label().startswith("_")]
    (env,) = lines  # no waveform: one point per 60 Hz period of the 2 s run
    assert env.get_label().startswith("max $|v_C") and 100 <= len(env.get_xdata()) <= 121
    assert axes[-1].get_ylabel() == r"$\omega$ (rad/s)"


def test_figure_style_sets_the_width_the_aspect_ratio_and_print_fonts():
    import matplotlib as mpl

    size = mpl.rcParams["font.size"]
    with style.figure_style("single"):
        fig, _, _ = plot.plot_sweep_1d(_line())
        w, h = fig.get_size_inches()
        # narrower than its nominal 7.16 x 4 in: the height by the square root of the ratio
        assert w == pytest.approx(3.5) and h == pytest.approx(4.0 * (3.5 / 7.16) ** 0.5)
        assert mpl.rcParams["font.size"] == 8.0
        fig3, axes = plot.plot_parallel_droop(*_parallel_droop_data())
        assert fig3.get_size_inches()[0] == pytest.approx(3.5)
        assert len({round(ax.get_position().x0, 3) for ax in axes}) == 1  # stacked
    assert mpl.rcParams["font.size"] == size  # restored, never set globally
    with style.figure_style(12):
        fig, _ = plot.plot_droop(_droop_trace(), t_event=0.2)
        assert fig.get_size_inches()[0] == pytest.approx(12.0)
    for bad in ("0.5", "21", "nan", "wide", "-3"):
        with pytest.raises(ValueError, match="from 1 to 20, or single"):
            style.parse_width(bad)


def _parallel_droop_data():
    k_p = np.array([-1e-4, 0.0, 1e-4])
    L1, Ll = np.array([360e-6, 540e-6]), np.array([0.0, 5e-3])
    shape = (k_p.size, L1.size, Ll.size)
    gains = xr.Dataset({"sharing_error": (("k_p", "L.1", "L_line"), np.full(shape, 0.01)),
                        "circulating_current": (("k_p", "L.1", "L_line"), np.full(shape, 0.02)),
                        "tracking_error": (("k_p", "L.1", "L_line"), np.full(shape, 0.3))},
                       coords={"k_p": k_p, "L.1": L1, "L_line": Ll})
    lines = xr.Dataset({"circulating_current": (("k_p", "L_line"), np.full((2, 3), 0.03))},
                       coords={"k_p": [-1e-4, 1e-4], "L_line": [1e-3, 3e-3, 5e-3]})
    return gains, lines


@pytest.fixture
def store(tmp_path, monkeypatch):
    """A store folder that ``plot`` opens: the synthetic map behind a stubbed open_sweep."""
    from hybrid_inverter.sweeps import sweep

    ds = _map(spec={"name": "tiny", "axes": [["R", [20, 40, 60]], ["V_m", [1, 2]]],
                    "fixed": {}, "events": []})
    monkeypatch.setattr(sweep, "open_sweep", lambda path: ds)
    (tmp_path / "s").mkdir()
    return tmp_path / "s"


def test_cli_width_single_gives_a_column_wide_figure(store, monkeypatch):
    sizes = []
    from hybrid_inverter.cli import sweep as cli_sweep

    save = plot.save_figure
    monkeypatch.setattr(cli_sweep, "save_figure",
                        lambda fig, path, *a: (sizes.append(fig.get_size_inches()),
                                               save(fig, path, *a)))
    out = store.parent / "m.png"
    assert main(["plot", str(store), "--width", "single", "--out", str(out)]) == 0
    assert out.exists() and sizes[-1][0] == pytest.approx(3.5)
    assert main(["plot", str(store), "--out", str(store.parent / "d.svg")]) == 0
    assert sizes[-1][0] == pytest.approx(7.16)  # the default: a page width


@pytest.mark.parametrize("command", [["plot", "STORE"], ["simulate", "--set", "t_end=0.001"],
                                     ["spectrum", "x.nc"], ["fig4", "a"], ["fig6"],
                                     ["reproduce", "--quick"]])
@pytest.mark.parametrize("width", ["0.5", "25", "narrow"])
def test_a_bad_width_is_one_line_exit_2_and_nothing_written(store, capsys, command, width):
    folder = store.parent / "out"
    folder.mkdir()
    args = [str(store) if a == "STORE" else a for a in command]
    if command[0] in ("simulate", "fig4", "fig6", "reproduce"):
        args += ["--out-dir", str(folder)]
    else:
        args += ["--out", str(folder / "f.png")]
    assert main([*args, "--width", width]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--width" in err and "from 1 to 20" in err
    assert "single (3.5 in" in err and "double (7.16 in" in err
    assert list(folder.iterdir()) == []
