"""Figures as a person meets them: titles that name the circuit, a power panel per inverter,
one colour scale for small multiples, a slice of a store by ``plot --sel``, Pareto labels
that do not overlap.  Each check is fed the case it must fail too."""

from __future__ import annotations

import json

import matplotlib
import numpy as np
import pytest
import xarray as xr

matplotlib.use("Agg")

from hybrid_inverter import Params, plot, simulate  # noqa: E402
from hybrid_inverter.cli import main  # noqa: E402
from hybrid_inverter.plot import maps  # noqa: E402


def _cube(spec, shape=(3, 3, 4)):
    """A 3-D store's data set (V_m, R, f_s), each V_m panel's errors a decade above the
    last: one colour scale must span them all."""
    vm, r, fs = [100.0, 400.0, 700.0], [20.0, 40.0, 60.0], [1e4, 1e5, 3e5, 1e6]
    err = np.empty(shape)
    for i in range(shape[0]):
        err[i] = 10.0 ** i * (1 + np.arange(shape[1] * shape[2]).reshape(shape[1:]) / 10)
    dims = ("V_m", "R", "f_s")
    ds = xr.Dataset(
        {"tracking_error": (dims, err, {"units": "V"}),
         "status": (dims, np.zeros(shape, np.int8)),
         "predicted_margin": (dims, np.full(shape, 0.5)),
         "tracked": (dims, err < 1.77),
         "verdict": (dims, np.where(err < 1.77, 0, np.where(err < 50, 1, 2)).astype(np.int8),
                     {"flag_values": [-1, 0, 1, 2],
                      "flag_meanings": "not_computed converged bounded lost"}),
         "switching_frequency": (dims, np.full(shape, 8e5), {"units": "Hz"})},
        coords={"V_m": ("V_m", vm, {"units": "V"}), "R": ("R", r, {"units": "ohm"}),
                "f_s": ("f_s", fs, {"units": "Hz"})})
    ds.attrs["spec"] = json.dumps(spec)
    return ds


SPEC = {"name": "cube", "axes": [["V_m", [100, 400, 700]], ["R", [20, 40, 60]],
                                 ["f_s", [1e4, 1e5, 3e5, 1e6]]],
        "fixed": {"load": "RL", "L_o": 0.01}, "events": []}


def _trace_of(**values):
    """A trace's attributes as simulate writes them (the run's parameters), no samples."""
    attrs = {k: v for k, v in Params.create(t_end=1e-3, **values).as_dict().items()}
    attrs["load"] = ["R", "RL", "RLC"][int(np.asarray(attrs["load"]))]
    return xr.Dataset(attrs={k: v if isinstance(v, str) else float(np.asarray(v))
                             for k, v in attrs.items()})


def test_titles_name_the_load_type_its_values_and_the_inverter_count():
    r = simulate(Params.create(t_end=0.01, load="RL"), save_every=100)  # a real trace
    assert "RL load" in plot.run_title(r.trace, "run")
    title = plot.run_title(_trace_of(load="RL", n_inverters=2, r_L=0.1), "run")
    assert "RL load" in title and "$L_o$ = 20 mH" in title and "2 inverters" in title
    plain = plot.run_title(_trace_of(), "run")
    assert "R load" in plain and "L_o" not in plain and "inverters" not in plain
    t = plot.sweep_title(_cube(SPEC))
    assert "RL load" in t and "$L_o$ = 10 mH" in t and "V_m" not in t  # an axis: not fixed
    picked = plot.sweep_title(_cube(SPEC).isel(V_m=1))  # an axis at one value: named
    assert "$V_m$ = 400 V" in picked
    on_axis = dict(SPEC, axes=SPEC["axes"] + [["load", [0, 1]]])
    assert "load" not in plot.sweep_title(_cube(on_axis)).replace("RL load", "")


def test_a_parallel_run_draws_each_inverters_power():
    p = Params.create(t_end=0.1, n_inverters=2, r_L=0.1, start="reference")
    r = simulate(p, save_every=10)
    fig, axes, _ = plot.plot_convergence(r.trace)
    assert len(axes) == 3 and len(axes[2].lines) == 2
    t, (p1, p2) = plot.traces.inverter_powers(r.trace)
    total = 177.0 ** 2 / (2 * 50.0)  # V_m^2 / (2 R): the load's real power
    assert p1[-1] + p2[-1] == pytest.approx(total, rel=0.01)
    assert p1[-1] == pytest.approx(p2[-1], rel=0.02)  # equal shares
    one = simulate(Params.create(t_end=0.05), save_every=10)
    assert len(plot.plot_convergence(one.trace)[1]) == 2  # one inverter: no power panel


