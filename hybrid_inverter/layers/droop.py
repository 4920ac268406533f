"""Grid-forming droop control layered on top of the hybrid switching law (the paper's Fig. 6).

The droop law recomputes the reference's amplitude and frequency from the measured power,

    omega = omega* + k_p (P* - P),      V_m = V_m* + k_q (Q* - Q),

where omega*, V_m* are the reference parameters ``omega``, ``V_m`` (now setpoints) and
P*, Q* the parameters ``P_star``, ``Q_star``.  The switching law underneath is unchanged:
it tracks the moving reference, and its Pi uses the current omega.

Power measurement (standard single-phase practice, all of it at the inverter's output):

* The inverter's own v_C and load current i_o = v_C / R are sampled at f_s, like the
  switching law, and averaged over each droop period of M = f_s / f_droop samples (a
  boxcar decimation filter: it removes the switching ripple before the slower stages).
* Each averaged channel goes through a SOGI quadrature-signal generator tuned to the
  current reference frequency, run at the droop rate and discretized as an observer of a
  sinusoid: ``x <- Rot(omega M dt) (x + [l, 0] (y - x_1))`` with ``l = k_sogi omega* M dt``.
  It rotates at the current omega (its gain uses omega*); its error dynamics are the
  continuous SOGI's, s^2 + k_sogi omega s + omega^2
  (k_sogi = sqrt 2: damping 0.707, settled in about 20 ms at 60 Hz), and a sinusoid at the
  reference frequency is a fixed point, so in steady state the quadrature is exact.  The
  boxcar's gain G = sin(M omega dt / 2) / (M sin(omega dt / 2)) is divided out (its phase
  lag is common to both channels and cancels in the powers).  The alpha-beta signals are
  v_alpha = x_1 and v_beta = -x_2 (x_2 leads by 90 degrees).
* Powers in the alpha-beta convention, P = v_a i_a + v_b i_b and Q = v_b i_a - v_a i_b.  A
  sinusoid V sin(theta) with current I sin(theta - psi) gives P = V I cos(psi),
  Q = V I sin(psi): a resistive load draws P = V_m^2 / R, the paper's P* = V_m*^2 / R.
* A first-order low-pass of cutoff ``f_lpf`` (default 10 Hz, well below 2 omega; the
  alpha-beta powers of sinusoids carry no 2 omega ripple, the filter sets the droop's
  dynamics), discretized exactly at the droop rate.
* Then the droop law, and the reference moves to the new omega and V_m.  All of this runs
  at the samples k = M, 2M, ... (default f_droop = 10 kHz, M = 100); in between, the
  oscillator rotates at a fixed omega.  At a setpoint event (:mod:`hybrid_inverter.sim.scenario`)
  the law is evaluated once more with the filtered powers, so new setpoints act at once.

Because the load is a resistor, i_o = v_C / R exactly and every stage before the product
is linear, so the current channel's SOGI state equals the voltage channel's divided by R;
the kernels use that identity (the general two-channel measurement is
:func:`measure_power`, and tests check the kernels against it).  A consequence worth
knowing: with a purely resistive load the measured Q is zero at every instant (to
rounding), so k_q only acts through Q*.

The reference keeps a continuous phase: omega changes the oscillator's rotation, V_m
rescales its state.  The droop law is outside Theorem 1: if it commands V_m <= 0,
omega <= 0 or |omega - omega*| > 0.1 f_droop (no sinusoid to track, or the rotations'
series beyond their rounding-level range), the system stops there with status ``droop out
of range``.  With k_p = k_q = 0 a droop run is the plain run (bit for bit with the numba
engine; with xla to a few ulps, where XLA fuses multiply-adds differently).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np

from ..core.layer import Layer, chain
from ..core.metrics import Metric, share_error
from ..core.step import END, K_WIN, N_STOP, inverse_amplitude, make_output_current
from ..core.verdict import kept_tracking
from ..model import circuits
from ..model.circuits import plant_margin
from ..model.params import PER_INVERTER_DROOP, ParameterError, Params
from ..util.status import Status

__all__ = [
    "DELTA_MAX",
    "K_ROWS",
    "X_ROWS",
    "METRICS",
    "METRIC_NAMES",
    "SETTLED_RELATIVE",
    "k_values",
    "x_values",
    "make_control",
    "make_accumulate",
    "make_reevaluate",
    "finish",
    "delta_rotation",
    "rotate_by",
    "rotation_at",
    "boxcar_gain",
    "observe",
    "powers",
    "measure_power",
    "operating_point",
    "settling_time",
]

#: Largest |omega - omega*| M dt the droop accepts (rotation series exact to rounding).
DELTA_MAX = 0.1
#: "droop settled": omega and the commanded V_m vary by less than this fraction of their
#: setpoints over the tracking window (the last reference period): 0.06 Hz at 60 Hz.  The
#: switched plant's residual tracking error makes the measured P ripple a little, so
#: omega ripples by k_p times that: a tolerance much tighter would call ripple unsettled.
SETTLED_RELATIVE = 1e-3

#: Per-system outputs a droop run adds to the registry's (made by :func:`finish` and
#: :func:`droop_metrics` from the layer's rows): name, units, description.
METRICS: dict[str, Metric] = {m.name: m for m in (
    Metric("omega_final", "rad/s", "droop's omega at the end"),
    Metric("V_m_final", "V", "droop's V_m at the end"),
    Metric("P_final", "W", "filtered real power at the end"),
    Metric("Q_final", "VAR", "filtered reactive power at the end"),
    Metric("omega_spread", "rad/s", "max - min of omega over the last reference period"),
    Metric("V_m_spread", "V", "max - min of V_m over the last reference period"),
    Metric("omega_ss", "rad/s", "closed-form settled omega (resistive load)"),
    Metric("V_m_ss", "V", "closed-form settled V_m (resistive load)"),
    Metric("P_ss", "W", "closed-form settled real power (resistive load)"),
    Metric("droop_settled", "1", "status ok, the run kept tracking (verdict converged or "
           "bounded) and omega, V_m spreads over the last period below 1e-3 of their "
           "setpoints", "bool"),
    Metric("t_fault", "s", "when the droop went out of range (NaN: never)"),
)}
METRIC_NAMES = tuple(METRICS)

#: The layer's coefficient rows (see :mod:`hybrid_inverter.core.step`): the rotation and h2 at
#: omega*, the setpoints and gains, 1 / R (the load current i_o = v_C / R), the SOGI's
#: rotation by omega* M dt and gain k_sogi omega* M dt, the low-pass step
#: 1 - exp(-2 pi f_lpf M dt), dt, M (samples per update) and 1 / M.
K_ROWS = ("cos0", "sin0", "h2_0", "omega_star", "V_star", "P_star", "Q_star", "k_p", "k_q",
          "inv_R", "cosM0", "sinM0", "lM", "a_lpf", "dt", "M", "inv_M")
#: The layer's state rows: the sum of v_C since the last update (the boxcar), the SOGI of
#: the averaged v_C (in-phase xv1 = v_alpha and leading quadrature xv2 = -v_beta), the
#: filtered powers, the current omega and V_m, and their extremes over the tracking window.
X_ROWS = ("acc", "xv1", "xv2", "P_f", "Q_f", "omega", "V_m", "omega_min", "omega_max",
          "V_min", "V_max")
#: Those kept over the tracking window (each parallel inverter's with its suffix).
WINDOW_ROWS = {"omega_min": np.inf, "omega_max": -np.inf, "V_min": np.inf, "V_max": -np.inf}

# -- parallel inverters: each its own droop layer (hybrid_inverter.layers.parallel) ---------------
#: The coefficient rows each parallel inverter has its own of (suffix ``.q`` after the
#: first): its law's h2 at omega*, its setpoints and gains, its share of 1 / R (its initial
#: current).  The rest (omega*, V_m*, the filters, the rate) are every inverter's.
OWN_K = ("h2_0", "P_star", "Q_star", "k_p", "k_q", "inv_R")
#: With parallel inverters the current channel is measured, not v_C / R: each inverter's
#: output current (:func:`hybrid_inverter.core.step.make_output_current`) has its boxcar sum
#: and SOGI, as its v_C has.
CURRENT_X = ("acc_i", "xi1", "xi2")
#: Each inverter after the first has its own reference oscillator (its own omega, V_m).
REFERENCE_X = ("z1", "z2", "cos", "sin")


def k_rows(layout) -> tuple[str, ...]:
    """The droop's coefficient rows of ``layout`` (each parallel inverter's :data:`OWN_K`)."""
    return K_ROWS + tuple(f"{r}{sfx}" for sfx in layout.suffixes for r in OWN_K)


def _own_x(layout) -> tuple[str, ...]:
    return X_ROWS + (CURRENT_X if layout.parallel else ())


def x_rows(layout) -> tuple[str, ...]:
    """The droop's state rows of ``layout``: every inverter's layer and, after the first,
    its reference oscillator."""
    own = _own_x(layout)
    return own + tuple(f"{r}{sfx}" for sfx in layout.suffixes for r in own + REFERENCE_X)


def views(layout, sfx: str = "") -> tuple[dict[str, int], dict[str, int]]:
    """Inverter ``sfx``'s droop rows under their plain names (``k``, ``x``): its own rows,
    the shared ones, its reference (``z1`` .. ``sin``) and its law's ``h2``."""
    k = {n: layout.k[f"{n}{sfx}" if n in OWN_K else n] for n in K_ROWS}
    x = {n: layout.x[f"{n}{sfx}"] for n in _own_x(layout) + REFERENCE_X + ("h2",)}
    if not sfx and "z_inv" in layout.x:  # the first's reference is the core's: its 1 / |z|
        x["z_inv"] = layout.x["z_inv"]
    return k, x


