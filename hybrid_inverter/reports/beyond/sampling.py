"""Sections: the sampling rate and the control delay, and a minimum dwell (the sampled law
beyond the paper's continuous-time proof)."""

from __future__ import annotations

import math

import numpy as np

from ... import plot
from ...analysis import criteria
from ...analysis.band import band_bound
from ...core.verdict import Verdict
from ...model.params import Params
from ..reproduce import Claim
from .context import Context, _along, _hz, _monotone, _nearest, _pct, _V_m

#: The lowest f_s at which the certified bound must exist (the issue's 20 kHz).
CERTIFIED_FROM = 2e4


def _sampling_delay(ctx: Context) -> list[Claim]:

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
    band = [band_bound(Params.create(f_s=float(f))).error for f in f_s]  # Table I, d = 0
    ctx.numbers["sampling_delay"]["band"] = [b if math.isfinite(b) else None for b in band]
    ctx.figure(plot.plot_certified_rate(ds, V_m=_V_m(run.spec), band=band)[0],
               "certified_sampling.png")
    bound = _along(ds, "certified_error_sampled", dims)
    check = criteria.bound_holds(_along(ds, "tracking_error", dims),
                                 _along(ds, "certified_error_window", dims))
    rate = f_s[:, None] >= CERTIFIED_FROM
    exists = bool(np.all(np.isfinite(bound[np.broadcast_to(rate, bound.shape)])))
    ctx.numbers["sampling_delay"].update(certified=bound.tolist(), certified_check=check,
                                         certified_from_20_kHz=exists)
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
        Claim("sampling_delay", "the certified bound holds at every f_s and delay: the "
              "simulated error over the tracking window never exceeds the bound certified "
              "for it (hybrid_inverter.model.certificate)",
              f"{check['n_bounded']} points with a bound, {check['violations']} violations; "
              f"largest simulated / certified {check['worst_ratio']:.3g}",
              f"no point above its bound, with no tolerance beyond float64 rounding "
              f"({criteria.ROUNDING:g} relative)", check["holds"], "certified_sampling.png"),
        Claim("sampling_delay", f"a certificate exists at every f_s >= {_hz(CERTIFIED_FROM)} "
              "and every delay of the map",
              f"a finite bound at {int(np.isfinite(bound).sum())} of {bound.size} points; at "
              f"{_hz(f_s[j])} without delay {bound[j, d0]:.4g} V (simulated "
              f"{_along(ds, 'tracking_error', dims)[j, d0]:.3g} V)",
              f"finite at every point with f_s >= {_hz(CERTIFIED_FROM)}", exists,
              "certified_sampling.png"),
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

    beyond = {c.label: int(np.sum(past & (sim == c))) for c in Verdict}
    return cells, {"n": int(past.sum()), **beyond}



def _estimate_claim(name: str, over: str, v: dict, cells: dict, image: str,
                    below=None, past: dict | None = None) -> Claim:
    """The claim that the sampled-data estimate gives the simulated verdict below its
    cutoff, to within one grid cell (:func:`hybrid_inverter.analysis.criteria.within_one_cell`)."""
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
