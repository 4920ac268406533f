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
"""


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
                     help="print the metrics and parameters as JSON on stdout")
    prog = sim.add_mutually_exclusive_group()
    prog.add_argument("--progress", dest="progress", action="store_true", default=None,
                      help="show a progress bar (default: only on a terminal, not in CI)")
    prog.add_argument("--no-progress", dest="progress", action="store_false")
    sim.set_defaults(func=_cmd_simulate)

    sw = sub.add_parser("sweep", help="run (or resume) a parameter sweep from a TOML spec",
                        description=SWEEP_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sw.add_argument("spec", metavar="SPEC", help="TOML sweep spec (see sweeps/)")
    sw.add_argument("--out", required=True, metavar="DIR", help="result store (a folder)")
    sw.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a fixed value of the spec (repeatable)")
    sw.add_argument("--overwrite", action="store_true",
                    help="replace an existing store (even one from another spec)")
    sw.add_argument("--engine", default="auto", choices=["auto", "xla", "numba"],
                    help="hot-loop engine (default: auto, numba on a CPU)")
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
                    help="run grids larger than the limit of 250,000 points")
    sw.add_argument("--json", action="store_true", help="print the summary as JSON")
    sw_prog = sw.add_mutually_exclusive_group()
    sw_prog.add_argument("--progress", dest="progress", action="store_true", default=None,
                         help="a progress bar (default: on a terminal; plain lines otherwise)")
    sw_prog.add_argument("--no-progress", dest="progress", action="store_false")
    sw.set_defaults(func=_cmd_sweep)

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
  {PROG} plot runs/quick
"""

PLOT_HELP = f"""\
Draw a sweep: 1-D as tracking error against the axis with the predicted cutoff dotted
(the paper's Fig. 5), 2-D as a heatmap of log10 tracking error with the predicted
boundary over it, 3-D as small multiples of 2-D slices.

example:
  {PROG} plot runs/quick --out quick.svg
"""


def _cmd_simulate(args) -> int:
    from . import io

    values = _parse_sets(args.set)
    if args.save_every is not None and args.save_every < 1:
        raise UsageError(f"--save-every {args.save_every}: must be an integer >= 1")
    from .params import Params

    params = Params.create(values)  # validates every value (ParameterError)
    out_dir = Path(args.out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"--out-dir {out_dir}: exists and is not a folder")
    stem = "simulate" if values else "fig3"
    trace_path = out_dir / (args.out or f"{stem}.nc")
    figure_path = None if args.no_figure else out_dir / (args.figure or f"{stem}.png")
    if figure_path is not None and figure_path.suffix.lower() not in _FIGURE_SUFFIXES:
        raise UsageError(f"--figure {figure_path}: must end in .png, .svg or .pdf")
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        io.check_trace_path(trace_path)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if figure_path is not None and not figure_path.parent.exists():
        raise UsageError(f"--figure {figure_path}: folder {str(figure_path.parent)!r} "
                         "does not exist")

    f_s = float(params.run.f_s)
    save_every = args.save_every or max(1, round(f_s / 1e4))

    from .simulate import simulate

    t0 = time.perf_counter()
    result = simulate(params, save_every=save_every, progress=args.progress)
    elapsed = time.perf_counter() - t0
    summary = result.summary()

    result.trace.attrs["hybrid_inverter_elapsed_s"] = elapsed
    io.write_trace(result.trace, trace_path)
    if figure_path is not None:
        import matplotlib

        matplotlib.use("Agg")
        from .plot import plot_convergence, save_figure

        fig, _, _ = plot_convergence(result.trace)
        tmp = figure_path.with_name(figure_path.name + ".partial" + figure_path.suffix)
        save_figure(fig, tmp)
        os.replace(tmp, figure_path)

    info = sys.stderr if args.json else sys.stdout
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_summary(summary, info)
    print(f"wrote {trace_path}" + (f" and {figure_path}" if figure_path else "")
          + f" ({summary['n_steps']:,} steps in {elapsed:.1f} s)", file=info)
    return 0 if summary["status"] == "ok" else 1