# -- the formulas, written once: plain arithmetic, for JAX arrays and the numba kernel ------

# series coefficients as products (a multiply is cheaper than a divide, and at 0 still exact)
_C2, _C4, _C6, _C8 = 0.5, 1.0 / 12.0, 1.0 / 30.0, 1.0 / 56.0
_S3, _S5, _S7, _S9 = 1.0 / 6.0, 1.0 / 20.0, 1.0 / 42.0, 1.0 / 72.0
_S11 = 1.0 / 110.0


def delta_rotation(d):
    """cos d, sin d by their series, exact to rounding for |d| <= DELTA_MAX (and 1, 0 at 0)."""
    d2 = d * d
    cd = 1.0 - d2 * _C2 * (1.0 - d2 * _C4 * (1.0 - d2 * _C6 * (1.0 - d2 * _C8)))
    sd = d * (1.0 - d2 * _S3 * (1.0 - d2 * _S5 * (1.0 - d2 * _S7 * (1.0 - d2 * _S9))))
    return cd, sd


def observe(x1, x2, y, l, c, s):
    """One update of the SOGI observer: correct with the innovation, then rotate."""
    x1 = x1 + l * (y - x1)
    return c * x1 + s * x2, c * x2 - s * x1


def powers(xv1, xv2, xi1, xi2):
    """alpha-beta powers from SOGI states (v_alpha = x1, v_beta = -x2): (P, Q)."""
    return xv1 * xi1 + xv2 * xi2, xv1 * xi2 - xv2 * xi1


def law(omega_star, V_star, P_star, Q_star, k_p, k_q, P_f, Q_f):
    """The droop law: (omega, V_m) from the filtered powers."""
    return omega_star + k_p * (P_star - P_f), V_star + k_q * (Q_star - Q_f)


def rotate_by(c0, s0, d):
    """cos, sin of (a + d) from cos a, sin a and the series of a small d."""
    cd, sd = delta_rotation(d)
    return c0 * cd - s0 * sd, s0 * cd + c0 * sd


