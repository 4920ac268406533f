"""Scheduled runs: the plant, the reference and the controller's model change at given times.

    [fixed]                  # the run's parameters (Table I defaults)
    t_end = 4.0
    [[events]]
    t = 1.0                  # seconds, 0 < t < t_end, increasing
    R = 80.0                 # new plant value(s): R, L, C, V_DC
    controller = "fixed"     # or "updated": P, Pi, Gamma recomputed for the new plant,
                             # or "estimated": the model follows the online estimate
    [[events]]
    t = 2.0
    V_m = 200.0              # new reference setpoints: V_m, omega (or f)

An event at time t acts from sample k = round(t f_s): the decision at that sample already
uses the new controller, and the plant advances with its new values from there.  A change of
V_m rescales the oscillator state and a change of omega only changes its speed, so the
reference stays continuous in phase.  The reference part of the controller (Pi's omega C
term) always follows the current omega; "fixed" keeps the model's R_hat, L_hat, C_hat,
"updated" sets them to the plant's new values, "estimated" hands the model to the online load
estimator (:mod:`hybrid_inverter.layers.estimator`) from the event on: it is not told the new
values, and a system already estimating (``estimator = "on"`` in [fixed]) carries on
without noticing the event.  "fixed" and "updated" stop the estimator ("fixed" keeps the
model it had reached).

The run is a sequence of segments with constant coefficients: no branch in the step, so
events cost nothing per step (the kernel only swaps coefficients at segment boundaries).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model.params import (
    MODEL_NAME,
    PARAMETERS,
    PLANT_PARAMETERS,
    ParameterError,
    Params,
    expand_per_inverter,
    known_text,
    map_leaves,
    parameter_value,
)
from ..util import jsonio
from ..util.checks import ArgumentError
from ..util.text import printable
from ..util.toml import load_toml, number, reject_unknown, require_table
from . import engines
from .run import split_at
from .simulate import (
    SimulationResult,
    check_metrics,
    check_run_arguments,
    horizon_samples,
    run_with_progress,
)

__all__ = ["ScenarioError", "Event", "Scenario", "load_scenario", "parse_scenario",
           "run_scenario"]

PLANT_FIELDS = PLANT_PARAMETERS
REFERENCE_FIELDS = ("V_m", "omega", "f")
DROOP_FIELDS = ("P_star", "Q_star", "k_p", "k_q")  # setpoints and gains of the droop layer
#: What an event may do to the controller's model (see the module's docstring).
CONTROLLER_MODES = ("fixed", "updated", "estimated")
_EVENT_FIELDS = {"t", "controller", *PLANT_FIELDS, *REFERENCE_FIELDS, *DROOP_FIELDS}



class ScenarioError(ValueError):
    """A malformed scenario (one-line message)."""


@dataclass(frozen=True)
class Event:
    """Changes at time ``t``: plant values, reference setpoints, and the controller mode."""

    t: float
    changes: dict[str, float]
    controller: str = "fixed"  # "fixed", "updated" or "estimated"


@dataclass(frozen=True)
class Scenario:
    """The starting parameters and the events, in time order."""

    values: dict[str, float]
    events: tuple[Event, ...] = ()
    name: str = ""
    source: str = field(default="", compare=False)

    def params(self) -> Params:
        return Params.create(self.values)


def _event(i: int, raw: Mapping[str, Any], t_end: float, droop_on: bool | None = None
           ) -> Event:
    where = f"events[{i}]"
    if not isinstance(raw, Mapping):
        raise ScenarioError(f"{where}: each event must be a table ([[events]])")
    unknown = set(raw) - _EVENT_FIELDS
    if unknown:
        raise ScenarioError(f"{where}: unknown field(s) "
                            f"{', '.join(printable(k, 40) for k in sorted(unknown))}: allowed "
                            f"are t, controller, "
                            f"{', '.join(PLANT_FIELDS + REFERENCE_FIELDS + DROOP_FIELDS)}")
    if "t" not in raw:
        raise ScenarioError(f"{where}: missing t (the event time in seconds)")
    t = raw["t"]
    if isinstance(t, (int, float)) and not isinstance(t, bool):
        t = number(t, f"{where}: t", ScenarioError)
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
        raise ScenarioError(f"{where}: t = {printable(repr(t), 60)} must be a finite number of "
                            "seconds")
    if not 0 < t < t_end:
        raise ScenarioError(f"{where}: t = {t:g} s is out of range: events must lie in "
                            f"0 < t < t_end = {t_end:g} s")
    changes: dict[str, float] = {}
    for name in raw:
        if name in ("t", "controller"):
            continue
        changes[name] = parameter_value(name, raw[name], f"{where}: {name}", ScenarioError)
    if "f" in changes and "omega" in changes:
        raise ScenarioError(f"{where}: give either omega or f, not both")
    if "f" in changes:
        changes["omega"] = 2 * math.pi * changes.pop("f")
    for name, value in changes.items():
        try:
            Params.create({name: value})
        except ParameterError as exc:
            raise ScenarioError(f"{where}: {exc}") from None
    if droop_on is False and any(n in changes for n in DROOP_FIELDS):
        raise ScenarioError(f"{where}: {', '.join(n for n in DROOP_FIELDS if n in changes)} "
                            "needs the droop layer: give droop parameters in [fixed] "
                            "(e.g. k_p, k_q)")
    controller = raw.get("controller")
    if controller is None:
        if any(n in changes for n in PLANT_FIELDS):
            raise ScenarioError(f"{where}: a change of the plant needs controller = "
                                "\"updated\", \"fixed\" or \"estimated\"")
        controller = "fixed"
    if controller not in CONTROLLER_MODES:
        raise ScenarioError(f"{where}: controller = {printable(repr(controller), 60)} must be "
                            "\"updated\", \"fixed\" or \"estimated\"")
    if controller == "estimated" and droop_on:
        raise ScenarioError(f"{where}: controller = \"estimated\" is out of range with the "
                            "droop layer: the estimator fits the load at a fixed reference "
                            "frequency")
    if not changes and controller == "fixed":
        raise ScenarioError(f"{where}: the event changes nothing")
    return Event(t=float(t), changes=changes, controller=controller)


def parse_scenario(data: Mapping[str, Any], *, overrides: Mapping[str, float] | None = None,
                   source: str = "") -> Scenario:
    """Validate a parsed scenario document. Raises ScenarioError (one line)."""
    require_table(data, "the scenario", ScenarioError)
    unknown = sorted(set(data) - {"events", "fixed", "scenario"})
    if unknown:
        raise ScenarioError(f"unknown section(s) {', '.join(printable(k, 40) for k in unknown)}: "
                            "allowed are [scenario], [fixed], [[events]]")
    values = dict(require_table(data.get("fixed", {}), "[fixed]", ScenarioError))
    try:  # per-inverter values: L = [..] and TOML's dotted L.1 = ...
        values = expand_per_inverter(values, "[fixed]: ")
    except ParameterError as exc:
        raise ScenarioError(str(exc)) from None
    meta = require_table(data.get("scenario", {}), "[scenario]", ScenarioError)
    reject_unknown(meta, ("description", "name"), "[scenario]", ScenarioError)
    for key in ("name", "description"):
        if not isinstance(meta.get(key, ""), str):
            raise ScenarioError(f"scenario.{key} = {printable(repr(meta[key]), 60)} must be a "
                                "string")
    for name, value in values.items():
        if name not in PARAMETERS:
            raise ScenarioError(f"[fixed]: unknown parameter {printable(repr(name), 60)}: known "
                                f"parameters are {known_text()}")
        values[name] = parameter_value(name, value, f"[fixed]: {name}", ScenarioError)
    values.update(overrides or {})
    try:
        p = Params.create(values)
    except ParameterError as exc:
        raise ScenarioError(f"[fixed] {exc}") from None
    t_end = float(p.run.t_end)
    raw_events = data.get("events", [])
    if not isinstance(raw_events, list):
        raise ScenarioError("events must be an array of tables ([[events]])")
    events = tuple(_event(i, e, t_end, p.droop is not None) for i, e in enumerate(raw_events))
    f_s = float(p.run.f_s)
    for i in range(1, len(events)):
        if round(events[i].t * f_s) <= round(events[i - 1].t * f_s):
            raise ScenarioError(f"events[{i}]: t = {events[i].t:g} s is not after "
                                f"events[{i - 1}] (t = {events[i - 1].t:g} s): events must be "
                                "in increasing time order, at least one sample apart")
    scn = Scenario(values={k: float(v) for k, v in values.items()}, events=events,
                   name=meta.get("name", ""), source=source)
    _segments(scn)  # every segment's values together, validated now, not at run time
    return scn


def load_scenario(path: str | Path, *, overrides: Mapping[str, float] | None = None
                  ) -> Scenario:
    """Read and validate a TOML scenario. Raises ScenarioError (one line)."""
    return load_toml(path, ScenarioError, "scenario", parse_scenario, overrides=overrides)


def _segments(scn: Scenario):
    """(k_start, Params) per segment, with the controller's model resolved at each event."""
    base = scn.params()
    d = {k: np.asarray(v) for k, v in base.as_dict().items()}
    d.pop("f")
    segs = [(0, dict(d))]
    f_s_all = np.unique(d["f_s"])
    if f_s_all.size != 1:
        raise ScenarioError("a scheduled batch needs one f_s for all its systems (the event "
                            "samples are shared)")
    f_s = float(f_s_all[0])
    for ev in scn.events:
        d = dict(d)
        d.update(ev.changes)
        if ev.controller == "updated":
            for plant_name, hat in MODEL_NAME.items():
                d[hat] = d[plant_name]
        segs.append((int(round(ev.t * f_s)), d))
    out = [(0, scn.params())]
    for i, (k, v) in enumerate(segs[1:]):
        try:
            out.append((k, Params.create(v)))
        except ParameterError as exc:  # e.g. a new omega too fast for the droop rate
            err = ScenarioError(f"events[{i}] (t = {scn.events[i].t:g} s): {exc.message}")
            err.index, err.shape = exc.index, exc.shape  # where in a batch (sweeps name it)
            raise err from None
    return out


