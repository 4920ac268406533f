"""The spectrum figure of a trace's window (:func:`hybrid_inverter.analysis.spectrum.spectrum`)."""

from __future__ import annotations

import numpy as np

from ..analysis.spectrum import Spectrum
from . import style
from .common import _subplots

__all__ = ["plot_spectrum"]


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
