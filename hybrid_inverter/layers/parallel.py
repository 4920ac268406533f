"""Parallel half-bridges' per-inverter results: the layer of the N-bridge loop.

The circuit of N inverters, their laws and theory are :mod:`hybrid_inverter.model.circuits`'; the
step runs every inverter's law (:mod:`hybrid_inverter.core.step`).  This layer adds what each
inverter after the first measures (its switchings, peak current and power: rows and
results with the suffix ``.q``), the first's power on its own capacitor and output current,
each inverter's capacitor error with lines, and the current circulating between them
(:class:`Parallel`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core import law as law_mod
from ..core import metrics as metrics_mod
from ..core.layer import Layer, chain
from ..core.metrics import Metric
from ..core.step import END, K_WIN, NUMPY_OPS, make_output_current, make_vdot
from ..model.circuits import counts as _counts
from ..model.circuits import has_lines, shares

__all__ = ["Parallel", "PER_INVERTER_METRICS", "CAPACITOR_ERROR", "result_metrics",
           "results"]

#: The loop metrics each inverter after the first has its own of (rows and results with
#: the suffix ``.q``: ``switchings.1`` is the second inverter's); the first's keep their names.
PER_INVERTER_METRICS = ("switchings", "peak_i_L", "power")
OUTPUT_METRICS = metrics_mod.OUTPUT_METRICS
#: Per-inverter results of those: result -> the loop metric it needs
#: (``switching_frequency`` derives from ``switchings``).
_PER_INVERTER_RESULTS = {"switchings": "switchings", "switching_frequency": "switchings",
                         "peak_i_L": "peak_i_L", "power": "power"}


#: With lines, each inverter's own capacitor's error (the registry's metrics see the load's).
CAPACITOR_ERROR = metrics_mod.Metric(
    "capacitor_error", "V", "max |v_C - v_C_ref| of an inverter's own capacitor over the last "
    "reference period (with lines; the first inverter's)", rows=("cerr",), init=(0.0,),
    window=True, update=metrics_mod.max_abs_error("cerr"),
    result=lambda rows, ctx: rows["cerr"])


def instances(layout) -> list[tuple[int, str, Any]]:
    """The per-inverter metrics a layout runs here, as ``(q, suffix, Metric)``: the
    inverters' after the first (:data:`PER_INVERTER_METRICS`, rows with the suffix
    ``.q``), the first's :data:`OUTPUT_METRICS` (on its own capacitor's voltage and output
    current) and, with lines, every inverter's capacitor error."""
    out = []
    for q in range(layout.inverters):
        sfx = "" if q == 0 else f".{q}"
        names = PER_INVERTER_METRICS if q else OUTPUT_METRICS
        out += [(q, sfx, metrics_mod.REGISTRY[name]) for name in names
                if name in layout.metrics]
        if layout.lines:
            out.append((q, sfx, CAPACITOR_ERROR))
    return out


def _own_rows(layout) -> list[tuple[str, float]]:
    """The rows of :func:`instances` that the registry's metrics do not already have, with
    their initial values."""
    have = {r for name in layout.metrics for r in metrics_mod.REGISTRY[name].rows}
    return [(f"{r}{sfx}", v) for _, sfx, met in instances(layout)
            for r, v in zip(met.rows, met.init, strict=True) if f"{r}{sfx}" not in have]


def _circ_rows(layout) -> tuple[str, ...]:
    """Per inverter: the sums of d^2, d q1, d q2 over the tracking window, d its output
    current minus its share (q = z / |z|, the reference's phase: d's fundamental)."""
    return tuple(f"{r}{q}" for q in range(layout.inverters) for r in ("circ", "circa", "circb"))


def _rows_of(layout, q: int, sfx: str):
    """Row indices of inverter q: its capacitor voltage, current, decision, previous one."""
    x = layout.x
    U = x["u_prev"] if q == 0 else x[f"u{sfx}"]  # the first's u is the step's own
    return (x[f"x{layout.voltage_row(q)}"], x[f"x{layout.current_row(q)}"], U,
            x[f"u_prev{sfx}"])


def _make_circulating(layout, ops):
    """``circ(K, X, j, act)``: add this sample's d, d q1, d q2 terms (:func:`_circ_rows`)
    where ``act``, d from the output currents (:func:`make_output_current`)."""
    x, k = layout.x, layout.k
    where = ops.where
    NQ = layout.inverters
    SH = tuple(k[f"s{q}"] for q in range(NQ))
    ROWS = tuple(tuple(x[f"{r}{q}"] for r in ("circ", "circa", "circb")) for q in range(NQ))
    Z1, Z2, ZI = x["z1"], x["z2"], x["z_inv"]
    out_current = make_output_current(layout, ops)

    def circ(K, X, j, act):
        # q = z / |z| by the reference's 1 / |z| (a row: no division per sample, which on a
        # GPU is a call whose registers kept the three-inverter kernel at 162)
        g = X[ZI, j]
        q1 = X[Z1, j] * g
        q2 = X[Z2, j] * g
        total = out_current(K, X, j, 0)
        for q in range(1, NQ):
            total = total + out_current(K, X, j, q)
        for q in range(NQ):
            d = out_current(K, X, j, q) - K[SH[q], j] * total
            S2, SA, SB = ROWS[q]
            X[S2, j] = where(act, X[S2, j] + d * d, X[S2, j])
            X[SA, j] = where(act, X[SA, j] + d * q1, X[SA, j])
            X[SB, j] = where(act, X[SB, j] + d * q2, X[SB, j])

    return circ


