"""One orchestration for every run: build programs -> run their segments -> finish the metrics.

A run is a list of segments ``(k_start, Params)``: a single run has one, a scheduled run
(:mod:`hybrid_inverter.sim.scenario`) one per event, a sweep's chunk either.  Every segment is
built with one layout (the union of theirs), so the state rows carry over unchanged; at a
segment's start the coefficients are the new segment's, the oscillator's rotation and h2
too (the droop layer instead evaluates its law once more: new setpoints act at once), and
a change of V_m rescales the reference so that it stays continuous in phase.  Each system
ends at its own N.

Every segment has its own windows: its last reference period (and the one before it for
``previous_error``), inside the segment (a window never spans an event: a segment shorter
than a period has a shorter window).  At a segment's end its metrics are taken
(:func:`hybrid_inverter.sim.program.finish` on a copy of the rows) and the windows' rows start
afresh; the run's metrics are the last segment's, its switchings and peak over the run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.step import END, K_PREV, K_WIN, NUMPY_OPS, Rows, inverse_amplitude
from ..layers.droop import Droop, make_reevaluate
from ..layers.estimator import (
    RESIDUAL_MAX,
    X_ROWS,
    Estimator,
    admittance,
    fit,
    reset,
    residual,
    window_samples,
)
from ..layers.feedforward import Feedforward
from ..layers.feedforward import on as feedforward_on
from ..model import plant as plant_mod
from ..model.discretize import period_samples
from ..model.params import MODEL_NAME, Params
from ..model.plant import groups
from ..util.status import Status
from . import engines, program

__all__ = ["Outcome", "Segment", "SEGMENT_METRICS", "HORIZON", "run", "split_at"]

#: The mode of a boundary that changes nothing (:func:`split_at`): results at a horizon.
HORIZON = "horizon"
#: The mode of an event that changes no plant value: the controller keeps its model (and
#: an estimator runs on).
KEPT = "kept"


#: What each segment of a scheduled run reports (of :func:`program.finish`'s metrics;
#: ``switchings`` and ``switching_frequency`` counted within the segment).
SEGMENT_METRICS = ("tracking_error", "previous_error", "rms_error", "fundamental_error", "thd",
                   "dc_error", "iec_ratio", "current_thd", "current_crest_factor",
                   "peak_deviation", "recovery_time",
                   "error_decay_rate", "switchings", "switching_frequency", "status",
                   "verdict", "predicted_margin", "predicted_offset", "predicted_stable",
                   "theory_status")


@dataclass(frozen=True)
class Outcome:
    """What :func:`run` returns: the last program (rows at the end), flat metrics, a trace,
    and per segment (:data:`SEGMENT_METRICS` and the segment's parameters)."""

    program: program.Program
    metrics: dict[str, np.ndarray]
    trace: dict[str, np.ndarray] | None
    engine: str
    segments: tuple = ()


@dataclass(frozen=True)
class Segment:
    """One segment of a run: samples ``[k_start, k_end]`` (``k_end`` per system), the
    controller mode from its start, its flat parameters at its end (the plant, the
    controller's model, the reference) and its metrics (flat)."""

    k_start: int
    k_end: np.ndarray
    mode: str
    params: Params
    metrics: dict[str, np.ndarray]


def _segment(prog: program.Program, k0: int, k_end: np.ndarray, mode: str,
             metrics: dict[str, np.ndarray], switched_before: np.ndarray) -> Segment:
    """A segment's record from the metrics at its end (switchings: the run's so far)."""
    out = {name: np.asarray(metrics[name]) for name in SEGMENT_METRICS if name in metrics}
    k_end = np.minimum(k_end, prog.E[END])  # (a system stopped early)
    if "switchings" in out:
        p = prog.info["params"]
        count = np.where(out["switchings"] >= 0, out["switchings"] - switched_before, -1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out["switching_frequency"] = np.where(
                count >= 0, count * np.asarray(p.run.f_s) / np.maximum(k_end - k0, 1), np.nan)
        out["switchings"] = count
    never = k_end <= k0  # the system had ended before the segment began
    for name, value in out.items():
        if value.dtype.kind == "f":
            out[name] = np.where(never, np.nan, value)
    return Segment(k_start=k0, k_end=k_end, mode=mode, params=prog.info["params"],
                   metrics=out)


def split_at(segments: list, modes, samples) -> tuple[list, list]:
    """``segments`` and their ``modes`` with a boundary at each of ``samples`` that changes
    nothing (mode :data:`HORIZON`): each reports the results of the period before it, the
    run itself is unchanged (a sample that already starts a segment adds none)."""
    segs = list(segments)
    ms = list(modes) if modes is not None else [None] * len(segs)
    for k in sorted({int(k) for k in samples}):
        starts = [k0 for k0, _ in segs]
        if k in starts:
            continue
        i = max(j for j, k0 in enumerate(starts) if k0 < k)
        segs.insert(i + 1, (k, segs[i][1]))
        ms.insert(i + 1, HORIZON)
    return segs, ms


def _restart_windows(prog: program.Program, k_win, k_prev, segment: bool = True
                     ) -> program.Program:
    """``prog`` with new windows from ``k_win`` (and ``k_prev``) on, their rows as they
    start (``segment``: the segment's metrics' too; a horizon restarts only the windows:
    all that changes there)."""
    lay = prog.layout
    X, E = np.array(prog.X), np.array(prog.E)
    for name, value in program.window_rows(lay, segment).items():
        X[lay.x[name]] = value
    E[K_WIN], E[K_PREV] = k_win, k_prev
    return prog.replace(X=X, E=E)


def _carry(new: program.Program, old: program.Program, k0: int, V_old, V_new,
           phase) -> program.Program:
    """``new`` with the state of ``old`` at sample ``k0`` (see the module's docstring)."""
    lay = new.layout
    # the new segment's windows, their rows as they start
    X = np.array(_restart_windows(old, new.E[K_WIN], new.E[K_PREV]).X)
    # the new segment's reference and model (every parallel inverter's)
    for name in ("cos", "sin", "h2") + tuple(f"h2{sfx}" for sfx in lay.suffixes):
        X[lay.x[name]] = new.x(name)
    _restart_sources(new, old, k0, X)
    E = np.array(old.E)
    E[K_WIN], E[K_PREV] = new.E[K_WIN], new.E[K_PREV]  # the new segment's windows
    stopped = new.info["model_status"] != Status.OK
    E[END] = np.where(stopped, np.minimum(E[END], k0), E[END])
    status = np.where(old.info["model_status"] != Status.OK, old.info["model_status"],
                      new.info["model_status"])
    info = dict(new.info, model_status=status)
    out = new.replace(X=X, E=E, info=info)
    if lay.layer(Droop) is not None:

        Xr, Er = Rows(out.X), Rows(out.E)
        with np.errstate(invalid="ignore", divide="ignore"):
            make_reevaluate(lay, NUMPY_OPS)(Rows(out.K), Xr, Er, None, k0)
        return out.replace(X=np.stack(Xr.rows), E=np.stack(Er.rows).astype(np.int64))
    if not np.array_equal(V_old, V_new):
        z1, z2 = out.X[lay.x["z1"]], out.X[lay.x["z2"]]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(V_old != 0, V_new / V_old, 0.0)
        lost = V_old == 0  # the amplitude was 0: rebuild the phase from the segments
        out.X[lay.x["z1"]] = np.where(lost, V_new * np.sin(phase), z1 * ratio)
        out.X[lay.x["z2"]] = np.where(lost, V_new * np.cos(phase), z2 * ratio)
        if "z_inv" in lay.x:
            out.X[lay.x["z_inv"]] = inverse_amplitude(V_new)
    return out


def _restart_sources(new: program.Program, old: program.Program, k0: int, X) -> None:
    """Where a segment's load has sources set from parameters (:attr:`Load.start`) and the
    load type or those parameters change at ``k0``, its states start there as the
    parameters give them at t_k0 (they did not run before)."""
    p_new, p_old = new.info["params"], old.info["params"]
    for load, idx in plant_mod.groups(p_new.plant.load):
        if load.start is None:
            continue
        t = k0 / np.asarray(p_new.run.f_s, np.float64)[idx]
        fresh = load.start(p_new, idx, t)
        before = load.start(p_old, idx, t)
        changed = ((np.asarray(p_old.plant.load)[idx] != load.code)
                   | np.any(fresh != before, axis=-1))
        for r in range(fresh.shape[-1]):
            row = new.layout.x[f"x{2 + r}"]
            X[row, idx] = np.where(changed, fresh[:, r], X[row, idx])


def run(segments: list[tuple[int, Params]], *, engine: str = "auto",
        block_steps: int = engines.DEFAULT_BLOCK_STEPS, save_every: int | None = None,
        progress: Callable[[int], None] | None = None, metrics=None,
        modes=None) -> Outcome:
    """Run ``segments`` (flat, equally long batches; the first starts at 0).

    Args:
        save_every: record every ``save_every``-th sample of the run (and the last) into a
            trace (inside the engine's loop, :func:`hybrid_inverter.sim.engines.record`); None
            records none.
        metrics: the loop metrics to compute (default: all of the registry's).
        modes: the controller mode from each segment on (``"fixed"``, ``"updated"`` or
            ``"estimated"``; the first segment's is ignored: there each system's
            ``estimator`` parameter decides).  ``"estimated"``: the model follows the load
            estimator (:mod:`hybrid_inverter.layers.estimator`) from the segment's start (a system
            already estimating carries on, its windows unchanged unless the reference or
            the window changes); ``"fixed"`` stops it and keeps the model it has,
            ``"updated"`` stops it at the segment's own model; None leaves it as it is;
            :data:`HORIZON` changes nothing (a boundary of :func:`split_at`).

    Returns:
        An :class:`Outcome` with flat metrics (:func:`hybrid_inverter.sim.program.finish`).
    """
    used = engines.resolve(engine)
    modes = list(modes) if modes is not None else ["fixed"] * len(segments)
    layout = None
    for _, p in segments:
        own = program.layout_of(p, metrics)
        layout = own if layout is None else layout.union(own)
    if "estimated" in modes[1:] and layout.layer(Estimator) is None:  # (refused with droop)
        layout = layout.union(dataclasses.replace(layout, layers=(Estimator(),)))
    flats = [p.flat() for _, p in segments]
    final = flats[-1]
    N = np.asarray(final.run.n_steps, np.int64)
    n_max = int(N.max())
    est = _Estimation(flats[0], layout) if layout.layer(Estimator) is not None else None
    starts = [k0 for k0, _ in segments]
    ends = [np.minimum(N, k1) for k1 in starts[1:]] + [N]  # each segment's last sample

    def windows(fp, j):  # the segment's: its last period, and the one before it
        n_T = period_samples(fp.run.f_s, fp.reference.omega)
        return (np.maximum(starts[j], ends[j] - n_T + 1),
                np.maximum(starts[j], ends[j] - 2 * n_T + 1))

    def build(fp, j):
        seg = program.build(fp, layout=layout)
        seg.E[END] = np.minimum(seg.E[END],
                                np.where(seg.info["model_status"] == Status.OK, N, 0))
        seg.E[K_WIN], seg.E[K_PREV] = windows(fp, j)
        return seg.replace(n_end=N)

    def label(j):  # a segment's controller mode, as its record names it
        return "start" if j == 0 else (modes[j] or KEPT)

    prog = None
    traces = []
    records = []
    switched = np.zeros(N.shape, np.int64)
    phase = np.zeros(N.shape)

    def advance(prog, k_a, k_b, last):
        if save_every is None:
            return engines.integrate(prog, engine=used, k_start=k_a, k_stop=k_b,
                                     block_steps=block_steps, progress=progress)
        out, tr = engines.record(prog, save_every=save_every, engine=used, k_start=k_a,
                                 k_stop=k_b, block_steps=block_steps, progress=progress,
                                 include_final=last)
        m = tr["k"].shape[0]
        for r, name in enumerate(("pi21", "pi22")):  # the model's i_L row of Pi
            tr[name] = np.broadcast_to(prog.info["pi_iL"][:, r], (m, prog.n))
        with np.errstate(invalid="ignore", over="ignore"):  # the segment's circuit's
            tr["i_out"] = program.output_current(
                prog, [tr[f"x{r}"] for r in range(prog.layout.n)])
        tr["i_ref_measured"] = np.zeros((m, prog.n))
        if prog.layout.layer(Feedforward) is not None:  # its reference: omega C z_2 + i_o
            fp = prog.info["params"]
            ff = feedforward_on(fp)
            wC = np.asarray(fp.reference.omega) * np.asarray(fp.plant.C)
            tr["pi21"] = np.where(ff, 0.0, tr["pi21"])
            tr["pi22"] = np.where(ff, wC, tr["pi22"])
            tr["i_ref_measured"] = np.where(ff, tr["i_out"], 0.0)
        traces.append(tr)
        return out

    for j, ((k0, _), fp) in enumerate(zip(segments, flats, strict=True)):
        k1 = segments[j + 1][0] if j + 1 < len(segments) else n_max
        if est is not None:
            fp, prog = est.enter(fp, modes[j] if j else None, k0, prog)
        if j and modes[j] == HORIZON:  # nothing changes but the windows
            seg = _restart_windows(prog, *windows(fp, j), segment=False)
        else:
            seg = build(fp, j)
            if j == 0:
                program.refuse_uncontrolled(seg)
            if prog is not None:
                seg = _carry(seg, prog, k0, np.asarray(flats[j - 1].reference.V_m),
                             np.asarray(fp.reference.V_m), phase)
        phase = phase + np.asarray(fp.reference.omega) * (k1 - k0) / np.asarray(fp.run.f_s)
        prog, k = seg, k0
        while True:  # pieces between the estimator's updates (one piece without it)
            k_next = k1 if est is None else est.next_update(k, k1, prog)
            prog = advance(prog, k, k_next, j + 1 == len(segments) and k_next == k1)
            k = k_next
            if est is not None and est.due(k, prog).any():  # also a window ending at an
                fp, prog = est.update(fp, prog, k)          # event or at the end
            if k >= k1:
                break
        if j + 1 < len(segments):  # its metrics at its end, sample k1 (rows copied)
            rec = _segment(prog, k0, ends[j], label(j),
                           program.finish(prog.replace(n_end=ends[j])), switched)
            records.append(rec)
            switched = np.where(rec.metrics["switchings"] >= 0,
                                switched + rec.metrics["switchings"], switched)
    raw: dict[str, Any] | None = None
    if traces:
        raw = {k: np.concatenate([t[k] for t in traces]) for k in traces[0]}
    out = program.finish(prog)
    if any(j and modes[j] != HORIZON for j in range(len(segments))) \
            and "certified_error_window" in out:
        # the bound over the window is from the run's start under one set of parameters:
        # after an event it is not this run's (horizons change nothing but the windows,
        # and the last window is the run's own)
        out["certified_error_window"] = np.full_like(out["certified_error_window"], np.nan)
    if est is not None:
        out.update(est.metrics())
        ran = out["estimator_updates"] >= 0  # a model that moved: no sampled prediction
        out["estimated_error_sampled"] = np.where(ran, np.nan, out["estimated_error_sampled"])
        out["estimated_verdict"] = np.where(ran, -1, out["estimated_verdict"]).astype(
            out["estimated_verdict"].dtype)
    records.append(_segment(prog, starts[-1], ends[-1], label(len(segments) - 1), out,
                            switched))
    return Outcome(program=prog, metrics=out, trace=raw, engine=used,
                   segments=tuple(records))


class _Estimation:
    """The estimator's bookkeeping across a run: who estimates since when, the model it
    gives (the overrides of the controller's values), the updates made."""

    def __init__(self, p0: Params, layout):

        self.layout = layout
        n = int(np.size(p0.run.f_s))
        self.on = np.asarray(p0.controller.estimator) == 1
        self.anchor = np.zeros(n, np.int64)
        self.window = window_samples(p0.run.f_s, p0.reference.omega,
                                     p0.controller.est_periods)
        self.reference = (np.asarray(p0.reference.omega), np.asarray(p0.reference.V_m))
        self.model: dict[str, np.ndarray] = {}  # hat name -> values (NaN: none estimated)
        self.estimates: dict[str, np.ndarray] = {}  # the last fits (outlive "updated")
        self.updates = np.where(self.on, 0, -1).astype(np.int64)

    def enter(self, fp: Params, mode, k0: int, prog):
        """The parameters of a segment starting at ``k0`` in ``mode`` (None: the first
        segment, or an event that leaves the estimator as it is), and the program before it
        with the sums of the systems that start a window afresh cleared: those that start
        estimating, and those whose reference (omega, V_m) or window changes here (a window
        across such a change would fit two different sinusoids)."""

        window = window_samples(fp.run.f_s, fp.reference.omega, fp.controller.est_periods)
        omega, V_m = np.asarray(fp.reference.omega), np.asarray(fp.reference.V_m)
        changed = ((window != self.window) | (omega != self.reference[0])
                   | (V_m != self.reference[1]))
        self.window, self.reference = window, (omega, V_m)
        if mode == "estimated":
            start = ~self.on | changed
            self.on = np.ones_like(self.on)
            self.updates = np.where(self.updates < 0, 0, self.updates)
        elif mode in ("fixed", "updated"):
            start = np.zeros_like(self.on)
            self.on = np.zeros_like(self.on)
            if mode == "updated":
                self.model = {}
        else:
            start = self.on & changed
        self.anchor = np.where(start, k0, self.anchor)
        if prog is not None and start.any():
            prog = reset(prog, np.nonzero(start)[0])
        return self._apply(fp), prog

    def _apply(self, fp: Params) -> Params:
        if not self.model:
            return fp
        ctl = fp.controller
        changes = {name: np.where(np.isnan(v), getattr(ctl, name), v)
                   for name, v in self.model.items()}
        return dataclasses.replace(fp, controller=dataclasses.replace(ctl, **changes))

    def due(self, k: int, prog) -> np.ndarray:
        """The systems whose window ends at sample ``k`` (within their own run)."""
        return (self.on & (k > self.anchor) & ((k - self.anchor) % self.window == 0)
                & (k <= prog.E[END]))

    def next_update(self, k: int, k1: int, prog) -> int:
        """The next update sample after ``k`` (``k1`` if none comes before it)."""
        a, w = self.anchor, self.window
        nxt = a + ((k - a) // w + 1) * w
        live = self.on & (nxt <= prog.E[END])
        return int(min(k1, nxt[live].min())) if live.any() else k1

    def update(self, fp: Params, prog, k: int):
        """At sample ``k``: fit the due systems' loads; the parameters with the model they
        give, and the program with their controllers designed for it and their sums
        restarted.  A window that is not a steady sinusoid (a transient: more than
        :data:`~hybrid_inverter.layers.estimator.RESIDUAL_MAX` of v_C's energy off the fit) or a
        value that is not physical leaves that value of the model as it was."""

        due = self.due(k, prog)
        lay = self.layout
        sums = {r: prog.X[lay.x[r]] for r in X_ROWS}
        Y = admittance(sums, fp.reference.omega, fp.controller.C_hat)
        steady = residual(sums) <= RESIDUAL_MAX
        n = due.size
        for load, idx in groups(fp.plant.load):
            idx = idx[due[idx] & steady[idx]]
            if not idx.size:
                continue
            values = fit(load.name, Y[idx], np.asarray(fp.reference.omega)[idx],
                         np.asarray(fp.controller.L_o_hat)[idx])
            any_good = np.zeros(idx.size, bool)
            for name, v in values.items():
                good = np.isfinite(v)
                any_good |= good
                hat = MODEL_NAME[name]
                for table in (self.model, self.estimates):
                    cur = table.setdefault(hat, np.full(n, np.nan))
                    cur[idx[good]] = v[good]
            self.updates[idx[any_good]] += 1
        fp = self._apply(fp)
        cols = np.nonzero(due)[0]
        return fp, program.redesign(reset(prog, cols), fp, cols, k)

    def metrics(self) -> dict[str, np.ndarray]:
        n = self.updates.size
        out = {f"{name}_estimated": self.estimates.get(f"{name}_hat", np.full(n, np.nan))
               for name in ("R", "L_o", "C_o")}
        out["estimator_updates"] = self.updates.copy()
        return out
