"""Section: nonlinear loads (the IEC 62040-3 diode bridge, a harmonic current source) and
a law that needs no load model (the feedforward law, DESIGN.md 5.6)."""

from __future__ import annotations

import numpy as np

from ... import plot
from ...core.metrics import BAND, HARMONIC_ORDERS, LEVELS, THD_LEVEL
from ...model.params import PARAMETERS
from ..reproduce import Claim
from .context import TRACKED, Context, _hz, _V_m

#: The rate from which the sampled law resolves the bridge's harmonics below its own ripple.
RESOLVED_RATE = 5e4

#: The laws' sweeps: which law tracks which load (the estimator's column apart: it cannot
#: share a grid with the feedforward law), the same after a load step, the rectifier over
#: S x f_s, and the feedforward law's tau.
STORES = ("nonlinear_laws", "nonlinear_estimated", "law_steps", "law_steps_estimated",
          "rectifier_map", "feedforward_tau")
FIGURES = ("nonlinear_laws.png", "law_steps.png", "rectifier_map.png", "rectifier_thd.png",
           "rectifier_iec.png", "feedforward_tau.png")
#: The four laws compared: the paper's with the true model (R_hat = the R load's 50 ohm),
#: with a wrong one, with the online estimator (from the wrong one), and the feedforward law.
LAWS = ("paper's law, true model", "paper's law, R_hat = 80 ohm",
        "paper's law + estimator", "feedforward law")
TRUE_R_HAT, WRONG_R_HAT = 50.0, 80.0
#: How close the estimator brings the paper's law to its error with the true model.
ESTIMATOR_WITHIN = 1.25
_LAW_WORDS = {"model": "the paper's law", "feedforward": "the feedforward law"}
#: The feedforward law's tau, in samples, from which the comparison of taus starts (the
#: surface's time constant a few samples long), and the default tau it ends at (s).
FEW_SAMPLES = 3.0
TAU_DEFAULT = 1e-3


def _word(name: str, code) -> str:
    return PARAMETERS[name].choices[int(code)]


def _four_laws(main, estimated, x: str, vars_):
    """The four :data:`LAWS` as one data set (xarray), dimensions (law, ``x``): from a store
    over controller x R_hat x ``x`` and the estimator's over ``x``."""
    import xarray as xr  # (heavy: not at import, the CLI's --help imports this module)

    code = PARAMETERS["controller"].choices.index
    paper = main.sel(controller=code("model"))
    parts = [paper.sel(R_hat=TRUE_R_HAT), paper.sel(R_hat=WRONG_R_HAT), estimated,
             main.sel(controller=code("feedforward"), R_hat=TRUE_R_HAT)]
    out = xr.concat([p[list(vars_)].reset_coords(drop=True) for p in parts], dim="law")
    return out.assign_coords(law=list(LAWS)).transpose("law", x)


def _estimator_claims(ctx: Context, four, loads) -> list[Claim]:
    """The estimator's column against the true and the wrong model."""
    err = {law: np.asarray(four["tracking_error"].sel(law=law).values) for law in LAWS}
    ratio = err[LAWS[2]] / err[LAWS[0]]
    wrong = err[LAWS[1]] / err[LAWS[0]]
    ctx.note("The paper's law with the online estimator (from R_hat = 80 ohm), 2 s: "
             + ", ".join(f"{w} {e:.3g} V ({r:.2f} x the true model's)"
                         for w, e, r in zip(loads, err[LAWS[2]], ratio, strict=True))
             + "; the wrong model errs " + ", ".join(f"{r:.2f}" for r in wrong)
             + " x the true model's.  A nonlinear load is fitted as the R that draws its "
             "fundamental's real power.")
    return [Claim("nonlinear_estimated", "from a wrong model (R_hat = 80 ohm) the online "
                  "estimator brings the paper's law to the error of its true model on every "
                  "load type, the nonlinear ones included",
                  "estimator / true model " + ", ".join(
                      f"{w} {r:.3g}" for w, r in zip(loads, ratio, strict=True))
                  + "; wrong / true model " + ", ".join(f"{r:.3g}" for r in wrong),
                  f"every ratio estimator / true model <= {ESTIMATOR_WITHIN:g}, and below "
                  f"the wrong model's on every load", bool(np.all(np.isfinite(ratio))
                                                          and np.all(ratio <= ESTIMATOR_WITHIN)
                                                          and np.all(ratio < wrong)),
                  "nonlinear_laws.png")]


