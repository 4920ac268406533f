"""Section: nonlinear loads (the IEC 62040-3 diode bridge, a harmonic current source) and
a law that needs no load model (the feedforward law, DESIGN.md 5.6)."""

from __future__ import annotations

import numpy as np

from ... import plot
from ...model.params import PARAMETERS
from ..reproduce import Claim
from .context import TRACKED, Context, _hz, _V_m

#: The IEC 61000-2-2 compatibility level of the voltage's THD (low voltage).
THD_LEVEL = 0.08
#: The rate from which the sampled law resolves the bridge's harmonics below its own ripple.
RESOLVED_RATE = 5e4

#: The laws' sweeps: which law tracks which load, and the rectifier over S x f_s.
STORES = ("nonlinear_laws", "rectifier_map", "feedforward_tau")
FIGURES = ("nonlinear_laws.png", "rectifier_map.png", "rectifier_thd.png",
           "feedforward_tau.png")
#: The feedforward law's tau, in samples, from which the comparison of taus starts (the
#: surface's time constant a few samples long), and the default tau it ends at (s).
FEW_SAMPLES = 3.0
TAU_DEFAULT = 1e-3


def _word(name: str, code) -> str:
    return PARAMETERS[name].choices[int(code)]


def _nonlinear(ctx: Context) -> list[Claim]:
    laws = ctx.sweep("nonlinear_laws")
    ds = laws.ds
    fig, _ = plot.plot_grouped(ds, "load")
    ctx.figure(fig, "nonlinear_laws.png")
    limit = TRACKED * _V_m(laws.spec)
    loads = [_word("load", c) for c in ds["load"].values]
    ff, paper = (ds.sel(controller=PARAMETERS["controller"].choices.index(w))
                 for w in ("feedforward", "model"))
    err_ff = np.asarray(ff["tracking_error"].transpose("load", "R_hat").values)
    worst = float(np.nanmax(err_ff)) if np.isfinite(err_ff).any() else np.nan
    same = all(np.array_equal(np.asarray(ff[v].isel(R_hat=0).values),
                              np.asarray(ff[v].isel(R_hat=-1).values))
               for v in ("tracking_error", "switchings", "thd"))
    nominal = paper.sel(R_hat=float(ds["R_hat"].values[0]))
    nonlinear = [i for i, w in enumerate(loads) if w in ("rectifier", "harmonic")]
    thd_ratio = [float(nominal["thd"].values[i] / ff.isel(R_hat=0)["thd"].values[i])
                 for i in nonlinear]
    rows = {w: {"paper_law": {float(r): float(paper.sel(R_hat=r)["tracking_error"].values[i])
                              for r in ds["R_hat"].values},
                "feedforward": float(err_ff[i, 0]),
                "thd_paper_law": float(nominal["thd"].values[i]),
                "thd_feedforward": float(ff.isel(R_hat=0)["thd"].values[i])}
            for i, w in enumerate(loads)}
    ctx.numbers["nonlinear_laws"] = rows
    for w, r in rows.items():
        ctx.note(f"{w}: the paper's law " + ", ".join(
            f"{e:.3g} V (R_hat = {k:g} ohm)" for k, e in r["paper_law"].items())
            + f", THD {100 * r['thd_paper_law']:.3g} %; feedforward {r['feedforward']:.3g} V, "
            f"THD {100 * r['thd_feedforward']:.3g} %.")

    rmap = ctx.sweep("rectifier_map", quick={"S": 4, "f_s": [5e4, 2e5, 1e6]})
    rd = rmap.ds.transpose("controller", "f_s", "S")
    fig, _ = plot.plot_sweep(rd)
    ctx.figure(fig, "rectifier_map.png")
    fig, _ = plot.plot_sweep(rd, var="thd")
    ctx.figure(fig, "rectifier_thd.png")
    code = {w: PARAMETERS["controller"].choices.index(w) for w in ("model", "feedforward")}
    thd = {w: np.asarray(rd["thd"].sel(controller=c).values) for w, c in code.items()}
    err = {w: np.asarray(rd["tracking_error"].sel(controller=c).values)
           for w, c in code.items()}
    f_s, S = np.asarray(rd["f_s"].values), np.asarray(rd["S"].values)
    top = int(np.argmax(f_s))
    for w, c in code.items():  # where a law is lost on the map, said
        lost = np.argwhere(np.asarray(rd["verdict"].sel(controller=c).values) == 2)
        if lost.size:
            who = "paper's" if w == "model" else w
            ctx.note(f"The {who} law is lost at " + "; ".join(
                f"S = {S[j]:.4g} VA, {_hz(f_s[i])} (error "
                f"{float(err[w][i, j]):.4g} V, DC error "
                f"{float(rd['dc_error'].sel(controller=c).values[i, j]):.4g} V)"
                for i, j in lost) + ": its model (R_hat = 50 ohm) is far from so light a "
                "load, and v_C drifts.")
    ran = {w: np.isfinite(thd[w]) & (np.asarray(rd["status"].sel(controller=c).values) == 0)
           for w, c in code.items()}
    meets = {w: bool(ran[w].all() and np.all(thd[w] < THD_LEVEL)) for w in thd}
    # where the samples resolve the load's harmonics (50 kHz and up: at 20 kHz the law's own
    # ripple, about 1 % THD whatever S, is what the fit leaves)
    fast = f_s >= RESOLVED_RATE
    lower = bool(np.any(fast) and np.all(thd["feedforward"][fast] < thd["model"][fast]))
    slow = [(float(f_s[i]), float(S[j])) for i, j in np.argwhere(
        ~fast[:, None] & (thd["feedforward"] >= thd["model"]))]
    if slow:
        ctx.note("Below " + _hz(RESOLVED_RATE) + " the feedforward law's THD is not lower "
                 "everywhere: at " + "; ".join(f"{_hz(f)}, S = {x:.4g} VA" for f, x in slow)
                 + " (its own switching ripple, about 1 % THD at 20 kHz whatever S).")
    # the feedforward law's error against f_s at each S: its slope on log-log axes
    slopes = [float(np.polyfit(np.log(f_s), np.log(err["feedforward"][:, j]), 1)[0])
              for j in range(err["feedforward"].shape[1])] if f_s.size >= 2 else []
    ctx.numbers["rectifier_map"] = {
        "S": np.asarray(rd["S"].values).tolist(), "f_s": f_s.tolist(),
        "max_thd": {w: float(np.nanmax(v)) for w, v in thd.items()},
        "error_at_top_rate": {w: err[w][top].tolist() for w in err},
        "feedforward_error_slope": slopes}
    ctx.note(f"Rectifier map: THD at most {100 * np.nanmax(thd['model']):.3g} % (the paper's "
             f"law, R_hat = 50 ohm) and {100 * np.nanmax(thd['feedforward']):.3g} % (feedforward); "
             f"at {_hz(f_s[top])} the paper's law errs {np.nanmin(err['model'][top]):.3g} to "
             f"{np.nanmax(err['model'][top]):.3g} V over S, feedforward "
             f"{np.nanmin(err['feedforward'][top]):.3g} to "
             f"{np.nanmax(err['feedforward'][top]):.3g} V.")
    claims = _tau(ctx)
    return [
        Claim("nonlinear_laws", "the feedforward law tracks every load type, the diode "
              "bridge and the harmonic source included, with no model of the load",
              "worst error " + f"{worst:.3g} V over " + ", ".join(loads),
              f"every load's tracking error < 1 % of V_m ({limit:.3g} V) for each R_hat",
              bool(np.isfinite(err_ff).all() and worst < limit), "nonlinear_laws.png"),
        Claim("nonlinear_laws", "the feedforward law does not use the controller's model: "
              "R_hat = 50 and 80 ohm give the same runs",
              "identical" if same else "different",
              "tracking error, switchings and THD equal bit for bit", same,
              "nonlinear_laws.png"),
        Claim("nonlinear_laws", "on the nonlinear loads the feedforward law cuts the paper's "
              "law's THD (its nominal R_hat) at least tenfold",
              ", ".join(f"{loads[i]} {r:.3g} times" for i, r in zip(nonlinear, thd_ratio,
                                                                   strict=True)),
              "THD ratio paper / feedforward >= 10 on each nonlinear load",
              bool(thd_ratio) and min(thd_ratio) >= 10, "nonlinear_laws.png"),
        Claim("rectifier_map", f"on IEC 62040-3's reference load, from {S.min():.4g} to "
              f"{S.max():.4g} VA and {_hz(f_s.min())} to {_hz(f_s.max())}, both laws keep "
              "v_C's THD below IEC 61000-2-2's 8 %",
              f"max THD {100 * np.nanmax(thd['model']):.3g} % (paper's law), "
              f"{100 * np.nanmax(thd['feedforward']):.3g} % (feedforward)",
              "every point ran and THD < 8 % for each law",
              meets["model"] and meets["feedforward"], "rectifier_thd.png"),
        Claim("rectifier_map", f"from {_hz(RESOLVED_RATE)} up the feedforward law's THD is "
              "lower than the paper's law's at every S",
              f"lower at {int(np.sum(thd['feedforward'][fast] < thd['model'][fast]))} of "
              f"{int(fast.sum()) * S.size} points",
              f"feedforward < paper's at every point with f_s >= {_hz(RESOLVED_RATE)}",
              lower, "rectifier_thd.png"),
        Claim("rectifier_map", "the feedforward law's error on the rectifier falls like "
              "1 / f_s, whatever S",
              "slopes of log error against log f_s " + ", ".join(f"{s:.2f}" for s in slopes),
              "every slope within -1.3 to -0.7", bool(slopes) and all(
                  -1.3 < s < -0.7 for s in slopes), "rectifier_map.png"),
    ] + claims


