"""Every per-system output of a run, defined once: name, units, description, and how it is made.

A *loop* metric keeps rows of the loop state (:mod:`hybrid_inverter.core.step`): ``init`` values,
an ``update`` run at every sample (or only in the tracking window) written in the scalar
row form every engine executes, and a ``result`` from the rows after the last sample N.
The last sample joins through the same ``update`` (with u = u_{N-1}, so it counts no
switching), so nothing about a metric is written twice.  A *derived* metric has only a
``result``, computed from the other results and the run's context (``ctx``).

The tracking window is the last reference period: samples k in [N - n_T + 1, N] with
n_T = round(2 pi f_s / omega) (a run, or a segment of a scheduled run, shorter than
n_T has a shorter window: there ``thd``, ``fundamental_error`` and ``power``, which need a
whole period, are NaN).  Engines compute the loop metrics a run asks for
(:data:`LOOP`, by default all); stores, ``--json`` and traces use these names.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..util.status import Status
from .verdict import classify, predict

__all__ = ["Metric", "REGISTRY", "LOOP", "DEFAULT", "loop", "register", "metric", "fit",
           "first_weight", "FIT_ROWS", "FIT_SUMS", "OUTPUT_METRICS", "share_error",
           "LEVELS", "THD_LEVEL", "BAND", "HARMONIC_ORDERS", "harmonic_ratios",
           "with_needs", "computed", "optional", "ERROR_SIGNAL", "CURRENT_SIGNAL"]


@dataclass(frozen=True)
class Metric:
    """One output. ``update(r, ops)`` returns ``f(X, j, act, v, i, z1, z2, u, up)``.

    ``r`` maps the metric's rows to their index; ``act`` is whether the sample counts (the
    system is live, and for a window metric the sample is in the window).
    """

    name: str
    units: str
    description: str
    dtype: str = "f8"  # "f8", "i8", "i1" or "bool"
    rows: tuple[str, ...] = ()
    init: tuple[float, ...] = ()
    #: where ``update`` runs: False every sample, True the tracking window (the last
    #: reference period), "previous" the reference period before it, "segment" every
    #: sample since the segment's start (a scheduled run's event: its rows start afresh
    #: there, as the windows' do, but not at a horizon)
    window: bool | str = False
    update: Callable[[dict[str, int], Any], Callable] | None = None
    result: Callable[[dict[str, np.ndarray], dict[str, Any]], np.ndarray] | None = None
    #: loop metrics whose rows a derived metric's result reads (skipped without them; a
    #: loop metric asked for brings the loop metrics it needs)
    needs: tuple[str, ...] = ()
    #: whether a run computes it unless told otherwise (:data:`DEFAULT`); the power-quality
    #: metrics are asked for (``metrics=``, a sweep's ``[metrics] extra``, ``--metrics``)
    default: bool = True
    #: rows of the core's the update reads besides its own (in ``r`` too): ``z_inv``, the
    #: first inverter's reference's 1 / |z| (a per-inverter instance under droop, which has
    #: its own reference, would need its own: none reads it)
    reads: tuple[str, ...] = ()

    def row_map(self, x: dict[str, int], suffix: str = "") -> dict[str, int]:
        """``r`` for :attr:`update`: its rows (with ``suffix``) and the rows it reads."""
        return {r: x[f"{r}{suffix}"] for r in self.rows} | {r: x[r] for r in self.reads}

    @property
    def every_sample(self) -> bool:
        """Whether ``update`` runs at every sample (of the run, or of the segment)."""
        return self.window is False or self.window == "segment"


# -- the running updates, in the scalar row form (X[row, j]; see hybrid_inverter.core.step) ------
# v, i: v_C and i_L at the sample (the tracking window's metrics: the output current, what
# the inverter feeds past its capacitor); z1, z2: the reference; u: the decision, up: the
# previous.

def max_abs_error(row):
    def make(r, ops):
        R = r[row]
        where, absolute = ops.where, ops.abs

        def update(X, j, act, v, i, z1, z2, u, up):
            ae = absolute(v - z1)
            X[R, j] = where(act & (ae > X[R, j]), ae, X[R, j])

        return update

    return make


def _err_sq(r, ops):
    R = r["err_sq"]
    where = ops.where

    def update(X, j, act, v, i, z1, z2, u, up):
        e = v - z1
        X[R, j] = where(act, X[R, j] + e * e, X[R, j])

    return update


def _n_switch(r, ops):
    R = r["n_switch"]
    where = ops.where

    def update(X, j, act, v, i, z1, z2, u, up):
        X[R, j] = X[R, j] + where(act & (u != up), 1.0, 0.0)

    return update


def _peak(r, ops):
    R = r["peak_i_L"]
    where, absolute = ops.where, ops.abs

    def update(X, j, act, v, i, z1, z2, u, up):
        ai = absolute(i)
        X[R, j] = where(act & (ai > X[R, j]), ai, X[R, j])

    return update


def _power(r, ops):
    R = r["p_sum"]
    where = ops.where

    def update(X, j, act, v, i, z1, z2, u, up):
        X[R, j] = where(act, X[R, j] + v * i, X[R, j])

    return update


#: The least-squares fit's running sums over the tracking window (DESIGN 5.3): the error
#: e = v_C - z_1 regressed on [1, z_1, z_2], the reference oscillator's own sine and cosine
#: (exact at the samples; z = V_m [sin, cos], so the span of [1, z / |z|] without droop;
#: under droop the amplitude V_m(t) of the reference the law tracks).  Sums of the small
#: error, not of the 177 V signal, so one float64 pass keeps its rounding floor near 1e-8
#: of the fundamental (z_1 lies in the basis: the residual is v_C's).  With the window's
#: count, ten sums; no square root or division per sample.  The ``*_0`` rows keep the
#: window's first sample, which :func:`fit` weighs so that the window spans exactly one
#: reference period (:func:`first_weight`).
FIT_SUMS = ("fit_z1", "fit_z2", "fit_z11", "fit_z12", "fit_z22", "fit_e", "fit_ez1",
            "fit_ez2", "fit_ee")
FIT_ROWS = FIT_SUMS + ("fit_first", "fit_z1_0", "fit_z2_0", "fit_e_0")


def _fit_terms(z1, z2, e):
    """What one sample adds to each of :data:`FIT_SUMS`, in their order."""
    return (z1, z2, z1 * z1, z1 * z2, z2 * z2, e, e * z1, e * z2, e * e)


def _fit_sums(r, ops):
    S1, S2, S3, S4, S5, S6, S7, S8, S9 = (r[name] for name in FIT_SUMS)
    FIRST, Z10, Z20, E0 = (r[name] for name in FIT_ROWS[len(FIT_SUMS):])
    where = ops.where
    terms_of = _fit_terms

    def update(X, j, act, v, i, z1, z2, u, up):
        e = v - z1
        # straight-line code (a loop over the sums keeps numba's lane loop from vectorizing)
        t1, t2, t3, t4, t5, t6, t7, t8, t9 = terms_of(z1, z2, e)
        X[S1, j] = where(act, X[S1, j] + t1, X[S1, j])
        X[S2, j] = where(act, X[S2, j] + t2, X[S2, j])
        X[S3, j] = where(act, X[S3, j] + t3, X[S3, j])
        X[S4, j] = where(act, X[S4, j] + t4, X[S4, j])
        X[S5, j] = where(act, X[S5, j] + t5, X[S5, j])
        X[S6, j] = where(act, X[S6, j] + t6, X[S6, j])
        X[S7, j] = where(act, X[S7, j] + t7, X[S7, j])
        X[S8, j] = where(act, X[S8, j] + t8, X[S8, j])
        X[S9, j] = where(act, X[S9, j] + t9, X[S9, j])
        first = act & (X[FIRST, j] > 0.0)
        X[Z10, j] = where(first, z1, X[Z10, j])
        X[Z20, j] = where(first, z2, X[Z20, j])
        X[E0, j] = where(first, e, X[E0, j])
        X[FIRST, j] = where(act, 0.0, X[FIRST, j])

    return update


def first_weight(n, n_exact):
    """The weight of a window's first sample so that its ``n`` samples (each standing for
    the interval dt after it) span ``n_exact`` samples, one reference period 2 pi f_s /
    omega: 1 + n_exact - n, in [0.5, 1.5] for n = round(n_exact).  Harmonics then leak into
    the fit's basis only at O(dt^2) (a pure sine with 1 % of third harmonic: 1 % to 4e-6 at
    50 kHz, 3e-9 at 1 MHz), where a window of round(n_exact) samples has O(dt)."""
    return 1.0 + np.asarray(n_exact, np.float64) - np.asarray(n, np.float64)


#: The rows of the error's sums in :func:`fit`: sum s, s z_1, s z_2, s^2 and the first sample.
ERROR_SIGNAL = ("fit_e", "fit_ez1", "fit_ez2", "fit_ee", "fit_e_0")


def fit(rows, n, n_exact=None, signal=ERROR_SIGNAL):
    """The window's least-squares fit of a signal on [1, z_1 / |z|, z_2 / |z|] from its
    sums ``signal`` (:data:`ERROR_SIGNAL`: the error's) and the reference's
    (:data:`FIT_ROWS`) over ``n`` samples, the first weighted by :func:`first_weight`
    (``n_exact``; None: weight 1).

    Returns ``(dc, a, b, residual, amplitude, weight)``: signal ~ dc + a s + b c with s, c
    the reference's unit sine and cosine (a, b in the signal's units), the residual's
    weighted energy (sum of squares, >= 0), the reference's RMS amplitude |z| over the
    window and the sum of the weights (all ``(systems,)``).
    """
    n = np.asarray(n, np.float64)
    w = np.zeros_like(n) if n_exact is None else first_weight(n, n_exact) - 1.0
    z1, z2 = rows["fit_z1_0"], rows["fit_z2_0"]
    s0 = rows[signal[4]]
    Z = {name: rows[name] + w * term for name, term in
         zip(FIT_SUMS[:5], _fit_terms(z1, z2, 0.0)[:5], strict=True)}
    sig = [rows[name] + w * term
           for name, term in zip(signal[:4], (s0, s0 * z1, s0 * z2, s0 * s0), strict=True)]
    W = n + w
    G = np.stack([np.stack([W, Z["fit_z1"], Z["fit_z2"]], -1),
                  np.stack([Z["fit_z1"], Z["fit_z11"], Z["fit_z12"]], -1),
                  np.stack([Z["fit_z2"], Z["fit_z12"], Z["fit_z22"]], -1)], -2)
    r = np.stack(sig[:3], -1)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        amplitude = np.sqrt((Z["fit_z11"] + Z["fit_z22"]) / W)
        ok = (np.all(np.isfinite(G), axis=(-2, -1)) & np.all(np.isfinite(r), axis=-1)
              & (n >= 3) & (amplitude > 0))
        # a window of samples that did not count (a system that never ran) has no fit:
        # [1, z1, z2] over a period are orthogonal, det G = W^3 |z|^4 / 4 there
        scale = np.where(ok, W * amplitude ** 2, 1.0)
        det = np.linalg.det(np.where(ok[..., None, None], G, np.eye(3)))
        ok &= np.abs(det) > 1e-6 * W * scale ** 2
        Gs = np.where(ok[..., None, None], G, np.eye(3))
        theta = np.linalg.solve(Gs, np.where(ok[..., None], r, 0.0)[..., None])[..., 0]
        theta = np.where(ok[..., None], theta, np.nan)
        # the residual's energy, sum s^2 - theta . r (>= 0 in exact arithmetic)
        residual = np.maximum(sig[3] - np.sum(theta * r, axis=-1), 0.0)
    return (theta[..., 0], theta[..., 1] * amplitude, theta[..., 2] * amplitude, residual,
            amplitude, W)


def whole_period(ctx, value):
    """``value`` where the window is a whole reference period, else NaN: a fundamental
    (THD, power) over part of a period is not one (a segment shorter than a period)."""
    return np.where(ctx["n_win"] >= ctx["n_period"], value, np.nan)


def _thd(rows, ctx):
    _, a, b, residual, amp, W = fit(rows, ctx["n_win"], ctx["n_exact"])
    with np.errstate(divide="ignore", invalid="ignore"):
        v1 = np.hypot(amp + a, b)  # v_C's fundamental: the reference's plus the error's
        out = np.sqrt(residual / W) / (v1 / np.sqrt(2.0))
    return whole_period(ctx, np.where(np.isfinite(out), out, np.nan))


def _previous(rows, ctx):
    # NaN where the run is shorter than two reference periods (no whole period before)
    return np.where(ctx["n_prev"] >= ctx["n_win"], rows["err_prev"], np.nan)


def _fundamental(rows, ctx):
    # the error's fundamental over the window (the least-squares fit): v_C's phasor's
    # distance from the reference's
    _, a, b, _, _, _ = fit(rows, ctx["n_win"], ctx["n_exact"])
    return whole_period(ctx, np.hypot(a, b))


def share_error(P: np.ndarray, s: np.ndarray, present: np.ndarray) -> np.ndarray:
    """The largest |P_q / (s_q sum_k P_k) - 1| over the inverters ``present`` (axis 0:
    the inverters; ``P`` their powers, ``s`` their intended shares of the total, 0 for an
    inverter a system does not have)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        err = np.abs(P / (s * P.sum(axis=0)) - 1.0)
    return np.max(np.where(present, err, 0.0), axis=0)


