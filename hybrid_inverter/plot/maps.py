"""Figures of sweeps: 1-D curves, 2-D maps of a metric or a verdict, small multiples, Fig. 4
(c), Pareto fronts, parallel inverters' maps. They draw what they are given."""

from __future__ import annotations

import math

import numpy as np

from ..analysis.pareto import fronts as fronts_of
from ..model.params import PARAMETERS, axis_parameter
from . import style
from .common import _edges, _is_log, _label, _panels, _subplots, sweep_title


def plot_sweep_1d(ds, *, ax=None, boundary=None, title=None):
    """Error against the axis (Fig. 5 style), the predicted cutoff as a dotted line.

    Args:
        ds: a 1-D sweep dataset (``tracking_error``, ``tracked``, ``predicted_margin``).
        boundary: the interpolated predicted cutoff (axis value), drawn when finite.
        ax: the axes to draw into (the caller then places the legend:
            :func:`hybrid_inverter.plot.style.legend_outside`); a new figure when None, its
            legend below the axes.
    """
    own = ax is None
    if own:
        _, ax = _subplots(figsize=(7.16, 4.0), layout="constrained")
    (name,) = ds["tracking_error"].dims
    x = np.asarray(ds[name].values)
    err = np.asarray(ds["tracking_error"].values, dtype=float)
    tracked = np.asarray(ds["tracked"].values, bool)
    floor = np.nanmin(err[err > 0]) if np.any(err > 0) else 1e-12
    y = np.where(np.isfinite(err), np.maximum(err, floor), np.nan)
    artists = ax.semilogy(x, y, color="0.3", lw=1.0)
    artists.append(ax.scatter(x[tracked], y[tracked], s=14, color="C0", zorder=3,
                              label="tracked"))
    artists.append(ax.scatter(x[~tracked], y[~tracked], s=14, color="C3", marker="x", zorder=3,
                              label="not tracked"))
    status = np.asarray(ds["status"].values)
    if np.any(status == 2):  # the droop layer drove the reference out of range
        out = status == 2
        artists.append(ax.scatter(x[out], np.full(out.sum(), floor), s=30, color="k",
                                  marker="v", zorder=4, label="droop out of range"))
    if boundary is not None and np.isfinite(boundary):
        units = ds[name].attrs.get("units", "")
        artists.append(ax.axvline(boundary, color="k", ls=":", lw=1.5,
                                  label=f"predicted cutoff {style.label('predicted_margin')}"
                                        f" = 1: {style.quantity(name, boundary, units)}"))
    if "certified_plant" in ds:
        cert = np.asarray(ds["certified_plant"].values, bool)
        if cert.any() and not cert.all():
            i = np.flatnonzero(np.diff(cert.astype(int)))
            edges = 0.5 * (x[i] + x[i + 1])  # between the grid points either side
            for j, e in enumerate(edges):
                artists.append(ax.axvline(e, color="c", ls="--", lw=1.4,
                                          label="edge of the certified plant range"
                                          if j == 0 else None))
    if _is_log(x):
        ax.set_xscale("log")
    ax.set_xlabel(_label(ds, name))
    ax.set_ylabel(_label(ds, "tracking_error"))
    ax.grid(True, which="major", alpha=0.3)
    if _trades_switchings(name) and "switching_frequency" in ds:
        # a law variant trades tracking for fewer switchings: show both
        right = ax.twinx()
        f_sw = np.asarray(ds["switching_frequency"].values, dtype=float) / 1e3
        artists += right.plot(x, f_sw, color="C2", lw=1.2, marker=".", label="switching "
                              "frequency (right axis)")
        right.set_ylabel("mean switching frequency (kHz)", color="C2")
        right.set_ylim(0, None)
    style.plain_log_ticks(ax.xaxis, ax.yaxis)
    if title:
        ax.set_title(title)
    if own:
        style.legend_outside(ax.figure)
    return ax.figure, ax, artists



def _trades_switchings(name: str) -> bool:
    """Whether an axis is a variant of the switching law (delay, dwell, hysteresis)."""

    info = PARAMETERS.get(name)
    return info is not None and info.record == "law"



def _map_axes(ax, ds, xdim: str, ydim: str, xlog: bool, ylog: bool, title) -> None:
    """A map's scales, axis labels (symbols and units) and title."""
    if xlog:
        ax.set_xscale("log")
    if ylog:
        ax.set_yscale("log")
    ax.set_xlabel(_label(ds, xdim))
    ax.set_ylabel(_label(ds, ydim))
    if title:
        ax.set_title(title)



