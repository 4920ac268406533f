"""``hybrid-inverter spectrum``: the harmonics of a trace's v_C, its THD, a figure; and
``hybrid-inverter pq``: the power-quality report of a trace against IEC 61000-2-2."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from ..analysis import pq
from ..analysis.spectrum import SpectrumError, read_trace, spectrum
from ..plot import plot_pq, plot_spectrum, save_figure
from ..util import jsonio, outputs
from ..util.text import printable
from ._common import FIGURE_SUFFIXES, PROG, UsageError

HELP = f"""\
The spectrum of v_C over the last reference periods of a trace written by
'simulate --out' (.nc or .csv): the harmonic table (amplitude, phase, percent of the
fundamental), DC, THD over the harmonics, THD_F (everything but DC and the fundamental:
the switching ripple too; the thd metric's definition) and a figure. The fundamental is
the reference's final frequency (under droop, the droop's). Ripple above half the trace's
rate aliases (a note says so): record every sample for the whole spectrum (simulate
--save-every 1).

examples:
  {PROG} simulate --set t_end=0.2 --save-every 1 --out run.nc --no-figure
  {PROG} spectrum run.nc                       # table and run.spectrum.png
  {PROG} spectrum run.nc --periods 8 --harmonics 20 --json --out spectrum.svg
"""


def register(sub) -> None:
    p = sub.add_parser("spectrum", help="harmonics, THD and a figure of a trace's v_C",
                       description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("trace", metavar="TRACE", help="a trace file (.nc or .csv) of one run")
    p.add_argument("--periods", type=int, default=4, metavar="N",
                   help="the window: the last N reference periods (default 4)")
    p.add_argument("--harmonics", type=int, default=40, metavar="H",
                   help="harmonics in the table and the THD (default 40, at most the "
                        "trace's Nyquist rate allows)")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="the figure (.png, .svg, .pdf; default TRACE's name + .spectrum.png)")
    p.add_argument("--no-figure", action="store_true", help="print the table only")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_cmd_spectrum)

    q = sub.add_parser("pq", help="power quality of a trace: v_C's harmonics against IEC "
                       "61000-2-2, the load current's crest factor, load-step transients",
                       description=PQ_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    q.add_argument("trace", metavar="TRACE", help="a trace file (.nc or .csv) of one run")
    q.add_argument("--periods", type=int, default=None, metavar="N",
                   help="the window: the last N reference periods (default IEC 61000-4-7's "
                        "200 ms, 12 periods at 60 Hz, or what the trace holds)")
    q.add_argument("--band", type=float, default=pq.BAND, metavar="FRACTION",
                   help=f"a load step's recovery band, a fraction of V_m (default {pq.BAND:g})")
    q.add_argument("--out", default=None, metavar="FILE",
                   help="the figure (.png, .svg, .pdf; default TRACE's name + .pq.png)")
    q.add_argument("--no-figure", action="store_true", help="print the report only")
    q.add_argument("--json", action="store_true", help="print the report as JSON")
    q.set_defaults(func=_cmd_pq)


PQ_HELP = f"""\
The power quality of one run's trace (written by 'simulate --out', best with every sample:
--save-every 1): v_C's THD and odd harmonics h3..h13 against the IEC 61000-2-2
compatibility levels (THD 8 %, h3 5 %, h5 6 %, h7 5 %, h9 1.5 %, h11 3.5 %, h13 3 %) over
IEC 61000-4-7's 200 ms window, the output current's crest factor and THD, and for each event
of a scheduled run the peak deviation of v_C from its reference (percent of V_m) and the
recovery time into a band (2 % of V_m). Exit status 1 where a level is not met.

examples:
  {PROG} simulate --set load=rectifier --set t_end=0.5 --save-every 1 --out r.nc --no-figure
  {PROG} pq r.nc                                # report and r.pq.png
  {PROG} pq r.nc --json --no-figure