def _dc(rows, ctx):
    dc, _, _, _, _, _ = fit(rows, ctx["n_win"], ctx["n_exact"])
    return whole_period(ctx, dc)


def _verdict(rows, ctx):

    return classify(ctx["status"], ctx["tracking_error"], ctx["previous_error"],
                    ctx["fundamental_error"], ctx["V_m"], dc_error=ctx["dc_error"])


def _estimated_verdict(rows, ctx):

    return predict(ctx["margin_sampled"], ctx["error_sampled"], ctx["V_m"])


def _decay_rate(rows, ctx):
    """-ln(e_last / e_prev) over one reference period, per second."""
    period = ctx["n_win"] / ctx["f_s"]
    return -np.log(ctx["tracking_error"] / ctx["previous_error"]) / period


def _rms(rows, ctx):
    return np.sqrt(rows["err_sq"] / ctx["n_win"])


# -- power quality (IEC 61000-2-2's levels) and a segment's transient ----------------------

#: IEC 61000-2-2 compatibility levels of the odd harmonics h3..h13 (fraction of V_1).
LEVELS = {3: 0.05, 5: 0.06, 7: 0.05, 9: 0.015, 11: 0.035, 13: 0.03}
#: Its level of the voltage's total harmonic distortion.
THD_LEVEL = 0.08
#: The recovery band of a load step's transient (fraction of V_m).
BAND = 0.02
#: The harmonics of v_C the loop measures, and their rows: the sums of e sin(h theta) and
#: e cos(h theta) over the tracking window, theta the reference's phase.
HARMONIC_ORDERS = tuple(LEVELS)  # 3, 5, ..., 13: odd, each 2 above the one before
HARMONIC_ROWS = tuple(f"h{h}_{part}" for h in HARMONIC_ORDERS for part in ("s", "c"))
#: The output current's sums in :func:`fit` (as :data:`ERROR_SIGNAL`), then its own
#: first-sample flag and its peak over the window.
CURRENT_SIGNAL = ("cur_i", "cur_iz1", "cur_iz2", "cur_ii", "cur_i_0")
CURRENT_ROWS = CURRENT_SIGNAL + ("cur_first", "cur_max")


