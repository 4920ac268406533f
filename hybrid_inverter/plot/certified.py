"""The certified bound of the sampled law beside the simulated error: against f_s per
delay, and maps (the bound, its conservatism, where it exists and says something)."""

from __future__ import annotations

import numpy as np

from . import style
from .common import _label, _panels, sweep_title
from .maps import plot_variable

__all__ = ["plot_certified_rate", "plot_certified_map"]


def plot_certified_rate(ds, *, V_m=None, band=None, title=None):
    """A 2-D sweep over f_s and delay: ``certified_error_sampled`` (solid) and
    ``tracking_error`` (dashed) against f_s, one colour per delay, ``V_m`` (dotted)
    where given, and ``band`` (the quasi-sliding band's bound per f_s at delay 0, inf
    where it has none: :mod:`hybrid_inverter.analysis.band`) in black where given.
    Returns ``(figure, axes)``."""
    fig, (ax,) = _panels(1, 1, (5.2, 3.4))
    f_s = np.asarray(ds["f_s"].values)
    for k, d in enumerate(np.asarray(ds["delay"].values)):
        one = ds.isel(delay=k)
        ax.plot(f_s, np.asarray(one["certified_error_sampled"].values), color=f"C{k}",
                lw=1.2, marker=".", label=f"certified, $d$ = {d:g}")
        ax.plot(f_s, np.asarray(one["tracking_error"].values), color=f"C{k}", lw=1.0,
                ls="--", marker="x", ms=3, label=f"simulated, $d$ = {d:g}")
    if band is not None:
        b = np.asarray(band, np.float64)
        ax.plot(f_s, np.where(np.isfinite(b), b, np.nan), color="k", lw=1.2, marker="s",
                ms=3, label="band's bound, $d$ = 0")
    if V_m is not None:
        ax.axhline(float(V_m), color="0.4", ls=":", lw=1.0, label="$V_m$")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(_label(ds, "f_s"))
    ax.set_ylabel(_label(ds, "tracking_error"))
    ax.grid(True, alpha=0.3)
    style.legend_outside(fig)
    fig.suptitle(title or sweep_title(ds, "certified bound and simulated error",
                                      width_in=fig.get_figwidth()))
    return fig, (ax,)


def plot_certified_map(ds, *, title=None):
    """A 2-D sweep with ``certified_error_sampled``, ``conservatism`` (the bound over the
    simulated error), ``certified_region`` (coded) and ``tracked``: four maps, the region
    where a certificate says something beside the region that tracks; with ``band_error``
    and ``band_region`` (:mod:`hybrid_inverter.analysis.band`) two more.  Returns
    ``(figure, axes)``."""
    names = ("certified_error_sampled", "conservatism", "certified_region", "tracked")
    if "band_error" in ds:  # the quasi-sliding band's bound beside it, where computed
        names += ("band_error", "band_region")
    fig, axes = _panels(len(names), 2, (3.4, 2.5))
    for ax, name in zip(axes, names, strict=True):
        plot_variable(ds, name, ax=ax)
    fig.suptitle(title or sweep_title(ds, "the certified bound at f_s",
                                      width_in=fig.get_figwidth()))
    return fig, axes
