"""Every experiment of the paper in one run: figures, numbers, and a verdict per claim.

    hybrid-inverter reproduce                 # the full set, about two minutes here
    hybrid-inverter reproduce --quick         # coarser grids, same horizons (CI)

Writes into ``--out-dir`` (default ``reproduce/``): one PNG per figure, ``report.md`` (each
claim of the paper beside what was measured, its verdict, and the figure) and
``report.json`` (the same numbers).  Verdicts are computed from the run: a claim holds when
the measured quantity meets the stated criterion, nothing is written by hand.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import plot
from ..analysis.certify import certify_P
from ..model.params import Params
from ..sim.simulate import simulate
from ..sweeps.spec import parse_spec
from ..sweeps.store import SweepStore
from ..sweeps.sweep import open_sweep, run_sweep
from ..util.jsonio import dumps
from ..util.outputs import check_folder, check_target, write_text
from . import paper

__all__ = ["Claim", "reproduce", "check_outputs", "sweep_into", "write_report",
           "render_markdown", "OUTPUT_FILES", "STORES", "REPORT", "ERRATA", "CONVENTIONS"]

#: What a run writes into its folder: these files, and the sweep stores under stores/.
OUTPUT_FILES = ("fig3.png", "fig4a.png", "fig4b.png", "fig4c.png", "fig5_top.png",
                "fig5_bottom.png", "fig6.png", "map_vm_omega.png", "report.json", "report.md")
STORES = ("fig5_top", "fig5_bottom", "map_vm_omega")


#: The report's files are REPORT.md and REPORT.json.
REPORT = "report"


def check_outputs(out_dir: str | os.PathLike, files=OUTPUT_FILES, stores=STORES) -> None:
    """Refuse, before any work, a folder where a run would replace what it did not write
    (``files`` in it, sweep ``stores`` under its stores/; the paper's by default)."""

    out = check_folder(Path(out_dir), "--out-dir")
    for name in files:
        check_target(out / name, "--out-dir")
    check_folder(out / "stores", "--out-dir")
    for name in stores:
        SweepStore(out / "stores" / name).check_usable(replacing=True, what="--out-dir")


def sweep_into(out: Path, spec):
    """Run ``spec`` into the store ``out/stores/<spec.name>`` (replacing what the tool wrote
    there); its summary (:func:`hybrid_inverter.sweeps.sweep.run_sweep`) and its data set."""

    summary = run_sweep(spec, out / "stores" / spec.name, overwrite=True, progress=False)
    return summary, open_sweep(out / "stores" / spec.name).load()


def write_report(out: Path, report: dict[str, Any], markdown: str, stem: str = REPORT) -> None:
    """``stem``.json (the report, strict JSON) and ``stem``.md into ``out``."""

    write_text(out / f"{stem}.json", dumps(report, indent=2) + "\n", "--out-dir")
    write_text(out / f"{stem}.md", markdown, "--out-dir")

ERRATA = [
    "Gamma: the identity Pi Theta = A Pi + B Gamma fixes Gamma = (2/V_DC) [1 - omega^2 L C, "
    "omega L / R]; the paper prints the two entries swapped (same norm, so Theorem 1 is "
    "unaffected, but error dynamics built from the printed Gamma are wrong).",
    "Lyapunov equation: the (2,2) entry of A^T P + P A is 2 p12 / C, not 2 p12 / L as printed; "
    "the closed-form P satisfies A^T P + P A = -alpha I exactly.",
]
CONVENTIONS = [
    "Sampled-data semantics: u_k = -sign(B^T P e_k) decided at t_k = k / f_s with sign(0) = +1, "
    "held over [t_k, t_k + 1/f_s); the plant advances by the exact zero-order-hold update.",
    "Fig. 3's start: v_C(0) = 70 V, i_L(0) = 0 A, reference phase 0.",
    "Tracking error at t: max |v_C - v_C,ref| over the last reference period ending at t; "
    "'tracked' means below 1 % of V_m.",
    "Updated controller after a load change: P, Pi and Gamma recomputed for the new R at the "
    "step; fixed controller: keeps its model R_hat = 50 ohm.",
    "Droop (Fig. 6): alpha-beta powers from SOGI quadrature of the inverter's v_C and load "
    "current (boxcar-averaged at the 10 kHz droop rate), 10 Hz low-pass; P* = 177^2 / 50 W.",
]


@dataclass
class Claim:
    """One row of a report: a statement, what was measured, the criterion and whether the
    measurement meets it (computed from the run), and the figure's file (or "")."""

    figure: str  # the figure or map it is about
    paper: str  # the statement checked (the paper's; in the beyond report, this tool's)
    paper: str
    measured: str
    criterion: str
    holds: bool
    image: str


def _spec(name, fixed, axes):

    return parse_spec({"sweep": {"name": name}, "fixed": fixed, "axes": axes,
                       "metrics": {"tracked_below": 0.01}})


def reproduce(out_dir: str | os.PathLike = "reproduce", *, quick: bool = False,
              log=print) -> dict[str, Any]:
    """Run every experiment, write figures and the report; return the report as a dict."""
    import matplotlib

    matplotlib.use("Agg")

    out = Path(out_dir)
    check_outputs(out)
    # the physics is slow (A's eigenvalues -4 +/- 943j 1/s): every run keeps the paper's 4 s
    # horizon and its 1 s load step; --quick only coarsens the grids
    t_end, t_step = 4.0, 1.0
    claims: list[Claim] = []
    numbers: dict[str, Any] = {"quick": quick, "t_end": t_end}
    t_start = time.perf_counter()

    def step(name):
        log(f"reproduce: {name} ({time.perf_counter() - t_start:.0f} s)")

    # -- Fig. 3: convergence from a 70 V offset --------------------------------------------
    step("Fig. 3")
    r = simulate(Params.create(t_end=t_end), save_every=100)
    tr = r.trace
    t = np.asarray(tr["t"].values)
    err = np.abs(np.asarray(tr["v_C"].values) - np.asarray(tr["v_C_ref"].values))
    period = 1 / 60
    early = float(np.max(err[(t >= 0.5 - period) & (t <= 0.5)]))
    final = float(r.metrics["tracking_error"])
    fig, _, _ = plot.plot_convergence(tr, title=paper.figure_title("Fig. 3", tr))
    plot.save_figure(fig, out / "fig3.png")
    numbers["fig3"] = {"error_at_0.5s": early, "error_at_end": final}
    claims.append(Claim("Fig. 3", "the error converges from a 70 V initial offset",
                        f"{early:.3g} V at 0.5 s, {final:.3g} V at {t_end:g} s",
                        "error at the end below 1 % of V_m and below the error at 0.5 s",
                        final < 0.01 * 177 and final < early, "fig3.png"))

    # -- Fig. 4 (a), (b): load steps, updated and fixed controller ---------------------------
    step("Fig. 4 (a), (b)")
    f4 = {}
    for panel, mode in (("a", "updated"), ("b", "fixed")):
        r = paper.fig4_load_step(mode, t_event=t_step, t_end=t_end)
        e = [float(x) for x in r.metrics["tracking_error"]]
        f4[panel] = dict(zip(("R60", "R80"), e, strict=True))
        fig, _, _ = plot.plot_fig4_load_step(
            r.trace, paper.FIG4_LOADS, t_event=t_step,
            title=paper.figure_title(f"Fig. 4 ({panel})", r.trace))
        plot.save_figure(fig, out / f"fig4{panel}.png")
    numbers["fig4"] = f4
    claims.append(Claim("Fig. 4 (a)", "with the controller updated, the inverter tracks "
                        "after the load steps to 60 and 80 ohm",
                        f"{f4['a']['R60']:.3g} V (60 ohm), {f4['a']['R80']:.3g} V (80 ohm)",
                        "both below 1 % of V_m",
                        max(f4["a"].values()) < 0.01 * 177, "fig4a.png"))
    claims.append(Claim("Fig. 4 (b)", "with the controller fixed at 50 ohm, 60 ohm still "
                        "tracks and 80 ohm diverges",
                        f"{f4['b']['R60']:.3g} V (60 ohm), {f4['b']['R80']:.3g} V (80 ohm)",
                        "60 ohm below 5 % of V_m, 80 ohm above 20 % of V_m",
                        f4["b"]["R60"] < 0.05 * 177 and f4["b"]["R80"] > 0.2 * 177,
                        "fig4b.png"))

    # -- Fig. 4 (c): error against the load after the step, fixed controller ---------------
    step("Fig. 4 (c)")
    loads = np.linspace(10.0, 90.0, 17 if quick else 81)
    d = paper.fig4c_sweep(loads=loads, t_event=t_step, t_end=t_end)
    fig, _, _ = plot.plot_fig4c(d, title=paper.fig4c_title(d, t_event=t_step))
    plot.save_figure(fig, out / "fig4c.png")
    ok = d["tracking_error"] < 0.01 * d["V_m"]
    above = loads[(loads > 50) & ~ok]
    lost = float(above.min()) if above.size else math.inf
    numbers["fig4c"] = {"R": loads.tolist(), "tracking_error": d["tracking_error"].tolist(),
                        "first_lost_above_50": lost, "certified_R_max": d["certified_R_max"]}
    claims.append(Claim("Fig. 4 (c)", "a fixed controller tolerates a band of loads around its "
                        "model and loses tracking as the load grows",
                        f"tracked at 50 ohm; first lost above it at {lost:g} ohm; "
                        f"certified (fixed P) below {d['certified_R_max']:.3g} ohm",
                        "tracked at 50 ohm and lost at a larger load, but nowhere inside the "
                        "certified range (the certificate guarantees convergence there; just "
                        "past its edge the divergence is slow)",
                        bool(ok[np.argmin(np.abs(loads - 50))]) and math.isfinite(lost)
                        and lost >= d["certified_R_max"] - 1e-9, "fig4c.png"))

    # -- Fig. 5: predicted and empirical cutoffs ---------------------------------------------
    grids = {"fig5_top": ("V_m", {"omega": 2 * math.pi * 60},
                          {"start": 100, "stop": 1000, "num": 31 if quick else 91}),
             "fig5_bottom": ("omega", {"V_m": 177.0},
                             {"start": 100, "stop": 3000, "num": 30 if quick else 59})}
    for name, (axis, fixed, grid) in grids.items():
        step(name.replace("_", " "))
        spec = _spec(name, {**fixed, "t_end": t_end}, {axis: grid})
        s, ds = sweep_into(out, spec)
        b = s["agreement"]["boundaries"][axis]
        what = "Fig. 5 (" + ("top" if axis == "V_m" else "bottom") + ")"
        fig, _ = plot.plot_sweep(ds, boundaries=s["agreement"]["boundaries"],
                                 title=plot.sweep_title(ds, what))
        plot.save_figure(fig, out / f"{name}.png")
        numbers[name] = {"empirical": b["empirical"], "predicted": b["predicted"],
                         "grid_step": b["grid_step"],
                         "accuracy": s["agreement"]["confusion"]["accuracy"]}
        emp, pred = b["empirical"], b["predicted"]
        both = emp is not None and pred is not None and np.isfinite(emp) and np.isfinite(pred)
        claims.append(Claim(
            "Fig. 5 " + ("top" if axis == "V_m" else "bottom"),
            f"the predicted cutoff V_m ||Gamma|| = 1 matches where tracking is lost ({axis})",
            (f"lost at {emp:.4g}, predicted {pred:.4g} (grid step {b['grid_step']:.3g})"
             if both else "no crossing found"),
            "empirical within two grid steps of the prediction",
            bool(both and abs(emp - pred) <= 2 * b["grid_step"]), f"{name}.png"))

    # -- Fig. 6: droop on top ----------------------------------------------------------------
    step("Fig. 6")
    # quick: 1 s (droop has settled well before)
    scn = paper.fig6_scenario(overrides={"t_end": 1.0} if quick else None)
    r6, rep6 = paper.fig6_droop(scn)
    fig, _ = plot.plot_droop(r6.trace, t_event=rep6["t_event"],
                             omega_ss=rep6["closed_form"]["omega"],
                             V_m_ss=rep6["closed_form"]["V_m"],
                             title=paper.figure_title("Fig. 6", r6.trace))
    plot.save_figure(fig, out / "fig6.png")
    numbers["fig6"] = rep6
    dev = abs(rep6["closed_form"]["omega"] - 2 * math.pi * 60)
    d_omega = rep6["difference"]["omega"]
    claims.append(Claim("Fig. 6", "with droop setting amplitude and frequency, the inverter "
                        "tracks the changing reference",
                        f"tracking error {rep6['tracking_error_at_end']:.3g} V at "
                        f"{rep6['t_end']:g} s; omega {rep6['settled']['omega']:.5f} rad/s vs "
                        f"closed form {rep6['closed_form']['omega']:.5f}",
                        "tracked (below 1 % of V_m), droop settled, omega within 1 % of its "
                        "droop excursion of the closed form",
                        rep6["status"] == "ok" and rep6["droop_settled"]
                        and rep6["tracking_error_at_end"] < 0.01 * 185
                        and d_omega is not None and abs(d_omega) < 0.01 * dev, "fig6.png"))

    # -- the 2-D stability map -----------------------------------------------------------------
    step("2-D map V_m x omega")
    spec = _spec("map_vm_omega", {"t_end": t_end},
                 {"V_m": {"start": 100, "stop": 1000, "num": 19 if quick else 91},
                  "omega": {"start": 100, "stop": 3000, "num": 15 if quick else 60}})
    s, ds = sweep_into(out, spec)
    fig, _ = plot.plot_sweep(ds, title=plot.sweep_title(ds, "Stability map"))
    plot.save_figure(fig, out / "map_vm_omega.png")
    acc = s["agreement"]["confusion"]["accuracy"]
    numbers["map_vm_omega"] = s["agreement"]["confusion"]
    claims.append(Claim("Theorem 1 (map)", "V_m ||Gamma|| < 1 predicts where the inverter "
                        "tracks", f"{100 * acc:.1f} % of {spec.n_points:,} grid points agree",
                        "at least 95 % agreement", acc >= 0.95, "map_vm_omega.png"))

    # -- certificates ----------------------------------------------------------------------------
    step("certificates")
    cert = certify_P()
    numbers["certificate"] = {"certified": cert.certified,
                              "relative_difference": cert.relative_difference}
    claims.append(Claim("Lyapunov P (Table I)", "the closed-form P solves "
                        "A^T P + P A = -alpha I with P > 0",
                        (f"SDP (cvxpy) agrees to {cert.relative_difference:.2e} relative"
                         if cert.relative_difference is not None
                         else f"not certified: {cert.message}"),
                        "certified, relative difference below 1e-8",
                        bool(cert.certified and cert.relative_difference is not None
                             and cert.relative_difference < 1e-8), ""))

    numbers["elapsed_s"] = time.perf_counter() - t_start
    report = {"claims": [c.__dict__ for c in claims], "numbers": numbers, "errata": ERRATA,
              "conventions": CONVENTIONS,
              "all_hold": all(c.holds for c in claims)}
    write_report(out, report, _markdown(claims, numbers, quick))
    return report


def _markdown(claims, numbers, quick) -> str:
    return render_markdown(
        "The paper, reproduced",
        [f"{'Quick run (coarser grids)' if quick else 'Full run'}: "
         f"{numbers['elapsed_s']:.0f} s; horizon {numbers['t_end']:g} s at f_s = 1 MHz. "
         "Each verdict is computed from this run."],
        claims,
        [("Errata in the paper that the tool corrects",
          [f"{i}. {e}" for i, e in enumerate(ERRATA, 1)]),
         ("Conventions the paper leaves open, as fixed here", [f"- {c}" for c in CONVENTIONS])])


def render_markdown(title: str, intro: list[str], claims: list[Claim],
                    sections: list[tuple[str, list[str]]] = (), *,
                    columns: tuple[str, str] = ("figure", "the paper says")) -> str:
    """A report: the title, ``intro`` lines, the table of claims (``columns`` name its first
    two), the figures, then each (heading, lines) of ``sections``."""
    def cell(text):
        return text.replace("|", "\\|")  # a table cell: ||Gamma|| must not split it

    lines = [f"# {title}", "", *intro, "",
             f"| {columns[0]} | {columns[1]} | measured | criterion | verdict |",
             "|---|---|---|---|---|"]
    for c in claims:
        fig = f"[{c.figure}]({c.image})" if c.image else c.figure
        lines.append(f"| {fig} | {cell(c.paper)} | {cell(c.measured)} | {cell(c.criterion)} | "
                     f"{'holds' if c.holds else 'DOES NOT HOLD'} |")
    lines += ["", "## Figures", ""]
    shown: set[str] = set()
    for c in claims:  # each figure once, under the first claim about it
        if c.image and c.image not in shown:
            shown.add(c.image)
            lines.append(f"![{c.figure}]({c.image})")
    for heading, body in sections:
        lines += ["", f"## {heading}", "", *body]
    return "\n".join(lines) + "\n"
