"""The online load estimator: the controller's model follows the load it measures.

The controller samples v_C and i_L at f_s (with the measurement noise of
:mod:`hybrid_inverter.layers.noise`, where it is on).  Over a window of ``est_periods`` reference
periods it fits, by least squares, a sinusoid at the reference frequency to each:

    v_C,k ~ a_v z1_k + b_v z2_k,    i_L,k ~ a_i z1_k + b_i z2_k

on the basis of its own reference oscillator (z1 = V_m sin(omega t), z2 = V_m cos(omega t));
the sums this needs (sum v z1, v z2, i z1, i z2, z1^2, z1 z2, z2^2, and v^2 for the fit's
residual) are state rows updated
at every sample inside the engines' loop (:func:`make_accumulate`, part of the one step).
In phasors (x(t) = Re(X e^{j omega t})) V = b_v - j a_v, I_L = b_i - j a_i (the common
scale V_m cancels below), and the load draws what the filter capacitor does not:

    I_o = I_L - j omega C_hat V,     Y = I_o / V      (the load's admittance at omega)

with the controller's own C_hat (the filter is known; the load is not).  From Y, per load
type (:func:`fit`):

* R: R = 1 / Re Y (the least-squares fit of a conductance: real power over V_rms^2);
* RL (series): Z = 1 / Y, R = Re Z, L_o = Im Z / omega;
* RLC (parallel): R = 1 / Re Y; the susceptance Im Y = omega C_o - 1 / (omega L_o) is
  matched through C_o with the model's L_o kept (one frequency cannot separate L_o and C_o).

At the end of each window (every ``est_periods`` round(f_s / f) samples from the start of
the estimation) the model's values are replaced by the fit, the controller (P, Pi, Gamma
and the law's g, h) is designed anew for it (:func:`hybrid_inverter.model.theory.solve`, the
same design as at the start), and the sums restart.  A window that is not a steady
sinusoid (more than :data:`RESIDUAL_MAX` of v_C's energy off the fit: a transient) leaves
the model as it was, and so does a value that is not physical (non-positive, non-finite).

RL loads need an accurate C_hat: at Table I the filter's omega C is about 0.94 S against the
load's 0.02 S, so the load's susceptance is a small difference of large terms (C_hat off
by 0.1 % moves the fitted L_o of a 50 ohm + 20 mH load to 26 mH; R is unaffected).  For RLC,
C_o absorbs an error in C_hat (the plant depends on C + C_o only).
The update runs between spans of the engine's loop (:mod:`hybrid_inverter.sim.run`), once per
window: the step itself only accumulates.

Noise on v_C and i_L is white and uncorrelated with the reference, so its contribution to
the sums grows as sqrt(n) against n for the signal: a window of n samples averages it down
by about sqrt(2 / n) (16,667 samples per 60 Hz period at 1 MHz: 1.1 %).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.layer import Layer
from ..core.metrics import Metric
from ..core.step import END
from ..model import plant
from ..model.discretize import period_samples
from ..model.params import ParameterError
from . import noise as noise_mod

__all__ = ["X_ROWS", "RESIDUAL_MAX", "METRICS", "METRIC_NAMES", "make_accumulate", "fit",
           "admittance", "residual", "window_samples", "reset", "Estimator"]

#: The accumulated sums of the current window.
X_ROWS = ("est_vz1", "est_vz2", "est_iz1", "est_iz2", "est_z11", "est_z12", "est_z22",
          "est_vv")
#: Largest share of v_C's energy in a window that the fitted sinusoid may leave unexplained:
#: above it the window is a transient (or drowned in noise) and the model is not updated.
#: 5 %: the 70 V start offset of Fig. 3 (a 150 Hz oscillation) is rejected until it has
#: decayed to about 40 V; Gaussian noise of noise_v adds noise_v^2 / (V_m^2 / 2) (2.6 % at
#: 20 V).
RESIDUAL_MAX = 0.05

#: Per-system outputs of a run with the estimator (NaN where a system never estimated).
METRICS: dict[str, Metric] = {m.name: m for m in (
    Metric("R_estimated", "ohm", "the estimator's R at the end (the controller's R_hat)"),
    Metric("L_o_estimated", "H", "the estimator's L_o at the end (RL and RLC loads)"),
    Metric("C_o_estimated", "F", "the estimator's C_o at the end (RLC load)"),
    Metric("estimator_updates", "1", "model updates the estimator made (-1: not on)", "i8"),
)}
METRIC_NAMES = tuple(METRICS)


def make_accumulate(x: dict[str, int], ops, noise: bool):
    """``accumulate(X, j, act, v, i, z1, z2)``: this sample's measurement into the sums
    (v, i the true state; the noise rows of :mod:`hybrid_inverter.layers.noise` added if on)."""
    VZ1, VZ2, IZ1, IZ2, Z11, Z12, Z22, VV = (x[r] for r in X_ROWS)
    NV, NI = (x[r] for r in noise_mod.X_ROWS) if noise else (-1, -1)
    where = ops.where

    def accumulate(X, j, act, v, i, z1, z2):
        if noise:
            v = v + X[NV, j]
            i = i + X[NI, j]
        w = where(act, 1.0, 0.0)
        vw = v * w
        iw = i * w
        X[VZ1, j] = X[VZ1, j] + vw * z1
        X[VZ2, j] = X[VZ2, j] + vw * z2
        X[IZ1, j] = X[IZ1, j] + iw * z1
        X[IZ2, j] = X[IZ2, j] + iw * z2
        X[Z11, j] = X[Z11, j] + w * z1 * z1
        X[Z12, j] = X[Z12, j] + w * z1 * z2
        X[Z22, j] = X[Z22, j] + w * z2 * z2
        X[VV, j] = X[VV, j] + vw * v

    return accumulate


def reset(prog, cols):
    """The program with the sums of columns ``cols`` restarted (a copy of its rows)."""
    X = np.array(prog.X)
    for r in X_ROWS:
        X[prog.layout.x[r], cols] = 0.0
    return prog.replace(X=X)


def window_samples(f_s, omega, est_periods) -> np.ndarray:
    """Samples per window: est_periods round(2 pi f_s / omega) (nested for any est_periods)."""

    return (np.asarray(est_periods) * period_samples(f_s, omega)).astype(np.int64)


def admittance(sums: dict[str, np.ndarray], omega, C_hat) -> np.ndarray:
    """The load's admittance Y at omega from a window's sums (complex; NaN where the window
    holds no voltage or no reference to fit on)."""
    z11, z12, z22 = sums["est_z11"], sums["est_z12"], sums["est_z22"]
    det = z11 * z22 - z12 * z12
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = det > 1e-12 * np.maximum(z11 * z22, 1e-300)

        def coef(s1, s2):  # the least-squares (a, b) of s ~ a z1 + b z2
            return (z22 * s1 - z12 * s2) / det, (z11 * s2 - z12 * s1) / det

        a_v, b_v = coef(sums["est_vz1"], sums["est_vz2"])
        a_i, b_i = coef(sums["est_iz1"], sums["est_iz2"])
        V = b_v - 1j * a_v
        I_o = (b_i - 1j * a_i) - 1j * np.asarray(omega) * np.asarray(C_hat) * V
        Y = I_o / V
    return np.where(ok & (np.abs(V) > 0) & np.isfinite(Y), Y, np.nan + 0j)


def residual(sums: dict[str, np.ndarray]) -> np.ndarray:
    """The share of v_C's energy in the window that the least-squares sinusoid leaves
    unexplained (1 where there is nothing to fit)."""
    z11, z12, z22 = sums["est_z11"], sums["est_z12"], sums["est_z22"]
    s1, s2, vv = sums["est_vz1"], sums["est_vz2"], sums["est_vv"]
    det = z11 * z22 - z12 * z12
    with np.errstate(invalid="ignore", divide="ignore"):
        a, b = (z22 * s1 - z12 * s2) / det, (z11 * s2 - z12 * s1) / det
        r = 1.0 - (a * s1 + b * s2) / vv  # the fit's energy is [a b] . [s1 s2]
    return np.where(np.isfinite(r) & (vv > 0), np.clip(r, 0.0, 1.0), 1.0)


def fit(load: str, Y: np.ndarray, omega, L_o_hat) -> dict[str, np.ndarray]:
    """The load's values from its admittance ``Y`` (each NaN where it is not physical, the
    others kept), as its type fits them (:attr:`hybrid_inverter.model.plant.Load.fit`: ``R``
    for every type, ``L_o`` for RL, ``C_o`` for RLC with the model's ``L_o_hat``)."""
    return plant.load_named(load).fit(Y, np.asarray(omega, np.float64), {"L_o": L_o_hat})


@dataclass(frozen=True)
class Estimator(Layer):
    """The online load estimator's sums, accumulated at every sample (the model's update
    between spans is :mod:`hybrid_inverter.sim.run`'s)."""

    name = "estimator"

    @classmethod
    def of(cls, p):
        return cls() if np.any(np.asarray(p.controller.estimator) == 1) else None

    @classmethod
    def stored_metrics(cls, spec):
        return tuple(METRICS.values()) if spec.estimator else ()

    @classmethod
    def summary(cls, s, g):
        if s.get("estimator_updates") is None or s["estimator_updates"] < 0:
            return []
        est = [f"{name} = {s[name + '_estimated']:.6g}" for name in ("R", "L_o", "C_o")
               if s.get(name + "_estimated") is not None]
        return [f"estimator: {s['estimator_updates']} model updates (every "
                f"{s['est_periods']:g} period(s)); at the end "
                + (", ".join(est) if est else "no estimate yet")]

    def x_rows(self, layout):
        return X_ROWS

    def excludes_estimate(self, p):
        return np.asarray(p.controller.estimator) == 1

    def check(self, b):
        p = b.p
        if b.layout.layer("droop") is not None:
            raise ParameterError("estimator = on is out of range with the droop layer: the "
                                 "estimator fits the load at a fixed reference frequency "
                                 "(estimator = off)")
        if np.any(b.info["several"] & (np.asarray(p.controller.estimator) == 1)):
            raise ParameterError("estimator = on is out of range with n_inverters >= 2 or a "
                                 "line: estimator must be off")

    def x_values(self, b):
        return {r: np.zeros(b.n) for r in X_ROWS}

    def make_sample(self, layout, ops, window):

        x = layout.x
        noise = all(r in x for r in noise_mod.X_ROWS)  # the law's measurement, if noisy
        accumulate = make_accumulate(x, ops, noise)
        V, I, Z1, Z2 = (x[f"x{layout.load_voltage_row}"], x["x1"], x["z1"], x["z2"])

        def sums(K, X, E, j, kk):
            accumulate(X, j, kk < E[END, j], X[V, j], X[I, j], X[Z1, j], X[Z2, j])

        return sums
