"""The spectrum of a run's v_C: harmonics over its last reference periods, THD, a figure.

The window is the last ``periods`` reference periods of a trace (its final omega: under
droop, the droop's), m = round(periods T / dt) samples as the metrics' windows are, its
first sample weighted so that the window spans exactly ``periods`` periods
(:func:`hybrid_inverter.core.metrics.first_weight`).  The harmonics k f (amplitude, phase) are
a weighted least-squares fit of v_C on DC and cos / sin of k omega t, k = 1 .. H, over
the window: no leakage whatever the window's length.  THD is over harmonics 2 .. H;
THD_F is what a fit of DC and the fundamental alone leaves, over the fundamental's RMS,
the ``thd`` metric's definition (the two agree on a trace of every sample, one period).
The figure's amplitude spectrum is the window's FFT.  What lies above half the trace's
sampling rate (the switching ripple, in the default 10 kHz trace) aliases: record every
sample (``--save-every 1``) for the whole spectrum; :attr:`Spectrum.notes` says so.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.metrics import first_weight
from ..util.text import printable

__all__ = ["Spectrum", "SpectrumError", "read_trace", "spectrum", "value"]


class SpectrumError(ValueError):
    """A trace that cannot give a spectrum (one line)."""


@dataclass(frozen=True)
class Spectrum:
    """Harmonics 1 .. H of v_C over a window of whole reference periods."""

    f: float  # the fundamental (Hz)
    periods: int
    t0: float  # the window [t0, t1] (s)
    t1: float
    harmonics: np.ndarray  # (H,): 1 .. H
    amplitude: np.ndarray  # (H,) V, peak
    phase: np.ndarray  # (H,) degrees, of sin (k omega t + phase)
    dc: float
    rms: float  # of v_C over the window
    thd: float  # sqrt(sum_{k >= 2} A_k^2) / A_1, harmonics 2 .. H
    #: the RMS of what a least-squares fit of DC and the fundamental leaves (harmonics,
    #: ripple) over the fundamental's RMS: the thd metric's definition
    thd_f: float
    freq: np.ndarray  # the window's FFT: frequencies (Hz)
    fft_amplitude: np.ndarray  # and peak amplitudes (V)
    sample_rate: float  # of the trace (Hz)
    notes: tuple[str, ...] = ()  # what the trace's rate cannot resolve
    peak: float = float("nan")  # max |signal| over the window (a crest factor's)

    def table(self) -> list[dict]:
        """One row per harmonic (JSON-ready)."""
        a1 = self.amplitude[0]
        return [{"harmonic": int(k), "f_Hz": float(k * self.f), "amplitude_V": float(a),
                 "phase_deg": float(ph), "percent_of_fundamental": float(100 * a / a1)
                 if a1 > 0 else None}
                for k, a, ph in zip(self.harmonics, self.amplitude, self.phase, strict=True)]


def read_trace(path: str | os.PathLike):
    """A trace written by ``simulate --out`` (.nc or .csv) as an ``xarray.Dataset`` of one
    system.  Raises SpectrumError (one line)."""
    import json

    import xarray as xr

    path = Path(path)
    shown = printable(path)
    if not path.exists():
        raise SpectrumError(f"{shown}: no such trace file (write one with simulate --out)")
    if not path.is_file():
        what = "a folder" if path.is_dir() else "not a regular file (a device, a pipe)"
        raise SpectrumError(f"{shown}: is {what}, not a trace file (write one with "
                            "simulate --out)")
    suffix = path.suffix.lower()
    try:
        if suffix == ".nc":
            ds = xr.load_dataset(path, engine="h5netcdf")
        elif suffix == ".csv":
            attrs, skip = {}, 0
            with open(path, encoding="utf-8") as fh:
                for line in fh:
                    if not line.startswith("#"):
                        break
                    skip += 1
                    key, sep, value = line[2:].partition(" = ")
                    if sep:
                        attrs[key.strip()] = json.loads(value)
            table = np.genfromtxt(path, delimiter=",", skip_header=skip, names=True)
            data = {n: ("t", np.atleast_1d(table[n])) for n in table.dtype.names if n != "t"}
            ds = xr.Dataset(data, coords={"t": np.atleast_1d(table["t"])}, attrs=attrs)
        else:
            raise SpectrumError(f"{shown}: a trace is .nc or .csv, not "
                                f"{printable(repr(suffix or 'nothing'), 20)}")
    except SpectrumError:
        raise
    except Exception as exc:  # noqa: BLE001 - a damaged or foreign file
        raise SpectrumError(f"{shown}: cannot be read as a trace ({printable(exc, 80)})") from None
    if "v_C" not in ds or "t" not in ds.coords:
        raise SpectrumError(f"{shown}: not a trace of hybrid-inverter (no t and v_C)")
    if "system" in ds.dims:
        raise SpectrumError(f"{shown}: a batch trace: give the trace of one system")
    return ds


def _fundamental(ds) -> float:
    """The reference's final frequency (Hz): the droop's last omega_ref, else omega."""
    if "omega_ref" in ds:
        return float(np.asarray(ds["omega_ref"].values)[-1]) / (2 * np.pi)
    omega = value(ds, "omega")
    if omega is None:
        raise SpectrumError("the trace has no reference frequency (attribute omega)")
    return omega / (2 * np.pi)


def value(ds, name: str) -> float | None:
    """A run's parameter from its trace: an attribute (one run), or a 0-d variable (one
    system picked from a batch's trace, ``trace.isel(system=i)``); None if absent."""
    if name in ds.attrs:
        return float(ds.attrs[name])
    if name in ds and np.ndim(ds[name].values) == 0:
        return float(ds[name].values)
    return None


