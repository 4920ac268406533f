"""The spectrum figure of a trace's window (:func:`hybrid_inverter.analysis.spectrum.spectrum`),
and the power-quality figure (:func:`hybrid_inverter.analysis.pq.report`)."""

from __future__ import annotations

import numpy as np

from ..analysis import pq
from ..analysis.spectrum import Spectrum
from . import style
from .common import _subplots

__all__ = ["plot_spectrum", "plot_pq"]


def plot_spectrum(s: Spectrum, *, title: str | None = None):
    """The window's amplitude spectrum (log scale) with the harmonics marked, and the
    harmonics 2 .. H in percent of the fundamental, the legend below.  Returns
    ``(figure, axes)``."""
    fig, (a, b) = _subplots(2, 1, figsize=(7.16, 5.6), layout="constrained")
    floor = max(1e-6 * s.amplitude[0], 1e-12)
    pos = s.freq > 0  # a log frequency axis: the harmonics and the ripple both show
    a.loglog(s.freq[pos], np.maximum(s.fft_amplitude[pos], floor), color="0.35", lw=0.7,
             label="FFT of the window")
    a.loglog(s.harmonics * s.f, np.maximum(s.amplitude, floor), "o", ms=3.5, color="C0",
             label="harmonics (least squares)")
    a.set_xlabel(style.label("f", "Hz"))
    a.set_ylabel(r"amplitude of $v_C$ (V)")
    a.set_xlim(0.5 * s.f, s.freq[-1])
    a.grid(True, alpha=0.3)
    if s.harmonics.size > 1:
        pct = 100 * s.amplitude[1:] / s.amplitude[0]
        b.bar(s.harmonics[1:], pct, color="C0", width=0.7)
    b.set_xlabel(f"harmonic of {style.quantity('f', s.f)}")
    b.set_ylabel("% of the fundamental")
    b.grid(True, axis="y", alpha=0.3)
    fig.suptitle(title or style.title(
        "Spectrum of $v_C$", f"the last {s.periods} periods of {style.quantity('f', s.f)}",
        f"THD {100 * s.thd:.3g} % (harmonics 2 to {s.harmonics[-1]})",
        f"THD$_F$ {100 * s.thd_f:.3g} %", width_in=fig.get_figwidth()))
    style.legend_outside(fig)
    return fig, (a, b)


def plot_pq(trace, report, *, title: str | None = None):
    """The power-quality figure of a trace (:func:`hybrid_inverter.analysis.pq.report`):
    (a) the last two periods of v_C, its reference and the output current; (b) v_C's
    harmonics 2 .. 15 in percent of the fundamental with the IEC 61000-2-2 levels; (c) the
    error envelope |v_C - v_C,ref| over the run, the recovery band and the events.
    Returns ``(figure, axes)``."""
    fig, axes = _subplots(3, 1, figsize=(7.16, 8.0), layout="constrained")
    a, b, c = axes
    t = np.asarray(trace["t"].values, np.float64)
    v = np.asarray(trace["v_C"].values, np.float64)
    ref = np.asarray(trace["v_C_ref"].values, np.float64)
    last = t >= t[-1] - 2.0 / report.f
    a.plot(1e3 * t[last], v[last], color="C0", lw=1.0, label=r"$v_C$")
    a.plot(1e3 * t[last], ref[last], color="0.3", lw=0.8, ls="--", label=r"$v_{C,\mathrm{ref}}$")
    a.set_xlabel(style.label("t", "ms"))
    a.set_ylabel(r"$v_C$ (V)")
    if "i_out" in trace:
        a2 = a.twinx()
        a2.plot(1e3 * t[last], np.asarray(trace["i_out"].values)[last], color="C3", lw=0.8,
                label="output current")
        a2.set_ylabel("output current (A)")
    s = report.voltage
    H = min(15, int(s.harmonics[-1]))
    h = np.arange(2, H + 1)
    pct = [100 * pq.ratio(s, int(k)) for k in h]
    b.bar(h, pct, color="C0", width=0.7, label=r"$v_C$ harmonics")
    lim = [(k, 100 * lv) for k, lv in pq.LEVELS.items() if k <= H]
    if lim:
        b.scatter([k for k, _ in lim], [x for _, x in lim], marker="_", s=300, color="C3",
                  lw=2, label="IEC 61000-2-2 level", zorder=3)
    b.set_yscale("log")
    b.set_xticks(h)
    b.set_xlabel(f"harmonic of {style.quantity('f', report.f)}")
    b.set_ylabel("% of the fundamental")
    from scipy.ndimage import maximum_filter1d

    dt = float(np.median(np.diff(t)))
    e = maximum_filter1d(np.abs(v - ref), size=max(1, int(round(1.0 / (report.f * dt)))))
    c.semilogy(t, np.maximum(e, 1e-6 * report.V_m), color="0.3", lw=0.8,
               label=r"$|v_C - v_{C,\mathrm{ref}}|$, max over a period")
    band = report.transients[0].band_pct / 100 if report.transients else pq.BAND
    c.axhline(band * report.V_m, color="C2", ls="--", lw=0.8, label="recovery band")
    for k, tr in enumerate(report.transients):
        c.axvline(tr.t, color="k", ls=":", lw=1.0, label="event" if k == 0 else None)
    c.set_xlabel(style.label("t", "s"))
    c.set_ylabel("error (V)")
    style.plain_log_ticks(c.yaxis)
    style.plain_log_ticks(b.yaxis)
    verdict = "meets" if report.meets_iec_61000_2_2 else "does NOT meet"
    fig.suptitle(title or style.title(
        "Power quality", f"THD {100 * s.thd:.3g} %", f"{verdict} IEC 61000-2-2",
        *([f"current crest factor {pq.crest_factor(report.current):.3g}"]
          if report.current is not None else []), width_in=fig.get_figwidth()))
    style.legend_outside(fig)
    return fig, axes
