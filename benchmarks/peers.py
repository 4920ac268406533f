"""What a user would otherwise write: the same sampled-data update, three hand-written ways.

Each peer advances the same batch (the rows of ``hybrid_inverter.sim.program.build``, read by
name) with the same update and the same running metrics as ``hybrid_inverter.core.step`` (the
switching law with sign(0) = +1, the exact ZOH plant update, the oscillator rotation, the
switch count, the peak current and the error over the tracking window), written from
scratch here, so the benchmark compares the project's engines with code a user could write:

* ``numpy_loop``: a Python loop over time, NumPy arrays over systems.
* ``vmap_scan``: ``jax.vmap`` of a one-system step inside ``lax.scan`` over time, jitted.
* ``blocked_numba``: a numba kernel, ``prange`` over blocks of 32 systems, the time loop
  outside and the 32 lanes inside, each lane's state in local arrays (it also keeps the
  window's sum of squared errors, as the engines do for the RMS error).
* ``lean_numba``: the same kernel keeping one running max of |e| over the window and
  nothing else (no switch count, no peak, no RMS): the floor for a run that asks only for
  the tracking error.
* ``lean_numba_fast``: the lean kernel compiled with fast-math (the flags of the engine's
  ``precision = fast``: FMA contraction, reassociation, reciprocals, no signed zeros): the
  floor for a fast run.

Every peer returns the final tracking error and switch counts (the lean kernel: None), which
the benchmark checks against the reference engine.

The numba peers run on numba's OpenMP threads, which by default spin for a while after each
call (libgomp's active wait).  Timed in turns with an engine, the spinning threads took the
engine's CPU on a 2-vCPU machine: the engine computing only the tracking error measured 1.5
to 2.0x the lean kernel alternating with it, 1.0 to 1.1x with passive waiting.  So the
peers wait passively (``OMP_WAIT_POLICY=passive``, read when libgomp starts, unless the
caller has set it), as the engines' own threads do.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "passive")  # before numba starts OpenMP

import numba as nb  # noqa: E402
import numpy as np

from hybrid_inverter.core.step import K_WIN

__all__ = ["PEERS", "coefficient_rows"]

LANES = 32
#: a11 a12 a21 a22 b1 b2 of the ZOH, the rotation, and the switching function's g1 g2 h1
_K = ("Ad0_0", "Ad0_1", "Ad1_0", "Ad1_1", "Bd0", "Bd1")
_X = ("cos", "sin")
_G = ("g0", "g1", "h1")


def coefficient_rows(prog):
    """(12, n) float64 coefficients of a 2-state program, n_end and k_win as NumPy arrays."""
    rows = ([prog.k(f) for f in _K] + [prog.x(f) for f in _X] + [prog.k(f) for f in _G]
            + [prog.x("h2")])
    return (np.stack([np.asarray(r, np.float64) for r in rows]),
            np.asarray(prog.n_end, np.int64), np.asarray(prog.E[K_WIN], np.int64))


def _initial(prog):
    return [np.array(prog.x(f), np.float64) for f in ("x0", "x1", "z1", "z2")]


def numpy_loop(c, s, n_steps):
    """``c``, ``s``: the program (twice: the peers' old call shape)."""
    K, n_end, k_win = coefficient_rows(c)
    a11, a12, a21, a22, b1, b2, cw, sw, g1, g2, h1, h2 = K
    v, i, z1, z2 = _initial(s)
    u_prev = np.where(g1 * v + g2 * i - (h1 * z1 + h2 * z2) >= 0, -1.0, 1.0)
    n_sw = np.zeros(v.shape, np.int64)
    peak = np.zeros_like(v)
    err = np.zeros_like(v)
    for k in range(n_steps):
        u = np.where(g1 * v + g2 * i - (h1 * z1 + h2 * z2) >= 0, -1.0, 1.0)
        act = k < n_end
        n_sw += act & (u != u_prev)
        peak = np.where(act, np.maximum(peak, np.abs(i)), peak)
        err = np.where(act & (k >= k_win), np.maximum(err, np.abs(v - z1)), err)
        v, i = (np.where(act, a11 * v + a12 * i + b1 * u, v),
                np.where(act, a21 * v + a22 * i + b2 * u, i))
        z1, z2 = np.where(act, cw * z1 + sw * z2, z1), np.where(act, cw * z2 - sw * z1, z2)
        u_prev = np.where(act, u, u_prev)
    return np.maximum(err, np.abs(v - z1)), n_sw


_SCAN = {}


def _scan_runner(n_steps):
    import jax
    import jax.numpy as jnp
    from jax import lax

    def one(k_row, ne, kw, x0):
        a11, a12, a21, a22, b1, b2, cw, sw, g1, g2, h1, h2 = k_row

        def body(x, k):
            v, i, z1, z2, up, nsw, pk, er = x
            u = jnp.where(g1 * v + g2 * i - (h1 * z1 + h2 * z2) >= 0, -1.0, 1.0)
            act = k < ne
            nsw = nsw + (act & (u != up)).astype(jnp.int64)
            pk = jnp.where(act, jnp.maximum(pk, jnp.abs(i)), pk)
            er = jnp.where(act & (k >= kw), jnp.maximum(er, jnp.abs(v - z1)), er)
            v2 = jnp.where(act, a11 * v + a12 * i + b1 * u, v)
            i2 = jnp.where(act, a21 * v + a22 * i + b2 * u, i)
            z1n = jnp.where(act, cw * z1 + sw * z2, z1)
            z2n = jnp.where(act, cw * z2 - sw * z1, z2)
            return (v2, i2, z1n, z2n, jnp.where(act, u, up), nsw, pk, er), None

        v, i, z1, z2 = x0
        up = jnp.where(g1 * v + g2 * i - (h1 * z1 + h2 * z2) >= 0, -1.0, 1.0)
        zero = jnp.zeros((), jnp.float64)
        x, _ = lax.scan(body, (v, i, z1, z2, up, jnp.zeros((), jnp.int64), zero, zero),
                        jnp.arange(n_steps, dtype=jnp.int64))
        return jnp.maximum(x[7], jnp.abs(x[0] - x[2])), x[5]

    return jax.jit(jax.vmap(one, in_axes=(1, 0, 0, 0)))


def vmap_scan(c, s, n_steps):
    import jax
    import jax.numpy as jnp

    if n_steps not in _SCAN:  # compiled once per horizon, like a user's jitted function
        _SCAN[n_steps] = _scan_runner(n_steps)
    K, n_end, k_win = coefficient_rows(c)
    x0 = tuple(jnp.asarray(a) for a in _initial(s))
    err, nsw = jax.block_until_ready(
        _SCAN[n_steps](jnp.asarray(K), jnp.asarray(n_end), jnp.asarray(k_win), x0))
    return np.asarray(err), np.asarray(nsw)


@nb.njit(inline="always")
def _load_lanes(K, n_end, k_win, X0, lo, m, k_, x, ne, kw):  # pragma: no cover
    """A block's coefficients, v, i, z1, z2 and horizons into its local arrays."""
    for j in range(LANES):
        q = lo + min(j, m - 1)
        for r in range(12):
            k_[r, j] = K[r, q]
        for r in range(4):
            x[r, j] = X0[r, q]
        ne[j] = n_end[q]
        kw[j] = k_win[q]


@nb.njit(inline="always")
def _decide_lane(k_, x, j):  # pragma: no cover
    """Lane j's v, i, z1, z2 and the law's decision u = -sign(sigma) (sign(0) = +1)."""
    v = x[0, j]
    i = x[1, j]
    z1 = x[2, j]
    z2 = x[3, j]
    sig = k_[8, j] * v + k_[9, j] * i - (k_[10, j] * z1 + k_[11, j] * z2)
    return v, i, z1, z2, -1.0 if sig >= 0 else 1.0


@nb.njit(inline="always")
def _advance_lane(k_, x, j, v, i, z1, z2, u, act):  # pragma: no cover
    """The ZOH plant and the oscillator rotation of lane j (frozen where not act)."""
    vn = k_[0, j] * v + k_[1, j] * i + k_[4, j] * u
    i_n = k_[2, j] * v + k_[3, j] * i + k_[5, j] * u
    z1n = k_[6, j] * z1 + k_[7, j] * z2
    z2n = k_[6, j] * z2 - k_[7, j] * z1
    x[0, j] = vn if act else v
    x[1, j] = i_n if act else i
    x[2, j] = z1n if act else z1
    x[3, j] = z2n if act else z2


@nb.njit(parallel=True, cache=True)
def _blocked_kernel(K, n_end, k_win, X0, n_steps, err_out, nsw_out):  # pragma: no cover
    n = K.shape[1]
    for blk in nb.prange((n + LANES - 1) // LANES):
        lo = blk * LANES
        m = min(LANES, n - lo)
        k_ = np.empty((12, LANES))
        x = np.empty((9, LANES))  # v, i, z1, z2, u_prev, n_switch, peak, err, err^2
        ne = np.empty(LANES, np.int64)
        kw = np.empty(LANES, np.int64)
        _load_lanes(K, n_end, k_win, X0, lo, m, k_, x, ne, kw)
        for j in range(LANES):
            sig = (k_[8, j] * x[0, j] + k_[9, j] * x[1, j]
                   - (k_[10, j] * x[2, j] + k_[11, j] * x[3, j]))
            x[4, j] = -1.0 if sig >= 0 else 1.0
            for r in range(5, 9):
                x[r, j] = 0.0
        for k in range(n_steps):
            for j in range(LANES):
                v, i, z1, z2, u = _decide_lane(k_, x, j)
                act = k < ne[j]
                x[5, j] += 1.0 if (act and u != x[4, j]) else 0.0
                ai = abs(i)
                x[6, j] = ai if (act and ai > x[6, j]) else x[6, j]
                e = v - z1
                ae = abs(e)
                inw = act and k >= kw[j]
                x[7, j] = ae if (inw and ae > x[7, j]) else x[7, j]
                x[8, j] = x[8, j] + e * e if inw else x[8, j]
                _advance_lane(k_, x, j, v, i, z1, z2, u, act)
                x[4, j] = u if act else x[4, j]
        for j in range(m):
            err_out[lo + j] = max(x[7, j], abs(x[0, j] - x[2, j]))
            nsw_out[lo + j] = x[5, j]


def blocked_numba(c, s, n_steps):
    K, n_end, k_win = coefficient_rows(c)
    X0 = np.ascontiguousarray(np.stack(_initial(s)))
    err = np.empty(K.shape[1])
    nsw = np.empty(K.shape[1])
    _blocked_kernel(np.ascontiguousarray(K), n_end, k_win, X0, n_steps, err, nsw)
    return err, nsw.astype(np.int64)


@nb.njit(parallel=True, cache=True)
def _lean_kernel(K, n_end, k_win, X0, n_steps, err_out):  # pragma: no cover
    n = K.shape[1]
    for blk in nb.prange((n + LANES - 1) // LANES):
        lo = blk * LANES
        m = min(LANES, n - lo)
        k_ = np.empty((12, LANES))
        x = np.empty((5, LANES))  # v, i, z1, z2, max |e|
        ne = np.empty(LANES, np.int64)
        kw = np.empty(LANES, np.int64)
        _load_lanes(K, n_end, k_win, X0, lo, m, k_, x, ne, kw)
        for j in range(LANES):
            x[4, j] = 0.0
        for k in range(n_steps):
            for j in range(LANES):
                v, i, z1, z2, u = _decide_lane(k_, x, j)
                act = k < ne[j]
                ae = abs(v - z1)
                x[4, j] = ae if (act and k >= kw[j] and ae > x[4, j]) else x[4, j]
                _advance_lane(k_, x, j, v, i, z1, z2, u, act)
        for j in range(m):
            err_out[lo + j] = max(x[4, j], abs(x[0, j] - x[2, j]))


def lean_numba(c, s, n_steps, kernel=_lean_kernel):
    """Returns the tracking error (and no switch counts: None)."""
    K, n_end, k_win = coefficient_rows(c)
    X0 = np.ascontiguousarray(np.stack(_initial(s)))
    err = np.empty(K.shape[1])
    kernel(np.ascontiguousarray(K), n_end, k_win, X0, n_steps, err)
    return err, None


#: The lean kernel with fast-math: the fast arithmetic's flags (written here as a user
#: would, not imported: numba's fastmath=True would also assume no NaN and no inf)
_lean_fast_kernel = nb.njit(parallel=True, cache=True,
                            fastmath={"contract", "reassoc", "arcp", "nsz"})(
    _lean_kernel.py_func)


def lean_numba_fast(c, s, n_steps):
    """:func:`lean_numba` with fast-math."""
    return lean_numba(c, s, n_steps, _lean_fast_kernel)


PEERS = {"numpy_loop": numpy_loop, "vmap_scan": vmap_scan, "blocked_numba": blocked_numba,
         "lean_numba": lean_numba, "lean_numba_fast": lean_numba_fast}