def _metric(upd, in_window, V, IQ, UQ, UPQ, Z1, Z2, q, out_current):
    """One inverter's metric update: on its v_C and i_L, or (``out_current`` given: the
    :data:`OUTPUT_METRICS`) on its output current."""
    OUT = out_current is not None
    if not OUT:
        out_current = _no_current

    def update(K, X, E, j, kk):
        act = kk < E[END, j]
        if in_window:
            act = act & (kk >= E[K_WIN, j])
        i = out_current(K, X, j, q) if OUT else X[IQ, j]
        upd(X, j, act, X[V, j], i, X[Z1, j], X[Z2, j], X[UQ, j], X[UPQ, j])

    return update


def _no_current(K, X, j, q):
    return 0.0


@dataclass(frozen=True)
class Parallel(Layer):
    """What each of several inverters (or one with a line) measures, and the current
    circulating between them.  The circuit's geometry and every inverter's law are the
    step's (:class:`hybrid_inverter.core.step.Layout`'s ``inverters``, ``lines``)."""

    name = "parallel"

    @classmethod
    def of(cls, p):
        several = (_counts(p) > 1) | has_lines(p)
        return cls() if np.any(several) else None

    @classmethod
    def stored_metrics(cls, spec):
        several = spec.inverters > 1 or spec.lines
        return tuple(result_metrics(spec.inverters, spec.lines)) if several else ()

    @classmethod
    def summary(cls, s, g):
        if "sharing_error" not in s:
            return []
        N = int(s["n_inverters"])
        each = [f"{q + 1}: {g('switching_frequency' + sfx, ',.0f')} Hz, "
                f"{g('power' + sfx, '.5g')} W" + (f", capacitor error "
                                                   f"{g('capacitor_error' + sfx, '.4g')} V"
                                                   if "capacitor_error" in s else "")
                for q, sfx in enumerate([""] + [f".{q}" for q in range(1, N)])]
        return [f"{N} inverters ({s['coordination']}): " + "; ".join(each),
                f"sharing error {g('sharing_error', '.3%')}, circulating current "
                f"{g('circulating_current', '.4g')} A RMS at the fundamental "
                f"({g('circulating_rms', '.4g')} A with the ripple)"]

    def k_rows(self, layout):
        return tuple(f"s{q}" for q in range(layout.inverters))  # the intended shares

    def x_rows(self, layout):
        return tuple(r for r, _ in _own_rows(layout)) + _circ_rows(layout)

    def reads(self, layout):
        return ("z_inv",)  # the circulating current's phase z / |z|

    def window_rows(self, layout):
        rows = {f"{r}{sfx}": v for _, sfx, met in instances(layout) if met.window
                for r, v in zip(met.rows, met.init, strict=True)}
        return rows | dict.fromkeys(_circ_rows(layout), 0.0)

    def needs_output_current(self, layout):
        return "window"  # the output metrics and the circulating current

    def owned_metrics(self, layout):
        return OUTPUT_METRICS  # the first inverter's, on its own capacitor

    def k_values(self, b):
        s = shares(b.p, b.info["counts"], b.layout.inverters)
        return {f"s{q}": s[:, q] for q in range(b.layout.inverters)}

    def x_values(self, b):
        out = {r: np.full(b.n, v) for r, v in _own_rows(b.layout)}
        out.update({r: np.zeros(b.n) for r in _circ_rows(b.layout)})
        return out

    def make_sample(self, layout, ops, window):
        """The per-inverter metrics' updates (:func:`instances`) and, in the tracking
        window, the circulating currents' sums."""
        x = layout.x
        fns = []
        out_current = make_output_current(layout, ops)
        for q, sfx, met in instances(layout):
            if met.window and not window:
                continue
            if q == 0 and met.update is not None and not met.window:
                raise AssertionError("the first inverter's every-sample metrics are the step's")
            upd = met.update(met.row_map(x, sfx), ops)
            fns.append(_metric(upd, bool(met.window), *_rows_of(layout, q, sfx),
                                           *law_mod.reference_rows(x, sfx), q,
                                           out_current if met.name in OUTPUT_METRICS
                                           else None))
        if window:
            circ = _make_circulating(layout, ops)

            def circulating(K, X, E, j, kk):
                circ(K, X, j, (kk < E[END, j]) & (kk >= E[K_WIN, j]))

            fns.append(circulating)
        return chain(fns, "K, X, E, j, kk") if fns else None

    def join_last(self, layout, K, X, live) -> None:
        """The last sample N joins the per-inverter metrics and the circulating currents'
        sums (as the first inverter's metrics: u = u_{N-1}, so it counts no switching;
        NumPy rows)."""
        x = layout.x
        if not layout.lines:
            make_vdot(layout, NUMPY_OPS)(K, X, None)
        out_current = make_output_current(layout, NUMPY_OPS)
        for q, sfx, met in instances(layout):
            V, IQ, _, UPQ = _rows_of(layout, q, sfx)
            z1, z2 = (X[r, None] for r in law_mod.reference_rows(x, sfx))
            up = X[UPQ, None]
            i = out_current(K, X, None, q) if met.name in OUTPUT_METRICS else X[IQ, None]
            met.update(met.row_map(x, sfx), NUMPY_OPS)(
                X, None, live, X[V, None], i, z1, z2, up, up)
        with np.errstate(invalid="ignore", divide="ignore"):  # sample N is in the window
            _make_circulating(layout, NUMPY_OPS)(K, X, None, live)

    def finish(self, f, out):
        out.update(results(f.rows, f.prog.K, f.layout, f.ctx, f.prog.info["n_inverters"]))