def _shown_error(ds) -> np.ndarray:
    """The tracking error as a map shows it: NaN where not positive and finite, and where
    the droop stopped a run early (no error over its final period)."""
    err = np.asarray(ds["tracking_error"].values, dtype=float)
    status = np.asarray(ds["status"].values)
    return np.where((err > 0) & np.isfinite(err) & (status != 2), err, np.nan)


def error_norm(ds):
    """The log colour scale of the tracking error over all of ``ds`` (every panel of
    small multiples: one scale for them all); None where nothing is shown."""
    return _error_norm_of(_shown_error(ds))


def _error_norm_of(z: np.ndarray):
    from matplotlib.colors import LogNorm

    shown = z[np.isfinite(z)]
    return LogNorm(vmin=shown.min(), vmax=shown.max()) if shown.size else None


def _error_colorbar(fig, mesh, ds, ax):
    cbar = fig.colorbar(mesh, ax=ax)
    cbar.set_label(_label(ds, "tracking_error"))
    style.plain_log_ticks(cbar.ax.yaxis)
    return cbar


#: A map's legend (below the figure): a grey ground, so that the white marks show.
MAP_LEGEND = {"frameon": True, "facecolor": "0.45", "edgecolor": "none", "framealpha": 1.0,
              "labelcolor": "w"}



def plot_sweep_2d(ds, *, ax=None, title=None, norm=None, colorbar=True):
    """Heatmap of the tracking error (a log colour scale, in V), the predicted boundary
    V_m ||Gamma|| = 1 over it.  With ``ax`` given the caller places the legend
    (:func:`hybrid_inverter.plot.style.legend_outside` with :data:`MAP_LEGEND`); a new figure
    gets it below the axes.  ``norm``: the colour scale (default :func:`error_norm` of
    ``ds``; small multiples share one); ``colorbar=False``: the caller draws it."""
    own = ax is None
    if own:
        _, ax = _subplots(figsize=(7.16, 5.6), layout="constrained")
    ydim, xdim = ds["tracking_error"].dims
    x, y = np.asarray(ds[xdim].values), np.asarray(ds[ydim].values)
    xlog, ylog = _is_log(x), _is_log(y)
    status = np.asarray(ds["status"].values)
    z = _shown_error(ds)
    mesh = ax.pcolormesh(_edges(x, xlog), _edges(y, ylog), np.ma.masked_invalid(z),
                         cmap="viridis", norm=norm if norm is not None else _error_norm_of(z),
                         shading="flat")
    if colorbar:
        _error_colorbar(ax.figure, mesh, ds, ax)
    artists = [mesh]
    if np.any(status == 1):
        yy, xx = np.nonzero(status == 1)
        artists.append(ax.scatter(x[xx], y[yy], marker="x", color="r", s=10,
                                  label="non-finite"))
    if np.any(status == 2):
        yy, xx = np.nonzero(status == 2)
        artists.append(ax.scatter(x[xx], y[yy], marker="v", color="k", s=12,
                                  label="droop out of range"))
    if "droop_settled" in ds:
        settled = np.asarray(ds["droop_settled"].values, dtype=float)
        if x.size > 1 and y.size > 1 and 0 < settled.mean() < 1:
            artists.append(ax.contour(x, y, settled, levels=[0.5], colors="C2",
                                      linewidths=1.6))
            ax.plot([], [], color="C2", lw=1.6, label="edge of droop settling")
    margin = np.asarray(ds["predicted_margin"].values, dtype=float)
    margin = np.where(np.isfinite(margin), margin, 1e300)  # no operating point: unstable
    if x.size > 1 and y.size > 1 and np.nanmin(margin) < 1.0 < np.nanmax(margin):
        cs = ax.contour(x, y, margin, levels=[1.0], colors="w", linestyles=":", linewidths=2)
        artists.append(cs)
        ax.plot([], [], color="w", ls=":", lw=2,
                label=f"predicted boundary {style.label('predicted_margin')} = 1")
    for name, color, label in (("certified_stable", "c", "certified (SDP + Theorem 1)"),
                               ("certified_plant", "m",
                                r"fixed $P(\hat{R})$ certified for the plant")):
        if name not in ds:
            continue
        if name == "certified_stable" and "certified_plant" in ds and not bool(
                np.all(ds["certified_plant"].values)):
            continue  # a map over a mismatched model: the fixed-P edge is the one to show
        cert = np.asarray(ds[name].values, dtype=float)
        if x.size > 1 and y.size > 1 and 0 < cert.mean() < 1:
            artists.append(ax.contour(x, y, cert, levels=[0.5], colors=color,
                                      linestyles="--", linewidths=1.4))
            ax.plot([], [], color=color, ls="--", lw=1.4, label=label)
    if "verdict" in ds and x.size * y.size <= 4096:  # the sampled-data verdict, per point
        verdict = np.asarray(ds["verdict"].values)
        for code, marker, label in ((1, "o", "bounded (a band that does not grow)"),
                                    (2, "x", "lost (locked off, or growing)")):
            yy, xx = np.nonzero(verdict == code)
            if yy.size:
                mark = ({"facecolors": "none", "edgecolors": "w"} if marker == "o"
                        else {"color": "w"})
                artists.append(ax.scatter(x[xx], y[yy], marker=marker, s=14, label=label,
                                          linewidths=0.9, **mark))
        if "estimated_verdict" in ds:  # where the sampled-data estimate says otherwise
            pred = np.asarray(ds["estimated_verdict"].values)
            yy, xx = np.nonzero((pred >= 0) & (verdict >= 0) & (pred != verdict))
            if yy.size:
                artists.append(ax.scatter(x[xx], y[yy], marker="s", s=60, facecolors="none",
                                          edgecolors="r", linewidths=1.2,
                                          label="estimated verdict differs"))
    tracked = np.asarray(ds["tracked"].values, dtype=float)
    if x.size > 1 and y.size > 1 and 0 < tracked.mean() < 1:
        cs2 = ax.contour(x, y, tracked, levels=[0.5], colors="C1", linewidths=1.2)
        artists.append(cs2)
        ax.plot([], [], color="C1", lw=1.2, label="empirical boundary (tracked)")
    _map_axes(ax, ds, xdim, ydim, xlog, ylog, title)
    if own:
        style.legend_outside(ax.figure, **MAP_LEGEND)
    return ax.figure, ax, artists