def sinc_series(x):
    """sin(x) / x, exact to rounding for |x| <= 0.25."""
    x2 = x * x
    return 1.0 - x2 * _S3 * (1.0 - x2 * _S5 * (1.0 - x2 * _S7 * (1.0 - x2 * _S9 * (
        1.0 - x2 * _S11))))


def boxcar_gain(delta, M):
    """Gain of the mean of M samples of a sinusoid advancing by delta per sample."""
    return sinc_series(0.5 * M * delta) / sinc_series(0.5 * delta)


def rotation_at(omega, omega_star, cos0, sin0, h2_0, dt):
    """Per-sample rotation (cos, sin of omega dt) and h2 at ``omega``, from omega*'s."""
    d = (omega - omega_star) * dt
    c, s = rotate_by(cos0, sin0, d)
    return c, s, h2_0 * (omega / omega_star)


# -- the layer in the scalar row form of hybrid_inverter.core.step --------------------------------

def make_accumulate(x: dict[str, int], ops):
    """v_C at sample k joins the current droop period's sum (the boxcar)."""
    ACC = x["acc"]
    where = ops.where

    def accumulate(X, j, act, v):
        X[ACC, j] = where(act, X[ACC, j] + v, X[ACC, j])

    return accumulate


def _make_apply_law(k: dict[str, int], x: dict[str, int], ops, window: bool):
    """Evaluate the law with filtered powers (P_f, Q_f) where ``go``; stop where out of range."""
    where, absolute, not_ = ops.where, ops.abs, ops.not_
    minimum, maximum = ops.minimum, ops.maximum
    W, V_S, P_S, Q_S, KP, KQ = (k[n] for n in ("omega_star", "V_star", "P_star", "Q_star",
                                               "k_p", "k_q"))
    COS0, SIN0, H2_0, DT, M = (k[n] for n in ("cos0", "sin0", "h2_0", "dt", "M"))
    Z1, Z2, COS, SIN, H2 = (x[n] for n in ("z1", "z2", "cos", "sin", "h2"))
    ZI = x.get("z_inv")
    PF, QF, OM, VM = (x[n] for n in ("P_f", "Q_f", "omega", "V_m"))
    WMIN, WMAX, VMIN, VMAX = (x[n] for n in ("omega_min", "omega_max", "V_min", "V_max"))

    def apply_law(K, X, E, j, kk, live, P_f, Q_f):
        om, V = law(K[W, j], K[V_S, j], K[P_S, j], K[Q_S, j], K[KP, j], K[KQ, j], P_f, Q_f)
        cw, sw, h2 = rotation_at(om, K[W, j], K[COS0, j], K[SIN0, j], K[H2_0, j], K[DT, j])
        dM = (om - K[W, j]) * K[DT, j] * K[M, j]
        ok = (V > 0.0) & (om > 0.0) & (absolute(dM) <= DELTA_MAX)
        go = live & ok
        stop = live & not_(ok)
        E[END, j] = where(stop, kk, E[END, j])
        E[N_STOP, j] = where(stop, kk, E[N_STOP, j])
        ratio = where(go, V / X[VM, j], 1.0)
        X[Z1, j] = X[Z1, j] * ratio
        X[Z2, j] = X[Z2, j] * ratio
        if ZI is not None:  # the reference's 1 / |z|: once a period, not per sample
            X[ZI, j] = where(go, 1.0 / V, X[ZI, j])
        X[COS, j] = where(go, cw, X[COS, j])
        X[SIN, j] = where(go, sw, X[SIN, j])
        X[H2, j] = where(go, h2, X[H2, j])
        X[PF, j] = where(go, P_f, X[PF, j])
        X[QF, j] = where(go, Q_f, X[QF, j])
        X[OM, j] = where(go, om, X[OM, j])
        X[VM, j] = where(go, V, X[VM, j])
        if window:
            w = go & (kk >= E[K_WIN, j])
            X[WMIN, j] = where(w, minimum(X[WMIN, j], om), X[WMIN, j])
            X[WMAX, j] = where(w, maximum(X[WMAX, j], om), X[WMAX, j])
            X[VMIN, j] = where(w, minimum(X[VMIN, j], V), X[VMIN, j])
            X[VMAX, j] = where(w, maximum(X[VMAX, j], V), X[VMAX, j])

    return apply_law


def make_control(layout, ops, window: bool):
    """The droop update of column j at sample kk = M, 2M, ... (the engine calls it there).

    It feeds the mean of v_C over samples kk - M .. kk - 1 to the SOGI, divides the powers
    by the boxcar's gain squared, filters them, evaluates the law and moves the reference,
    all before the decision at kk.  With parallel inverters, each inverter's own layer in
    turn (its v_C and its measured output current).
    """
    channel = layout.parallel
    return chain([_make_control(*views(layout, sfx), ops, window, channel)
                  for sfx in layout.all_suffixes], "K, X, E, j, kk")


