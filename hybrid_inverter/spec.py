"""Sweep specs: a TOML file naming fixed values, grid axes and the tracking criterion.

    [sweep]                      # optional
    name = "Fig. 5 top"
    [fixed]                      # anything not swept; defaults are the paper's Table I
    t_end = 4.0
    [axes]                       # in this order: the dimensions of the result
    V_m = { start = 100, stop = 1000, num = 91 }      # linear; scale = "log" allowed
    omega = [377.0, 754.0]                            # or an explicit list
    [metrics]
    tracked_below = 0.01         # tracked: tracking error below this fraction of V_m

Any parameter of :data:`hybrid_inverter.params.PARAMETERS` may be fixed or an axis.
Every value is validated when the spec is loaded (:class:`SpecError`, one line).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._toml import load_toml
from .params import PARAMETERS, ParameterError, Params

__all__ = ["SpecError", "SweepSpec", "load_spec", "parse_spec", "DEFAULT_TRACKED_BELOW"]

DEFAULT_TRACKED_BELOW = 0.01
_SECTIONS = {"sweep", "fixed", "axes", "metrics", "events"}


class SpecError(ValueError):
    """A malformed or out-of-range sweep spec (the message is one line)."""


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: fixed values, ordered axes with their grid values, the criterion."""

    fixed: dict[str, float]
    axes: dict[str, np.ndarray]  # name -> 1-D float64 values, in dimension order
    tracked_below: float = DEFAULT_TRACKED_BELOW
    name: str = ""
    description: str = ""
    source: str = field(default="", compare=False)  # where it was read from
    #: scheduled changes (as in a scenario); an axis named "events.I.FIELD" sweeps FIELD
    #: of event I (e.g. the load after a step)
    events: tuple = ()

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.axes.values())

    @property
    def n_points(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64))

    def canonical(self) -> dict[str, Any]:
        """A JSON-ready description that identifies the grid (stored with the results)."""
        return {
            "name": self.name,
            "description": self.description,
            "fixed": {k: float(v) for k, v in self.fixed.items()},
            # a list, not a table: the order of the axes is the order of the dimensions
            "axes": [[k, [float(x) for x in v]] for k, v in self.axes.items()],
            "metrics": {"tracked_below": float(self.tracked_below)},
            "events": [{"t": e.t, "controller": e.controller,
                        "changes": {k: float(v) for k, v in e.changes.items()}}
                       for e in self.events],
        }

    def canonical_json(self) -> str:
        return json.dumps(self.canonical(), sort_keys=True)

    @property
    def droop(self) -> bool:
        """Whether the sweep runs the droop layer (any droop parameter fixed or swept)."""
        from .params import DROOP_PARAMETERS

        names = list(self.fixed) + [n.split(".")[-1] for n in self.axes]
        return any(n in DROOP_PARAMETERS for n in names)

    def params(self, flat_index: np.ndarray | None = None) -> Params:
        """Validated parameters of the grid points at ``flat_index`` (C order; all if None)."""
        names = list(self.axes)
        if flat_index is None:
            flat_index = np.arange(self.n_points)
        idx = np.unravel_index(np.asarray(flat_index, dtype=np.int64), self.shape)
        values: dict[str, Any] = dict(self.fixed)
        for name, i in zip(names, idx, strict=True):
            if not name.startswith("events."):
                values[name] = self.axes[name][i]
        return Params.create(values)

    def scenario(self, flat_index: np.ndarray):
        """The scheduled run of the grid points at ``flat_index`` (values as arrays)."""
        import dataclasses

        from .scenario import Scenario

        idx = np.unravel_index(np.asarray(flat_index, dtype=np.int64), self.shape)
        values: dict[str, Any] = dict(self.fixed)
        events = [dataclasses.replace(e, changes=dict(e.changes)) for e in self.events]
        for name, i in zip(self.axes, idx, strict=True):
            v = self.axes[name][i]
            if name.startswith("events."):
                _, j, fld = name.split(".")
                events[int(j)].changes["omega" if fld == "f" else fld] = (
                    2 * math.pi * v if fld == "f" else v)
            else:
                values[name] = v
        return Scenario(values=values, events=tuple(events), name=self.name)


