"""hybrid_inverter: batch simulator and certificates for the hybrid switching law
u = -sign(B^T P e) of the half-bridge inverter (Colón-Reyes et al.).

The package is built in parts, each importing only the parts below it (an import contract
in CI keeps it so; see the developer page of the docs):

    cli/        the command line: parse, call, print
    reports/    the paper's experiments and the beyond-the-paper report, ngspice validation
    plot/       figures
    sweeps/     sweep specs, the chunked resumable store, the sweep runner, certificate maps
    sim/        programs, engines (numba, xla, Pallas), runs, scenarios  | analysis/
    layers/     law variants, noise, the estimator, droop, parallel inverters
    core/       the sampled-data step (written once), the law, the metrics, the layer protocol
    model/      parameters, load types, theory (regulator equations, P, margins), circuits
    util/       errors, status codes, JSON, TOML, text, the files the tool writes

``analysis/`` (certificates, spectra, Pareto fronts, claim criteria) sits beside ``sim/``:
it reads results, it never runs or opens stores.  Importing the package turns on float64
in JAX (``jax_enable_x64``); JAX, numba, matplotlib and cvxpy are imported where first used.
The module paths of earlier releases (``hybrid_inverter.sweep``, ``hybrid_inverter.theory``,
...) still import, with a DeprecationWarning naming the new path (:mod:`._aliases`).
"""

from . import _aliases
from ._version import __version__
from .analysis.certify import certify_P, fixed_controller_range, robust_common_P
from .analysis.spectrum import spectrum
from .model.params import ParameterError, Params
from .sim.scenario import Event, Scenario, load_scenario, run_scenario
from .sim.simulate import SimulationResult, simulate
from .sweeps.certify import certify_sampled
from .sweeps.spec import SweepSpec, load_spec
from .sweeps.sweep import open_sweep, run_sweep
from .util import x64 as _x64  # noqa: F401  (first: float64 before any array)

__all__ = ["Params", "ParameterError", "SimulationResult", "simulate", "Scenario", "Event",
           "load_scenario", "run_scenario", "SweepSpec", "load_spec", "run_sweep", "open_sweep",
           "certify_P", "fixed_controller_range", "robust_common_P", "certify_sampled",
           "spectrum", "__version__"]

_aliases.install()  # the module paths of 0.3 (hybrid_inverter.sweep, ...) still import