def plot_sweep(ds, *, boundaries=None, max_panels: int = 9, var: str = "tracking_error",
               title=None):
    """The figure for a sweep of any dimension: 1-D line, 2-D heatmap, 3-D small multiples.

    ``var``: the variable drawn (default the tracking error, with the theorem's boundary
    and the verdicts over it; another: :func:`plot_variable`).  The data set's dimension
    order picks the axes (2-D: (y, x); 3-D: panels, y, x): transpose it to choose.
    ``title``: default :func:`sweep_title` (the spec's name and key parameters); '' none.

    Returns:
        ``(figure, axes)``.
    """
    dims = list(ds[var].dims)
    auto = title is None
    if auto:
        title = sweep_title(ds, width_in=style.width() or style.WIDTHS["double"])
    if var != "tracking_error" and len(dims) in (1, 2):
        fig, ax, _ = plot_variable(ds, var, title=title)
        return fig, [ax]
    if len(dims) == 1:
        b = None
        if boundaries and dims[0] in boundaries:
            b = boundaries[dims[0]].get("predicted")
        fig, ax, _ = plot_sweep_1d(ds, boundary=b, title=title)
        return fig, [ax]
    if len(dims) == 2:
        fig, ax, _ = plot_sweep_2d(ds, title=title)
        return fig, [ax]
    if len(dims) == 3:
        lead = dims[0]
        values = np.asarray(ds[lead].values)
        picks = np.unique(np.linspace(0, values.size - 1, min(max_panels, values.size))
                          .round().astype(int))
        fig, axes = _panels(picks.size, 3, (2.4, 2.3), extra=0.9)
        if auto:  # wrapped to the figure's own width (fewer panels: a narrower one)
            title = sweep_title(ds, width_in=fig.get_figwidth())
        units = ds[lead].attrs.get("units", "")
        shown = ds.isel({lead: picks})  # one colour scale over the panels drawn
        scale = error_norm(shown) if var == "tracking_error" else variable_scale(shown[var])
        for ax, j in zip(axes, picks, strict=True):
            panel, what = ds.isel({lead: j}), style.quantity(lead, float(values[j]), units)
            if var == "tracking_error":
                _, _, artists = plot_sweep_2d(panel, ax=ax, title=what, norm=scale,
                                              colorbar=False)
            else:
                _, _, artists = plot_variable(panel, var, ax=ax, title=what, scale=scale,
                                              colorbar=False)
        if var == "tracking_error":
            _error_colorbar(fig, artists[0], ds, axes)
            style.legend_outside(fig, **MAP_LEGEND)
        else:
            _variable_colorbar(fig, artists[0], ds, var, scale, axes)
        if title:
            fig.suptitle(title)
        return fig, axes
    raise ValueError(f"cannot plot a {len(dims)}-D sweep: slice it to 3 dimensions or fewer")