def _axis_values(name: str, raw: Any) -> np.ndarray:
    where = f"axes.{name}"
    if isinstance(raw, list):
        if not raw:
            raise SpecError(f"{where}: the list of values is empty (give at least one value)")
        try:
            values = np.asarray([float(x) for x in raw], dtype=np.float64)
        except (TypeError, ValueError):
            raise SpecError(f"{where}: every value must be a number, got {raw!r}") from None
        return values
    if not isinstance(raw, Mapping):
        raise SpecError(f"{where}: expected a list of values or "
                        "{{ start = ..., stop = ..., num = ... }}, got {raw!r}")
    if "values" in raw:
        return _axis_values(name, raw["values"])
    unknown = set(raw) - {"start", "stop", "num", "scale"}
    if unknown:
        raise SpecError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}: allowed are "
                        "start, stop, num, scale (or values)")
    missing = [k for k in ("start", "stop", "num") if k not in raw]
    if missing:
        raise SpecError(f"{where}: missing {', '.join(missing)} (a range needs start, stop, num)")
    num = raw["num"]
    if not isinstance(num, int) or isinstance(num, bool) or num < 1:
        raise SpecError(f"{where}: num = {num!r} must be an integer >= 1")
    try:
        start, stop = float(raw["start"]), float(raw["stop"])
    except (TypeError, ValueError):
        raise SpecError(f"{where}: start and stop must be numbers") from None
    if not (math.isfinite(start) and math.isfinite(stop)):
        raise SpecError(f"{where}: start = {start:g} and stop = {stop:g} must be finite")
    scale = raw.get("scale", "linear")
    if scale == "linear":
        return np.linspace(start, stop, num)
    if scale == "log":
        if start <= 0 or stop <= 0:
            raise SpecError(f"{where}: scale = \"log\" needs start > 0 and stop > 0, got "
                            f"start = {start:g}, stop = {stop:g}")
        return np.geomspace(start, stop, num)
    raise SpecError(f"{where}: scale = {scale!r} must be \"linear\" or \"log\"")


def parse_spec(data: Mapping[str, Any], *, overrides: Mapping[str, float] | None = None,
               source: str = "") -> SweepSpec:
    """Validate a parsed TOML document (and ``--set`` overrides of fixed values)."""
    unknown = set(data) - _SECTIONS
    if unknown:
        raise SpecError(f"unknown section(s) [{'], ['.join(sorted(unknown))}]: allowed are "
                        "[sweep], [fixed], [axes], [metrics]")
    meta = data.get("sweep", {})
    fixed_raw = dict(data.get("fixed", {}))
    axes_raw = data.get("axes", {})
    metrics = data.get("metrics", {})
    for section, value in (("sweep", meta), ("fixed", fixed_raw), ("axes", axes_raw),
                           ("metrics", metrics)):
        if not isinstance(value, Mapping):
            raise SpecError(f"[{section}] must be a table")
    if not axes_raw:
        raise SpecError("[axes] is empty: a sweep needs at least one axis")
    raw_events = data.get("events", [])
    if not isinstance(raw_events, list):
        raise SpecError("events must be an array of tables ([[events]])")
    event_axes = [n for n in axes_raw if n.startswith("events.")]
    for name in event_axes:
        parts = name.split(".")
        if (len(parts) != 3 or not parts[1].isdigit() or int(parts[1]) >= len(raw_events)
                or parts[2] not in ("R", "L", "C", "V_DC", "V_m", "omega", "f")):
            raise SpecError(f"axes.{name}: an event axis is named events.I.FIELD with I the "
                            f"index of an [[events]] entry (0..{len(raw_events) - 1}) and FIELD "
                            "one of R, L, C, V_DC, V_m, omega, f")
    for name in list(fixed_raw) + [n for n in axes_raw if n not in event_axes] + list(
            overrides or {}):
        if name not in PARAMETERS:
            raise SpecError(f"unknown parameter {name!r}: known parameters are "
                            f"{', '.join(PARAMETERS)}")
    fixed: dict[str, float] = {}
    for name, value in fixed_raw.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SpecError(f"fixed.{name} = {value!r} must be a number")
        fixed[name] = float(value)
    for name, value in (overrides or {}).items():
        if name in axes_raw:
            raise SpecError(f"--set {name}: {name} is an axis of this sweep, not a fixed value")
        fixed[name] = float(value)
    axes = {name: _axis_values(name, raw) for name, raw in axes_raw.items()}
    events = _events(raw_events, axes, fixed)
    names = set(fixed) | {n for n in axes if not n.startswith("events.")}
    if {"f", "omega"} <= names:
        raise SpecError("give either omega or f, not both (omega = 2 pi f)")
    for name in fixed:
        if name in axes:
            raise SpecError(f"{name} is both fixed and an axis")
    # Validate every value where it stands: the fixed ones together, each axis alone.
    try:
        Params.create(fixed)
    except ParameterError as exc:
        raise SpecError(f"[fixed] {exc}") from None
    for name, values in axes.items():
        if name.startswith("events."):
            name_ = name.split(".")[2]
            try:
                Params.create({name_: values})
            except ParameterError as exc:
                raise SpecError(f"axes.{name}: {exc}") from None
            continue
        try:
            Params.create({**fixed, name: values})
        except ParameterError as exc:
            raise SpecError(f"axes.{name}: {exc}") from None
    unknown_metrics = set(metrics) - {"tracked_below"}
    if unknown_metrics:
        raise SpecError(f"[metrics]: unknown key(s) {', '.join(sorted(unknown_metrics))}: "
                        "allowed is tracked_below")
    tracked_below = metrics.get("tracked_below", DEFAULT_TRACKED_BELOW)
    if (isinstance(tracked_below, bool) or not isinstance(tracked_below, (int, float))
            or not (0 < float(tracked_below) < math.inf)):
        raise SpecError(f"metrics.tracked_below = {tracked_below!r} must be a number > 0 "
                        "(a fraction of V_m)")
    unknown_meta = set(meta) - {"name", "description"}
    if unknown_meta:
        raise SpecError(f"[sweep]: unknown key(s) {', '.join(sorted(unknown_meta))}: allowed "
                        "are name, description")
    return SweepSpec(fixed=fixed, axes=axes, tracked_below=float(tracked_below),
                     name=str(meta.get("name", "")), description=str(meta.get("description", "")),
                     source=source, events=events)


