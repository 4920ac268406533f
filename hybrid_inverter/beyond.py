"""Beyond the paper in one run: the maps the paper does not draw, with a verdict per claim.

    hybrid-inverter reproduce --beyond            # the shipped specs' grids
    hybrid-inverter reproduce --beyond --quick    # coarser grids, the same horizons (CI)

Writes into ``--out-dir`` (default ``reproduce/``, beside the paper's report, whose files it
leaves alone) one PNG per map, ``report_beyond.md`` and ``report_beyond.json``, and the
sweeps' stores under ``stores/`` (one per shipped spec, named after it).  Each claim is a
finding of the README's sections beyond the paper (sampling rate and delay, dwell, Pareto
fronts, loads beyond R, fixed controllers, an unknown load, parallel inverters), stated
with the quantity measured, a criterion and a verdict computed from this run; nothing is
written by hand.
The rows, the markdown, the checks of the folder and the stores are
:mod:`hybrid_inverter.reproduce`'s.

``--quick`` runs each shipped spec on a coarser grid (the section names the axes; the
report lists every change, computed from the two specs).  The horizons stay the specs'
own: the physics is slow (A's eigenvalues -4 +/- 943j 1/s), 2 s from rest and 4 s from the
Fig. 3 start are what the error needs to settle into its band.

Adding a section
----------------
One function and one entry of :data:`SECTIONS`::

    def _my_section(ctx: Context) -> list[Claim]:
        run = ctx.sweep("my_spec", quick={"R": 9})       # a shipped spec; quick: 9 values
        ctx.figure(plot.plot_sweep(run.ds)[0], "my_spec.png")
        ctx.numbers["my_spec"] = {...}                    # into report_beyond.json
        ctx.note("a line under the section's heading in report_beyond.md")
        return [Claim("my map", "what is claimed", "what was measured", "the criterion",
                      holds, "my_spec.png")]

    SECTIONS = [..., Section("My section", _my_section, figures=("my_spec.png",),
                             stores=("my_spec",))]

The entry names every file and store the section writes, so that the whole folder is
checked before any work (a name not declared there is refused at run time).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import criteria
from .reproduce import Claim, render_markdown, sweep_into, write_report
from .reproduce import check_outputs as _check_outputs

__all__ = ["Section", "Context", "SweepRun", "SECTIONS", "SIZES", "REPORT", "output_files",
           "stores", "check_outputs", "reproduce_beyond"]

#: The report's files are REPORT.md and REPORT.json.
REPORT = "report_beyond"
#: Grid sizes: the shipped specs' (``full``), ``quick`` (each section's coarser grids),
#: ``tiny`` (the quick grids cut to each axis's two ends and 20 ms: for tests, where the
#: claims are computed but need not hold).
SIZES = ("full", "quick", "tiny")
#: The horizon of a tiny run (s).
TINY_T_END = 0.02
#: Fraction of V_m under which the tracking error counts as tracked (the specs' criterion).
TRACKED = 0.01


@dataclass(frozen=True)
class Section:
    """A part of the report: ``run(ctx)`` returns its claims; ``figures`` and ``stores``
    name everything it writes (checked before any section runs)."""

    title: str
    run: Callable[[Context], list[Claim]]
    figures: tuple[str, ...] = ()
    stores: tuple[str, ...] = ()


@dataclass(frozen=True)
class SweepRun:
    """A sweep of a section: the spec that ran, run_sweep's summary, the data set."""

    spec: Any
    summary: dict[str, Any]
    ds: Any


@dataclass
class Context:
    """What a section runs through: sweeps and figures into the folder, numbers, notes."""

    out: Path
    size: str = "full"
    numbers: dict[str, Any] = field(default_factory=dict)
    notes: dict[str, list[str]] = field(default_factory=dict)
    changes: list[str] = field(default_factory=list)  # what quick / tiny changed
    log: Callable[[str], None] = print
    section: Section | None = None

    def sweep(self, name: str, quick: dict[str, Any] | None = None) -> SweepRun:
        """Run the shipped spec ``name`` into ``stores/<its name>``; with ``quick`` sizes,
        its axes or fixed values replaced by ``quick``'s (an integer for a range axis keeps
        the range with that many values)."""
        from ._toml import read_toml, resolve
        from .spec import SpecError, parse_spec

        path = resolve(name, "spec")
        data = read_toml(path, SpecError, "spec")
        full = parse_spec(data, source=str(path))
        spec = full
        if self.size != "full" and quick:
            axes, fixed = dict(data["axes"]), dict(data.get("fixed", {}))
            for key, value in quick.items():
                if key not in axes:
                    fixed[key] = value
                elif isinstance(value, int) and isinstance(axes[key], dict):
                    axes[key] = {**axes[key], "num": value}
                else:
                    axes[key] = value
            spec = parse_spec({**data, "axes": axes, "fixed": fixed}, source=str(path))
        if self.size == "tiny":
            import dataclasses

            spec = dataclasses.replace(
                spec, axes={k: np.unique(v[[0, -1]]) for k, v in spec.axes.items()},
                fixed={**spec.fixed, "t_end": TINY_T_END},  # events halfway through it
                events=tuple(dataclasses.replace(e, t=TINY_T_END / 2) for e in spec.events))
            spec.validate_points()
        if self.section is None or spec.name not in self.section.stores:
            raise RuntimeError(f"store {spec.name!r} is not declared by its section")
        self.changes += _changes(full, spec)
        summary, ds = sweep_into(self.out, spec)
        return SweepRun(spec, summary, ds)

    def figure(self, fig, name: str) -> None:
        """Save ``fig`` as ``name`` in the folder (a file the section declares)."""
        from .plot import save_figure

        if self.section is None or name not in self.section.figures:
            raise RuntimeError(f"figure {name!r} is not declared by its section")
        save_figure(fig, self.out / name, "--out-dir")

    def note(self, line: str) -> None:
        """A line under the running section's heading in the markdown report."""
        self.notes.setdefault(self.section.title if self.section else "", []).append(line)


def _changes(full, spec) -> list[str]:
    """What a coarser spec changes against the shipped one, one line per value."""
    out = []
    for name, values in full.axes.items():
        used = spec.axes[name]
        if values.shape != used.shape or not np.array_equal(values, used):
            out.append(f"{spec.name}: {name} {_span(values)} -> {_span(used)}")
    for name in sorted(set(full.fixed) | set(spec.fixed)):
        if full.fixed.get(name) != spec.fixed.get(name):
            out.append(f"{spec.name}: {name} = {full.fixed.get(name, 'default')} -> "
                       f"{spec.fixed.get(name, 'default')}")
    return out


def _span(values) -> str:
    v = np.asarray(values)
    return f"{v.size} value{'s' if v.size != 1 else ''} ({v.min():.4g} to {v.max():.4g})"


def _V_m(spec) -> float:
    from .params import PARAMETERS

    return float(spec.fixed.get("V_m", PARAMETERS["V_m"].default))


def _along(ds, name: str, dims: tuple[str, ...]) -> np.ndarray:
    """A variable as an array with its dimensions in the order ``dims``."""
    return np.asarray(ds[name].transpose(*dims).values, dtype=np.float64)


_monotone = criteria.monotone


def _nearest(values, target: float) -> int:
    v = np.asarray(values, np.float64)
    return int(np.argmin(np.abs(np.log(v / target)))) if np.all(v > 0) else 0


def _max(a) -> float:
    """The largest finite value (NaN where there is none: no estimate, nothing run)."""
    a = np.asarray(a, np.float64)
    return float(a[np.isfinite(a)].max()) if np.isfinite(a).any() else math.nan


def _hz(f: float) -> str:
    return f"{f / 1e6:g} MHz" if f >= 1e6 else f"{f / 1e3:.4g} kHz"


def _pct(x) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.1f} %"


# -- sampling rate and delay ----------------------------------------------------------------