def _categories(da):
    """A coded variable's (code, word) pairs from its CF flags; None for another one."""
    values, words = da.attrs.get("flag_values"), da.attrs.get("flag_meanings")
    if values is None or words is None:
        return None
    return list(zip((int(v) for v in values), str(words).split(), strict=True))



def _log_scale(z: np.ndarray) -> bool:
    """A positive quantity over more than two decades is drawn on a log scale."""
    z = z[np.isfinite(z)]
    return bool(z.size and np.all(z > 0) and z.max() / z.min() > 100.0)



def _coded(da):
    """A variable as drawn: ``(values as float, categories or None)``; a coded variable's
    codes not computed (negative) and a boolean's as categories."""
    cats = _categories(da)
    z = np.asarray(da.values)
    if z.dtype == bool:
        cats, z = [(0, "false"), (1, "true")], z.astype(np.int64)
    if cats is not None:
        codes = [c for c, _ in cats if c >= 0]
        return np.where(np.isin(z, codes), z, np.nan).astype(float), cats
    return z.astype(float), None


def variable_scale(da):
    """The colour scale of a variable over all of ``da`` (small multiples share one):
    ``("categories", [(code, word), ...])`` for a coded one (the codes that occur), else
    ``("norm", norm)``, a log scale over more than two decades."""
    return _scale_of(*_coded(da))


def _scale_of(z: np.ndarray, cats):
    from matplotlib.colors import LogNorm, Normalize

    if cats is not None:
        return "categories", [(c, w) for c, w in cats if c >= 0 and np.any(z == c)] or cats[1:2]
    shown = z[np.isfinite(z)]
    if not shown.size:
        return "norm", None
    return "norm", (LogNorm if _log_scale(z) else Normalize)(vmin=shown.min(),
                                                              vmax=shown.max())


def _variable_colorbar(fig, mesh, ds, name, scale, ax):
    kind, value = scale
    if kind == "categories":
        cbar = fig.colorbar(mesh, ax=ax, ticks=np.arange(len(value)))
        cbar.ax.set_yticklabels([w for _, w in value])
    else:
        cbar = fig.colorbar(mesh, ax=ax)
        style.plain_log_ticks(cbar.ax.yaxis)
    cbar.set_label(_label(ds, name))
    return cbar


def plot_variable(ds, name: str, *, ax=None, title=None, scale=None, colorbar=True):
    """Any stored variable of a 1-D or 2-D sweep: a line against the axis (1-D), a heatmap
    over ``ds[name].dims`` = (y, x) (2-D; transpose the data set to swap them) with its
    colour scale labelled by the variable and its units.  A coded variable (status,
    verdicts) is drawn as categories with their words, a boolean as two, a positive one
    over more than two decades on a log scale; points not computed (NaN, code -1) stay
    blank.  ``scale``: the colour scale of a map (default :func:`variable_scale` of the
    variable; small multiples share one); ``colorbar=False``: the caller draws it.
    Returns ``(figure, axes, artists)``."""
    from matplotlib.colors import BoundaryNorm, ListedColormap

    da = ds[name]
    dims = list(da.dims)
    if len(dims) not in (1, 2):
        raise ValueError(f"plot_variable draws 1-D or 2-D data, not {len(dims)}-D")
    if ax is None:
        _, ax = _subplots(figsize=(7.16, 4.0 if len(dims) == 1 else 5.2),
                          layout="constrained")
    z, cats = _coded(da)
    artists = []
    if len(dims) == 1:
        x = np.asarray(ds[dims[0]].values)
        if cats is not None:
            artists.append(ax.scatter(x, z, s=16, color="C0"))
            ax.set_yticks([c for c, _ in cats if c >= 0],
                          [w for c, w in cats if c >= 0])
            ax.set_ylabel(_label(ds, name))
        else:
            artists += ax.plot(x, z, color="C0", lw=1.0, marker=".")
            if _log_scale(z):
                ax.set_yscale("log")
            ax.set_ylabel(_label(ds, name))
        if _is_log(x):
            ax.set_xscale("log")
        ax.set_xlabel(_label(ds, dims[0]))
        ax.grid(True, alpha=0.3)
    else:
        ydim, xdim = dims
        x, y = np.asarray(ds[xdim].values), np.asarray(ds[ydim].values)
        xlog, ylog = _is_log(x), _is_log(y)
        X, Y = _edges(x, xlog), _edges(y, ylog)
        scale = scale if scale is not None else _scale_of(z, cats)
        kind, value = scale
        if kind == "categories":
            cmap = ListedColormap([f"C{i}" for i in range(len(value))])
            index = np.full(z.shape, np.nan)
            for i, (c, _) in enumerate(value):
                index[z == c] = i
            norm = BoundaryNorm(np.arange(len(value) + 1) - 0.5, len(value))
            mesh = ax.pcolormesh(X, Y, np.ma.masked_invalid(index), cmap=cmap, norm=norm,
                                 shading="flat")
        else:
            mesh = ax.pcolormesh(X, Y, np.ma.masked_invalid(z), cmap="viridis", norm=value,
                                 shading="flat")
        if colorbar:
            _variable_colorbar(ax.figure, mesh, ds, name, scale, ax)
        artists.append(mesh)
        _map_axes(ax, ds, xdim, ydim, xlog, ylog, None)
    if title:
        ax.set_title(title)
    return ax.figure, ax, artists



