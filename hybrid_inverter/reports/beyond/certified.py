"""Section: a certified bound at finite f_s (DESIGN.md 5.7): the theorem of
:mod:`hybrid_inverter.model.certificate` checked at every point of its maps, where it exists
and says something, how far above the simulated error it is, and why no bound of its kind
can come close (the witness of :mod:`hybrid_inverter.analysis.robust_floor`)."""

from __future__ import annotations

import numpy as np

from ... import plot
from ...analysis import criteria
from ...analysis.band import band_bound, band_check
from ...analysis.band_dp import band_dp
from ...analysis.robust_floor import robust_floor
from ...model.params import Params
from ...sim.simulate import simulate
from ..reproduce import Claim
from .context import Context, _along

#: The codes of where a certificate exists and what it says (the map's last panel).
REGION = {"flag_values": [0, 1, 2], "flag_meanings": "below_V_m vacuous none"}

#: The issue's goal for the conservatism (bound / simulated error at Table I, 1 MHz).
GOAL = 10.0

#: How long the band's check follows each run of the map (from its start, every sample).
BAND_T_END = 0.2


def _band_map(R, V_m, err) -> dict:
    """The quasi-sliding band's theorem (:mod:`hybrid_inverter.analysis.band`) at every
    point of the R x V_m grid: its ultimate bound, and its bound from the point's run from
    rest checked against every sample of that run over BAND_T_END
    (:func:`~hybrid_inverter.analysis.criteria.bound_holds` on the largest |e_1| - |Y|; a
    run whose band hypotheses fail counts as above its bound)."""
    ultimate = np.full(err.shape, np.inf)
    bound = np.full(err.shape, np.inf)  # from each run's start (inf: no certificate)
    measured = np.full(err.shape, np.nan)
    for i, vm in enumerate(V_m):
        for j, r in enumerate(R):
            p = Params.create(R=float(r), V_m=float(vm), v_C0=0.0, t_end=BAND_T_END)
            b = band_bound(p)
            ultimate[i, j] = b.error
            if np.isfinite(b.error):
                c = band_check(p, band=b)
                bound[i, j] = c.bound
                measured[i, j] = c.excess if c.holds or not c.certified else np.inf
    check = criteria.bound_holds(measured, bound)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = ultimate / err
    finite = ratio[np.isfinite(ratio)]
    return {"ultimate": ultimate, "check": check, "points": int(ultimate.size),
            "certified": int(np.sum(np.isfinite(ultimate))),
            "below_V_m": int(np.sum(ultimate < np.asarray(V_m)[:, None])),
            "start_not_covered": int(np.sum(np.isfinite(ultimate) & np.isinf(bound))),
            "conservatism_min": float(finite.min()) if finite.size else None,
            "conservatism_median": float(np.median(finite)) if finite.size else None}


def certified_region(bound, V_m) -> np.ndarray:
    """0 where the certified bound is below V_m (it says the output follows the reference
    to within less than its amplitude), 1 where it is finite but not (vacuous), 2 where
    there is none; -1 where it does not apply."""
    bound, V_m = np.asarray(bound, np.float64), np.asarray(V_m, np.float64)
    return np.where(np.isnan(bound), -1,
                    np.where(np.isinf(bound), 2, np.where(bound < V_m, 0, 1))).astype(np.int8)


