"""Runs of one system or a batch: metrics, and optionally a decimated trace."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import checks, droop, engines, kernel, model
from .checks import ArgumentError
from .params import Params

__all__ = ["SimulationResult", "simulate", "progress_enabled", "progress_bar", "METRIC_NAMES"]

#: Per-system outputs of a run, in the order they are reported.
METRIC_NAMES = (
    "tracking_error",
    "rms_error",
    "switchings",
    "switching_frequency",
    "peak_i_L",
    "v_C_final",
    "i_L_final",
    "status",
    "predicted_margin",
    "predicted_stable",
)


@dataclass(frozen=True)
class SimulationResult:
    """Outcome of :func:`simulate`.

    Attributes:
        params: the parameters, broadcast to the batch shape ``S``.
        metrics: name -> array of shape ``S`` (see :data:`METRIC_NAMES`); ``status`` is
            an int code (0 ok, 1 non-finite), ``switching_frequency`` is the mean
            switching rate switchings / t_end (Hz).
        trace: an ``xarray.Dataset`` with ``t``, ``v_C``, ``i_L``, ``v_C_ref``, ``i_L_ref``,
            ``u`` when a trace was asked for, else None.
        engine: the engine that ran the loop (``xla`` or ``numba``).
    """

    params: Params
    metrics: dict[str, np.ndarray]
    trace: Any = None
    engine: str = "xla"

    def summary(self, index=()) -> dict[str, Any]:
        """Metrics and parameters of one system as plain Python values (JSON-ready)."""
        out: dict[str, Any] = {}
        names = METRIC_NAMES + (droop.METRIC_NAMES if "omega_final" in self.metrics else ())
        for name in names:
            value = np.asarray(self.metrics[name])[index]
            if name == "status":
                out[name] = kernel.STATUS_NAMES[int(value)]
            elif value.dtype == bool:
                out[name] = bool(value)
            elif np.issubdtype(value.dtype, np.integer):
                out[name] = int(value)
            else:
                v = float(value)
                out[name] = v if np.isfinite(v) else None  # JSON has no NaN
        out["n_steps"] = int(np.asarray(self.params.n_steps)[index])
        for name, value in self.params.as_dict().items():
            out[name] = float(np.asarray(value)[index])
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
    block_steps: int = kernel.DEFAULT_BLOCK_STEPS,
    progress: bool | Callable[[int], None] | None = False,
    engine: str = "auto",
) -> SimulationResult:
    """Simulate one system, or every system of a batch, with the exact sampled-data kernel.

    Args:
        params: parameters (default: Table I, the Fig. 3 experiment); array leaves make a
            batch of shape ``S``.
        save_every: record every ``save_every``-th sample (and the last) into a trace;
            None records none.
        block_steps: steps per compiled block; results do not depend on it.
        progress: True for a progress bar, None for one only on a terminal, or a callback
            taking the number of steps done.
        engine: ``auto``, ``xla`` or ``numba`` (see :mod:`hybrid_inverter.engines`) for
            runs without a trace; a trace is always recorded by the reference engine,
            ``xla``, which stores samples from inside its loop.

    Returns:
        A :class:`SimulationResult` with metrics of shape ``S``.

    Raises:
        ArgumentError: a bad argument (named in the message); EngineError: an unknown or
            unavailable engine.
    """
    if params is None:
        params = Params.create()
    save_every, block_steps = check_run_arguments(params, save_every, block_steps)
    params = params.broadcast()
    c, s, stepper = setup(params)
    total = int(np.max(params.n_steps))
    used = "xla" if save_every is not None else engines.resolve(engine)

    def run(advance):
        if save_every is None:
            return engines.integrate(c, s, engine=used, block_steps=block_steps,
                                     progress=advance), None
        return kernel.integrate_trace(c, s, save_every=save_every, block_steps=block_steps,
                                      progress=advance, stepper=stepper)

    if callable(progress):
        final, raw = run(progress)
    else:
        with progress_bar(total, None if progress is None else bool(progress)) as advance:
            final, raw = run(advance)

    metrics = finish(c, final, params)
    trace = None
    if raw is not None:
        trace = _trace_dataset(params, raw, pi_from_trace=params.droop is not None)
    return SimulationResult(params=params, metrics=metrics, trace=trace, engine=used)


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


def setup(params: Params):
    """Coefficients, initial state and stepper of a batch (plain, or with the droop layer)."""
    if params.droop is None:
        c = kernel.make_coeffs(params)
        return c, kernel.init_state(params, c), kernel.PlainStepper
    c = droop.make_coeffs(params)
    return c, droop.init_state(params, c), droop.stepper_for(c)


def finish(c, s, params: Params) -> dict[str, np.ndarray]:
    """The reported metrics of a batch's final state (with the droop's, for a droop run)."""
    if params.droop is None:
        return _metrics(kernel.finalize(c, s), params)
    m, extra = droop.finalize(c, s)
    out = _metrics(m, params)
    out.update(droop.droop_metrics(extra, out["status"], params))
    # Theorem 1 at the droop's settled operating point (inf where there is none)
    p = params.broadcast()
    margin = np.asarray(model.predicted_margin(p.plant.R, p.plant.L, p.plant.C, p.plant.V_DC,
                                               out["V_m_ss"], out["omega_ss"]))
    margin = np.where(np.isfinite(margin), margin, np.inf)
    out["predicted_margin"] = margin
    out["predicted_stable"] = margin < 1.0
    return out


def _metrics(m: kernel.Metrics, params: Params) -> dict[str, np.ndarray]:
    """The reported metrics (:data:`METRIC_NAMES`) of a finalized run, shaped like ``params``."""
    shape = params.shape
    out = {name: np.asarray(getattr(m, name)).reshape(shape)
           for name in ("tracking_error", "rms_error", "switchings", "peak_i_L", "v_C_final",
                        "i_L_final", "status")}
    out["switching_frequency"] = out["switchings"] / np.asarray(params.run.t_end)
    margin = np.asarray(model.margin_of(params)).reshape(shape)
    out["predicted_margin"] = margin
    out["predicted_stable"] = margin < 1.0
    return out


def _trace_dataset(params: Params, raw: dict[str, np.ndarray], pi_from_trace: bool = False):
    """Build the labelled trace; i_L_ref is the controller's reference (Pi_hat z)_2.

    With ``pi_from_trace`` the trace carries per-sample ``omega``, ``R_hat``, ``C_hat``
    (a scheduled run, where they change at events); otherwise they are the parameters'.
    """
    import xarray as xr

    p = params.flat()
    t = raw["k"][:, None] / p.run.f_s[None, :]  # (m, n): systems may have different f_s
    z1, z2 = raw["z1"], raw["z2"]
    droop_run = "V_m" in raw  # the droop layer records its omega, V_m, powers, SOGI
    if droop_run:
        m = raw["k"].shape[0]
        raw = dict(raw)
        for name in ("R_hat", "C_hat"):
            raw.setdefault(name, np.broadcast_to(getattr(p.controller, name)[None, :],
                                                 (m, p.controller.R_hat.size)))
    if pi_from_trace:
        omega, R_hat, C_hat = (raw[n] for n in ("omega", "R_hat", "C_hat"))  # (m, n)
    else:
        omega, R_hat, C_hat = p.reference.omega, p.controller.R_hat, p.controller.C_hat
    i_ref = z1 / R_hat + omega * C_hat * z2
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
                    {"units": "A", "long_name": "reference current of the controller's model"}),
        "u": (dims, arr(raw["u"]).astype(np.int8),
              {"long_name": "switch input held from this sample (+1 / -1)"}),
    }
    if droop_run:
        M = np.rint(p.run.f_s / p.droop.f_droop)[None, :]
        G = droop.boxcar_gain(raw["omega"] / p.run.f_s[None, :], M)
        data.update({
            "omega_ref": (dims, arr(raw["omega"]),
                          {"units": "rad/s", "long_name": "reference frequency set by droop"}),
            "V_m_ref": (dims, arr(raw["V_m"]),
                        {"units": "V", "long_name": "reference amplitude set by droop"}),
            "P": (dims, arr(raw["P_f"]), {"units": "W", "long_name": "measured real power "
                                          "(alpha-beta, low-passed)"}),
            "Q": (dims, arr(raw["Q_f"]), {"units": "VAR", "long_name": "measured reactive "
                                          "power (alpha-beta, low-passed)"}),
            "v_C_amplitude": (dims, arr(np.hypot(raw["xv1"], raw["xv2"]) / G),
                              {"units": "V", "long_name": "amplitude of v_C measured by the "
                               "SOGI"}),
        })
    coords: dict[str, Any] = {"k": ("t", raw["k"], {"long_name": "sample index"})}
    if time is not None:
        coords["t"] = ("t", time if single else time[:, 0], {"units": "s"})
    else:
        data["time"] = (dims, t, {"units": "s"})
    ds = xr.Dataset(data, coords=coords)
    for name, value in params.as_dict().items():
        if single:
            ds.attrs[name] = float(value)
        else:
            ds[name] = ("system", np.asarray(value).reshape(-1))
    return ds