def _sampling_delay(ctx: Context) -> list[Claim]:
    from . import plot

    run = ctx.sweep("sampling_delay",
                    quick={"f_s": {"start": 1e4, "stop": 1e6, "num": 5, "scale": "log"}})
    ds, v = run.ds, run.summary["verdicts"]
    ctx.figure(plot.plot_sweep(ds)[0], "sampling_delay.png")
    dims = ("f_s", "delay")
    f_s, delay = np.asarray(ds["f_s"].values), np.asarray(ds["delay"].values)
    fe, fsw = _along(ds, "fundamental_error", dims), _along(ds, "switching_frequency", dims)
    per = [(r["f_s"], r["estimate_agrees"]) for r in v["per_f_s"]]
    cells, past = _estimate(ds, dims)
    falls, grows = _monotone(fe, 0, False), _monotone(fe, 1, True)
    d0 = int(np.argmin(delay))
    slope = criteria.loglog_slope(f_s, fe[:, d0])
    j = _nearest(f_s, 1e6)
    ctx.numbers["sampling_delay"] = {
        "verdicts": v, "estimate_within_one_cell": cells,
        "fundamental_error_falls_with_f_s": falls,
        "fundamental_error_grows_with_delay": grows, "slope_against_f_s": slope,
        "fundamental_error": fe.tolist(), "switching_frequency": fsw.tolist(),
        "f_s": f_s.tolist(), "delay": delay.tolist()}
    below = [f"{_hz(f)} ({_pct(a)})" for f, a in per if a is not None and a < 1]
    ctx.note("The sampled-data estimate's verdict against the simulated one, per f_s: "
             + ", ".join(f"{_hz(f)} {_pct(a)}" for f, a in per) + ".")
    return [
        _estimate_claim("sampling_delay", "over f_s x delay", v, cells, "sampling_delay.png",
                        below, past),
        Claim("sampling_delay", "what sampling costs, the fundamental error, scales as 1/f_s: "
              "it falls as f_s rises (at every delay) and grows with the delay (at every f_s)",
              f"log-log slope against f_s without delay {slope:.3f}; falls with f_s at every "
              f"delay: {'yes' if falls else 'no'}; grows with the delay at every f_s: "
              f"{'yes' if grows else 'no'}",
              "both strictly monotone over the whole grid; slope within 0.1 of -1 (the phasor "
              "estimate's error is proportional to (delay + 1) / f_s where omega / f_s << 1; "
              "0.1 tells that law from its neighbours, 1 / sqrt(f_s) at -0.5 or 1 / f_s^2 at "
              "-2, and allows the curvature at the grid's lowest f_s)",
              bool(falls and grows and abs(slope + 1) <= 0.1), "sampling_delay.png"),
        Claim("sampling_delay", "a delay also cuts the switching rate",
              f"at {_hz(f_s[j])}: " + ", ".join(f"{fsw[j, k] / 1e3:.4g} kHz (d = {d:g})"
                                               for k, d in enumerate(delay)),
              "the switching frequency falls strictly with the delay at every f_s",
              _monotone(fsw, 1, False), "sampling_delay.png"),
    ]


def _estimate(ds, dims) -> tuple[dict, dict]:
    """The sampled-data estimate's verdict against the simulated one on a map: within one
    cell where the bridge gives the input the reference needs (V_m ||Gamma_d|| <= 1), and
    the simulated classes past that cutoff, where the estimate says lost."""
    sim = _along(ds, "verdict", dims).astype(int)
    est = _along(ds, "estimated_verdict", dims).astype(int)
    past = _along(ds, "predicted_margin_sampled", dims) > 1.0
    cells = criteria.within_one_cell(sim, np.where(past, -1, est))
    from .verdict import Verdict

    beyond = {c.label: int(np.sum(past & (sim == c))) for c in Verdict}
    return cells, {"n": int(past.sum()), **beyond}


def _estimate_claim(name: str, over: str, v: dict, cells: dict, image: str,
                    below=None, past: dict | None = None) -> Claim:
    """The claim that the sampled-data estimate gives the simulated verdict below its
    cutoff, to within one grid cell (:func:`hybrid_inverter.criteria.within_one_cell`)."""
    counts = ", ".join(f"{v['all'][k]} {k}" for k in ("converged", "bounded", "lost"))
    where = ("; below 100 % at " + (", ".join(below) if below else "no f_s")
             if below is not None else "")
    beyond = ("" if not past or not past["n"] else
              f"; past the cutoff ({past['n']} points) it says lost")
    return Claim(
        name, "the sampled-data estimate (estimated_verdict: a phasor estimate, not a bound, "
        f"DESIGN 5.4) gives the simulated three-class verdict {over} below its cutoff "
        "(V_m ||Gamma_d|| <= 1), to within one grid cell",
        f"agrees at {_pct(cells['agree'])} of the {cells['n']} points below the cutoff "
        f"(simulated over the map: {counts}); {cells['off_boundary']} point(s) off by more "
        f"than one cell{where}{beyond}",
        "wherever the estimate differs, a neighbouring grid point has the simulated class "
        "it names: its boundary lies at most one cell off (the grid's resolution)",
        cells["holds"], image)


#: How closely a dwell of m "divides" the switching rate: rate(m) m / rate(1) within 2 %
#: of 1 wherever the loop is not lost: the word's precision, and far below what a dwell off
#: by one sample would show (m / (m + 1): 11 % off at m = 8, 50 % at m = 1).
DIVIDES_WITHIN = 0.02
#: The lead (3m - 2) for the dwell's fundamental error, to 10 % (a lead, not a theorem).
LEAD_WITHIN = 0.10


def _sampling_dwell(ctx: Context) -> list[Claim]:
    from . import plot
    from .verdict import Verdict

    run = ctx.sweep("sampling_dwell",
                    quick={"f_s": {"start": 1e4, "stop": 1e6, "num": 5, "scale": "log"},
                           "dwell": [1, 2, 4, 8]})
    ds = run.ds
    ctx.figure(plot.plot_sweep(ds)[0], "sampling_dwell.png")
    dims = ("f_s", "dwell")
    f_s, m = np.asarray(ds["f_s"].values), np.asarray(ds["dwell"].values)
    fsw, err = _along(ds, "switching_frequency", dims), _along(ds, "tracking_error", dims)
    fe, verdict = _along(ds, "fundamental_error", dims), _along(ds, "verdict", dims)
    lost = verdict == Verdict.LOST
    divides = criteria.divides_rate(fsw, m, ~lost, DIVIDES_WITHIN)
    rate_falls = _monotone(fsw, 1, False)
    err_grows = _monotone(np.where(lost, np.nan, err), 1, True)
    j, i = _nearest(f_s, 1e6), _nearest(f_s, 1e5)
    k1 = int(np.argmin(m))
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = fe[i] / fe[i, k1]
    lead = 3 * m - 2
    keep = ~lost[i] & np.isfinite(ratio)
    lead_holds = criteria.ratio_within(np.where(keep, ratio, np.nan), lead, LEAD_WITHIN)
    ctx.numbers["sampling_dwell"] = {
        "verdicts": run.summary["verdicts"], "switching_frequency": fsw.tolist(),
        "tracking_error": err.tolist(), "fundamental_error": fe.tolist(),
        "f_s": f_s.tolist(), "dwell": m.tolist(), "divides_rate": divides,
        "switching_falls_with_dwell": rate_falls, "error_grows_with_dwell": err_grows,
        "lead_f_s": float(f_s[i]), "lead_ratio": ratio.tolist()}
    n_lost = int(lost.sum())
    lost_at = f" (at f_s up to {_hz(f_s[np.any(lost, 1)].max())})" if n_lost else ""
    return [
        Claim("sampling_dwell", "a minimum dwell of m samples divides the switching rate by m "
              "(where the loop is not lost)",
              f"at {_hz(f_s[j])}: " + ", ".join(f"{fsw[j, k] / 1e3:.4g} kHz (m = {x:g})"
                                               for k, x in enumerate(m))
              + f"; rate(m) m / rate(1) off 1 by at most {_pct(divides['worst'])} over the "
              "points not lost",
              f"strictly falling in m at every f_s, and rate(m) m / rate(1) within "
              f"{100 * DIVIDES_WITHIN:g} % of 1 at every point not lost (a dwell of m + 1 "
              "samples would be 1 / (m + 1) off: 11 % at m = 8)",
              bool(rate_falls and divides["holds"]), "sampling_dwell.png"),
        Claim("sampling_dwell", "at the price of a larger error: the tracking error grows "
              "with m at every f_s (where the loop is not lost)",
              f"at {_hz(f_s[j])}: " + ", ".join(f"{err[j, k]:.3g} V (m = {x:g})"
                                               for k, x in enumerate(m))
              + f"; lost at {n_lost} of {lost.size} points{lost_at}",
              "strictly growing in m at every f_s, lost points left out",
              err_grows, "sampling_dwell.png"),
        Claim("sampling_dwell", "a lead for the theory (measured, not derived): the "
              "fundamental error with a dwell of m is (3m - 2) times the dwell-1 one",
              f"at {_hz(f_s[i])}: " + ", ".join(f"{ratio[k]:.3g} vs {lead[k]:g} (m = {x:g})"
                                               for k, x in enumerate(m) if keep[k]),
              f"within {100 * LEAD_WITHIN:g} % at f_s = 100 kHz, at every dwell not lost (the "
              "fundamental error: stable under a shift of the window, unlike the max)",
              lead_holds and math.isclose(f_s[i], 1e5, rel_tol=1e-9), "sampling_dwell.png"),
    ]