def plot_sweeps_1d(panels, *, ncols: int = 3, title=None):
    """Side by side, one 1-D sweep per panel (:func:`plot_sweep_1d`: error against the axis,
    tracked or not, the edges of a ``certified_plant`` range), titled by the keys of
    ``panels`` (title -> data set); one legend below them all.  Returns
    ``(figure, axes)``."""
    fig, axes = _panels(len(panels), ncols, (2.4, 2.3))
    for ax, (what, ds) in zip(axes, panels.items(), strict=True):
        plot_sweep_1d(ds, ax=ax)
        ax.set_title(what)
    style.legend_outside(fig)
    if title:
        fig.suptitle(title)
    return fig, axes



def plot_fig4c(data, *, ax=None, title=""):
    """Fig. 4 (c): tracking error at the horizon against the load after the step; with
    ``data["errors"]`` (:func:`hybrid_inverter.reports.paper.fig4c_controllers`) one line per
    controller (fixed, updated, estimated).  With ``ax`` given the caller places the
    legend."""
    own = ax is None
    if own:
        _, ax = _subplots(figsize=(7.16, 4.0), layout="constrained")
    R = np.asarray(data["R"])
    errors = data.get("errors") or {"fixed": data["tracking_error"]}
    labels = {"fixed": f"fixed controller ({style.quantity('R_hat', 50.0)})",
              "updated": r"updated controller (told the new $R$)",
              "estimated": r"estimated controller (online estimate of $R$)"}
    styles = {"fixed": ("o-", "C0"), "updated": ("s-", "C2"), "estimated": ("^-", "C3")}
    artists = []
    for mode, err in errors.items():
        marker, color = styles.get(mode, ("o-", None))
        artists += ax.semilogy(R, np.asarray(err, float), marker, ms=3, lw=1.0, color=color,
                               label=labels.get(mode, mode))
    if np.isfinite(data.get("certified_R_max", np.nan)):
        artists.append(ax.axvline(data["certified_R_max"], color="c", ls="--", lw=1.4,
                                  label="fixed controller certified up to "
                                        + style.quantity("R", data["certified_R_max"])))
    artists.append(ax.axhline(0.01 * data["V_m"], color="0.5", ls=":", lw=1.0,
                              label=r"1 % of $V_m$"))
    ax.set_xlabel("load after the step, " + style.label("R", "ohm"))
    ax.set_ylabel(r"tracking error at $t$ = 4 s (V)")
    style.plain_log_ticks(ax.yaxis)
    ax.grid(True, which="major", alpha=0.3)
    if title:
        ax.set_title(title)
    if own:
        style.legend_outside(ax.figure)
    return ax.figure, ax, artists



#: Short names on the Pareto front's labels (m: the dwell, as in the README).
_SHORT = {"hysteresis": "h", "dwell": "m", "delay": "d"}



