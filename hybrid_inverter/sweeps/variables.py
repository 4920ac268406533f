"""What a sweep's store holds: its result variables, from the metrics registry and the
layers a sweep runs (droop, the estimator, parallel inverters)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core import metrics as metrics_mod
from ..layers import droop, estimator, parallel
from .spec import SweepSpec

__all__ = ["VARIABLES", "DROOP_VARIABLES", "ESTIMATOR_VARIABLES", "variables_of"]

_FILL = {"f8": np.nan, "i8": -1, "i1": -1, "bool": False}


def _variables(metrics) -> dict[str, tuple[str, Any, str, str]]:
    return {m.name: (m.dtype, _FILL[m.dtype], m.units, m.description
                     + (" (-1: not computed)" if m.dtype in ("i1", "i8")
                        and "not computed" not in m.description else ""))
            for m in metrics}


#: Result variables: name -> (dtype, fill value, units, description): the metrics registry's
#: (hybrid_inverter.core.metrics), and what a store adds.
VARIABLES: dict[str, tuple[str, Any, str, str]] = {
    **_variables(m for m in metrics_mod.REGISTRY.values()
                 if m.name not in ("v_C_final", "i_L_final")),
    "n_steps": ("i8", -1, "1", "sampling periods simulated, round(t_end f_s)"),
    "tracked": ("bool", False, "1", "status ok and tracking error < tracked_below * V_m "
                "(under droop: the droop's V_m at the end)"),
}
#: Added for sweeps with the droop layer (hybrid_inverter.layers.droop).
DROOP_VARIABLES: dict[str, tuple[str, Any, str, str]] = _variables(droop.METRICS.values())


#: Added for sweeps with the online load estimator (hybrid_inverter.layers.estimator).
ESTIMATOR_VARIABLES: dict[str, tuple[str, Any, str, str]] = _variables(
    estimator.METRICS.values())


def variables_of(spec: SweepSpec) -> dict[str, tuple[str, Any, str, str]]:
    """The result variables of a sweep (the droop layer's, the estimator's and the parallel
    inverters' too when they are on)."""

    several = spec.inverters > 1 or spec.lines
    return {**VARIABLES, **(DROOP_VARIABLES if spec.droop else {}),
            **(ESTIMATOR_VARIABLES if spec.estimator else {}),
            **(_variables(parallel.result_metrics(spec.inverters, spec.lines))
               if several else {}),
            **(_variables(droop.result_metrics(spec.inverters))
               if several and spec.droop else {})}