# -- Pareto fronts ----------------------------------------------------------------------------

def _pareto(ctx: Context) -> list[Claim]:
    from . import plot

    run = ctx.sweep("pareto_law", quick={"f_s": [1e5, 1e6], "hysteresis": [0.0, 1.0, 4.0, 8.0],
                                         "dwell": [1, 2, 4, 8]})
    ds = run.ds
    fig, _, fr = plot.plot_pareto(ds)
    ctx.figure(fig, "pareto_law.png")
    f_s = np.asarray(ds["f_s"].values)
    target = float(f_s[_nearest(f_s, 1e6)])
    limit = TRACKED * _V_m(run.spec)
    front = next((f["front"] for f in fr if f["group"].get("f_s") == target), [])
    plain = {"rate": math.nan, "error": math.nan}
    if 0.0 in ds["hysteresis"].values and 1.0 in ds["dwell"].values:
        p = ds.sel(f_s=target, hysteresis=0.0, dwell=1.0)
        plain = {"rate": float(p["switching_frequency"]), "error": float(p["tracking_error"])}
    gain = criteria.fewer_switchings(front, plain, limit, 4.0)
    best, factor = gain["best"], gain["factor"]
    better = criteria.dominated(front, plain)
    ctx.numbers["pareto_law"] = {"fronts": [{"group": f["group"], "front": f["front"]}
                                            for f in fr],
                                 "plain_law": plain, "f_s": target, "best_below_1pct": best,
                                 "fewer_switchings_factor": factor}

    def point(p):
        return (f"{p['rate'] / 1e3:.4g} kHz at {p['error']:.3g} V (h = {p['hysteresis']:g} A, "
                f"m = {p['dwell']:g})")

    for f in fr:
        ctx.note(f"Front at f_s = {_hz(f['group']['f_s'])}: "
                 + "; ".join(point(p) for p in f["front"]) + ".")
    shown = f"plain law {plain['rate'] / 1e3:.4g} kHz at {plain['error']:.3g} V"
    return [
        Claim("pareto_law", f"at Table I's f_s ({_hz(target)}) hysteresis or a dwell "
              "switches at least 4 times less than the plain law for a tracking error still "
              "below 1 % of V_m",
              f"{shown}; least switching below {limit:.3g} V: "
              + (f"{point(best)}, {factor:.3g} times fewer" if best else "none"),
              "a usable point (not lost) with error < 1 % of V_m at 1/4 of the plain law's "
              "switching frequency or less",
              gain["holds"] and math.isclose(target, 1e6), "pareto_law.png"),
        Claim("pareto_law", f"the plain law is not on the front at {_hz(target)}: a setting "
              "switches less and errs less",
              f"{shown}; " + (f"{point(better[-1])}" if better else "no point beats it"),
              "a usable point with both a lower switching frequency and a lower error",
              bool(better), "pareto_law.png"),
    ]


# -- loads beyond R --------------------------------------------------------------------------------

#: The load maps: spec, what it is, the axes coarsened by quick.
LOAD_MAPS = (("map_rl", "RL load, R x L_o", ("R", "L_o")),
             ("map_rlc", "RLC load, R x L_o at C_o = 352 uF (resonant with L_o at 60 Hz only "
              "at L_o = 20 mH)", ("R", "L_o")),
             ("map_rlc_co", "RLC load, R x C_o at L_o = 20 mH (resonant at C_o = 352 uF)",
              ("R", "C_o")))


def _loads(ctx: Context) -> list[Claim]:
    from . import plot

    claims = []
    for name, what, axes in LOAD_MAPS:
        run = ctx.sweep(name, quick=dict.fromkeys(axes, 12))
        ctx.figure(plot.plot_sweep(run.ds)[0], f"{name}.png")
        conf = run.summary["agreement"]["confusion"]
        v = run.summary["verdicts"]
        cells, past = _estimate(run.ds, axes)
        stable = conf["predicted_stable_and_tracked"] + conf["predicted_stable_not_tracked"]
        ran = _along(run.ds, "status", axes) >= 0
        sufficient = criteria.sufficient(_along(run.ds, "predicted_stable", axes) > 0.5,
                                         (_along(run.ds, "tracked", axes) > 0.5) | ~ran)
        ctx.numbers[name] = {"confusion": conf, "verdicts": v["all"],
                             "estimate_within_one_cell": cells,
                             "past_the_cutoff": past}
        image = f"{name}.png"
        claims += [
            Claim(name, f"Theorem 1, generalised to the {what.split(',')[0]}, is sufficient: "
                  "every point with V_m ||Gamma|| < 1 tracks",
                  f"{stable} of {run.spec.n_points} points predicted stable, "
                  f"{conf['predicted_stable_not_tracked']} of them not tracked; "
                  f"{conf['predicted_unstable_but_tracked']} tracked past the predicted edge "
                  f"(agreement {_pct(conf['accuracy'])})",
                  "no point predicted stable fails to track (and some are predicted stable)",
                  sufficient, image),
            _estimate_claim(name, f"over the {what}", v, cells, image, past=past),
            Claim(name, f"{what}: past the sampled cutoff (V_m ||Gamma_d|| > 1) the loop is "
                  "not lost: a clipped input loses little of these loads' fundamental (the "
                  "estimate says lost there: it does not cover the clipped loop)",
                  f"{past['n']} points past the cutoff: " + ", ".join(
                      f"{past[k]} {k}" for k in ("converged", "bounded", "lost")),
                  "some points past the cutoff, and none of them lost",
                  bool(past["n"] > 0 and past["lost"] == 0), image),
        ]
    return claims


# -- a fixed controller on other loads ----------------------------------------------------------

#: The fixed-controller sweeps (R_hat = 50 ohm against plant R), per load type.
FIXED_CONTROLLER = (("R", "fixed_controller_R"), ("RL", "fixed_controller_rl"),
                    ("RLC", "fixed_controller_rlc"))
#: How far the simulated error may stray from the predicted offset, in units of the law's
#: own sampling error (at R = R_hat): 1 by the triangle inequality, +10 % for the change of
#: the sampling error with the plant (measured: 0.35 V at 50 ohm, 0.34 to 0.39 V elsewhere).
OFFSET_WITHIN = 0.10
#: Grid loads the offset claim needs (a claim about "every load" on fewer is not one).
OFFSET_POINTS = 3