def _make_control(k: dict[str, int], x: dict[str, int], ops, window: bool, channel: bool):
    """One inverter's droop update (:func:`make_control`); ``channel``: its current is
    measured (rows :data:`CURRENT_X`), else it is v_C / R (one inverter on the R load)."""
    where = ops.where
    apply_law = _make_apply_law(k, x, ops, window)
    W, DT, M, CM0, SM0, INVM, LM, INVR, A = (k[n] for n in (
        "omega_star", "dt", "M", "cosM0", "sinM0", "inv_M", "lM", "inv_R", "a_lpf"))
    OM, XV1, XV2, ACC, PF, QF = (x[n] for n in ("omega", "xv1", "xv2", "acc", "P_f", "Q_f"))
    AI, XI1, XI2 = (x[n] for n in CURRENT_X) if channel else (-1, -1, -1)

    def control(K, X, E, j, kk):
        live = (kk < E[END, j]) & (kk > 0)
        w_old = X[OM, j]
        d = (w_old - K[W, j]) * K[DT, j]  # the period's omega
        cM, sM = rotate_by(K[CM0, j], K[SM0, j], d * K[M, j])
        x1, x2 = observe(X[XV1, j], X[XV2, j], X[ACC, j] * K[INVM, j], K[LM, j], cM, sM)
        if channel:
            y1, y2 = observe(X[XI1, j], X[XI2, j], X[AI, j] * K[INVM, j], K[LM, j], cM, sM)
            X[XI1, j] = where(live, y1, X[XI1, j])
            X[XI2, j] = where(live, y2, X[XI2, j])
            X[AI, j] = where(live, 0.0, X[AI, j])
        else:
            y1 = x1 * K[INVR, j]
            y2 = x2 * K[INVR, j]
        G = boxcar_gain(w_old * K[DT, j], K[M, j])
        g2 = 1.0 / (G * G)
        P, Q = powers(x1, x2, y1, y2)
        P_f = X[PF, j] + K[A, j] * (P * g2 - X[PF, j])
        Q_f = X[QF, j] + K[A, j] * (Q * g2 - X[QF, j])
        # the measurement moves on in every live system, the reference only where the
        # law's output is in range; out of range: the system stops here
        X[XV1, j] = where(live, x1, X[XV1, j])
        X[XV2, j] = where(live, x2, X[XV2, j])
        X[ACC, j] = where(live, 0.0, X[ACC, j])
        apply_law(K, X, E, j, kk, live, P_f, Q_f)

    return control


def make_reevaluate(layout, ops):
    """The law once more at an event, with the filtered powers (new setpoints act at once;
    every parallel inverter's)."""
    laws = []
    for sfx in ("",) + layout.suffixes:
        k, x = views(layout, sfx)
        laws.append((_make_apply_law(k, x, ops, True), x["P_f"], x["Q_f"]))

    def reevaluate(K, X, E, j, kk):
        for apply_law, PF, QF in laws:
            apply_law(K, X, E, j, kk, kk < E[END, j], X[PF, j], X[QF, j])

    return reevaluate


# -- coefficients, initial state and results ------------------------------------------------

def k_values(p: Params, cos0, sin0, h2_0) -> dict[str, np.ndarray]:
    """The layer's coefficient rows for flat parameters ``p`` (the R load)."""
    dr = p.droop
    f_s = np.asarray(p.run.f_s)
    dt = 1.0 / f_s
    M = np.rint(f_s / np.asarray(dr.f_droop))
    omega = np.asarray(p.reference.omega)
    return {
        "cos0": cos0, "sin0": sin0, "h2_0": h2_0, "omega_star": omega,
        "V_star": np.asarray(p.reference.V_m), "P_star": np.asarray(dr.P_star),
        "Q_star": np.asarray(dr.Q_star), "k_p": np.asarray(dr.k_p),
        "k_q": np.asarray(dr.k_q), "inv_R": 1.0 / np.asarray(p.plant.R),
        "cosM0": np.cos(omega * M * dt), "sinM0": np.sin(omega * M * dt),
        "lM": np.asarray(dr.k_sogi) * omega * M * dt,
        "a_lpf": -np.expm1(-2.0 * math.pi * np.asarray(dr.f_lpf) * M * dt),
        "dt": dt, "M": M, "inv_M": 1.0 / M,
    }


