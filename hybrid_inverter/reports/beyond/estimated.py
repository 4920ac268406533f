"""Section: an unknown load, the estimated controller (Fig. 4 (c) per controller mode, the
estimator on an RL load and under noise)."""

from __future__ import annotations

import math

import numpy as np

from ... import plot
from ...analysis import criteria
from ...analysis.certify import fixed_controller_range
from ...util.status import Status
from .. import paper
from ..reproduce import Claim
from .context import TRACKED, Context, _along, _max, _V_m

#: Fig. 4 (c)'s sweep per controller (the event's mode): spec.
FIG4C = (("fixed", "fig4c"), ("updated", "fig4c_updated"), ("estimated", "fig4c_estimated"))



def _estimated(ctx: Context) -> list[Claim]:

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