def _fixed_controller(ctx: Context) -> list[Claim]:
    from . import plot, style
    from .certify import empirical_range, fixed_controller_range
    from .params import Params
    from .status import Status
    from .verdict import Verdict

    claims, panels = [], {}
    for load, name in FIXED_CONTROLLER:
        # (quick: every 5 ohm; RL also inside its narrow certificate)
        run = ctx.sweep(name, quick={"R": 17} if load != "RL" else {
            "R": sorted([float(r) for r in range(10, 91, 5)] + [49.8, 50.2])})
        R_hat = float(run.spec.fixed["R_hat"])
        rng = fixed_controller_range(R_hat, params=Params.create(run.spec.fixed))
        emp = empirical_range(ctx.out / "stores" / run.spec.name, rng)
        ds = run.ds
        R = np.asarray(ds["R"].values)
        inside = (R > rng.R_min) & (R < rng.R_max)  # NaN ends (no P): nothing certified
        verdict, status = np.asarray(ds["verdict"].values), np.asarray(ds["status"].values)
        err = np.asarray(ds["tracking_error"].values, np.float64)
        fe = np.asarray(ds["fundamental_error"].values, np.float64)
        offset = np.asarray(ds["predicted_offset"].values, np.float64)
        stable = np.asarray(ds["predicted_stable"].values, bool)
        tracked = np.asarray(ds["tracked"].values, bool)
        lost = inside & ((verdict == Verdict.LOST) | (status != Status.OK))
        at_hat = np.isclose(R, R_hat)
        hat_ok = bool(at_hat.any() and tracked[at_hat].all() and inside[at_hat].all())
        worst = float(np.max(err[inside])) if inside.any() else math.nan
        own = float(fe[at_hat][0]) if at_hat.any() else math.nan
        settles = criteria.settles_at_offset(fe, offset, own, stable & (status == Status.OK),
                                             OFFSET_WITHIN, OFFSET_POINTS)
        cert_in_stable = criteria.sufficient(inside, stable)
        panels[f"{load} load, {style.quantity('R_hat', R_hat)}"] = ds.assign(
            certified_plant=(("R",), inside))
        cert = (f"({rng.R_min:.4g}, {rng.R_max:.4g})" if np.isfinite(rng.R_min) else "none")
        span = (f"[{emp['tracked_R_min']:g}, {emp['tracked_R_max']:g}]"
                if emp["tracked_R_min"] is not None else "none")
        ctx.numbers[name] = {"certified": rng.to_dict(), "empirical": emp,
                             "certified_lost": int(lost.sum()),
                             "settles_at_offset": settles, "own_error": own,
                             "certified_inside_predicted_stable": cert_in_stable,
                             "max_error_certified": worst,
                             "tracked_inside_certified": emp["tracked_not_certified"] == 0,
                             "certified_inside_tracked": emp["certified_not_tracked"] == 0}
        ctx.note(f"{load}: certified {cert} ohm, tracked {span} ohm on the grid; the tracked "
                 f"loads lie inside the certified range: "
                 f"{'yes' if emp['tracked_not_certified'] == 0 else 'no'} "
                 f"({emp['tracked_not_certified']} tracked outside it); the certified grid "
                 f"loads all track: {'yes' if emp['certified_not_tracked'] == 0 else 'no'} "
                 f"({emp['certified_not_tracked']} certified, not tracked).")
        claims.append(Claim(
            f"fixed controller, {load}", f"a controller fixed at R_hat = {R_hat:g} ohm on "
            f"the {load} load leaves the error the mismatch theory predicts: wherever the "
            "motion on its surface decays (predicted_stable), the fundamental error settles "
            "at predicted_offset",
            f"{settles['n']} grid loads predicted stable; |fundamental error - offset| at "
            f"most {settles['worst']:.3g} times the law's own error ({own:.3g} V at R_hat)",
            f"|error - offset| <= {1 + OFFSET_WITHIN:g} x the own error at every such load "
            f"(the two add as phasors: at most 1 x by the triangle inequality, "
            f"+{100 * OFFSET_WITHIN:g} % for its change with the plant), at "
            f"{OFFSET_POINTS} loads at least",
            settles["holds"], "fixed_controller.png"))
        claims.append(Claim(
            f"fixed controller, {load}", "its Lyapunov certificate (A(R)^T P_hat + P_hat A(R) "
            "< 0) is sufficient, not necessary: every certified load is predicted stable, "
            "the model's own load tracks",
            f"certified {cert} ohm ({int(inside.sum())} of {R.size} grid loads"
            + (f": {cert} is {100 * (rng.R_max / rng.R_min - 1):.2g} % wide"
               if inside.sum() < R.size and np.isfinite(rng.R_max) else "")
            + f"), predicted stable {int(stable.sum())}, tracked {span} ohm "
            f"({emp['tracked_not_certified']} tracked outside the certificate); certified "
            f"loads' error up to {worst:.3g} V, {int(lost.sum())} lost",
            f"the certified grid loads among the predicted-stable ones, {OFFSET_POINTS} at "
            "least; R_hat certified and tracked",
            bool(cert_in_stable and hat_ok and inside.sum() >= OFFSET_POINTS),
            "fixed_controller.png"))
    ctx.figure(plot.plot_sweeps_1d(panels, title=plot.sweep_title(
        ds, "A controller fixed at its model against the plant's load",
        ("R_hat", "V_m", "f_s", "t_end")))[0], "fixed_controller.png")
    ctx.note("Why the claims do not ask for one range inside the other: for a controller "
             "whose model is not the plant, A(R)^T P_hat + P_hat A(R) < 0 makes the error "
             "ultimately bounded (the model's mismatch drives it like a disturbance), not "
             "smaller than 1 % of V_m; and the certificate is only sufficient, so loads "
             "outside it may track. The lines above say which way each load type falls.")
    return claims


# -- an unknown load: the estimated controller ---------------------------------------------

#: Fig. 4 (c)'s sweep per controller (the event's mode): spec.
FIG4C = (("fixed", "fig4c"), ("updated", "fig4c_updated"), ("estimated", "fig4c_estimated"))


