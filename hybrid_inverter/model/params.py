"""Parameter records: plant, reference, controller model and run settings.

Every record is a frozen dataclass registered as a JAX PyTree, so a record whose
leaves are arrays describes a whole batch of systems and passes through ``jit`` and
``vmap`` unchanged.  The raw constructors do no checking, because JAX rebuilds the
records from tracers inside transformations; users build them through the validating
factories :meth:`Params.create` (by the paper's parameter names) or the ``create``
classmethod of each record.

Defaults are the paper's Table I and the Fig. 3 convergence experiment
(v_C(0) = 70 V, i_L(0) = 0 A, 4 s at f_s = 1 MHz).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.abc
import importlib.util
import math
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..util.text import printable
from ..util.toml import number
from .plant import C_O_DEFAULT, HARMONICS, L_O_DEFAULT, LOAD_NAMES

__all__ = [
    "ParameterError",
    "parameter_value",
    "ParamInfo",
    "PARAMETERS",
    "Plant",
    "Reference",
    "ControllerModel",
    "Law",
    "RunSettings",
    "Droop",
    "DROOP_PARAMETERS",
    "DROOP_TRIGGERS",
    "PER_INVERTER_DROOP",
    "PARALLEL_PARAMETERS",
    "PER_INVERTER",
    "MAX_INVERTERS",
    "Parallel",
    "HAT_OF",
    "MODEL_NAME",
    "PLANT_PARAMETERS",
    "Params",
    "parse_value",
]


class ParameterError(ValueError):
    """A parameter value outside its allowed range (the message is one line).

    Attributes:
        message: the message without the position of the bad value in a batch.
        index: where the first bad value lies in ``shape`` (None for a scalar).
        shape: the shape of the array the bad value was found in (the broadcast shape
            of the parameters involved), or None.
    """

    def __init__(self, message: str, *, located: str | None = None, index=None, shape=None):
        super().__init__(located or message)
        self.message = message
        self.index = index
        self.shape = shape


#: Fewest samples per reference period: a tracking window (one period) of fewer samples
#: measures nothing (the reference's Nyquist rate is 2; a fit of DC and the fundamental
#: needs 3).
MIN_SAMPLES_PER_PERIOD = 10

#: Most sampling periods one run may have: the step counters stay exact (int64 and
#: float64 alike), and no run anywhere near it could finish anyway.
MAX_STEPS = 2**53


def _first_bad(bad: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(bad)[0]) if np.ndim(bad) else ()


def _located(index: tuple[int, ...]) -> str:
    return f" (at index {index[0] if len(index) == 1 else index})" if index else ""


@dataclass(frozen=True)
class ParamInfo:
    """What a parameter is: its record, default, unit, meaning and allowed range."""

    name: str
    record: str  # "plant", "reference", "controller", "run", "droop"
    default: float | None
    unit: str
    description: str
    minimum: float | None  # None: any finite value
    strict: bool = True  # True: value > minimum, False: value >= minimum
    integer: bool = False  # a whole number (a count of samples)
    choices: tuple[str, ...] | None = None  # a name from this list (kept as its index)
    maximum: float | None = None  # None: no upper bound; else value <= maximum

    def range_text(self) -> str:
        if self.choices is not None:
            return f"one of {', '.join(self.choices)}"
        unit = f" {self.unit}" if self.unit else ""
        kind = "a whole number" if self.integer else "a finite number"
        if self.integer and self.maximum is None:
            unit += " (at most 2^53)"
        if self.minimum is None:
            return kind
        op = ">" if self.strict else ">="
        if self.maximum is not None:
            return f"{kind} {op} {self.minimum:g} and <= {self.maximum:g}{unit}"
        return f"{kind} {op} {self.minimum:g}{unit}"


_TWO_PI = 2.0 * math.pi
#: The harmonic load's default (I_h in A, phi_h in degrees): the default rectifier's
#: output current (S = 450 VA at 177 V, 60 Hz) analysed over three periods after 0.5 s.
_HARMONIC_DEFAULTS = {3: (3.4, -162.0), 5: (2.5, 30.0), 7: (1.4, -135.0), 9: (0.5, 69.0),
                      11: (0.2, 13.0), 13: (0.36, -123.0)}
_SQRT2 = math.sqrt(2.0)

#: Every parameter the simulator knows, by the paper's symbol.  ``f`` is an alias
#: for ``omega = 2 pi f``; the controller-model entries default to the plant's value.
PARAMETERS: dict[str, ParamInfo] = {
    p.name: p
    for p in [
        ParamInfo("load", "plant", 0.0, "", "load type: R, RL (series), RLC (parallel), "
                  "rectifier (a diode bridge, nonlinear), harmonic (R and a harmonic "
                  "current source) or rectifier_ls (the bridge behind a line inductance)",
                  None,
                  choices=LOAD_NAMES),
        ParamInfo("R", "plant", 50.0, "ohm", "load resistance", 0.0),
        ParamInfo("L", "plant", 450e-6, "H", "filter inductance", 0.0),
        ParamInfo("C", "plant", 2.5e-3, "F", "filter capacitance", 0.0),
        ParamInfo("V_DC", "plant", 1200.0, "V", "DC supply voltage", 0.0),
        ParamInfo("L_o", "plant", L_O_DEFAULT, "H", "load inductance (RL: in series with R; "
                  "RLC: in parallel)", 0.0),
        ParamInfo("C_o", "plant", C_O_DEFAULT, "F", "load capacitance (RLC, in parallel; "
                  "default 352 uF: resonant at 60 Hz with the default L_o = 20 mH, not "
                  "retuned when L_o changes)", 0.0),
        ParamInfo("r_L", "plant", 0.0, "ohm", "resistance of the filter inductor", 0.0,
                  strict=False),
        # the rectifier load (IEC 62040-3's reference nonlinear load; hybrid_inverter.model.plant)
        ParamInfo("S", "plant", 450.0, "VA", "rectifier: apparent power the load is sized for "
                  "(R_s, R_1, C_dc by IEC 62040-3 at U = V_m / sqrt 2; default 450 VA: the real "
                  "power 0.7 S of R = 50 ohm at 177 V)", 0.0),
        ParamInfo("R_s", "plant", 0.0, "ohm", "rectifier: series resistance before the bridge "
                  "(0: sized from S, 0.04 U^2 / S)", 0.0, strict=False),
        ParamInfo("R_1", "plant", 0.0, "ohm", "rectifier: DC load resistance (0: sized from S, "
                  "U_c^2 / (0.66 S), U_c = 1.22 U)", 0.0, strict=False),
        ParamInfo("C_dc", "plant", 0.0, "F", "rectifier: DC capacitor (0: sized from S, "
                  "7.5 / (f R_1), about 5 % ripple)", 0.0, strict=False),
        ParamInfo("V_f", "plant", 0.0, "V", "rectifier: forward drop of each diode (two "
                  "conduct; 0: ideal diodes)", 0.0, strict=False),
        ParamInfo("L_s", "plant", 0.0, "H", "rectifier_ls: line inductance in series with R_s "
                  "(0: sized from S, a 3 % line reactance, omega L_s = 0.03 U^2 / S)", 0.0,
                  strict=False),
        # the harmonic load's current source (defaults: about the default rectifier's
        # current, its harmonics as simulated at 1 MHz, rounded)
        *(ParamInfo(f"I{h}", "plant", _HARMONIC_DEFAULTS[h][0], "A", f"harmonic: amplitude "
                    f"of the current source's order {h} (peak)", 0.0, strict=False)
          for h in HARMONICS),
        *(ParamInfo(f"phi{h}", "plant", _HARMONIC_DEFAULTS[h][1], "deg", f"harmonic: phase "
                    f"of order {h}, i_{h} = I{h} sin({h} omega t + phi{h})", None)
          for h in HARMONICS),
        ParamInfo("V_m", "reference", 177.0, "V", "reference amplitude", 0.0, strict=False),
        ParamInfo("omega", "reference", _TWO_PI * 60.0, "rad/s", "reference angular frequency",
                  0.0),
        ParamInfo("f", "reference", 60.0, "Hz", "reference frequency (omega = 2 pi f)", 0.0),
        ParamInfo("R_hat", "controller", None, "ohm", "controller's model of R", 0.0),
        ParamInfo("L_hat", "controller", None, "H", "controller's model of L", 0.0),
        ParamInfo("C_hat", "controller", None, "F", "controller's model of C", 0.0),
        ParamInfo("L_o_hat", "controller", None, "H", "controller's model of L_o", 0.0),
        ParamInfo("C_o_hat", "controller", None, "F", "controller's model of C_o", 0.0),
        ParamInfo("r_L_hat", "controller", None, "ohm", "controller's model of r_L", 0.0,
                  strict=False),
        ParamInfo("alpha", "controller", 1.0, "", "Lyapunov weight (Q = -alpha I)", 0.0),
        # the law's current reference (hybrid_inverter.layers.feedforward)
        ParamInfo("controller", "controller", 0.0, "", "the law's current reference: model "
                  "(the paper: Pi z of the controller's model) or feedforward (omega C z_2 "
                  "plus the measured output current: no load model, DESIGN 5.6)", None,
                  choices=("model", "feedforward")),
        ParamInfo("tau", "controller", 1e-3, "s", "feedforward: time constant of the voltage "
                  "error on the law's surface (lambda = C / tau)", 0.0),
        # the online load estimator (hybrid_inverter.layers.estimator)
        ParamInfo("estimator", "controller", 0.0, "", "the online load estimator (on: the "
                  "controller's model follows the load it estimates from v_C and i_L)", None,
                  choices=("off", "on")),
        ParamInfo("est_periods", "controller", 1.0, "periods", "the estimator's window and "
                  "update interval, in reference periods", 1.0, strict=False, integer=True),
        ParamInfo("f_s", "run", 1e6, "Hz", "sampling and switching frequency (at most 100 MHz: "
                  "no half-bridge switches faster; at least 10 samples per reference period)",
                  0.0, maximum=1e8),
        ParamInfo("t_end", "run", 4.0, "s", "simulated horizon", 0.0),
        ParamInfo("v_C0", "run", 70.0, "V", "initial capacitor voltage", None),
        ParamInfo("i_L0", "run", 0.0, "A", "initial inductor current", None),
        ParamInfo("i_o0", "run", 0.0, "A", "initial current of the load's inductor L_o "
                  "(RL, RLC)", None),
        ParamInfo("v_dc0", "run", 0.0, "V", "initial rectified voltage on C_dc (rectifier)",
                  0.0, strict=False),
        ParamInfo("start", "run", 0.0, "", "initial state: given (v_C0, i_L0, i_o0) or "
                  "reference (x(0) = Pi z(0), the steady state of the ideal law on the "
                  "controller's model: on the reference from the first sample)", None,
                  choices=("given", "reference")),
        ParamInfo("precision", "run", 0.0, "", "the arithmetic: exact (every operation "
                  "rounded as written: the same numbers on every engine's compiled step) or "
                  "fast (numba may contract multiply-adds into FMAs and reassociate: faster, "
                  "and within the tolerance tests/test_precision.py states; numba only)",
                  None, choices=("exact", "fast")),
        # sampled law variants (hybrid_inverter.core.law), all off by default
        ParamInfo("delay", "law", 0.0, "samples", "control delay: u acts on the measurement "
                  "of this many samples ago (a ring of that many slots per system; fewer "
                  "than the run's samples)", 0.0, strict=False, integer=True,
                  maximum=65536.0),
        ParamInfo("dwell", "law", 1.0, "samples", "minimum dwell: samples between two "
                  "switchings (1: off)", 1.0, strict=False, integer=True),
        ParamInfo("hysteresis", "law", 0.0, "A", "hysteresis band of the switching function, "
                  "as an inductor-current error (0: off)", 0.0, strict=False),
        # measurement noise on the sampled v_C and i_L (hybrid_inverter.layers.noise), off
        # by default
        ParamInfo("noise_v", "law", 0.0, "V", "standard deviation of the Gaussian noise on "
                  "each sample of v_C (0: off)", 0.0, strict=False),
        ParamInfo("noise_i", "law", 0.0, "A", "standard deviation of the Gaussian noise on "
                  "each sample of i_L (0: off)", 0.0, strict=False),
        ParamInfo("noise_o", "law", 0.0, "A", "standard deviation of the Gaussian noise on "
                  "each sample of the output current the feedforward law measures (0: off; "
                  "only with controller = feedforward)", 0.0, strict=False),
        ParamInfo("seed", "law", 0.0, "", "seed of the measurement noise (the same seed, the "
                  "same noise)", 0.0, strict=False, integer=True),
        # grid-forming droop on top of the switching law (any of these turns it on)
        ParamInfo("k_p", "droop", 0.0, "(rad/s)/W", "droop gain of omega on real power (< 0: "
                  "the reversed droop, omega rising with P)", None),
        ParamInfo("k_q", "droop", 0.0, "V/VAR", "droop gain of V_m on reactive power", 0.0,
                  strict=False),
        ParamInfo("P_star", "droop", None, "W",
                  "real-power setpoint (default V_m^2 / R of the starting values)", None),
        ParamInfo("Q_star", "droop", 0.0, "VAR", "reactive-power setpoint", None),
        ParamInfo("f_lpf", "droop", 10.0, "Hz", "cutoff of the power measurement's low-pass",
                  0.0),
        ParamInfo("k_sogi", "droop", math.sqrt(2.0), "",
                  "gain of the SOGI quadrature filters (damping k_sogi / 2)", 0.0),
        ParamInfo("f_droop", "droop", 1e4, "Hz",
                  "rate of the droop law and the power filters (f_s / f_droop an integer)", 0.0),
        # parallel half-bridges on one load (hybrid_inverter.layers.parallel)
        ParamInfo("n_inverters", "parallel", 1.0, "", "number of half-bridges in parallel on "
                  "the load", 1.0, strict=False, integer=True, maximum=8.0),
        ParamInfo("coordination", "parallel", 0.0, "", "the parallel inverters' law: "
                  "decentralised (each on its own v_C and i_L, its model designed for its "
                  "share) or centralised (one P, u_j = -sign((B^T P e)_j))", None,
                  choices=("decentralised", "centralised")),
        ParamInfo("share", "parallel", 1.0, "", "the first inverter's intended share of the "
                  "load, as a weight (shares are the weights over their sum: equal by "
                  "default)", 0.0),
        ParamInfo("R_line", "parallel", 0.0, "ohm", "resistance of the first inverter's line "
                  "to the load (0 with L_line = 0: no line, every capacitor on the load)", 0.0,
                  strict=False),
        ParamInfo("L_line", "parallel", 0.0, "H", "inductance of the first inverter's line "
                  "to the load (a line needs L_line > 0)", 0.0, strict=False),
    ]
}

#: Most half-bridges in parallel.
MAX_INVERTERS = 8
#: The plant values each parallel inverter has its own of: ``L`` is the first inverter's
#: (and, not given otherwise, every inverter's), ``L.1`` the second's, up to ``L.7``.
#: The droop settings each parallel inverter has its own of (its own droop layer).
PER_INVERTER_DROOP = ("k_p", "k_q", "P_star", "Q_star")
PER_INVERTER = ("L", "C", "V_DC", "r_L", "share", "R_line", "L_line") + PER_INVERTER_DROOP
for _base in PER_INVERTER:
    _info = dataclasses.replace(PARAMETERS[_base], description=PARAMETERS[_base].description
                                .replace("the first inverter's ", "the "))
    for _q in range(1, MAX_INVERTERS):
        # a filter value or droop setting follows the first inverter's (P_star not given:
        # each inverter's share of V_m^2 / R); a share weight is 1 (equal shares)
        _own = _base == "share"
        _default = ("its share of V_m^2 / R, or P_star where given" if _base == "P_star"
                    else _base)
        PARAMETERS[f"{_base}.{_q}"] = dataclasses.replace(
            _info, name=f"{_base}.{_q}", record="parallel", default=1.0 if _own else None,
            description=(f"inverter {_q + 1}'s intended share of the load, as a weight" if _own
                         else f"{_info.description.split(' (default')[0]} of inverter "
                              f"{_q + 1} (default: {_default})"))
del _base, _info, _q, _own, _default

#: The droop parameters (see hybrid_inverter.layers.droop).
DROOP_PARAMETERS = tuple(name for name, p in PARAMETERS.items() if p.record == "droop")
#: Giving any of these runs the droop layer: the droop's parameters, and the parallel
#: inverters' own droop settings (``k_p.1``, ...).
DROOP_TRIGGERS = DROOP_PARAMETERS + tuple(
    f"{b}.{q}" for b in PER_INVERTER_DROOP for q in range(1, MAX_INVERTERS))

#: The controller's model of a plant value: model name -> plant name (R_hat -> R, ...).
HAT_OF = {name: name[:-4] for name, p in PARAMETERS.items()
          if p.record == "controller" and name.endswith("_hat")}
#: The other way round: plant name -> the model's name.
MODEL_NAME = {plant: hat for hat, plant in HAT_OF.items()}
#: The plant's parameters (what an event may change; a change needs a controller mode).
PLANT_PARAMETERS = tuple(name for name, p in PARAMETERS.items() if p.record == "plant")


def axis_parameter(name: str) -> str:
    """The parameter an axis sets: ``events.I.FIELD`` sets FIELD after event I, any other
    axis the parameter of its name (``L.1`` included)."""
    return name.split(".", 2)[2] if name.startswith("events.") else name


def inverter_of(name: str) -> int:
    """The inverter a parameter belongs to: q for a per-inverter ``NAME.q``, else 0."""
    base, dot, q = name.partition(".")
    return int(q) if dot and base in PER_INVERTER and q.isdigit() else 0


def check_inverters(given: Mapping[str, Any], n_max: int, where: str = "") -> None:
    """Refuse (one line) a per-inverter value for an inverter no system has: ``NAME.q``
    with q >= ``n_max`` (the most inverters of any system the values describe)."""
    for name in given:
        q = inverter_of(name)
        if q >= n_max:
            base = name.partition(".")[0]
            allowed = (f"{base}.1 to {base}.{n_max - 1}" if n_max > 2 else
                       f"{base}.1" if n_max == 2 else "none: one inverter")
            raise ParameterError(f"{where}{name} is out of range: it sets inverter {q + 1}, "
                                 f"but n_inverters = {n_max} (per-inverter values of {base}: "
                                 f"{allowed})")


def drop_absent_inverters(values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` without the per-inverter ones for inverters that none of its systems has
    (a chunk of a validated grid whose points all have fewer inverters than the grid's
    most: those values do not apply to it)."""
    n_max = int(np.max(values.get("n_inverters", 1.0)))
    return {k: v for k, v in values.items() if inverter_of(k) < n_max}


