"""Figures. Functions draw what they are given (no physics here) and return their artists."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_convergence", "save_figure"]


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


def plot_convergence(trace, *, t_zoom: float = 0.5, axes=None):
    """The paper's Fig. 3 layout from a single-system trace.

    Top: v_C and v_C,ref over [0, t_zoom]; bottom: |v_C - v_C,ref| over the whole run on a
    log scale.

    Args:
        trace: an ``xarray.Dataset`` with ``t``, ``v_C``, ``v_C_ref``.
        t_zoom: end of the top panel's window (s).
        axes: two matplotlib axes to draw into; new ones in a new figure when None.

    Returns:
        ``(figure, axes, lines)``.
    """
    import matplotlib.pyplot as plt

    if axes is None:
        fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.5), layout="constrained")
    else:
        fig = axes[0].figure
    t = np.asarray(trace["t"].values)
    omega = trace.attrs.get("omega")
    period = 2 * np.pi / omega if omega else None
    v = np.asarray(trace["v_C"].values)
    v_ref = np.asarray(trace["v_C_ref"].values)
    zoom = t <= min(t_zoom, t[-1])
    top, bottom = axes
    lines = []
    lines += top.plot(t[zoom], v_ref[zoom], color="0.55", lw=2.2, label=r"$v_{C,\mathrm{ref}}$")
    lines += top.plot(t[zoom], v[zoom], color="C0", lw=0.9, label=r"$v_C$")
    top.set_xlabel("time t (s)")
    top.set_ylabel("voltage (V)")
    top.set_xlim(0, t[zoom][-1])
    top.legend(loc="upper right", ncols=2, frameon=False)
    top.set_title(r"capacitor voltage and its reference")
    err = np.abs(v - v_ref)
    floor = np.finfo(float).tiny
    lines += bottom.semilogy(t, np.maximum(err, floor), color="C3", lw=0.5, alpha=0.35,
                             label="|error| (trace samples)")
    t_env, e_env = _period_envelope(t, err, period)
    if t_env.size:
        lines += bottom.semilogy(t_env, e_env, color="C3", lw=1.6,
                                 label="max over each reference period")
        bottom.legend(loc="upper right", frameon=False)
    bottom.set_xlabel("time t (s)")
    bottom.set_ylabel(r"$|v_C - v_{C,\mathrm{ref}}|$ (V)")
    bottom.set_xlim(0, t[-1])
    positive = err[err > 0]
    if positive.size:
        bottom.set_ylim(max(positive.min(), positive.max() * 1e-8), positive.max() * 2)
    bottom.grid(True, which="major", alpha=0.3)
    bottom.set_title("absolute voltage tracking error")
    return fig, axes, lines


def save_figure(fig, path) -> None:
    """Save a figure (format from the suffix: .png, .svg or .pdf) and close it."""
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=150)
    plt.close(fig)