def _estimated(ctx: Context) -> list[Claim]:
    from . import paper, plot
    from .status import Status

    runs = {mode: ctx.sweep(name, quick={"events.0.R": 17}) for mode, name in FIG4C}
    ds = {mode: r.ds for mode, r in runs.items()}
    R = np.asarray(ds["fixed"]["events.0.R"].values)
    V_m = _V_m(runs["fixed"].spec)
    limit = TRACKED * V_m
    err = {m: np.asarray(d["tracking_error"].values, np.float64) for m, d in ds.items()}
    ok = {m: np.asarray(d["status"].values) == Status.OK for m, d in ds.items()}
    R_est = np.asarray(ds["estimated"]["R_estimated"].values, np.float64)
    with np.errstate(invalid="ignore"):
        rel = np.abs(R_est / R - 1)
    from .certify import fixed_controller_range

    cert = fixed_controller_range(50.0)
    data = {"R": R, "errors": err, "V_m": V_m, "certified_R_max": cert.R_max}
    fig, _, _ = plot.plot_fig4c(data, title=paper.fig4c_title(
        data, what="Fig. 4 (c), three controllers"))
    ctx.figure(fig, "fig4c_controllers.png")

    def tracked_span(m):
        t = R[ok[m] & (err[m] < limit)]
        return f"[{t.min():g}, {t.max():g}] ohm" if t.size else "none"

    fixed_lost = int(np.sum(~(ok["fixed"] & (err["fixed"] < limit))))
    # the RL load stepping its inductance
    rl = ctx.sweep("estimator_rl", quick={"events.0.L_o": [0.005, 0.04, 0.2]})
    L_after = np.asarray(rl.ds["events.0.L_o"].values)
    rl_err = np.asarray(rl.ds["tracking_error"].values, np.float64)
    rl_ok = np.asarray(rl.ds["status"].values) == Status.OK
    L_est = np.asarray(rl.ds["L_o_estimated"].values, np.float64)
    R_rl = float(rl.spec.fixed.get("R", 50.0))
    w = 2 * math.pi * 60.0
    with np.errstate(invalid="ignore"):
        L_rel = np.abs(L_est / L_after - 1)
        Z = R_rl + 1j * w * L_after  # the impedance the fit sees: L_o alone is ill-posed
        Z_rel = (np.abs(np.asarray(rl.ds["R_estimated"].values) + 1j * w * L_est - Z)
                 / np.abs(Z))
    # measurement noise
    nz = ctx.sweep("estimator_noise", quick={"noise_v": [0.0, 2.0, 20.0],
                                             "noise_i": [0.0, 1.0, 5.0]})
    ctx.figure(plot.plot_sweep(nz.ds)[0], "estimator_noise.png")
    dims = ("noise_v", "noise_i")
    nv, ni = np.asarray(nz.ds["noise_v"].values), np.asarray(nz.ds["noise_i"].values)
    n_err = _along(nz.ds, "tracking_error", dims)
    n_ok = _along(nz.ds, "status", dims) == Status.OK
    R_after = float(nz.spec.events[0].changes["R"])
    with np.errstate(invalid="ignore"):
        n_rel = np.abs(_along(nz.ds, "R_estimated", dims) / R_after - 1)
    low = ni <= 1.0
    n_tracked = n_ok & (n_err < limit)
    first_lost = [float(ni[k]) for k in range(ni.size) if not n_tracked[:, k].all()]
    ctx.numbers["estimated"] = {
        "R": R.tolist(), "tracking_error": {m: e.tolist() for m, e in err.items()},
        "R_estimated": R_est.tolist(), "R_relative_error_max": _max(rel),
        "rl": {"L_o": L_after.tolist(), "tracking_error": rl_err.tolist(),
               "L_o_estimated": L_est.tolist(), "impedance_relative_error": Z_rel.tolist()},
        "noise": {"noise_v": nv.tolist(), "noise_i": ni.tolist(),
                  "tracking_error": n_err.tolist(), "R_relative_error": n_rel.tolist()}}
    ctx.note("Error at 4 s per load after the step (V), fixed / updated / estimated: "
             + "; ".join(f"{r:g} ohm {err['fixed'][q]:.3g} / {err['updated'][q]:.3g} / "
                         f"{err['estimated'][q]:.3g}" for q, r in enumerate(R)) + ".")
    ctx.note("Noise map, error at 4 s (V) by noise_i (A), at the largest noise_v "
             f"({nv.max():g} V): " + ", ".join(f"{a:g} A {n_err[-1, k]:.3g}"
                                               for k, a in enumerate(ni)) + ".")
    return [
        Claim("Fig. 4 (c), estimated", "a controller never told of the load step, estimating "
              "the load from v_C and i_L once per period, tracks every load after it, as the "
              "updated controller does (where the fixed one loses some)",
              f"estimated: max error {_max(err['estimated']):.3g} V, tracked "
              f"{tracked_span('estimated')}; updated: max {_max(err['updated']):.3g} V, "
              f"tracked {tracked_span('updated')}; fixed: tracked {tracked_span('fixed')}, "
              f"{fixed_lost} of {R.size} loads not tracked",
              "estimated and updated below 1 % of V_m at every load; the fixed controller "
              "not tracked at some load",
              bool(criteria.all_below(err["estimated"], limit, ok["estimated"])
                   and criteria.all_below(err["updated"], limit, ok["updated"])
                   and fixed_lost > 0),
              "fig4c_controllers.png"),
        Claim("Fig. 4 (c), estimated", "the estimate converges to the load it was not told",
              f"R estimated at 4 s within {100 * _max(rel):.3g} % of the true R at "
              f"every load ({R.size} loads)",
              "within 1 % at every load", criteria.all_below(rel, 0.01),
              "fig4c_controllers.png"),
        Claim("estimator, RL load", "an RL load stepping its inductance: the estimator "
              "follows the load's impedance R + j omega L_o and the controller tracks",
              ", ".join(f"L_o {1e3 * L:g} mH: {e:.3g} V (impedance off {100 * z:.2g} %, "
                        f"L_o off {100 * d:.2g} %)"
                        for L, e, z, d in zip(L_after, rl_err, Z_rel, L_rel, strict=True)),
              "below 1 % of V_m and the impedance within 1 % at every step (L_o alone is "
              "ill-conditioned where omega L_o << R: 2 mH is 0.75 ohm beside 50)",
              bool(criteria.all_below(rl_err, limit, rl_ok) and criteria.all_below(Z_rel, 0.01)),
              ""),
        Claim("estimator, noise", "with Gaussian noise on the measured v_C and i_L the "
              "estimate stays close and tracking holds up to 1 A of noise on i_L, whatever "
              f"the noise on v_C (up to {nv.max():g} V)",
              f"R estimated within {100 * _max(n_rel):.3g} % over the map; tracked "
              f"at every noise_v for noise_i <= 1 A: "
              f"{'yes' if n_tracked[:, low].all() else 'no'}; first noise_i not tracked "
              f"everywhere: {f'{min(first_lost):g} A' if first_lost else 'none'}",
              "the estimate within 5 % everywhere and tracked (< 1 % of V_m) at every point "
              "with noise_i <= 1 A",
              bool(criteria.all_below(n_rel, 0.05) and n_tracked[:, low].all()),
              "estimator_noise.png"),
    ]


# -- parallel inverters --------------------------------------------------------------------

#: Mismatch within which the inverters are to share real power to 1 %: 10 %, a stock
#: inductor's tolerance (the grid's 405 and 495 uH).
MATCHED_WITHIN = 0.10
#: The filter mismatches of the droop's claims: within 20 % of L.
DROOP_MISMATCH_WITHIN = 0.2