def run_scenario(scn: Scenario, *, save_every: int | None = None, engine: str = "auto",
                 block_steps: int = engines.DEFAULT_BLOCK_STEPS, progress=False, metrics=None,
                 horizons=None) -> SimulationResult:
    """Simulate a scheduled run, segment by segment (metrics as :func:`simulate`; each
    segment's in ``result.segments``, and at each of ``horizons`` as :func:`simulate`).

    Values in ``scn.values`` and in the events' changes may be arrays: they broadcast into
    a batch (e.g. the load after a change as an axis), all with the same event times.
    With the droop layer, an event's V_m, omega, P_star, Q_star are new setpoints: the
    droop's own state carries over and its law is evaluated at the event.
    """
    if not isinstance(scn, Scenario):
        raise ArgumentError(f"scn must be a Scenario (load_scenario or parse_scenario), not "
                            f"{type(scn).__name__}")
    save_every, block_steps = check_run_arguments(scn.params(), save_every, block_steps)
    metrics = check_metrics(metrics)
    segs = _segments(scn)
    if len({p.droop is None for _, p in segs}) > 1:
        raise ScenarioError("droop fields in an event need the droop layer from the start: "
                            "give droop parameters in [fixed] (e.g. k_p, k_q)")
    shape = np.broadcast_shapes(*(p.shape for _, p in segs))
    segs = [(k, _broadcast_to(p, shape)) for k, p in segs]
    events = jsonio.dumps([dataclasses.asdict(e) for e in scn.events])
    # an event that changes no plant value leaves the estimator as it is (its controller
    # field then defaults to "fixed", which would stop it)
    modes = [None] + [e.controller if (e.controller != "fixed"
                                       or any(n in e.changes for n in PLANT_FIELDS)) else None
                      for e in scn.events]
    segs, modes = split_at(segs, modes, horizon_samples(segs[-1][1], horizons, segs))
    return run_with_progress(segs, segs[-1][1], save_every=save_every, block_steps=block_steps,
                             progress=progress, engine=engine, metrics=metrics, events=events,
                             modes=modes)


def _broadcast_to(p: Params, shape) -> Params:

    return map_leaves(
        lambda x: np.broadcast_to(np.asarray(x, dtype=np.float64), shape), p)
