"""The paper's experiments as functions: data first, then figures (see :mod:`.plot`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .scenario import Event, Scenario, run_scenario

__all__ = ["fig4_load_step", "fig4c_sweep", "FIG4_LOADS", "FIG4C_LOADS"]

#: Fig. 4 (a), (b): the load after the step at t = 1 s (from 50 ohm).
FIG4_LOADS = (60.0, 80.0)
#: Fig. 4 (c): the loads after the step, 10 to 90 ohm.
FIG4C_LOADS = np.linspace(10.0, 90.0, 81)


def fig4_load_step(controller: str, *, loads=FIG4_LOADS, t_event: float = 1.0,
                   t_end: float = 4.0, save_every: int = 100, values=None):
    """Fig. 4 (a) (``controller="updated"``) or (b) (``"fixed"``): a batch, one per load.

    Returns:
        The :class:`~hybrid_inverter.simulate.SimulationResult` of the batch, with a trace
        (dims ``t`` x ``system``).
    """
    scn = Scenario(values={"t_end": t_end, **(values or {})},
                   events=(Event(t_event, {"R": np.asarray(loads, float)}, controller),))
    return run_scenario(scn, save_every=save_every)


def fig4c_sweep(*, loads=FIG4C_LOADS, t_event: float = 1.0, t_end: float = 4.0,
                controller: str = "fixed", values=None) -> dict[str, Any]:
    """Fig. 4 (c): tracking error at t_end against the load after the step (fixed P)."""
    from .certify import fixed_controller_range

    scn = Scenario(values={"t_end": t_end, **(values or {})},
                   events=(Event(t_event, {"R": np.asarray(loads, float)}, controller),))
    r = run_scenario(scn)
    p = r.params.flat()
    cert = fixed_controller_range(50.0 if "R" not in (values or {}) else values["R"],
                                  float(p.plant.L[0]), float(p.plant.C[0]))
    return {"R": np.asarray(loads, float), "tracking_error": r.metrics["tracking_error"],
            "status": r.metrics["status"], "certified_R_max": cert.R_max,
            "certified_R_min": cert.R_min, "V_m": float(p.reference.V_m[0])}
