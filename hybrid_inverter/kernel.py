"""The one definition of the sampled-data step, its running metrics, and the blocked loop.

At each sample t_k = k dt the controller measures x_k = [v_C, i_L] and the oscillator
z_k, decides

    u_k = -sign(B^T P e_k),   e_k = x_k - Pi z_k,   sign(0) = +1,

and holds u_k over [t_k, t_k + dt); the plant advances by the exact ZOH update
x_{k+1} = A_d x_k + B_d u_k and the oscillator by the exact rotation.  P, B and Pi are the
controller's model (R_hat, L_hat, C_hat); A_d, B_d are the plant's.

Metrics are carried through the loop, nothing is stored per step:

* ``tracking_error``: max |v_C - v_C,ref| over the samples of the last reference period,
  k in [N - n_T + 1, N] with N = round(t_end f_s) and n_T = round(2 pi f_s / omega);
* ``rms_error``: root-mean-square of the same samples;
* ``switchings``: number of k in [1, N) with u_k != u_{k-1};
* ``peak_i_L``: max |i_L| over samples 0..N;
* the final state, and a status (OK, or NONFINITE when the state overflowed).

The time loop runs in blocks of a fixed number of steps (one compiled program whatever
the horizon, progress between blocks).  Systems of one batch may have different step
counts: a system is frozen once k reaches its own N, so results never depend on the
block size or on the other systems of the batch.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import _x64, discretize, model
from .params import Params

__all__ = [
    "STATUS_OK",
    "STATUS_NONFINITE",
    "STATUS_DROOP",
    "STATUS_NAMES",
    "Coeffs",
    "State",
    "Metrics",
    "make_coeffs",
    "init_state",
    "decide",
    "step",
    "finalize",
    "integrate",
    "integrate_trace",
    "block_plan",
    "PlainStepper",
]

STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_DROOP = 2  # the droop layer commanded an amplitude or frequency out of range
STATUS_NAMES = {STATUS_OK: "ok", STATUS_NONFINITE: "non-finite",
                STATUS_DROOP: "droop out of range"}

#: Default number of steps per compiled block (about 0.1 s of simulated time at 1 MHz).
DEFAULT_BLOCK_STEPS = 1 << 17


def _pytree(cls):
    fields = [f.name for f in dataclasses.fields(cls)]
    return jax.tree_util.register_dataclass(cls, data_fields=fields, meta_fields=[])


@_pytree
@dataclass(frozen=True)
class Coeffs:
    """Per-system constants of the loop; every field has shape ``(n,)`` (or ``()``)."""

    # plant, exact ZOH over one sampling period: x+ = A_d x + B_d u
    a11: Any
    a12: Any
    a21: Any
    a22: Any
    b1: Any
    b2: Any
    # oscillator, exact rotation: z+ = [[c, s], [-s, c]] z
    cos_wdt: Any
    sin_wdt: Any
    # switching function B^T P e = g1 v_C + g2 i_L - h1 z1 - h2 z2 with h = g Pi
    g1: Any
    g2: Any
    h1: Any
    h2: Any
    # sample indices (int64): the system's last sample N, and the window's first sample
    n_end: Any
    k_win: Any


@_pytree
@dataclass(frozen=True)
class State:
    """Loop state of one system (or a batch: every field ``(n,)``)."""

    # plant and oscillator
    v_C: Any
    i_L: Any
    z1: Any  # v_C,ref = z1 = V_m sin(omega t)
    z2: Any  # V_m cos(omega t)
    # switching
    u_prev: Any  # decision at the previous sample (+1.0 / -1.0)
    n_switch: Any  # int64
    # running metrics
    peak_i_L: Any
    err_max: Any  # over the tracking window
    err_sq: Any  # sum of squared v_C errors over the tracking window


@_pytree
@dataclass(frozen=True)
class Metrics:
    """What a run reports per system; every field has the batch shape."""

    tracking_error: Any
    rms_error: Any
    switchings: Any
    peak_i_L: Any
    v_C_final: Any
    i_L_final: Any
    status: Any


#: The per-system float fields of Coeffs and State, in order (for engines that keep them
#: in rows of an array).
COEFF_FIELDS = tuple(f.name for f in dataclasses.fields(Coeffs)
                     if f.name not in ("n_end", "k_win"))
STATE_FIELDS = tuple(f.name for f in dataclasses.fields(State))


def make_coeffs(params: Params) -> Coeffs:
    """Loop constants for every system of ``params``, flattened to shape ``(n,)``."""
    p = params.flat()
    n_end = p.run.n_steps
    n_period = np.maximum(1, np.rint(2.0 * math.pi * p.run.f_s / p.reference.omega))
    k_win = np.maximum(0, n_end - n_period.astype(np.int64) + 1)
    c = _coeffs(p)
    return dataclasses.replace(c, n_end=jnp.asarray(n_end), k_win=jnp.asarray(k_win))


@jax.jit
def _coeffs(p: Params) -> Coeffs:
    # one compiled program per batch size, instead of one per eager operation
    pl, ref, ctl, run = p.plant, p.reference, p.controller, p.run
    dt = 1.0 / run.f_s
    Ad, Bd = discretize.zoh(model.A_matrix(pl.R, pl.L, pl.C), model.B_vector(pl.L, pl.V_DC), dt)
    c, s = discretize.rotation(ref.omega, dt)
    g = model.switching_gains(ctl.R_hat, ctl.L_hat, ctl.C_hat, pl.V_DC, ctl.alpha)
    Pi = model.Pi_matrix(ctl.R_hat, ctl.C_hat, ref.omega)
    h = jnp.einsum("...i,...ij->...j", g, Pi)
    return Coeffs(
        a11=Ad[:, 0, 0], a12=Ad[:, 0, 1], a21=Ad[:, 1, 0], a22=Ad[:, 1, 1],
        b1=Bd[:, 0], b2=Bd[:, 1], cos_wdt=c, sin_wdt=s,
        g1=g[:, 0], g2=g[:, 1], h1=h[:, 0], h2=h[:, 1], n_end=None, k_win=None,
    )


def decide(c: Coeffs, v_C, i_L, z1, z2):
    """The switching law u = -sign(B^T P e), with sign(0) = +1 (so u = -1 at zero)."""
    sigma = c.g1 * v_C + c.g2 * i_L - (c.h1 * z1 + c.h2 * z2)
    return jnp.where(sigma >= 0.0, -1.0, 1.0)


def init_state(params: Params, c: Coeffs) -> State:
    """State at k = 0: x = [v_C0, i_L0], z = [0, V_m] (reference phase 0), metrics zero."""
    p = params.flat()
    v = jnp.asarray(p.run.v_C0, jnp.float64)
    i = jnp.asarray(p.run.i_L0, jnp.float64)
    z1 = jnp.zeros_like(v)
    z2 = jnp.asarray(p.reference.V_m, jnp.float64)
    zero = jnp.zeros_like(v)
    return State(v_C=v, i_L=i, z1=z1, z2=z2, u_prev=decide(c, v, i, z1, z2),
                 n_switch=jnp.zeros(v.shape, jnp.int64), peak_i_L=zero, err_max=zero,
                 err_sq=zero)


def step(c: Coeffs, s: State, k, *, window: bool = True) -> tuple[State, Any]:
    """One sampling period of one system: measure, decide, hold, exact update.

    Args:
        c: the system's coefficients (scalar fields).
        s: its state at sample ``k``.
        k: the sample index (int64 scalar), shared by the batch.
        window: whether sample ``k`` may lie in the tracking window; a block that ends
            before every system's window starts passes False and skips that work.

    Returns:
        ``(state at k + 1, u_k)``; a system with ``k >= n_end`` is returned unchanged.
    """
    u = decide(c, s.v_C, s.i_L, s.z1, s.z2)
    active = k < c.n_end
    v = c.a11 * s.v_C + c.a12 * s.i_L + c.b1 * u
    i = c.a21 * s.v_C + c.a22 * s.i_L + c.b2 * u
    z1 = c.cos_wdt * s.z1 + c.sin_wdt * s.z2
    z2 = c.cos_wdt * s.z2 - c.sin_wdt * s.z1
    n_switch = s.n_switch + (active & (u != s.u_prev)).astype(jnp.int64)
    peak = jnp.where(active, jnp.maximum(s.peak_i_L, jnp.abs(s.i_L)), s.peak_i_L)
    if window:
        e = s.v_C - s.z1
        in_win = active & (k >= c.k_win)
        err_max = jnp.where(in_win, jnp.maximum(s.err_max, jnp.abs(e)), s.err_max)
        err_sq = jnp.where(in_win, s.err_sq + e * e, s.err_sq)
    else:
        err_max, err_sq = s.err_max, s.err_sq
    new = State(
        v_C=jnp.where(active, v, s.v_C), i_L=jnp.where(active, i, s.i_L),
        z1=jnp.where(active, z1, s.z1), z2=jnp.where(active, z2, s.z2),
        u_prev=jnp.where(active, u, s.u_prev), n_switch=n_switch, peak_i_L=peak,
        err_max=err_max, err_sq=err_sq,
    )
    return new, u


@jax.jit
def finalize(c: Coeffs, s: State) -> Metrics:
    """Metrics from the state at the last sample N (which joins the window and the peak)."""
    e = s.v_C - s.z1
    err_max = jnp.maximum(s.err_max, jnp.abs(e))
    n_win = (c.n_end - c.k_win + 1).astype(jnp.float64)
    rms = jnp.sqrt((s.err_sq + e * e) / n_win)
    peak = jnp.maximum(s.peak_i_L, jnp.abs(s.i_L))
    finite = jnp.isfinite(s.v_C) & jnp.isfinite(s.i_L) & jnp.isfinite(peak)
    status = jnp.where(finite, STATUS_OK, STATUS_NONFINITE).astype(jnp.int32)
    return Metrics(tracking_error=err_max, rms_error=rms, switchings=s.n_switch,
                   peak_i_L=peak, v_C_final=s.v_C, i_L_final=s.i_L, status=status)


# -- the blocked loop -------------------------------------------------------------------

class PlainStepper:
    """What the blocked loops need to know about a kind of run (here: the plain law).

    A stepper names the one-system ``step``, the quantities a trace records from the
    state (``record`` / ``names``) and the decision at a final sample (``decide``);
    :mod:`hybrid_inverter.droop` has the droop layer's.
    """

    names = ("v_C", "i_L", "z1", "z2")

    @staticmethod
    def step(c, s, k, window):
        return step(c, s, k, window=window)

    @staticmethod
    def record(s):
        return (s.v_C, s.i_L, s.z1, s.z2)

    @staticmethod
    def decide(c, s):
        return decide(c, s.v_C, s.i_L, s.z1, s.z2)

    @classmethod
    def run_steps(cls, c, s, k0, n, window):
        """Samples k0 .. k0 + n - 1 of a batch (n may be traced)."""
        def body(j, st):
            return _batched_step_w(c, st, k0 + j, window, cls)[0]

        return lax.fori_loop(0, n, body, s)


@partial(jax.jit, static_argnames=("n_steps", "window", "stepper"))
def _run_block(c, s, k0, *, n_steps: int, window: bool, stepper=PlainStepper):
    return stepper.run_steps(c, s, k0, n_steps, window)


def _batched_step_w(c, s, k, window, stepper=PlainStepper):
    batched = getattr(stepper, "batched_step", None)  # a stepper may batch more cleverly
    if batched is not None:
        return batched(c, s, k, window)
    return jax.vmap(partial(stepper.step, window=window), in_axes=(0, 0, None))(c, s, k)


def _with_n_end(c, n_end):
    """``c`` with the systems' last sample replaced (plain Coeffs, or a layer over them)."""
    if isinstance(c, Coeffs):
        return dataclasses.replace(c, n_end=n_end)
    return dataclasses.replace(c, base=_with_n_end(c.base, n_end))


