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
    lost_above = 0.5             # verdict lost: v_C's DC + fundamental off by this fraction
    growth = 1.5                 # verdict lost: the per-period error grows by this factor
    extra = ["iec_ratio"]        # metrics not computed by default (the power-quality ones:
                                 # iec_ratio, current_thd, peak_deviation, recovery_time)

Any parameter of :data:`hybrid_inverter.model.params.PARAMETERS` may be fixed or an axis.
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

from ..core import metrics as metrics_mod
from ..core.verdict import GROWTH, LOST_ABOVE, ThresholdError, check_threshold
from ..model.params import (
    DROOP_TRIGGERS,
    PARALLEL_PARAMETERS,
    PARAMETERS,
    PER_INVERTER,
    ParameterError,
    Params,
    axis_parameter,
    drop_absent_inverters,
    expand_per_inverter,
    known_text,
    parameter_value,
)
from ..sim.scenario import (
    DROOP_FIELDS,
    PLANT_FIELDS,
    REFERENCE_FIELDS,
    Event,
    Scenario,
    ScenarioError,
    _event,
    _segments,
)
from ..util import jsonio
from ..util.text import printable
from ..util.toml import load_toml, number, reject_unknown, require_table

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
    #: the verdict's thresholds (hybrid_inverter.core.verdict); converged is ``tracked_below``
    lost_above: float = 0.5
    growth: float = 1.5
    name: str = ""
    description: str = ""
    source: str = field(default="", compare=False)  # where it was read from
    #: scheduled changes (as in a scenario); an axis named "events.I.FIELD" sweeps FIELD
    #: of event I (e.g. the load after a step)
    events: tuple = ()
    #: the loop metrics it computes beyond :data:`hybrid_inverter.core.metrics.DEFAULT`
    #: (``[metrics] extra``; with the loop metrics they need)
    extra: tuple[str, ...] = ()

    @property
    def metrics(self) -> tuple[str, ...]:
        """The loop metrics its runs compute."""
        return metrics_mod.with_needs(metrics_mod.DEFAULT + tuple(self.extra))

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.axes.values())

    @property
    def n_points(self) -> int:
        """Grid points (an exact Python integer, whatever the grid's size)."""
        return math.prod(len(v) for v in self.axes.values())

    @property
    def system_steps(self) -> int:
        """Sampling periods summed over every grid point: the sweep's cost."""
        values, _ = self._values_and_events(self._grid())
        t_end = np.asarray(values.get("t_end", PARAMETERS["t_end"].default), dtype=np.float64)
        f_s = np.asarray(values.get("f_s", PARAMETERS["f_s"].default), dtype=np.float64)
        n = np.rint(t_end * f_s)
        return int(np.sum(n, dtype=np.float64)) * (self.n_points // max(1, n.size))

    def _grid(self) -> dict[str, np.ndarray]:
        """Each axis's values shaped to broadcast over the grid: (1, .., n_k, .., 1)."""
        nd = len(self.axes)
        return {name: v.reshape([v.size if j == k else 1 for j in range(nd)])
                for k, (name, v) in enumerate(self.axes.items())}

    def _values_and_events(self, axis_values: Mapping[str, np.ndarray]):
        """The parameter values and events for some values of every axis."""
        import dataclasses

        values: dict[str, Any] = dict(self.fixed)
        events = [dataclasses.replace(e, changes=dict(e.changes)) for e in self.events]
        for name, v in axis_values.items():
            if name.startswith("events."):
                _, j, fld = name.split(".")
                events[int(j)].changes["omega" if fld == "f" else fld] = (
                    2 * math.pi * v if fld == "f" else v)
            else:
                values[name] = v
        return values, tuple(events)

    def _at_point(self, exc: Exception) -> str:
        """The grid point a located error of :meth:`validate_points` refers to."""
        idx, shape = getattr(exc, "index", None), getattr(exc, "shape", None)
        if idx is None or shape is None or len(shape) != len(self.axes) or not idx:
            return ""
        parts = [f"{name} = {values[i]:g}" for (name, values), i, n
                 in zip(self.axes.items(), idx, shape, strict=True) if n > 1 or values.size == 1]
        return f"at the grid point {', '.join(parts)}: " if parts else ""

    def validate_points(self) -> None:
        """Validate every grid point (and every segment of its schedule) as one batch.

        The axes broadcast against each other, so the cost is that of the largest product
        of the axes that one check involves, not of the grid.  Raises SpecError naming the
        first invalid grid point.
        """

        values, events = self._values_and_events(self._grid())
        try:
            if events:
                _segments(Scenario(values=values, events=events))
            else:
                Params.create(values)
        except (ParameterError, ScenarioError) as exc:
            text = getattr(exc, "message", None) or str(exc)
            raise SpecError(f"{self._at_point(exc)}{text}") from None

    @classmethod
    def from_canonical(cls, text: str, source: str = "") -> SweepSpec:
        """The spec a store was made from, rebuilt from its :meth:`canonical_json`."""

        d = json.loads(text)
        return cls(fixed={k: float(v) for k, v in d["fixed"].items()},
                   axes={k: np.asarray(v, dtype=np.float64) for k, v in d["axes"]},
                   tracked_below=float(d["metrics"]["tracked_below"]),
                   lost_above=float(d["metrics"]["lost_above"]),
                   growth=float(d["metrics"]["growth"]), name=d["name"],
                   description=d["description"], source=source,
                   events=tuple(Event(t=float(e["t"]), changes=dict(e["changes"]),
                                      controller=e["controller"]) for e in d["events"]),
                   extra=tuple(d["metrics"].get("extra", ())))

    def canonical(self) -> dict[str, Any]:
        """A JSON-ready description that identifies the grid (stored with the results)."""
        return {
            "name": self.name,
            "description": self.description,
            "fixed": {k: float(v) for k, v in self.fixed.items()},
            # a list, not a table: the order of the axes is the order of the dimensions
            "axes": [[k, [float(x) for x in v]] for k, v in self.axes.items()],
            "metrics": {"tracked_below": float(self.tracked_below),
                        "lost_above": float(self.lost_above), "growth": float(self.growth),
                        # only where given: a store made before it had none
                        **({"extra": list(self.extra)} if self.extra else {})},
            "events": [{"t": e.t, "controller": e.controller,
                        "changes": {k: float(v) for k, v in e.changes.items()}}
                       for e in self.events],
        }

    def canonical_json(self) -> str:
        return jsonio.dumps(self.canonical(), sort_keys=True)

    @property
    def droop(self) -> bool:
        """Whether the sweep runs the droop layer (any droop parameter fixed or swept)."""

        names = list(self.fixed) + [axis_parameter(n) for n in self.axes]
        return any(n in DROOP_TRIGGERS for n in names)

    @property
    def inverters(self) -> int:
        """The most parallel inverters of any point (``n_inverters`` fixed or swept)."""
        values = self.axes.get("n_inverters", [self.fixed.get("n_inverters", 1.0)])
        return int(np.max(values))

    @property
    def lines(self) -> bool:
        """Whether any point may have a line impedance (R_line, L_line fixed or swept > 0)."""

        names = [n for n in PARALLEL_PARAMETERS if n.startswith(("R_line", "L_line"))]
        return any(np.any(np.asarray(self.axes.get(n, self.fixed.get(n, 0.0))) > 0)
                   for n in names)

    @property
    def estimator(self) -> bool:
        """Whether the sweep may run the online load estimator (``estimator`` fixed on or
        swept, or an event with controller = "estimated")."""
        on = "estimator" in self.axes or float(self.fixed.get("estimator", 0.0)) == 1.0
        return on or any(e.controller == "estimated" for e in self.events)

    def _axis_values_at(self, flat_index) -> dict[str, np.ndarray]:
        idx = np.unravel_index(np.asarray(flat_index, dtype=np.int64), self.shape)
        return {name: self.axes[name][i] for name, i in zip(self.axes, idx, strict=True)}

    def params(self, flat_index: np.ndarray | None = None) -> Params:
        """Validated parameters of the grid points at ``flat_index`` (C order; all if None)."""
        if flat_index is None:
            flat_index = np.arange(self.n_points)
        values, _ = self._values_and_events(self._axis_values_at(flat_index))
        return Params.create(drop_absent_inverters(values))

    def scenario(self, flat_index: np.ndarray):
        """The scheduled run of the grid points at ``flat_index`` (values as arrays)."""

        values, events = self._values_and_events(self._axis_values_at(flat_index))
        return Scenario(values=drop_absent_inverters(values), events=events, name=self.name)


#: Most values one axis may have, and most points a grid may have (even with ``--yes``):
#: far beyond any grid that could run, small enough that every count stays exact.
MAX_AXIS_VALUES = 10_000_000
MAX_GRID_POINTS = 2**40


def _number(value: Any, where: str) -> float:
    return number(value, where, SpecError)


def _axis_values(name: str, raw: Any) -> np.ndarray:
    where = f"axes.{printable(name, 60)}"
    if isinstance(raw, list):
        if not raw:
            raise SpecError(f"{where}: the list of values is empty (give at least one value)")
        if len(raw) > MAX_AXIS_VALUES:
            raise SpecError(f"{where}: {len(raw):,} values, more than the limit of "
                            f"{MAX_AXIS_VALUES:,} per axis")
        param = axis_parameter(name)  # an event axis's values are its field's
        choice = param in PARAMETERS and PARAMETERS[param].choices is not None
        for i, x in enumerate(raw):
            if not choice and (isinstance(x, bool) or not isinstance(x, (int, float))):
                raise SpecError(f"{where}[{i}] = {printable(repr(x), 60)} must be a number "
                                "(every value of an axis is a number)")
        return np.asarray([parameter_value(param if choice else name, x, f"{where}[{i}]",
                                           SpecError)
                           for i, x in enumerate(raw)], dtype=np.float64)
    if not isinstance(raw, Mapping):
        raise SpecError(f"{where}: expected a list of values or "
                        f"{{ start = ..., stop = ..., num = ... }}, got {printable(repr(raw), 60)}")
    if "values" in raw:
        reject_unknown(raw, ("values",), where, SpecError)
        return _axis_values(name, raw["values"])
    reject_unknown(raw, ("start", "stop", "num", "scale"), where, SpecError)
    missing = [k for k in ("start", "stop", "num") if k not in raw]
    if missing:
        raise SpecError(f"{where}: missing {', '.join(missing)} (a range needs start, stop, num)")
    num = raw["num"]
    if not isinstance(num, int) or isinstance(num, bool) or not 1 <= num <= MAX_AXIS_VALUES:
        raise SpecError(f"{where}: num = {printable(repr(num), 60)} must be an integer >= 1 "
                        f"(at most {MAX_AXIS_VALUES:,})")
    start, stop = _number(raw["start"], f"{where}.start"), _number(raw["stop"], f"{where}.stop")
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
    raise SpecError(f"{where}: scale = {printable(repr(scale), 40)} must be \"linear\" or "
                    "\"log\"")


def _text_field(meta: Mapping[str, Any], key: str, where: str) -> str:
    value = meta.get(key, "")
    if not isinstance(value, str):
        raise SpecError(f"{where}.{key} = {printable(repr(value), 60)} must be a string")
    return value


def parse_spec(data: Mapping[str, Any], *, overrides: Mapping[str, float] | None = None,
               source: str = "") -> SweepSpec:
    """Validate a parsed TOML document (and ``--set`` overrides of fixed values).

    Every table is checked for unknown keys and every value for its type (a string or a
    boolean where a number belongs is an error); then every grid point is validated as a
    batch (cheaply, by broadcasting the axes), so that no invalid combination of axis
    values (``t_end`` x ``f_s`` shorter than a sample, say) is found only at run time.
    """
    require_table(data, "the spec", SpecError)
    unknown = sorted(set(data) - _SECTIONS)
    if unknown:
        raise SpecError(f"unknown section(s) [{'], ['.join(printable(k, 40) for k in unknown)}]: "
                        "allowed are [sweep], [fixed], [axes], [metrics], [[events]]")
    meta = require_table(data.get("sweep", {}), "[sweep]", SpecError)
    fixed_raw = require_table(data.get("fixed", {}), "[fixed]", SpecError)
    axes_raw = require_table(data.get("axes", {}), "[axes]", SpecError)
    try:  # per-inverter values: L = [..] (fixed) and TOML's dotted L.1 = ...
        fixed_raw = expand_per_inverter(fixed_raw, "fixed.")
        axes_raw = expand_per_inverter(axes_raw, lists=False)
    except ParameterError as exc:
        raise SpecError(str(exc)) from None
    metrics = require_table(data.get("metrics", {}), "[metrics]", SpecError)
    reject_unknown(meta, ("name", "description"), "[sweep]", SpecError)
    reject_unknown(metrics, ("tracked_below", "lost_above", "growth", "extra"), "[metrics]",
                   SpecError)
    if not axes_raw:
        raise SpecError("[axes] is empty: a sweep needs at least one axis")
    raw_events = data.get("events", [])
    if not isinstance(raw_events, list):
        raise SpecError("events must be an array of tables ([[events]])")
    event_axes = [n for n in axes_raw if n.startswith("events.")]

    fields = PLANT_FIELDS + REFERENCE_FIELDS + DROOP_FIELDS
    for name in event_axes:
        parts = name.split(".")
        if (len(parts) != 3 or not parts[1].isdigit() or int(parts[1]) >= len(raw_events)
                or parts[2] not in fields):
            raise SpecError(f"axes.{printable(name, 60)}: an event axis is named "
                            "events.I.FIELD with I the index of an [[events]] entry "
                            f"(0..{len(raw_events) - 1}) and FIELD one of "
                            f"{', '.join(fields)}")
    for name in list(fixed_raw) + [n for n in axes_raw if n not in event_axes] + list(
            overrides or {}):
        if name not in PARAMETERS:
            raise SpecError(f"unknown parameter {printable(repr(name), 60)}: known parameters "
                            f"are {known_text()}")
    fixed: dict[str, float] = {}
    for name, value in fixed_raw.items():
        fixed[name] = parameter_value(name, value, f"fixed.{name}", SpecError)
    for name, value in (overrides or {}).items():
        if name in axes_raw:
            raise SpecError(f"--set {name}: {name} is an axis of this sweep, not a fixed value")
        fixed[name] = float(value)
    axes = {name: _axis_values(name, raw) for name, raw in axes_raw.items()}
    n_points = math.prod(len(v) for v in axes.values())
    if n_points > MAX_GRID_POINTS:
        raise SpecError(f"the grid has {n_points:,} points, more than any store can hold "
                        f"(at most 2^40 = {MAX_GRID_POINTS:,})")
    events = _events(raw_events, axes, fixed)
    names = set(fixed) | {n for n in axes if not n.startswith("events.")}
    if {"f", "omega"} <= names:
        raise SpecError("give either omega or f, not both (omega = 2 pi f)")
    for name in fixed:
        if name in axes:
            raise SpecError(f"{name} is both fixed and an axis")
    # Validate every value where it stands: the fixed ones together, each axis alone (with
    # the most inverters of the grid: a per-inverter value for an inverter that no grid
    # point has is refused, one that some point has is not)
    most = ({"n_inverters": float(np.max(axes["n_inverters"]))} if "n_inverters" in axes
            else {})
    try:
        Params.create({**fixed, **most})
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
            Params.create({**fixed, **(most if name != "n_inverters" else {}), name: values})
        except ParameterError as exc:
            raise SpecError(f"axes.{name}: {exc}") from None

    thresholds = {}
    for key, default in (("tracked_below", DEFAULT_TRACKED_BELOW), ("lost_above", LOST_ABOVE),
                         ("growth", GROWTH)):
        try:
            thresholds[key] = check_threshold(key, metrics.get(key, default), "metrics.")
        except ThresholdError as exc:
            raise SpecError(str(exc)) from None
    spec = SweepSpec(fixed=fixed, axes=axes, **thresholds,
                     name=_text_field(meta, "name", "sweep"),
                     description=_text_field(meta, "description", "sweep"),
                     source=source, events=events, extra=_extra(metrics.get("extra", [])))
    spec.validate_points()
    return spec


def _extra(raw) -> tuple[str, ...]:
    """``[metrics] extra``: names of loop metrics a run does not compute by default."""
    optional = metrics_mod.optional()
    if not isinstance(raw, list) or not all(isinstance(x, str) for x in raw):
        raise SpecError(f"metrics.extra must be a list of metric names: choose from "
                        f"{', '.join(optional)}")
    for name in raw:
        if name not in optional:
            raise SpecError(f"metrics.extra: {printable(repr(name), 60)} is not a metric "
                            f"computed on request: choose from {', '.join(optional)}")
    return tuple(n for n in optional if n in raw)


def _events(raw_events, axes, fixed):
    """Validate [[events]] of a sweep (event times before every grid point's t_end)."""
    if not raw_events:
        return ()

    if "t_end" in axes or "f_s" in axes:
        raise SpecError("a sweep with [[events]] cannot have t_end or f_s as an axis")
    t_end = float(fixed.get("t_end", PARAMETERS["t_end"].default))

    droop_on = any(n in DROOP_TRIGGERS for n in list(fixed) + list(axes))
    out = []
    for i, raw in enumerate(raw_events):
        if not isinstance(raw, Mapping):
            raise SpecError(f"events[{i}]: each event must be a table ([[events]])")
        probe = dict(raw)
        for name, values in axes.items():  # axis-driven fields count as changes
            if name.startswith(f"events.{i}."):
                fld = name.split(".")[2]
                choices = PARAMETERS[fld].choices if fld in PARAMETERS else None
                probe[fld] = choices[int(values[0])] if choices else float(values[0])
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
    return tuple(out)


def load_spec(path: str | Path, *, overrides: Mapping[str, float] | None = None) -> SweepSpec:
    """Read and validate a TOML sweep spec. Raises SpecError (one line)."""
    return load_toml(path, SpecError, "spec", parse_spec, overrides=overrides)


AXIS_SYNTAX = ("NAME=START:STOP:NUM (linear), NAME=START:STOP:NUM:log, or NAME=V1,V2,... "
               "(the values)")


def _cli_number(text: str, where: str) -> float | int:
    try:
        value = float(text)
    except ValueError:
        raise SpecError(f"{where}: {printable(repr(text), 40)} is not a number") from None
    return int(value) if value.is_integer() and abs(value) < 2**53 and "." not in text \
        and "e" not in text.lower() else value


def parse_axis(text: str) -> tuple[str, Any]:
    """``--axis`` text as a spec's axis: its name and the TOML value it stands for
    (``R=10:200:40`` is ``{ start = 10, stop = 200, num = 40 }``, ``V_m=100:1000:20:log``
    adds ``scale = "log"``, ``omega=377,754`` is the list ``[377, 754]``; a choice such
    as ``load=R,RL`` lists names).  Raises SpecError (one line) for text of another form."""
    name, sep, rest = text.partition("=")
    name, rest = name.strip(), rest.strip()
    where = f"--axis {printable(text, 60)}"
    if not sep or not name or not rest:
        raise SpecError(f"{where}: expected {AXIS_SYNTAX}")
    if name not in PARAMETERS and not name.startswith("events."):
        raise SpecError(f"{where}: unknown parameter {printable(repr(name), 60)}: known "
                        f"parameters are {known_text()}")
    info = PARAMETERS.get(name)
    if ":" in rest:
        parts = [s.strip() for s in rest.split(":")]
        if len(parts) not in (3, 4) or (len(parts) == 4 and parts[3] not in ("log", "linear")):
            raise SpecError(f"{where}: expected {AXIS_SYNTAX}")
        num = _cli_number(parts[2], f"{where}: NUM")
        if not isinstance(num, int):
            raise SpecError(f"{where}: NUM = {parts[2]} must be an integer >= 1")
        axis: dict[str, Any] = {"start": _cli_number(parts[0], f"{where}: START"),
                                "stop": _cli_number(parts[1], f"{where}: STOP"), "num": num}
        if len(parts) == 4 and parts[3] == "log":
            axis["scale"] = "log"
        return name, axis
    items = [s.strip() for s in rest.split(",")]
    if info is not None and info.choices is not None:
        return name, items
    return name, [_cli_number(s, f"{where}: value {i + 1}") for i, s in enumerate(items)]


def _fixed_value(name: str, text: str) -> Any:
    """``--fixed NAME=VALUE`` text as the TOML value (a choice's name, a number, or one
    number per inverter, comma-separated, for a per-inverter parameter)."""

    where = f"--fixed {name}"
    info = PARAMETERS.get(name)
    if info is None:
        raise SpecError(f"{where}: unknown parameter {printable(repr(name), 60)}: known "
                        f"parameters are {known_text()}")
    if info.choices is not None:
        return text.strip()
    if "," in text and name in PER_INVERTER:
        return [_cli_number(s.strip(), where) for s in text.split(",")]
    return _cli_number(text.strip(), where)


def spec_data(base: Mapping[str, Any] | None = None, *, axes: list[str] = (),
              fixed: list[str] = (), name: str | None = None) -> dict[str, Any]:
    """A spec's TOML document from the command line: ``base`` (a spec file's, or none)
    with the ``--axis`` texts (:func:`parse_axis`; an axis of ``base`` of the same name is
    replaced, a new one follows its axes) and the ``--fixed NAME=VALUE`` texts (replacing
    an axis or a fixed value of that name).  Validate it with :func:`parse_spec`; write it
    with :func:`hybrid_inverter.util.toml.dumps`."""
    data = {k: (dict(v) if isinstance(v, Mapping) else list(v) if isinstance(v, list) else v)
            for k, v in (base or {}).items()}
    try:  # one spelling of each per-inverter value (L.1, not L = [..] or L.1 as a table)
        for section, lists in (("fixed", True), ("axes", False)):
            if isinstance(data.get(section), Mapping):
                data[section] = expand_per_inverter(data[section], f"{section}.", lists=lists)
    except ParameterError as exc:
        raise SpecError(str(exc)) from None
    if not isinstance(data.setdefault("sweep", {}), Mapping):
        raise SpecError("[sweep] must be a table")
    if name is not None:
        data["sweep"]["name"] = name
    elif not base:
        data["sweep"]["name"] = "command line"
    fx = data.setdefault("fixed", {})
    ax = data.setdefault("axes", {})
    if not (isinstance(fx, Mapping) and isinstance(ax, Mapping)):
        raise SpecError("[fixed] and [axes] must be tables")
    given: dict[str, str] = {}  # each name once on the command line: --axis or --fixed

    def once(key: str, flag: str) -> None:
        if key in given:
            both = "twice" if given[key] == flag else f"as {given[key]} and as {flag}"
            raise SpecError(f"{flag} {printable(key, 40)}: given {both}: each name once on "
                            "the command line (an axis or a fixed value)")
        given[key] = flag

    for text in fixed:
        key, sep, value = text.partition("=")
        key = key.strip()
        if not sep or not key:
            raise SpecError(f"--fixed {printable(text, 60)}: expected NAME=VALUE, e.g. "
                            "--fixed t_end=2")
        value = _fixed_value(key, value)
        values = value if isinstance(value, list) else [value]
        names = [key if q == 0 else f"{key}.{q}" for q in range(len(values))]
        if isinstance(value, list) and not 1 <= len(values) <= 8:
            raise SpecError(f"--fixed {key}: {len(values)} values, one per inverter is 1 to 8")
        for name, v in zip(names, values, strict=True):
            once(name, "--fixed")
            ax.pop(name, None)
            fx[name] = v
    for text in axes:
        key, value = parse_axis(text)
        once(key, "--axis")
        fx.pop(key, None)
        ax[key] = value
    order = ["sweep", "fixed", "axes", "metrics", "events"]
    return {k: data[k] for k in order + [k for k in data if k not in order] if k in data}