def spectrum(ds, *, periods: int = 4, harmonics: int = 40, signal: str = "v_C") -> Spectrum:
    """The spectrum of v_C (or another of the trace's ``signal``, the output current
    ``i_out``) over the trace's last ``periods`` reference periods."""
    if not (isinstance(periods, int) and periods >= 1):
        raise SpectrumError(f"--periods {periods}: must be an integer >= 1")
    if not (isinstance(harmonics, int) and harmonics >= 1):
        raise SpectrumError(f"--harmonics {harmonics}: must be an integer >= 1")
    if signal not in ds:
        raise SpectrumError(f"the trace has no {printable(signal, 40)}")
    t = np.asarray(ds["t"].values, np.float64)
    v = np.asarray(ds[signal].values, np.float64)
    f = _fundamental(ds)
    if t.size < 4 or not np.all(np.isfinite(v)):
        raise SpectrumError("the trace is too short or not finite")
    dt = float(np.median(np.diff(t)))
    t1 = float(t[-1])
    m = int(round(periods / f / dt))  # the window: the last m samples (as the metrics')
    if m > t.size:
        raise SpectrumError(f"--periods {periods}: the trace covers "
                            f"{(t1 - t[0] + dt) * f:.2f} reference periods")
    tw, vw = t[-m:], v[-m:]
    # the first sample weighted so that the window spans exactly `periods` periods, as the
    # thd metric's (hybrid_inverter.core.metrics.first_weight): no leakage floor
    w = np.ones(m)
    w[0] = first_weight(m, periods / (f * dt))
    sw = np.sqrt(w)
    nyquist = 0.5 / dt
    H_max = int(np.floor(nyquist / f - 1e-9))
    H = int(min(harmonics, H_max))
    if H < 1:
        raise SpectrumError(f"the trace's rate {1 / dt:g} Hz is below twice the "
                            f"fundamental {f:g} Hz")
    notes = []
    if harmonics > H:
        notes.append(f"the trace's rate {1 / dt:g} Hz resolves harmonics up to {H} "
                     f"(below its Nyquist frequency {nyquist:g} Hz), not the {harmonics} "
                     "asked")
    f_s = value(ds, "f_s")
    if f_s is not None and dt * f_s > 1.0 + 1e-6:
        notes.append(f"the trace keeps one sample in {dt * f_s:.4g} of the run at "
                     f"{f_s:g} Hz: what lies above {nyquist:g} Hz (the switching ripple) "
                     "aliases into the table and THD_F; record every sample (simulate "
                     "--save-every 1) for the run's thd metric")
    omega = 2 * np.pi * f

    def lstsq(cols):
        basis = np.stack(cols, axis=1)
        coef, *_ = np.linalg.lstsq(basis * sw[:, None], vw * sw, rcond=None)
        return coef, vw - basis @ coef

    k = np.arange(1, H + 1)
    basis = [np.ones_like(tw)]
    for j in k:
        basis += [np.sin(j * omega * tw), np.cos(j * omega * tw)]
    coef, _ = lstsq(basis)
    a, b = coef[1::2], coef[2::2]  # v = dc + sum a_k sin + b_k cos
    amp = np.hypot(a, b)
    phase = np.degrees(np.arctan2(b, a))
    W = float(w.sum())
    rms = float(np.sqrt(np.sum(w * vw ** 2) / W))
    a1 = amp[0]
    thd = float(np.sqrt(np.sum(amp[1:] ** 2)) / a1) if a1 > 0 else np.nan
    # THD_F: what a fit of DC and the fundamental alone leaves, the metric's definition
    fund, residual = lstsq(basis[:3])
    v1 = float(np.hypot(fund[1], fund[2]))
    thd_f = (float(np.sqrt(np.sum(w * residual ** 2) / W) / (v1 / np.sqrt(2)))
             if v1 > 0 else np.nan)
    spec = np.fft.rfft(vw) / vw.size
    fft_amp = np.abs(spec) * 2
    fft_amp[0] /= 2
    freq = np.fft.rfftfreq(vw.size, dt)
    return Spectrum(f=f, periods=periods, t0=float(tw[0]), t1=t1, harmonics=k,
                    amplitude=amp, phase=phase, dc=float(coef[0]), rms=rms, thd=thd,
                    thd_f=thd_f, freq=freq, fft_amplitude=fft_amp, sample_rate=1 / dt,
                    notes=tuple(notes), peak=float(np.max(np.abs(vw))))
