"""What every figure shares: new figures without pyplot's state, saving through the output
manifest, titles from a trace's or a sweep's values, axis edges."""

from __future__ import annotations

import sys

import numpy as np

from ..model.params import PARAMETERS
from ..model.plant import LOAD_NAMES, load_named
from ..util.outputs import write_file
from . import style


def _subplots(nrows=1, ncols=1, **kw):
    """A new figure and its axes: pyplot's where pyplot is in use (a script's
    ``plt.show()``, Jupyter), else a bare Figure (no GUI backend: the command line saves
    files and starts a third of a second sooner).  Inside
    :func:`hybrid_inverter.plot.style.figure_style` the style's width (the height in the
    aspect ratio of ``figsize``) and its print settings."""
    kw["figsize"] = style.figsize(kw.get("figsize", (6.4, 4.8)))
    pyplot = sys.modules.get("matplotlib.pyplot")
    if pyplot is not None:
        return pyplot.subplots(nrows, ncols, **kw)
    from matplotlib.figure import Figure

    fig_kw = {k: kw.pop(k) for k in ("figsize", "layout") if k in kw}
    fig = Figure(**fig_kw)
    return fig, fig.subplots(nrows, ncols, **kw)



def _figure(**kw):
    """A new figure without axes (pyplot's where pyplot is in use, as :func:`_subplots`)."""
    pyplot = sys.modules.get("matplotlib.pyplot")
    if pyplot is not None:
        return pyplot.figure(**kw)
    from matplotlib.figure import Figure

    return Figure(**kw)



def save_figure(fig, path, what: str = "--out") -> None:
    """Save a figure (format from the suffix: .png, .svg or .pdf) and close it.

    Written atomically through :func:`hybrid_inverter.util.outputs.write_file`: an interrupted
    run never leaves a half-written figure, and a file the tool did not write is never
    replaced (OutputError).
    """

    try:
        write_file(path, lambda tmp: fig.savefig(tmp, dpi=150), what)
    finally:
        pyplot = sys.modules.get("matplotlib.pyplot")
        if pyplot is not None:  # a figure the caller made with pyplot
            pyplot.close(fig)



def _label(ds, name: str) -> str:
    """The label of a data set's variable or axis: its symbol (or words) and units in
    mathtext (:func:`hybrid_inverter.plot.style.label`: ``R`` -> ``$R$ ($\\Omega$)``)."""
    return style.label(name, ds[name].attrs.get("units", ""))



def _plain(value):
    """A parameter's value from a trace: a number or a word, or the sorted distinct values
    of a batch's per-system variable (one value: that value)."""
    v = np.asarray(value).reshape(-1)
    if v.dtype.kind in "fiub":
        u = np.unique(v.astype(float))
        return float(u[0]) if u.size == 1 else u.tolist()
    u = sorted({str(x) for x in v})
    return u[0] if len(u) == 1 else ", ".join(u)



def _circuit_names() -> set[str]:
    """What :func:`load_parts` names: the load type, the values any registered load type's
    circuit reads, the inverter count."""
    return {"load", "n_inverters", *(v for w in LOAD_NAMES for v in load_named(w).values)}


def load_parts(values, skip=()) -> list[str]:
    """Title parts naming the circuit: the load type, the values its equations read (its
    :attr:`~hybrid_inverter.model.plant.Load.values`, e.g. ``L_o`` of RL), and the number of
    inverters where more than one.  ``values``: name -> value (a load as its name or its
    index); a name missing takes its default; names in ``skip`` (a sweep's axes) are left
    to the axes."""
    parts = []
    load = values.get("load", PARAMETERS["load"].default)
    if "load" not in skip:
        word = load if isinstance(load, str) else LOAD_NAMES[int(load)]
        parts.append(style.quantity("load", word))
        sized = load_named(word).sizing is not None
        for name in load_named(word).values:
            value = values.get(name, PARAMETERS[name].default)
            if sized and value == 0 and PARAMETERS[name].minimum == 0:
                continue  # left to the load's sizing rule (the rectifier's R_s from S)
            if name not in skip:
                parts.append(style.quantity(name, _plain(value)))
    n = values.get("n_inverters", 1)
    if "n_inverters" not in skip and n is not None and float(n) > 1:
        parts.append(f"{int(float(n))} inverters")
    return parts


def _event_parts(events) -> list[str]:
    """Title parts for scheduled events (their JSON form: t, changes, controller)."""

    parts = []
    for ev in events:
        changes = ev.get("changes") or {}
        text = ", ".join(style.quantity(n, v) for n, v in changes.items())
        plant = any(getattr(PARAMETERS.get(n.split(".")[0]), "record", "") == "plant"
                    for n in changes)
        ctl = ev.get("controller")
        word = f"{ctl} controller" if ctl and (plant or not changes) else ""
        parts.append(f"at {style.quantity('t', float(ev['t']), 's')}: "
                     + "; ".join(x for x in (text, word) if x))
    return parts



