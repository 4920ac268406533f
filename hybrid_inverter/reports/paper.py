"""The paper's experiments as functions: data first, then figures (see :mod:`.plot`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..analysis.certify import fixed_controller_range
from ..layers import droop
from ..model.params import PARAMETERS
from ..plot import run_title, style
from ..sim.scenario import Event, Scenario, load_scenario, run_scenario
from ..util.toml import shipped

__all__ = ["fig4_load_step", "fig4c_sweep", "fig4c_controllers", "fig4_panel", "fig6_droop",
           "fig6_scenario", "figure_title", "fig4c_title", "FIG4_LOADS", "FIG4C_LOADS",
           "CONTROLLERS", "TITLE_KEYS"]

#: Fig. 4 (a), (b): the load after the step at t = 1 s (from 50 ohm).
FIG4_LOADS = (60.0, 80.0)
#: Fig. 4 (c): the loads after the step, 10 to 90 ohm.
FIG4C_LOADS = np.linspace(10.0, 90.0, 81)
#: The controllers of Fig. 4 (c) side by side: the paper's two and the estimated one.
CONTROLLERS = ("fixed", "updated", "estimated")


def fig4_load_step(controller: str, *, loads=FIG4_LOADS, t_event: float = 1.0,
                   t_end: float = 4.0, save_every: int = 100, values=None):
    """Fig. 4 (a) (``controller="updated"``) or (b) (``"fixed"``): a batch, one per load.

    Returns:
        The :class:`~hybrid_inverter.sim.simulate.SimulationResult` of the batch, with a trace
        (dims ``t`` x ``system``).
    """
    scn = Scenario(values={"t_end": t_end, **(values or {})},
                   events=(Event(t_event, {"R": np.asarray(loads, float)}, controller),))
    return run_scenario(scn, save_every=save_every)


def fig4c_sweep(*, loads=FIG4C_LOADS, t_event: float = 1.0, t_end: float = 4.0,
                controller: str = "fixed", values=None) -> dict[str, Any]:
    """Fig. 4 (c): tracking error at t_end against the load after the step.

    ``controller`` is the event's mode: ``"fixed"`` (the paper's: R_hat stays 50 ohm),
    ``"updated"`` (told the new load) or ``"estimated"`` (the online estimator from t = 0,
    never told: :mod:`hybrid_inverter.layers.estimator`).
    """

    values = dict(values or {})
    if controller == "estimated":
        values.setdefault("estimator", 1.0)  # "on": estimating from t = 0
    scn = Scenario(values={"t_end": t_end, **values},
                   events=(Event(t_event, {"R": np.asarray(loads, float)}, controller),))
    r = run_scenario(scn)
    p = r.params.flat()
    cert = fixed_controller_range(50.0 if "R" not in values else values["R"],
                                  float(p.plant.L[0]), float(p.plant.C[0]))
    out = {"R": np.asarray(loads, float), "tracking_error": r.metrics["tracking_error"],
           "status": r.metrics["status"], "certified_R_max": cert.R_max,
           "certified_R_min": cert.R_min, "V_m": float(p.reference.V_m[0]),
           "controller": controller}
    if "R_estimated" in r.metrics:
        out["R_estimated"] = r.metrics["R_estimated"]
    return out


def fig4c_controllers(*, loads=FIG4C_LOADS, t_event: float = 1.0, t_end: float = 4.0,
                      values=None) -> dict[str, Any]:
    """Fig. 4 (c) with the three controllers side by side: ``errors`` per controller
    (fixed, updated, estimated), the estimated R, the certified range of the fixed one."""
    runs = {mode: fig4c_sweep(loads=loads, t_event=t_event, t_end=t_end, controller=mode,
                              values=values) for mode in CONTROLLERS}
    out = dict(runs["fixed"])
    out["errors"] = {mode: d["tracking_error"] for mode, d in runs.items()}
    out["status_by_controller"] = {mode: d["status"] for mode, d in runs.items()}
    out["R_estimated"] = runs["estimated"]["R_estimated"]
    return out


def fig4_panel(panel: str) -> tuple[Any, dict[str, Any]]:
    """One panel of Fig. 4: what to draw, and its numbers (JSON-ready, what ``fig4`` prints).

    Panels a and b give the load-step run (a trace, rows per load after the step), panel c
    the sweep of :func:`fig4c_controllers` (the fixed controller's numbers first, as the
    paper's, then each controller's) with the tracked and the certified loads.
    """
    if panel in ("a", "b"):
        mode = "updated" if panel == "a" else "fixed"
        r = fig4_load_step(mode)
        rows = [{"R_after": R, "controller": mode,
                 "tracking_error_at_4s": float(r.metrics["tracking_error"][j]),
                 "rms_error_at_4s": float(r.metrics["rms_error"][j]),
                 "status": int(r.metrics["status"][j])}
                for j, R in enumerate(FIG4_LOADS)]
        return r, {"panel": panel, "controller": mode, "rows": rows}
    if panel != "c":
        raise ValueError(f"panel {panel!r} is unknown: choose a, b or c")
    d = fig4c_controllers()

    def tracked_range(err):
        tracked = d["R"][np.asarray(err) < 0.01 * d["V_m"]]
        return [float(tracked.min()), float(tracked.max())] if tracked.size else None

    return d, {"panel": "c", "R": d["R"].tolist(),
               "tracking_error_at_4s": d["tracking_error"].tolist(),
               "certified_R_max": d["certified_R_max"],
               "tracked_R": tracked_range(d["tracking_error"]),
               "by_controller": {m: {"tracking_error_at_4s": np.asarray(e).tolist(),
                                     "tracked_R": tracked_range(e)}
                                 for m, e in d["errors"].items()},
               "R_estimated": d["R_estimated"].tolist()}


def fig6_droop(scenario=None, *, save_every: int = 100) -> tuple[Any, dict[str, Any]]:
    """Fig. 6: droop over the hybrid law; the run, its closed-form operating point, settling.

    Args:
        scenario: a droop :class:`~hybrid_inverter.sim.scenario.Scenario` (default: the shipped
            ``scenarios/fig6_droop.toml`` values, V_m* 177 -> 185 V at t = 0.2 s).

    Returns:
        ``(result, report)``: the run with its trace, and a JSON-ready dict with the settled
        values against the closed form and the settling times after the (first) event.
    """

    scn = scenario if scenario is not None else fig6_scenario()
    r = run_scenario(scn, save_every=save_every)
    s = r.summary()
    t_event = scn.events[0].t if scn.events else 0.0
    tr = r.trace
    t = np.asarray(tr["t"].values)
    omega_ss, V_ss = s["omega_ss"], s["V_m_ss"]  # None where there is no operating point
    amp = np.asarray(tr["v_C_amplitude"].values)
    omega = np.asarray(tr["omega_ref"].values)
    after = t >= t_event
    have = omega_ss is not None and V_ss is not None and s["P_ss"] is not None

    def finite(x):
        x = float(x)
        return x if np.isfinite(x) else None  # JSON has no NaN / inf

    def minus(a, b):
        return None if a is None or b is None else finite(a - b)

    report = {
        "t_event": t_event,
        "closed_form": {"V_m": V_ss, "omega": omega_ss, "P": s["P_ss"]},
        "settled": {"V_m": s["V_m_final"], "omega": s["omega_final"], "P": s["P_final"],
                    "Q": s["Q_final"], "v_C_amplitude": finite(amp[-1])},
        "difference": {"omega": minus(s["omega_final"], omega_ss),
                       "V_m": minus(s["V_m_final"], V_ss),
                       "P_relative": (minus(s["P_final"], s["P_ss"]) / s["P_ss"]
                                      if have and s["P_final"] is not None else None),
                       "v_C_amplitude": minus(finite(amp[-1]), V_ss)},
        "tracking_error_at_end": s["tracking_error"],
        "t_end": s["t_end"],
        "droop_settled": s["droop_settled"],
        "status": s["status"],
        "t_fault": s["t_fault"],
        "parameters": {k: s[k] for k in ("k_p", "k_q", "P_star", "Q_star", "f_lpf", "k_sogi",
                                         "f_droop", "V_m", "omega", "R")},
    }
    if have and np.any(after):
        # settling after the event: omega within 2 % of its largest deviation from the
        # operating point, the amplitude of v_C within 1 % of the settled V_m
        band_omega = 0.02 * float(np.max(np.abs(omega[after] - omega_ss)))
        band_amplitude = 0.01 * V_ss
        report.update({
            "settling_time_omega": finite(droop.settling_time(
                t, omega, omega_ss, after=t_event, band=band_omega) - t_event),
            "settling_band_omega": band_omega,
            "settling_time_amplitude": finite(droop.settling_time(
                t, amp, V_ss, after=t_event, band=band_amplitude) - t_event),
            "settling_band_amplitude": band_amplitude,
        })
    return r, report


def fig6_scenario(overrides=None):
    """The shipped Fig. 6 scenario (``scenarios/fig6_droop.toml``), ``overrides`` on [fixed].

    Read from the package's data, so it is the same file wherever the tool is installed.
    """

    return load_scenario(shipped("scenario")["fig6_droop"], overrides=overrides)


#: The key parameters the title of each of the paper's figures drawn from a run states.
TITLE_KEYS = {"Fig. 3": ("R", "V_m", "f", "f_s", "v_C0"), "Fig. 4": ("R", "V_m", "f", "f_s"),
              "Fig. 6": ("R", "k_p", "k_q", "f_lpf", "f_s")}


def figure_title(figure: str, trace) -> str:
    """The title ``reproduce`` and the ``fig4`` / ``fig6`` commands give one of the paper's
    figures drawn from a run (``figure``: "Fig. 3", "Fig. 4 (a)", ...): the figure, then
    the run's :data:`TITLE_KEYS` and its events, read from its trace."""

    # Fig. 4's batch starts at Table I's load (its trace holds the loads after the step)
    start = {"R": PARAMETERS["R"].default} if figure.startswith("Fig. 4") else None
    return run_title(trace, figure, TITLE_KEYS[figure[:6]], start=start)


def fig4c_title(data, *, t_event: float = 1.0, what: str = "Fig. 4 (c)") -> str:
    """The title of Fig. 4 (c) from its data (:func:`fig4c_sweep` or
    :func:`fig4c_controllers`): the load before the step, V_m, the loads after it."""

    R = np.asarray(data["R"], float)
    return style.title(what, style.quantity("R", 50.0), style.quantity("V_m", data["V_m"]),
                       f"at {style.quantity('t', float(t_event), 's')}: $R$ = "
                       f"{R.min():g} to {R.max():g} $\\Omega$")
