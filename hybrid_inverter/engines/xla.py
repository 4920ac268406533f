"""The reference engine: the step of :mod:`hybrid_inverter.step` traced by JAX, rows as vectors.

Every row of ``K``, ``X``, ``E`` is a vector over the batch, so the scalar step applied to
:class:`~hybrid_inverter.step.Rows` advances every system at once (what ``vmap`` of the step
would do); a ``lax.fori_loop`` runs the samples of a span.  With the droop layer, whose
update falls on multiples of M, the loop is (advance to the next multiple) then (update,
advance M samples) per period: no branch per sample.  :func:`run_rows` is also the body
of the Pallas engine.  Traces (samples recorded from inside the loop) run here.
"""

from __future__ import annotations

from functools import cache, partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .. import _x64  # noqa: F401
from ..step import JAX_OPS, Layout, Rows, make_step

__all__ = ["run_rows", "prepare", "record", "trace_rows"]


@cache
def _steps(layout: Layout, window: bool):
    return make_step(layout, JAX_OPS, window)


def _scratch(layout: Layout) -> tuple[int, ...]:
    """Rows the step writes before it reads them (the plant's new state): not carried."""
    return tuple(layout.x[f"y{r}"] for r in range(layout.n))


def _wrap(fn, layout, K, X_all):
    scratch = set(_scratch(layout))
    kept = tuple(i for i in range(len(X_all)) if i not in scratch)

    def body(kk, carry):
        rows = list(X_all)
        for i, value in zip(kept, carry[0], strict=True):
            rows[i] = value
        X, E = Rows(rows), Rows(carry[1])
        fn(K, X, E, None, kk)
        return tuple(X.rows[i] for i in kept), tuple(E.rows)

    return body, kept


def run_rows(layout: Layout, M: int, window: bool, K, X, E, k0, k1):
    """Samples k0 .. k1 - 1 of rows ``X``, ``E`` (tuples of vectors); ``K`` a tuple too."""
    Kr = Rows(K)
    advance, control = _steps(layout, window)
    adv, kept = _wrap(advance, layout, Kr, X)
    carry = (tuple(X[i] for i in kept), tuple(E))
    out = _loop(layout, M, adv, control, Kr, X, carry, k0, k1)
    rows = list(X)
    for i, value in zip(kept, out[0], strict=True):
        rows[i] = value
    return tuple(rows), out[1]