def known_text() -> str:
    """The known parameters, for an error message (the per-inverter ones as a pattern)."""
    plain = [n for n in PARAMETERS if "." not in n]
    return (", ".join(plain) + "; per parallel inverter q = 1.." + str(MAX_INVERTERS - 1)
            + ": " + ", ".join(f"{b}.q" for b in PER_INVERTER))


def expand_per_inverter(values: Mapping[str, Any], where: str = "", lists: bool = True
                        ) -> dict[str, Any]:
    """Per-inverter values written as a list (``L = [450e-6, 540e-6]``: the first inverter's,
    then the second's, ...) or as TOML's dotted keys (``L.1 = 540e-6`` reads as
    ``{"L": {"1": 540e-6}}``) as the parameters ``L``, ``L.1``, ...; other values as given.
    ``lists`` False: lists are values as given (an axis's values), only dotted keys expand.
    Raises ParameterError for a list of more than 8 values."""
    out: dict[str, Any] = {}
    for name, value in values.items():
        if (name in PER_INVERTER and isinstance(value, Mapping) and value
                and all(str(k).isdigit() for k in value)):
            for k, v in value.items():
                out[f"{name}.{int(k)}"] = v
        elif lists and isinstance(value, list | tuple) and name in PER_INVERTER:
            if not 1 <= len(value) <= MAX_INVERTERS:
                raise ParameterError(f"{where}{name}: {len(value)} values, one per inverter "
                                     f"is 1 to {MAX_INVERTERS}")
            for q, v in enumerate(value):
                out[name if q == 0 else f"{name}.{q}"] = v
        else:
            out[name] = value
    return out