def _tau(ctx: Context) -> list[Claim]:
    """The feedforward law's tau against f_s on the rectifier: where it is lost, and how
    its error follows tau."""
    run = ctx.sweep("feedforward_tau", quick={"tau": 6, "f_s": [5e4, 2e5, 1e6]})
    ds = run.ds.transpose("f_s", "tau")
    fig, _ = plot.plot_sweep(ds)
    ctx.figure(fig, "feedforward_tau.png")
    tau, f_s = np.asarray(ds["tau"].values), np.asarray(ds["f_s"].values)
    err = np.asarray(ds["tracking_error"].values)
    verdict = np.asarray(ds["verdict"].values)
    samples = tau[None, :] * f_s[:, None]  # tau in sampling periods
    lost = verdict == 2
    short = samples < 1.0
    ran = np.asarray(ds["status"].values) == 0
    followed = []  # per rate: the errors over tau from a few samples up to the default
    for i, f in enumerate(f_s):
        here = (samples[i] >= FEW_SAMPLES) & (tau <= TAU_DEFAULT * (1 + 1e-9))
        followed.append((float(f), tau[here].tolist(), err[i, here].tolist()))
    rising = all(len(e) >= 2 and np.all(np.diff(e) > 0) for _, _, e in followed)
    ctx.numbers["feedforward_tau"] = {
        "tau": tau.tolist(), "f_s": f_s.tolist(), "tracking_error": err.tolist(),
        "verdict": verdict.tolist(), "lost_tau_samples": samples[lost].tolist()}
    best = [(float(f_s[i]), float(tau[np.nanargmin(err[i])]), float(np.nanmin(err[i])))
            for i in range(f_s.size)]
    ctx.note("Feedforward law over tau: the least error at each rate " + "; ".join(
        f"{_hz(f)}: {e:.3g} V at tau = {1e6 * t:.3g} us" for f, t, e in best)
        + f" (the default tau = {1e3 * TAU_DEFAULT:g} ms errs more, as the chatter of sigma "
        "is divided by lambda = C / tau; a short tau also multiplies the noise on v_C by "
        "lambda).")
    return [
        Claim("feedforward_tau", "the feedforward law is lost only where its tau is shorter "
              "than one sampling period",
              f"{int(lost.sum())} lost points, at tau f_s = " + (", ".join(
                  f"{x:.3g}" for x in samples[lost]) or "none") + f"; {int((~short).sum())} "
              "points with tau >= 1 / f_s, none lost",
              "every point ran, no point with tau f_s >= 1 lost, and some lost below",
              bool(ran.all() and not np.any(lost & ~short) and np.any(lost)),
              "feedforward_tau.png"),
        Claim("feedforward_tau", "from a few samples up to the default 1 ms, a shorter tau "
              "tracks more closely at every rate",
              "; ".join(f"{_hz(f)}: " + ", ".join(f"{x:.3g}" for x in e) + " V"
                        for f, _, e in followed),
              f"at each f_s the error strictly rising in tau over {FEW_SAMPLES:g} / f_s <= "
              "tau <= 1 ms (two points at least)", rising, "feedforward_tau.png"),
    ]
