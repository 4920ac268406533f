"""The paper's experiments: ``fig4``, ``fig6``, ``reproduce``, and ``validate`` (ngspice)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..model.params import Params
from ..model.plant import load_named
from ..plot import plot_droop, plot_fig4_load_step, plot_fig4c, save_figure
from ..reports import beyond, paper, replay, spice
from ..reports import reproduce as paper_report
from ..sim import io
from ..sim.scenario import load_scenario
from ..util import jsonio, outputs
from ..util.text import printable
from ._common import PROG, UsageError, check_out_dir, parse_sets

FIG4_HELP = f"""\
The paper's Fig. 4, from the Fig. 3 state (70 V offset), 4 s at 1 MHz, load step at t = 1 s:
  a  50 -> 60 and 50 -> 80 ohm, controller updated at the step (P, Pi, Gamma for the new R)
  b  the same with the controller fixed (R_hat = 50 ohm)
  c  tracking error at t = 4 s against the load after the step, 10 to 90 ohm: the fixed,
     the updated and the estimated controller (online load estimator from t = 0)
Writes fig4a.png (or b, c) and the numbers as fig4a.json, and prints a table.

examples:
  {PROG} fig4 a
  {PROG} fig4 c --out-dir runs/paper
"""


FIG6_HELP = f"""\
The paper's Fig. 6: droop control sets the reference of the hybrid law,
omega = omega* + k_p (P* - P), V_m = V_m* + k_q (Q* - Q), with k_p = 0.01 (rad/s)/W,
k_q = 0.0025 V/VAR; at t = 0.2 s V_m* steps from 177 V to 185 V (P* = 177^2 / 50 W).
Writes fig6.png (zoom, the error per period over the run, droop's amplitude and
frequency), fig6.nc (the trace)
and fig6.json: the settled values against the closed-form operating point, settling times.

examples:
  {PROG} fig6
  {PROG} fig6 --scenario scenarios/fig6_droop_p_follows.toml --out-dir runs/p_follows
  {PROG} fig6 --set k_p=0.1 --set f_lpf=5
"""


REPRODUCE_HELP = f"""\
Run every experiment of the paper (Figs. 3, 4 a-c, 5 top and bottom, 6), the 2-D
stability map and the certificate of P, and write the figures, report.md (each claim of
the paper beside what was measured and its verdict, computed from the run) and
report.json into DIR.  Exit status 0 when every claim holds, 1 otherwise.

With --beyond, only the maps beyond the paper instead (sampling rate x delay, dwell,
Pareto fronts of switchings against error, RL and RLC loads, fixed controllers per load
type): their figures, report_beyond.md and report_beyond.json into DIR (the paper's
report there is left alone); the exit status says whether every claim of that report holds.

examples:
  {PROG} reproduce
  {PROG} reproduce --quick --out-dir runs/quick
  {PROG} reproduce --beyond --quick
"""


VALIDATE_HELP = f"""\
Run the same circuit in ngspice (bridge as a +/- V_DC/2 source, L, C, the load as drawn,
the sign law sampled by an f_s clock through an XSPICE flip-flop) and compare v_C and the
tracking error with this simulator.  Needs ngspice (apt-get install ngspice).