def block_plan(n_total: int, block_steps: int) -> tuple[int, int]:
    """Split ``n_total`` steps into equal blocks of at most ``block_steps``.

    Returns ``(n_blocks, steps_per_block)``; the last block overruns ``n_total`` by fewer
    than ``n_blocks`` steps, which :func:`integrate` makes no-ops for every system.
    """
    n_blocks = max(1, -(-n_total // max(1, block_steps)))
    return n_blocks, -(-n_total // n_blocks)


def integrate(
    c: Coeffs,
    s: State,
    *,
    k_start: int = 0,
    k_stop: int | None = None,
    block_steps: int = DEFAULT_BLOCK_STEPS,
    progress: Callable[[int], None] | None = None,
    stepper=PlainStepper,
) -> State:
    """Advance a batch from sample ``k_start`` to ``k_stop`` (default: the largest N).

    Args:
        c, s: coefficients and state, fields of shape ``(n,)``.
        block_steps: steps per compiled block (results do not depend on it).
        progress: called with the number of steps done after each block.
        stepper: the kind of run (:class:`PlainStepper`, or the droop layer's).

    Returns:
        The state at ``k_stop`` (systems with a smaller N are frozen at their own N).
    """
    _x64.require_float64(c.a11, s.v_C)
    n_max = int(np.max(np.asarray(c.n_end)))
    if k_stop is None:
        k_stop = n_max
    n_total = k_stop - k_start
    if n_total <= 0:
        return s
    if k_stop < n_max:  # the last block overruns k_stop: freeze everyone there
        c = _with_n_end(c, jnp.minimum(jnp.asarray(c.n_end), k_stop))
    n_blocks, per = block_plan(n_total, block_steps)
    # Before the earliest window starts, blocks skip the window bookkeeping.
    first_win = int(np.min(np.asarray(c.k_win)))
    k = k_start
    for _ in range(n_blocks):
        n = min(per, k_stop - k)
        window = k + n > first_win
        s = _run_block(c, s, jnp.int64(k), n_steps=per, window=window, stepper=stepper)
        k += n
        if progress is not None:
            progress(n)
    return s


@partial(jax.jit, static_argnames=("n_saves", "save_every", "stepper"))
def _run_block_trace(c, s, k0, *, n_saves: int, save_every: int, stepper=PlainStepper):
    def save_interval(st, m):
        k = k0 + m * save_every
        sample = stepper.record(st)
        st, u = _batched_step_w(c, st, k, True, stepper)
        st = stepper.run_steps(c, st, k + 1, save_every - 1, True)
        return st, sample + (u,)

    return lax.scan(save_interval, s, jnp.arange(n_saves, dtype=jnp.int64))


def integrate_trace(
    c: Coeffs,
    s: State,
    *,
    save_every: int,
    k_start: int = 0,
    block_steps: int = DEFAULT_BLOCK_STEPS,
    progress: Callable[[int], None] | None = None,
    include_final: bool = True,
    stepper=PlainStepper,
) -> tuple[State, dict[str, np.ndarray]]:
    """Like :func:`integrate` from ``k_start`` to N, also recording samples.

    Samples are those k in [k_start, N) that are multiples of ``save_every`` (the grid of a
    whole run, so segments of a scheduled run line up), then the last sample N itself (its
    ``u`` is the decision the law would take there) unless ``include_final`` is False.

    Returns:
        The final state and a trace: ``k`` (``(m,)``) and ``v_C``, ``i_L``, ``z1``, ``z2``,
        ``u`` (``(m, n)``), and whatever else ``stepper.names`` lists.
    """
    _x64.require_float64(c.a11, s.v_C)
    n_total = int(np.max(np.asarray(c.n_end)))
    save_every = max(1, int(save_every))
    first = -(-k_start // save_every) * save_every  # first recorded sample
    if first > k_start:  # reach the grid untraced
        s = integrate(c, s, k_start=k_start, k_stop=min(first, n_total),
                      block_steps=block_steps, progress=progress, stepper=stepper)
    # Samples first, first + save_every, ... < N; the last interval runs past N, where
    # every system is frozen, so its extra steps change nothing.
    n_saves_total = max(0, -(-(n_total - first) // save_every))
    saves_per_block = max(1, block_steps // save_every)
    n_blocks, per = block_plan(n_saves_total, saves_per_block) if n_saves_total else (0, 0)
    chunks: list[tuple] = []
    done = 0
    for _ in range(n_blocks):
        m = min(per, n_saves_total - done)
        k0 = first + done * save_every
        s, rec = _run_block_trace(c, s, jnp.int64(k0), n_saves=per, save_every=save_every,
                                  stepper=stepper)
        chunks.append(tuple(np.asarray(r)[:m] for r in rec))
        if progress is not None:
            progress(min(n_total, k0 + m * save_every) - min(n_total, k0))
        done += m
    ks = [first + np.arange(done, dtype=np.int64) * save_every]
    if include_final:
        final = stepper.record(s) + (stepper.decide(c, s),)
        chunks.append(tuple(np.asarray(x)[None] for x in final))
        ks.append(np.array([n_total], dtype=np.int64))
    names = stepper.names + ("u",)
    n = int(np.size(np.asarray(c.n_end)))
    trace = {name: (np.concatenate([ch[j] for ch in chunks]) if chunks
                    else np.zeros((0, n))) for j, name in enumerate(names)}
    trace["k"] = np.concatenate(ks)
    return s, trace
