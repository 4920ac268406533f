"""Beyond the paper in one run: the maps the paper does not draw, with a verdict per claim.

    hybrid-inverter reproduce --beyond            # the shipped specs' grids
    hybrid-inverter reproduce --beyond --quick    # coarser grids, the same horizons (CI)

Writes into ``--out-dir`` (default ``reproduce/``, beside the paper's report, whose files it
leaves alone) one PNG per map, ``report_beyond.md`` and ``report_beyond.json``, and the
sweeps' stores under ``stores/`` (one per shipped spec, named after it).  Each claim is a
finding of the tutorials' findings beyond the paper (sampling rate and delay, dwell, Pareto
fronts, loads beyond R, fixed controllers, an unknown load, parallel inverters), stated
with the quantity measured, a criterion and a verdict computed from this run; nothing is
written by hand.
The rows, the markdown, the checks of the folder and the stores are
:mod:`hybrid_inverter.reports.reproduce`'s.

``--quick`` runs each shipped spec on a coarser grid (the section names the axes; the
report lists every change, computed from the two specs).  The horizons stay the specs'
own: the physics is slow (A's eigenvalues -4 +/- 943j 1/s), 2 s from rest and 4 s from the
Fig. 3 start are what the error needs to settle into its band.

The sections are modules of this package (:mod:`.sampling`, :mod:`.pareto`, :mod:`.loads`,
:mod:`.estimated`, :mod:`.parallel`, :mod:`.nonlinear`); what they run through is
:mod:`.context`.

Adding a section
----------------
One function (in a module of its own, or beside its kin) and one entry of
:data:`SECTIONS`::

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

import os
import time
from pathlib import Path
from typing import Any

from ...util.checks import one_of
from ..reproduce import Claim, render_markdown, write_report
from ..reproduce import check_outputs as _check_outputs
from .certified import _certified
from .context import REPORT, SIZES, TINY_T_END, Context, Section
from .estimated import FIG4C, _estimated
from .loads import FIXED_CONTROLLER, LOAD_MAPS, _fixed_controller, _loads
from .nonlinear import FIGURES as NONLINEAR_FIGURES
from .nonlinear import STORES as NONLINEAR_STORES
from .nonlinear import _nonlinear
from .parallel import _parallel, _parallel_droop
from .pareto import _pareto
from .sampling import _sampling_delay, _sampling_dwell

__all__ = ["SECTIONS", "REPORT", "SIZES", "output_files", "stores", "check_outputs",
           "reproduce_beyond"]

#: The report's sections, in order: one function and one entry each (see the module's
#: docstring).
SECTIONS: list[Section] = [
    Section("Sampling rate and delay", _sampling_delay,
            ("sampling_delay.png", "certified_sampling.png"), ("sampling_delay",)),
    Section("A minimum dwell", _sampling_dwell, ("sampling_dwell.png",), ("sampling_dwell",)),
    Section("A certified bound at finite f_s", _certified, ("certified_r_vm.png",),
            ("certified_r_vm",)),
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
    Section("Nonlinear loads and a law that needs no load model", _nonlinear,
            NONLINEAR_FIGURES, NONLINEAR_STORES),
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
         "the tutorials' findings beyond the paper, checked again by this run: each verdict "
         f"is computed from it. Horizons: {horizons}."],
        claims, body, columns=("map", "claim"))