def _certified(ctx: Context) -> list[Claim]:
    run = ctx.sweep("certified_r_vm", quick={"R": 8, "V_m": 8})
    ds = run.ds
    dims = ("V_m", "R")
    bound = _along(ds, "certified_error_sampled", dims)
    window = _along(ds, "certified_error_window", dims)
    err = _along(ds, "tracking_error", dims)
    margin = _along(ds, "predicted_margin", dims)
    V_m = np.broadcast_to(np.asarray(ds["V_m"].values)[:, None], bound.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = bound / err
    region = certified_region(bound, V_m)
    shown = ds.transpose(*dims).assign(
        conservatism=(dims, ratio, {"units": "1"}),
        certified_region=(dims, region, REGION))
    check = criteria.bound_holds(err, window)
    exists = np.isfinite(bound)
    covered = margin < 1.0
    everywhere = bool(covered.any() and np.all(exists[covered]))
    # Table I at 1 MHz: the simulated ultimate error (0.3 s from the reference state), the
    # certified bound and the witness that no bound of this kind can go below
    table = Params.create(start="reference", t_end=0.3)
    sim = simulate(table).metrics
    simulated = float(sim["tracking_error"])
    certified = float(sim["certified_error_sampled"])
    floor = robust_floor(Params.create()).floor
    says = int(np.sum(region == 0))
    finite = ratio[np.isfinite(ratio)]
    band = _band_map(np.asarray(ds["R"].values), np.asarray(ds["V_m"].values), err)
    ultimate = band.pop("ultimate")
    shown = shown.assign(
        band_error=(dims, ultimate, {"units": "V"}),
        band_region=(dims, certified_region(ultimate, V_m), REGION))
    ctx.figure(plot.plot_certified_map(shown)[0], "certified_r_vm.png")
    band_table = band_bound(table).error
    dp = band_dp(Params.create())  # Table I at 1 MHz: the band's bound refined by the DP
    V_m_table = float(table.flat().reference.V_m[0])
    ctx.numbers["certified"] = {
        "check": check, "exists_where_margin_below_one": everywhere,
        "points": int(bound.size), "below_V_m": says,
        "vacuous": int(np.sum(region == 1)), "none": int(np.sum(region == 2)),
        "conservatism_min": float(finite.min()) if finite.size else None,
        "conservatism_median": float(np.median(finite)) if finite.size else None,
        "table_one": {"simulated": simulated, "certified": certified, "floor": floor,
                      "band": band_table, "dp": dp.error, "dp_status": dp.status},
        "band": band}
    ctx.note(f"Table I at 1 MHz: certified {certified:.4g} V against {simulated:.3g} V "
             f"simulated ({certified / simulated:.0f} times; the goal was {GOAL:g}); no bound "
             f"that knows the reference only by V_m ||Gamma|| can be below {floor:.4g} V "
             f"({floor / simulated:.0f} times).  The bound is below V_m at {says} of the "
             f"{bound.size} points of the map (small R, large V_m).  The quasi-sliding "
             f"band's bound: {band_table:.4g} V at Table I, below V_m at "
             f"{band['below_V_m']} points; refined by the DP, {dp.error:.4g} V "
             f"({dp.seconds:.0f} s).")
    lo = f"{finite.min():.3g}" if finite.size else "n/a"
    med = f"{np.median(finite):.3g}" if finite.size else "n/a"
    return [
        Claim("certified_r_vm", "the certified bound holds: at every point of R x V_m at "
              "1 MHz the simulated error over the tracking window stays below the bound "
              "certified for that window from the run's start",
              f"{check['n_bounded']} points with a bound, {check['violations']} violations; "
              f"largest simulated / certified {check['worst_ratio']:.3g}",
              "no point above its bound, with no tolerance beyond float64 rounding "
              f"({criteria.ROUNDING:g} relative): a violation is a bug in the theorem or "
              "the simulator", check["holds"], "certified_r_vm.png"),
        Claim("certified_r_vm", "a certificate exists wherever Theorem 1's margin "
              "V_m ||Gamma|| < 1 holds (1 MHz)",
              f"a finite bound at {int(exists.sum())} of {bound.size} points; margin < 1 at "
              f"{int(covered.sum())}; below V_m at {says}",
              "finite at every point with V_m ||Gamma|| < 1", everywhere, "certified_r_vm.png"),
        Claim("certified_r_vm", "the quasi-sliding band's bound holds: at every point of "
              "R x V_m at 1 MHz where it certifies, every sample of the run from rest (over "
              f"{BAND_T_END:g} s) stays within it, and it is below V_m at more points than "
              "the Lyapunov bound",
              f"{band['certified']} of {band['points']} points certified ({band['below_V_m']}"
              f" below V_m, against {says}); {band['check']['violations']} violations of "
              f"{band['check']['n_bounded']} checked ({band['start_not_covered']} more, whose "
              "start's transient takes the bound on |v| to 1, have no bound from that "
              "start); largest |e_1| - |Y| over the bound "
              f"{band['check']['worst_ratio']:.3g}; ultimate bound / simulated from "
              f"{band['conservatism_min'] or float('nan'):.3g} (median "
              f"{band['conservatism_median'] or float('nan'):.3g}); Table I {band_table:.4g} V",
              "no point above its bound, with no tolerance beyond float64 rounding "
              f"({criteria.ROUNDING:g} relative), and below V_m at more points than the "
              "Lyapunov bound", bool(band["check"]["holds"] and band["below_V_m"] > says),
              "certified_r_vm.png"),
        Claim("certified_r_vm", "Table I at 1 MHz is certified below V_m: the band's bound "
              "refined by the rotation's worst case (hybrid_inverter.analysis.band_dp)",
              f"{dp.error:.4g} V ({dp.status}) against V_m = {V_m_table:g} V; simulated "
              f"{simulated:.3g} V ({dp.error / simulated:.0f} times); the band's bound "
              f"{band_table:.4g} V, the Lyapunov bound {certified:.4g} V",
              "below V_m, and not below the simulated error (there the theorem would be "
              "wrong)", bool(dp.error < V_m_table and dp.error >= simulated),
              "certified_r_vm.png"),
        Claim("certified_r_vm", "but it is far from sharp, and no bound of its kind can be "
              f"sharp: within {GOAL:g} times of the simulated error is out of reach of any "
              "bound that knows the reference only by V_m ||Gamma||",
              f"bound / simulated over the map {lo} to {finite.max() if finite.size else 0:.3g}"
              f" (median {med}); Table I: certified {certified:.4g} V, simulated "
              f"{simulated:.3g} V, the witness's disturbance within the bound holds "
              f"{floor:.4g} V",
              f"the witness's error is above {GOAL:g} times the simulated one, and the "
              "certified bound above the witness's (the bound covers its disturbance: "
              "below it, the theorem would be wrong)",
              bool(floor > GOAL * simulated and certified >= floor), "certified_r_vm.png"),
    ]
