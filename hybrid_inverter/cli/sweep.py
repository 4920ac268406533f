"""``sweep`` and ``plot``: grids into resumable stores, and their stability maps."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..model.params import PARAMETERS
from ..plot import plot_pareto, plot_sweep, save_figure
from ..sweeps import spec as spec_mod
from ..sweeps import sweep as sweep_mod
from ..util import jsonio, outputs
from ..util import toml as _toml
from ..util.text import printable
from ._common import FIGURE_SUFFIXES, PROG, UsageError, add_progress_flags, parse_sets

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
  {PROG} sweep --axis R=10:200:40 --axis V_m=100:1000:20:log --fixed t_end=2 --out runs/x
  {PROG} sweep quick --axis R=20,50 --save-spec quick_r.toml   # write the TOML only
  {PROG} sweep --verify runs/quick
  {PROG} sweep --resume runs/quick
  {PROG} plot runs/quick

Every chunk's completion record carries the checksums of what was written; resuming (and
--verify) checks them, and a missing or damaged chunk is computed again.  One process
writes a store at a time.  --overwrite replaces only a store (or an empty folder): a folder
holding anything the tool did not write is refused, never deleted.
"""


PLOT_HELP = f"""\
Draw a sweep: 1-D as tracking error against the axis with the predicted cutoff dotted
(the paper's Fig. 5), 2-D as a heatmap of the tracking error (a log colour scale) with
the predicted boundary over it, 3-D as small multiples of 2-D slices.  Titled by the
spec's name and its key parameters; --width sets the width for print.

examples:
  {PROG} plot runs/quick --out quick.svg
  {PROG} plot runs/quick --width single --out quick.pdf
"""


