"""Power quality of a run, as the standards define it: the harmonics of v_C against the
IEC 61000-2-2 compatibility levels, the load current's crest factor and THD, and the
transient after each load step.

Harmonics (IEC 61000-4-7's window: 10 periods at 50 Hz, 12 at 60 Hz, 200 ms; or as many
whole periods as the trace holds): :func:`hybrid_inverter.analysis.spectrum.spectrum`'s
least-squares fit over the last whole periods, of v_C and of the output current ``i_out``,
to the 40th harmonic (fewer where the trace's rate cannot resolve them: its notes say so).
THD = sqrt(sum_{h=2}^{40} V_h^2) / V_1, IEC 61000-2-2's definition (the switching ripple
above the 40th is left out, as the standard does; the run's ``thd`` metric counts all the
fit leaves, ripple included, and is the larger).

Compatibility levels for low-voltage networks (IEC 61000-2-2, DESIGN.md 5.8): THD 8 %, odd
harmonics h3 5 %, h5 6 %, h7 5 %, h9 1.5 %, h11 3.5 %, h13 3 % of the fundamental.

Load steps (a scheduled run's events): the peak deviation max |v_C - v_C,ref| after the
event, as a percentage of V_m, and the recovery time: from the event until |v_C - v_C,ref|
last leaves a band (default 2 % of V_m) before the next event or the end (inf: it never
settles in the band).  The levels and the band are :mod:`hybrid_inverter.core.metrics`'s,
whose loop metrics ``iec_ratio``, ``h3`` .. ``h13``, ``current_thd``,
``current_crest_factor``, ``peak_deviation`` and ``recovery_time`` measure the same in a
run (over its last reference period, or each segment) without a trace.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.metrics import BAND, LEVELS, THD_LEVEL
from ..model.params import PARAMETERS
from .spectrum import Spectrum, SpectrumError, spectrum, value

__all__ = ["LEVELS", "THD_LEVEL", "MAX_ORDER", "BAND", "Transient", "Report", "ratio",
           "crest_factor", "transients", "report", "PQError"]

#: The highest harmonic order in THD (IEC 61000-2-2, 61000-4-7).
MAX_ORDER = 40


class PQError(ValueError):
    """A trace the report cannot be made of (one line naming what is missing)."""


@dataclass(frozen=True)
class Transient:
    """One load step: its time, the peak deviation (V and % of V_m), the recovery time."""

    t: float
    changes: dict[str, Any]
    peak_deviation: float
    peak_deviation_pct: float
    recovery_time: float
    band_pct: float


@dataclass
class Report:
    """The power-quality report of one trace (see the module's docstring)."""

    voltage: Spectrum
    current: Spectrum | None
    transients: list[Transient] = field(default_factory=list)
    f: float = math.nan
    V_m: float = math.nan

    @property
    def checks(self) -> list[dict[str, Any]]:
        """Each IEC 61000-2-2 level against the voltage: name, value, limit, holds."""
        out = [{"name": "THD", "value": self.voltage.thd, "limit": THD_LEVEL,
                "holds": bool(self.voltage.thd <= THD_LEVEL)}]
        for h, level in LEVELS.items():
            value = ratio(self.voltage, h)
            out.append({"name": f"h{h}", "value": value, "limit": level,
                        "holds": bool(np.isfinite(value) and value <= level)})
        return out

    @property
    def meets_iec_61000_2_2(self) -> bool:
        """Whether every level holds (a harmonic the trace cannot resolve does not)."""
        return all(c["holds"] for c in self.checks)

    def as_dict(self) -> dict[str, Any]:
        v, i = self.voltage, self.current
        out: dict[str, Any] = {
            "f": self.f, "V_m": self.V_m, "window_s": [v.t0, v.t1], "periods": v.periods,
            "voltage": {"V1": float(v.amplitude[0]), "thd": v.thd, "rms": v.rms,
                        "crest_factor": crest_factor(v),
                        "harmonics": {f"h{h}": ratio(v, h) for h in v.harmonics[1:]}},
            "checks": self.checks, "meets_iec_61000_2_2": self.meets_iec_61000_2_2,
            "transients": [t.__dict__ for t in self.transients],
            "notes": list(v.notes),
        }
        if i is not None:
            out["current"] = {"I1": float(i.amplitude[0]), "thd": i.thd, "rms": i.rms,
                              "peak": i.peak, "crest_factor": crest_factor(i),
                              "harmonics": {f"h{h}": ratio(i, h) for h in i.harmonics[1:]}}
        return out


def ratio(s: Spectrum, h: int) -> float:
    """V_h / V_1 of a spectrum (NaN for an order it does not resolve)."""
    return float(s.amplitude[h - 1] / s.amplitude[0]) if h <= s.harmonics[-1] else math.nan


def crest_factor(s: Spectrum) -> float:
    """Peak over RMS over the spectrum's window (sqrt 2 for a sine)."""
    return s.peak / s.rms if s.rms > 0 else math.nan


def transients(t, error, events, V_m: float, *, band: float = BAND) -> list[Transient]:
    """Each event's transient from the error ``v_C - v_C,ref`` at times ``t``: its peak
    deviation after the event and the time until the error last leaves ``band`` x V_m
    before the next event (or the end)."""
    t = np.asarray(t, np.float64)
    e = np.abs(np.asarray(error, np.float64))
    out = []
    times = [float(ev["t"]) for ev in events] + [math.inf]
    for ev, t_next in zip(events, times[1:], strict=False):
        t0 = float(ev["t"])
        here = (t >= t0) & (t < t_next)
        if not np.any(here):
            continue
        te, ee = t[here], e[here]
        peak = float(np.max(ee))
        outside = np.nonzero(ee > band * V_m)[0]
        if outside.size == 0:
            rec = 0.0
        elif outside[-1] == ee.size - 1:
            rec = math.inf  # still outside the band at the segment's end
        else:
            rec = float(te[outside[-1] + 1] - t0)
        changes = {k: (PARAMETERS[k].choices[int(x)] if k in PARAMETERS
                       and PARAMETERS[k].choices is not None else x)
                   for k, x in (ev.get("changes") or {}).items()}
        out.append(Transient(t=t0, changes=changes,
                             peak_deviation=peak, peak_deviation_pct=100.0 * peak / V_m,
                             recovery_time=rec, band_pct=100.0 * band))
    return out


def report(trace, *, periods: int | None = None, band: float = BAND) -> Report:
    """The power-quality report of a trace (:func:`hybrid_inverter.sim.simulate.simulate` with
    ``save_every``, or a trace file): one system's ``t``, ``v_C``, ``v_C_ref`` and, where
    recorded, the output current ``i_out``; the frequency, ``V_m`` and the events from
    its attributes.  ``periods``: the window (default 200 ms, or the whole periods the
    trace holds).  Raises PQError for a trace it cannot use (one line)."""
    for name in ("v_C", "v_C_ref"):
        if name not in trace:
            raise PQError(f"the trace has no {name}: a trace of hybrid-inverter simulate is "
                          "needed")
    if "system" in trace.dims:
        raise PQError("the trace holds several systems: select one (trace.isel(system=i))")
    V_m, omega = value(trace, "V_m"), value(trace, "omega")
    if V_m is None or omega is None:
        raise PQError("the trace has no V_m and omega attributes (a trace of "
                      "hybrid-inverter simulate has them)")
    f = omega / (2 * math.pi)
    t = np.asarray(trace["t"].values, np.float64)
    dt = float(np.median(np.diff(t))) if t.size > 1 else math.nan
    held = int(math.floor((t[-1] - t[0] + dt) * f + 1e-9)) if np.isfinite(dt) else 0
    if held < 1:
        raise PQError("the trace holds no whole period of the reference")
    n = held if periods is None else periods
    n = min(n, max(1, int(round(0.2 * f)))) if periods is None else n
    try:
        voltage = spectrum(trace, periods=int(n), harmonics=MAX_ORDER)
        current = (spectrum(trace, periods=int(n), harmonics=MAX_ORDER, signal="i_out")
                   if "i_out" in trace and np.all(np.isfinite(trace["i_out"].values))
                   else None)
    except SpectrumError as exc:
        raise PQError(str(exc)) from None
    events = json.loads(trace.attrs.get("events", "[]") or "[]")
    err = np.asarray(trace["v_C"].values) - np.asarray(trace["v_C_ref"].values)
    return Report(voltage=voltage, current=current,
                  transients=transients(t, err, events, V_m, band=band), f=f, V_m=V_m)