def run_title(trace, what: str, names=("R", "V_m", "f", "f_s"), *, start=None,
              width_in=None) -> str:
    """The title of a run's figure: ``what``, then the run's values of ``names`` at the
    start, then the circuit (:func:`load_parts`: the load type, its values, the inverter
    count), then each scheduled event (the trace's ``events``):
    ``Fig. 3: $R$ = 50 $\\Omega$, $V_m$ = 177 V, ...``.

    The values come from ``start`` (name -> value at t = 0) where given, else from the
    trace: its first segment's values, its attributes, or a batch's per-system variables.
    The last two hold the values after the events, so a name an event changes is left
    out unless ``start`` or a segment gives it.
    """
    import json

    attrs = getattr(trace, "attrs", {})
    try:
        events = json.loads(attrs.get("events", "[]"))
    except (TypeError, ValueError):
        events = []
    try:
        first = json.loads(attrs.get("segments", "[]"))[0]
    except (TypeError, ValueError, IndexError, KeyError):
        first = {}
    first = {**first, **(start or {})}
    changed = {n for ev in events for n in (ev.get("changes") or {})}
    parts = []
    for n in names:
        if n in first and first[n] is not None:
            parts.append(style.quantity(n, _plain(first[n])))
        elif n in changed:
            continue
        elif n in attrs:
            parts.append(style.quantity(n, _plain(attrs[n])))
        elif n in getattr(trace, "data_vars", ()):
            parts.append(style.quantity(n, _plain(trace[n].values)))
    known = {**{n: attrs[n] for n in _circuit_names() if n in attrs},
             **{n: v for n, v in first.items() if v is not None}}
    if "load" in known:
        parts += load_parts(known, skip=changed)
    return style.title(what, *parts, *_event_parts(events), width_in=width_in)



def sweep_title(ds, what: str | None = None, names=None, *, width_in=None) -> str:
    """The title of a sweep's figure: ``what`` (default the spec's name), then its key
    parameters: the spec's fixed values (only ``names`` where given; R, V_m, f and f_s at
    their defaults where neither fixed nor an axis; an axis picked at one value, as
    ``plot --sel`` does, counts as fixed), then the circuit (:func:`load_parts`: the load
    type, its values, the inverter count, where not axes), then each event.  Without a
    stored spec, ``what`` alone (or '')."""
    import json


    try:
        spec = json.loads(ds.attrs["spec"])
    except (KeyError, TypeError, ValueError):
        return what or ""
    axes = {name for name, _ in spec.get("axes", [])}
    fixed = dict(spec.get("fixed") or {})
    for name in ds.coords:  # an axis picked at one value (plot --sel): named as if fixed
        if name in axes and ds[name].ndim == 0:
            fixed[name] = float(ds[name].values)
            axes.discard(name)
    for n in ("R", "V_m", "f_s"):
        if n not in axes and n not in fixed:
            fixed[n] = PARAMETERS[n].default
    if not {"omega", "f"} & (axes | set(fixed)):
        fixed["f"] = PARAMETERS["f"].default
    order = list(PARAMETERS)
    circuit = _circuit_names()
    keys = sorted((n for n in fixed if n not in circuit),
                  key=lambda n: order.index(n) if n in order else len(order))
    parts = [style.quantity(n, fixed[n]) for n in keys if names is None or n in names]
    parts += load_parts(fixed, skip=axes)
    return style.title(what or spec.get("name") or "sweep", *parts,
                       *_event_parts(spec.get("events") or []), width_in=width_in)



def _is_log(values) -> bool:
    """Whether an axis is drawn on a log scale: positive grid values in a geometric
    progression, or not evenly spaced over two decades or more (1, 3, 10, 30, 100; each
    value then gets its cell, bounded half-way in log between its neighbours), or over a
    decade and nearer geometric than arithmetic (2e4, 5e4, 1e5, 2e5, 5e5, 1e6)."""
    v = np.asarray(values, dtype=float)
    if v.size < 3 or np.any(v <= 0):
        return False
    r = v[1:] / v[:-1]
    d = np.diff(v)
    if np.allclose(d, d[0], rtol=1e-6):
        return False
    # over a decade or more and nearer a geometric progression than an arithmetic one
    # (5e4, 2e5, 1e6): the cells would be slivers on a linear axis
    spread = np.std(np.log(r)) / np.mean(np.log(r)) < np.std(d) / np.mean(d)
    return bool(np.allclose(r, r[0], rtol=1e-6) or v.max() / v.min() >= 100.0
                or (v.max() / v.min() >= 10.0 and spread))



def _edges(values, log: bool):
    v = np.asarray(values, dtype=float)
    if v.size == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1]) if log else np.array([v[0] - 0.5, v[0] + 0.5])
    if log:
        lv = np.log(v)
        mid = 0.5 * (lv[1:] + lv[:-1])
        return np.exp(np.concatenate([[2 * lv[0] - mid[0]], mid, [2 * lv[-1] - mid[-1]]]))
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])



def _panels(n: int, ncols: int, panel: tuple[float, float], extra: float = 0.6):
    """A constrained figure of ``n`` panels in at most ``ncols`` columns (fewer where the
    style's width is narrow: the panels stack), each ``panel`` (width, height) inches at
    the nominal size, ``extra`` inches of height for a title and a legend.  The panels
    share the style's width; their height stays ``panel``'s (grown in proportion beyond a
    page width).  Returns ``(figure, the n axes in reading order)``; grid cells left over
    are hidden."""
    ncols = style.columns(n, ncols)
    nrows = -(-n // ncols)
    w = style.width() or panel[0] * ncols
    size = (w, (panel[1] * nrows + extra) * style.panel_scale())
    fig, axes = _subplots(nrows, ncols, figsize=size, layout="constrained", squeeze=False)
    flat = list(axes.flat)
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]