def x_values(K: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Initial rows: the measurement settled on the reference, the reference at the law's output.

    The SOGI starts on its fixed point for the reference (the phasor of V_m(0) sin(theta)
    times the boxcar's gain, lagging by its (M - 1) / 2 samples) and the filtered powers at
    its powers, as if the inverter had been tracking the reference, so the law's first
    output is V_m(0) = V_m* + k_q Q*, omega(0) = omega* + k_p (P* - V_m(0)^2 / R).  Also
    sets ``z1``, ``z2``, ``cos``, ``sin``, ``h2`` (the caller's decision follows them).
    """
    zero = np.zeros_like(K["V_star"])
    V0 = K["V_star"] + K["k_q"] * (K["Q_star"] - zero)
    P0, Q0 = powers(zero, V0, zero * K["inv_R"], V0 * K["inv_R"])
    omega0, _ = law(K["omega_star"], K["V_star"], K["P_star"], K["Q_star"], K["k_p"],
                    K["k_q"], P0, Q0)
    cos, sin, h2 = rotation_at(omega0, K["omega_star"], K["cos0"], K["sin0"], K["h2_0"],
                               K["dt"])
    G = boxcar_gain(omega0 * K["dt"], K["M"])
    lag = 0.5 * (K["M"] - 1.0) * omega0 * K["dt"]  # the boxcar's mean lags by this phase
    return {"z1": zero, "z2": V0, "cos": cos, "sin": sin, "h2": h2, "acc": zero,
            "xv1": V0 * G * np.sin(lag), "xv2": V0 * G * np.cos(lag), "P_f": P0, "Q_f": Q0,
            "omega": omega0, "V_m": V0,
            **{r: np.full_like(zero, v) for r, v in WINDOW_ROWS.items()}}


def k_values_parallel(p: Params, counts: np.ndarray, layout, h2_0: np.ndarray
                      ) -> dict[str, np.ndarray]:
    """Every parallel inverter's :data:`OWN_K` (``h2_0`` ``(n, N)``: each law's h2 at
    omega*; ``counts`` inverters per system): its own droop settings and its share of
    1 / R, the first's too (they replace :func:`k_values`' there)."""
    N = layout.inverters
    s = circuits.shares(p, counts, N)
    own = {name: circuits.values(p, name, N) for name in PER_INVERTER_DROOP}
    out = {}
    for q, sfx in enumerate(("",) + layout.suffixes):
        there = counts > q  # an inverter a system does not have: its law idles at omega*
        out[f"h2_0{sfx}"] = h2_0[:, q]
        out[f"inv_R{sfx}"] = s[:, q] / np.asarray(p.plant.R)
        out.update({f"{name}{sfx}": np.where(there, v[:, q], 0.0) for name, v in own.items()})
    return out


def x_values_all(K: dict[str, np.ndarray], layout) -> dict[str, np.ndarray]:
    """:func:`x_values` of every inverter of ``layout`` (rows by name, with suffixes): with
    parallel inverters the current channel starts on the inverter's share of the load's
    current (the SOGI of v_C times its share of 1 / R)."""
    out = {}
    for sfx in ("",) + layout.suffixes:
        own = x_values({n: K[f"{n}{sfx}" if n in OWN_K else n] for n in K_ROWS})
        if layout.parallel:
            inv_R = K[f"inv_R{sfx}"]
            own.update(acc_i=np.zeros_like(inv_R), xi1=own["xv1"] * inv_R,
                       xi2=own["xv2"] * inv_R)
        out.update({f"{n}{sfx}": v for n, v in own.items()})
    if "z_inv" in layout.x:  # the first's reference starts at V_m(0) (< 0: stopped at once)
        out["z_inv"] = inverse_amplitude(out["V_m"])
    return out


def in_range_all(K: dict[str, np.ndarray], X: dict[str, np.ndarray], layout) -> np.ndarray:
    """Whether every inverter's law output (rows ``omega``, ``V_m``) is in range."""
    ok = np.ones(np.shape(K["omega_star"]), bool)
    for sfx in ("",) + layout.suffixes:
        ok &= in_range(K, X[f"omega{sfx}"], X[f"V_m{sfx}"])
    return ok


def in_range(K: dict[str, np.ndarray], omega, V) -> np.ndarray:
    """Whether the law's output is inside the droop's range."""
    d = (omega - K["omega_star"]) * K["dt"] * K["M"]
    return (V > 0.0) & (omega > 0.0) & (np.abs(d) <= DELTA_MAX)


def finish(X: dict[str, np.ndarray], n_stop, n_end, dt) -> dict[str, np.ndarray]:
    """The droop's raw outputs from the final rows; ``fault`` marks systems it stopped."""
    some = X["omega_max"] >= X["omega_min"]
    fault = n_stop < n_end
    return {
        "omega_final": X["omega"], "V_m_final": X["V_m"], "P_final": X["P_f"],
        "Q_final": X["Q_f"],
        "omega_spread": np.where(some, X["omega_max"] - X["omega_min"], np.nan),
        "V_m_spread": np.where(some, X["V_max"] - X["V_min"], np.nan),
        "t_fault": np.where(fault, n_stop * dt, np.nan),
        "fault": fault,
    }


def operating_point(params: Params) -> dict[str, np.ndarray]:
    """The settled operating point of droop over a resistive load, in closed form.

    A resistive load draws no reactive power (Q = 0) and P = V_m^2 / R at amplitude V_m,
    so the droop equations give V_m = V_m* + k_q Q*, P = V_m^2 / R and
    omega = omega* + k_p (P* - P) (NaN where there is none in the droop's range: V_m <= 0,
    omega <= 0 or |omega - omega*| > 0.1 f_droop).
    Values are those of ``params`` (after the last event, for a scheduled run).
    """
    p = params.broadcast()
    dr = p.droop
    V = np.asarray(p.reference.V_m) + np.asarray(dr.k_q) * np.asarray(dr.Q_star)
    P = V ** 2 / np.asarray(p.plant.R)
    omega_star = np.asarray(p.reference.omega)
    omega = omega_star + np.asarray(dr.k_p) * (np.asarray(dr.P_star) - P)
    M = np.rint(np.asarray(p.run.f_s) / np.asarray(dr.f_droop))
    with np.errstate(invalid="ignore"):
        ok = (V > 0) & (omega > 0) & (np.abs(omega - omega_star) * M / np.asarray(p.run.f_s)
                                      <= DELTA_MAX)
    nan = np.nan
    return {"V_m_ss": np.where(ok, V, nan), "P_ss": np.where(ok, P, nan),
            "omega_ss": np.where(ok, omega, nan)}


#: Each parallel inverter's droop outputs after the first's (names with the suffix ``.q``).
PER_INVERTER_RESULTS = ("omega_final", "V_m_final", "P_final", "Q_final", "omega_spread",
                        "V_m_spread", "V_m_ss", "P_ss")
#: The parallel inverters' delivered powers against the droop's closed form.
SHARING_ERROR = Metric(
    "droop_sharing_error", "1", "the largest |f_q / f_ss,q - 1| of the parallel inverters' "
    "shares f_q = P_q / sum_k P_k of the delivered power (power, power.q) against those of "
    "the droop's closed-form operating point (P_ss, P_ss.q)")


def result_metrics(n_inverters: int) -> list[Metric]:
    """The droop outputs parallel inverters add (a store's variables): each inverter's
    :data:`PER_INVERTER_RESULTS` after the first's, and :data:`SHARING_ERROR`."""
    out = []
    for q in range(1, n_inverters):
        for name in PER_INVERTER_RESULTS:
            m = METRICS[name]
            out.append(Metric(f"{name}.{q}", m.units, f"{m.description.split(' (')[0]}, of "
                              f"inverter {q + 1}", m.dtype))
    return out + [SHARING_ERROR]


def finish_parallel(X: dict[str, np.ndarray], layout, counts: np.ndarray, n_stop, n_end,
                    dt) -> dict[str, np.ndarray]:
    """:func:`finish` of every parallel inverter after the first (suffix ``.q``; NaN where
    a system has fewer inverters)."""
    out = {}
    for q, sfx in enumerate(layout.suffixes, start=1):
        raw = finish({n: X[f"{n}{sfx}"] for n in X_ROWS}, n_stop, n_end, dt)
        out.update({f"{n}{sfx}": np.where(counts > q, raw[n], np.nan)
                    for n in PER_INVERTER_RESULTS if n in raw})
    return out


def operating_point_parallel(params: Params, counts: np.ndarray, width: int
                             ) -> dict[str, np.ndarray]:
    """The settled operating point of parallel inverters' droop on a resistive load, in
    closed form (flat ``params``; ``counts`` inverters per system; ``width`` columns).

    In steady state every inverter runs at one frequency omega and (R load, Q_q = 0) at
    its amplitude V_q = V_m* + k_q,q Q*_q; the load takes P = V^2 / R at the shares'
    mean amplitude V = sum_q s_q V_q (V_q itself where they are equal).  Each droop law
    omega = omega* + k_p,q (P*_q - P_q) with sum_q P_q = P gives

        omega - omega* = (sum_q P*_q - P) / sum_q (1 / k_p,q),
        P_q = P*_q - (omega - omega*) / k_p,q.

    An inverter with k_p = 0 holds omega = omega*: the others deliver their P*_q and it
    the rest (NaN where two or more have k_p = 0: their split is not the droop's).  Exact
    on one node (the load's power is the inverters'); with lines the lines' drop and
    losses are left out.  Returns ``omega_ss``, ``V_m_ss``, ``P_ss`` (the first's) and
    ``V_m_ss.q``, ``P_ss.q`` (NaN beyond a system's inverters or out of the droop's range).
    """
    p = params
    there = np.arange(width) < counts[:, None]
    s = circuits.shares(p, counts, width)
    k_p, k_q, P_s, Q_s = (np.where(there, circuits.values(p, n, width), 0.0)
                          for n in ("k_p", "k_q", "P_star", "Q_star"))
    V_star = np.asarray(p.reference.V_m)[:, None]
    V = V_star + k_q * Q_s
    P = np.sum(s * V, axis=-1) ** 2 / np.asarray(p.plant.R)
    omega_star = np.asarray(p.reference.omega)
    zero = there & (k_p == 0)
    n_zero = zero.sum(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(there & ~zero, 1.0 / k_p, 0.0)
        d = np.where(n_zero > 0, 0.0, (P_s.sum(axis=-1) - P) / inv.sum(axis=-1))
        P_q = np.where(zero, ((P - np.sum(np.where(zero, 0.0, P_s), axis=-1))
                              / np.maximum(n_zero, 1))[:, None], P_s - d[:, None] * inv)
        P_q = np.where(zero & (n_zero[:, None] > 1), np.nan, P_q)
        omega = omega_star + d
        M = np.rint(np.asarray(p.run.f_s) / np.asarray(p.droop.f_droop))
        ok = ((np.all(V > 0, axis=-1, where=there) & (omega > 0))
              & (np.abs(d) * M / np.asarray(p.run.f_s) <= DELTA_MAX))
    ok_q = ok[:, None] & there
    out = {"omega_ss": np.where(ok, omega, np.nan)}
    for q in range(width):
        sfx = f".{q}" if q else ""
        out[f"V_m_ss{sfx}"] = np.where(ok_q[:, q], V[:, q], np.nan)
        out[f"P_ss{sfx}"] = np.where(ok_q[:, q], P_q[:, q], np.nan)
    return out


def droop_metrics(extra: dict[str, np.ndarray], status, params: Params, layout=None,
                  counts: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The droop outputs of a run, its closed-form operating point and ``droop_settled``
    (with parallel inverters, ``layout`` and ``counts``: every inverter's, settled when
    each one's is)."""
    shape = params.shape
    out = {k: np.asarray(v).reshape(shape) for k, v in extra.items()}
    each = layout is not None and layout.parallel
    point = (operating_point_parallel(params.flat(), counts, layout.inverters) if each
             else operating_point(params))
    out.update({k: v.reshape(shape) for k, v in point.items()})
    ref = params.broadcast().reference
    tol_w = SETTLED_RELATIVE * np.asarray(ref.omega)
    tol_v = SETTLED_RELATIVE * np.asarray(ref.V_m)
    settled = np.asarray(status).reshape(shape) == Status.OK
    suffixes = ("",) + (layout.suffixes if each else ())
    with np.errstate(invalid="ignore"):
        for q, sfx in enumerate(suffixes):
            absent = counts.reshape(shape) <= q if each else False
            settled &= absent | ((out[f"omega_spread{sfx}"] <= tol_w)
                                 & (out[f"V_m_spread{sfx}"] <= tol_v))
    out["droop_settled"] = settled
    return out


def sharing_error(metrics: dict[str, np.ndarray], counts: np.ndarray, width: int
                  ) -> np.ndarray:
    """:data:`SHARING_ERROR` from a run's flat ``power``, ``power.q``, ``P_ss``, ``P_ss.q``:
    the largest |f_q / f_ss,q - 1| of the inverters' shares f_q = P_q / sum_k P_k against
    the closed form's (NaN where any inverter's closed form or power is NaN)."""
    sfx = [f".{q}" if q else "" for q in range(width)]
    there = np.arange(width)[:, None] < counts[None, :]
    P = np.where(there, np.stack([metrics["power" + s] for s in sfx]), 0.0)
    P_ss = np.where(there, np.stack([metrics["P_ss" + s] for s in sfx]), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        shares = P_ss / P_ss.sum(axis=0)
    return share_error(P, shares, there)


def settling_time(t, x, target, *, after: float = 0.0, band: float | None = None,
                  fraction: float = 0.02) -> float:
    """The last time after ``after`` at which |x - target| was outside the band (s).

    The band is ``band`` if given, else ``fraction`` of the largest |x - target| after
    ``after`` (a 2 % settling time). NaN if x never leaves the band; inf if it is outside
    at the end.
    """
    t = np.asarray(t)
    dev = np.abs(np.asarray(x) - target)
    sel = t >= after
    t, dev = t[sel], dev[sel]
    if dev.size == 0:
        return float("nan")
    tol = band if band is not None else fraction * float(np.max(dev))
    outside = np.nonzero(dev > tol)[0]
    if outside.size == 0:
        return float("nan")
    if outside[-1] == dev.size - 1:
        return float("inf")
    return float(t[outside[-1] + 1])


# -- the general two-channel measurement (what the kernels implement for i_o = v_C / R) ------

@cache
def _measure_jit():
    import jax

    return jax.jit(_measure, static_argnames=("M",))


def _measure(v, i, omega, dt, lM, a, M, init):
    import jax.numpy as jnp
    from jax import lax

    cM, sM = jnp.cos(omega * M * dt), jnp.sin(omega * M * dt)
    G = boxcar_gain(omega * dt, float(M))
    n = v.shape[0] // M
    vm = v[:n * M].reshape(n, M).mean(axis=1)  # the boxcar: means over each droop period
    im = i[:n * M].reshape(n, M).mean(axis=1)

    def body(carry, xs):
        xv1, xv2, xi1, xi2, P_f, Q_f = carry
        vk, ik = xs
        xv1, xv2 = observe(xv1, xv2, vk, lM, cM, sM)
        xi1, xi2 = observe(xi1, xi2, ik, lM, cM, sM)
        P, Q = powers(xv1, xv2, xi1, xi2)
        g2 = 1.0 / (G * G)
        P, Q = P * g2, Q * g2
        P_f, Q_f = P_f + a * (P - P_f), Q_f + a * (Q - Q_f)
        return (xv1, xv2, xi1, xi2, P_f, Q_f), (P, Q, P_f, Q_f)

    _, out = lax.scan(body, tuple(init), (vm, im))
    return out


def measure_power(v, i, *, omega: float, f_s: float = 1e6, k_sogi: float = math.sqrt(2.0),
                  f_lpf: float = 10.0, f_droop: float = 1e4, init=None
                  ) -> dict[str, np.ndarray]:
    """The power measurement on sampled voltage and current, both channels explicitly.

    Boxcar means over each droop period, a SOGI per channel at the droop rate, alpha-beta
    powers divided by the boxcar's gain squared, and the low-pass.

    Args:
        v, i: samples at f_s (1-D arrays of equal length), v_k and i_k at t = k / f_s.
        omega: the SOGIs' frequency (rad/s).
        init: the filters' state at t = 0, ``(xv1, xv2, xi1, xi2, P_f, Q_f)``; zeros if None.

    Returns:
        ``t``: the droop updates (s, at k = M, 2M, ...), ``P``, ``Q``: the powers of the
        SOGI states there, ``P_f``, ``Q_f``: the low-passed powers.
    """
    import jax.numpy as jnp

    v = jnp.asarray(np.asarray(v, np.float64))
    i = jnp.asarray(np.asarray(i, np.float64))
    dt = 1.0 / f_s
    M = int(round(f_s / f_droop))
    a = -math.expm1(-2.0 * math.pi * f_lpf * M * dt)
    init = tuple(jnp.float64(x) for x in (init if init is not None else (0.0,) * 6))
    P, Q, P_f, Q_f = _measure_jit()(v, i, jnp.float64(omega), jnp.float64(dt),
                              jnp.float64(k_sogi * omega * M * dt), jnp.float64(a), M, init)
    t = np.arange(1, np.shape(P)[0] + 1) * M * dt
    return {"t": t, "P": np.asarray(P), "Q": np.asarray(Q), "P_f": np.asarray(P_f),
            "Q_f": np.asarray(Q_f)}


# -- the layer ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Droop(Layer):
    """Grid-forming droop on top of the law (every inverter its own, on parallel ones)."""

    name = "droop"

    @classmethod
    def of(cls, p):
        return cls() if p.droop is not None else None

    @classmethod
    def stored_metrics(cls, spec):
        if not spec.droop:
            return ()
        several = spec.inverters > 1 or spec.lines
        return tuple(METRICS.values()) + (tuple(result_metrics(spec.inverters))
                                          if several else ())

    @classmethod
    def summary(cls, s, g):
        if "omega_final" not in s:
            return []
        lost = s["verdict"] == "lost"
        lines = [f"droop: k_p = {s['k_p']:g}, k_q = {s['k_q']:g}, P* = {s['P_star']:g} W, "
                 f"Q* = {s['Q_star']:g} VAR; at the end omega = {g('omega_final', '.6f')} "
                 f"rad/s, V_m = {g('V_m_final', '.4f')} V, P = {g('P_final', '.4f')} W "
                 f"(closed form: {g('omega_ss', '.6f')} rad/s, {g('V_m_ss', '.4f')} V, "
                 f"{g('P_ss', '.4f')} W" + ("; not reached: the run lost tracking"
                                            if lost else "")
                 + f"); settled: {s.get('droop_settled', 'n/a')}"
                 + ("" if s["t_fault"] is None else
                    f"; out of range at t = {s['t_fault']:.6g} s")
                 + ("" if "sharing_error" in s else
                    "; the predicted margin is the one at the droop's operating point")]
        if "droop_sharing_error" in s:  # each parallel inverter's own droop
            N = int(s["n_inverters"])
            each = [f"{q + 1}: k_p = {s['k_p' + sfx]:g}, omega = "
                    f"{g('omega_final' + sfx, '.6f')}, P = {g('P_final' + sfx, '.5g')} W "
                    f"(closed form {g('P_ss' + sfx, '.5g')})"
                    for q, sfx in enumerate([""] + [f".{q}" for q in range(1, N)])]
            lines.append("droop of each inverter " + "; ".join(each))
            lines.append(f"shares against the droop's closed form: off by at most "
                         f"{g('droop_sharing_error', '.3%')}"
                         + (" (the run lost tracking: no operating point to share)"
                            if lost else ""))
        return lines

    def k_rows(self, layout):
        return k_rows(layout)

    def x_rows(self, layout):
        return x_rows(layout)

    def window_rows(self, layout):
        return {f"{r}{sfx}": v for sfx in layout.all_suffixes for r, v in WINDOW_ROWS.items()}

    def trace_rows(self, layout):
        return (("omega", "V_m", "P_f", "Q_f", "xv1", "xv2")
                + tuple(f"{r}{sfx}" for sfx in layout.suffixes
                        for r in ("omega", "V_m", "P_f", "Q_f")))

    def needs_output_current(self, layout):
        return layout.parallel  # each inverter's measured current (one inverter: v_C / R)

    def check(self, b):
        p = b.p
        if np.any(np.asarray(p.plant.load) != 0):
            raise ParameterError("load is out of range: the droop layer measures the power of "
                                 "the R load only (load = R)")
        if p.parallel is not None and np.any(
                b.info["several"] & (np.asarray(p.parallel.coordination) == 1)):
            raise ParameterError("coordination = centralised is out of range with the droop "
                                 "layer: each inverter's droop moves its own reference, the "
                                 "centralised law tracks one (coordination must be "
                                 "decentralised)")

    def excludes_estimate(self, p):
        return np.ones(np.shape(p.run.f_s), bool)  # the estimate is for a fixed reference

    def k_values(self, b):
        lay, h = b.layout, b.info["h"]
        K = k_values(b.p, b.K["cos"], b.K["sin"], h[:, 0, 1])
        if lay.parallel:
            K.update(k_values_parallel(b.p, b.info["counts"], lay, h[:, :, 1]))
        return K

    def x_values(self, b):
        """The layer's start (every inverter's), which moves the reference's rows (z, the
        rotation, each law's h2) to the law's first output; refuses ``start = reference``
        where that is not the reference's steady state, and stops a system whose first
        output is out of range."""
        lay, K = b.layout, b.K
        dx = x_values_all(K, lay)
        on_ref = np.asarray(b.p.run.start) == 1
        if np.any(on_ref):  # Pi z(0) is the steady state at omega*, V_m*: the droop's start
            moved = np.zeros(b.n, bool)
            for sfx in lay.all_suffixes:
                moved |= ~np.isclose(dx[f"omega{sfx}"], K["omega_star"], rtol=1e-9, atol=0)
                moved |= ~np.isclose(dx[f"V_m{sfx}"], K["V_star"], rtol=1e-9, atol=0)
            if np.any(on_ref & moved):
                raise ParameterError("start = reference is out of range with droop setpoints "
                                     "that move the reference at once (P_star other than "
                                     "V_m^2 / R, or k_q Q_star other than 0: its first "
                                     "omega and V_m are not omega*, V_m*): start must be "
                                     "given, or the setpoints the defaults")
        out = dict(b.X)
        out.update(dx)
        b.stop = ~in_range_all(K, out, lay)
        b.M = K["M"].astype(np.int64)
        return dx

    def control_period(self, b):
        return b.M

    def make_sample(self, layout, ops, window):
        if not layout.parallel:  # the boxcar of v_C (its current is v_C / R)
            acc = make_accumulate(layout.x, ops)
            V = layout.x[f"x{layout.load_voltage_row}"]

            def boxcar(K, X, E, j, kk):
                acc(X, j, kk < E[END, j], X[V, j])

            return boxcar
        return _make_parallel_accumulate(layout, ops)

    def make_after(self, layout, ops):
        """Each parallel inverter's own reference oscillator advances by its rotation."""
        if not layout.suffixes:
            return None
        where = ops.where
        x = layout.x
        RZ1, RZ2, RC, RS = (tuple(x[f"{r}{sfx}"] for sfx in layout.suffixes)
                            for r in REFERENCE_X)
        NREF = len(layout.suffixes)

        def rotate(K, X, E, j, kk):
            act = kk < E[END, j]
            for q in range(NREF):
                a1 = X[RZ1[q], j]
                a2 = X[RZ2[q], j]
                X[RZ1[q], j] = where(act, X[RC[q], j] * a1 + X[RS[q], j] * a2, a1)
                X[RZ2[q], j] = where(act, X[RC[q], j] * a2 - X[RS[q], j] * a1, a2)

        return rotate

    def make_control(self, layout, ops, window):
        return make_control(layout, ops, window)

    def finish_state(self, f):
        lay, p = f.layout, f.p
        counts = f.prog.info["n_inverters"]
        dt = 1.0 / np.asarray(p.run.f_s)
        raw = finish(f.rows, f.prog.E[N_STOP], f.prog.n_end, dt)
        f.status = np.where(raw.pop("fault") & (f.status == Status.OK), Status.DROOP,
                            f.status)
        if lay.parallel:  # every inverter's; no theorem covers the decentralised law
            raw.update(finish_parallel(f.rows, lay, counts, f.prog.E[N_STOP], f.prog.n_end,
                                       dt))
            f.extra.update(droop_metrics(raw, f.status, p, lay, counts))
        else:
            f.extra.update(droop_metrics(raw, f.status, p))
            f.ctx["margin"], f.ctx["theory_status"] = plant_margin(
                p, f.extra["V_m_ss"], f.extra["omega_ss"])
        f.ctx["V_m"] = f.extra["V_m_final"]  # the verdicts read the droop's amplitude

    def finalize(self, f, out):

        settled = out.pop("droop_settled")  # a droop that lost v_C never settled (and
        if "verdict" in out:                # without the verdict nothing says it did not)
            out["droop_settled"] = settled & kept_tracking(out["verdict"]).reshape(
                settled.shape)
        if f.layout.parallel and "power" in out:
            out[SHARING_ERROR.name] = sharing_error(out, f.prog.info["n_inverters"],
                                                    f.layout.inverters)


def _make_parallel_accumulate(layout, ops):
    """``acc(K, X, E, j, kk)``: sample kk's v_C and output current of each inverter join
    its droop layer's boxcar sums (rows ``acc``, ``acc_i``, with the inverter's suffix)."""
    x = layout.x
    where = ops.where
    NQ = layout.inverters
    sfx = layout.all_suffixes
    V = tuple(x[f"x{layout.voltage_row(q)}"] for q in range(NQ))
    ACC = tuple(x[f"acc{s}"] for s in sfx)
    ACCI = tuple(x[f"acc_i{s}"] for s in sfx)
    out_current = make_output_current(layout, ops)

    def acc(K, X, E, j, kk):
        act = kk < E[END, j]
        for q in range(NQ):
            X[ACC[q], j] = where(act, X[ACC[q], j] + X[V[q], j], X[ACC[q], j])
            X[ACCI[q], j] = where(act, X[ACCI[q], j] + out_current(K, X, j, q),
                                  X[ACCI[q], j])

    return acc
