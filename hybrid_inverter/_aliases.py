"""The module paths of releases before the packages by part, kept as aliases.

Until 0.4.0 the library was one flat package (``hybrid_inverter.sweep``,
``hybrid_inverter.theory``, ...).  Each old path still imports, as the module that now holds
its code (``import hybrid_inverter.sweep`` gives :mod:`hybrid_inverter.sweeps.sweep`), with a
DeprecationWarning naming the new path.  ``simulate`` and ``spectrum`` are not aliased: those
names are the package's functions.  Nothing here imports a module until an old path is
asked for.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

#: Old module (under ``hybrid_inverter.``) -> where its code lives now.
OLD_PATHS = {
    "jsonio": "util.jsonio", "checks": "util.checks", "status": "util.status",
    "outputs": "util.outputs", "params": "model.params", "plant": "model.plant",
    "theory": "model.theory", "discretize": "model.discretize", "circuits": "model.circuits",
    "step": "core.step", "law": "core.law", "metrics": "core.metrics", "layer": "core.layer",
    "verdict": "core.verdict", "variants": "layers.variants", "noise": "layers.noise",
    "estimator": "layers.estimator", "droop": "layers.droop", "parallel": "layers.parallel",
    "program": "sim.program", "run": "sim.run", "scenario": "sim.scenario",
    "engines": "sim.engines", "info": "sim.info", "cf": "sim.cf", "io": "sim.io",
    "certify": "analysis.certify", "pareto": "analysis.pareto", "criteria": "analysis.criteria",
    "spec": "sweeps.spec", "store": "sweeps.store", "sweep": "sweeps.sweep",
    "style": "plot.style", "paper": "reports.paper", "reproduce": "reports.reproduce",
    "beyond": "reports.beyond", "spice": "reports.spice",
}


class _Alias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds ``hybrid_inverter.OLD`` and loads it as the module of its new path."""

    @staticmethod
    def new_path(fullname: str) -> str | None:
        """The module an old path names now (its submodules too: ``hybrid_inverter.engines.
        xla`` is ``hybrid_inverter.sim.engines.xla``), or None for any other name."""
        parts = fullname.split(".")
        if len(parts) < 2 or parts[0] != "hybrid_inverter" or parts[1] not in OLD_PATHS:
            return None
        return ".".join(["hybrid_inverter", OLD_PATHS[parts[1]], *parts[2:]])

    def find_spec(self, fullname, path=None, target=None):
        if self.new_path(fullname) is None:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        new = self.new_path(spec.name)
        warnings.warn(f"{spec.name} is now {new} (the old path is an alias, to be removed)",
                      DeprecationWarning, stacklevel=2)
        return importlib.import_module(new)

    def exec_module(self, module):
        pass


def install() -> None:
    """Put the finder first on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _Alias) for f in sys.meta_path):
        sys.meta_path.insert(0, _Alias())  # before the path finder: an old package's
        # submodules must not load a second time under the old name
