"""Runs of one system or a batch: metrics, and optionally a decimated trace."""

from __future__ import annotations

import dataclasses
import os
import sys
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core import metrics as metrics_mod
from ..core.verdict import Verdict, tracked
from ..layers import droop
from ..layers.estimator import METRIC_NAMES as ESTIMATOR_NAMES
from ..model import plant as plant_mod
from ..model.discretize import period_samples
from ..model.params import MODEL_NAME, PARAMETERS, PLANT_PARAMETERS, Params
from ..util import checks, jsonio
from ..util.checks import ArgumentError
from ..util.status import Status
from ..util.text import printable
from . import cf, engines
from .run import run, split_at

__all__ = ["SimulationResult", "simulate", "progress_enabled", "progress_bar", "METRIC_NAMES"]

#: Per-system outputs of a run, in the order they are reported (the registry's).
METRIC_NAMES = tuple(metrics_mod.REGISTRY)


@dataclass(frozen=True)
class SimulationResult:
    """Outcome of :func:`simulate`.

    Attributes:
        params: the parameters, broadcast to the batch shape ``S``.
        metrics: name -> array of shape ``S``, the registry's
            (:mod:`hybrid_inverter.core.metrics`; the droop's too under droop); ``status`` and
            ``theory_status`` are :class:`~hybrid_inverter.util.status.Status` codes.
        trace: an ``xarray.Dataset`` with ``t``, ``v_C``, ``i_L``, ``v_C_ref``, ``i_L_ref``,
            ``u`` (and the load's state, ``i_o`` or ``i_Lo``) when a trace was asked for,
            else None.
        engine: the engine that ran the loop (``xla``, ``numba`` or ``pallas``).
        segments: per segment of a scheduled run (one for a plain run), a
            :class:`~hybrid_inverter.sim.run.Segment`: its samples, the controller mode from
            its start, its parameters at its end (the plant, the controller's model, the
            reference; flat) and :data:`~hybrid_inverter.sim.run.SEGMENT_METRICS` of shape
            ``S``, over its own last reference period.  :meth:`segment_table` gives them
            as plain values.
    """

    params: Params
    metrics: dict[str, np.ndarray]
    trace: Any = None
    engine: str = "xla"
    segments: tuple = ()

    def segment_table(self, index=()) -> list[dict[str, Any]]:
        """One system's segments as plain Python values (JSON-ready): ``t_start``,
        ``t_end`` (s), ``controller`` (``start``, ``fixed``, ``updated``, ``estimated``,
        ``kept`` for an event that changes no plant value, ``horizon``), the plant's
        values and the controller model's (``R``, ``R_hat``, ...; ``model_is_plant``),
        ``V_m``, ``f``, and the segment's metrics."""

        index = self._system(index)
        shape = self.params.shape
        flat = int(np.ravel_multi_index(index, shape)) if shape else 0
        rows = []
        for seg in self.segments:
            values = seg.params.as_dict()
            f_s = float(np.asarray(values["f_s"]).reshape(-1)[flat])
            row: dict[str, Any] = {"t_start": seg.k_start / f_s,
                                   "t_end": float(np.asarray(seg.k_end).reshape(-1)[flat]) / f_s,
                                   "controller": seg.mode}
            for name in PLANT_PARAMETERS + tuple(MODEL_NAME[n] for n in PLANT_PARAMETERS
                                                 if n in MODEL_NAME) + ("V_m", "f"):
                v = float(np.asarray(values[name]).reshape(-1)[flat])
                if PARAMETERS[name].choices is not None:
                    v = PARAMETERS[name].choices[int(v)]
                row[name] = v
            own = plant_mod.load_named(row["load"]).values
            unused = tuple(dict.fromkeys(v for ld in plant_mod.LOADS for v in ld.values
                                         if v not in own))
            unused += ("r_L",) if row["r_L"] == row["r_L_hat"] == 0 else ()
            for name in unused:  # values the segment's circuit does not have
                row.pop(name)
                row.pop(MODEL_NAME.get(name, ""), None)
            row["model_is_plant"] = plant_mod.load_named(row["load"]).covered and all(
                row[name] == row[hat] for name, hat in MODEL_NAME.items() if name in row)
            row.update(_plain(seg.metrics, flat))
            rows.append(row)
        return rows

    def final_amplitude(self) -> np.ndarray:
        """The reference's amplitude at the end of each run (under droop, the droop's)."""
        if "V_m_final" in self.metrics:
            return np.asarray(self.metrics["V_m_final"])
        return np.broadcast_to(np.asarray(self.params.reference.V_m, np.float64),
                               self.params.shape)

    def tracked(self, below: float = 0.01) -> np.ndarray:
        """Whether each run tracked (status ok, tracking error < ``below`` V_m: a sweep's
        ``tracked`` with its default ``tracked_below``)."""

        return tracked(self.metrics["status"], self.metrics["tracking_error"],
                       self.final_amplitude(), below)

    def to_xarray(self, tracked_below: float = 0.01):
        """The batch's results as an ``xarray.Dataset`` along one dimension ``system``
        (the batch flattened in C order; ``batch_shape`` in the attributes): every
        parameter and every metric as a variable with its units, ``tracked`` (with
        ``tracked_below``) and ``predicted_stable``; ``status``, ``theory_status`` and the
        verdicts as codes with CF ``flag_values`` / ``flag_meanings``.  The trace, if any,
        stays in :attr:`trace`."""
        import xarray as xr


        shape = self.params.shape
        size = int(np.prod(shape, dtype=np.int64))
        data: dict[str, Any] = {}
        for name, value in self.params.as_dict().items():
            info = PARAMETERS.get(name)
            values = np.broadcast_to(np.asarray(value), shape).reshape(size)
            attrs = {"units": info.unit if info else "", "long_name":
                     info.description if info else name}
            if info is not None and info.choices is not None:
                values = np.asarray([info.choices[int(c)] for c in values])
                attrs.pop("units")
            data[name] = ("system", values, attrs)
        for name, value in self.metrics.items():
            m = metrics_mod.REGISTRY.get(name)
            attrs = {"units": m.units, "long_name": m.description} if m else {}
            data[name] = ("system", np.asarray(value).reshape(size),
                          {**attrs, **cf.flag_attributes(name)})
        data["n_steps"] = ("system", np.broadcast_to(np.asarray(self.params.n_steps),
                                                     shape).reshape(size),
                           {"units": "1", "long_name": "sampling periods simulated"})
        data["tracked"] = ("system", self.tracked(tracked_below).reshape(size),
                           {"long_name": f"status ok and tracking error < {tracked_below:g} "
                                         "V_m"})
        ds = xr.Dataset(data, coords={"system": np.arange(size)})
        ds.attrs.update(cf.global_attributes("hybrid_inverter simulate: results"))
        ds.attrs.update(batch_shape=list(shape), engine=self.engine,
                        tracked_below=tracked_below)
        return ds

    def to_dataframe(self, tracked_below: float = 0.01):
        """The batch's results as a ``pandas.DataFrame``, a row per system (the batch
        flattened in C order): the columns of :meth:`to_xarray`, the codes as words
        (``status`` ``ok``, ``verdict`` ``converged``, ...)."""
        df = self.to_xarray(tracked_below).to_dataframe()
        for name in df.columns:
            df[name] = cf.as_words(name, df[name], missing=None)
        return df

    def _system(self, index) -> tuple[int, ...]:
        """``index`` as a tuple into the batch's shape; IndexError (one line) naming the
        batch's shape where it is not one system of it."""
        shape = self.params.shape
        idx = tuple(index) if isinstance(index, tuple | list) else (index,)
        ok = len(idx) == len(shape) and all(
            isinstance(i, int | np.integer) and not isinstance(i, bool) and -n <= i < n
            for i, n in zip(idx, shape, strict=True))
        if not ok:
            what = ("a result of one system: give no index" if not shape else
                    f"a batch of shape {shape}: give {len(shape)} whole number(s) "
                    f"within it")
            raise IndexError(f"index {printable(repr(index), 60)} is not one system of {what}")
        return tuple(int(i) % n for i, n in zip(idx, shape, strict=True))

    def summary(self, index=()) -> dict[str, Any]:
        """Metrics and parameters of one system as plain Python values (JSON-ready).
        Raises IndexError (one line) where ``index`` is not one system of the batch."""
        index = self._system(index)
        out: dict[str, Any] = {}

        names = (METRIC_NAMES + (droop.METRIC_NAMES if "omega_final" in self.metrics else ())
                 + (ESTIMATOR_NAMES if "estimator_updates" in self.metrics else ()))
        # the parallel inverters' (hybrid_inverter.layers.parallel.results: power.1, ...)
        names += tuple(n for n in self.metrics if n not in names)
        out.update(_plain({name: np.asarray(self.metrics[name])[index] for name in names
                           if name in self.metrics}))
        out["n_steps"] = int(np.asarray(self.params.n_steps)[index])
        for name, value in self.params.as_dict().items():
            value = float(np.asarray(value)[index])

            if name in PARAMETERS and PARAMETERS[name].choices is not None:  # by name
                value = PARAMETERS[name].choices[int(value)]
            out[name] = value
        load = plant_mod.load_named(out["load"])
        if load.sizing is not None:  # the values its sizing rule gave (given as 0)
            raw = {v: np.asarray(out[v], np.float64) for v in plant_mod.VALUES}
            sized = load.sizing(raw, out["V_m"], 2.0 * np.pi * out["f"])
            out["sized"] = [v for v in load.values if float(sized[v]) != out[v]]
            out.update({v: float(sized[v]) for v in out["sized"]})
        if len(self.segments) > 1:
            out["segments"] = self.segment_table(index)
        return out