def _harmonic_sums(r, ops):
    """The harmonics' sums, generated straight-line from :data:`HARMONIC_ORDERS` (odd, from
    3): the reference's phase (cos + i sin)^h by products (w2 = w1^2, w3 = w1 w2, w5 = w3
    w2, ...), then e times each, added where ``act`` (a loop over them keeps numba's lane
    loop from vectorizing)."""
    lines = ["def update(X, j, act, v, i, z1, z2, u, up):",
             "    e = v - z1",
             f"    g = X[{r['z_inv']}, j]",  # 1 / |z|: no division per sample
             "    s1 = z1 * g",  # z = |z| (sin theta, cos theta)
             "    c1 = z2 * g",
             "    c2 = c1 * c1 - s1 * s1",
             "    s2 = 2.0 * s1 * c1"]
    prev = 1
    for h in HARMONIC_ORDERS:
        lines += [f"    c{h} = c{prev} * c2 - s{prev} * s2",
                  f"    s{h} = s{prev} * c2 + c{prev} * s2"]
        prev = h
    for h in HARMONIC_ORDERS:
        for part in ("s", "c"):
            R = r[f"h{h}_{part}"]
            lines.append(f"    X[{R}, j] = where(act, X[{R}, j] + e * {part}{h}, X[{R}, j])")
    namespace = {"where": ops.where}
    exec("\n".join(lines) + "\n", namespace)
    return namespace["update"]