def plot_pareto(ds, *, error: str = "tracking_error", by: str = "f_s", ax=None, title=None):
    """Pareto fronts of a sweep (:func:`hybrid_inverter.analysis.pareto.fronts`): every usable point
    (status ok, not lost) as a dot, each group's front as a line with its points labelled by
    their parameters.  ``title``: default :func:`sweep_title`.  With ``ax`` given the
    caller places the legend.  Returns ``(figure, axes, fronts)``."""

    own = ax is None
    if own:
        _, ax = _subplots(figsize=(7.16, 5.2), layout="constrained")
    fr = fronts_of(ds, error=error, by=by)
    dims = [d for d in ds[error].dims if d != by]
    labels = []
    for k, f in enumerate(fr):
        color = f"C{k % 10}"
        label = ", ".join(style.quantity(n, v) for n, v in f["group"].items()) or "all points"
        ax.scatter(f["points"]["rate"] / 1e3, f["points"]["error"], s=8, color=color,
                   alpha=0.3, linewidths=0)
        rate = np.array([p["rate"] for p in f["front"]]) / 1e3
        err = np.array([p["error"] for p in f["front"]])
        ax.plot(rate, err, "o-", color=color, ms=4, lw=1.4, label=f"front, {label}")
        for p, x_, y_ in zip(f["front"], rate, err, strict=True):
            labels.append(ax.annotate(
                ", ".join(f"${_SHORT.get(d, d)}$={p[d]:g}" if d in _SHORT
                          else f"{d}={p[d]:g}" for d in dims), (x_, y_),
                textcoords="offset points", xytext=(3, 3), fontsize=6, color=color))
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("mean switching frequency (kHz)")
    ax.set_ylabel(_label(ds, error))
    style.plain_log_ticks(ax.xaxis, ax.yaxis)
    if title is None:
        title = sweep_title(ds, "Pareto fronts, usable points (not lost)",
                            width_in=ax.figure.get_figwidth())
    if title:
        ax.set_title(title)
    ax.grid(True, which="major", alpha=0.3)
    if own and fr:
        names = [f"${_SHORT[d]}$: {d} ({style.units_text(ds[d].attrs.get('units', ''))})"
                 for d in dims if d in _SHORT]
        style.legend_outside(ax.figure, title="; ".join(names) or None)
    hidden = place_labels(ax, labels)
    if hidden:
        ax.text(0.99, 0.01, f"{hidden} front label(s) left out where they would overlap",
                transform=ax.transAxes, ha="right", va="bottom", fontsize=6, color="0.4")
    return ax.figure, ax, fr


#: Where a label may sit beside its point (offset points, then its alignment), in order.
_LABEL_SPOTS = ((3, 3, "left", "bottom"), (3, -3, "left", "top"),
                (-3, 3, "right", "bottom"), (-3, -3, "right", "top"),
                (3, 10, "left", "bottom"), (3, -10, "left", "top"),
                (-3, 10, "right", "bottom"), (-3, -10, "right", "top"),
                (12, 0, "left", "center"), (-12, 0, "right", "center"))


def place_labels(ax, labels) -> int:
    """Move each annotation to the first of :data:`_LABEL_SPOTS` around its point where it
    overlaps no label placed before it and stays inside the axes; one with no such spot is
    hidden.  Decided on the figure's final layout (drawn once, without rendering).

    Returns:
        the number of labels hidden.
    """
    if not labels:
        return 0
    fig = ax.figure
    fig.draw_without_rendering()
    renderer = fig._get_renderer()
    frame = ax.get_window_extent(renderer)
    placed, hidden = [], 0
    for label in labels:
        for dx, dy, ha, va in _LABEL_SPOTS:
            label.set_position((dx, dy))
            label.set_ha(ha)
            label.set_va(va)
            box = label.get_window_extent(renderer)
            inside = (box.x0 >= frame.x0 and box.x1 <= frame.x1 and box.y0 >= frame.y0
                      and box.y1 <= frame.y1)
            if inside and not any(box.overlaps(other) for other in placed):
                placed.append(box)
                break
        else:
            label.set_visible(False)
            hidden += 1
    return hidden



_LAWS = ("decentralised", "centralised")



#: What the parallel figures' titles state.
_PARALLEL_KEYS = ("R", "r_L", "V_m", "f_s")



def _parallel_panels(fig, axes, ds, what: str) -> None:
    """The parallel figures' finish: a grid and a letter on each panel, one legend below
    them, the title of ``what`` with the sweep's :data:`_PARALLEL_KEYS`."""
    for ax, tag in zip(axes, "abcdefgh", strict=False):
        ax.grid(True, which="major", alpha=0.3)
        ax.set_title(f"({tag})", loc="left")
    style.legend_outside(fig)
    fig.suptitle(sweep_title(ds, what, _PARALLEL_KEYS, width_in=fig.get_figwidth()))