def _as_float_array(name: str, value: Any) -> np.ndarray:
    raw = np.asarray(value)
    if raw.dtype.kind == "O" and all(isinstance(x, int) and not isinstance(x, bool)
                                     for x in raw.reshape(-1)):
        # whole numbers too large for int64: numbers all the same (then out of range)
        raw = np.asarray([float(x) if abs(x) < 2**1023 else (math.inf if x > 0 else -math.inf)
                          for x in raw.reshape(-1)], np.float64).reshape(raw.shape)
        value = raw
    if raw.dtype.kind not in "iuf":  # strings, booleans, objects: not numbers
        raise ParameterError(f"{name} = {_short(value)} is not a number")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {_short(value)} is not a number") from None
    return arr


def _short(value: Any) -> str:

    return printable(repr(value), limit=80)


def _choice(info: ParamInfo, value: Any) -> np.ndarray:
    """A named choice (``load = "RL"``, or arrays of names) as the float index of the name."""
    raw = np.asarray(value)
    if raw.dtype.kind in "US":
        names = list(info.choices)
        flat = [str(x) for x in raw.reshape(-1)]
        for x in flat:
            if x not in names:
                raise ParameterError(f"{info.name} = {_short(x)} is unknown: {info.description} "
                                     f"must be {info.range_text()}")
        return np.asarray([names.index(x) for x in flat], np.float64).reshape(raw.shape)
    arr = _as_float_array(info.name, value)  # indices, as records store them
    bad = ~np.isin(arr, np.arange(len(info.choices), dtype=np.float64))
    if arr.size == 0 or np.any(bad):
        raise ParameterError(f"{info.name} = {_short(value)} is unknown: {info.description} "
                             f"must be {info.range_text()}")
    return arr