def harmonic_ratios(rows, ctx) -> dict[int, np.ndarray]:
    """V_h / V_1 of v_C over the tracking window for h in :data:`HARMONIC_ORDERS` (NaN
    where the window is not a whole period).  V_h = 2 |sum_w e e^{i h theta}| / W, the
    window's first sample weighted as in :func:`fit` (the error's harmonics are v_C's:
    z_1 is the fundamental alone); V_1 the fundamental of :func:`fit`.  Made once per
    ``ctx`` (a run's finish): ``iec_ratio`` and each ``h_n`` read the same."""
    if "harmonic_ratios" in ctx:
        return ctx["harmonic_ratios"]
    _, a, b, _, amp, W = fit(rows, ctx["n_win"], ctx["n_exact"])
    w = first_weight(ctx["n_win"], ctx["n_exact"]) - 1.0
    theta0 = np.arctan2(rows["fit_z1_0"], rows["fit_z2_0"])
    e0 = rows["fit_e_0"]
    out = {}
    with np.errstate(invalid="ignore", divide="ignore"):
        v1 = np.hypot(amp + a, b)
        for h in HARMONIC_ORDERS:
            S = rows[f"h{h}_s"] + w * e0 * np.sin(h * theta0)
            C = rows[f"h{h}_c"] + w * e0 * np.cos(h * theta0)
            out[h] = whole_period(ctx, 2.0 * np.hypot(S, C) / W / v1)
    ctx["harmonic_ratios"] = out
    return out


