"""The reference engine: the step of :mod:`hybrid_inverter.core.step` traced by JAX, rows as
vectors.

Every row of ``K``, ``X``, ``E`` is a vector over the batch, so the scalar step applied to
:class:`~hybrid_inverter.core.step.Rows` advances every system at once (what ``vmap`` of the step
would do); a ``lax.fori_loop`` runs the samples of a span.  With a control hook (a layer's,
at the multiples of M), the loop is (advance to the next multiple) then (control, advance M
samples) per period: no branch per sample.  :func:`run_rows` and
:func:`record_rows` (a trace recorded from inside the loop) are also the body of the Pallas
engine.
"""

from __future__ import annotations

from functools import cache, partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ...core.step import (
    JAX_OPS,
    TRACE_AFTER,
    Layout,
    Rows,
    is_ref,
    make_step,
    stack_blocks,
    trace_rows,
    unstack_blocks,
)
from ...model.params import register_pytrees
from ...util import x64 as _x64  # noqa: F401

__all__ = ["run_rows", "record_rows", "prepare", "sharded", "Cell"]

register_pytrees()  # JAX is loaded: Params records are PyTrees from here on


@cache
def _steps(layout: Layout, window: bool):
    return make_step(layout, JAX_OPS, window)


class Cell:
    """A row an engine keeps in memory instead of in the loop's carry (the Pallas kernel's
    coefficients, and the state rows the sample's step never writes:
    :func:`~hybrid_inverter.core.step.advance_writes`): read and written where the step at
    sample k uses it."""

    __slots__ = ()

    def load(self, k):  # pragma: no cover - an engine's own kind says how
        raise NotImplementedError

    def store(self, k, value):  # pragma: no cover
        raise NotImplementedError


class _Rows(Rows):
    """:class:`~hybrid_inverter.core.step.Rows` as the step at sample ``k`` sees them: a
    :class:`Cell` is read and written there, any other row is a value."""

    __slots__ = ("k",)

    def __init__(self, rows, k=None):
        super().__init__(rows)
        self.k = k

    def at(self, k):
        """The same rows (one list: what the step writes stays in them) at sample k."""
        view = object.__new__(_Rows)
        view.rows, view.k = self.rows, k
        return view

    def __getitem__(self, index):
        row = self.rows[index[0]]
        return row.load(self.k) if isinstance(row, Cell) else row

    def __setitem__(self, index, value):
        row = self.rows[index[0]]
        if isinstance(row, Cell):
            row.store(self.k, value)
        else:
            self.rows[index[0]] = value


def _carried(X) -> tuple[int, ...]:
    """The rows of ``X`` a loop carries: every row (the step has no scratch rows), a block
    as one array (:func:`~hybrid_inverter.core.step.stack_blocks`), but not the rows a block
    absorbed (None), a block the Pallas kernel keeps in memory (a reference, changed in
    place) nor a :class:`Cell`."""
    return tuple(i for i, row in enumerate(X)
                 if row is not None and not is_ref(row) and not isinstance(row, Cell))


def _join(X_all, kept, values) -> list:
    """``X_all`` with the carried rows ``kept`` replaced by ``values``."""
    rows = list(X_all)
    for i, value in zip(kept, values, strict=True):
        rows[i] = value
    return rows


def _wrap(fn, layout, K, X_all):
    kept = _carried(X_all)

    def body(kk, carry):
        X, E = _Rows(_join(X_all, kept, carry[0])).at(kk), Rows(carry[1])
        fn(K.at(kk), X, E, None, kk)
        return tuple(X.rows[i] for i in kept), tuple(E.rows)

    return body, kept


def run_rows(layout: Layout, M: int, window: bool, K, X, E, k0, k1, spill=None):
    """Samples k0 .. k1 - 1 of rows ``X``, ``E`` (tuples of vectors, the blocks of ``X``
    stacked: :func:`~hybrid_inverter.core.step.stack_blocks`); ``K`` a tuple too.  A row
    of either may be a :class:`Cell` (the Pallas kernel's).

    ``spill`` (the Pallas kernel's: a :class:`Cell` or None per row of ``X``): the carried
    rows with a cell wait in it over each control hook, stored before it and loaded after
    it (the hook sees them there), so that the hook's work, once a control period, does
    not add its registers to those the samples' state holds (the same numbers).
    """
    Kr = _Rows(K)
    advance, control = _steps(layout, window)
    adv, kept = _wrap(advance, layout, Kr, X)
    carry = (tuple(X[i] for i in kept), tuple(E))
    out = _loop(layout, M, adv, control, Kr, X, carry, k0, k1, spill)
    return tuple(_join(X, kept, out[0])), out[1]


def _spilled(control, layout, K, X_all, spill):
    """The control hook as a step of the loop's carry (:func:`_wrap`), the carried rows
    with a cell in ``spill`` moved into it over the hook (:func:`run_rows`)."""
    kept = _carried(X_all)
    cells = {i: spill[i] for i in kept if spill[i] is not None} if spill else {}
    if not cells:
        return _wrap(control, layout, K, X_all)[0]
    inner, inside = _wrap(control, layout, K, [cells.get(i, r) for i, r in enumerate(X_all)])

    def body(kk, carry):
        values = dict(zip(kept, carry[0], strict=True))
        for i, cell in cells.items():
            cell.store(kk, values[i])
        X, E = inner(kk, (tuple(values[i] for i in inside), carry[1]))
        values.update(zip(inside, X, strict=True))
        for i, cell in cells.items():
            values[i] = cell.load(kk)
        return tuple(values[i] for i in kept), E

    return body