The rectifier load (--load rectifier) is a diode bridge in the netlist (--diode ideal: a
sharp junction, the tool's V_f = 0; --diode real: a 1N4007, compare with --set V_f=0.9).
For it the run also replays its own switch sequence through the circuit with the diodes'
mode changes located in continuous time (the error of deciding the mode at the samples,
which ngspice's floors hide), at each rate of --rates.

examples:
  {PROG} validate --spice
  {PROG} validate --spice --t-end 0.005 --set R=60 --json
  {PROG} validate --spice --load rectifier --rates 1e6,2e5,1e5,5e4
"""


def register(sub) -> None:
    """Add the command's parser to ``sub``."""
    f4 = sub.add_parser("fig4", help="the paper's Fig. 4: load steps, updated/fixed (and "
                        "estimated) controller",
                        description=FIG4_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    f4.add_argument("panel", choices=["a", "b", "c"], help="which panel")
    f4.add_argument("--out-dir", default=".", metavar="DIR",
                    help="where figN.png and figN.json go (created if missing)")
    f4.set_defaults(func=_cmd_fig4)

    f6 = sub.add_parser("fig6", help="the paper's Fig. 6: droop control on top of the hybrid law",
                        description=FIG6_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    f6.add_argument("--scenario", default=None, metavar="FILE",
                    help="a droop scenario (default: the shipped scenarios/fig6_droop.toml)")
    f6.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a [fixed] value of the scenario (repeatable)")
    f6.add_argument("--out-dir", default=".", metavar="DIR",
                    help="where fig6.png, fig6.json and fig6.nc go (created if missing)")
    f6.set_defaults(func=_cmd_fig6)

    rp = sub.add_parser("reproduce", help="every experiment of the paper, with a report",
                        description=REPRODUCE_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    rp.add_argument("--quick", action="store_true",
                    help="coarser grids, the same horizons (about a minute)")
    rp.add_argument("--beyond", action="store_true",
                    help="the maps beyond the paper instead, into report_beyond.md/.json")
    rp.add_argument("--out-dir", default="reproduce", metavar="DIR",
                    help="where the figures, report.md and report.json go (default reproduce)")
    rp.set_defaults(func=_cmd_reproduce)

    va = sub.add_parser("validate", help="compare with an independent circuit simulator",
                        description=VALIDATE_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    va.add_argument("--spice", action="store_true", required=True,
                    help="run the same circuit in ngspice (batch mode) and compare")
    va.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a parameter (repeatable; default the Fig. 3 start)")
    va.add_argument("--t-end", type=float, default=0.02, metavar="S",
                    help="horizon in seconds (default 0.02: ngspice takes about 10 s)")
    va.add_argument("--load", default=None, metavar="NAME",
                    help="the load type (as --set load=NAME): R, RL, RLC, rectifier or "
                         "rectifier_ls")
    va.add_argument("--diode", choices=sorted(spice.DIODES), default="ideal",
                    help="the rectifier's diode model in ngspice (default ideal)")
    va.add_argument("--rates", default=None, metavar="F_S,...",
                    help="compare at each of these sampling rates (Hz), with the slope of "
                         "the difference against f_s")
    va.add_argument("--json", action="store_true", help="print the comparison as JSON")
    va.set_defaults(func=_cmd_validate)


def _rates(text: str | None, f_s: float) -> list[float]:
    if text is None:
        return [f_s]
    try:
        rates = [float(r) for r in text.split(",") if r.strip()]
    except ValueError:
        rates = []
    if not rates or not all(0 < r <= spice.F_S_MAX for r in rates):
        raise UsageError(f"--rates {printable(text, 60)}: must be sampling rates in Hz, "
                         f"0 < f_s <= {spice.F_S_MAX:g}, separated by commas")
    return rates


def _cmd_fig4(args) -> int:
    import matplotlib

    matplotlib.use("Agg")

    out_dir = check_out_dir(Path(args.out_dir))
    name = f"fig4{args.panel}"
    png, js = out_dir / f"{name}.png", out_dir / f"{name}.json"
    for path in (png, js):
        outputs.check_target(path, "--out-dir")
    drawn, data = paper.fig4_panel(args.panel)
    if args.panel in ("a", "b"):
        mode = data["controller"]
        fig, _, _ = plot_fig4_load_step(
            drawn.trace, paper.FIG4_LOADS,
            title=paper.figure_title(f"Fig. 4 ({args.panel})", drawn.trace))
        print(f"Fig. 4 ({args.panel}), load 50 ohm -> R at t = 1 s, {mode} controller:")
        print("  R after (ohm)   tracking error at 4 s (V)   RMS (V)")
        for row in data["rows"]:
            print(f"  {row['R_after']:>13g}   {row['tracking_error_at_4s']:>25.4g}   "
                  f"{row['rms_error_at_4s']:.4g}")
    else:
        fig, _, _ = plot_fig4c(drawn, title=paper.fig4c_title(drawn))
        modes = list(drawn["errors"])
        print("Fig. 4 (c), load 50 ohm -> R at t = 1 s, tracking error at t = 4 s (V):")
        print("  R (ohm)" + "".join(f"{m:>12}" for m in modes) + "   R estimated (ohm)")
        for q in range(0, len(drawn["R"]), 5):
            print(f"  {drawn['R'][q]:7.1f}" + "".join(f"{drawn['errors'][m][q]:12.4g}"
                                                     for m in modes)
                  + f"   {drawn['R_estimated'][q]:.5g}")
        for m in modes:
            lo, hi = data["by_controller"][m]["tracked_R"] or (float("nan"), float("nan"))
            print(f"  {m}: within 1 % of V_m for R in [{lo:g}, {hi:g}] ohm")
        print(f"  fixed: certified (A(R)^T P + P A(R) < 0) for R < "
              f"{data['certified_R_max']:.4g} ohm")
    save_figure(fig, png, "--out-dir")
    outputs.write_text(js, jsonio.dumps(data, indent=2) + "\n", "--out-dir")
    print(f"wrote {printable(png)} and {printable(js)}")
    return 0


def _cmd_fig6(args) -> int:
    import matplotlib

    matplotlib.use("Agg")

    values = parse_sets(args.set)
    if args.scenario is not None:
        scn = load_scenario(args.scenario, overrides=values)
    else:
        scn = paper.fig6_scenario(overrides=values)
    if scn.params().droop is None:
        raise UsageError("fig6 needs a droop scenario: give droop parameters (k_p, k_q, ...) "
                         "in its [fixed] section")
    out_dir = check_out_dir(Path(args.out_dir))
    png, nc, js = out_dir / "fig6.png", out_dir / "fig6.nc", out_dir / "fig6.json"
    for path in (png, nc, js):
        outputs.check_target(path, "--out-dir")
    t0 = time.perf_counter()
    r, rep = paper.fig6_droop(scn)
    rep["elapsed_s"] = time.perf_counter() - t0
    t_event = rep["t_event"] if scn.events else None
    fig, _ = plot_droop(r.trace, t_event=t_event, omega_ss=rep["closed_form"]["omega"],
                        V_m_ss=rep["closed_form"]["V_m"],
                        title=paper.figure_title("Fig. 6", r.trace))
    save_figure(fig, png, "--out-dir")
    io.write_trace(r.trace, nc, "--out-dir")
    outputs.write_text(js, jsonio.dumps(rep, indent=2) + "\n", "--out-dir")
    cf, st = rep["closed_form"], rep["settled"]

    def g(d, name, fmt):
        return "n/a" if d.get(name) is None else format(d[name], fmt)

    par = rep["parameters"]
    print(f"Fig. 6: droop k_p = {par['k_p']:g} (rad/s)/W, k_q = {par['k_q']:g} V/VAR, "
          f"P* = {par['P_star']:g} W, f_lpf = {par['f_lpf']:g} Hz, status {rep['status']}")
    print(f"  at t = {rep['t_end']:g} s: omega = {g(st, 'omega', '.6f')} rad/s (closed form "
          f"{g(cf, 'omega', '.6f')}), V_m = {g(st, 'V_m', '.4f')} V (closed form "
          f"{g(cf, 'V_m', '.4f')}), P = {g(st, 'P', '.3f')} W (closed form {g(cf, 'P', '.3f')})")
    print(f"  amplitude of v_C {g(st, 'v_C_amplitude', '.4f')} V, tracking error "
          f"{g(rep, 'tracking_error_at_end', '.4g')} V; settled after the step: omega (2 % band) "
          f"in {g(rep, 'settling_time_omega', '.3f')} s, amplitude (1 % band) in "
          f"{g(rep, 'settling_time_amplitude', '.3f')} s")
    print(f"wrote {printable(png)}, {printable(nc)} and {printable(js)} "
          f"({rep['elapsed_s']:.1f} s)")
    return 0 if rep["status"] == "ok" else 1


def _cmd_reproduce(args) -> int:
    if args.beyond:
        REPORT, check_outputs, reproduce = beyond.REPORT, beyond.check_outputs, \
            beyond.reproduce_beyond
    else:
        REPORT, check_outputs, reproduce = paper_report.REPORT, paper_report.check_outputs, \
            paper_report.reproduce
    out = check_out_dir(Path(args.out_dir))
    check_outputs(out)  # every file and store it will write, before any work
    rep = reproduce(out, quick=args.quick,
                    log=lambda msg: print(msg, file=sys.stderr, flush=True))
    width = max(len(c["figure"]) for c in rep["claims"])
    for c in rep["claims"]:
        print(f"{c['figure']:<{width}}  {'holds' if c['holds'] else 'DOES NOT HOLD':<13}  "
              f"{c['measured']}")
    held = sum(c["holds"] for c in rep["claims"])
    print(f"{held} of {len(rep['claims'])} claims hold; wrote "
          f"{printable(out / f'{REPORT}.md')}, {printable(out / f'{REPORT}.json')} and the figures "
          f"({rep['numbers']['elapsed_s']:.0f} s)")
    return 0 if rep["all_hold"] else 1


def _cmd_validate(args) -> int:

    values = parse_sets(args.set)
    if args.load is not None:
        values["load"] = parse_sets([f"load={args.load}"])["load"]
    params = Params.create(values)
    if params.droop is not None:
        raise UsageError("validate --spice compares plain runs (no droop parameters)")
    if not 0 < args.t_end <= 1.0:
        raise UsageError(f"--t-end {args.t_end:g}: must be in (0, 1] s (ngspice needs about "
                         "0.5 ms of wall time per simulated microsecond step)")
    rates = _rates(args.rates, float(params.run.f_s))
    try:
        runs = spice.validate_rates(params, rates, t_end=args.t_end, diode=args.diode)
    except (spice.SpiceError, ValueError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    load = runs["runs"][0]["load"]
    modes = None
    if not load_named(load).linear:  # the error of the sampled mode decisions, alone
        modes = replay.mode_error(params, rates, t_end=args.t_end)
    if args.json:
        out = runs["runs"][0] if len(rates) == 1 and modes is None else {
            **runs, **({"mode_error": modes} if modes else {})}
        print(jsonio.dumps(out, indent=2))
        return 0
    for r in runs["runs"]:
        _print_validation(r)
    if len(rates) > 1:
        print("slope of log max |v_C difference| against log f_s: "
              f"{runs['slope_max_abs_v_C_difference']:.2f}")
    if modes is not None:
        print(f"the mode changes decided at the samples ({load}, the run's own switch "
              "sequence replayed with the diodes' changes located in continuous time):")
        for r in modes["runs"]:
            print(f"  f_s = {r['f_s']:g} Hz: max |v_C difference| "
                  f"{r['max_abs_v_C_difference']:.3g} V, max |v_dc difference| "
                  f"{r['max_abs_v_dc_difference']:.3g} V")
        if "slope_v_C" in modes:
            print(f"  slope against log f_s: {modes['slope_v_C']:.2f} (-1: 1 / f_s, -2: "
                  "1 / f_s^2)")
    return 0


def _print_validation(r: dict) -> None:
    print(f"ngspice against hybrid_inverter, load {r['load']}, f_s = {r['f_s']:g} Hz, "
          f"{r['n_steps']:,} samples ({r['t_end']:g} s):")
    print(f"  v_C: max |difference| {r['max_abs_v_C_difference']:.4g} V, RMS "
          f"{r['rms_v_C_difference']:.4g} V")
    print(f"  tracking error over the last period: ours {r['tracking_error_ours']:.6g} V, "
          f"ngspice {r['tracking_error_ngspice']:.6g} V (relative difference "
          f"{r['tracking_error_relative_difference']:.2e})")
    print(f"  i_L: max |difference| {r['max_abs_i_L_difference']:.3g} A (about one switching "
          "ripple: the switch acts just after each sample in ngspice)")
    print(f"  time: ngspice {r['ngspice_s']:.2f} s ({r['ngspice_ns_per_step'] / 1e3:.0f} us per "
          f"sample); ours {r['ours_trace_s']:.3f} s with a trace of every sample, "
          f"{r['ours_metrics_s']:.4f} s for the metrics alone")
    if "max_abs_v_dc_difference" in r:
        print(f"  v_dc: max |difference| {r['max_abs_v_dc_difference']:.4g} V (diode model "
              f"{r['diode']}, the tool's V_f = {r['V_f']:g} V)")
