"""Figures of one run over time: convergence, scheduled runs, Fig. 4's load steps, droop,
parallel inverters' step. They draw what they are given (no physics here)."""

from __future__ import annotations

import numpy as np

from . import style
from .common import _figure, _subplots


def _period_envelope(t, err, period):
    """Max of ``err`` over consecutive windows of length ``period`` (display only)."""
    if period is None or not np.isfinite(period) or period <= 0 or t[-1] < period:
        return np.array([]), np.array([])
    idx = np.floor(t / period).astype(np.int64)
    n = int(idx[-1]) + 1
    env = np.full(n, -np.inf)
    np.maximum.at(env, idx, err)
    centers = (np.arange(n) + 1.0) * period
    keep = (centers <= t[-1] + 1e-12) & np.isfinite(env) & (env > 0)
    return centers[keep], env[keep]



def _min_max(t, y, bins: int = 2000):
    """At most ``2 bins`` points of ``(t, y)`` that draw the same line at screen resolution:
    each bin's smallest and largest value, in time order (display only; every peak stays)."""
    n = t.shape[0]
    if n <= 2 * bins:
        return t, y
    edges = np.linspace(0, n, bins + 1).astype(np.int64)
    spans = list(zip(edges[:-1], edges[1:], strict=True))
    i_lo = np.array([a + np.argmin(y[a:b]) for a, b in spans])
    i_hi = np.array([a + np.argmax(y[a:b]) for a, b in spans])
    first = i_lo <= i_hi
    idx = np.empty(2 * bins, np.int64)
    idx[0::2] = np.where(first, i_lo, i_hi)
    idx[1::2] = np.where(first, i_hi, i_lo)
    return t[idx], y[idx]



def _error_panel(ax, t, err, period, *, events=()):
    """|v_C - v_C,ref| over the whole run on a log scale: the trace's samples (minimum and
    maximum per pixel), their maximum over each reference period, each event marked (and
    numbered where there are several).  Returns the lines."""
    floor = np.finfo(float).tiny
    lines = ax.semilogy(*_min_max(t, np.maximum(err, floor)), color="C3", lw=0.5,
                        alpha=0.35, label="|error| (trace samples)")
    t_env, e_env = _period_envelope(t, err, period)
    if t_env.size:
        lines += ax.semilogy(t_env, e_env, color="C3", lw=1.4,
                             label="max over each reference period")
    for j, te in enumerate(events):
        lines.append(ax.axvline(te, color="k", ls="--", lw=0.9,
                                label="event" if j == 0 else None))
        if len(events) > 1:
            ax.annotate(str(j + 1), (te, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(2, -2), textcoords="offset points", va="top")
    ax.set_xlabel(style.label("t", "s"))
    ax.set_ylabel(r"$|v_C - v_{C,\mathrm{ref}}|$ (V)")
    ax.set_xlim(0, t[-1])
    positive = err[err > 0]
    if positive.size:
        ax.set_ylim(max(positive.min(), positive.max() * 1e-8), positive.max() * 2)
    ax.grid(True, which="major", alpha=0.3)
    style.plain_log_ticks(ax.yaxis)
    return lines



def _voltages(ax, t, v, v_ref, window):
    """v_C over its reference in ``window`` (a boolean mask of the trace's samples)."""
    lines = ax.plot(t[window], v_ref[window], color="0.55", lw=2.0,
                    label=r"$v_{C,\mathrm{ref}}$")
    lines += ax.plot(t[window], v[window], color="C0", lw=0.8, label=r"$v_C$")
    if window.any():
        ax.set_xlim(t[window][0], t[window][-1])
    ax.set_xlabel(style.label("t", "s"))
    return lines



def _trace_arrays(trace):
    t = np.asarray(trace["t"].values)
    omega = trace.attrs.get("omega")
    period = 2 * np.pi / omega if omega else None
    return t, np.asarray(trace["v_C"].values), np.asarray(trace["v_C_ref"].values), period



def inverter_powers(trace):
    """Each inverter's real power over the trace, per reference period: ``(t, [p_1, ...])``
    with ``t`` the periods' midpoints, or None for one inverter (or a trace without
    ``omega``).  Through lines the power each line delivers to the load (v_load i_line_j),
    on one node the power each bridge's inductor feeds the node (v_C i_Lj, whose
    capacitor part averages out over a period)."""
    omega = trace.attrs.get("omega")
    names = sorted((n for n in trace.data_vars if n.startswith("i_L.")),
                   key=lambda n: int(n.split(".")[1]))
    if not names or not omega:
        return None
    t = np.asarray(trace["t"].values, dtype=float)
    period = 2 * np.pi / float(omega)
    edges = np.arange(t[0], t[-1] - period + 1e-12, period)
    if edges.size < 1:
        return None
    lines = "i_line" in trace.data_vars
    voltage = np.asarray(trace["v_load" if lines else "v_C"].values, dtype=float)
    powers = []
    for name in ["i_line" if lines else "i_L"] + [
            n.replace("i_L", "i_line") if lines else n for n in names]:
        p = voltage * np.asarray(trace[name].values, dtype=float)
        energy = np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(t))])
        powers.append((np.interp(edges + period, t, energy) - np.interp(edges, t, energy))
                      / period)
    return edges + period / 2, powers


