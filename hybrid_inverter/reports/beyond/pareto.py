"""Section: Pareto fronts of error against switchings for the law's variants."""

from __future__ import annotations

import math

import numpy as np

from ... import plot
from ...analysis import criteria
from ..reproduce import Claim
from .context import TRACKED, Context, _hz, _nearest, _V_m


def _pareto(ctx: Context) -> list[Claim]:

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