def _parallel(ctx: Context) -> list[Claim]:
    import dataclasses

    from . import plot
    from ._toml import resolve
    from .scenario import load_scenario, run_scenario
    from .verdict import Verdict

    mm = ctx.sweep("parallel_mismatch", quick={"L.1": [300e-6, 405e-6, 450e-6, 495e-6,
                                                       600e-6, 900e-6]})
    ln = ctx.sweep("parallel_lines", quick={"L_line": [0.0, 1e-4, 1e-3, 1e-2]})
    V_m = _V_m(mm.spec)
    coord = mm.ds["coordination"]
    law = [coord.attrs["choices"][int(v)] for v in coord.values]
    L0 = float(mm.spec.fixed.get("L", 450e-6))
    L1 = np.asarray(mm.ds["L.1"].values)
    share = np.asarray(mm.ds["sharing_error"].values, np.float64)  # (L.1, law)
    circ = np.asarray(mm.ds["circulating_current"].values, np.float64)
    tracked = np.asarray(mm.ds["tracked"].values, bool)
    near = np.abs(L1 / L0 - 1) <= MATCHED_WITHIN + 1e-12
    worst = float(np.nanmax(share[near])) if near.any() else float("nan")
    below, above = L1 <= L0, L1 >= L0
    grows = all(_monotone(circ[below, c], 0, increasing=False)
                and _monotone(circ[above, c], 0, increasing=True) for c in range(len(law)))
    # the lines: the decentralised load voltage drops by the line, the centralised holds it
    Ll = np.asarray(ln.ds["L_line"].values)
    omega = 2 * math.pi * 60.0
    Z = float(ln.spec.fixed.get("R_line", 0.0)) + 1j * omega * Ll
    R_share = float(ln.spec.fixed["R"]) * 2  # equal shares of two inverters
    drop = V_m * np.abs(Z / (R_share + Z))
    fund = np.asarray(ln.ds["fundamental_error"].values, np.float64)
    dec, cen = law.index("decentralised"), law.index("centralised")
    drop_ok = criteria.matches_drop(fund[Ll > 0, dec], drop[Ll > 0],
                                    own=float(fund[Ll == 0, dec][0]) if np.any(Ll == 0)
                                    else math.nan, tol=OFFSET_WITHIN)
    ln_tracked = np.asarray(ln.ds["tracked"].values, bool)
    ln_circ = np.asarray(ln.ds["circulating_current"].values, np.float64)
    # Theorem 1 for the centralised law: on one node (the mismatch map), and with lines
    stable = np.asarray(mm.ds["predicted_stable"].values, bool)[:, cen]
    tracks = tracked[:, cen]
    ln_stable = np.asarray(ln.ds["predicted_stable"].values, bool)[:, cen]
    ln_err = np.asarray(ln.ds["tracking_error"].values, np.float64)[:, cen]
    ln_fund = fund[:, cen]  # (the fundamental: stable under a shift of the window)
    ln_verdict = np.asarray(ln.ds["verdict"].values)[:, cen]
    tracked_cen = ln_tracked[:, cen] & (Ll > 0)
    from_L = float(Ll[tracked_cen].min()) if tracked_cen.any() else math.nan
    ctx.figure(plot.plot_parallel(mm.ds, ln.ds, drop=drop)[0], "parallel_maps.png")
    # the load step
    scn = load_scenario(resolve("parallel_step", "scenario"))
    t_event = scn.events[0].t
    if ctx.size == "tiny":
        t_event = TINY_T_END / 2
        scn = dataclasses.replace(scn, values={**scn.values, "t_end": TINY_T_END},
                                  events=(dataclasses.replace(scn.events[0], t=t_event),))
    # one system's trace: the reference engine compiles in seconds, numba's trace kernel for
    # two inverters in tens of seconds (nothing else here runs a trace)
    res = run_scenario(scn, save_every=20, engine="xla")
    period = 2 * math.pi / omega
    tr = res.trace
    t = np.asarray(tr["t"].values)
    v = np.asarray(tr["v_C"].values)
    C = [float(scn.params().plant.C), float(scn.params().parallel.C_1)]
    dv = np.gradient(v, t)
    currents = {f"inverter {q + 1}": np.asarray(tr[n].values)
                for q, n in enumerate(("i_L", "i_L.1"))}
    outputs = {name: i - C[q] * dv for q, (name, i) in enumerate(currents.items())}
    fig, _ = plot.plot_parallel_step(
        t, v, outputs, currents, t_event=t_event, period=period,
        title=plot.run_title(tr, "Two inverters take up a load step",
                             ("L", "L.1", "R", "r_L", "coordination", "V_m", "f_s")))
    ctx.figure(fig, "parallel_step.png")

    def power(name, t0):  # mean of v_C i_L over the last whole period before t0
        w = (t > t0 - period) & (t <= t0)
        return float(np.mean(v[w] * np.asarray(tr[name].values)[w]))

    before = [power(n, t_event) for n in ("i_L", "i_L.1")]
    after = [power(n, float(t[-1])) for n in ("i_L", "i_L.1")]
    ratio = [a / b for a, b in zip(after, before, strict=True)]
    m = res.metrics
    step_err = float(m["tracking_error"])
    step_share = float(m["sharing_error"])
    ctx.numbers["parallel"] = {
        "mismatch": {"L.1": L1.tolist(), "laws": law, "sharing_error": share.tolist(),
                     "circulating_current": circ.tolist(), "tracked": tracked.tolist()},
        "lines": {"L_line": Ll.tolist(), "fundamental_error": fund.tolist(),
                  "line_drop": drop.tolist(), "circulating_current": ln_circ.tolist(),
                  "tracked": ln_tracked.tolist()},
        "step": {"power_before": before, "power_after": after, "tracking_error": step_err,
                 "sharing_error": step_share}}
    ctx.note(f"mismatch map: L.1 {_span(L1 * 1e6)} uH against L = {L0 * 1e6:g} uH, "
             f"{', '.join(law)}; lines map: L_line {_span(Ll)} H with L.1 = 540 uH")
    ctx.note("fundamental circulating current with lines (A), decentralised: "
             + ", ".join(f"{c:.3g}" for c in ln_circ[:, dec]) + "; centralised: "
             + ", ".join(f"{c:.3g}" for c in ln_circ[:, cen]) + " (L_line = "
             + ", ".join(f"{x:g}" for x in Ll) + " H)")
    return [
        Claim("parallel_mismatch", f"with the second inverter's L within "
              f"{100 * MATCHED_WITHIN:g} % of the first's, both laws share the real power "
              "as intended within 1 % and track",
              f"largest sharing error {_pct(worst)} over the {int((near & (L1 != L0)).sum())} "
              f"mismatches within {100 * MATCHED_WITHIN:g} % on the grid ("
              + ", ".join(f"{x * 1e6:g}" for x in L1[near & (L1 != L0)]) + f" uH) and the "
              f"matched pair, x {len(law)} laws; tracked: {int(tracked[near].sum())} of "
              f"{int(tracked[near].size)}",
              "sharing error < 1 % and every such point tracked",
              bool(criteria.all_below(share[near], 0.01) and tracked[near].all()
                   and (near & (L1 != L0)).any()),
              "parallel_maps.png"),
        Claim("parallel_mismatch", "the sharing error grows with the filter mismatch, either "
              "way", "sharing error " + ", ".join(
                  f"{_pct(_max(share[q]))} at {x * 1e6:g} uH" for q, x in enumerate(L1)),
              "monotone in |L.1 - L| on both sides, for both laws",
              bool(all(_monotone(share[below, c], 0, increasing=False)
                       and _monotone(share[above, c], 0, increasing=True)
                       for c in range(len(law)))), "parallel_maps.png"),
        Claim("parallel_mismatch", "the fundamental current circulating between the bridges "
              "grows with the filter mismatch, either way",
              f"circulating current {_max(circ[np.argmin(np.abs(L1 - L0))]):.3g} A at "
              f"L.1 = L, {_max(circ[0]):.3g} A at {L1[0] * 1e6:.0f} uH, "
              f"{_max(circ[-1]):.3g} A at {L1[-1] * 1e6:.0f} uH",
              "monotone in |L.1 - L| on both sides, for both laws", bool(grows),
              "parallel_maps.png"),
        Claim("parallel_mismatch", "on one node, Theorem 1 carries over to the centralised "
              "law of two inverters (V_m ||Gamma_j|| < 1 for each j): every point predicted "
              "stable tracks", f"{int(stable.sum())} of {stable.size} centralised points "
              f"predicted stable, {int((stable & ~tracks).sum())} of them not tracked",
              "no point predicted stable fails to track (and some are predicted stable)",
              criteria.sufficient(stable, tracks), "parallel_maps.png"),
        Claim("parallel_lines", "each decentralised law holds its own capacitor: the load's "
              "voltage is off by the line's drop V_m |Z_line / (R / s + Z_line)|",
              f"|fundamental error - drop| at most {drop_ok['worst']:.3g} V (drop "
              f"{_span(drop)} V over L_line {_span(Ll)} H; the law's own error without a "
              f"line {float(fund[Ll == 0, dec][0]) if np.any(Ll == 0) else math.nan:.3g} V)",
              f"within {1 + OFFSET_WITHIN:g} x the law's own error at every line (drop and "
              "own error add as phasors)", drop_ok["holds"], "parallel_maps.png"),
        Claim("parallel_lines", "with lines the continuous-time theorem holds the centralised "
              "law stable at every line, but sampled at 1 MHz it loses accuracy as the lines "
              "shorten: bounded, not lost, and tracking at the longer lines",
              f"predicted stable at {int(ln_stable.sum())} of {Ll.size} lines; fundamental "
              "error " + ", ".join(f"{e:.3g}" for e in ln_fund[Ll > 0]) + " V (max error "
              + ", ".join(f"{e:.3g}" for e in ln_err[Ll > 0]) + " V) at L_line = "
              + ", ".join(f"{x:g}" for x in Ll[Ll > 0]) + " H; verdicts "
              + ", ".join(Verdict(int(x)).label if x >= 0 else "none"
                          for x in ln_verdict[Ll > 0])
              + f"; tracked (< {100 * TRACKED:g} % of V_m) from {from_L * 1e3:g} mH on",
              "predicted stable everywhere; the fundamental error falls strictly as L_line "
              "grows; no point lost; tracked at every line from the first tracked on, the "
              "longest included",
              bool(ln_stable.all() and _monotone(ln_fund[Ll > 0], 0, increasing=False)
                   and not np.any(ln_verdict == 2) and tracked_cen[-1]
                   and np.all(tracked_cen[Ll >= from_L])), "parallel_maps.png"),
        Claim("parallel_step", "two inverters take up a load step together: each one's "
              "power doubles with the load (R 50 -> 25 ohm), shared and tracked",
              f"power after / before: {ratio[0]:.3f} and {ratio[1]:.3f}; at the end "
              f"sharing error {_pct(step_share)}, tracking error {step_err:.3g} V",
              f"each ratio within 5 % of 2, sharing error < 1 %, error < "
              f"{100 * TRACKED:g} % of V_m",
              bool(criteria.ratio_within(ratio, [2.0, 2.0], 0.05)
                   and criteria.all_below([step_share], 0.01)
                   and criteria.all_below([step_err], TRACKED * V_m)),
              "parallel_step.png"),
    ]