def _loop(layout, M, adv, control, Kr, X, carry, k0, k1):
    if not layout.droop:
        return lax.fori_loop(k0, k1, adv, carry)
    ctl, _ = _wrap(control, layout, Kr, X)
    first = jnp.minimum((k0 + M - 1) // M * M, k1)
    carry = lax.fori_loop(k0, first, adv, carry)

    def period(i, st):
        m = first + i * M
        st = ctl(m, st)
        return lax.fori_loop(m, jnp.minimum(m + M, k1), adv, st)

    return lax.fori_loop(0, (k1 - first + M - 1) // M, period, carry)


@partial(jax.jit, static_argnames=("layout", "M", "window"))
def _span(K, X, E, k0, k1, *, layout, M, window):
    return run_rows(layout, M, window, K, X, E, k0, k1)


class _Runner:
    """One group of systems (one droop period M) on the device(s) between spans."""

    def __init__(self, layout, M, K, X, E):
        self.layout, self.M = layout, M
        devices = jax.local_devices()
        n = K.shape[1]
        self.n = n
        if len(devices) > 1 and n >= len(devices):
            # shard the batch across every local device (each system is independent, so
            # the partitioned program computes exactly what one device would)
            pad = -n % len(devices)
            mesh = jax.sharding.Mesh(np.array(devices), ("systems",))
            sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("systems"))

            def place(x):
                x = np.asarray(x)
                if pad:
                    x = np.concatenate([x, np.repeat(x[-1:], pad)])
                return jax.device_put(x, sharding)
        else:
            def place(x):
                return jnp.asarray(x)
        self.K = tuple(place(r) for r in K)
        self.X = tuple(place(r) for r in X)
        self.E = tuple(place(r) for r in E)

    def span(self, a: int, b: int, window: bool) -> None:
        self.X, self.E = _span(self.K, self.X, self.E, jnp.int64(a), jnp.int64(b),
                               layout=self.layout, M=self.M, window=window)

    def result(self):
        return (np.stack([np.asarray(r)[:self.n] for r in self.X]),
                np.stack([np.asarray(r)[:self.n] for r in self.E]))


def prepare(layout, M, K, X, E) -> _Runner:
    """A runner for one group (see :func:`hybrid_inverter.engines.integrate`)."""
    return _Runner(layout, M, K, X, E)


# -- traces -----------------------------------------------------------------------------------

@partial(jax.jit, static_argnames=("layout", "M", "n_saves", "save_every", "rows"))
def _trace_block(K, X, E, k0, k_stop, *, layout, M, n_saves, save_every, rows):
    idx = tuple(layout.x[r] for r in rows)
    UP = layout.x["u_prev"]

    def save_interval(carry, m):
        k = k0 + m * save_every
        sample = tuple(carry[0][r] for r in idx)
        carry = run_rows(layout, M, True, K, carry[0], carry[1], k, k + 1)
        u = carry[0][UP]  # the decision held from sample k
        end = jnp.minimum(k + save_every, k_stop)
        carry = run_rows(layout, M, True, K, carry[0], carry[1], k + 1, end)
        return carry, sample + (u,)

    return lax.scan(save_interval, (tuple(X), tuple(E)), jnp.arange(n_saves, dtype=jnp.int64))


def trace_rows(layout: Layout) -> tuple[str, ...]:
    """The state rows a trace records (then u): the plant, the reference, the droop's."""
    rows = tuple(f"x{r}" for r in range(layout.n)) + ("z1", "z2")
    if layout.droop:
        rows += ("omega", "V_m", "P_f", "Q_f", "xv1", "xv2")
    return rows


def record(prog, *, save_every: int, k_start: int, k_stop: int, block_steps: int,
           progress=None, include_final: bool = True):
    """Advance ``prog`` from ``k_start`` to ``k_stop``, recording samples on the way.

    Samples are the k in [k_start, k_stop) that are multiples of ``save_every`` (the grid
    of a whole run, so segments of a scheduled run line up), then the last sample N
    itself (its u is the decision the law would take there) if ``include_final``.

    Returns:
        The program at ``k_stop`` and a trace: ``k`` (``(m,)``), each of
        :func:`trace_rows` and ``u`` (``(m, n)``).
    """
    from . import block_plan, groups_of, integrate

    lay = prog.layout
    first = -(-k_start // save_every) * save_every  # first recorded sample
    if first > k_start:  # reach the grid untraced
        prog = integrate(prog, engine="xla", k_start=k_start, k_stop=min(first, k_stop),
                         block_steps=block_steps, progress=progress)
    rows = trace_rows(lay)
    n_saves = max(0, -(-(k_stop - first) // save_every))
    n_blocks, per = block_plan(n_saves, max(1, block_steps // save_every))
    out = [np.zeros((n_saves, prog.n)) for _ in range(len(rows) + 1)]
    X, E = np.array(prog.X), np.array(prog.E)
    groups = groups_of(prog)
    for sel, M in groups:
        K = tuple(jnp.asarray(r) for r in prog.K[:, sel])
        carry = (tuple(jnp.asarray(r) for r in X[:, sel]),
                 tuple(jnp.asarray(r) for r in E[:, sel]))
        done = 0
        for _ in range(n_blocks if n_saves else 0):
            m = min(per, n_saves - done)
            k0 = first + done * save_every
            carry, rec = _trace_block(K, *carry, jnp.int64(k0), jnp.int64(k_stop), layout=lay,
                                      M=M, n_saves=per, save_every=save_every, rows=rows)
            for j, r in enumerate(rec):
                out[j][done:done + m, sel] = np.asarray(r)[:m]
            if progress is not None and len(groups) == 1:
                progress(min(k_stop, k0 + m * save_every) - min(k_stop, k0))
            done += m
        X[:, sel] = np.stack([np.asarray(r) for r in carry[0]])
        E[:, sel] = np.stack([np.asarray(r) for r in carry[1]])
    if n_saves and progress is not None and len(groups) > 1:
        progress(k_stop - first)
    prog = prog.replace(X=X, E=E)
    ks = [first + np.arange(n_saves, dtype=np.int64) * save_every]
    if include_final:
        final = [prog.x(r)[None] for r in rows] + [decide_at(lay, prog.K, prog.X, prog.E,
                                                              int(prog.n_end.max()))[None]]
        out = [np.concatenate([o, f]) for o, f in zip(out, final, strict=True)]
        ks.append(np.array([int(prog.n_end.max())], np.int64))
    trace = dict(zip(rows + ("u",), out, strict=True))
    trace["k"] = np.concatenate(ks)
    return prog, trace


def decide_at(layout: Layout, K, X, E, k: int) -> np.ndarray:
    """The decision the law would take at sample ``k`` (no state changes)."""
    from ..law import make_decide
    from ..step import NUMPY_OPS

    _, decide = make_decide(layout.k, layout.x, layout.n, layout.variants, NUMPY_OPS)
    Xr = Rows([np.array(r) for r in X])
    with np.errstate(invalid="ignore"):
        return np.asarray(decide(Rows(K), Xr, None, k, np.zeros(K.shape[1], bool)))
