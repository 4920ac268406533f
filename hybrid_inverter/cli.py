"""Command line: ``hybrid-inverter`` (also ``python -m hybrid_inverter``).

The CLI is thin: it parses, validates everything before any work starts, calls the
library, writes files atomically, and exits 0 on success, 2 on bad input, 1 on a failure
found while running.  Errors are one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from . import checks, jsonio, outputs
from ._text import printable
from .params import PARAMETERS, ParameterError, parse_value

__all__ = ["main"]

PROG = "hybrid-inverter"


class UsageError(Exception):
    """Bad input from the command line (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage first otherwise)
        raise UsageError(f"{message} (see {self.prog} --help)")


def _parse_sets(items: list[str]) -> dict[str, float]:
    values: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise UsageError(f"--set {item!r}: expected NAME=VALUE, e.g. --set R=60")
        values[name] = parse_value(name, text.strip())
    return values


def _param_table() -> str:
    rows = []
    for p in PARAMETERS.values():
        default = "= plant value" if p.default is None else f"{p.default:g}"
        unit = f" {p.unit}" if p.unit else ""
        rows.append(f"  {p.name:<6} {p.description}{unit} (default {default})")
    return "\n".join(rows)


SIMULATE_HELP = f"""\
Simulate the half-bridge inverter under the hybrid switching law u = -sign(B^T P e),
sampled and switched at f_s with the exact zero-order-hold update.

With no options this is the paper's Fig. 3 experiment (Table I, v_C(0) = 70 V,
i_L(0) = 0 A, 4 s at 1 MHz): it writes fig3.png and the trace fig3.nc into the
current folder (or --out-dir) and prints the metrics.  With --set the default
names are simulate.png and simulate.nc.

parameters for --set NAME=VALUE:
{_param_table()}

examples:
  {PROG} simulate
  {PROG} simulate --set R=60 --set t_end=1 --json
  {PROG} simulate --set V_m=800 --out-dir runs/above_cutoff --out trace.csv
  {PROG} simulate --scenario scenarios/fig4b_80.toml

A scenario file holds [fixed] values and [[events]] (t, new R / L / C / V_DC, new V_m /
omega / f, controller = "updated" or "fixed"); --set overrides its [fixed] values.
"""