#: Where two inverters count as synchronised (sharing one frequency and the load) and as
#: having lost the load: the tracking error's fraction of V_m (the verdict's lost_above),
#: and the fundamental circulating current (A) below which they share: 0.05 A, 2 % of each
#: inverter's 2.5 A RMS share of the 25 ohm load (shared pairs circulate 0.01 to 0.02 A).
LOST = 0.5
SHARED_CIRCULATING = 0.05
#: Circulating current (A) below which two droops count as synchronised at all: 1 A lies
#: between the classes the sign map has, 0.2 A at most for a synchronised pair settled
#: away from the switch and over 100 A for a pair that lost the load.
SYNC_CIRCULATING = 1.0
#: The precision of the predicted switch of the synchronising sign (a fraction of the
#: critical line inductance): lines within it are reported, not judged.
SWITCH_BAND = 0.10


def _parallel_droop(ctx: Context) -> list[Claim]:
    from . import circuits, plot
    from .params import Params

    gains = ctx.sweep("parallel_droop", quick={"k_p": [-1e-4, 0.0, 1e-4],
                                               "L.1": [360e-6, 540e-6]})
    lines = ctx.sweep("parallel_droop_lines", quick={"L_line": [2e-3, 2.5e-3, 3.2e-3,
                                                                 3.5e-3]})
    V_m = _V_m(gains.spec)
    fixed = gains.spec.fixed
    # the law's output impedance (the matched pair's) and the line that makes it inductive
    p = Params.create(n_inverters=2, R=float(fixed["R"]), r_L=float(fixed["r_L"])).flat()
    Z_o = complex(circuits.output_impedance(p, 2)[0, 0])
    L_crit = float(circuits.critical_line_inductance(p, 2)[0, 0])
    ctx.figure(plot.plot_parallel_droop(gains.ds, lines.ds, critical=L_crit,
                                        lost_above=LOST * V_m)[0], "parallel_droop.png")
    g = gains.ds.transpose("k_p", "L.1", "L_line")
    k_p = np.asarray(g["k_p"].values)
    L0 = float(fixed.get("L", 450e-6))
    L1 = np.asarray(g["L.1"].values)
    Ll = np.asarray(g["L_line"].values)
    err = np.asarray(g["tracking_error"].values, np.float64)
    share = np.asarray(g["droop_sharing_error"].values, np.float64)
    plain = np.asarray(g["sharing_error"].values, np.float64)
    circ = np.asarray(g["circulating_current"].values, np.float64)
    near = np.abs(L1 / L0 - 1) <= DROOP_MISMATCH_WITHIN + 1e-12
    lost = err > LOST * V_m

    def shared(sel):  # every point within 1 % of the closed form, little circulating
        return criteria.shares_as_predicted(share, circ, lost, sel, 0.01, SHARED_CIRCULATING)

    strong = np.abs(k_p) >= 1e-4
    node, through = Ll == 0, Ll > 0
    # mismatched filters (matched ones stay exactly in step: a symmetric equilibrium that
    # nothing perturbs, stable or not)
    mism = near & ~np.isclose(L1, L0)
    rev = (k_p[:, None, None] < 0) & strong[:, None, None] & mism[None, :, None]
    conv = (k_p[:, None, None] > 0) & strong[:, None, None] & mism[None, :, None]
    on_node, on_lines = node[None, None, :], through[None, None, :]
    # the droop corrects what the mismatch alone shares wrongly (k_p = 0, no droop)
    zero = k_p == 0
    best = np.where(rev & on_node | conv & on_lines, plain, np.nan)
    better = bool(zero.any() and mism.any() and criteria.smaller_everywhere(
        np.nanmax(best[:, mism, :], axis=0), plain[zero][0][mism, :]))
    # the sign that synchronises against the line inductance
    ln = lines.ds.transpose("k_p", "L_line")
    kl = np.asarray(ln["k_p"].values)
    Lv = np.asarray(ln["L_line"].values)
    l_err = np.asarray(ln["tracking_error"].values, np.float64)
    l_circ = np.asarray(ln["circulating_current"].values, np.float64)
    sync = (l_err < LOST * V_m) & (l_circ < SYNC_CIRCULATING)
    switch = criteria.sign_switch(sync, kl, Lv, L_crit, SWITCH_BAND)
    band = np.abs(Lv / L_crit - 1) <= SWITCH_BAND
    ctx.numbers["parallel_droop"] = {
        "output_impedance": [Z_o.real, Z_o.imag], "critical_line_inductance": L_crit,
        "gains": {"k_p": k_p.tolist(), "L.1": L1.tolist(), "L_line": Ll.tolist(),
                  "sharing_error": plain.tolist(), "droop_sharing_error": share.tolist(),
                  "circulating_current": circ.tolist(), "tracking_error": err.tolist()},
        "lines": {"k_p": kl.tolist(), "L_line": Lv.tolist(), "tracking_error": l_err.tolist(),
                  "circulating_current": l_circ.tolist(), "synchronised": sync.tolist()}}
    ctx.note(f"the decentralised law's output impedance Z_o = {Z_o.real:.4f} "
             f"{Z_o.imag:+.4f}j ohm ({math.degrees(math.atan2(Z_o.imag, Z_o.real)):.1f} deg): "
             f"capacitive, inductive through a line above {L_crit * 1e3:.3g} mH")
    ctx.note(f"gain map: k_p {_span(k_p)} (rad/s)/W x L.1 {_span(L1 * 1e6)} uH x L_line "
             f"{_span(Ll)} H; sign map: k_p {_span(kl)} x L_line {_span(Lv)} H")

    def pct(a) -> str:
        return _pct(float(np.nanmax(a))) if np.size(a) else "n/a"

    return [
        Claim("parallel_droop", "the hybrid law's output impedance is capacitive (about 1 / "
              "(j omega C)): on one node the reversed droop (k_p < 0) shares the load as its "
              f"closed form says at the {int(mism.sum())} filter mismatches within 20 % on "
              "the grid (L.1 = " + ", ".join(f"{x * 1e6:g}" for x in L1[mism]) + " uH), the "
              "conventional one (k_p > 0) loses the load there",
              f"Z_o = {Z_o.real:.3f} {Z_o.imag:+.3f}j ohm; k_p <= -1e-4: sharing off the "
              f"closed form by at most {pct(share[rev & on_node])}, circulating at most "
              f"{_max(circ[rev & on_node]):.3g} A; k_p >= 1e-4: {int(lost[conv & on_node].sum())}"
              f" of {int((conv & on_node).sum())} points lost (error "
              f"{_span(err[conv & on_node])} V)",
              f"Im Z_o < 0; reversed: < 1 % and < {SHARED_CIRCULATING:g} A, tracked; "
              f"conventional: every point's error > {LOST:g} V_m",
              bool(Z_o.imag < 0 and shared(rev & on_node)
                   and np.all(lost[conv & on_node])), "parallel_droop.png"),
        Claim("parallel_droop", "through "
              + ", ".join(f"{x * 1e3:g}" for x in Ll[through]) + " mH lines (the critical "
              f"inductance: {L_crit * 1e3:.3g} mH) it is the other way round: the "
              "conventional droop shares as its closed form says, the reversed one loses the "
              "load",
              f"k_p >= 1e-4: sharing off the closed form by at most "
              f"{pct(share[conv & on_lines])}, circulating at most "
              f"{_max(circ[conv & on_lines]):.3g} A; k_p <= -1e-4: "
              f"{int(lost[rev & on_lines].sum())} of {int((rev & on_lines).sum())} lost",
              f"conventional: < 1 % and < {SHARED_CIRCULATING:g} A, not lost; reversed: "
              f"every point's error > {LOST:g} V_m",
              bool(np.all(Ll[through] > L_crit) and shared(conv & on_lines)
                   and np.all(lost[rev & on_lines])), "parallel_droop.png"),
        Claim("parallel_droop", "the synchronising droop corrects the sharing a filter "
              "mismatch spoils without droop",
              "largest sharing error with the synchronising droop "
              f"{pct(best[:, mism, :])}, without droop (k_p = 0) "
              f"{pct(plain[zero][0][mism, :]) if zero.any() else 'n/a'} (mismatched "
              "filters, both circuits)",
              "smaller at every mismatched filter, on one node and through lines",
              better, "parallel_droop.png"),
        Claim("parallel_droop_lines", "which sign synchronises switches at the line inductance "
              f"where the output turns inductive, -Im(Z_o) / omega = {L_crit * 1e3:.3g} mH, "
              f"predicted from the law's gains, to within {100 * SWITCH_BAND:g} %",
              f"synchronised (error < {LOST:g} V_m, circulating < {SYNC_CIRCULATING:g} A): "
              + "; ".join(f"k_p = {k:g} at L_line = "
                          + (", ".join(f"{x * 1e3:g}" for x in Lv[sync[c]]) or "none")
                          + " mH" for c, k in enumerate(kl))
              + (f"; inside the band ({', '.join(f'{x * 1e3:g}' for x in Lv[band])} mH) "
                 "circulating currents " + ", ".join(
                     f"{l_circ[c, q]:.2g}" for c in range(kl.size)
                     for q in np.flatnonzero(band)) + " A (the droop is slow near the switch)"
                 if band.any() else ""),
              f"k_p < 0 synchronises at every line below {1 - SWITCH_BAND:g} L_crit (up to "
              f"{switch['below'] * 1e3:.3g} mH here) and at none above {1 + SWITCH_BAND:g} "
              f"L_crit (from {switch['above'] * 1e3:.3g} mH), k_p > 0 the other way round "
              f"(the critical inductance comes from the linearised output impedance: "
              f"{100 * SWITCH_BAND:g} % is the claim's precision)", switch["holds"],
              "parallel_droop.png"),
    ]