def _check(name: str, value: Any) -> np.ndarray:
    """Return ``value`` as a float64 array, or raise a one-line ParameterError."""
    info = PARAMETERS[name]
    if info.choices is not None:
        return _choice(info, value)
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise ParameterError(f"{name} = {value!r} is not a number: {info.description} must "
                             f"be {info.range_text()}")
    arr = _as_float_array(name, value)
    if arr.size == 0:
        raise ParameterError(f"{name} is an empty array: a batch needs at least one value")
    bad = ~np.isfinite(arr)
    if info.minimum is not None:
        with np.errstate(invalid="ignore"):
            bad |= (arr <= info.minimum) if info.strict else (arr < info.minimum)
    if info.maximum is not None:
        with np.errstate(invalid="ignore"):
            bad |= arr > info.maximum
    if info.integer:
        with np.errstate(invalid="ignore"):
            bad |= (arr != np.round(arr)) | (arr > MAX_STEPS)
    if np.any(bad):
        idx = _first_bad(bad)
        shown = float(arr[idx] if idx else arr)
        tail = f"is out of range: {info.description} must be {info.range_text()}"
        raise ParameterError(f"{name} = {shown:g} {tail}",
                             located=f"{name} = {shown:g}{_located(idx)} {tail}",
                             index=idx, shape=bad.shape)
    return arr


