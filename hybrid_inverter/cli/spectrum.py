"""``hybrid-inverter spectrum``: the harmonics of a trace's v_C, its THD, a figure."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..analysis.spectrum import read_trace, spectrum
from ..plot import plot_spectrum, save_figure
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


def _cmd_spectrum(args) -> int:

    trace = Path(args.trace)
    out = None
    if not args.no_figure:
        out = Path(args.out) if args.out else trace.with_name(trace.stem + ".spectrum.png")
        if out.suffix.lower() not in FIGURE_SUFFIXES:
            raise UsageError(f"--out {printable(out)}: must end in .png, .svg or .pdf")
        outputs.check_target(out, "--out")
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