def _plain(metrics: dict[str, Any], at=()) -> dict[str, Any]:
    """Metrics (element ``at`` of each) as plain Python values: status and verdict codes by
    name, NaN and inf as None (JSON has neither)."""
    out: dict[str, Any] = {}
    for name, value in metrics.items():
        value = np.asarray(value).reshape(-1)[at] if at != () else np.asarray(value)
        if name in ("status", "theory_status"):
            out[name] = Status(int(value)).label
        elif name in ("verdict", "estimated_verdict"):

            out[name] = Verdict(int(value)).label if int(value) >= 0 else None
        elif value.dtype == bool:
            out[name] = bool(value)
        elif np.issubdtype(value.dtype, np.integer):
            out[name] = int(value)
        else:
            v = float(value)
            out[name] = v if np.isfinite(v) else None
    return out


def progress_enabled() -> bool:
    """A progress bar only on an interactive terminal, never in CI."""
    return sys.stderr.isatty() and not os.environ.get("CI")


@contextmanager
def progress_bar(total: int, enabled: bool | None = None, desc: str = "simulating"):
    """Yield a callback ``advance(n_steps)`` that drives a tqdm bar (or does nothing)."""
    if enabled is None:
        enabled = progress_enabled()
    if not enabled:
        yield lambda n: None
        return
    from tqdm import tqdm

    with tqdm(total=total, desc=desc, unit="step", unit_scale=True, leave=False) as bar:
        yield bar.update