def parse_value(name: str, text: str) -> float:
    """Parse the text of ``NAME=VALUE`` (``--set``) for a known parameter."""
    if name not in PARAMETERS:
        raise ParameterError(f"unknown parameter {name!r}: known parameters are "
                             f"{known_text()}")
    if PARAMETERS[name].choices is not None:
        return float(_check(name, text))
    try:
        return float(text)
    except ValueError:
        raise ParameterError(
            f"{name} = {text!r} is not a number: {PARAMETERS[name].description} must be "
            f"{PARAMETERS[name].range_text()}"
        ) from None


_RECORD_TYPES: list[type] = []


def _pytree(cls):
    """A record that JAX sees as a PyTree (registered once JAX is in use: importing JAX
    costs a second, which ``--help`` or a rejected input should not pay)."""
    _RECORD_TYPES.append(cls)
    return cls


def register_pytrees() -> None:
    """Register every record with JAX (idempotent).  Runs by itself when JAX is imported
    (before or after this module), so a run that never uses JAX never imports it."""
    import jax

    while _RECORD_TYPES:
        cls = _RECORD_TYPES.pop()
        fields = [f.name for f in dataclasses.fields(cls)]
        jax.tree_util.register_dataclass(cls, data_fields=fields, meta_fields=[])


class _WhenJaxLoads(importlib.abc.MetaPathFinder):
    """Registers the records right after ``import jax`` finishes, whoever imports it.

    It stays in ``sys.meta_path`` until JAX has been executed (a mere ``find_spec("jax")``
    probe does not use it up) and then removes itself.
    """

    _busy = False

    def find_spec(self, name, path, target=None):
        if name != "jax" or self._busy:
            return None
        self._busy = True  # the search below goes through sys.meta_path again
        try:
            spec = importlib.util.find_spec(name)
        finally:
            self._busy = False
        loader = getattr(spec, "loader", None)
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        exec_module = loader.exec_module
        finder = self

        def exec_then_register(module):
            exec_module(module)
            with contextlib.suppress(ValueError):
                sys.meta_path.remove(finder)
            register_pytrees()

        loader.exec_module = exec_then_register
        return spec


def _register_when_jax_loads() -> None:
    if "jax" in sys.modules:
        register_pytrees()
    elif not any(type(f).__name__ == "_WhenJaxLoads" for f in sys.meta_path):
        sys.meta_path.insert(0, _WhenJaxLoads())


def _leaves(rec) -> list:
    out = []
    for f in dataclasses.fields(rec):
        v = getattr(rec, f.name)
        if dataclasses.is_dataclass(v):
            out += _leaves(v)
        elif v is not None:
            out.append(v)
    return out


def map_leaves(fn, rec):
    """``rec`` with ``fn`` applied to every leaf (a record's arrays; None stays None)."""
    changes = {}
    for f in dataclasses.fields(rec):
        v = getattr(rec, f.name)
        changes[f.name] = (map_leaves(fn, v) if dataclasses.is_dataclass(v)
                           else None if v is None else fn(v))
    return type(rec)(**changes)


def field_name(name: str) -> str:
    """A parameter's field in its record (``L.1`` -> ``L_1``)."""
    return name.replace(".", "_")


def record_of(record: str, exclude: tuple[str, ...] = ()) -> type:
    """The base of a parameter record, generated from :data:`PARAMETERS`: one field per
    parameter of ``record`` (in the table's order, but ``exclude``), and ``validated``,
    which checks each value and fills the table's defaults.  A parameter is one line of
    the table; its record, its check and its default follow from it.
    """
    names = tuple(n for n, info in PARAMETERS.items()
                  if info.record == record and "." not in n and n not in exclude)

    def validated(cls, **values):
        """The record from parameter values (a missing one: the table's default).  Raises
        ParameterError for a bad value, TypeError for an unknown name or a value without a
        default left out."""
        unknown = [n for n in values if n not in names]
        if unknown:
            raise TypeError(f"{cls.__name__} has no parameter {unknown[0]!r} (its parameters: "
                            f"{', '.join(names)})")
        missing = [n for n in names if values.get(n) is None and PARAMETERS[n].default is None]
        if missing:
            raise TypeError(f"{cls.__name__} needs {', '.join(missing)} (no default)")
        return cls(**{field_name(n): _check(n, values[n] if values.get(n) is not None
                                            else PARAMETERS[n].default) for n in names})

    base = type(f"_{record.title()}Fields", (), {
        "__annotations__": {field_name(n): Any for n in names}, "__module__": __name__,
        "NAMES": names, "validated": classmethod(validated),
        "create": classmethod(validated)})
    return dataclass(frozen=True)(base)