def _iec_ratio(rows, ctx):
    worst = _thd(rows, ctx) / THD_LEVEL
    for h, ratio in harmonic_ratios(rows, ctx).items():
        worst = np.maximum(worst, ratio / LEVELS[h])  # NaN stays NaN
    return worst


def _current_sums(r, ops):
    S, SZ1, SZ2, SQ, I0, FIRST, PEAK = (r[name] for name in CURRENT_ROWS)
    where, absolute = ops.where, ops.abs

    def update(X, j, act, v, i, z1, z2, u, up):
        X[S, j] = where(act, X[S, j] + i, X[S, j])
        X[SZ1, j] = where(act, X[SZ1, j] + i * z1, X[SZ1, j])
        X[SZ2, j] = where(act, X[SZ2, j] + i * z2, X[SZ2, j])
        X[SQ, j] = where(act, X[SQ, j] + i * i, X[SQ, j])
        ai = absolute(i)
        X[PEAK, j] = where(act & (ai > X[PEAK, j]), ai, X[PEAK, j])
        first = act & (X[FIRST, j] > 0.0)
        X[I0, j] = where(first, i, X[I0, j])
        X[FIRST, j] = where(act, 0.0, X[FIRST, j])

    return update


def _current_thd(rows, ctx):
    _, a, b, residual, _, W = fit(rows, ctx["n_win"], ctx["n_exact"], CURRENT_SIGNAL)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.sqrt(residual / W) / (np.hypot(a, b) / np.sqrt(2.0))
    return whole_period(ctx, np.where(np.isfinite(out), out, np.nan))


def _crest_factor(rows, ctx):
    w = first_weight(ctx["n_win"], ctx["n_exact"]) - 1.0
    i0 = rows["cur_i_0"]
    with np.errstate(divide="ignore", invalid="ignore"):
        rms = np.sqrt((rows["cur_ii"] + w * i0 * i0) / (ctx["n_win"] + w))
        out = rows["cur_max"] / rms
    return whole_period(ctx, np.where(np.isfinite(out), out, np.nan))


def _recovery_sums(r, ops):
    N, LAST = r["rec_n"], r["rec_last"]
    where = ops.where
    B2 = BAND * BAND

    def update(X, j, act, v, i, z1, z2, u, up):
        e = v - z1
        n = X[N, j] + 1.0
        out = act & (e * e > B2 * (z1 * z1 + z2 * z2))  # |e| > BAND |z|, |z| = V_m
        X[LAST, j] = where(out, n, X[LAST, j])
        X[N, j] = where(act, n, X[N, j])

    return update


