"""The one protocol every feature on top of the switching law follows: a :class:`Layer`.

The step (:mod:`hybrid_inverter.core.step`), the program
(:mod:`hybrid_inverter.sim.program`) and the
engines know the half-bridges, their filter and load (the plant, for any number of
inverters), the switching law sigma = B^T P e and its sign, the reference oscillator and the
metrics.  Everything else is a layer: the law's variants (a delay, a hysteresis band, a
minimum dwell), measurement noise, the online load estimator, grid-forming droop, the
per-inverter results of parallel inverters.  A layer is a frozen (hashable) object of a
:class:`Layer` subclass: the settings that change the compiled loop (a ring's length, on or
off) are its fields, so a :class:`~hybrid_inverter.core.step.Layout` holding it compiles one
program.  The registry (:data:`hybrid_inverter.layers.LAYERS`) lists every kind once, in the
order the step runs them.

What a layer can do, each with a default that does nothing:

* rows: :meth:`Layer.k_rows` (coefficients), :meth:`Layer.x_rows` (state),
  :meth:`Layer.blocks` (state rows indexed at run time: a ring), :meth:`Layer.window_rows`
  (what restarts with each segment's windows), :meth:`Layer.trace_rows`;
* values: :meth:`Layer.check` (refusals), :meth:`Layer.k_values`, :meth:`Layer.x_values`,
  :meth:`Layer.start` (an inverter's law state from its sigma_0);
* the per-sample update, in the step's scalar row form: a term of the law's measurement
  (:meth:`Layer.make_measure_term`), a filter of sigma (:meth:`Layer.make_sigma`) and of
  the decision (:meth:`Layer.make_switch`), for each inverter's law; work before the law
  (:meth:`Layer.make_measure`), after the decisions (:meth:`Layer.make_sample`) and after
  the plant's update (:meth:`Layer.make_after`);
* the control hook: :meth:`Layer.make_control`, run at the multiples of the system's
  control period M (:meth:`Layer.control_period`): the engines see only "a control hook
  every M samples";
* finish: :meth:`Layer.finish_state` before the metrics' results (a layer's status or
  operating point), :meth:`Layer.finish` after them (its results);
* :meth:`Layer.sources` (the files whose code it compiles: numba's cache key follows from
  them; the helpers its row-form code calls are traced with it, nothing to register).

Row-form functions follow :mod:`hybrid_inverter.core.step`: ``K``, ``X``, ``E`` the rows, ``j``
the column, ``kk`` the sample.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Layer", "Build", "Finish", "compose", "chain"]


@dataclass
class Build:
    """What a layer's build hooks see and fill (:func:`hybrid_inverter.sim.program.build`).

    Attributes:
        p: the batch's flat parameters; ``n`` its systems; ``layout`` the loop's rows.
        K, X: the rows filled so far, by name (a layer adds its own, or overrides one of the
            core's: droop moves the reference's rows).
        info: the core's per-system numbers (``g``, ``h``: each inverter's law gains
            ``(n, N, ns)``, ``(n, N, 2)``; ``counts``: inverters per system; ``A0``: the
            continuous A's first row).
        M: each system's control period in samples (a layer with a control hook sets it).
        stop: where a system stops at once (a layer's setting out of range at the start).
    """

    p: Any
    n: int
    layout: Any
    K: dict[str, np.ndarray]
    X: dict[str, np.ndarray]
    info: dict[str, Any]
    M: np.ndarray | None = None
    stop: np.ndarray | None = None


@dataclass
class Finish:
    """What a layer's finish hooks see (:func:`hybrid_inverter.sim.program.finish`).

    Attributes:
        p: the flat parameters; ``layout``; ``prog`` the program after its last sample.
        rows: every state row by name, after the last sample joined the metrics.
        status: the run status (a layer may set its own code).
        ctx: the metrics' context (a layer's :meth:`Layer.finish_state` may replace the
            margin and theory status, or the amplitude V_m the verdict reads).
        extra: outputs a layer adds (merged into the results after the metrics').
    """

    p: Any
    layout: Any
    prog: Any
    rows: dict[str, np.ndarray]
    status: np.ndarray
    ctx: dict[str, Any]
    extra: dict[str, np.ndarray] = field(default_factory=dict)


class Layer:
    """A feature on top of the law (see the module's docstring).  Subclasses are frozen
    dataclasses; ``of`` makes the instance a batch needs (None: off)."""

    #: The layer's name (the layout's key, messages).
    name: str = ""
    #: Its place in the step's order (set by the registry, :data:`hybrid_inverter.layers.LAYERS`).
    rank: int = 0

    # -- which batches have it ------------------------------------------------------------
    @classmethod
    def of(cls, p) -> Layer | None:
        """The layer a batch of flat parameters ``p`` needs, or None."""
        return None

    def union(self, other: Layer) -> Layer:
        """A layer that runs both (scheduled runs share one layout)."""
        return self

    def sources(self) -> tuple[str, ...]:
        """The files whose code this layer compiles into the step."""
        return (inspect.getfile(type(self)),)

    # -- rows -----------------------------------------------------------------------------
    def k_rows(self, layout) -> tuple[str, ...]:
        return ()

    def x_rows(self, layout) -> tuple[str, ...]:
        return ()

    def reads(self, layout) -> tuple[str, ...]:
        """Core rows its hooks read that a layout holds only where something reads them
        (``z_inv``, the reference's 1 / |z|: :attr:`Layout.x_rows`)."""
        return ()

    def blocks(self, layout) -> tuple[tuple[str, int], ...]:
        """``(first row, size)`` of each block of state rows indexed at run time."""
        return ()

    def window_rows(self, layout) -> dict[str, float]:
        """Rows that restart, with their values, with each segment's windows."""
        return {}

    def trace_rows(self, layout) -> tuple[str, ...]:
        """State rows a trace records (before the sample's step)."""
        return ()

    def needs_output_current(self, layout) -> bool | str:
        """Whether the layer reads the inverters' output currents: True every sample,
        ``"window"`` in the tracking window only, False not at all."""
        return False

    def measures_output_current(self, p) -> np.ndarray | bool:
        """Per system of flat parameters ``p``: whether the layer's law measures the output
        current (it then reads the sensor's noise, row :data:`~hybrid_inverter.core.step.
        IO_NOISE`, where a layer writes it)."""
        return False

    def join_last(self, layout, K, X, live) -> None:
        """The last sample N joins the layer's metrics (NumPy rows, before
        :meth:`finish_state`)."""

    def owned_metrics(self, layout) -> tuple[str, ...]:
        """Registry metrics this layer computes itself (the step leaves them out)."""
        return ()

    # -- values ---------------------------------------------------------------------------
    def check(self, b: Build) -> None:
        """Refuse (ParameterError, one line) what the layer does not run with, before any
        work (``b.info``: ``counts`` inverters per system, ``several`` whether a system has
        several inverters or a line; no rows yet)."""

    def k_values(self, b: Build) -> dict[str, np.ndarray]:
        return self.law_k_values(b)

    def law_k_values(self, b: Build) -> dict[str, np.ndarray]:
        """The layer's coefficient rows that follow the laws' gains ``b.info["g"]`` (made
        again when a controller is designed anew, :func:`hybrid_inverter.sim.program.redesign`:
        the estimator's update)."""
        return {}

    def x_values(self, b: Build) -> dict[str, np.ndarray]:
        return {}

    def start(self, b: Build, q: int, sfx: str, sigma0: np.ndarray) -> dict[str, np.ndarray]:
        """Inverter q's law rows (suffix ``sfx``) from its sigma_0."""
        return {}

    def control_period(self, b: Build) -> np.ndarray | None:
        """Each system's control period M in samples (None: no control hook)."""
        return None

    # -- the step, in the scalar row form (None: nothing) --------------------------------
    def make_measure_term(self, layout, ops, sfx: str):
        """``term(K, X, j)``: added to g x in inverter ``sfx``'s sigma (what it measures)."""
        return None

    def make_sigma(self, layout, ops, sfx: str):
        """``f(K, X, j, kk, act, sigma, s) -> s``: the sigma inverter ``sfx``'s law acts on."""
        return None

    def make_switch(self, layout, ops, sfx: str):
        """``f(K, X, j, kk, act, s, u, up) -> u``: inverter ``sfx``'s decision."""
        return None

    def make_measure(self, layout, ops):
        """``f(K, X, E, j, kk)``: before the laws measure."""
        return None

    def make_sample(self, layout, ops, window: bool):
        """``f(K, X, E, j, kk)``: after the decisions, before the plant's update."""
        return None

    def make_after(self, layout, ops):
        """``f(K, X, E, j, kk)``: after the plant's and the reference's update."""
        return None

    def make_control(self, layout, ops, window: bool):
        """``f(K, X, E, j, kk)``: at the multiples of the control period M (before the
        sample's step)."""
        return None

    # -- finish ---------------------------------------------------------------------------
    def finish_state(self, f: Finish) -> None:
        """Before the metrics' results: the layer's status, its outputs and what the
        metrics' context should read instead (``f.ctx``)."""

    def finish(self, f: Finish, out: dict[str, np.ndarray]) -> None:
        """After the metrics' results ``out`` (which it may extend; values of systems that
        did not run are then made NaN, -1)."""

    def finalize(self, f: Finish, out: dict[str, np.ndarray]) -> None:
        """Last: with every result, the layer's own (``f.extra``) merged in."""

    def excludes_estimate(self, p) -> np.ndarray | None:
        """Per system of flat ``p``: where the sampled-data estimate does not cover the
        layer (None: it covers every system)."""
        return None

    def certified(self, p) -> tuple[np.ndarray | None, Any, Any]:
        """Per system of flat ``p``: ``(excluded, age, band)`` for the certified bound of
        the sampled law (:mod:`hybrid_inverter.model.certificate`): where it does not cover
        the layer (None: nowhere), the samples the layer adds to the age of the decision u
        acts on, and the band (amperes of i_L, as the hysteresis band) within which it may
        keep u whatever sigma's sign.  By default the certificate covers what the estimate
        covers, and the layer adds nothing."""
        return self.excludes_estimate(p), 0, 0

    # -- what the results show ------------------------------------------------------------
    @classmethod
    def stored_metrics(cls, spec) -> tuple:
        """The :class:`~hybrid_inverter.core.metrics.Metric` entries (name, dtype, units,
        description) a sweep store holds for this layer, given the sweep's spec (its
        ``droop``, ``estimator``, ``inverters``, ``lines``, ...); none where it is off."""
        return ()

    @classmethod
    def summary(cls, s: dict, g) -> list[str]:
        """The layer's lines in a run's text summary, from the flat summary ``s`` (names
        to values, None for a non-finite number; ``g(name, format)`` formats one, "n/a"
        for None); none where the run does not have the layer."""
        return []


def chain(fns, signature: str):
    """One function calling each of ``fns`` in turn: ``signature`` names their arguments
    (``"K, X, E, j, kk"``); none: nothing."""
    names = signature
    if not fns:
        namespace: dict[str, Any] = {}
        exec(f"def nothing({names}):\n    return None\n", namespace)
        return namespace["nothing"]
    if len(fns) == 1:
        return fns[0]
    namespace = {f"f{i}": fn for i, fn in enumerate(fns)}
    body = "".join(f"    f{i}({names})\n" for i in range(len(fns)))
    exec(f"def chained({names}):\n{body}", namespace)
    return namespace["chained"]


def compose(fns, signature: str, carried: str):
    """One function applying each of ``fns`` to the value ``carried`` in turn: each takes
    ``signature`` with ``carried`` among it and returns its new value (None: identity)."""
    if not fns:
        return None
    if len(fns) == 1:
        return fns[0]
    namespace = {f"f{i}": fn for i, fn in enumerate(fns)}
    body = "".join(f"    {carried} = f{i}({signature})\n" for i in range(len(fns)))
    exec(f"def composed({signature}):\n{body}    return {carried}\n", namespace)
    return namespace["composed"]
