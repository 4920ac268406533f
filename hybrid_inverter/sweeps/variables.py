"""What a sweep's store holds: its result variables, from the metrics registry and the
layers a sweep runs (each layer says what it stores)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core import metrics as metrics_mod
from ..layers import LAYERS
from .spec import SweepSpec

__all__ = ["VARIABLES", "variables_of"]

_FILL = {"f8": np.nan, "i8": -1, "i1": -1, "bool": False}


def _variables(metrics) -> dict[str, tuple[str, Any, str, str]]:
    return {m.name: (m.dtype, _FILL[m.dtype], m.units, m.description
                     + (" (-1: not computed)" if m.dtype in ("i1", "i8")
                        and "not computed" not in m.description else ""))
            for m in metrics}


#: Result variables: name -> (dtype, fill value, units, description): the metrics registry's
#: (hybrid_inverter.core.metrics), and what a store adds.
VARIABLES: dict[str, tuple[str, Any, str, str]] = {
    **_variables(metrics_mod.REGISTRY[name] for name in metrics_mod.computed(metrics_mod.DEFAULT)
                 if name not in ("v_C_final", "i_L_final")),
    "n_steps": ("i8", -1, "1", "sampling periods simulated, round(t_end f_s)"),
    "tracked": ("bool", False, "1", "status ok and tracking error < tracked_below * V_m "
                "(under droop: the droop's V_m at the end)"),
}


def variables_of(spec: SweepSpec) -> dict[str, tuple[str, Any, str, str]]:
    """The result variables of a sweep: :data:`VARIABLES`, the metrics its spec asks for
    beyond them (``[metrics] extra``), then what each layer of the
    registry stores for it (:meth:`hybrid_inverter.core.layer.Layer.stored_metrics`: the
    droop's, the estimator's, the parallel inverters', where the spec runs them)."""
    out = dict(VARIABLES)
    # the metrics it asks for beyond the default, after the default's (registry order)
    out.update(_variables(metrics_mod.REGISTRY[name] for name in metrics_mod.computed(spec.metrics)
                          if name not in VARIABLES and name not in ("v_C_final", "i_L_final")))
    for kind in LAYERS:
        out.update(_variables(kind.stored_metrics(spec)))
    return out