@_pytree
@dataclass(frozen=True)
class Plant(record_of("plant")):
    """The half-bridge inverter and its load (:mod:`hybrid_inverter.model.plant`).

    ``load`` is the index of the load type in :data:`hybrid_inverter.model.plant.LOAD_NAMES`
    (``"R"``, ``"RL"``, ``"RLC"``); R (ohm), L (H), C (F), V_DC (V), the load's L_o (H) and
    C_o (F) where its type has them, and the filter inductor's resistance r_L (ohm).
    ``Plant.create(**values)``: validated, Table I's defaults (the R load).
    """


@_pytree
@dataclass(frozen=True)
class Reference(record_of("reference", exclude=("f",))):
    """The reference v_C,ref = V_m sin(omega t): V_m (V), omega (rad/s)."""

    @classmethod
    def create(cls, V_m=None, omega=None, f=None) -> Reference:
        """Validated reference; give ``omega`` or ``f`` (Hz), not both. Raises ParameterError."""
        if omega is not None and f is not None:
            raise ParameterError("give either omega or f, not both (omega = 2 pi f)")
        if f is not None:
            omega = _TWO_PI * _check("f", f)
        return cls.validated(V_m=V_m, omega=omega)

    @property
    def f(self):
        """Reference frequency in Hz."""
        return self.omega / _TWO_PI


@_pytree
@dataclass(frozen=True)
class ControllerModel(record_of("controller")):
    """What the controller believes: R_hat, L_hat, C_hat (and L_o_hat, C_o_hat, r_L_hat),
    the Lyapunov weight alpha, and the online load estimator's settings.

    The switching law u = -sign(B_hat^T P_hat e) and the reference current
    i_L,ref = (Pi_hat z)_2 are built from these values, not from the plant.
    ``ControllerModel.create(**values)`` needs the model's values (the table's default is
    the plant's, which :meth:`Params.create` fills in).
    """


@_pytree
@dataclass(frozen=True)
class Law(record_of("law")):
    """Variants of the sampled switching law (:mod:`hybrid_inverter.core.law`), all off by default.

    ``delay`` (samples, >= 0), ``dwell`` (samples, >= 1) and ``hysteresis`` (A, >= 0); the
    noise on the law's measurements of v_C and i_L: ``noise_v`` (V), ``noise_i`` (A), of the
    output current the feedforward law measures ``noise_o`` (A), and its ``seed``
    (:mod:`hybrid_inverter.layers.noise`).
    """


@_pytree
@dataclass(frozen=True)
class RunSettings(record_of("run")):
    """Sampling rate f_s (Hz), horizon t_end (s), the initial state v_C0 (V), i_L0 (A),
    i_o0 (A), and ``start``: 0 that state, 1 the reference's steady state x(0) = Pi z(0)."""

    @classmethod
    def create(cls, **values) -> RunSettings:
        """Validated run settings (Fig. 3 defaults); the horizon between one sample and
        2^53 samples. Raises ParameterError."""
        run = cls.validated(**values)
        n = np.rint(np.asarray(run.t_end) * np.asarray(run.f_s))
        for bad, tail in ((n < 1, "is shorter than one sample: t_end must be >= 1/f_s"),
                          (n > MAX_STEPS, f"gives more than 2^53 = {MAX_STEPS:.3g} samples: "
                           "t_end * f_s must be at most 2^53")):
            if np.any(bad):
                idx = _first_bad(bad)
                te = float(np.broadcast_to(run.t_end, bad.shape)[idx])
                fs = float(np.broadcast_to(run.f_s, bad.shape)[idx])
                msg = f"t_end = {te:g} s at f_s = {fs:g} Hz {tail}"
                raise ParameterError(msg, index=idx, shape=bad.shape,
                                     located=f"t_end = {te:g} s at f_s = {fs:g} Hz"
                                             f"{_located(idx)} {tail}")
        return run

    @property
    def n_steps(self) -> np.ndarray:
        """Number of sampling periods, round(t_end * f_s), as int64."""
        return np.rint(np.asarray(self.t_end) * np.asarray(self.f_s)).astype(np.int64)


@_pytree
@dataclass(frozen=True)
class Droop(record_of("droop")):
    """Grid-forming droop over the switching law (see :mod:`hybrid_inverter.layers.droop`).

    omega = omega* + k_p (P* - P) and V_m = V_m* + k_q (Q* - Q), where omega* and V_m* are
    the reference's omega and V_m, and P, Q the filtered alpha-beta powers measured at the
    inverter's output; evaluated every f_s / f_droop samples.  ``Droop.create(**values)``
    needs ``P_star`` (its default follows from the starting values: :meth:`Params.create`).
    """


#: The parallel inverters' parameters (record "parallel"), by name.
PARALLEL_PARAMETERS = tuple(name for name, p in PARAMETERS.items() if p.record == "parallel")


def _parallel_create(cls, **values) -> Any:
    """Validated settings of parallel inverters (by parameter name). Raises ParameterError."""
    return cls(**{field_name(n): _check(n, v) for n, v in values.items()})


#: N half-bridges in parallel (see :mod:`hybrid_inverter.layers.parallel`): ``n_inverters``, the
#: ``coordination`` of their laws, the first inverter's ``share`` weight, and inverter q's own
#: filter, supply and share (``L_1`` is parameter ``L.1``, ...).  The first inverter's
#: values are the plant's (``L``, ``C``, ``V_DC``, ``r_L``).
Parallel = dataclass(frozen=True)(type("Parallel", (), {
    "__annotations__": {field_name(n): Any for n in PARALLEL_PARAMETERS},
    "__module__": __name__,
    "__doc__": "N half-bridges in parallel on one load (hybrid_inverter.layers.parallel).",
    "create": classmethod(_parallel_create)}))
_pytree(Parallel)

#: Largest reference phase omega / f_droop per droop update (the SOGI runs at that rate).
PHASE_PER_UPDATE_MAX = 0.5