"""


def _cmd_pq(args) -> int:
    trace = Path(args.trace)
    if args.periods is not None and args.periods < 1:
        raise UsageError(f"--periods {args.periods}: must be an integer >= 1")
    if not 0 < args.band < 1:
        raise UsageError(f"--band {args.band:g}: must be a fraction of V_m in (0, 1)")
    out = _figure_path(args, trace, ".pq.png")
    ds = read_trace(trace)
    try:
        rep = pq.report(ds, periods=args.periods, band=args.band)
    except (pq.PQError, SpectrumError) as exc:
        raise UsageError(f"{printable(trace)}: {exc}") from None
    if out is not None:
        import matplotlib

        matplotlib.use("Agg")
        fig, _ = plot_pq(ds, rep)
        save_figure(fig, out)
    d = rep.as_dict()
    if args.json:
        print(jsonio.dumps({**d, "figure": None if out is None else str(out)}, indent=2))
        return 0 if rep.meets_iec_61000_2_2 else 1
    v = rep.voltage
    print(f"{printable(trace)}: power quality over t = {v.t0:.6g} .. {v.t1:.6g} s "
          f"({v.periods} periods of {rep.f:g} Hz)")
    print(f"  v_C: fundamental {v.amplitude[0]:.5g} V, THD {100 * v.thd:.4g} % (to the "
          f"{v.harmonics[-1]}th), crest factor {pq.crest_factor(v):.4g}")
    print("  IEC 61000-2-2     value      level")
    for c in d["checks"]:
        print(f"  {c['name']:<8} {100 * c['value']:>13.4g} % {100 * c['limit']:>8.3g} %  "
              f"{'ok' if c['holds'] else 'EXCEEDED'}")
    if rep.current is not None:
        i = rep.current
        print(f"  output current: RMS {i.rms:.4g} A, peak {i.peak:.4g} A, crest factor "
              f"{pq.crest_factor(i):.4g}, THD {100 * i.thd:.4g} %")
    for t in rep.transients:
        rec = ("not recovered" if math.isinf(t.recovery_time)
               else f"recovered in {1e3 * t.recovery_time:.4g} ms")
        what = ", ".join(f"{k} = {x:g}" if isinstance(x, float) else f"{k} = {x}"
                         for k, x in t.changes.items())
        print(f"  event at t = {t.t:g} s ({what}"
              f"): peak deviation {t.peak_deviation:.4g} V ({t.peak_deviation_pct:.3g} % of "
              f"V_m), {rec} (band {t.band_pct:g} %)")
    for line in v.notes:
        print(f"  note: {line}")
    print(("meets" if rep.meets_iec_61000_2_2 else "does NOT meet") + " IEC 61000-2-2"
          + (f"; wrote {printable(out)}" if out is not None else ""))
    return 0 if rep.meets_iec_61000_2_2 else 1


def _figure_path(args, trace: Path, tail: str) -> Path | None:
    """The figure a command writes (``--out``, default the trace's name + ``tail``; None
    with ``--no-figure``), checked before any work."""
    if args.no_figure:
        return None
    out = Path(args.out) if args.out else trace.with_name(trace.stem + tail)
    if out.suffix.lower() not in FIGURE_SUFFIXES:
        raise UsageError(f"--out {printable(out)}: must end in .png, .svg or .pdf")
    outputs.check_target(out, "--out")
    return out


def _cmd_spectrum(args) -> int:

    trace = Path(args.trace)
    out = _figure_path(args, trace, ".spectrum.png")
    s = spectrum(read_trace(trace), periods=args.periods, harmonics=args.harmonics)
    if out is not None:
        import matplotlib

        matplotlib.use("Agg")

        fig, _ = plot_spectrum(s)
        save_figure(fig, out)
    if args.json:
        print(jsonio.dumps({"f_Hz": s.f, "periods": s.periods, "window_s": [s.t0, s.t1],
                            "trace_rate_Hz": s.sample_rate, "dc_V": s.dc, "rms_V": s.rms,
                            "thd": s.thd, "thd_f": s.thd_f, "harmonics": s.table(),
                            "notes": list(s.notes),
                            "figure": None if out is None else str(out)}, indent=2))
        return 0
    print(f"{printable(trace)}: v_C over the last {s.periods} periods of f = {s.f:g} Hz "
          f"(t = {s.t0:.6g} .. {s.t1:.6g} s, trace at {s.sample_rate:g} Hz)")
    print(f"  fundamental {s.amplitude[0]:.4g} V at {s.phase[0]:+.2f} deg, DC {s.dc:+.3g} V, "
          f"RMS {s.rms:.4g} V")
    print(f"  THD {100 * s.thd:.4g} % (harmonics 2..{s.harmonics[-1]}), THD_F "
          f"{100 * s.thd_f:.4g} % (everything but DC and the fundamental)")
    for line in s.notes:
        print(f"  note: {line}")
    print("  harmonic   f (Hz)   amplitude (V)   % of fundamental   phase (deg)")
    for row in s.table()[:max(1, min(len(s.table()), 15))]:
        pct = row["percent_of_fundamental"]
        print(f"  {row['harmonic']:>8} {row['f_Hz']:>8.1f} {row['amplitude_V']:>15.4g} "
              f"{pct if pct is not None else float('nan'):>18.4g} {row['phase_deg']:>13.2f}")
    if len(s.table()) > 15:
        print(f"  ... {len(s.table()) - 15} more harmonics (--json for all)")
    if out is not None:
        print(f"wrote {printable(out)}")
    return 0