def _recovery(rows, ctx):
    # the samples since the segment's start up to its last one outside the band, over f_s
    # (in the band from the next sample on); inf: outside the band at the segment's end
    done = rows["rec_last"] < rows["rec_n"]
    return np.where(done, rows["rec_last"] / ctx["f_s"], np.inf)


def _harmonic(h):
    return Metric(f"h{h}", "1", f"V_{h} / V_1 of v_C over the last reference period "
                  f"(IEC 61000-2-2's level: {LEVELS[h]:.3g}); with iec_ratio",
                  needs=("iec_ratio",), default=False,
                  result=lambda rows, ctx: harmonic_ratios(rows, ctx)[h])


#: Every metric by name, in the order results list them (:func:`register` adds one).
REGISTRY: dict[str, Metric] = {m.name: m for m in (
    Metric("tracking_error", "V", "max |v_C - v_C_ref| over the last reference period",
           rows=("err_max",), init=(0.0,), window=True, update=max_abs_error("err_max"),
           result=lambda rows, ctx: rows["err_max"]),
    Metric("previous_error", "V", "max |v_C - v_C_ref| over the reference period before the "
           "last (NaN if the run is shorter than two periods): with tracking_error, whether "
           "the error still grows", rows=("err_prev",), init=(0.0,), window="previous",
           update=max_abs_error("err_prev"), result=_previous),
    Metric("error_decay_rate", "1/s", "decay rate of the per-period error envelope, "
           "-ln(tracking_error / previous_error) / T over the last two reference periods: "
           "> 0 the error still shrinks (as exp(-rate t): converging, if slowly), about 0 "
           "it holds, < 0 it grows; NaN if shorter than two periods",
           needs=("tracking_error", "previous_error"), result=_decay_rate),
    Metric("rms_error", "V", "RMS of v_C - v_C_ref over the last reference period",
           rows=("err_sq",), init=(0.0,), window=True, update=_err_sq, result=_rms),
    Metric("thd", "1", "THD_F of v_C over the last reference period: the RMS of what a "
           "least-squares fit of DC and the fundamental leaves (harmonics, switching ripple "
           "at the samples) over the fundamental's RMS; no leakage floor whatever the "
           "window's length (DESIGN 5.3)", rows=FIT_ROWS,
           init=(0.0,) * len(FIT_SUMS) + (1.0, 0.0, 0.0, 0.0),
           window=True, update=_fit_sums, result=_thd),
    Metric("fundamental_error", "V", "|V_1 - V_m|: the distance of v_C's fundamental over "
           "the last reference period (amplitude and phase, as a phasor) from the "
           "reference's: the fundamental of the error's least-squares fit", needs=("thd",),
           result=_fundamental),
    Metric("dc_error", "V", "the DC component of v_C - v_C_ref over the last reference "
           "period (the least-squares fit's constant; not counted in thd)", needs=("thd",),
           result=_dc),
    Metric("iec_ratio", "1", "the largest of thd / 8 % and h_n / level_n (n = 3, 5, ..., 13) "
           "of v_C over the last reference period, against IEC 61000-2-2's compatibility "
           "levels (DESIGN 5.8): at most 1 meets them all (thd counts the switching ripple "
           "too: stricter than the standard's THD to the 40th); asked for, not by default",
           rows=HARMONIC_ROWS, init=(0.0,) * len(HARMONIC_ROWS), window=True,
           update=_harmonic_sums, result=_iec_ratio, needs=("thd",), default=False,
           reads=("z_inv",)),
    *(_harmonic(h) for h in HARMONIC_ORDERS),
    Metric("current_thd", "1", "THD_F of the output current i_o = i_L - C v_C' over the last "
           "reference period (the RMS of what a fit of DC and the fundamental leaves over the "
           "fundamental's RMS; of parallel inverters: the first's); asked for, not by default",
           rows=CURRENT_ROWS, init=(0.0,) * 5 + (1.0, 0.0), window=True,
           update=_current_sums, result=_current_thd, needs=("thd",), default=False),
    Metric("current_crest_factor", "1", "peak |i_o| over its RMS over the last reference "
           "period (sqrt 2 for a sine; with current_thd)", needs=("current_thd",),
           default=False, result=_crest_factor),
    Metric("peak_deviation", "1", "max |v_C - v_C_ref| / V_m since the segment's start (a "
           "scheduled run's event; a run without events: since t = 0); asked for, not by "
           "default", rows=("dev_max",), init=(0.0,), window="segment",
           update=max_abs_error("dev_max"), default=False,
           result=lambda rows, ctx: rows["dev_max"] / ctx["V_m"]),
    Metric("recovery_time", "s", f"from the segment's start until |v_C - v_C_ref| stays "
           f"within {BAND:.0%} of V_m to the segment's end (inf: outside the band at its "
           f"end); asked for, not by default", rows=("rec_n", "rec_last"), init=(0.0, 0.0),
           window="segment", update=_recovery_sums, result=_recovery, default=False),
    Metric("switchings", "1", "number of switchings of u over the run (k in [1, N))", "i8",
           rows=("n_switch",), init=(0.0,), update=_n_switch,
           result=lambda rows, ctx: rows["n_switch"].astype(np.int64)),
    Metric("switching_frequency", "Hz", "mean switching frequency, switchings / t_end",
           needs=("switchings",), result=lambda rows, ctx: ctx["switchings"] / ctx["t_end"]),
    Metric("peak_i_L", "A", "max |i_L| over the run", rows=("peak_i_L",), init=(0.0,),
           update=_peak, result=lambda rows, ctx: rows["peak_i_L"]),
    Metric("power", "W", "mean of v_C i_o over the last reference period: the real power "
           "the inverter delivers past its filter capacitor (i_o = i_L - C v_C'; of parallel "
           "inverters: the first's)",
           rows=("p_sum",), init=(0.0,), window=True, update=_power,
           result=lambda rows, ctx: whole_period(ctx, rows["p_sum"] / ctx["n_win"])),
    Metric("v_C_final", "V", "v_C at the end", result=lambda rows, ctx: ctx["v_C"]),
    Metric("i_L_final", "A", "i_L at the end", result=lambda rows, ctx: ctx["i_L"]),
    Metric("status", "1", f"run status: {Status.describe()}", "i1",
           result=lambda rows, ctx: ctx["status"]),
    Metric("predicted_margin", "1", "Theorem 1's V_m ||Gamma||_2 of the plant (under droop at "
           "its closed-form operating point, inf if none; NaN where the theorem does not "
           "apply: see theory_status); with a controller model that is not the plant, the "
           "amplitude of the input the model's law needs to hold the error on its surface "
           "(hybrid_inverter.model.theory.mismatch)", result=lambda rows, ctx: ctx["margin"]),
    Metric("predicted_offset", "V", "the amplitude of v_C - v_C_ref a controller model that "
           "is not the plant leaves in steady state, the law sliding on its surface "
           "(hybrid_inverter.model.theory.mismatch; 0 where the model is the plant)",
           result=lambda rows, ctx: ctx["offset"]),
    Metric("predicted_stable", "1", "the plant is Hurwitz and the predicted margin < 1 (with a "
           "controller model that is not the plant also: the motion on the law's surface "
           "decays, so the error settles at predicted_offset)",
           "bool", result=lambda rows, ctx: (ctx["theory_status"] == Status.OK) & (
               np.nan_to_num(ctx["margin"], nan=np.inf) < 1.0) & ctx["sliding"]),
    Metric("predicted_margin_sampled", "1", "V_m ||Gamma_d||_2 of the sampled-data regulator "
           "equations with the exact ZOH map (hybrid_inverter.model.theory.regulator_sampled): the "
           "input the sampled law must average stays in [-1, 1] only if it is < 1 (NaN "
           "where Theorem 1 does not apply; under droop at the nominal setpoints)",
           result=lambda rows, ctx: ctx["margin_sampled"]),
    Metric("estimated_error_sampled", "V", "an estimate, not a bound: the fundamental error "
           "the phasor estimate of the sampled law gives (hybrid_inverter.model.theory."
           "sampling_error, tau = (delay + 1) / f_s, plus the fundamental a clipped input "
           "loses where V_m ||Gamma_d|| > 1; measured: within 1 % at delay 0 from 1 MHz to "
           "50 kHz, 20-46 % high with a delay, several times low above the cutoff; NaN with "
           "dwell, hysteresis, droop or a controller model that is not the plant)",
           result=lambda rows, ctx: ctx["error_sampled"]),
    Metric("certified_error_sampled", "V", "a bound, proved: every trajectory's |v_C - "
           "v_C_ref| enters and stays below it, whatever the start (hybrid_inverter.model."
           "certificate: the sampled law with its delay, dwell and hysteresis, one bridge or "
           "parallel ones on one node under the centralised law, for every disturbance "
           "|Gamma z| <= V_m ||Gamma||; inf where V_m ||Gamma|| >= 1; NaN where it does not "
           "apply: a load no theorem covers, the decentralised law, lines, a controller model "
           "that is not the plant, noise, an estimator, droop, the feedforward law)",
           result=lambda rows, ctx: ctx["certified"]),
    Metric("certified_error_window", "V", "the certified bound on |v_C - v_C_ref| over the "
           "tracking window from this run's initial error (hybrid_inverter.model.certificate."
           "bound_at at the window's first sample): tracking_error can never exceed it (NaN "
           "where certified_error_sampled is, and after an event of a scheduled run)",
           result=lambda rows, ctx: ctx["certified_window"]),
    Metric("estimated_verdict", "1", "the verdict the sampled-data estimate gives "
           "(hybrid_inverter.core.verdict.predict, default thresholds): lost where V_m "
           "||Gamma_d|| > 1 (the bridge cannot give the input the reference needs) or the "
           "estimated error is above lost_above V_m; 0 converged, 1 bounded, 2 lost, -1 no "
           "estimate", "i1", result=_estimated_verdict),
    Metric("theory_status", "1", "whether Theorem 1 applies to the plant: 0 ok, 3 A not "
           "Hurwitz, 4 regulator equations singular, 5 no theorem covers the law (parallel "
           "inverters, decentralised)", "i1",
           result=lambda rows, ctx: ctx["theory_status"]),
    Metric("verdict", "1", "sampled-data verdict (hybrid_inverter.core.verdict, default "
           "thresholds): 0 converged, 1 bounded, 2 lost, -1 not computed", "i1",
           needs=("tracking_error", "previous_error", "thd"), result=_verdict),
)}