def _nonlinear(ctx: Context) -> list[Claim]:
    laws = ctx.sweep("nonlinear_laws")
    ds = laws.ds
    est = ctx.sweep("nonlinear_estimated")
    four = _four_laws(ds, est.ds, "load", ("tracking_error", "thd", "iec_ratio"))
    fig, _ = plot.plot_grouped(four.transpose("load", "law"), "load",
                               ("tracking_error", "thd"))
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

    meet = {law: np.asarray(four["iec_ratio"].sel(law=law).values) for law in LAWS}
    ctx.note("IEC 61000-2-2 on every load type at 1 MHz (the worst ratio to a level: THD "
             "and h3..h13): " + "; ".join(law + " " + ", ".join(
                 f"{w} {r:.3g}" for w, r in zip(loads, meet[law], strict=True))
                 for law in LAWS) + ".")
    claims_est = _estimator_claims(ctx, four, loads)
    claims_steps = _steps(ctx)

    rmap = ctx.sweep("rectifier_map", quick={"S": 4, "f_s": [5e4, 2e5, 1e6]})
    rd = rmap.ds.transpose("controller", "f_s", "S")
    fig, _ = plot.plot_sweep(rd)
    ctx.figure(fig, "rectifier_map.png")
    fig, _ = plot.plot_sweep(rd, var="thd")
    ctx.figure(fig, "rectifier_thd.png")
    fig, _ = plot.plot_sweep(rd, var="iec_ratio")
    ctx.figure(fig, "rectifier_iec.png")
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
    iec = {w: np.asarray(rd["iec_ratio"].sel(controller=c).values) for w, c in code.items()}
    meets = {w: bool(ran[w].all() and np.all(iec[w] <= 1.0)) for w in iec}
    tight = {}  # each law's closest level: where, which quantity, how close
    for w, c in code.items():
        i, j = np.unravel_index(int(np.nanargmax(iec[w])), iec[w].shape)
        ratios = {"THD": float(thd[w][i, j]) / THD_LEVEL}
        ratios.update({f"h{h}": float(rd[f"h{h}"].sel(controller=c).values[i, j]) / LEVELS[h]
                       for h in HARMONIC_ORDERS})
        which = max(ratios, key=ratios.get)
        tight[w] = (which, float(f_s[i]), float(S[j]), ratios[which])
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
        "max_iec_ratio": {w: float(np.nanmax(v)) for w, v in iec.items()},
        "error_at_top_rate": {w: err[w][top].tolist() for w in err},
        "feedforward_error_slope": slopes}
    ctx.note(f"Rectifier map: THD at most {100 * np.nanmax(thd['model']):.3g} % (the paper's "
             f"law, R_hat = 50 ohm) and {100 * np.nanmax(thd['feedforward']):.3g} % (feedforward); "
             f"at {_hz(f_s[top])} the paper's law errs {np.nanmin(err['model'][top]):.3g} to "
             f"{np.nanmax(err['model'][top]):.3g} V over S, feedforward "
             f"{np.nanmin(err['feedforward'][top]):.3g} to "
             f"{np.nanmax(err['feedforward'][top]):.3g} V.")
    for w, (which, f, x, r) in tight.items():
        ctx.note(f"IEC 61000-2-2 on the rectifier map, {_LAW_WORDS[w]}: closest to a level "
                 f"is {which} at S = {x:.4g} VA, "
                 f"{_hz(f)}, at {100 * r:.3g} % of it.")
    claims = _tau(ctx)
    return claims_est + claims_steps + [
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
              f"{S.max():.4g} VA and {_hz(f_s.min())} to {_hz(f_s.max())}, both laws meet "
              "every IEC 61000-2-2 level of v_C: THD 8 % and each of h3..h13",
              "the worst ratio to a level " + ", ".join(
                  f"{float(np.nanmax(iec[w])):.3g} ({_LAW_WORDS[w]}: {tight[w][0]} at "
                  f"{tight[w][2]:.4g} VA, {_hz(tight[w][1])})"
                  for w in iec),
              "every point ran and every ratio to a level (iec_ratio) <= 1 for each law",
              meets["model"] and meets["feedforward"], "rectifier_iec.png"),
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


def _steps(ctx: Context) -> list[Claim]:
    """The four laws after a load step from R to each other load type (the last segment:
    its transient, and its error 0.5 s after the step)."""
    x = "events.0.load"
    vars_ = ("peak_deviation", "recovery_time", "tracking_error", "thd")
    steps = ctx.sweep("law_steps")
    est = ctx.sweep("law_steps_estimated")
    four = _four_laws(steps.ds, est.ds, x, vars_)
    fig, _ = plot.plot_grouped(four.transpose(x, "law"), x, vars_[:3],
                               linear=("recovery_time",))
    ctx.figure(fig, "law_steps.png")
    loads = [_word("load", c) for c in four[x].values]
    val = {v: {law: np.asarray(four[v].sel(law=law).values) for law in LAWS} for v in vars_}
    ctx.numbers["law_steps"] = {
        law: {w: {v: float(val[v][law][i]) for v in vars_} for i, w in enumerate(loads)}
        for law in LAWS}
    for law in LAWS:
        ctx.note(f"After the step from R, {law}: " + "; ".join(
            f"to {w} peak {100 * val['peak_deviation'][law][i]:.3g} % of V_m, "
            + (f"in the {BAND:.0%} band after {1e3 * val['recovery_time'][law][i]:.3g} ms"
               if np.isfinite(val["recovery_time"][law][i]) else
               f"not back in the {BAND:.0%} band by 0.5 s")
            + f", error {val['tracking_error'][law][i]:.3g} V at 0.5 s"
            for i, w in enumerate(loads)) + ".")
    ff, true = LAWS[3], LAWS[0]
    ff_peak = float(np.nanmax(val["peak_deviation"][ff]))
    paper_peak = float(np.nanmax(val["peak_deviation"][true]))
    rec = val["recovery_time"][true]
    return [
        Claim("law_steps", f"after a step from R to each other load type the feedforward "
              f"law holds v_C within {BAND:.0%} of V_m throughout, where the paper's law "
              f"(its true model) leaves that band",
              f"peak deviation at most {100 * ff_peak:.3g} % of V_m (feedforward), "
              f"{100 * paper_peak:.3g} % (the paper's law)",
              f"feedforward peak deviation < {BAND:.0%} after every step, and the paper's "
              f"law's above it after one at least",
              bool(np.all(val["peak_deviation"][ff] < BAND) and paper_peak > BAND),
              "law_steps.png"),
        Claim("law_steps", "with its true model the paper's law recovers into the band "
              "within the 0.5 s after every step",
              "recovery " + ", ".join(f"{w} {1e3 * r:.3g} ms" for w, r in zip(
                  loads, rec, strict=True)),
              "every recovery time finite (inf: still outside the band at the end)",
              bool(np.all(np.isfinite(rec))), "law_steps.png"),
    ]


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