def _events(raw_events, axes, fixed):
    """Validate [[events]] of a sweep (event times before every grid point's t_end)."""
    if not raw_events:
        return ()
    from .scenario import ScenarioError, _event

    if "t_end" in axes or "f_s" in axes:
        raise SpecError("a sweep with [[events]] cannot have t_end or f_s as an axis")
    t_end = float(fixed.get("t_end", PARAMETERS["t_end"].default))
    from .params import DROOP_PARAMETERS

    droop_on = any(n in DROOP_PARAMETERS for n in list(fixed) + list(axes))
    out = []
    for i, raw in enumerate(raw_events):
        if not isinstance(raw, Mapping):
            raise SpecError(f"events[{i}]: each event must be a table ([[events]])")
        probe = dict(raw)
        for name, values in axes.items():  # axis-driven fields count as changes
            if name.startswith(f"events.{i}."):
                probe[name.split(".")[2]] = float(values[0])
        try:
            ev = _event(i, probe, t_end, droop_on)
        except ScenarioError as exc:
            raise SpecError(str(exc)) from None
        changes = {k: v for k, v in ev.changes.items()
                   if f"events.{i}.{k}" not in axes
                   and not (k == "omega" and f"events.{i}.f" in axes)}
        out.append(type(ev)(t=ev.t, changes=changes, controller=ev.controller))
    times = [e.t for e in out]
    if any(b <= a for a, b in zip(times, times[1:], strict=False)):
        raise SpecError("events must be in increasing time order")
    # every segment's values together (e.g. a new omega against the droop rate), with the
    # first grid value of each axis
    from .scenario import Event, Scenario, _segments

    probe_values = dict(fixed)
    probe_values.update({k: float(v[0]) for k, v in axes.items() if not k.startswith("events.")})
    probe_events = []
    for i, ev in enumerate(out):
        changes = dict(ev.changes)
        changes.update({k.split(".")[2]: float(v[0]) for k, v in axes.items()
                        if k.startswith(f"events.{i}.")})
        if "f" in changes:
            changes["omega"] = 2 * math.pi * changes.pop("f")
        probe_events.append(Event(t=ev.t, changes=changes, controller=ev.controller))
    try:
        _segments(Scenario(values=probe_values, events=tuple(probe_events)))
    except ScenarioError as exc:
        raise SpecError(str(exc)) from None
    return tuple(out)


def load_spec(path: str | Path, *, overrides: Mapping[str, float] | None = None) -> SweepSpec:
    """Read and validate a TOML sweep spec. Raises SpecError (one line)."""
    return load_toml(path, SpecError, "spec", parse_spec, overrides=overrides)