def _add_progress_flags(parser: argparse.ArgumentParser, help_text: str) -> None:
    """--progress / --no-progress into ``args.progress`` (None: decide by the terminal)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--progress", dest="progress", action="store_true", default=None,
                       help=help_text)
    group.add_argument("--no-progress", dest="progress", action="store_false")


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Batch simulator for the hybrid control law of "
                     "the half-bridge inverter (Colón-Reyes et al.).")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sim = sub.add_parser("simulate", help="simulate one system (default: the paper's Fig. 3)",
                         description=SIMULATE_HELP,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    sim.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                     help="override a parameter (repeatable)")
    sim.add_argument("--scenario", default=None, metavar="FILE",
                     help="a TOML schedule of load, reference and controller changes")
    sim.add_argument("--save-every", type=int, default=None, metavar="N",
                     help="keep every N-th sample in the trace (default: a 10 kHz trace, "
                          "N = f_s / 10 kHz)")
    sim.add_argument("--out", default=None, metavar="FILE",
                     help="trace file, .nc (NetCDF) or .csv; relative to --out-dir")
    sim.add_argument("--out-dir", default=".", metavar="DIR",
                     help="folder for the figure and the trace (created if missing)")
    sim.add_argument("--figure", default=None, metavar="FILE",
                     help="figure file (.png, .svg or .pdf); relative to --out-dir")
    sim.add_argument("--no-figure", action="store_true", help="do not draw the figure")
    sim.add_argument("--json", action="store_true",
                     help="print the metrics and parameters as JSON on stdout (strict JSON: "
                          "a non-finite number is null)")
    sim.add_argument("--yes", action="store_true",
                     help="run even when the run is estimated to take over an hour here, or "
                          "its trace to need over 4 GiB")
    _add_progress_flags(sim, "show a progress bar (default: only on a terminal, not in CI)")
    sim.set_defaults(func=_cmd_simulate)

    sw = sub.add_parser("sweep", help="run (or resume) a parameter sweep from a TOML spec",
                        description=SWEEP_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sw.add_argument("spec", metavar="SPEC", nargs="?",
                    help="TOML sweep spec: a path, or the name of a shipped one (quick, "
                         "fig5_top, ...)")
    sw.add_argument("--out", default=None, metavar="DIR", help="result store (a folder)")
    sw.add_argument("--verify", default=None, metavar="STORE",
                    help="check a store: metadata, coordinates and every chunk's checksums "
                         "(exit 1 when something is damaged)")
    sw.add_argument("--resume", default=None, metavar="STORE",
                    help="resume a store with the spec it was made from (no SPEC needed)")
    sw.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a fixed value of the spec (repeatable)")
    sw.add_argument("--overwrite", action="store_true",
                    help="replace an existing store (even one from another spec); only a "
                         "store or an empty folder is ever replaced, nothing else")
    sw.add_argument("--engine", default=None, choices=["auto", "xla", "numba", "pallas"],
                    help="hot-loop engine (default: auto, numba on a CPU, pallas on a GPU)")
    sw.add_argument("--memory-budget", type=float, default=None, metavar="MiB",
                    help="memory for the chunk in flight (default 16 MiB = 16,384 points)")
    sw.add_argument("--chunk-points", type=int, default=None, metavar="N",
                    help="grid points per chunk (overrides --memory-budget)")
    sw.add_argument("--executor", default="local", choices=["local", "dask"],
                    help="run chunks here (local) or as Dask tasks (dask)")
    sw.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="Dask scheduler address (default: a local cluster of --workers)")
    sw.add_argument("--workers", type=int, default=2, metavar="N",
                    help="worker processes of the local Dask cluster (default 2)")
    sw.add_argument("--yes", action="store_true",
                    help="run grids larger than the limit of 250,000 points, or estimated to "
                         "take over an hour here")
    sw.add_argument("--json", action="store_true", help="print the summary as JSON")
    _add_progress_flags(sw, "a progress bar (default: on a terminal; plain lines otherwise)")
    sw.set_defaults(func=_cmd_sweep)

    ce = sub.add_parser("certify", help="certify the Lyapunov matrix P with an SDP (cvxpy)",
                        description=CERTIFY_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    ce.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a parameter (repeatable)")
    ce.add_argument("--robust", action="append", default=[], metavar="NAME=LOW:HIGH",
                    help="find one P for a range of R (and L, C): e.g. R=30:80")
    ce.add_argument("--largest-range", action="store_true",
                    help="bisect for the widest [R/rho, R*rho] with a common P")
    ce.add_argument("--min-decay-rate", type=float, default=1.0, metavar="RATE",
                    help="decay rate (1/s) a common P must certify (default 1)")
    ce.add_argument("--fixed-controller", default=None, metavar="R_hat=VALUE",
                    help="a controller built for R_hat: the plant loads it is certified for")
    ce.add_argument("--plant-range", default=None, metavar="R=LOW:HIGH",
                    help="with --fixed-controller: also check this plant range")
    ce.add_argument("--empirical", default=None, metavar="DIR",
                    help="with --fixed-controller: a sweep store over plant R (R_hat fixed) "
                         "to report the empirically tracked range beside the certified one")
    ce.add_argument("--spec", default=None, metavar="SPEC",
                    help="certify every grid point of a sweep spec into --out")
    ce.add_argument("--out", default=None, metavar="DIR",
                    help="with --spec: the sweep store to add certificates to")
    ce.add_argument("--solver", default="CLARABEL", help="cvxpy solver (default CLARABEL)")
    ce.add_argument("--json", action="store_true", help="print the results as JSON")
    ce.set_defaults(func=_cmd_certify)

    f4 = sub.add_parser("fig4", help="the paper's Fig. 4: load steps, updated/fixed controller",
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
    va.add_argument("--json", action="store_true", help="print the comparison as JSON")
    va.set_defaults(func=_cmd_validate)

    pl = sub.add_parser("plot", help="draw the stability map of a sweep store",
                        description=PLOT_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    pl.add_argument("store", metavar="DIR", help="a sweep store written by 'sweep'")
    pl.add_argument("--out", default=None, metavar="FILE",
                    help="figure file, .png, .svg or .pdf (default: DIR/map.png)")
    pl.set_defaults(func=_cmd_plot)
    return parser


_FIGURE_SUFFIXES = (".png", ".svg", ".pdf")

SWEEP_HELP = f"""\
Simulate every point of a parameter grid and store the metrics beside Theorem 1's
prediction in a chunked zarr store (DIR), written chunk by chunk.  Interrupted
(Ctrl-C, a killed process), the same command resumes where it stopped.  At the end it
prints how well the prediction V_m ||Gamma|| < 1 agrees with the simulation.

examples:
  {PROG} sweep sweeps/quick.toml --out runs/quick
  {PROG} sweep sweeps/fig5_top.toml --out runs/fig5_top --set t_end=2
  {PROG} sweep sweeps/map_vm_omega.toml --out runs/vm_omega --executor dask --workers 4
  {PROG} sweep quick --out runs/quick          # a shipped spec by name, from any folder
  {PROG} sweep --verify runs/quick
  {PROG} sweep --resume runs/quick
  {PROG} plot runs/quick

Every chunk's completion record carries the checksums of what was written; resuming (and
--verify) checks them, and a missing or damaged chunk is computed again.  One process
writes a store at a time.  --overwrite replaces only a store (or an empty folder): a folder
holding anything the tool did not write is refused, never deleted.
"""

CERTIFY_HELP = f"""\
Certify the closed-form Lyapunov matrix P(R, L, C, alpha) independently: cvxpy solves
A^T P + P A = -alpha I, P > 0 as an SDP (Clarabel), and the two are compared.  Then
go where the paper stops: one P for a whole range of loads (--robust), the widest such
range around the nominal R (--largest-range), and the plant loads for which a controller
built for R_hat stays certified (--fixed-controller).

examples:
  {PROG} certify
  {PROG} certify --set R=80 --json
  {PROG} certify --robust R=30:80 --largest-range
  {PROG} certify --fixed-controller R_hat=50 --plant-range R=10:90
  {PROG} certify --spec sweeps/map_r_omega.toml --out runs/r_omega
