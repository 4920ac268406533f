"""Figures: they draw what they are given (no physics here) and return their artists.

:mod:`.style` (print widths, symbols and units, titles, legends), :mod:`.common` (new
figures, saving, titles from values), :mod:`.traces` (one run over time), :mod:`.maps`
(sweeps, Pareto fronts, parallel inverters' maps) and :mod:`.spectrum`.  The figure
functions are importable from here.
"""

from . import style
from .certified import plot_certified_map, plot_certified_rate
from .common import run_title, save_figure, sweep_title
from .maps import (
    plot_fig4c,
    plot_grouped,
    plot_parallel,
    plot_parallel_droop,
    plot_pareto,
    plot_sweep,
    plot_sweep_1d,
    plot_sweep_2d,
    plot_sweeps_1d,
    plot_variable,
)
from .spectrum import plot_pq, plot_spectrum
from .traces import (
    plot_convergence,
    plot_droop,
    plot_fig4_load_step,
    plot_parallel_step,
    plot_schedule,
)

#: The print style (width, font sizes) figures are drawn in: see :mod:`.style`.
figure_style = style.figure_style

__all__ = ["style", "figure_style", "run_title", "save_figure", "sweep_title", "plot_convergence",
           "plot_droop", "plot_fig4_load_step", "plot_parallel_step", "plot_schedule",
           "plot_fig4c", "plot_parallel", "plot_parallel_droop", "plot_pareto", "plot_sweep",
           "plot_sweep_1d", "plot_sweep_2d", "plot_sweeps_1d", "plot_variable", "plot_spectrum",
           "plot_grouped", "plot_pq", "plot_certified_rate", "plot_certified_map"]
