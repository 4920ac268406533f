"""One orchestration for every run: build programs -> run their segments -> finish the metrics.

A run is a list of segments ``(k_start, Params)``: a single run has one, a scheduled run
(:mod:`hybrid_inverter.scenario`) one per event, a sweep's chunk either.  Every segment is
built with one layout (the union of theirs), so the state rows carry over unchanged; at a
segment's start the coefficients are the new segment's, the oscillator's rotation and h2
too (the droop layer instead evaluates its law once more: new setpoints act at once), and
a change of V_m rescales the reference so that it stays continuous in phase.  Each system
ends at its own N; the tracking window is the last segment's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import engines, program
from .params import Params
from .status import Status
from .step import END, K_PREV, K_WIN, NUMPY_OPS, Rows

__all__ = ["Outcome", "run"]


@dataclass(frozen=True)
class Outcome:
    """What :func:`run` returns: the last program (rows at the end), flat metrics, a trace."""

    program: program.Program
    metrics: dict[str, np.ndarray]
    trace: dict[str, np.ndarray] | None
    engine: str


def _carry(new: program.Program, old: program.Program, k0: int, V_old, V_new,
           phase) -> program.Program:
    """``new`` with the state of ``old`` at sample ``k0`` (see the module's docstring)."""
    lay = new.layout
    X = np.array(old.X)
    for name in ("cos", "sin", "h2"):  # the new segment's reference and model
        X[lay.x[name]] = new.x(name)
    E = np.array(old.E)
    stopped = new.info["model_status"] != Status.OK
    E[END] = np.where(stopped, np.minimum(E[END], k0), E[END])
    status = np.where(old.info["model_status"] != Status.OK, old.info["model_status"],
                      new.info["model_status"])
    info = dict(new.info, model_status=status)
    out = new.replace(X=X, E=E, info=info)
    if lay.droop:
        from .droop import make_reevaluate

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
    return out


def run(segments: list[tuple[int, Params]], *, engine: str = "auto",
        block_steps: int = engines.DEFAULT_BLOCK_STEPS, save_every: int | None = None,
        progress: Callable[[int], None] | None = None, metrics=None) -> Outcome:
    """Run ``segments`` (flat, equally long batches; the first starts at 0).

    Args:
        save_every: record every ``save_every``-th sample of the run (and the last) into a
            trace (inside the engine's loop, :func:`hybrid_inverter.engines.record`); None
            records none.
        metrics: the loop metrics to compute (default: all of the registry's).

    Returns:
        An :class:`Outcome` with flat metrics (:func:`hybrid_inverter.program.finish`).
    """
    used = engines.resolve(engine)
    layout = None
    for _, p in segments:
        own = program.layout_of(p, metrics)
        layout = own if layout is None else layout.union(own)
    flats = [p.flat() for _, p in segments]
    final = flats[-1]
    k_win, k_prev = program.window_start(final, previous=True)  # the run's windows, for
    # every segment
    N = np.asarray(final.run.n_steps, np.int64)
    n_max = int(N.max())
    prog = None
    traces = []
    phase = np.zeros(N.shape)
    for j, ((k0, p), fp) in enumerate(zip(segments, flats, strict=True)):
        k1 = segments[j + 1][0] if j + 1 < len(segments) else n_max
        seg = program.build(p, layout=layout)
        seg.E[END] = np.minimum(seg.E[END],
                                np.where(seg.info["model_status"] == Status.OK, N, 0))
        seg.E[K_WIN] = k_win
        seg.E[K_PREV] = k_prev
        seg = seg.replace(n_end=N)
        if prog is not None:
            seg = _carry(seg, prog, k0, np.asarray(flats[j - 1].reference.V_m),
                         np.asarray(fp.reference.V_m), phase)
        phase = phase + np.asarray(fp.reference.omega) * (k1 - k0) / np.asarray(fp.run.f_s)
        if save_every is None:
            prog = engines.integrate(seg, engine=used, k_start=k0, k_stop=k1,
                                     block_steps=block_steps, progress=progress)
        else:
            prog, tr = engines.record(seg, save_every=save_every, engine=used, k_start=k0,
                                      k_stop=k1, block_steps=block_steps, progress=progress,
                                      include_final=j + 1 == len(segments))
            m = tr["k"].shape[0]
            for r, name in enumerate(("pi21", "pi22")):  # the model's i_L row of Pi
                tr[name] = np.broadcast_to(seg.info["pi_iL"][:, r], (m, seg.n))
            traces.append(tr)
    raw: dict[str, Any] | None = None
    if traces:
        raw = {k: np.concatenate([t[k] for t in traces]) for k in traces[0]}
    return Outcome(program=prog, metrics=program.finish(prog), trace=raw, engine=used)