def _power_panel(ax, t, powers):
    lines = []
    for j, p in enumerate(powers):
        lines += ax.plot(t, p, lw=1.0, color=f"C{j}", label=f"inverter {j + 1}")
    ax.set_xlabel(style.label("t", "s"))
    ax.set_ylabel("real power (W)")
    ax.grid(True, alpha=0.3)
    return lines


def plot_convergence(trace, *, t_zoom=0.5, axes=None, events=(), title=None):
    """The paper's Fig. 3 layout from a single-system trace.

    Top: v_C and v_C,ref over [0, t_zoom]; then |v_C - v_C,ref| over the whole run on a
    log scale; for parallel inverters a third panel, each inverter's real power per
    reference period (:func:`inverter_powers`); one legend below them.

    Args:
        trace: an ``xarray.Dataset`` with ``t``, ``v_C``, ``v_C_ref``.
        t_zoom: end of the top panel's window (s), or its ``(start, end)``.
        axes: two matplotlib axes to draw into (three for parallel inverters' power);
            new ones in a new figure when None.
        events: times (s) of scheduled changes, marked in both panels.
        title: the figure's title (e.g. :func:`run_title`); none when None.

    Returns:
        ``(figure, axes, lines)``.
    """
    powers = inverter_powers(trace)
    if axes is None:
        n = 2 if powers is None else 3
        fig, axes = _subplots(n, 1, figsize=(7.16, 5.5 if n == 2 else 7.6),
                              layout="constrained")
    else:
        fig = axes[0].figure
    t, v, v_ref, period = _trace_arrays(trace)
    z0, z1 = (0.0, t_zoom) if np.isscalar(t_zoom) else t_zoom
    top, bottom = axes[0], axes[1]
    lines = _voltages(top, t, v, v_ref, (t >= z0) & (t <= min(z1, t[-1])))
    top.set_ylabel("voltage (V)")
    top.set_title("(a) capacitor voltage and its reference")
    for te in events:
        if z0 <= te <= z1:
            lines.append(top.axvline(te, color="k", ls="--", lw=0.9))
    lines += _error_panel(bottom, t, np.abs(v - v_ref), period, events=events)
    bottom.set_title("(b) absolute voltage tracking error")
    if powers is not None and len(axes) > 2:
        lines += _power_panel(axes[2], *powers)
        axes[2].set_title("(c) real power of each inverter, mean over each reference period")
    if title:
        fig.suptitle(title)
    style.legend_outside(fig)
    return fig, axes, lines