def _loop(layout, M, adv, control, Kr, X, carry, k0, k1, spill=None):
    if control is None:  # no layer with a control hook
        return lax.fori_loop(k0, k1, adv, carry)
    ctl = _spilled(control, layout, Kr, X, spill)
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


def sharded(x, mesh):
    """``x`` (a row ``(n,)`` or a block of rows ``(size, n)``) on the devices of ``mesh``,
    its systems (the last axis) split over the mesh's axis ``systems``: how the xla and
    the Pallas engines place a batch on several devices."""
    P = jax.sharding.PartitionSpec
    spec = P("systems") if np.ndim(x) == 1 else P(None, "systems")
    return jax.device_put(x, jax.sharding.NamedSharding(mesh, spec))


class _Runner:
    """One group of systems (one control period M) on the device(s) between spans."""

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

            def place(x):
                if x is None:
                    return None
                x = np.asarray(x)
                if pad:
                    x = np.concatenate([x, np.repeat(x[..., -1:], pad, axis=-1)], axis=-1)
                return sharded(x, mesh)
        else:
            def place(x):
                return None if x is None else jnp.asarray(x)
        self.K = tuple(place(r) for r in K)
        # a block of rows (a ring) is one (size, n) array throughout: the compiled span
        # takes as many arguments whatever its size
        self.X = tuple(place(r) for r in stack_blocks(layout, np.asarray(X)))
        self.E = tuple(place(r) for r in E)

    def span(self, a: int, b: int, window: bool) -> None:
        self.X, self.E = _span(self.K, self.X, self.E, jnp.int64(a), jnp.int64(b),
                               layout=self.layout, M=self.M, window=window)

    def record(self, a: int, b: int, window: bool, every: int, out: np.ndarray) -> None:
        self.X, self.E, T = _record(self.K, self.X, self.E, jnp.int64(a), jnp.int64(b),
                                    jnp.int64(every), layout=self.layout, M=self.M,
                                    window=window, n_s=slots(b - a, every))
        out[...] = np.asarray(T[:out.shape[0], :, :self.n])  # only the slots used leave

    def result(self):
        return (np.stack([np.asarray(r)[:self.n] for r in unstack_blocks(self.layout, self.X)]),
                np.stack([np.asarray(r)[:self.n] for r in self.E]))


def prepare(layout, M, K, X, E) -> _Runner:
    """A runner for one group (see :func:`hybrid_inverter.sim.engines.integrate`)."""
    return _Runner(layout, M, K, X, E)


# -- traces -----------------------------------------------------------------------------------

def record_rows(layout: Layout, M: int, window: bool, K, X, E, a, b, every, n_s: int, put, T,
                spill=None):
    """:func:`run_rows` over samples a .. b - 1, recording at the multiples of ``every``.

    The s-th multiple k in [a, b) gets ``T = put(T, s, values)``: the rows of
    :func:`~hybrid_inverter.core.step.trace_rows` before the step at k, then u after it.  The
    loop runs ``n_s`` (static) slots; slots past b run no samples (their values are
    discarded by the caller).  Returns ``(X, E, T)``.
    """
    idx = tuple(layout.x[r] for r in trace_rows(layout))
    UP = layout.x[TRACE_AFTER]
    f = (a + every - 1) // every * every
    X, E = run_rows(layout, M, window, K, X, E, a, jnp.minimum(f, b), spill)
    kept = _carried(X)

    def slot(s, carry):
        Xc, E, T = carry
        X = tuple(_join(X0, kept, Xc))
        k = f + s * every
        sample = tuple(_Rows(X).at(k)[r, None] for r in idx)
        X, E = run_rows(layout, M, window, K, X, E, k, jnp.minimum(k + 1, b), spill)
        T = put(T, s, sample + (_Rows(X).at(k)[UP, None],))
        X, E = run_rows(layout, M, window, K, X, E, k + 1, jnp.minimum(k + every, b), spill)
        return tuple(X[i] for i in kept), E, T

    X0 = X
    Xc, E, T = lax.fori_loop(0, n_s, slot, (tuple(X[i] for i in kept), tuple(E), T))
    return tuple(_join(X0, kept, Xc)), E, T


def slots(b_minus_a: int, every: int) -> int:
    """A static number of trace slots that covers any span of this length: a power of two
    (spans of similar length share one compiled program; at most twice the slots used)."""
    need = -(-b_minus_a // every) + 1
    return 1 << (need - 1).bit_length()


@partial(jax.jit, static_argnames=("layout", "M", "window", "n_s"))
def _record(K, X, E, a, b, every, *, layout, M, window, n_s):
    T = jnp.zeros((n_s, len(trace_rows(layout)) + 1, K[0].shape[0]))

    def put(T, s, values):
        return lax.dynamic_update_index_in_dim(T, jnp.stack(values), s, axis=0)

    return record_rows(layout, M, window, K, X, E, a, b, every, n_s, put, T)