"""

FIG4_HELP = f"""\
The paper's Fig. 4, from the Fig. 3 state (70 V offset), 4 s at 1 MHz, load step at t = 1 s:
  a  50 -> 60 and 50 -> 80 ohm, controller updated at the step (P, Pi, Gamma for the new R)
  b  the same with the controller fixed (R_hat = 50 ohm)
  c  tracking error at t = 4 s against the load after the step, 10 to 90 ohm, fixed
Writes fig4a.png (or b, c) and the numbers as fig4a.json, and prints a table.

examples:
  {PROG} fig4 a
  {PROG} fig4 c --out-dir runs/paper
"""

FIG6_HELP = f"""\
The paper's Fig. 6: droop control sets the reference of the hybrid law,
omega = omega* + k_p (P* - P), V_m = V_m* + k_q (Q* - Q), with k_p = 0.01 (rad/s)/W,
k_q = 0.0025 V/VAR; at t = 0.2 s V_m* steps from 177 V to 185 V (P* = 177^2 / 50 W).
Writes fig6.png (zoom, whole run, droop's amplitude and frequency), fig6.nc (the trace)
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

examples:
  {PROG} reproduce
  {PROG} reproduce --quick --out-dir runs/quick
"""

VALIDATE_HELP = f"""\
Run the same circuit in ngspice (bridge as a +/- V_DC/2 source, L, C, R, the sign law
sampled by an f_s clock through an XSPICE flip-flop) and compare v_C and the tracking
error with this simulator.  Needs ngspice (apt-get install ngspice).

examples:
  {PROG} validate --spice
  {PROG} validate --spice --t-end 0.005 --set R=60 --json
"""

PLOT_HELP = f"""\
Draw a sweep: 1-D as tracking error against the axis with the predicted cutoff dotted
(the paper's Fig. 5), 2-D as a heatmap of log10 tracking error with the predicted
boundary over it, 3-D as small multiples of 2-D slices.

example:
  {PROG} plot runs/quick --out quick.svg
"""


def _check_out_dir(path: Path) -> Path:
    return outputs.check_folder(path, "--out-dir")


def _cmd_simulate(args) -> int:
    from . import io

    values = _parse_sets(args.set)
    if args.save_every is not None and args.save_every < 1:
        raise UsageError(f"--save-every {args.save_every}: must be an integer >= 1")
    from .params import Params

    scenario = None
    if args.scenario is not None:
        from .scenario import load_scenario

        scenario = load_scenario(args.scenario, overrides=values)
        params = scenario.params()
    else:
        params = Params.create(values)  # validates every value (ParameterError)
    out_dir = _check_out_dir(Path(args.out_dir))
    stem = Path(args.scenario).stem if scenario else ("simulate" if values else "fig3")
    trace_path = out_dir / (args.out or f"{stem}.nc")
    figure_path = None if args.no_figure else out_dir / (args.figure or f"{stem}.png")
    if figure_path is not None and figure_path.suffix.lower() not in _FIGURE_SUFFIXES:
        raise UsageError(f"--figure {printable(figure_path)}: must end in .png, .svg or .pdf")
    io.check_trace_path(trace_path)
    if figure_path is not None:
        outputs.check_target(figure_path, "--figure")
        if figure_path.absolute() == trace_path.absolute():
            raise UsageError("--figure and --out name the same file")

    f_s = float(params.run.f_s)
    save_every = args.save_every or max(1, round(f_s / 1e4))
    n_steps = int(params.n_steps)
    samples = n_steps // save_every + 2
    checks.require_affordable(checks.Cost(n_steps, trace_samples=samples), args.yes)
    # a sample of the trace: t, k, v_C, i_L, v_C_ref, i_L_ref (8 bytes each) and u in
    # NetCDF, six numbers of up to 17 digits in CSV
    per_sample = 120 if trace_path.suffix.lower() == ".csv" else 49
    outputs.check_space(trace_path.parent, samples * per_sample
                        + (2**18 if figure_path else 0), "--out")

    from .simulate import simulate

    t0 = time.perf_counter()
    if scenario is not None:
        from .scenario import run_scenario

        result = run_scenario(scenario, save_every=save_every, progress=args.progress)
    else:
        result = simulate(params, save_every=save_every, progress=args.progress)
    elapsed = time.perf_counter() - t0
    summary = result.summary()

    result.trace.attrs["hybrid_inverter_elapsed_s"] = elapsed
    io.write_trace(result.trace, trace_path)
    if figure_path is not None:
        import matplotlib

        matplotlib.use("Agg")
        from .plot import plot_convergence, save_figure

        if result.params.droop is not None:
            from .plot import plot_droop

            times = [e.t for e in scenario.events] if scenario is not None else []
            fig, _ = plot_droop(result.trace, t_event=times[0] if times else None,
                                omega_ss=summary["omega_ss"], V_m_ss=summary["V_m_ss"])
        elif scenario is not None and scenario.events:
            times = [e.t for e in scenario.events]
            fig, _, _ = plot_convergence(result.trace, events=times,
                                         t_zoom=(max(0.0, times[0] - 0.05), times[0] + 0.15))
        else:
            fig, _, _ = plot_convergence(result.trace)
        save_figure(fig, figure_path, "--figure")

    info = sys.stderr if args.json else sys.stdout
    if args.json:
        print(jsonio.dumps(summary, indent=2))
    else:
        _print_summary(summary, info)
    print(f"wrote {printable(trace_path)}" + (f" and {printable(figure_path)}" if figure_path
                                               else "")
          + f" ({summary['n_steps']:,} steps in {elapsed:.1f} s)", file=info)
    return 0 if summary["status"] == "ok" else 1


def _cmd_sweep(args) -> int:
    from . import _toml
    from . import spec as spec_mod
    from . import sweep as sweep_mod

    modes = [m for m, v in (("SPEC --out DIR", args.spec), ("--verify", args.verify),
                            ("--resume", args.resume)) if v is not None]
    if args.spec is not None and args.out is None:
        raise UsageError("SPEC needs --out DIR, the result store (see --help)")
    if len(modes) != 1 or (args.out is not None and args.spec is None):
        raise UsageError("give one of: SPEC --out DIR, --verify STORE, --resume STORE "
                         "(see --help)")
    if args.verify is not None:
        return _verify(args.verify, args.json)
    overrides = _parse_sets(args.set)
    if args.chunk_points is not None and args.chunk_points < 1:
        raise UsageError(f"--chunk-points {args.chunk_points}: must be an integer >= 1")
    if args.memory_budget is not None and not (0 < args.memory_budget < float("inf")):
        raise UsageError(f"--memory-budget {args.memory_budget:g}: must be a number of MiB > 0")
    if not 1 <= args.workers <= sweep_mod.MAX_WORKERS:
        raise UsageError(f"--workers {args.workers}: must be an integer in "
                         f"1..{sweep_mod.MAX_WORKERS}")
    if args.resume is not None:
        if overrides:
            raise UsageError("--resume runs the store's own spec: --set is not allowed")
        out = args.resume
        store = sweep_mod.SweepStore(out)
        if store.kind() != "store":
            raise UsageError(f"--resume {store.shown}: not a sweep store")
        spec = store.spec()
        attrs = store.group().attrs
        text, engine = attrs.get("spec_toml", ""), args.engine or attrs["engine"]
    else:
        out = args.out
        spec = spec_mod.load_spec(args.spec, overrides=overrides)
        text = _toml.resolve(args.spec, "spec").read_text(encoding="utf-8")
        engine = args.engine or "auto"
    t0 = time.perf_counter()
    try:
        summary = sweep_mod.run_sweep(
            spec, out, overwrite=args.overwrite, engine=engine,
            chunk_points=args.chunk_points or (
                sweep_mod.chunk_points_for_budget(args.memory_budget)
                if args.memory_budget else sweep_mod.DEFAULT_CHUNK_POINTS), yes=args.yes,
            progress=args.progress, spec_text=text, executor=args.executor,
            scheduler=args.scheduler, workers=args.workers)
    except KeyboardInterrupt:
        done = len(sweep_mod.SweepStore(out).recorded())
        print(f"{PROG}: interrupted with {done} chunk(s) stored in {printable(out)}; run the "
              "same command to resume", file=sys.stderr)
        return 130
    elapsed = time.perf_counter() - t0
    if args.json:
        print(jsonio.dumps(summary, indent=2))
        return 0
    _print_agreement(summary, spec, out, elapsed)
    return 0


def _verify(path, as_json: bool) -> int:
    from . import sweep as sweep_mod

    r = sweep_mod.verify_store(path)
    if as_json:
        print(jsonio.dumps(r, indent=2))
        return 0 if r["intact"] else 1
    shown = printable(path)
    print(f"{shown}: sweep store of {printable(r['spec'], 80)}, {r['n_points']:,} points in "
          f"{r['n_chunks']} chunk(s)")
    print(f"  {r['verified_chunks']} chunk(s) verified against their checksums, "
          f"{r['not_computed_chunks']} not computed yet, {len(r['damaged_chunks'])} damaged")
    for index, why in list(r["damaged_chunks"].items())[:10]:
        print(f"  chunk {index}: {printable(why, 120)}")
    if len(r["damaged_chunks"]) > 10:
        print(f"  ... and {len(r['damaged_chunks']) - 10} more")
    if r["coordinates_rewritten"]:
        print(f"  coordinates rewritten from the spec: {', '.join(r['coordinates_rewritten'])}")
    if r["certificates"] is not None:
        print(f"  certificates: {printable(r['certificates'], 120)}"
              + ("" if r["certificates"] == "ok" else " (run 'certify --spec' again)"))
    if r["damaged_chunks"] or r["not_computed_chunks"]:
        print(f"  to compute what is missing or damaged: {PROG} sweep --resume {shown}")
    return 0 if r["intact"] else 1


def _print_agreement(summary: dict, spec, out, elapsed: float) -> None:
    conf = summary["agreement"]["confusion"]
    print(f"sweep {printable(spec.name or spec.source, 80)}: {summary['n_points']:,} points "
          f"({' x '.join(f'{n} {k}' for k, n in zip(spec.axes, spec.shape, strict=True))}) "
          f"in {elapsed:.1f} s, engine {summary['engine']}, results in {printable(out)}")
    if summary["recomputed_chunks"]:
        print(f"  {len(summary['recomputed_chunks'])} chunk(s) failed verification and were "
              "computed again")
    print("Theorem 1 (V_m ||Gamma|| < 1) against the simulation "
          f"(tracked: error < {spec.tracked_below:g} V_m):")
    print("                      tracked   not tracked")
    print(f"  predicted stable    {conf['predicted_stable_and_tracked']:>7}   "
          f"{conf['predicted_stable_not_tracked']:>11}")
    print(f"  predicted unstable  {conf['predicted_unstable_but_tracked']:>7}   "
          f"{conf['predicted_unstable_not_tracked']:>11}")
    print(f"  agreement {100 * conf['accuracy']:.1f} % of grid points")
    for name, b in summary["agreement"]["boundaries"].items():
        if b["n_with_both_boundaries"] == 0:
            print(f"  along {name}: no line crosses both boundaries "
                  f"({b['n_empirical_only']} lose tracking with no predicted cutoff, "
                  f"{b['n_predicted_only']} keep tracking past the predicted cutoff)")
            continue
        line = (f"  along {name}: {b['n_with_both_boundaries']} of {b['n_lines']} line(s) cross "
                f"both; empirical - predicted boundary: median "
                f"{b['median_abs_difference_in_steps']:.2f}, max "
                f"{b['max_abs_difference_in_steps']:.2f} grid steps "
                f"({100 * b['fraction_within_one_step']:.0f} % within one step)")
        if b["n_lines"] == 1:
            line += (f"; empirical {b['empirical']:.4g}, predicted {b['predicted']:.4g} "
                     f"(step {b['grid_step']:.4g})")
        print(line)


def _parse_range(text: str, what: str) -> tuple[str, float, float]:
    name, sep, rng = text.partition("=")
    lo_txt, sep2, hi_txt = rng.partition(":")
    if not sep or not sep2:
        raise UsageError(f"{what} {text!r}: expected NAME=LOW:HIGH, e.g. R=30:80")
    name = name.strip()
    if name not in ("R", "L", "C"):
        raise UsageError(f"{what} {text!r}: ranges are for R, L or C")
    lo, hi = parse_value(name, lo_txt), parse_value(name, hi_txt)
    if not (0 < lo <= hi < float("inf")):
        raise UsageError(f"{what} {text!r}: need 0 < LOW <= HIGH (finite)")
    return name, lo, hi


def _cmd_certify(args) -> int:
    from . import certify as cert
    from .params import Params

    values = _parse_sets(args.set)
    params = Params.create(values)
    robust = [_parse_range(r, "--robust") for r in args.robust]
    if not (0 < args.min_decay_rate < float("inf")):
        raise UsageError(f"--min-decay-rate {args.min_decay_rate:g}: must be > 0")
    fixed = None
    if args.fixed_controller is not None:
        name, sep, text = args.fixed_controller.partition("=")
        if name.strip() != "R_hat" or not sep:
            raise UsageError(f"--fixed-controller {args.fixed_controller!r}: expected "
                             "R_hat=VALUE")
        fixed = Params.create({**values, "R_hat": parse_value("R_hat", text)})
    plant_range = _parse_range(args.plant_range, "--plant-range") if args.plant_range else None
    if plant_range is not None and fixed is None:
        raise UsageError("--plant-range needs --fixed-controller R_hat=VALUE")
    if args.empirical is not None and fixed is None:
        raise UsageError("--empirical needs --fixed-controller R_hat=VALUE")
    if args.spec is not None and args.out is None:
        raise UsageError("--spec needs --out DIR (the sweep store to add certificates to)")
    d = {k: float(v) for k, v in params.as_dict().items()}
    try:
        if args.spec is not None:
            from .spec import load_spec

            spec = load_spec(args.spec, overrides=values)
            summary = cert.certify_sweep(spec, args.out, solver=args.solver)
            out = {"spec": args.spec, "out": args.out, **summary}
            print(jsonio.dumps(out, indent=2) if args.json else _format_map_summary(out))
            return 0
        result: dict = {}
        main_cert = cert.certify_P(solver=args.solver, params=params)
        result.update(main_cert.to_dict())
        if robust:
            ranges = {"R": (d["R"], d["R"]), "L": (d["L"], d["L"]), "C": (d["C"], d["C"])}
            for name, lo, hi in robust:
                ranges[name] = (lo, hi)
            result["robust"] = cert.robust_common_P(
                ranges["R"], ranges["L"], ranges["C"], solver=args.solver,
                min_decay_rate=args.min_decay_rate, params=params).to_dict()
        if args.largest_range:
            result["largest_robust_range"] = cert.largest_robust_range(
                d["R"], d["L"], d["C"], solver=args.solver, min_decay_rate=args.min_decay_rate,
                params=params)
        if fixed is not None:
            fd = {k: float(v) for k, v in fixed.as_dict().items()}
            rng = cert.fixed_controller_range(fd["R_hat"], params=fixed)
            result["fixed_controller"] = rng.to_dict()
            if args.empirical is not None:
                result["fixed_controller"]["empirical"] = _empirical_range(args.empirical,
                                                                           rng)
            if plant_range is not None:
                _, lo, hi = plant_range
                result["fixed_controller"]["plant_range"] = [lo, hi]
                result["fixed_controller"]["plant_range_certified"] = bool(
                    rng.R_min < lo and hi < rng.R_max)
    except cert.CertifyError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(jsonio.dumps(result, indent=2))
    else:
        print(_format_certificate(result))
    return 0 if result["certified"] else 1


def _empirical_range(path, rng) -> dict:
    """The tracked plant loads of a 1-D sweep over R, beside the certified range."""
    import numpy as np

    from . import sweep as sweep_mod

    try:
        ds = sweep_mod.open_sweep(path).load()
    except sweep_mod.SweepError as exc:
        raise UsageError(str(exc)) from None
    if list(ds["tracked"].dims) != ["R"]:
        raise UsageError(f"--empirical {path}: needs a 1-D sweep over R (it has axes "
                         f"{', '.join(ds['tracked'].dims)})")
    R = np.asarray(ds["R"].values)
    tracked = np.asarray(ds["tracked"].values, bool)
    if np.any(np.asarray(ds["status"].values) < 0):
        raise UsageError(f"--empirical {path}: the sweep is not complete")
    inside = (R > rng.R_min) & (R < rng.R_max)
    return {
        "store": str(path),
        "tracked_R_min": float(R[tracked].min()) if tracked.any() else None,
        "tracked_R_max": float(R[tracked].max()) if tracked.any() else None,
        "n_points": int(R.size),
        "certified_and_tracked": int(np.sum(inside & tracked)),
        "certified_not_tracked": int(np.sum(inside & ~tracked)),
        "tracked_not_certified": int(np.sum(~inside & tracked)),
        "neither": int(np.sum(~inside & ~tracked)),
    }


def _format_certificate(r: dict) -> str:
    p = r["parameters"]
    def fmt(M):
        return "[" + ", ".join("[" + ", ".join(f"{x:.10g}" for x in row) + "]" for row in M) + "]"

    shown = ", ".join(f"{k} = {v}" if isinstance(v, str) else f"{k} = {v:g}"
                      for k, v in p.items())
    lines = [f"Lyapunov certificate for {shown} (the controller's model)"]
    if r["P_closed_form"] is not None:
        lines.append(("  P closed form   = " if "R" in p else "  P (Lyapunov)    = ")
                     + fmt(r["P_closed_form"]))
    if r["P_certified"] is not None:
        lines += [f"  P from the SDP  = {fmt(r['P_certified'])}",
                  f"  relative difference ||P_sdp - P||/||P|| = {r['relative_difference']:.3e}",
                  f"  residual ||A^T P + P A + alpha I||/alpha = {r['residual']:.3e}",
                  "  eig(A^T P + P A) = " + ", ".join(f"{x:.10g}" for x in r["eig_lyapunov"]),
                  "  eig(P)           = " + ", ".join(f"{x:.6g}" for x in r["eig_P"])]
    lines.append(f"  solver {r['solver']}, status {r['status']}, tolerances "
                 f"residual <= {r['tolerances']['residual_tol']:g}: "
                 + ("CERTIFIED" if r["certified"] else f"NOT certified ({r['message']})"))
    if "robust" in r:
        b = r["robust"]
        rng = ", ".join(f"{k} in [{lo:g}, {hi:g}]" for k, (lo, hi) in b["ranges"].items()
                        if lo != hi) or "a single plant"
        lines.append(f"common P for {rng}: " + (
            f"CERTIFIED, decay rate of V >= {b['decay_rate']:.4g} 1/s, checked at "
            f"{b['verified_points']} plants (worst max eig {b['worst_max_eig']:.3g})"
            if b["certified"] else f"NOT certified ({b['message']})"))
    if "largest_robust_range" in r:
        g = r["largest_robust_range"]
        if g["certified"]:
            lines.append(f"widest certified range around R = {g['R_nominal']:g}: "
                         f"[{g['R_min']:.4g}, {g['R_max']:.4g}] ohm (rho = {g['rho']:.4g}, "
                         f"decay rate >= {g['min_decay_rate']:g} 1/s)"
                         + (" (the search bound)" if g.get("bounded_by_search") else ""))
        else:
            lines.append("no common P even for the nominal load at that decay rate")
    if "fixed_controller" in r:
        f = r["fixed_controller"]
        hi = "inf" if f["R_max"] is None else f"{f['R_max']:.6g}"
        lines.append(f"controller built for R_hat = {f['R_hat']:g}: A(R)^T P + P A(R) < 0 for "
                     f"plant R in ({f['R_min']:.4g}, {hi}) ohm "
                     f"({'checked on both sides' if f['checked'] else 'CHECK FAILED'})")
        if "empirical" in f:
            e = f["empirical"]
            lines.append(f"  sweep {e['store']}: tracked for R in [{e['tracked_R_min']}, "
                         f"{e['tracked_R_max']}] ohm; of {e['n_points']} loads "
                         f"{e['certified_and_tracked']} certified and tracked, "
                         f"{e['certified_not_tracked']} certified but not tracked, "
                         f"{e['tracked_not_certified']} tracked but not certified, "
                         f"{e['neither']} neither")
        if "plant_range" in f:
            lo, hi2 = f["plant_range"]
            lines.append(f"  plant range [{lo:g}, {hi2:g}]: "
                         + ("certified" if f["plant_range_certified"] else "NOT certified"))
    return "\n".join(lines)


def _format_map_summary(s: dict) -> str:
    return (f"certified {s['n_points']:,} grid points of {s['spec']} into {s['out']} "
            f"({s['n_unique']} distinct SDPs, solver {s['solver']}): P certified at "
            f"{s['n_P_certified']}, plant certified at {s['n_plant_certified']}, "
            f"stable by certificate at {s['n_certified_stable']}; max relative difference "
            f"to the closed form {s['max_relative_difference']:.2e}")


def _cmd_fig4(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from . import paper
    from .plot import plot_fig4_load_step, plot_fig4c, save_figure

    out_dir = _check_out_dir(Path(args.out_dir))
    name = f"fig4{args.panel}"
    png, js = out_dir / f"{name}.png", out_dir / f"{name}.json"
    for path in (png, js):
        outputs.check_target(path, "--out-dir")
    if args.panel in ("a", "b"):
        mode = "updated" if args.panel == "a" else "fixed"
        r = paper.fig4_load_step(mode)
        rows = [{"R_after": R, "controller": mode,
                 "tracking_error_at_4s": float(r.metrics["tracking_error"][j]),
                 "rms_error_at_4s": float(r.metrics["rms_error"][j]),
                 "status": int(r.metrics["status"][j])}
                for j, R in enumerate(paper.FIG4_LOADS)]
        fig, _, _ = plot_fig4_load_step(r.trace, paper.FIG4_LOADS,
                                        title=f"Fig. 4 ({args.panel}): {mode} controller")
        print(f"Fig. 4 ({args.panel}), load 50 ohm -> R at t = 1 s, {mode} controller:")
        print("  R after (ohm)   tracking error at 4 s (V)   RMS (V)")
        for row in rows:
            print(f"  {row['R_after']:>13g}   {row['tracking_error_at_4s']:>25.4g}   "
                  f"{row['rms_error_at_4s']:.4g}")
        data = {"panel": args.panel, "rows": rows}
    else:
        d = paper.fig4c_sweep()
        fig, _, _ = plot_fig4c(d)
        tracked = d["R"][d["tracking_error"] < 0.01 * d["V_m"]]
        data = {"panel": "c", "R": d["R"].tolist(),
                "tracking_error_at_4s": d["tracking_error"].tolist(),
                "certified_R_max": d["certified_R_max"],
                "tracked_R": [float(tracked.min()), float(tracked.max())] if tracked.size
                else None}
        print("Fig. 4 (c), load 50 ohm -> R at t = 1 s, fixed controller, error at t = 4 s:")
        for R, e in zip(d["R"][::5], d["tracking_error"][::5], strict=True):
            print(f"  R = {R:5.1f} ohm: {e:10.4g} V")
        print(f"  within 1 % of V_m for R in [{tracked.min():g}, {tracked.max():g}] ohm; "
              f"certified (A(R)^T P + P A(R) < 0) for R < {d['certified_R_max']:.4g} ohm")
    save_figure(fig, png, "--out-dir")
    outputs.write_text(js, jsonio.dumps(data, indent=2) + "\n", "--out-dir")
    print(f"wrote {printable(png)} and {printable(js)}")
    return 0


def _cmd_fig6(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from . import io, paper
    from .plot import plot_droop, save_figure
    from .scenario import load_scenario

    values = _parse_sets(args.set)
    if args.scenario is not None:
        scn = load_scenario(args.scenario, overrides=values)
    else:
        scn = paper.fig6_scenario(overrides=values)
    if scn.params().droop is None:
        raise UsageError("fig6 needs a droop scenario: give droop parameters (k_p, k_q, ...) "
                         "in its [fixed] section")
    out_dir = _check_out_dir(Path(args.out_dir))
    png, nc, js = out_dir / "fig6.png", out_dir / "fig6.nc", out_dir / "fig6.json"
    for path in (png, nc, js):
        outputs.check_target(path, "--out-dir")
    t0 = time.perf_counter()
    r, rep = paper.fig6_droop(scn)
    rep["elapsed_s"] = time.perf_counter() - t0
    t_event = rep["t_event"] if scn.events else None
    fig, _ = plot_droop(r.trace, t_event=t_event, omega_ss=rep["closed_form"]["omega"],
                        V_m_ss=rep["closed_form"]["V_m"],
                        title="Fig. 6: droop control over the hybrid switching law")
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
    from .reproduce import check_outputs, reproduce

    out = _check_out_dir(Path(args.out_dir))
    check_outputs(out)  # every file and store it will write, before any work
    rep = reproduce(out, quick=args.quick,
                    log=lambda msg: print(msg, file=sys.stderr, flush=True))
    width = max(len(c["figure"]) for c in rep["claims"])
    for c in rep["claims"]:
        print(f"{c['figure']:<{width}}  {'holds' if c['holds'] else 'DOES NOT HOLD':<13}  "
              f"{c['measured']}")
    held = sum(c["holds"] for c in rep["claims"])
    print(f"{held} of {len(rep['claims'])} claims hold; wrote {printable(out / 'report.md')}, "
          f"{printable(out / 'report.json')} and the figures "
          f"({rep['numbers']['elapsed_s']:.0f} s)")
    return 0 if rep["all_hold"] else 1


def _cmd_validate(args) -> int:
    from . import spice
    from .params import Params

    values = _parse_sets(args.set)
    params = Params.create(values)
    if params.droop is not None:
        raise UsageError("validate --spice compares plain runs (no droop parameters)")
    if not 0 < args.t_end <= 1.0:
        raise UsageError(f"--t-end {args.t_end:g}: must be in (0, 1] s (ngspice needs about "
                         "0.5 ms of wall time per simulated microsecond step)")
    try:
        r = spice.validate(params, t_end=args.t_end)
    except spice.SpiceError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(jsonio.dumps(r, indent=2))
        return 0
    print(f"ngspice against hybrid_inverter, {r['n_steps']:,} samples ({r['t_end']:g} s):")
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
    return 0


def _cmd_plot(args) -> int:
    import numpy as np

    from . import sweep as sweep_mod

    store = Path(args.store)
    out = Path(args.out) if args.out else store / "map.png"
    if out.suffix.lower() not in _FIGURE_SUFFIXES:
        raise UsageError(f"--out {printable(out)}: must end in .png, .svg or .pdf")
    outputs.check_target(out, "--out")
    ds = sweep_mod.open_sweep(store)
    if len(ds["tracking_error"].dims) > 3:
        raise UsageError(f"{printable(store)}: a {len(ds['tracking_error'].dims)}-D sweep cannot "
                         "be drawn (3 dimensions at most)")
    status = np.asarray(ds["status"].values)
    computed = int(np.sum(status >= 0))
    if computed == 0:
        raise UsageError(f"{printable(store)}: no grid point is computed yet: run (or resume) "
                         "the sweep first")
    import matplotlib

    matplotlib.use("Agg")
    from .plot import plot_sweep, save_figure

    boundaries = None
    if "agreement" in ds.attrs and computed == status.size:
        boundaries = json.loads(ds.attrs["agreement"])["boundaries"]
    fig, _ = plot_sweep(ds, boundaries=boundaries)
    save_figure(fig, out)
    if computed < status.size:
        print(f"{PROG}: warning: {status.size - computed:,} of {status.size:,} points are not "
              "computed yet (blank in the figure)", file=sys.stderr)
    print(f"wrote {printable(out)}")
    return 0


def _print_summary(s: dict, fh) -> None:
    def g(name, fmt):  # summary() gives None for NaN / inf (JSON has neither)
        return "n/a" if s[name] is None else format(s[name], fmt)

    verdict = "predicted stable" if s["predicted_stable"] else "NOT predicted stable"
    lines = [
        f"R = {s['R']:g} ohm, L = {s['L']:g} H, C = {s['C']:g} F, V_DC = {s['V_DC']:g} V, "
        f"V_m = {s['V_m']:g} V, f = {s['f']:g} Hz, f_s = {s['f_s']:g} Hz, t_end = {s['t_end']:g} s",
        f"predicted margin V_m ||Gamma|| = {g('predicted_margin', '.4f')} ({verdict})",
        f"tracking error (max |v_C - v_C_ref|, last period) = {g('tracking_error', '.6g')} V",
        f"RMS error (last period)                           = {g('rms_error', '.6g')} V",
        f"switchings = {s['switchings']:,} (mean {g('switching_frequency', ',.0f')} Hz), "
        f"peak |i_L| = {g('peak_i_L', '.4g')} A, status = {s['status']}",
    ]
    if "omega_final" in s:
        lines[1] = (f"predicted margin at the droop's operating point = "
                    f"{g('predicted_margin', '.4f')} ({verdict})")
        lines.append(f"droop: k_p = {s['k_p']:g}, k_q = {s['k_q']:g}, P* = {s['P_star']:g} W, "
                     f"Q* = {s['Q_star']:g} VAR; at the end omega = {g('omega_final', '.6f')} "
                     f"rad/s, V_m = {g('V_m_final', '.4f')} V, P = {g('P_final', '.4f')} W "
                     f"(closed form: {g('omega_ss', '.6f')} rad/s, {g('V_m_ss', '.4f')} V, "
                     f"{g('P_ss', '.4f')} W); settled: {s['droop_settled']}"
                     + ("" if s["t_fault"] is None else
                        f"; out of range at t = {s['t_fault']:.6g} s"))
    print("\n".join(lines), file=fh)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    import logging

    # zarr reads chunks in its own asyncio loop; when one read fails (a damaged chunk,
    # reported in one line) its sibling reads are dropped at exit, and asyncio would log
    # "Task was destroyed but it is pending!" for each of them
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)
    parser = _build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 2
        return args.func(args)
    except (UsageError, ParameterError, ValueError) as exc:  # incl. Spec/Scenario errors
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into head & co.
        return 0
    except OSError as exc:  # a full disk, a folder that vanished, a permission taken away
        where = f" ({printable(exc.filename)})" if exc.filename else ""
        why = printable(exc.strerror or exc, 160)
        print(f"{PROG}: failed: {why}{where}; files already written are kept", file=sys.stderr)
        return 1
    except Exception as exc:  # a bug or an environment problem: one line unless debugging
        if os.environ.get("HYBRID_INVERTER_DEBUG"):
            raise
        print(f"{PROG}: failed: {type(exc).__name__}: {exc} "
              "(set HYBRID_INVERTER_DEBUG=1 for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
