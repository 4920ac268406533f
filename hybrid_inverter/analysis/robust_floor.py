"""How sharp a disturbance-robust certificate of the sampled law can be: a witness.

DESIGN.md 5.7's setting bounds the sampled law's error for every disturbance with
|w(t)| <= u_bar = V_m ||Gamma|| (the reference's input Gamma z, of which a certificate
uses only that bound): e' = A e + B (u - w), u held over each sample interval and decided
from the sampled sigma = B^T P e.  A disturbance held over each interval is one of them,
and then the sampled error is exactly

    e_{k+1} = A_d e_k + B_d (u_k - w_k),    u_k = -sgn(K e_k),  K = B^T P,  sgn(0) = +1.

:func:`robust_floor` drives this loop with a held disturbance chosen at each sample, within
|w_k| <= u_bar, to send sigma to a level near the top of its band on each side (just below
g = K B_d when sigma >= 0 is to fall, just above 0 when it is to rise), so that sigma's mean
stays near g / 2 instead of 0 and the surface's slow mode (0.8 s for Table I) integrates
it.  The error this witness reaches is a lower bound on every certificate that holds for
all |w| <= u_bar: no such certificate can claim less.  For Table I it is 148.7 V at
100 kHz, 200 kHz and 1 MHz alike, against 4.9 V and 0.68 V simulated with the true
reference at 100 kHz and 1 MHz (0.3 s from the reference state).  A sharp certificate must
use what the disturbance is (a sinusoid at omega), not only its bound.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import discretize, theory
from ..model import plant as plant_mod
from ..model.circuits import circuit_values, model_is_plant
from ..model.params import PARAMETERS, ParameterError
from ..util.status import Status

__all__ = ["Floor", "robust_floor", "LEVEL", "Sampled", "sampled_system"]

#: Where the witness sends sigma, as a fraction of the switching step g: to LEVEL g (from
#: below 0, rising) and (LEVEL - 1) g (from above, falling); its mean is (LEVEL - 1/2) g.
LEVEL = 0.99


@dataclass(frozen=True)
class Floor:
    """The witness's result for one system."""

    floor: float  # max |e_1| (volts) over its last reference period
    u_bar: float  # V_m ||Gamma||: the bound the disturbance kept
    w_max: float  # the largest |w_k| it used (<= u_bar)
    g: float  # K B_d: sigma's step per unit of u - w
    f_s: float
    t_end: float
    per_period: np.ndarray  # max |e_1| over each reference period (the approach)

    def to_dict(self) -> dict:
        return {"floor": self.floor, "u_bar": self.u_bar, "w_max": self.w_max, "g": self.g,
                "f_s": self.f_s, "t_end": self.t_end}


def _drive(Ad, Bd, K, g, u_bar, level, n_steps, period):  # pragma: no cover - compiled
    n = Ad.shape[0]
    e = np.zeros(n)
    y = np.zeros(n)
    n_per = n_steps // period + 1
    peak = np.zeros(n_per)
    w_max = 0.0
    for k in range(n_steps):
        s = 0.0
        for r in range(n):
            s += K[r] * e[r]
        u = -1.0 if s >= 0.0 else 1.0
        nxt = 0.0
        for r in range(n):
            acc = Bd[r] * u
            for c in range(n):
                acc += Ad[r, c] * e[c]
            y[r] = acc
            nxt += K[r] * acc
        target = (level - 1.0) * g if s >= 0.0 else level * g
        w = min(max((nxt - target) / g, -u_bar), u_bar)
        if abs(w) > w_max:
            w_max = abs(w)
        for r in range(n):
            e[r] = y[r] - Bd[r] * w
        j = k // period
        if abs(e[0]) > peak[j]:
            peak[j] = abs(e[0])
    return peak, w_max