def _cmd_sweep(args) -> int:
    from . import spec as spec_mod
    from . import sweep as sweep_mod

    overrides = _parse_sets(args.set)
    if args.chunk_points is not None and args.chunk_points < 1:
        raise UsageError(f"--chunk-points {args.chunk_points}: must be an integer >= 1")
    if args.memory_budget is not None and not (0 < args.memory_budget < float("inf")):
        raise UsageError(f"--memory-budget {args.memory_budget:g}: must be a number of MiB > 0")
    if args.workers < 1:
        raise UsageError(f"--workers {args.workers}: must be an integer >= 1")
    spec = spec_mod.load_spec(args.spec, overrides=overrides)
    text = Path(args.spec).read_text(encoding="utf-8")
    t0 = time.perf_counter()
    try:
        summary = sweep_mod.run_sweep(
            spec, args.out, overwrite=args.overwrite, engine=args.engine,
            chunk_points=args.chunk_points or (
                sweep_mod.chunk_points_for_budget(args.memory_budget)
                if args.memory_budget else sweep_mod.DEFAULT_CHUNK_POINTS), yes=args.yes,
            progress=args.progress, spec_text=text, executor=args.executor,
            scheduler=args.scheduler, workers=args.workers)
    except KeyboardInterrupt:
        done = len(sweep_mod.SweepStore(args.out).done())
        print(f"{PROG}: interrupted with {done} chunk(s) stored in {args.out}; run the same "
              "command to resume", file=sys.stderr)
        return 130
    elapsed = time.perf_counter() - t0
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    _print_agreement(summary, spec, args.out, elapsed)
    return 0


def _print_agreement(summary: dict, spec, out, elapsed: float) -> None:
    conf = summary["agreement"]["confusion"]
    print(f"sweep {spec.name or spec.source}: {summary['n_points']:,} points "
          f"({' x '.join(f'{n} {k}' for k, n in zip(spec.axes, spec.shape, strict=True))}) "
          f"in {elapsed:.1f} s, engine {summary['engine']}, results in {out}")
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


def _cmd_plot(args) -> int:
    from . import sweep as sweep_mod

    store = Path(args.store)
    out = Path(args.out) if args.out else store / "map.png"
    if out.suffix.lower() not in _FIGURE_SUFFIXES:
        raise UsageError(f"--out {out}: must end in .png, .svg or .pdf")
    if not out.parent.exists():
        raise UsageError(f"--out {out}: folder {str(out.parent)!r} does not exist")
    try:
        ds = sweep_mod.open_sweep(store)
    except sweep_mod.SweepError as exc:
        raise UsageError(str(exc)) from None
    import matplotlib

    matplotlib.use("Agg")
    from .plot import plot_sweep, save_figure

    boundaries = None
    if "agreement" in ds.attrs:
        boundaries = json.loads(ds.attrs["agreement"])["boundaries"]
    if len(ds["tracking_error"].dims) > 3:
        raise UsageError(f"{store}: a {len(ds['tracking_error'].dims)}-D sweep cannot be drawn "
                         "(3 dimensions at most)")
    fig, _ = plot_sweep(ds.load(), boundaries=boundaries)
    tmp = out.with_name(out.name + ".partial" + out.suffix)
    save_figure(fig, tmp)
    os.replace(tmp, out)
    print(f"wrote {out}")
    return 0


def _print_summary(s: dict, fh) -> None:
    verdict = "predicted stable" if s["predicted_stable"] else "NOT predicted stable"
    lines = [
        f"R = {s['R']:g} ohm, L = {s['L']:g} H, C = {s['C']:g} F, V_DC = {s['V_DC']:g} V, "
        f"V_m = {s['V_m']:g} V, f = {s['f']:g} Hz, f_s = {s['f_s']:g} Hz, t_end = {s['t_end']:g} s",
        f"predicted margin V_m ||Gamma|| = {s['predicted_margin']:.4f} ({verdict})",
        f"tracking error (max |v_C - v_C_ref|, last period) = {s['tracking_error']:.6g} V",
        f"RMS error (last period)                           = {s['rms_error']:.6g} V",
        f"switchings = {s['switchings']:,} (mean {s['switching_frequency'] / 1e3:.1f} kHz), "
        f"peak |i_L| = {s['peak_i_L']:.4g} A, status = {s['status']}",
    ]
    print("\n".join(lines), file=fh)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    parser = _build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 2
        return args.func(args)
    except (UsageError, ParameterError, ValueError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug or an environment problem: one line unless debugging
        if os.environ.get("HYBRID_INVERTER_DEBUG"):
            raise
        print(f"{PROG}: failed: {type(exc).__name__}: {exc} "
              "(set HYBRID_INVERTER_DEBUG=1 for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
