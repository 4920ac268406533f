"""``simulate``: one system or a scheduled run, its trace, its figure and its metrics."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..core import metrics
from ..core.verdict import prediction_words
from ..layers import LAYERS
from ..model.params import MODEL_NAME, PARAMETERS, Params
from ..model.plant import load_named
from ..plot import plot_convergence, plot_droop, plot_schedule, run_title, save_figure
from ..sim import io
from ..sim.scenario import load_scenario, run_scenario
from ..sim.simulate import simulate
from ..util import checks, jsonio, outputs
from ..util.status import Status
from ..util.text import printable
from ._common import (
    FIGURE_SUFFIXES,
    PROG,
    UsageError,
    add_progress_flags,
    check_out_dir,
    param_table,
    parse_sets,
)

SIMULATE_HELP = f"""\
Simulate the half-bridge inverter under the hybrid switching law u = -sign(B^T P e),
sampled and switched at f_s with the exact zero-order-hold update.

With no options this is the paper's Fig. 3 experiment (Table I, v_C(0) = 70 V,
i_L(0) = 0 A, 4 s at 1 MHz): it writes fig3.png and the trace fig3.nc into the
current folder (or --out-dir) and prints the metrics.  With --set the default
names are simulate.png and simulate.nc.

parameters for --set NAME=VALUE:
{param_table()}

examples:
  {PROG} simulate
  {PROG} simulate --set R=60 --set t_end=1 --json
  {PROG} simulate --set V_m=800 --out-dir runs/above_cutoff --out trace.csv
  {PROG} simulate --scenario scenarios/fig4b_80.toml
  {PROG} simulate --set load=RL --set L_o=0.02 --set delay=1 --json
  {PROG} simulate --set R=150 --set V_m=200 --set t_end=2 --horizons 0.5,1,1.5

A scenario file holds [fixed] values and [[events]] (t, new plant values: load, R, L, C,
V_DC, L_o, C_o, r_L; new V_m / omega / f; controller = "updated", "fixed" or "estimated"); --set
overrides its [fixed] values.
"""


def register(sub) -> None:
    """Add the command's parser to ``sub``."""
    sim = sub.add_parser("simulate", help="simulate one system (default: the paper's Fig. 3)",
                         description=SIMULATE_HELP,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    sim.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                     help="override a parameter (repeatable)")
    sim.add_argument("--scenario", default=None, metavar="FILE",
                     help="a TOML schedule of load, reference and controller changes")
    sim.add_argument("--horizons", default=None, metavar="T1,T2,...",
                     help="also report the results at these times (s, increasing, in "
                          "(0, t_end)): the error over the period before each, its decay "
                          "rate, ...; the run is the same")
    sim.add_argument("--metrics", default=None, metavar="NAME,...",
                     help="also compute these metrics, which a run leaves out by default: "
                          + ", ".join(metrics.optional())
                          + " (the power quality of v_C against IEC 61000-2-2, the output "
                          "current's THD and crest factor, each segment's transient)")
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
    add_progress_flags(sim, "show a progress bar (default: only on a terminal, not in CI)")
    sim.set_defaults(func=_cmd_simulate)