def _raise_at(bad: np.ndarray, message: Callable[[tuple[int, ...]], str]) -> None:
    """Raise a located ParameterError for the first True of ``bad`` (if any)."""
    bad = np.asarray(bad)
    if np.any(bad):
        idx = _first_bad(bad)
        msg = message(idx)
        head, sep, tail = msg.partition(" is out of range")
        raise ParameterError(msg, index=idx, shape=bad.shape,
                             located=f"{head}{_located(idx)}{sep}{tail}")


def _at(x, shape, idx) -> float:
    return float(np.broadcast_to(x, shape)[idx])


def _check_samples_per_period(run: RunSettings, reference: Reference) -> None:
    per = np.asarray(run.f_s) * _TWO_PI / np.asarray(reference.omega)
    few = per < MIN_SAMPLES_PER_PERIOD
    _raise_at(few, lambda i: (
        f"f_s = {_at(run.f_s, few.shape, i):g} Hz is out of range: at least "
        f"{MIN_SAMPLES_PER_PERIOD} samples per reference period are needed (f_s >= "
        f"{MIN_SAMPLES_PER_PERIOD * _at(reference.omega, few.shape, i) / _TWO_PI:g} Hz at "
        f"f = {_at(reference.omega, few.shape, i) / _TWO_PI:g} Hz): a tracking window of "
        "fewer samples measures nothing"))


def _check_droop_rate(droop: Droop, run: RunSettings, omega) -> None:
    ratio = np.asarray(run.f_s) / np.asarray(droop.f_droop)
    M = np.rint(ratio)
    bad = (M < 1) | (np.abs(ratio - M) > 1e-9 * np.maximum(M, 1))
    _raise_at(bad, lambda i: (
        f"f_droop = {_at(droop.f_droop, bad.shape, i):g} Hz is out of range: the droop rate "
        f"must divide f_s = {_at(run.f_s, bad.shape, i):g} Hz (f_s / f_droop an integer >= 1)"))
    # the SOGI runs at the droop rate: at most 0.5 rad of reference phase per update
    phase = np.asarray(omega) / (np.asarray(run.f_s) / M)
    fast = phase > PHASE_PER_UPDATE_MAX
    _raise_at(fast, lambda i: (
        f"f_droop = {_at(droop.f_droop, fast.shape, i):g} Hz is out of range: the droop rate "
        f"must be at least 2 omega = {2 * _at(omega, fast.shape, i):g} Hz (0.5 rad of "
        "reference phase per update at most)"))


_RECORDS = ("plant", "reference", "controller", "law", "run")


def _power_shares(given: Mapping[str, Any], pick, reference, plant):
    """``share(q)``: inverter q's intended share of V_m^2 / R (its weight over the sum of
    the first n_inverters' weights; 0 beyond them), the droop's default P_star.q."""
    N = _check("n_inverters", pick("n_inverters"))
    w = [_check(n, pick(n)) for n in ["share"] + [f"share.{q}" for q in
                                                   range(1, MAX_INVERTERS)]]
    total = sum(np.where(q < N, wq, 0.0) for q, wq in enumerate(w))
    P = np.asarray(reference.V_m) ** 2 / np.asarray(plant.R)

    def share(q: int) -> np.ndarray:
        return np.where(q < N, w[q] / total, 0.0) * P

    return share
_PARALLEL_NAME = {field_name(n): n for n in PARALLEL_PARAMETERS}


def _check_batch(given: Mapping[str, Any]) -> None:
    """Array values must broadcast together into one batch; name the two that do not."""
    shape: tuple[int, ...] = ()
    first = None
    for name, value in given.items():
        s = np.shape(value)
        try:
            shape = np.broadcast_shapes(shape, s)
        except ValueError:
            raise ParameterError(f"{name} has shape {s} and {first[0]} has shape {first[1]}: "
                                 "the values of a batch must broadcast together") from None
        if s and (first is None or len(s) >= len(first[1])):
            first = (name, s)