def plot_parallel(mismatch, lines, *, drop=None):
    """Two inverters in parallel: (a) sharing error and (b) circulating current against the
    second inverter's L (``mismatch``: axes ``L.1`` x ``coordination``); (c) the load
    voltage's fundamental error and (d) the circulating current against the lines'
    inductance (``lines``: ``L_line`` x ``coordination``), ``drop`` the closed-form line
    drop per L_line (drawn dashed).  One legend below the panels.
    Returns ``(figure, axes)``: the four axes (a) to (d)."""

    fig, axes = _panels(4, 2, (3.58, 2.5))
    a, b, c, d = axes
    L1 = np.asarray(mismatch["L.1"].values) * 1e6
    Ll = np.asarray(lines["L_line"].values)
    for q, law in enumerate(_LAWS):
        mm, ln = mismatch.isel(coordination=q), lines.isel(coordination=q)
        kw = {"marker": "o", "ms": 4, "lw": 1.4, "label": f"{law} law", "color": f"C{q}"}
        a.plot(L1, 100 * np.asarray(mm["sharing_error"].values), **kw)
        b.plot(L1, np.asarray(mm["circulating_current"].values), **kw)
        c.plot(Ll, np.asarray(ln["fundamental_error"].values), **kw)
        d.plot(Ll, np.asarray(ln["circulating_current"].values), **kw)
    if drop is not None:
        c.plot(Ll, drop, "k--", lw=1.0, label=r"line drop $V_m|Z/(R/s+Z)|$")
    try:
        import json

        L0 = float(json.loads(mismatch.attrs["spec"])["fixed"].get("L"))
    except (KeyError, TypeError, ValueError):
        L0 = PARAMETERS["L"].default
    for ax in (a, b):
        ax.axvline(L0 * 1e6, color="0.5", ls=":", lw=1.0,
                   label=f"matched filters, {style.quantity('L', L0)}")
        ax.set_xlabel(style.label("L.1", "uH"))
    a.set_ylabel("sharing error (%)")
    for ax in (b, d):
        ax.set_ylabel("circulating current,\nfundamental RMS (A)")
    for ax in (c, d):
        ax.set_xscale("symlog", linthresh=max(1e-6, float(np.min(Ll[Ll > 0])) if
                                              np.any(Ll > 0) else 1e-6))
        ax.set_xlabel(style.label("L_line", "H") + "; 0: one node")
        ax.set_yscale("log")
    c.set_ylabel("fundamental error of\nthe load voltage (V)")
    _parallel_panels(fig, axes, mismatch, "Two inverters: filter mismatch (a, b), lines (c, d)")
    return fig, axes



def plot_parallel_droop(gains, lines, *, critical=None, lost_above=None):
    """Two inverters, each with its own droop: (a) the sharing error and (b) the
    fundamental circulating current against the droop gain k_p (``gains``: axes ``k_p`` x
    ``L.1`` x ``L_line``; one curve per filter mismatch, solid on one node, dashed through
    the lines); (c) the circulating current against the line inductance for each sign of
    k_p (``lines``: ``k_p`` x ``L_line``), ``critical`` the line inductance above which the
    output is inductive (drawn dotted).  A point whose tracking error exceeds
    ``lost_above`` (V) lost the load: its sharing error is drawn at 100 %.  Matched
    filters (the first inverter's L) share exactly and are left out.  One legend below
    the panels.  Returns ``(figure, axes)``."""
    from matplotlib.ticker import NullLocator

    fig, axes = _panels(3, 3, (2.39, 2.2), extra=1.1)
    k_p = np.asarray(gains["k_p"].values)
    L1 = np.asarray(gains["L.1"].values)
    Ll = np.asarray(gains["L_line"].values)
    floor = 1e-5  # log scales: what is below is drawn at the floor (exactly 0 at matched)
    ceiling = 1.0  # a sharing error past 100 %: the pair lost the load (shares meaningless)
    L0 = float(np.asarray(gains.attrs.get("L", 450e-6)))
    for i, l1 in enumerate(L1):
        if np.isclose(l1, L0):  # matched filters share exactly: nothing to draw on log axes
            continue
        for j, line in enumerate(Ll):
            ds = gains.isel({"L.1": i, "L_line": j})
            where = "one node" if line == 0 else style.quantity("L_line", float(line))
            kw = {"marker": "o", "ms": 3.5, "lw": 1.3, "color": f"C{i}",
                  "ls": "-" if line == 0 else "--",
                  "label": f"{style.quantity('L.1', float(l1))}, {where}"}
            share = np.clip(np.asarray(ds["sharing_error"].values, np.float64), floor,
                            ceiling)
            if lost_above is not None:
                share[np.asarray(ds["tracking_error"].values) > lost_above] = ceiling
            axes[0].plot(k_p, 100 * share, **kw)
            axes[1].plot(k_p, np.maximum(np.asarray(ds["circulating_current"].values),
                                         floor), **kw)
    small = float(np.min(np.abs(k_p[k_p != 0]))) if np.any(k_p != 0) else 1.0
    big = float(np.max(np.abs(k_p))) if np.any(k_p != 0) else 1.0
    decades = [10.0 ** e for e in range(math.ceil(math.log10(small) - 1e-9),
                                        math.floor(math.log10(big) + 1e-9) + 1)]
    ticks = sorted([-d for d in decades] + [0.0] + decades)
    for ax in axes[:2]:
        ax.set_xscale("symlog", linthresh=small)
        ax.set_xticks(ticks, [f"{t:g}" for t in ticks], rotation=90)
        ax.xaxis.set_minor_locator(NullLocator())
        ax.set_yscale("log")
        ax.axvline(0.0, color="0.5", ls=":", lw=1.0)
        ax.set_xlabel(style.label("k_p", "(rad/s)/W") + "; < 0: reversed")
    axes[0].set_ylabel("sharing error (%;\n100: the load lost)")
    axes[1].set_ylabel("circulating current,\nfundamental RMS (A)")
    Lv = np.asarray(lines["L_line"].values) * 1e3
    for c, k in enumerate(np.asarray(lines["k_p"].values)):
        ds = lines.isel(k_p=c)
        axes[2].plot(Lv, np.maximum(np.asarray(ds["circulating_current"].values).reshape(-1),
                                    floor), marker="o", ms=4, lw=1.4, color=f"C{c + 3}",
                     label=style.quantity("k_p", float(k)))
    if critical is not None:
        axes[2].axvline(critical * 1e3, color="k", ls=":", lw=1.0,
                        label=r"$-\mathrm{Im}\,Z_o/\omega$ (inductive above)")
    axes[2].set_yscale("log")
    axes[2].set_xlabel(style.label("L_line", "mH"))
    axes[2].set_ylabel("circulating current,\nfundamental RMS (A)")
    _parallel_panels(fig, axes, gains, "Two inverters with droop: gain (a, b), lines (c)")
    return fig, axes