#: The report's sections, in order: one function and one entry each (see the module's
#: docstring).
SECTIONS: list[Section] = [
    Section("Sampling rate and delay", _sampling_delay, ("sampling_delay.png",),
            ("sampling_delay",)),
    Section("A minimum dwell", _sampling_dwell, ("sampling_dwell.png",), ("sampling_dwell",)),
    Section("Fewer switchings for a little error: Pareto fronts", _pareto, ("pareto_law.png",),
            ("pareto_law",)),
    Section("Loads beyond R: the generalised predictions", _loads,
            tuple(f"{m[0]}.png" for m in LOAD_MAPS), tuple(m[0] for m in LOAD_MAPS)),
    Section("A fixed controller on other loads: certified and tracked", _fixed_controller,
            ("fixed_controller.png",), tuple(s for _, s in FIXED_CONTROLLER)),
    Section("An unknown load: the estimated controller", _estimated,
            ("fig4c_controllers.png", "estimator_noise.png"),
            tuple(s for _, s in FIG4C) + ("estimator_rl", "estimator_noise")),
    Section("Parallel inverters sharing a load", _parallel,
            ("parallel_maps.png", "parallel_step.png"),
            ("parallel_mismatch", "parallel_lines")),
    Section("Parallel inverters with droop", _parallel_droop, ("parallel_droop.png",),
            ("parallel_droop", "parallel_droop_lines")),
]


def output_files(sections=None) -> tuple[str, ...]:
    """Every file a run writes into its folder (the sections' figures, the report)."""
    sections = SECTIONS if sections is None else sections
    return tuple(f for s in sections for f in s.figures) + (f"{REPORT}.json", f"{REPORT}.md")


def stores(sections=None) -> tuple[str, ...]:
    """Every sweep store a run writes under stores/."""
    sections = SECTIONS if sections is None else sections
    return tuple(name for s in sections for name in s.stores)


def check_outputs(out_dir: str | os.PathLike, sections=None) -> None:
    """Refuse, before any work, a folder where a run would replace what it did not write."""
    _check_outputs(out_dir, output_files(sections), stores(sections))


def reproduce_beyond(out_dir: str | os.PathLike = "reproduce", *, quick: bool = False,
                     size: str | None = None, sections=None, log=print) -> dict[str, Any]:
    """Run every section, write the figures and the report; return the report as a dict.

    Args:
        quick: the coarser grids (``size="quick"``); ``size`` overrides it (:data:`SIZES`).
        sections: the sections to run (default :data:`SECTIONS`).
    """
    import matplotlib

    matplotlib.use("Agg")
    from .checks import one_of

    size = size if size is not None else ("quick" if quick else "full")
    one_of("size", size, SIZES)
    sections = SECTIONS if sections is None else list(sections)
    out = Path(out_dir)
    check_outputs(out, sections)
    ctx = Context(out=out, size=size, log=log)
    claims: list[Claim] = []
    elapsed: dict[str, float] = {}
    t_start = time.perf_counter()
    for sec in sections:
        log(f"reproduce --beyond: {sec.title} ({time.perf_counter() - t_start:.0f} s)")
        ctx.section = sec
        t0 = time.perf_counter()
        claims += sec.run(ctx)
        elapsed[sec.title] = time.perf_counter() - t0
    ctx.section = None
    ctx.numbers["elapsed_s"] = time.perf_counter() - t_start
    ctx.numbers["section_elapsed_s"] = elapsed
    report = {"claims": [c.__dict__ for c in claims], "numbers": ctx.numbers, "size": size,
              "quick": size != "full", "changes": ctx.changes, "notes": ctx.notes,
              "all_hold": all(c.holds for c in claims)}
    write_report(out, report, _markdown(claims, ctx, sections, size), REPORT)
    return report


def _markdown(claims, ctx: Context, sections, size: str) -> str:
    mode = {"full": "Full run (the shipped specs' grids)",
            "quick": "Quick run (coarser grids, the same horizons)",
            "tiny": "Tiny run (two values per axis, 20 ms: a test, not a result)"}[size]
    timing = ", ".join(f"{s.title} {ctx.numbers['section_elapsed_s'][s.title]:.0f} s"
                       for s in sections)
    body = [(s.title, [f"- {line}" for line in ctx.notes.get(s.title, [])])
            for s in sections if ctx.notes.get(s.title)]
    body.append(("What this run changes against the shipped specs",
                 [f"- {c}" for c in ctx.changes] or ["- nothing: the shipped specs as they are"]))
    horizons = (f"{TINY_T_END:g} s everywhere" if size == "tiny" else "the specs' own (2 s "
                "from rest for the sampled-law maps, 4 s from the Fig. 3 start for the load "
                "maps and fixed controllers)")
    return render_markdown(
        "Beyond the paper",
        [f"{mode}: {ctx.numbers['elapsed_s']:.0f} s ({timing}). Every claim is a finding of "
         "the README's sections beyond the paper, checked again by this run: each verdict "
         f"is computed from it. Horizons: {horizons}."],
        claims, body, columns=("map", "claim"))