#: The metrics that read the inverter's output current instead of its i_L: ``power`` is
#: what it delivers past its own capacitor (mean v_C i_o over the last reference period;
#: v_C i_L would add the capacitor's energy change over a window that is not exactly a
#: period of the droop's frequency).
OUTPUT_METRICS = ("power", "current_thd")

#: The metrics with loop rows (what an engine can be asked to compute).
LOOP = tuple(name for name, m in REGISTRY.items() if m.update is not None)
#: What a run computes unless told otherwise.
DEFAULT = tuple(name for name in LOOP if REGISTRY[name].default)


def register(m: Metric) -> Metric:
    """Add a metric to :data:`REGISTRY` (ValueError if its name is taken).  A metric with
    loop rows can then be asked for (``simulate(p, metrics=[..., m.name])``)."""
    if m.name in REGISTRY:
        raise ValueError(f"metric {m.name!r} exists already")
    REGISTRY[m.name] = m
    return m


def loop() -> tuple[str, ...]:
    """The metrics with loop rows now registered (:data:`LOOP` plus any added since)."""
    return tuple(name for name, m in REGISTRY.items() if m.update is not None)


def optional() -> tuple[str, ...]:
    """The loop metrics now registered that a run computes only when asked for."""
    return tuple(n for n in loop() if n not in DEFAULT)


def with_needs(names) -> tuple[str, ...]:
    """``names`` (loop metrics) and the loop metrics they need, in registry order."""
    want = set(names)
    for name in names:
        want.update(n for n in REGISTRY[name].needs if REGISTRY[n].update is not None)
    return tuple(n for n in REGISTRY if n in want)


def computed(names) -> tuple[str, ...]:
    """Every metric a run of the loop metrics ``names`` has: those, and each derived one
    whose needs are among them."""
    have = set(names)
    return tuple(n for n, m in REGISTRY.items()
                 if (n in have if m.update is not None else all(x in have for x in m.needs)))


def metric(name: str) -> Metric:
    """The registry's entry (KeyError names the known metrics)."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown metric {name!r}: known are {', '.join(REGISTRY)}") from None