def plot_grouped(ds, x: str, vars_=("tracking_error", "thd"), *, title=None, linear=()):
    """Grouped bars: each variable of ``vars_`` (a panel each, log scale; those in
    ``linear`` linear) per value of the dimension ``x``, one bar per combination of the
    other dimensions' values (their legend from :func:`hybrid_inverter.plot.style.quantity`;
    a dimension of words names its groups itself).  An infinite value (a recovery time
    that never came) is a hatched bar to the panel's top, said in the legend.  Returns
    ``(figure, axes)``."""
    others = [d for d in ds[vars_[0]].dims if d != x]
    combos = [{}]
    for d in others:
        combos = [{**c, d: v} for c in combos for v in np.asarray(ds[d].values)]
    xs = np.asarray(ds[x].values)
    fig, axes = _subplots(1, len(vars_), figsize=(7.16, 3.2), layout="constrained",
                          squeeze=False)
    width = 0.8 / max(1, len(combos))
    crowded = xs.size * len(vars_) > 8  # the tick labels slanted
    for ax, var in zip(axes[0], vars_, strict=True):
        infinite = []
        for i, c in enumerate(combos):
            sel = ds[var].sel(c) if c else ds[var]
            y = np.asarray(sel.transpose(x).values, np.float64)
            label = ", ".join(style.quantity(d, str(v) if isinstance(v, np.str_) else v)
                              for d, v in c.items())
            pos = np.arange(xs.size) + (i - (len(combos) - 1) / 2) * width
            ax.bar(pos, np.where(np.isposinf(y), np.nan, y), width, label=label,
                   color=f"C{i}")
            infinite += [(p, f"C{i}") for p in pos[np.isposinf(y)]]
        ax.set_yscale("linear" if var in linear else "log")
        if infinite:  # to the top of what the finite bars span
            top = ax.get_ylim()[1]
            for k, (p, color) in enumerate(infinite):
                ax.bar(p, top, width, color="none", edgecolor=color, hatch="//",
                       label="never within the band (inf)" if k == 0 else None)
            ax.set_ylim(top=top)
        ax.set_xticks(np.arange(xs.size))
        info = PARAMETERS.get(axis_parameter(x))  # a choice (a load type): its word alone
        ax.set_xticklabels([info.choices[int(v)] if info is not None and info.choices
                            else style.quantity(x, v) for v in xs],
                           rotation=30 if crowded else 0, ha="right" if crowded
                           else "center")
        ax.set_ylabel(_label(ds, var))
        if var not in linear:
            style.plain_log_ticks(ax.yaxis)
    style.legend_outside(fig, ncols=min(2, len(combos)))
    if title is None:
        title = sweep_title(ds, width_in=style.width() or style.WIDTHS["double"])
    if title:
        fig.suptitle(title)
    return fig, list(axes[0])