@dataclass(frozen=True)
class Sampled:
    """The plain sampled law on one plant, exactly: e_{k+1} = A_d e_k + B_d u_k - (the
    reference's input over the sample), u_k = -sgn(K e_k)."""

    A: np.ndarray
    B: np.ndarray
    sol: object  # theory.Solution: Pi, Gamma, P
    K: np.ndarray  # the law's sigma = K e
    Ad: np.ndarray
    Bd: np.ndarray
    g: float  # K B_d
    u_bar: float  # V_m ||Gamma||
    f_s: float
    omega: float
    V_m: float
    period: int  # samples per reference period (rounded)


def sampled_system(params, what: str) -> Sampled:
    """The plain sampled law of one system of ``params`` (a load Theorem 1 covers, the
    controller's model the plant, no delay, dwell, hysteresis, noise or droop), for
    ``what`` (named in the errors).  Raises ParameterError (one line) otherwise."""
    p = params.flat()
    if int(np.size(p.run.f_s)) != 1:
        raise ParameterError(f"{what} is for one system: give scalar parameters")
    load = plant_mod.LOADS[int(p.plant.load[0])]
    if not load.covered:
        raise ParameterError(f"load = {load.name} is out of range for {what}: no "
                             "theorem covers it (R, RL, RLC)")
    if p.parallel is not None and int(np.asarray(p.parallel.n_inverters).reshape(-1)[0]) > 1:
        raise ParameterError(f"n_inverters is out of range for {what}: one inverter")
    if not bool(model_is_plant(p)[0]):
        raise ParameterError("R_hat (and the model's other values) must be the plant's for "
                             f"{what}: its K is the law's on the plant")
    plain = ("delay", "dwell", "hysteresis", "noise_v", "noise_i", "noise_o", "controller",
             "estimator")  # (at their defaults: the paper's law on its model)
    for name in plain:
        record = p.law if hasattr(p.law, name) else p.controller
        if float(np.asarray(getattr(record, name)).reshape(-1)[0]) != PARAMETERS[name].default:
            raise ParameterError(f"{name} is out of range for {what}: the plain sampled "
                                 f"law of the paper only ({name} at its default)")
    if p.droop is not None:
        raise ParameterError(f"droop is out of range for {what}: a fixed reference only")
    A, B = plant_mod.circuit(load, circuit_values(p, [0], hat=False))
    A, B = A[0], B[0]
    omega = float(p.reference.omega[0])
    V_m = float(p.reference.V_m[0])
    sol = theory.solve(A, B, omega, float(p.controller.alpha[0]))
    if int(sol.status) != Status.OK:
        raise ParameterError("the plant has no controller (not Hurwitz, or the regulator "
                             f"equations are singular): {what} does not apply")
    f_s = float(p.run.f_s[0])
    Ad, Bd = (np.asarray(m, np.float64) for m in discretize.zoh(A, B, 1.0 / f_s))
    K, _ = sol.gains(B)  # the law's sigma = K e
    return Sampled(A, B, sol, K, Ad, Bd, float(K @ Bd),
                   float(V_m * np.linalg.norm(sol.Gamma)), f_s, omega, V_m,
                   max(1, int(round(f_s * 2 * np.pi / omega))))


def robust_floor(params, t_end: float = 2.0, level: float = LEVEL) -> Floor:
    """The witness of one system of ``params`` (a load Theorem 1 covers, the controller's
    model the plant, the plain sampled law: no delay, dwell, hysteresis or noise) over
    ``t_end`` seconds from e = 0.  Raises ParameterError (one line) otherwise."""
    import numba as nb  # (heavy: only here)

    m = sampled_system(params, "the witness")
    if not 0.0 < level < 1.0 or not 0.0 < t_end:
        raise ParameterError("level must be in (0, 1) and t_end > 0")
    Ad, Bd, K, g, u_bar, f_s, period = m.Ad, m.Bd, m.K, m.g, m.u_bar, m.f_s, m.period
    n_steps = int(round(t_end * f_s))
    peak, w_max = nb.njit(_drive)(Ad, Bd, K, g, u_bar, level, n_steps, period)
    peak = peak[:max(1, n_steps // period)]
    return Floor(float(peak[-1]), u_bar, float(w_max), g, f_s, float(t_end), peak)