def _cmd_simulate(args) -> int:

    values = parse_sets(args.set)
    if args.save_every is not None and args.save_every < 1:
        raise UsageError(f"--save-every {args.save_every}: must be an integer >= 1")

    scenario = None
    if args.scenario is not None:

        scenario = load_scenario(args.scenario, overrides=values)
        params = scenario.params()
    else:
        params = Params.create(values)  # validates every value (ParameterError)
    out_dir = check_out_dir(Path(args.out_dir))
    stem = Path(args.scenario).stem if scenario else ("simulate" if values else "fig3")
    trace_path = out_dir / (args.out or f"{stem}.nc")
    figure_path = None if args.no_figure else out_dir / (args.figure or f"{stem}.png")
    if figure_path is not None and figure_path.suffix.lower() not in FIGURE_SUFFIXES:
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


    wanted = None
    if args.metrics is not None:
        optional = metrics.optional()
        names = [n.strip() for n in args.metrics.split(",") if n.strip()]
        for name in names:
            if name not in optional:
                raise UsageError(f"--metrics {printable(name, 60)}: not a metric computed on "
                                 f"request: choose from {', '.join(optional)}")
        wanted = metrics.DEFAULT + tuple(names)
    horizons = None
    if args.horizons is not None:
        try:
            horizons = [float(v) for v in args.horizons.split(",")]
        except ValueError:
            raise UsageError(f"--horizons {printable(args.horizons, 60)}: must be times in "
                             "seconds, comma-separated (e.g. 0.5,1,2)") from None
        # (the times are checked by simulate / run_scenario, before anything runs)
    t0 = time.perf_counter()
    if scenario is not None:

        result = run_scenario(scenario, save_every=save_every, progress=args.progress,
                              horizons=horizons, metrics=wanted)
    else:
        result = simulate(params, save_every=save_every, progress=args.progress,
                          horizons=horizons, metrics=wanted)
    elapsed = time.perf_counter() - t0
    summary = result.summary()

    result.trace.attrs["hybrid_inverter_elapsed_s"] = elapsed
    io.write_trace(result.trace, trace_path)
    if figure_path is not None:
        import matplotlib

        matplotlib.use("Agg")

        if result.params.droop is not None:

            times = [e.t for e in scenario.events] if scenario is not None else []
            fig, _ = plot_droop(result.trace, t_event=times[0] if times else None,
                                omega_ss=summary["omega_ss"], V_m_ss=summary["V_m_ss"])
        elif scenario is not None and scenario.events:

            fig, _ = plot_schedule(result.trace, [e.t for e in scenario.events],
                                   segments=summary.get("segments"),
                                   title=run_title(result.trace, stem))
        else:
            fig, _, _ = plot_convergence(result.trace, title=run_title(result.trace, stem))
        save_figure(fig, figure_path, "--figure")

    info = sys.stderr if args.json else sys.stdout
    if args.json:
        print(jsonio.dumps(summary, indent=2))
    else:
        _print_summary(summary, info)
        if "segments" in summary:
            _print_segments(summary["segments"], info)
    print(f"wrote {printable(trace_path)}" + (f" and {printable(figure_path)}" if figure_path
                                               else "")
          + f" ({summary['n_steps']:,} steps in {elapsed:.1f} s)", file=info)
    return 0 if summary["status"] == "ok" else 1


def _print_segments(segments: list[dict], fh) -> None:
    """A scheduled run's segments, a line each: the plant values that change and the
    controller's model of them, the error over the segment's last period and the
    prediction for its plant with its controller (a model that is not the plant shows in
    the predicted offset and stability)."""

    keys = [k for k in segments[0] if k in MODEL_NAME or k in ("V_m", "f")]
    shown = [k for k in keys if len({seg.get(k) for seg in segments}) > 1
             or (k in MODEL_NAME and any(seg.get(k) != seg.get(MODEL_NAME[k])
                                         for seg in segments))] or ["R"]

    def num(v, fmt):
        return "n/a" if v is None else format(v, fmt)

    if all(seg["controller"] in ("start", "horizon") for seg in segments):  # no events
        print("at each horizon (over the reference period before it):", file=fh)
        for seg in segments:
            print(f"  t = {seg['t_end']:g} s: error {num(seg['tracking_error'], '.4g')} V "
                  f"(RMS {num(seg['rms_error'], '.4g')} V), decay rate "
                  f"{num(seg['error_decay_rate'], '.3g')} 1/s, "
                  f"{seg['verdict'] or 'no verdict'}", file=fh)
        return
    print("per segment (each over its own last reference period; the prediction for its "
          "plant with its controller's model):", file=fh)
    for i, seg in enumerate(segments):
        values = ", ".join(f"{k} = {seg[k]:g}" + (f" (model {seg[MODEL_NAME[k]]:g})"
                                                  if k in MODEL_NAME else "")
                           for k in shown if k in seg)
        if len({s["load"] for s in segments}) > 1:  # the load type changes
            values = f"load {seg['load']}" + (f", {values}" if values else "")
        pred = prediction_words(seg["theory_status"], seg["predicted_stable"])
        print(f"  {i}: {seg['t_start']:g} to {seg['t_end']:g} s, {seg['controller']}: "
              f"{values}; error {num(seg['tracking_error'], '.4g')} V "
              f"(RMS {num(seg['rms_error'], '.4g')} V, {seg['verdict'] or 'no verdict'}); "
              f"{pred}, margin {num(seg['predicted_margin'], '.4f')}, offset "
              f"{num(seg['predicted_offset'], '.4g')} V" + _transient_words(seg), file=fh)


def _transient_words(seg: dict) -> str:
    """A segment's transient (``--metrics peak_deviation,recovery_time``), in words."""
    out = ""
    if seg.get("peak_deviation") is not None:
        out += f"; peak deviation {seg['peak_deviation']:.3%} of V_m"
    if "recovery_time" in seg:  # None: inf, still outside the band at the segment's end
        rec = seg["recovery_time"]
        out += (f", within {metrics.BAND:.0%} after {rec * 1e3:.4g} ms" if rec is not None
                else f", not within {metrics.BAND:.0%} by the segment's end")
    return out