#: Zoom panels a scheduled run's figure draws (one per event); more events: one overview.
MAX_EVENT_ZOOMS = 4



def plot_schedule(trace, events, *, segments=None, title=None):
    """A scheduled run from its single-system trace: every event.

    Top: v_C and v_C,ref around each event (a panel per event, from two reference periods
    before it to six after; with more than :data:`MAX_EVENT_ZOOMS` events one panel over
    the whole run, its minimum and maximum per pixel); bottom: |v_C - v_C,ref| over the
    whole run, each event marked and numbered, and with ``segments``
    (:meth:`~hybrid_inverter.sim.simulate.SimulationResult.segment_table`) each segment's
    tracking error over its last period and, where its controller's model is not its
    plant, the offset that predicts.

    Returns:
        ``(figure, axes)`` (the zoom panels, then the error panel).
    """
    events = list(events)
    t, v, v_ref, period = _trace_arrays(trace)
    span = period or (t[-1] - t[0]) / 50
    zoomed = 0 < len(events) <= MAX_EVENT_ZOOMS
    n_zoom = len(events) if zoomed else 1
    ncols = style.columns(n_zoom, n_zoom)  # (stacked where the width is narrow)
    rows = -(-n_zoom // ncols)
    fig = _figure(figsize=style.figsize((7.16, 3.0 + 2.5 * rows)), layout="constrained")
    mosaic = [[f"z{r * ncols + c}" if r * ncols + c < n_zoom else "." for c in range(ncols)]
              for r in range(rows)] + [["error"] * ncols]
    panels = fig.subplot_mosaic(mosaic, height_ratios=[1] * rows + [max(1, rows)])
    zooms, bottom = [panels[f"z{i}"] for i in range(n_zoom)], panels["error"]
    for i, ax in enumerate(zooms):
        if zoomed:
            te = events[i]
            _voltages(ax, t, v, v_ref, (t >= te - 2 * span) & (t <= te + 6 * span))
            ax.axvline(te, color="k", ls="--", lw=0.9)
            ax.set_title(f"({chr(97 + i)}) event {i + 1}: {style.quantity('t', te, 's')}")
        else:
            ax.plot(*_min_max(t, v_ref), color="0.55", lw=1.2, label=r"$v_{C,\mathrm{ref}}$")
            ax.plot(*_min_max(t, v), color="C0", lw=0.6, label=r"$v_C$")
            for te in events:
                ax.axvline(te, color="k", ls="--", lw=0.9)
            ax.set_xlabel(style.label("t", "s"))
            ax.set_title(f"(a) the whole run, {len(events)} events")
    zooms[0].set_ylabel("voltage (V)")
    _error_panel(bottom, t, np.abs(v - v_ref), period, events=events)
    drawn = False
    for seg in segments or []:  # a controller model that is not the plant leaves an offset
        off = seg.get("predicted_offset")
        if off:
            bottom.hlines(off, seg["t_start"], seg["t_end"], colors="C2", linestyles=":",
                          lw=1.8, label=None if drawn else "predicted offset (model mismatch)")
            drawn = True
    first = True
    for seg in segments or []:
        e = seg.get("tracking_error")
        if e is not None and e > 0:
            bottom.plot([seg["t_end"]], [e], "D", color="k", ms=4,
                        label="segment's error (its last period)" if first else None)
            bottom.annotate(f"{e:.3g} V", (seg["t_end"], e), xytext=(-4, 5),
                            textcoords="offset points", ha="right")
            first = False
    bottom.set_title(f"({chr(97 + n_zoom)}) absolute voltage tracking error")
    fig.suptitle(title or f"scheduled run: {len(events)} event(s)")
    style.legend_outside(fig)
    return fig, zooms + [bottom]



def plot_fig4_load_step(trace, loads, *, t_event=1.0, title="", ax=None, R_before=50.0):
    """Fig. 4 (a)/(b): |v_C - v_C,ref| (max per reference period) for each load, log scale.
    With ``ax`` given the caller places the legend."""
    own = ax is None
    if own:
        _, ax = _subplots(figsize=(7.16, 3.9), layout="constrained")
    t = np.asarray(trace["t"].values)
    err = np.abs(np.asarray(trace["v_C"].values) - np.asarray(trace["v_C_ref"].values))
    period = 2 * np.pi / float(np.asarray(trace["omega"].values).reshape(-1)[0])
    artists = []
    for j, R in enumerate(loads):
        te, ee = _period_envelope(t, err[:, j], period)
        artists += ax.semilogy(te, ee, lw=1.5,
                               label=rf"$R$: {R_before:g} $\rightarrow$ {R:g} $\Omega$")
    artists.append(ax.axvline(t_event, color="k", ls="--", lw=0.9, label="load step"))
    ax.set_xlabel(style.label("t", "s"))
    ax.set_ylabel(r"max $|v_C - v_{C,\mathrm{ref}}|$ per period (V)")
    ax.set_xlim(0, t[-1])
    style.plain_log_ticks(ax.yaxis)
    ax.grid(True, which="major", alpha=0.3)
    if title:
        ax.set_title(title)
    if own:
        style.legend_outside(ax.figure)
    return ax.figure, ax, artists



def plot_droop(trace, *, t_event=None, t_zoom=None, omega_ss=None, V_m_ss=None, title=""):
    """The paper's Fig. 6 from a droop run's trace, plus what droop did to the reference.

    (a) v_C and v_C,ref over a zoom window (the amplitude settling after the setpoint
    step); (b) the whole run's tracking error, the maximum of |v_C - v_C,ref| in each
    reference period (120 periods of the waveform itself would be a solid band); (c) the
    reference amplitude droop commands and the measured amplitude of v_C (left axis), the
    reference frequency (right axis), with the closed-form operating point dotted.  One
    legend below the panels.

    Args:
        trace: a single-system droop trace (``t``, ``v_C``, ``v_C_ref``, ``V_m_ref``,
            ``v_C_amplitude``, ``omega_ref``).
        t_event: the setpoint step (s), marked; t_zoom: the top panel's (start, end).

    Returns:
        ``(figure, axes)``.
    """
    fig, axes = _subplots(3, 1, figsize=(7.16, 7.6), layout="constrained")
    t = np.asarray(trace["t"].values)
    v = np.asarray(trace["v_C"].values)
    v_ref = np.asarray(trace["v_C_ref"].values)
    if t_zoom is None:
        t0 = t_event if t_event is not None else 0.0
        t_zoom = (max(0.0, t0 - 0.03), min(t[-1], t0 + 0.12))
    z = (t >= t_zoom[0]) & (t <= t_zoom[1])
    top, mid, bot = axes
    top.plot(t[z], v_ref[z], color="0.55", lw=2.2, label=r"$v_{C,\mathrm{ref}}$")
    top.plot(t[z], v[z], color="C0", lw=0.8, label=r"$v_C$")
    top.set_ylabel("voltage (V)")
    top.set_xlim(t[z][0], t[z][-1])
    if V_m_ss is not None:
        for sign in (1, -1):
            top.axhline(sign * V_m_ss, color="k", ls=":", lw=0.8,
                        label=r"closed-form $\pm V_m$" if sign > 0 else None)
    top.set_title(r"(a) $v_C$ and $v_{C,\mathrm{ref}}$ around the setpoint step", loc="left")
    omega = np.asarray(trace["omega_ref"].values, dtype=float)
    t_env, e_env = _period_envelope(t, np.abs(v - v_ref), 2 * np.pi / np.nanmean(omega))
    mid.plot(t_env, e_env, color="C3", lw=1.4, marker=".", ms=3,
             label=r"max $|v_C - v_{C,\mathrm{ref}}|$ per period")
    mid.set_ylim(0, 1.15 * float(np.max(e_env)) if e_env.size else None)
    mid.set_ylabel("tracking error (V)")
    mid.set_xlim(t[0], t[-1])
    mid.grid(True, which="major", alpha=0.3)
    mid.set_title("(b) tracking error over the whole run: its maximum in each reference "
                  "period", loc="left")
    amp = np.asarray(trace["V_m_ref"].values)
    bot.plot(t, amp, color="C2", lw=3.0, alpha=0.6, label=r"$V_m$ set by droop")
    bot.plot(t, np.asarray(trace["v_C_amplitude"].values), color="C0", lw=0.8,
             label=r"amplitude of $v_C$")
    if V_m_ss is not None:
        bot.axhline(V_m_ss, color="C2", ls=":", lw=1.0, label=r"closed-form $V_m$")
    bot.set_ylabel("amplitude (V)")
    bot.set_xlim(t[0], t[-1])
    lo, hi = np.nanmin(amp), np.nanmax(amp)
    pad = max(1.0, 0.15 * (hi - lo))
    bot.set_ylim(lo - pad, hi + pad)
    right = bot.twinx()
    right.plot(t, omega, color="C3", lw=1.2, label=r"$\omega$ set by droop (right)")
    if omega_ss is not None:
        right.axhline(omega_ss, color="C3", ls=":", lw=1.0, label=r"closed-form $\omega$")
    right.set_ylabel(style.label("omega", "rad/s"))
    right.ticklabel_format(useOffset=False, axis="y")
    bot.set_title("(c) droop's reference: amplitude and frequency", loc="left")
    top.set_xlabel(style.label("t", "s"))
    bot.set_xlabel(style.label("t", "s"))
    mid.sharex(bot)  # (b) and (c): the whole run, one time axis
    mid.tick_params(labelbottom=False)
    if t_event is not None:
        for ax in axes:
            if ax is top and not (t_zoom[0] <= t_event <= t_zoom[1]):
                continue
            ax.axvline(t_event, color="k", ls="--", lw=0.9,
                       label="setpoint step" if ax is top else None)
    style.legend_outside(fig)
    if title:
        fig.suptitle(title)
    return fig, list(axes) + [right]



def plot_parallel_step(t, v, outputs, currents, *, t_event: float, period: float, title=""):
    """Two inverters taking up a load step: each inverter's output current (``outputs``:
    name -> samples) around the step (top) and each one's power per reference period, the
    mean of v_C i_L (``currents``: name -> samples), over the run (bottom).  One legend
    below the panels.  Returns ``(figure, axes)``."""
    fig, (top, bottom) = _subplots(2, 1, figsize=(7.16, 5.6), layout="constrained")
    t = np.asarray(t)
    v = np.asarray(v)
    near = (t > t_event - 2 * period) & (t < t_event + 3 * period)
    for q, (name, i_o) in enumerate(outputs.items()):
        top.plot(t[near], np.asarray(i_o)[near], lw=0.9, color=f"C{q}", label=name)
    k = np.floor(t / period).astype(int)
    n = int(k.max())
    for q, (name, i) in enumerate(currents.items()):
        p = np.bincount(k, weights=v * np.asarray(i), minlength=n + 1) / np.maximum(
            np.bincount(k, minlength=n + 1), 1)
        bottom.plot((np.arange(n) + 0.5) * period, p[:n], lw=1.4, color=f"C{q}", label=name)
    for ax in (top, bottom):
        ax.axvline(t_event, color="k", ls="--", lw=0.9, label="load step")
        ax.grid(True, alpha=0.3)
        ax.set_xlabel(style.label("t", "s"))
    top.set_ylabel(r"output current $i_L - C\,dv_C/dt$ (A)")
    bottom.set_ylabel("power per period (W)")
    style.legend_outside(fig)
    if title:
        fig.suptitle(title)
    return fig, (top, bottom)