def simulate(
    params: Params | None = None,
    *,
    save_every: int | None = None,
    block_steps: int = engines.DEFAULT_BLOCK_STEPS,
    progress: bool | Callable[[int], None] | None = False,
    engine: str = "auto",
    metrics=None,
    horizons=None,
) -> SimulationResult:
    """Simulate one system, or every system of a batch, with the exact sampled-data step.

    Args:
        params: parameters (default: Table I, the Fig. 3 experiment); array leaves make a
            batch of shape ``S``.
        save_every: record every ``save_every``-th sample (and the last) into a trace;
            None records none.
        block_steps: steps per block; results do not depend on it.
        progress: True for a progress bar, None for one only on a terminal, or a callback
            taking the number of steps done.
        engine: ``auto``, ``xla``, ``numba`` or ``pallas`` (see
            :mod:`hybrid_inverter.sim.engines`); every engine records a trace inside its own
            loop (the same samples).
        metrics: the loop metrics to compute (names of
            :data:`hybrid_inverter.core.metrics.LOOP`; default all).
        horizons: times (s), increasing, inside (0, t_end): the results at each too (the
            error over the reference period before it, ...), in
            :attr:`SimulationResult.segments` (and the last one at t_end); the run is the
            same.

    Returns:
        A :class:`SimulationResult` with metrics of shape ``S``.

    Raises:
        ArgumentError: a bad argument (named in the message); EngineError: an unknown or
            unavailable engine.
    """
    if params is None:
        params = Params.create()
    save_every, block_steps = check_run_arguments(params, save_every, block_steps)
    metrics = check_metrics(metrics)
    params = params.broadcast()

    segments, modes = split_at([(0, params)], None, horizon_samples(params, horizons))
    return run_with_progress(segments, params, save_every=save_every,
                             block_steps=block_steps, progress=progress, engine=engine,
                             metrics=metrics, modes=modes)