def test_small_multiples_share_one_colour_scale():
    ds = _cube(SPEC)
    fig, axes = plot.plot_sweep(ds)
    norms = {(m.norm.vmin, m.norm.vmax) for ax in axes for m in ax.collections
             if hasattr(m, "get_array") and m.get_array() is not None and m.norm is not None
             and type(m).__name__ == "QuadMesh"}
    shown = ds["tracking_error"].values
    assert norms == {(shown.min(), shown.max())}
    assert len([a for a in fig.axes if a.get_label() == "<colorbar>"]) == 1
    # the same for another variable, coded ones included: one scale, one bar
    fig, axes = plot.plot_sweep(ds, var="verdict")
    meshes = [m for ax in axes for m in ax.collections if type(m).__name__ == "QuadMesh"]
    assert len({(m.norm.vmin, m.norm.vmax) for m in meshes}) == 1
    assert len([a for a in fig.axes if a.get_label() == "<colorbar>"]) == 1
    # the check fails on per-panel scales
    own = [maps.error_norm(ds.isel(V_m=i)) for i in range(3)]
    assert len({(n.vmin, n.vmax) for n in own}) == 3


@pytest.fixture
def store(tmp_path, monkeypatch):
    from hybrid_inverter.sweeps import sweep

    ds = _cube(SPEC).expand_dims(load=[1.0])  # 4-D: load x V_m x R x f_s
    ds["load"].attrs["choices"] = ["R", "RL", "RLC"]
    for name in list(ds.data_vars):
        ds[name].attrs = _cube(SPEC)[name].attrs
    monkeypatch.setattr(sweep, "open_sweep", lambda path: ds)
    (tmp_path / "s").mkdir()
    return tmp_path / "s"


def test_plot_sel_slices_a_store_of_more_than_three_dimensions(store, capsys):
    out = store.parent / "m.png"
    assert main(["plot", str(store), "--out", str(out)]) == 2
    assert "--sel NAME=VALUE" in capsys.readouterr().err
    assert main(["plot", str(store), "--sel", "load=RL", "--sel", "V_m=400",
                 "--out", str(out)]) == 0 and out.exists()
    assert main(["plot", str(store), "--sel", "load=RL", "--out",
                 str(store.parent / "c.png")]) == 0  # 3-D: small multiples
    for bad, words in ((["V_m=450"], "its values are 100, 400, 700"),
                       (["load=RLC"], "its values are RL"),
                       (["omega=3"], "not an axis of this sweep"),
                       (["V_m"], "expected NAME=VALUE"),
                       (["V_m=100", "V_m=400"], "given twice")):
        args = [x for b in bad for x in ("--sel", b)]
        assert main(["plot", str(store), *args, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1, err


def test_pareto_labels_do_not_overlap():
    fig, ax = plot.common._subplots(figsize=(3.0, 2.5), layout="constrained")
    ax.set_xlim(0, 10)
    ax.set_ylim(0, 10)
    points = [(5.0, 5.0 + 0.05 * i) for i in range(12)]  # a crowd on one spot
    labels = [ax.annotate(f"h={i}, m={i}", p, textcoords="offset points", xytext=(3, 3),
                          fontsize=6) for i, p in enumerate(points)]
    renderer = (fig.draw_without_rendering(), fig._get_renderer())[1]
    before = [lb.get_window_extent(renderer) for lb in labels]
    assert any(a.overlaps(b) for i, a in enumerate(before) for b in before[i + 1:])
    hidden = maps.place_labels(ax, labels)
    shown = [lb.get_window_extent(renderer) for lb in labels if lb.get_visible()]
    assert not any(a.overlaps(b) for i, a in enumerate(shown) for b in shown[i + 1:])
    assert len(shown) + hidden == 12 and len(shown) >= 4


def test_a_non_uniform_grid_is_drawn_as_its_cells():
    ds = _cube(SPEC).isel(V_m=0)  # f_s = 10, 100, 300, 1000 kHz: not even, not geometric
    fig, (ax,) = plot.plot_sweep(ds)
    assert ax.get_xscale() == "log" and ax.get_yscale() == "linear"  # R = 20, 40, 60: even
    (mesh,) = [m for m in ax.collections if type(m).__name__ == "QuadMesh"]
    edges = mesh.get_coordinates()[0, :, 0]
    fs = ds["f_s"].values
    assert edges.size == fs.size + 1 and np.all((edges[:-1] < fs) & (fs < edges[1:]))
    mids = np.sqrt(fs[1:] * fs[:-1])  # each cell's edge half-way in log between its values
    np.testing.assert_allclose(edges[1:-1], mids, rtol=1e-12)
    assert not plot.common._is_log([1.0, 2.0, 3.0]) and plot.common._is_log([1, 3, 10, 30, 100])