def register(sub) -> None:
    """Add the command's parser to ``sub``."""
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
    sw.add_argument("--axis", action="append", default=[], metavar="NAME=RANGE",
                    help="an axis of the grid (repeatable, in the order of the dimensions): "
                         "NAME=START:STOP:NUM, NAME=START:STOP:NUM:log or NAME=V1,V2,...; "
                         "with SPEC it replaces the spec's axis of that name or adds one")
    sw.add_argument("--fixed", action="append", default=[], metavar="NAME=VALUE",
                    help="a fixed value (repeatable; a per-inverter one as V1,V2,...); with "
                         "SPEC it replaces the spec's value or axis of that name")
    sw.add_argument("--name", default=None, help="the sweep's name (in its store and figures)")
    sw.add_argument("--save-spec", default=None, metavar="FILE",
                    help="write the equivalent TOML spec to FILE (without --out: only that)")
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
    add_progress_flags(sw, "a progress bar (default: on a terminal; plain lines otherwise)")
    sw.set_defaults(func=_cmd_sweep)

    pl = sub.add_parser("plot", help="draw the stability map of a sweep store",
                        description=PLOT_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    pl.add_argument("store", metavar="DIR", help="a sweep store written by 'sweep'")
    pl.add_argument("--out", default=None, metavar="FILE",
                    help="figure file, .png, .svg or .pdf (default: DIR/map.png, with "
                    "--pareto DIR/pareto.png)")
    pl.add_argument("--pareto", action="store_true",
                    help="the Pareto fronts of switching frequency against the error, per "
                    "f_s where f_s is an axis, instead of the map")
    pl.add_argument("--var", default="tracking_error", metavar="NAME",
                    help="the stored variable to draw (default tracking_error, with the "
                         "theorem's boundary; any other: switching_frequency, thd, "
                         "error_decay_rate, status, verdict, tracked, ...)")
    pl.add_argument("--x", default=None, metavar="AXIS",
                    help="the axis along x (default: the last)")
    pl.add_argument("--y", default=None, metavar="AXIS",
                    help="the axis along y of a 2-D or 3-D sweep (default: the one before "
                         "the last)")
    pl.add_argument("--sel", action="append", default=[], metavar="NAME=VALUE",
                    help="draw the slice at one grid value of an axis (repeatable; a store "
                         "of more than three dimensions needs it; load by its name)")
    pl.add_argument("--error", default="tracking_error",
                    choices=["tracking_error", "rms_error", "thd", "fundamental_error"],
                    help="the error of the Pareto front (default tracking_error)")
    pl.set_defaults(func=_cmd_plot)

    ex = sub.add_parser("export", help="write a sweep store's results as a CSV or Parquet "
                        "table", description=EXPORT_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    ex.add_argument("store", metavar="DIR", help="a sweep store written by 'sweep'")
    ex.add_argument("--format", default=None, choices=["csv", "parquet"],
                    help="table format (default: from --out's suffix, else csv)")
    ex.add_argument("--out", default=None, metavar="FILE",
                    help="the table (default DIR/metrics.csv or DIR/metrics.parquet)")
    ex.set_defaults(func=_cmd_export)


EXPORT_HELP = f"""\
Write a sweep store's results as a table: a row per grid point (C order), the axes first,
then every stored variable; status and verdicts as words (ok, converged, ...;
not_computed for a point not computed yet).  CSV (17 significant digits, the store's
title, history, source and spec as '#' lines) or Parquet (needs pyarrow; the store's
attributes in the file's metadata).

examples:
  {PROG} export runs/quick                          # runs/quick/metrics.csv
  {PROG} export runs/quick --format parquet --out quick.parquet
"""


def _cmd_export(args) -> int:

    fmt = args.format
    if fmt is None:
        suffix = Path(args.out).suffix.lower().lstrip(".") if args.out else ""
        fmt = suffix if suffix in sweep_mod.EXPORT_FORMATS else "csv"
    out = Path(args.out) if args.out else Path(args.store) / f"metrics.{fmt}"
    if out.suffix.lower() != f".{fmt}":
        raise UsageError(f"--out {printable(out)}: a {fmt} table must end in .{fmt}")
    outputs.check_target(out, "--out")
    rows = sweep_mod.export_store(args.store, out, fmt)
    print(f"wrote {printable(out)} ({rows:,} rows)")
    return 0


def _cmd_sweep(args) -> int:

    built = bool(args.axis or args.fixed or args.name is not None or args.save_spec)
    new_run = args.spec is not None or built
    modes = [m for m, v in (("SPEC --out DIR", new_run or None), ("--verify", args.verify),
                            ("--resume", args.resume)) if v is not None]
    if len(modes) != 1 or (args.out is not None and not new_run):
        raise UsageError("give one of: SPEC --out DIR, --axis ... --out DIR, --verify STORE, "
                         "--resume STORE (see --help)")
    if args.spec is None and built and not args.axis:
        raise UsageError("without SPEC, give the grid's axes: --axis NAME=START:STOP:NUM "
                         "(see --help)")
    if new_run and args.out is None and args.save_spec is None:
        raise UsageError("SPEC needs --out DIR, the result store (see --help)")
    if args.verify is not None:
        return _verify(args.verify, args.json)
    overrides = parse_sets(args.set)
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
        spec, text = _new_spec(args, overrides)
        if args.save_spec is not None:
            outputs.write_text(args.save_spec, text, "--save-spec")
            print(f"wrote {printable(args.save_spec)}")
            if out is None:
                return 0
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


def _new_spec(args, overrides):
    """The spec of a new run and its TOML text: SPEC as written, or the document built
    from SPEC (if any) and --axis, --fixed, --name
    (:func:`hybrid_inverter.sweeps.spec.spec_data`)."""

    if not (args.axis or args.fixed or args.name is not None or args.save_spec):
        spec = spec_mod.load_spec(args.spec, overrides=overrides)
        return spec, _toml.resolve(args.spec, "spec").read_text(encoding="utf-8")
    base, source = None, "command line"
    if args.spec is not None:
        path = _toml.resolve(args.spec, "spec")
        base, source = _toml.read_toml(path, spec_mod.SpecError, "spec"), str(path)
    data = spec_mod.spec_data(base, axes=args.axis, fixed=args.fixed, name=args.name)
    try:
        spec = spec_mod.parse_spec(data, overrides=overrides, source=source)
    except spec_mod.SpecError as exc:
        raise spec_mod.SpecError(f"{printable(source)}: {exc}") from None
    if overrides:  # --set values join the fixed ones in the text written
        data["fixed"].update({k: _fixed_text(k, v) for k, v in overrides.items()})
    header = (f"Written by {PROG} sweep from "
              + (f"{printable(args.spec)} with " if args.spec else "")
              + "the command line.")
    return spec, _toml.dumps(data, header=header)


def _fixed_text(name: str, value: float):

    info = PARAMETERS[name]
    return info.choices[int(value)] if info.choices is not None else value


def _verify(path, as_json: bool) -> int:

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


def _print_verdicts(v: dict | None, spec) -> None:
    if not v:
        return
    a = v["all"]
    agrees = ("n/a" if a["estimate_agrees"] is None
              else f"{100 * a['estimate_agrees']:.1f} %")
    print(f"Sampled-data verdicts (converged: error < {spec.tracked_below:g} V_m; lost: "
          f"DC + fundamental off by > {spec.lost_above:g} V_m or error growing x"
          f"{spec.growth:g}): {a['converged']} converged, {a['bounded']} bounded, "
          f"{a['lost']} lost" + (f", {a['not_computed']} not computed"
                                 if a["not_computed"] else "")
          + f"; the sampled-data estimate (not a bound) agrees at {agrees} of the "
          f"{a['n_estimated']} points it covers")
    for row in v.get("per_f_s", []):
        agrees = ("n/a" if row["estimate_agrees"] is None
                  else f"{100 * row['estimate_agrees']:.0f} %")
        pr = row["estimated"]
        print(f"  f_s = {row['f_s']:<10.4g} simulated {row['converged']:>3} converged "
              f"{row['bounded']:>3} bounded {row['lost']:>3} lost; estimated "
              f"{pr['converged']:>3} / {pr['bounded']:>3} / {pr['lost']:>3}; agree {agrees}")


def _print_agreement(summary: dict, spec, out, elapsed: float) -> None:
    conf = summary["agreement"]["confusion"]
    if summary.get("computed_chunks") == 0 and not summary["recomputed_chunks"]:
        print(f"every one of the {summary['n_chunks']} chunk(s) of {printable(out)} was already "
              "computed and verified: nothing to run (the summary is the store's)")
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
    print(f"  agreement {100 * conf['accuracy']:.1f} % of grid points"
          + (f" ({conf['not_covered']} points no theorem covers, left out: the decentralised "
             "law of parallel inverters, the feedforward law, nonlinear loads)"
             if conf.get("not_covered") else ""))
    for name, b in summary["agreement"]["boundaries"].items():
        if b["n_with_both_boundaries"] == 0:
            print(f"  along {name}: no line crosses both boundaries "
                  f"({b['n_empirical_only']} lose tracking with no predicted cutoff; of the "
                  f"{b['n_predicted_only']} with a predicted cutoff, "
                  f"{b['n_predicted_only_tracked_throughout']} keep tracking past it and "
                  f"{b['n_predicted_only_untracked_at_start']} do not track at their first "
                  f"point)")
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
    _print_verdicts(summary.get("verdicts"), spec)


def _cmd_plot(args) -> int:
    import numpy as np


    store = Path(args.store)
    out = Path(args.out) if args.out else store / ("pareto.png" if args.pareto else "map.png")
    if out.suffix.lower() not in FIGURE_SUFFIXES:
        raise UsageError(f"--out {printable(out)}: must end in .png, .svg or .pdf")
    outputs.check_target(out, "--out")
    ds = sweep_mod.open_sweep(store)
    status = np.asarray(ds["status"].values)
    computed = int(np.sum(status >= 0))
    if computed == 0:
        raise UsageError(f"{printable(store)}: no grid point is computed yet: run (or resume) "
                         "the sweep first")
    picks = {}
    for item in args.sel:
        name, eq, value = item.partition("=")
        if not eq or not name.strip() or not value.strip():
            raise UsageError(f"--sel {printable(item, 40)}: expected NAME=VALUE")
        if name.strip() in picks:
            raise UsageError(f"--sel {printable(name.strip(), 40)}: given twice")
        picks[name.strip()] = value.strip()
    try:
        ds = sweep_mod.select(ds, picks)
    except sweep_mod.SweepError as exc:
        raise UsageError(str(exc)) from None
    if args.pareto:
        return _plot_pareto(ds, store, out, args.error)
    n_dims = len(ds["tracking_error"].dims)
    if n_dims > 3:
        raise UsageError(f"{printable(store)}: a {n_dims}-D sweep cannot be drawn (3 "
                         f"dimensions at most): pick a value of {n_dims - 3} of its axes "
                         f"with --sel NAME=VALUE (axes: {', '.join(ds['tracking_error'].dims)})")
    if args.var not in ds.data_vars:
        names = ", ".join(sorted(n for n in ds.data_vars if ds[n].dims))
        raise UsageError(f"--var {printable(args.var, 40)}: not a variable of this store; "
                         f"its variables are {names}")
    ds = _arrange(ds, args.x, args.y)
    import matplotlib

    matplotlib.use("Agg")

    boundaries = None
    if "agreement" in ds.attrs and computed == status.size:
        boundaries = json.loads(ds.attrs["agreement"])["boundaries"]
    fig, _ = plot_sweep(ds, boundaries=boundaries, var=args.var)
    save_figure(fig, out)
    if computed < status.size:
        print(f"{PROG}: warning: {status.size - computed:,} of {status.size:,} points are not "
              "computed yet (blank in the figure)", file=sys.stderr)
    print(f"wrote {printable(out)}")
    return 0


def _arrange(ds, x: str | None, y: str | None):
    """The data set with its dimensions ordered (the rest, y, x) for --x / --y."""
    dims = list(ds["tracking_error"].dims)
    for flag, name in (("--x", x), ("--y", y)):
        if name is not None and name not in dims:
            raise UsageError(f"{flag} {printable(name, 40)}: not an axis of this sweep; its "
                             f"axes are {', '.join(dims)}")
    if y is not None and len(dims) < 2:
        raise UsageError("--y: a 1-D sweep has one axis, drawn along x")
    if x is not None and x == y:
        raise UsageError(f"--x and --y are both {x}: give two different axes")
    rest = [d for d in dims if d not in (x, y)]
    x = x if x is not None else rest.pop()
    if y is None and len(dims) >= 2:
        y = rest.pop()
    order = rest + ([y] if y is not None else []) + [x]
    return ds.transpose(*order)


def _plot_pareto(ds, store: Path, out: Path, error: str) -> int:
    if "switching_frequency" not in ds or error not in ds:
        raise UsageError(f"{printable(store)}: no {error} and switching_frequency to draw")
    import matplotlib

    matplotlib.use("Agg")

    fig, _, fronts = plot_pareto(ds, error=error)
    save_figure(fig, out)
    for f in fronts:
        group = ", ".join(f"{k} = {v:g}" for k, v in f["group"].items()) or "all points"
        corners = f["front"]
        if not corners:
            print(f"{group}: no usable point")
            continue
        ends = [corners[0], corners[-1]]
        print(f"{group}: {len(corners)} points on the front, from "
              + " to ".join(f"{c['rate'] / 1e3:,.1f} kHz at {c['error']:.4g}"
                            + " (" + ", ".join(f"{k} {v:g}" for k, v in c.items()
                                               if k not in ("rate", "error")) + ")"
                            for c in ends))
    print(f"wrote {printable(out)}")
    return 0