#: The metrics the summary's first lines word themselves; every other metric of the
#: registry (one registered later too) follows in one line, with its units.
_WORDED = ("tracking_error", "previous_error", "rms_error", "thd", "fundamental_error",
           "switchings", "switching_frequency", "peak_i_L", "status", "predicted_margin",
           "predicted_offset", "predicted_stable", "estimated_error_sampled",
           "estimated_verdict", "theory_status", "verdict", "certified_error_sampled",
           "certified_error_window")


def _certified_line(s: dict, g) -> str:
    """The certified bound's line (hybrid_inverter.model.certificate): a theorem's number,
    vacuous where it is not below V_m, none where it does not apply or gives nothing."""
    if s.get("certified_error_sampled") is None:
        return ("certified bound: none for this run (the argument does not apply or gives "
                "none: certify --sampled says why)")
    vacuous = s["certified_error_sampled"] >= s["V_m"]
    return (f"certified bound (proved) |v_C - v_C_ref| <= {g('certified_error_sampled', '.4g')}"
            f" V once entered; over the last period from this start <= "
            f"{g('certified_error_window', '.4g')} V"
            + (" (vacuous: not below V_m)" if vacuous else "")
            + "; the Lyapunov bound: certify --sampled adds sharper ones for the plain law")


def _print_summary(s: dict, fh) -> None:
    """A run's text summary: the run's values and the paper's metrics in words, the
    circuit (its load's line from the load registry), the law's parameters that differ from
    their defaults (from the parameter table), the other metrics of the registry, and each
    layer's own lines (:meth:`hybrid_inverter.core.layer.Layer.summary`)."""
    def g(name, fmt):  # summary() gives None for NaN / inf (JSON has neither)
        return "n/a" if s.get(name) is None else format(s[name], fmt)

    verdict = prediction_words(s["theory_status"], s["predicted_stable"])
    lines = [
        f"R = {s['R']:g} ohm, L = {s['L']:g} H, C = {s['C']:g} F, V_DC = {s['V_DC']:g} V, "
        f"V_m = {s['V_m']:g} V, f = {s['f']:g} Hz, f_s = {s['f_s']:g} Hz, t_end = {s['t_end']:g} s",
        f"predicted margin V_m ||Gamma|| = {g('predicted_margin', '.4f')} ({verdict}"
        + (f"; the controller's model is not the plant: predicted offset "
           f"{g('predicted_offset', '.4g')} V" if s.get("predicted_offset") else "") + ")",
        f"tracking error (max |v_C - v_C_ref|, last period) = {g('tracking_error', '.6g')} V",
        f"RMS error (last period)                           = {g('rms_error', '.6g')} V",
        f"sampled-data verdict: {s['verdict'] or 'not computed'} (period before the last: max "
        f"error {g('previous_error', '.4g')} V; fundamental off by "
        f"{g('fundamental_error', '.4g')} V; "
        + (f"the sampled-data estimate (not a bound) {g('estimated_error_sampled', '.4g')} V: "
           f"{s['estimated_verdict']})" if s["estimated_verdict"] else
           "no sampled-data estimate for this run)"),
        _certified_line(s, g),
        f"switchings = {s['switchings']:,} (mean {g('switching_frequency', ',.0f')} Hz), "
        f"peak |i_L| = {g('peak_i_L', '.4g')} A, THD of v_C = {g('thd', '.3%')}, "
        f"status = {s['status']}",
    ]
    extra = []
    load = load_named(s["load"])
    if load.name != "R":  # the load type and the values its circuit reads
        sized = s.get("sized", ())
        extra.append(f"load {load.name}" + "".join(
            f"{', ' if i else ': '}{v} = {s[v]:g} {PARAMETERS[v].unit}"
            + (" (sized)" if v in sized else "") for i, v in enumerate(load.values)))
        if not load.linear:
            extra.append(f"the controller's model: {load.model_load.name} with R_hat = "
                         f"{s['R_hat']:g} ohm")
    if s["r_L"]:
        extra.append(f"r_L = {s['r_L']:g} ohm")
    law = [f"{name} = {s[name]:g}" for name, info in PARAMETERS.items()
           if info.record == "law" and s.get(name) is not None and s[name] != info.default]
    if law:
        extra.append("law: " + ", ".join(law))
    if extra:
        lines.insert(1, "; ".join(extra))
    for status in Status:
        if status.label == s["status"] and status != Status.OK:
            lines.append(f"  {status.label}: {status.message}")
    others = [f"{m.name} = {g(m.name, '.6g')}" + (f" {m.units}" if m.units not in ("", "1")
                                                  else "")
              for m in metrics.REGISTRY.values() if m.name not in _WORDED and m.name in s]
    if others:
        lines.append("also: " + ", ".join(others))
    for kind in LAYERS:
        lines += kind.summary(s, g)
    print("\n".join(lines), file=fh)