def horizon_samples(params: Params, horizons, segments=()) -> list[int]:
    """The samples round(t f_s) of ``horizons`` (times in s, increasing, in (0, t_end) of
    every system), checked (ArgumentError naming ``horizons``); none for None.  Each
    must lie two reference periods (of the segment it lies in: ``segments``, a scheduled
    run's ``(k_start, Params)``; else ``params``'s) or more before the next horizon,
    event or t_end: the window of the results there (the last period and the one before
    it) never reaches back past a horizon."""
    if horizons is None:
        return []
    values = np.atleast_1d(np.asarray(horizons, dtype=object))
    try:
        times = np.asarray([float(v) for v in values if not isinstance(v, (bool, str))])
    except (TypeError, ValueError):
        times = np.array([np.nan])
    if times.size != values.size or times.ndim != 1 or not np.all(np.isfinite(times)):
        raise ArgumentError(f"horizons must be finite times in seconds, not "
                            f"{str(horizons)[:60]}")
    f_s = np.unique(np.asarray(params.run.f_s))
    if f_s.size != 1:
        raise ArgumentError("horizons need one f_s for the whole batch (the samples are "
                            "shared)")
    t_end = float(np.min(params.run.t_end))
    if times.size and (times.min() <= 0 or times.max() >= t_end):
        raise ArgumentError(f"horizons are out of range: each must lie in 0 < t < t_end = "
                            f"{t_end:g} s")
    samples = np.rint(times * float(f_s[0])).astype(np.int64)
    if np.any(np.diff(samples) <= 0):
        raise ArgumentError("horizons must be in increasing order, at least one sample apart")

    segments = list(segments) or [(0, params)]
    ends = np.sort(np.concatenate([samples, [k0 for k0, _ in segments[1:]],
                                   [int(np.min(params.n_steps))]]).astype(np.int64))
    for k in samples:
        p = [sp for k0, sp in segments if k0 < k][-1]  # the segment it lies in
        n_T = int(np.max(period_samples(p.run.f_s, p.reference.omega)))
        after = ends[ends > k]
        if after[0] - k < 2 * n_T:
            raise ArgumentError(f"horizons: t = {k / float(f_s[0]):g} s is out of range: each "
                                f"horizon must lie at least two reference periods "
                                f"({2 * n_T / float(f_s[0]):g} s) before the next horizon, "
                                f"event or t_end")
    return samples.tolist()


def run_with_progress(segments, params: Params, *, save_every, block_steps, progress, engine,
                      metrics, events=None, modes=None) -> SimulationResult:
    """:func:`hybrid_inverter.sim.run.run` with a progress bar, as a :class:`SimulationResult`."""

    total = int(np.max(params.n_steps))

    def go(advance):
        return run(segments, engine=engine, block_steps=block_steps, save_every=save_every,
                   progress=advance, metrics=metrics, modes=modes)

    if callable(progress):
        out = go(progress)
    else:
        with progress_bar(total, None if progress is None else bool(progress)) as advance:
            out = go(advance)
    shape = params.shape
    metrics_out = {k: np.asarray(v).reshape(shape) for k, v in out.metrics.items()}
    trace = None
    if out.trace is not None:
        trace = _trace_dataset(params, out.trace, out.program.layout)
        if events is not None:
            trace.attrs["events"] = events
    segments = tuple(dataclasses.replace(
        seg, k_end=np.asarray(seg.k_end).reshape(shape),
        metrics={k: np.asarray(v).reshape(shape) for k, v in seg.metrics.items()})
        for seg in out.segments)
    result = SimulationResult(params=params, metrics=metrics_out, trace=trace,
                              engine=out.engine, segments=segments)
    if trace is not None and len(segments) > 1 and shape == ():

        trace.attrs["segments"] = jsonio.dumps(result.segment_table())
    return result