def results(rows: dict[str, np.ndarray], K: np.ndarray, layout, ctx, counts: np.ndarray
            ) -> dict[str, np.ndarray]:
    """The parallel inverters' results from the rows after sample N: per inverter q >= 1
    ``switchings.q``, ``switching_frequency.q``, ``peak_i_L.q``, ``power.q`` (NaN, -1 where
    a system has fewer inverters); with lines ``capacitor_error`` (the first's) and
    ``capacitor_error.q``; ``circulating_current``, the largest RMS of the fundamental over
    the tracking window of d_q = i_oq - s_q sum_k i_ok (the output currents: i_Lq - C_q
    v_C' on one node, the line currents with lines), ``circulating_rms`` the largest RMS of
    all of d_q (DC and switching ripple too) and ``sharing_error`` (the largest |P_q /
    (s_q sum_k P_k) - 1|)."""
    out: dict[str, np.ndarray] = {}
    n_win = ctx["n_win"]
    NQ = layout.inverters
    power = [ctx["power"]] if "power" in ctx else []
    for q in range(NQ):
        there = counts > q
        sfx = "" if q == 0 else f".{q}"
        # inverter q's own rows under the metrics' names: each result is the registry's
        own = {r[:-len(sfx)] if sfx else r: v for r, v in rows.items() if r.endswith(sfx)}
        names = [] if q == 0 else [n for n, loop in _PER_INVERTER_RESULTS.items()
                                   if loop in layout.metrics]
        if layout.lines:
            names.append(CAPACITOR_ERROR.name)
        ctx_q = dict(ctx)
        for name in names:
            met = CAPACITOR_ERROR if name == CAPACITOR_ERROR.name else metrics_mod.REGISTRY[name]
            value = ctx_q[name] = np.asarray(met.result(own, ctx_q))
            out[f"{name}{sfx}"] = np.where(there, value, -1 if value.dtype.kind == "i" else np.nan)
        if q and "power" in names:
            power.append(np.where(there, out[f"power{sfx}"], 0.0))
    with np.errstate(invalid="ignore"):
        rms = np.stack([np.sqrt(rows[f"circ{q}"] / n_win) for q in range(NQ)])
        a = np.stack([2.0 * rows[f"circa{q}"] / n_win for q in range(NQ)])
        b = np.stack([2.0 * rows[f"circb{q}"] / n_win for q in range(NQ)])
    out["circulating_current"] = metrics_mod.whole_period(
        ctx, np.max(np.sqrt(0.5 * (a * a + b * b)), axis=0))
    out["circulating_rms"] = np.max(rms, axis=0)
    if power:
        s = np.stack([K[layout.k[f"s{q}"]] for q in range(NQ)])
        out["sharing_error"] = metrics_mod.share_error(np.stack(power), s, s > 0)
    return out


def result_metrics(n_inverters: int, lines: bool = False):
    """The :class:`~hybrid_inverter.core.metrics.Metric` entries of :func:`results` for up to
    ``n_inverters`` inverters (with ``lines``: their capacitor errors; a store's
    variables)."""
    out = []
    cap = CAPACITOR_ERROR
    if lines:
        out.append(cap)
    for q in range(1, n_inverters):
        for m in [metrics_mod.REGISTRY[name] for name in _PER_INVERTER_RESULTS] + (
                [cap] if lines else []):
            out.append(Metric(f"{m.name}.{q}", m.units, f"{m.description.split(' (')[0]}, "
                              f"of inverter {q + 1}", m.dtype))
    out.append(Metric("circulating_current", "A", "the largest RMS of the fundamental, over "
                      "the last reference period, of an inverter's output current minus its "
                      "share of the inverters' total (i_oq - s_q sum_k i_ok; i_oq what it "
                      "feeds past its own capacitor: i_Lq - C_q v_C' on one node, its line's "
                      "current with lines)"))
    out.append(Metric("circulating_rms", "A", "as circulating_current, the RMS of all of "
                      "it (DC and switching ripple too)"))
    out.append(Metric("sharing_error", "1", "the largest |P_q / (s_q sum_k P_k) - 1| of the "
                      "inverters' powers P_q against their intended shares s_q"))
    return out
