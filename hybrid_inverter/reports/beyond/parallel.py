"""Sections: parallel inverters sharing a load (mismatch, lines, the step) and parallel
inverters with droop."""

from __future__ import annotations

import math

import numpy as np

from ... import plot
from ...analysis import criteria
from ...core.verdict import Verdict
from ...model import circuits
from ...model.params import Params
from ...sim.scenario import load_scenario, run_scenario
from ...util.toml import resolve
from ..reproduce import Claim
from .context import TINY_T_END, TRACKED, Context, _max, _monotone, _pct, _span, _V_m
from .loads import OFFSET_WITHIN

#: Mismatch within which the inverters are to share real power to 1 %: 10 %, a stock
#: inductor's tolerance (the grid's 405 and 495 uH).
MATCHED_WITHIN = 0.10



#: The filter mismatches of the droop's claims: within 20 % of L.
DROOP_MISMATCH_WITHIN = 0.2



def _parallel(ctx: Context) -> list[Claim]:
    import dataclasses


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
