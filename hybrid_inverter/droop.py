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
  oscillator rotates at a fixed omega.  At a setpoint event (:mod:`hybrid_inverter.scenario`)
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

import dataclasses
import math
from dataclasses import dataclass
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import kernel
from .kernel import Coeffs, State, _pytree
from .params import Params

__all__ = [
    "DELTA_MAX",
    "DroopCoeffs",
    "DroopState",
    "DroopStepper",
    "stepper_for",
    "METRIC_NAMES",
    "SETTLED_RELATIVE",
    "make_coeffs",
    "init_state",
    "step",
    "reevaluate",
    "finalize",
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

#: Per-system outputs a droop run adds to the plain metrics.
METRIC_NAMES = (
    "omega_final",
    "V_m_final",
    "P_final",
    "Q_final",
    "omega_spread",
    "V_m_spread",
    "omega_ss",
    "V_m_ss",
    "P_ss",
    "droop_settled",
    "t_fault",
)


@_pytree
@dataclass(frozen=True)
class DroopCoeffs:
    """The plain loop's constants plus the droop layer's (every field ``(n,)``)."""

    base: Coeffs
    cos0: Any  # rotation at omega* (the plain kernel's cos_wdt, sin_wdt)
    sin0: Any
    h2_0: Any  # the switching function's h2 at omega* (h2 is linear in omega)
    omega_star: Any
    V_star: Any
    P_star: Any
    Q_star: Any
    k_p: Any
    k_q: Any
    inv_R: Any  # 1 / R: the load current i_o = v_C / R
    cosM0: Any  # rotation by omega* M dt (the SOGI's, at the droop rate)
    sinM0: Any
    lM: Any  # SOGI observer gain k_sogi omega* M dt
    a_lpf: Any  # low-pass step 1 - exp(-2 pi f_lpf M dt)
    dt: Any
    inv_M: Any  # 1 / M
    M: Any  # int64: samples per droop update

    # what the generic loops read
    @property
    def a11(self):
        return self.base.a11

    @property
    def n_end(self):
        return self.base.n_end

    @property
    def k_win(self):
        return self.base.k_win


@_pytree
@dataclass(frozen=True)
class DroopState:
    """The plain loop's state plus the measurement and droop states (every field ``(n,)``)."""

    base: State
    cos_wdt: Any  # the oscillator's rotation at the current omega
    sin_wdt: Any
    h2: Any  # the switching function's h2 at the current omega
    acc: Any  # sum of the v_C samples since the last droop update (the numba engine
    # keeps counting after a system's own end, where nothing reads it: see numba_cpu)
    xv1: Any  # SOGI of the averaged v_C: in-phase (v_alpha) ...
    xv2: Any  # ... and the leading quadrature part (v_beta = -xv2)
    P_f: Any  # filtered powers
    Q_f: Any
    omega: Any  # the droop's current omega and V_m
    V_m: Any
    n_stop: Any  # int64: the sample the system stopped at (droop out of range), else max
    omega_min: Any  # over the droop updates in the tracking window
    omega_max: Any
    V_min: Any
    V_max: Any

    @property
    def v_C(self):
        return self.base.v_C


# -- the formulas, written once: plain arithmetic, for JAX arrays and the numba kernel ------

try:  # let the numba kernel call these helpers from compiled code (a no-op for Python)
    from numba.extending import register_jitable as _jitable
except ImportError:  # pragma: no cover - numba is optional for the reference engine
    def _jitable(fn):
        return fn


# series coefficients as products (a multiply is cheaper than a divide, and at 0 still exact)
_C2, _C4, _C6, _C8 = 0.5, 1.0 / 12.0, 1.0 / 30.0, 1.0 / 56.0
_S3, _S5, _S7, _S9 = 1.0 / 6.0, 1.0 / 20.0, 1.0 / 42.0, 1.0 / 72.0
_S11 = 1.0 / 110.0


@_jitable
def delta_rotation(d):
    """cos d, sin d by their series, exact to rounding for |d| <= DELTA_MAX (and 1, 0 at 0)."""
    d2 = d * d
    cd = 1.0 - d2 * _C2 * (1.0 - d2 * _C4 * (1.0 - d2 * _C6 * (1.0 - d2 * _C8)))
    sd = d * (1.0 - d2 * _S3 * (1.0 - d2 * _S5 * (1.0 - d2 * _S7 * (1.0 - d2 * _S9))))
    return cd, sd


@_jitable
def observe(x1, x2, y, l, c, s):
    """One update of the SOGI observer: correct with the innovation, then rotate."""
    x1 = x1 + l * (y - x1)
    return c * x1 + s * x2, c * x2 - s * x1


@_jitable
def powers(xv1, xv2, xi1, xi2):
    """alpha-beta powers from SOGI states (v_alpha = x1, v_beta = -x2): (P, Q)."""
    return xv1 * xi1 + xv2 * xi2, xv1 * xi2 - xv2 * xi1


@_jitable
def law(omega_star, V_star, P_star, Q_star, k_p, k_q, P_f, Q_f):
    """The droop law: (omega, V_m) from the filtered powers."""
    return omega_star + k_p * (P_star - P_f), V_star + k_q * (Q_star - Q_f)


@_jitable
def rotate_by(c0, s0, d):
    """cos, sin of (a + d) from cos a, sin a and the series of a small d."""
    cd, sd = delta_rotation(d)
    return c0 * cd - s0 * sd, s0 * cd + c0 * sd


@_jitable
def sinc_series(x):
    """sin(x) / x, exact to rounding for |x| <= 0.25."""
    x2 = x * x
    return 1.0 - x2 * _S3 * (1.0 - x2 * _S5 * (1.0 - x2 * _S7 * (1.0 - x2 * _S9 * (
        1.0 - x2 * _S11))))


@_jitable
def boxcar_gain(delta, M):
    """Gain of the mean of M samples of a sinusoid advancing by delta per sample."""
    return sinc_series(0.5 * M * delta) / sinc_series(0.5 * delta)


@_jitable
def rotation_at(omega, omega_star, cos0, sin0, h2_0, dt):
    """Per-sample rotation (cos, sin of omega dt) and h2 at ``omega``, from omega*'s."""
    d = (omega - omega_star) * dt
    c, s = rotate_by(cos0, sin0, d)
    return c, s, h2_0 * (omega / omega_star)


# -- coefficients and initial state -------------------------------------------------------

def _f64(x):
    return jnp.asarray(np.asarray(x, dtype=np.float64))


def make_coeffs(params: Params) -> DroopCoeffs:
    """Loop constants of a droop run (``params.droop`` must be set), flattened to ``(n,)``."""
    if params.droop is None:
        raise ValueError("a droop run needs droop parameters (k_p, k_q, ...)")
    base = kernel.make_coeffs(params)
    p = params.flat()
    dr = p.droop
    f_s = np.asarray(p.run.f_s)
    dt = 1.0 / f_s
    M = np.rint(f_s / np.asarray(dr.f_droop)).astype(np.int64)
    omega = np.asarray(p.reference.omega)
    return DroopCoeffs(
        base=base, cos0=base.cos_wdt, sin0=base.sin_wdt, h2_0=base.h2,
        omega_star=_f64(omega), V_star=_f64(p.reference.V_m), P_star=_f64(dr.P_star),
        Q_star=_f64(dr.Q_star), k_p=_f64(dr.k_p), k_q=_f64(dr.k_q),
        inv_R=_f64(1.0 / np.asarray(p.plant.R)),
        cosM0=_f64(np.cos(omega * M * dt)), sinM0=_f64(np.sin(omega * M * dt)),
        lM=_f64(np.asarray(dr.k_sogi) * omega * M * dt),
        a_lpf=_f64(-np.expm1(-2.0 * math.pi * np.asarray(dr.f_lpf) * M * dt)),
        dt=_f64(dt), inv_M=_f64(1.0 / M), M=jnp.asarray(M),
    )


def init_state(params: Params, c: DroopCoeffs) -> DroopState:
    """State at k = 0: the plant as given, the measurement settled on the reference.

    The SOGI starts on its fixed point for the reference (the phasor of V_m(0) sin(theta)
    times the boxcar's gain, lagging by its (M - 1) / 2 samples) and the filtered powers at
    its powers, as if the inverter had been tracking the reference, so the
    law's first output is V_m(0) = V_m* + k_q Q*, omega(0) = omega* + k_p (P* - V_m(0)^2 / R).
    """
    return _init_state(c, kernel.init_state(params, c.base))


@jax.jit
def _init_state(c: DroopCoeffs, b: State) -> DroopState:
    zero = jnp.zeros_like(b.v_C)
    V0 = c.V_star + c.k_q * (c.Q_star - zero)
    P0, Q0 = powers(zero, V0, zero * c.inv_R, V0 * c.inv_R)
    omega0, _ = law(c.omega_star, c.V_star, c.P_star, c.Q_star, c.k_p, c.k_q, P0, Q0)
    cos, sin, h2 = rotation_at(omega0, c.omega_star, c.cos0, c.sin0, c.h2_0, c.dt)
    ok = _in_range(c, omega0, V0)
    Mf = c.M.astype(jnp.float64)
    G = boxcar_gain(omega0 * c.dt, Mf)
    lag = 0.5 * (Mf - 1.0) * omega0 * c.dt  # the boxcar's mean lags the sample by this phase
    b = dataclasses.replace(b, z1=zero, z2=V0)
    b = dataclasses.replace(b, u_prev=kernel.decide(
        dataclasses.replace(c.base, cos_wdt=cos, sin_wdt=sin, h2=h2), b.v_C, b.i_L, b.z1, b.z2))
    big = jnp.full(b.v_C.shape, np.iinfo(np.int64).max, jnp.int64)
    inf = jnp.full_like(zero, jnp.inf)
    return DroopState(base=b, cos_wdt=cos, sin_wdt=sin, h2=h2, acc=zero,
                      xv1=V0 * G * jnp.sin(lag), xv2=V0 * G * jnp.cos(lag), P_f=P0, Q_f=Q0,
                      omega=omega0, V_m=V0,
                      n_stop=jnp.where(ok, big, 0), omega_min=inf, omega_max=-inf,
                      V_min=inf, V_max=-inf)


def _in_range(c, omega, V):
    d = (omega - c.omega_star) * c.dt * c.M.astype(jnp.float64)
    return (V > 0.0) & (omega > 0.0) & (jnp.abs(d) <= DELTA_MAX)


# -- the step (reference engine) ----------------------------------------------------------

def _apply_law(c: DroopCoeffs, s: DroopState, P_f, Q_f, k, mask, window: bool) -> DroopState:
    """Where ``mask``: evaluate the law with (P_f, Q_f) and move the reference there."""
    omega, V = law(c.omega_star, c.V_star, c.P_star, c.Q_star, c.k_p, c.k_q, P_f, Q_f)
    cos, sin, h2 = rotation_at(omega, c.omega_star, c.cos0, c.sin0, c.h2_0, c.dt)
    ok = _in_range(c, omega, V)
    go = mask & ok
    ratio = jnp.where(go, V / s.V_m, 1.0)
    b = dataclasses.replace(s.base, z1=s.base.z1 * ratio, z2=s.base.z2 * ratio)
    upd = {"P_f": P_f, "Q_f": Q_f, "omega": omega, "V_m": V, "cos_wdt": cos,
           "sin_wdt": sin, "h2": h2}
    new = {name: jnp.where(go, value, getattr(s, name)) for name, value in upd.items()}
    if window:
        w = go & (k >= c.base.k_win)
        new.update(omega_min=jnp.where(w, jnp.minimum(s.omega_min, omega), s.omega_min),
                   omega_max=jnp.where(w, jnp.maximum(s.omega_max, omega), s.omega_max),
                   V_min=jnp.where(w, jnp.minimum(s.V_min, V), s.V_min),
                   V_max=jnp.where(w, jnp.maximum(s.V_max, V), s.V_max))
    return dataclasses.replace(s, base=b, n_stop=jnp.where(mask & ~ok, k, s.n_stop), **new)


def _measure_update(c: DroopCoeffs, s: DroopState):
    """The measurement at a droop update: boxcar mean -> SOGI -> powers -> low-pass."""
    d = (s.omega - c.omega_star) * c.dt  # the period's omega
    cM, sM = rotate_by(c.cosM0, c.sinM0, d * c.M.astype(jnp.float64))
    x1, x2 = observe(s.xv1, s.xv2, s.acc * c.inv_M, c.lM, cM, sM)
    G = boxcar_gain(s.omega * c.dt, c.M.astype(jnp.float64))
    g2 = 1.0 / (G * G)
    P, Q = powers(x1, x2, x1 * c.inv_R, x2 * c.inv_R)
    P, Q = P * g2, Q * g2
    return x1, x2, s.P_f + c.a_lpf * (P - s.P_f), s.Q_f + c.a_lpf * (Q - s.Q_f)


def control(c: DroopCoeffs, s: DroopState, k, *, window: bool = True) -> DroopState:
    """The droop update of one system at sample k, where k = M, 2M, ... (else a no-op).

    It feeds the mean of v_C over samples k - M .. k - 1 to the SOGI, filters the powers,
    evaluates the law and moves the reference, all before the decision at k.
    """
    live = k < jnp.minimum(c.base.n_end, s.n_stop)
    upd = live & (k % c.M == 0) & (k > 0)
    x1, x2, P_f, Q_f = _measure_update(c, s)
    s = dataclasses.replace(s, xv1=jnp.where(upd, x1, s.xv1), xv2=jnp.where(upd, x2, s.xv2),
                            acc=jnp.where(upd, 0.0, s.acc))
    return _apply_law(c, s, P_f, Q_f, k, upd, window)


def advance(c: DroopCoeffs, s: DroopState, k, *, window: bool = True):
    """The rest of the sample: the plain step at the current rotation and h2, the boxcar."""
    end = jnp.minimum(c.base.n_end, s.n_stop)
    cb = dataclasses.replace(c.base, cos_wdt=s.cos_wdt, sin_wdt=s.sin_wdt, h2=s.h2, n_end=end)
    nb, u = kernel.step(cb, s.base, k, window=window)
    return dataclasses.replace(s, base=nb, acc=jnp.where(k < end, s.acc + s.base.v_C,
                                                         s.acc)), u


def step(c: DroopCoeffs, s: DroopState, k, *, window: bool = True):
    """One sample of one system: :func:`control` (every M samples), then :func:`advance`.

    The plain :func:`hybrid_inverter.kernel.step` runs with the current rotation and h2,
    and v_C at k joins the next period's sum.
    """
    return advance(c, control(c, s, k, window=window), k, window=window)


@jax.jit
def _reevaluate(c: DroopCoeffs, s: DroopState, k):
    live = k < jnp.minimum(c.base.n_end, s.n_stop)
    return _apply_law(c, s, s.P_f, s.Q_f, k, live, window=True)


def reevaluate(c: DroopCoeffs, s: DroopState, k: int) -> DroopState:
    """Evaluate the law at sample ``k`` with the filtered powers (new setpoints act at once)."""
    return _reevaluate(c, s, jnp.int64(k))


class DroopStepper(kernel.PlainStepper):
    """The droop layer for the generic blocked loops of :mod:`hybrid_inverter.kernel`."""

    names = ("v_C", "i_L", "z1", "z2", "omega", "V_m", "P_f", "Q_f", "xv1", "xv2")

    @staticmethod
    def step(c, s, k, window):
        return step(c, s, k, window=window)

    #: the batch's droop period when every system has the same (see :func:`stepper_for`)
    M: int | None = None

    @staticmethod
    def batched_step(c, s, k, window):
        # the same as vmap(step): control is a no-op unless k is some system's update
        # sample, so a batch-level cond skips it on the other M - 1 samples
        s = lax.cond(jnp.any(k % c.M == 0), lambda st: _batched_control(c, st, k, window),
                     lambda st: st, s)
        return _batched_advance(c, s, k, window)

    @classmethod
    def run_steps(cls, c, s, k0, n, window):
        if cls.M is None:  # systems with different periods: the update decided per sample
            return super().run_steps(c, s, k0, n, window)
        # one period M for all: the updates fall on the multiples of M, so the loop is
        # (advance to the next multiple) then (update, advance M samples) per period, with
        # no branch per sample; the same operations as vmap(step) in the same order
        M = cls.M
        k_end = k0 + n

        def adv(k, st):
            return _batched_advance(c, st, k, window)[0]

        first = jnp.minimum((k0 + M - 1) // M * M, k_end)
        s = lax.fori_loop(k0, first, adv, s)

        def period(i, st):
            m = first + i * M
            st = _batched_control(c, st, m, window)
            return lax.fori_loop(m, jnp.minimum(m + M, k_end), adv, st)

        return lax.fori_loop(0, (k_end - first + M - 1) // M, period, s)

    @staticmethod
    def record(s):
        b = s.base
        return (b.v_C, b.i_L, b.z1, b.z2, s.omega, s.V_m, s.P_f, s.Q_f, s.xv1, s.xv2)

    @staticmethod
    def decide(c, s):
        b = s.base
        cb = dataclasses.replace(c.base, h2=s.h2)
        return kernel.decide(cb, b.v_C, b.i_L, b.z1, b.z2)


def _batched_control(c, s, k, window):
    return jax.vmap(partial(control, window=window), in_axes=(0, 0, None))(c, s, k)


def _batched_advance(c, s, k, window):
    return jax.vmap(partial(advance, window=window), in_axes=(0, 0, None))(c, s, k)


_STEPPERS: dict[int, type] = {}


def stepper_for(c: DroopCoeffs) -> type:
    """The stepper for a batch: one specialized to its period M when all systems share it."""
    M = np.unique(np.asarray(c.M))
    if M.size != 1:
        return DroopStepper
    m = int(M[0])
    if m not in _STEPPERS:  # one class per M, so jit caches by it
        _STEPPERS[m] = type(f"DroopStepperM{m}", (DroopStepper,), {"M": m})
    return _STEPPERS[m]


# -- results ---------------------------------------------------------------------------------

@jax.jit
def _finalize(c: DroopCoeffs, s: DroopState):
    cb = dataclasses.replace(c.base, h2=s.h2)
    m = kernel.finalize(cb, s.base)
    fault = s.n_stop < c.base.n_end
    # a plant that overflowed is non-finite, whatever the droop made of it
    status = jnp.where(fault & (m.status == kernel.STATUS_OK), kernel.STATUS_DROOP,
                       m.status).astype(jnp.int32)
    m = dataclasses.replace(m, status=status)
    some = s.omega_max >= s.omega_min
    extra = {
        "omega_final": s.omega, "V_m_final": s.V_m, "P_final": s.P_f, "Q_final": s.Q_f,
        "omega_spread": jnp.where(some, s.omega_max - s.omega_min, jnp.nan),
        "V_m_spread": jnp.where(some, s.V_max - s.V_min, jnp.nan),
        "t_fault": jnp.where(fault, s.n_stop * c.dt, jnp.nan),
    }
    return m, extra


def finalize(c: DroopCoeffs, s: DroopState):
    """Plain metrics (status 2 where the droop went out of range) and the droop's outputs."""
    m, extra = _finalize(c, s)
    return m, {k: np.asarray(v) for k, v in extra.items()}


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


def droop_metrics(extra: dict[str, np.ndarray], status, params: Params) -> dict[str, np.ndarray]:
    """The droop outputs of a run, its closed-form operating point and ``droop_settled``."""
    shape = params.shape
    out = {k: np.asarray(v).reshape(shape) for k, v in extra.items()}
    out.update({k: v.reshape(shape) for k, v in operating_point(params).items()})
    ref = params.broadcast().reference
    tol_w = SETTLED_RELATIVE * np.asarray(ref.omega)
    tol_v = SETTLED_RELATIVE * np.asarray(ref.V_m)
    with np.errstate(invalid="ignore"):
        out["droop_settled"] = ((np.asarray(status).reshape(shape) == kernel.STATUS_OK)
                                & (out["omega_spread"] <= tol_w)
                                & (out["V_m_spread"] <= tol_v))
    return out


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

@partial(jax.jit, static_argnames=("M",))
def _measure(v, i, omega, dt, lM, a, M, init):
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
    v = jnp.asarray(np.asarray(v, np.float64))
    i = jnp.asarray(np.asarray(i, np.float64))
    dt = 1.0 / f_s
    M = int(round(f_s / f_droop))
    a = -math.expm1(-2.0 * math.pi * f_lpf * M * dt)
    init = tuple(jnp.float64(x) for x in (init if init is not None else (0.0,) * 6))
    P, Q, P_f, Q_f = _measure(v, i, jnp.float64(omega), jnp.float64(dt),
                              jnp.float64(k_sogi * omega * M * dt), jnp.float64(a), M, init)
    t = np.arange(1, np.shape(P)[0] + 1) * M * dt
    return {"t": t, "P": np.asarray(P), "Q": np.asarray(Q), "P_f": np.asarray(P_f),
            "Q_f": np.asarray(Q_f)}