def check_metrics(metrics) -> tuple[str, ...] | None:
    """The loop metrics asked for, checked against the registry (ArgumentError)."""
    if metrics is None:
        return None
    if isinstance(metrics, str):
        metrics = (metrics,)
    out, known = [], metrics_mod.loop()
    for name in metrics:
        if name not in known:
            raise ArgumentError(f"metrics: {name!r} is not a loop metric: choose from "
                                f"{', '.join(known)}")
        out.append(name)
    return metrics_mod.with_needs(out)


def check_run_arguments(params, save_every, block_steps) -> tuple[int | None, int]:
    """Check the arguments :func:`simulate` and scheduled runs share (ArgumentError).

    Returns ``save_every`` and ``block_steps`` as ints, capped at the run's length (a
    larger value means the same: the first and last samples, one block).
    """
    if not isinstance(params, Params):
        raise ArgumentError(f"params must be a Params record (Params.create(...)), not "
                            f"{type(params).__name__}")
    longest = max(1, int(np.max(params.n_steps)))
    if save_every is not None:
        save_every = min(checks.integer("save_every", save_every), longest)
    return save_every, min(checks.integer("block_steps", block_steps), longest)


def _trace_dataset(params: Params, raw: dict[str, np.ndarray], layout):
    """Build the labelled trace; i_L_ref is the controller's reference (Pi_hat z)_2.

    ``raw`` holds per-sample rows (:func:`hybrid_inverter.sim.engines.record`) and the
    model's i_L row of Pi per sample (``pi21``, ``pi22``: they change at events; under
    droop the omega C term follows the droop's omega).
    """
    import xarray as xr

    p = params.flat()
    t = raw["k"][:, None] / p.run.f_s[None, :]  # (m, n): systems may have different f_s
    raw = dict(raw, v_C=raw["x0"], i_L=raw["x1"])
    z1, z2 = raw["z1"], raw["z2"]
    droop_run = layout.layer("droop") is not None  # it records omega, V_m, powers, SOGI
    pi22 = raw["pi22"]
    if droop_run:
        pi22 = pi22 * raw["omega"] / p.reference.omega[None, :]
    # the model's (Pi z)_2; the feedforward law's omega C z_2 plus the measured i_o
    i_ref = raw["pi21"] * z1 + pi22 * z2 + raw["i_ref_measured"]
    single = params.shape == ()
    dims = ("t",) if single else ("t", "system")

    def arr(x):
        return x[:, 0] if single else x

    time = arr(t) if single or np.all(p.run.f_s == p.run.f_s[0]) else None
    data = {
        "v_C": (dims, arr(raw["v_C"]), {"units": "V", "long_name": "capacitor voltage"}),
        "i_L": (dims, arr(raw["i_L"]), {"units": "A", "long_name": "inductor current"}),
        "v_C_ref": (dims, arr(z1), {"units": "V", "long_name": "reference voltage"}),
        "i_L_ref": (dims, arr(i_ref),
                    {"units": "A", "long_name": "reference current of the law: the "
                     "controller's model's (Pi z)_2, or the feedforward law's omega C z_2 + "
                     "i_o"}),
        "u": (dims, arr(raw["u"]).astype(np.int8),
              {"long_name": "switch input held from this sample (+1 / -1)"}),
    }
    if not layout.parallel:  # what the inverter feeds its load (each segment's circuit)
        data["i_out"] = (dims, arr(raw["i_out"]),
                         {"units": "A", "long_name": "output current i_L - C v_C' (the "
                                                     "load's current)"})
    for q in range(1, layout.inverters):  # the other parallel inverters' currents
        data[f"i_L.{q}"] = (dims, arr(raw[f"x{layout.current_row(q)}"]),
                            {"units": "A", "long_name": f"inductor current of inverter {q + 1}"})
    if layout.lines:  # each inverter's own node and line, and the load's voltage
        for q in range(1, layout.inverters):
            data[f"v_C.{q}"] = (dims, arr(raw[f"x{layout.voltage_row(q)}"]),
                                {"units": "V", "long_name": f"capacitor voltage of inverter "
                                                           f"{q + 1}"})
        for q in range(layout.inverters):
            data["i_line" + (f".{q}" if q else "")] = (
                dims, arr(raw[f"x{layout.line_row(q)}"]),
                {"units": "A", "long_name": f"line current of inverter {q + 1}"})
        data["v_load"] = (dims, arr(raw[f"x{layout.load_voltage_row}"]),
                          {"units": "V", "long_name": "the load's voltage"})
    loads = [plant_mod.LOADS[int(c)] for c in np.unique(p.plant.load)]
    for r in range(2, layout.n_load):  # the loads' own states
        own = {(ld.states[r - 2], *_state_units(ld, r - 2)) for ld in loads if ld.n > r}
        name, units, meaning = own.pop() if len(own) == 1 else (f"x_load{r - 2}", "", "")
        if not meaning:  # several loads' states share the row
            meaning = ", ".join(f"{ld.name}: {ld.states[r - 2]}" for ld in loads if ld.n > r)
            meaning = f"the load's state {r - 2} ({meaning}; 0 for a load without it)"
        data[name] = (dims, arr(raw[f"x{r}"]), {"units": units, "long_name": meaning})
    if droop_run:
        M = np.rint(p.run.f_s / p.droop.f_droop)[None, :]
        G = droop.boxcar_gain(raw["omega"] / p.run.f_s[None, :], M)
        traced = (("omega_ref", "omega", "rad/s", "reference frequency set by droop"),
                  ("V_m_ref", "V_m", "V", "reference amplitude set by droop"),
                  ("P", "P_f", "W", "measured real power (alpha-beta, low-passed)"),
                  ("Q", "Q_f", "VAR", "measured reactive power (alpha-beta, low-passed)"))
        for q, sfx in enumerate(("",) + layout.suffixes):  # (each parallel inverter's)
            of = f" of inverter {q + 1}" if q else ""
            data.update({f"{name}{sfx}": (dims, arr(raw[f"{row}{sfx}"]),
                                          {"units": units, "long_name": text + of})
                         for name, row, units, text in traced})
        data["v_C_amplitude"] = (dims, arr(np.hypot(raw["xv1"], raw["xv2"]) / G),
                                 {"units": "V", "long_name": "amplitude of v_C measured by "
                                  "the SOGI"})
    coords: dict[str, Any] = {"k": ("t", raw["k"], {"long_name": "sample index"})}
    if time is not None:
        coords["t"] = ("t", time if single else time[:, 0], {"units": "s"})
    else:
        data["time"] = (dims, t, {"units": "s"})
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update(cf.global_attributes("hybrid_inverter simulate: trace of the hybrid law "
                                         "u = -sign(B^T P e)"))
    for name, value in params.as_dict().items():
        choices = PARAMETERS[name].choices if name in PARAMETERS else None
        if choices is not None:  # by name (load R, estimator off, start given, ...)
            codes = np.asarray(value).reshape(-1).astype(int)
            value = np.asarray([choices[c] for c in codes])
            if single:
                ds.attrs[name] = str(value[0])
            else:
                ds[name] = ("system", value)
        elif single:
            ds.attrs[name] = float(value)
        else:
            ds[name] = ("system", np.asarray(value).reshape(-1))
    return ds


def _state_units(load, i: int) -> tuple[str, str]:
    """The unit and meaning of ``load``'s state ``i`` (after v_C, i_L): its own, else a
    current of its inductor L_o (the RL and RLC loads')."""
    if i < len(load.units):
        return load.units[i]
    return "A", "current of the load's inductor L_o"
