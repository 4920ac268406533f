"""Sections: loads beyond R (the generalised predictions on RL and RLC maps) and a fixed
controller on other loads (certified and tracked)."""

from __future__ import annotations

import math

import numpy as np

from ... import plot
from ...analysis import criteria
from ...analysis.certify import empirical_range, fixed_controller_range
from ...core.verdict import Verdict
from ...model.params import Params
from ...plot import style
from ...sweeps.sweep import open_sweep
from ...util.status import Status
from ..reproduce import Claim
from .context import Context, _along, _pct
from .sampling import _estimate, _estimate_claim

#: The load maps: spec, what it is, the axes coarsened by quick.
LOAD_MAPS = (("map_rl", "RL load, R x L_o", ("R", "L_o")),
             ("map_rlc", "RLC load, R x L_o at C_o = 352 uF (resonant with L_o at 60 Hz only "
              "at L_o = 20 mH)", ("R", "L_o")),
             ("map_rlc_co", "RLC load, R x C_o at L_o = 20 mH (resonant at C_o = 352 uF)",
              ("R", "C_o")))



def _loads(ctx: Context) -> list[Claim]:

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

    claims, panels = [], {}
    for load, name in FIXED_CONTROLLER:
        # (quick: every 5 ohm; RL also inside its narrow certificate)
        run = ctx.sweep(name, quick={"R": 17} if load != "RL" else {
            "R": sorted([float(r) for r in range(10, 91, 5)] + [49.8, 50.2])})
        R_hat = float(run.spec.fixed["R_hat"])
        rng = fixed_controller_range(R_hat, params=Params.create(run.spec.fixed))
        path = ctx.out / "stores" / run.spec.name
        emp = empirical_range(open_sweep(path).load(), rng, path)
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