@_pytree
@dataclass(frozen=True)
class Params:
    """Everything one simulated system (or a batch, when leaves are arrays) needs."""

    plant: Plant
    reference: Reference
    controller: ControllerModel
    law: Law
    run: RunSettings
    droop: Droop | None = None  # None: the plain switching law, no droop layer
    parallel: Any = None  # Parallel, or None: one half-bridge

    @classmethod
    def create(cls, values: Mapping[str, Any] | None = None, /, **kwargs: Any) -> Params:
        """Validated parameters by the paper's names; anything not given is Table I.

        Values may be scalars or arrays; arrays broadcast together into a batch.
        ``R_hat``, ``L_hat``, ``C_hat`` not given follow the plant's ``R``, ``L``, ``C``.
        Any droop parameter (:data:`DROOP_TRIGGERS`) turns the droop layer on; then
        ``P_star`` not given is ``V_m^2 / R``, the resistive load's alpha-beta power (with
        parallel inverters each inverter's share of it, ``P_star.q`` likewise).

        Raises:
            ParameterError: an unknown name, a value out of range, or both f and omega.
        """
        given = dict(values or {})
        given.update(kwargs)
        for name in given:
            if name not in PARAMETERS:
                raise ParameterError(f"unknown parameter {name!r}: known parameters are "
                                     f"{known_text()}")
        _check_batch(given)

        def pick(name):
            return given.get(name, PARAMETERS[name].default)

        check_inverters(given, int(np.max(_check("n_inverters", pick("n_inverters")))))

        plant = Plant.create(**{n: pick(n) for n in PLANT_PARAMETERS})
        reference = Reference.create(V_m=pick("V_m"), omega=given.get("omega"),
                                     f=given.get("f"))
        hats = {h: given.get(h, getattr(plant, p)) for h, p in HAT_OF.items()}
        controller = ControllerModel.create(**hats, alpha=pick("alpha"),
                                            estimator=pick("estimator"),
                                            est_periods=pick("est_periods"),
                                            controller=pick("controller"), tau=pick("tau"))
        law = Law.create(**{n: pick(n) for n, p in PARAMETERS.items() if p.record == "law"})
        run = RunSettings.create(f_s=pick("f_s"), t_end=pick("t_end"), v_C0=pick("v_C0"),
                                 i_L0=pick("i_L0"), i_o0=pick("i_o0"), v_dc0=pick("v_dc0"),
                                 start=pick("start"), precision=pick("precision"))
        _check_samples_per_period(run, reference)
        long = np.asarray(law.delay) >= run.n_steps
        _raise_at(long, lambda i: (
            f"delay = {_at(law.delay, long.shape, i):g} is out of range: the run has "
            f"{_at(run.n_steps, long.shape, i):g} samples (t_end f_s), so the law would act "
            "on sigma_0 throughout: delay must be fewer samples than the run's"))
        droop = None
        parallel_on = any(name in given for name in PARALLEL_PARAMETERS)
        power_share = _power_shares(given, pick, reference, plant) if parallel_on else None
        if any(name in given for name in DROOP_TRIGGERS):
            P_star = given.get("P_star")
            if P_star is None:
                P_star = (power_share(0) if parallel_on
                          else np.asarray(reference.V_m) ** 2 / np.asarray(plant.R))
            droop = Droop.create(P_star=P_star, **{n: pick(n) for n in DROOP_PARAMETERS
                                                  if n != "P_star"})
            _check_droop_rate(droop, run, reference.omega)
            V_m = np.asarray(reference.V_m)
            _raise_at(V_m <= 0, lambda i: (
                f"V_m = {float(V_m[i] if i else V_m):g} is out of range: with droop the "
                "amplitude setpoint must be > 0 V"))
        parallel = None
        if parallel_on:
            def pick_parallel(name):  # inverter q's filter follows the first inverter's
                if name in given or PARAMETERS[name].default is not None:
                    return pick(name)
                base, _, q = name.partition(".")
                if base == "P_star" and "P_star" not in given:
                    return power_share(int(q))
                if droop is not None and base in PER_INVERTER_DROOP:
                    return getattr(droop, base)
                return getattr(plant, base) if base in PLANT_PARAMETERS else pick(base)

            parallel = Parallel.create(**{n: pick_parallel(n) for n in PARALLEL_PARAMETERS})
        return cls(plant=plant, reference=reference, controller=controller, law=law, run=run,
                   droop=droop, parallel=parallel)

    # -- views ---------------------------------------------------------------------------
    def as_dict(self) -> dict[str, Any]:
        """Flat mapping from the paper's names to values (``f`` derived from ``omega``)."""
        out: dict[str, Any] = {}
        n_max = (int(np.max(self.parallel.n_inverters)) if self.parallel is not None else 1)
        for rec in _RECORDS + tuple(r for r in ("droop", "parallel")
                                    if getattr(self, r) is not None):
            for field in dataclasses.fields(getattr(self, rec)):
                name = field.name if rec != "parallel" else _PARALLEL_NAME[field.name]
                if self.droop is None and name in DROOP_TRIGGERS:
                    continue  # each inverter's droop settings: only with the droop layer
                if inverter_of(name) >= n_max:
                    continue  # an inverter no system has
                out[name] = getattr(getattr(self, rec), field.name)
        out["f"] = self.reference.omega / _TWO_PI
        return out

    @property
    def shape(self) -> tuple[int, ...]:
        """Broadcast shape of the batch (``()`` for a single system)."""
        leaves = _leaves(self)
        return np.broadcast_shapes(*(np.shape(x) for x in leaves))

    def broadcast(self) -> Params:
        """The same parameters with every leaf broadcast to :attr:`shape` (float64 numpy)."""
        shape = self.shape
        return map_leaves(
            lambda x: np.broadcast_to(np.asarray(x, dtype=np.float64), shape), self
        )

    def flat(self) -> Params:
        """Every leaf broadcast and flattened to shape ``(n_systems,)``."""
        return map_leaves(lambda x: np.ascontiguousarray(x).reshape(-1),
                                      self.broadcast())

    def __getattr__(self, name: str) -> Any:
        """A parameter's value by its name: ``p.V_m``, ``p.R``, ``p.k_p`` (what
        :meth:`as_dict` holds; per-inverter names are ``p.as_dict()["L.1"]``)."""
        if name.startswith("_") or name not in PARAMETERS:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        values = self.as_dict()
        if name not in values:
            layer = PARAMETERS[name].record
            raise AttributeError(f"{name} is not set: this run has no {layer} layer")
        return values[name]

    def __getitem__(self, index) -> Params:
        """One system (or a sub-batch) of a broadcast batch."""
        return map_leaves(lambda x: np.asarray(x)[index], self.broadcast())

    @property
    def n_steps(self) -> np.ndarray:
        """Sampling periods per system, round(t_end * f_s)."""
        return self.run.n_steps


_register_when_jax_loads()


def parameter_value(name: str, value: Any, where: str, error: type[Exception]) -> float:
    """A TOML value of parameter ``name``: a number, or a name where the parameter is a
    choice (``load = "RL"``, kept as the name's index)."""
    info = PARAMETERS.get(name)
    if info is not None and info.choices is not None:
        if not isinstance(value, str):
            raise error(f"{where} = {printable(repr(value), 60)} must be a name: "
                        f"{info.range_text()}")
        try:
            return float(np.asarray(Params.create({name: value}).as_dict()[name]))
        except ParameterError as exc:
            raise error(f"{where}: {exc}") from None
    return number(value, where, error)
