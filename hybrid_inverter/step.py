"""The one definition of the sampled-data step, in scalar row form, for every engine.

At each sample t_k = k dt the controller measures x_k and the reference z_k, decides u_k
(:mod:`hybrid_inverter.law`), and holds it over [t_k, t_k + dt); the plant advances by the
exact ZOH update x_{k+1} = A_d x_k + B_d u_k and the reference by the exact rotation
z_{k+1} = [[c, s], [-s, c]] z_k.  The running metrics (:mod:`hybrid_inverter.metrics`) see
every sample.  A system is frozen once k reaches its own last sample.

A batch lives in three 2-D arrays, one column per system: ``K`` (coefficients), ``X`` (the
float state) and ``E`` (int64: the system's end, the window's first sample, the droop's
stop sample).  Rows are found by name through a :class:`Layout`, never by a literal
index.  The step is written for one column ``j`` in scalar arithmetic through an ``Ops``
namespace (select, abs, sqrt):

* numba compiles it with scalar ops and calls it per lane (``X[r, j]`` is an element);
* JAX traces it with ``jnp`` ops and :class:`Rows` views, whose ``X[r, j]`` is the whole row
  (every lane at once), for the xla and Pallas engines.

So there is one definition of the update; engines differ only in how they loop.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from . import _x64  # noqa: F401
from . import law as law_mod
from . import metrics as metrics_mod

__all__ = ["Layout", "Ops", "Rows", "NUMPY_OPS", "make_step", "E_ROWS", "END",
           "K_WIN", "N_STOP", "K_PREV", "trace_rows", "TRACE_AFTER", "stack_blocks",
           "unstack_blocks"]

#: The int64 rows of ``E``: the system's end (its last sample N, or where the droop
#: stopped it), the tracking window's first sample, the droop's stop sample (else max), and
#: the first sample of the reference period before the window (the "previous" window).
E_ROWS = ("end", "k_win", "n_stop", "k_prev")
END, K_WIN, N_STOP, K_PREV = (E_ROWS.index(name)
                              for name in ("end", "k_win", "n_stop", "k_prev"))


@dataclass(frozen=True)
class Layout:
    """What a batch's loop carries: n plant states, law variants, metrics, the droop layer,
    the load estimator's sums (:mod:`hybrid_inverter.estimator`).

    Static (hashable): one compiled program per layout.
    """

    n: int
    variants: law_mod.Variants = law_mod.Variants()
    metrics: tuple[str, ...] = metrics_mod.DEFAULT
    droop: bool = False
    estimator: bool = False
    #: half-bridges in parallel (:mod:`hybrid_inverter.parallel`): inverter q >= 1 has its
    #: own input column ``Bd{r}.{q}``, law rows (suffix ``.{q}``) and metric rows
    inverters: int = 1
    #: the parallel inverters have lines to the load: each its own capacitor node and
    #: line current, and the load's voltage a row of its own
    lines: bool = False

    def union(self, other: Layout) -> Layout:
        """A layout that can run both (scheduled runs: every segment shares one)."""
        if (self.droop != other.droop or self.metrics != other.metrics
                or self.inverters != other.inverters or self.lines != other.lines):
            raise ValueError("layouts differ in the droop layer, the metrics, the number "
                             "of inverters or their lines")
        n_load = max(self.n_load, other.n_load)
        return Layout(self.n - self.n_load + n_load, self.variants.union(other.variants),
                      self.metrics, self.droop, self.estimator or other.estimator,
                      self.inverters, self.lines)

    @property
    def parallel(self) -> bool:
        """Whether the loop carries :mod:`hybrid_inverter.parallel`'s rows (several
        inverters, or lines)."""
        return self.inverters > 1 or self.lines

    @property
    def inverter_metrics(self) -> tuple[str, ...]:
        """The registry's metrics that parallel inverters compute for the first inverter
        too, in :mod:`hybrid_inverter.parallel` (on its output current), not the step."""
        from .parallel import OUTPUT_METRICS

        return OUTPUT_METRICS if self.parallel else ()

    @property
    def n_load(self) -> int:
        """The states of the largest load's one-inverter circuit (2 for R, 3 for RL, RLC)."""
        N = self.inverters
        return self.n - (N - 1) - (2 * N if self.lines else 0)

    def current_row(self, q: int) -> int:
        """The plant state of inverter q's inductor current (x1 for the first; the others
        after the largest load's states)."""
        return 1 if q == 0 else self.n_load + q - 1

    def voltage_row(self, q: int) -> int:
        """The state of inverter q's capacitor voltage (x0 for the first; with lines the
        others after the currents, without them every inverter's is the node's, x0)."""
        return 0 if q == 0 or not self.lines else self.n_load + self.inverters + q - 2

    def line_row(self, q: int) -> int:
        """With lines: the state of inverter q's line current (its output current)."""
        return self.n_load + 2 * self.inverters - 2 + q

    @property
    def load_voltage_row(self) -> int:
        """The load's voltage: x0 (the node) without lines, its own row with them."""
        return self.n - 1 if self.lines else 0

    @property
    def suffixes(self) -> tuple[str, ...]:
        """The row suffixes of the parallel inverters after the first (``.1``, ...)."""
        return tuple(f".{q}" for q in range(1, self.inverters))

    @cached_property
    def k_rows(self) -> tuple[str, ...]:
        from . import droop, parallel

        n = self.n
        rows = (tuple(f"Ad{r}_{c}" for r in range(n) for c in range(n))
                + tuple(f"Bd{r}" for r in range(n)) + law_mod.k_rows(n, self.variants))
        for sfx in self.suffixes:
            rows += tuple(f"Bd{r}{sfx}" for r in range(n)) + law_mod.k_rows(
                n, self.variants, sfx)
        return (rows + (droop.k_rows(self) if self.droop else ())
                + (parallel.k_rows(self) if self.parallel else self.output_k_rows))

    @property
    def output_k_rows(self) -> tuple[str, ...]:
        """One inverter's rows for its output current i_L - C v_C' (the window's metrics see
        it, where the run has an output metric: ``power``): its C and v_C' as a row of the
        state (``dv{r}``: the continuous A's first)."""
        from .parallel import OUTPUT_METRICS

        if self.parallel or not any(m in self.metrics for m in OUTPUT_METRICS):
            return ()
        return ("C0",) + tuple(f"dv{r}" for r in range(self.n))

    @cached_property
    def x_rows(self) -> tuple[str, ...]:
        from . import droop, estimator, parallel

        n = self.n
        rows = (tuple(f"x{r}" for r in range(n)) + ("z1", "z2", "cos", "sin")
                + law_mod.x_rows(self.variants))
        for sfx in self.suffixes:
            rows += law_mod.x_rows(self.variants, sfx)
        for name in self.metrics:
            rows += metrics_mod.REGISTRY[name].rows
        return (rows + (droop.x_rows(self) if self.droop else ())
                + (estimator.X_ROWS if self.estimator else ())
                + (parallel.x_rows(self) if self.parallel else ()))

    @cached_property
    def blocks(self) -> tuple[tuple[int, int], ...]:
        """``(first, size)`` of each block of state rows the step indexes at run time (the
        delay's ring of sigma, each inverter's): consecutive rows, which the JAX engines
        keep as one array (:func:`stack_blocks`)."""
        out = []
        if self.variants.delay:
            for sfx in ("",) + self.suffixes:
                out.append((self.x[f"ring0{sfx}"], self.variants.delay))
        return tuple(out)

    @cached_property
    def k(self) -> dict[str, int]:
        return {name: i for i, name in enumerate(self.k_rows)}

    @cached_property
    def x(self) -> dict[str, int]:
        return {name: i for i, name in enumerate(self.x_rows)}

    @cached_property
    def key(self) -> str:
        """A short stable name of the layout (part of compiled kernels' names)."""
        text = repr((self.n, self.variants, self.metrics, self.droop, self.estimator,
                     self.inverters, self.lines))
        return hashlib.sha256(text.encode()).hexdigest()[:10]


def trace_rows(layout: Layout) -> tuple[str, ...]:
    """The state rows a trace records at a sample, before its step: the plant, the reference,
    the droop's.  Then :data:`TRACE_AFTER` after the step (the decision held from it)."""
    rows = tuple(f"x{r}" for r in range(layout.n)) + ("z1", "z2")
    if layout.droop:
        rows += ("omega", "V_m", "P_f", "Q_f", "xv1", "xv2")
        rows += tuple(f"{r}{sfx}" for sfx in layout.suffixes for r in ("omega", "V_m", "P_f",
                                                                       "Q_f"))
    return rows


#: The row a trace records after a sample's step: u_k, recorded as ``u``.
TRACE_AFTER = "u_prev"


@dataclass(frozen=True)
class Ops:
    """The scalar operations the step uses, for one way of executing it."""

    where: Any
    abs: Any
    sqrt: Any
    minimum: Any
    maximum: Any
    not_: Any
    log: Any
    cos: Any
    sin: Any
    u64: Any  # to uint64 (the noise's counter-based hash: wrapping integer arithmetic)
    f64: Any  # to float64
    i64: Any  # to int64 (a sample count held in a float row)
    rem: Any  # a % b for a >= 0, b > 0 (integers)
    #: ``ring_get(X, first, size, pos, j)``: row ``first + pos`` of a block of ``size``
    #: rows (:attr:`Layout.blocks`), ``pos`` per lane or one for all;
    #: ``ring_set(X, first, size, pos, j, value)`` writes it (``pos`` one for all lanes).
    #: numba indexes the rows; the JAX engines keep a block as one ``(size, n)`` array (or
    #: a Pallas reference), so the work is O(1) in ``size``.
    ring_get: Any = None
    ring_set: Any = None
    compile: Any = staticmethod(lambda f: f)  # numba: njit each piece


class Rows:
    """A list of row arrays indexed like a 2-D array: ``rows[r, j]`` is row r (any j)."""

    __slots__ = ("rows",)

    def __init__(self, rows):
        self.rows = list(rows)

    def __getitem__(self, index):
        return self.rows[index[0]]

    def __setitem__(self, index, value):
        self.rows[index[0]] = value


def _numpy_ring_get(X, first, size, pos, j):
    rows = np.stack(np.broadcast_arrays(*(X[first + s, j] for s in range(size))))
    pos = np.broadcast_to(np.asarray(pos, np.int64), rows.shape[1:])
    return np.take_along_axis(rows, pos[None], 0)[0]


def _numpy_ring_set(X, first, size, pos, j, value):
    for s in range(size):
        X[first + s, j] = np.where(np.asarray(pos) == s, value, X[first + s, j])


#: The step run on NumPy rows (setup, finish); ``JAX_OPS``, the step traced by JAX (xla and
#: Pallas engines), is made when first used (the numba engine never imports JAX).
NUMPY_OPS = Ops(where=np.where, abs=np.abs, sqrt=np.sqrt, minimum=np.minimum,
                maximum=np.maximum, not_=np.logical_not, log=np.log, cos=np.cos, sin=np.sin,
                u64=lambda a: np.asarray(a).astype(np.uint64),
                f64=lambda a: np.asarray(a).astype(np.float64),
                i64=lambda a: np.asarray(a).astype(np.int64),
                rem=lambda a, b: np.asarray(a) % b,
                ring_get=_numpy_ring_get, ring_set=_numpy_ring_set)


def is_ref(value) -> bool:
    """Whether ``value`` is a JAX reference (a Pallas kernel's buffer, read and written in
    place), not an array."""
    import jax

    try:
        return hasattr(jax.typeof(value), "inner_aval")  # an AbstractRef
    except TypeError:
        return False


def _jax_ops() -> Ops:
    import jax.numpy as jnp
    from jax import lax

    def ring_get(X, first, size, pos, j):
        block = X[first, j]  # (size, n): the block as one array (Rows holds it stacked)
        pos = jnp.asarray(pos, jnp.int64)
        if is_ref(block):
            from jax.experimental.pallas import triton as plt

            lane = jnp.arange(block.shape[1])
            return plt.load(block.at[jnp.broadcast_to(pos, lane.shape), lane])
        if pos.ndim == 0:
            return lax.dynamic_index_in_dim(block, pos, 0, keepdims=False)
        return jnp.take_along_axis(block, pos[None, :], axis=0)[0]

    def ring_set(X, first, size, pos, j, value):
        block = X[first, j]
        pos = jnp.asarray(pos, jnp.int64)
        if is_ref(block):
            from jax.experimental.pallas import triton as plt

            lane = jnp.arange(block.shape[1])
            plt.store(block.at[jnp.broadcast_to(pos, lane.shape), lane], value)
            return
        X[first, j] = lax.dynamic_update_index_in_dim(block, value, pos, 0)

    return Ops(where=jnp.where, abs=jnp.abs, sqrt=jnp.sqrt, minimum=jnp.minimum,
               maximum=jnp.maximum, not_=jnp.logical_not, log=jnp.log, cos=jnp.cos,
               sin=jnp.sin, u64=lambda a: jnp.asarray(a).astype(jnp.uint64),
               f64=lambda a: jnp.asarray(a).astype(jnp.float64),
               i64=lambda a: jnp.asarray(a).astype(jnp.int64),
               rem=lambda a, b: lax.rem(jnp.asarray(a, jnp.int64), jnp.int64(b)),
               ring_get=ring_get, ring_set=ring_set)


def __getattr__(name: str):
    if name == "JAX_OPS":
        ops = _jax_ops()
        globals()["JAX_OPS"] = ops
        return ops
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def stack_blocks(layout: Layout, rows):
    """``rows`` (a sequence of per-row vectors) with each of :attr:`Layout.blocks` as one
    ``(size, n)`` array at its first row and None in its other rows (how the JAX engines
    carry them)."""
    import jax.numpy as jnp

    out = list(rows)
    for first, size in layout.blocks:
        out[first] = jnp.stack(out[first:first + size])
        for r in range(first + 1, first + size):
            out[r] = None
    return out


def unstack_blocks(layout: Layout, rows):
    """The inverse of :func:`stack_blocks`: every row a vector again."""
    out = list(rows)
    for first, size in layout.blocks:
        block = out[first]
        for s in range(size):
            out[first + s] = block[s]
    return out


def _chain(fns, compile_):
    """One function calling each of ``fns`` in turn (numba cannot loop over functions)."""
    if not fns:
        def nothing(X, j, act, v, i, z1, z2, u, up):
            return None

        return compile_(nothing)
    first = fns[0]
    if len(fns) == 1:
        return first
    rest = _chain(fns[1:], compile_)

    def both(X, j, act, v, i, z1, z2, u, up):
        first(X, j, act, v, i, z1, z2, u, up)
        rest(X, j, act, v, i, z1, z2, u, up)

    return compile_(both)


def _no_layer(X, j, act, v):
    return None


def _no_draw(K, X, j, kk):
    return None


def _no_sums(X, j, act, v, i, z1, z2):
    return None


def _no_others(K, X, E, j, kk):
    return None


def metric_updates(layout: Layout, ops: Ops, window):
    """The loop metrics' updates of ``layout`` whose ``window`` is this one (False: every
    sample, True: the tracking window, "previous": the period before it), as one function
    (:attr:`Layout.inverter_metrics` of parallel inverters are
    :mod:`hybrid_inverter.parallel`'s)."""
    fns = []
    for name in layout.metrics:
        if name in layout.inverter_metrics:
            continue
        m = metrics_mod.REGISTRY[name]
        if m.update is not None and m.window == window:
            fns.append(ops.compile(m.update({r: layout.x[r] for r in m.rows}, ops)))
    return _chain(fns, ops.compile)


def make_plant(layout: Layout, ops: Ops):
    """``plant(K, X, j, u, act)``: the exact ZOH update x <- A_d x + B_d u of column j (u
    the first inverter's decision, the others' in rows ``u.q``, which become ``u_prev.q``),
    where ``act``.

    Written out as straight-line code (one sum per state, in the order A_d's columns, then
    each inverter's B_d column): a loop over states left in the step stops LLVM from
    vectorizing numba's loop over lanes once the body is large (eight inverters: nine
    states of seventeen terms each).  The same text runs on every engine.
    """
    n, x, k, NQ = layout.n, layout.x, layout.k, layout.inverters
    lines = ["def plant(K, X, j, u, act):"]
    for r in range(n):
        terms = [f"K[{k[f'Ad{r}_{c}']}, j] * X[{x[f'x{c}']}, j]" for c in range(n)]
        terms.append(f"K[{k[f'Bd{r}']}, j] * u")
        terms += [f"K[{k[f'Bd{r}.{q}']}, j] * X[{x[f'u.{q}']}, j]" for q in range(1, NQ)]
        lines.append(f"    y{r} = " + " + ".join(terms))
    for r in range(n):
        lines.append(f"    X[{x[f'x{r}']}, j] = where(act, y{r}, X[{x[f'x{r}']}, j])")
    for q in range(1, NQ):
        U, UP = x[f"u.{q}"], x[f"u_prev.{q}"]
        lines.append(f"    X[{UP}, j] = where(act, X[{U}, j], X[{UP}, j])")
    namespace = {"where": ops.where}
    exec(compile("\n".join(lines), f"<plant of layout {layout.key}>", "exec"), namespace)
    return ops.compile(namespace["plant"])


def make_step(layout: Layout, ops: Ops, window: bool):
    """``(advance, control)`` for ``layout``: the sample's step, and the droop's update.

    ``advance(K, X, E, j, k)`` runs sample k of column j.  ``control`` (None without droop)
    runs before it at the droop's update samples (k a positive multiple of M).  ``window``
    False leaves out the windows' bookkeeping (for spans before the earliest window, the
    previous period's).
    """
    from . import droop, estimator, noise

    n, x, k = layout.n, layout.x, layout.k
    where = ops.where
    XS = tuple(x[f"x{r}"] for r in range(n))
    Z1, Z2, COS, SIN, UP = x["z1"], x["z2"], x["cos"], x["sin"], x["u_prev"]
    _, decide = law_mod.make_decide(k, x, n, layout.variants, ops)
    decide = ops.compile(decide)
    always = metric_updates(layout, ops, window=False)
    nothing = _chain([], ops.compile)
    in_window = metric_updates(layout, ops, window=True) if window else nothing
    in_prev = metric_updates(layout, ops, window="previous") if window else nothing
    # the droop's boxcar (parallel inverters: each one's, in hybrid_inverter.parallel)
    acc = ops.compile(droop.make_accumulate(x, ops) if layout.droop and not layout.parallel
                      else _no_layer)
    # each parallel inverter's own reference oscillator, under droop
    own_refs = layout.suffixes if layout.droop else ()
    NREF = len(own_refs)
    # (index tuples numba can type: never read without own references)
    RZ1, RZ2, RC, RS = (tuple(x[f"{r}{sfx}"] for sfx in own_refs) or (0,)
                        for r in droop.REFERENCE_X)
    NOISE, EST = layout.variants.noise, layout.estimator
    draw = ops.compile(noise.make_draw(k, x, ops) if NOISE else _no_draw)
    est = ops.compile(estimator.make_accumulate(x, ops, NOISE) if EST else _no_sums)
    VLOAD = XS[layout.load_voltage_row]
    # the window's metrics see the output current (one inverter: i_L - C v_C')
    IO = window and bool(layout.output_k_rows)
    C0, DV = ((k["C0"], tuple(k[f"dv{r}"] for r in range(n))) if IO else (-1, (0,)))
    OTHERS = layout.parallel
    if OTHERS:  # the other inverters' laws, the per-inverter metrics (hybrid_inverter.parallel)
        from . import parallel

        others = parallel.make_others(layout, ops, window)
    else:
        others = ops.compile(_no_others)
    plant = make_plant(layout, ops)

    def advance(K, X, E, j, kk):
        act = kk < E[END, j]
        up = X[UP, j]
        if NOISE:  # this sample's measurement noise, before the law measures
            draw(K, X, j, kk)
        u = decide(K, X, j, kk, act)
        if OTHERS:  # their decisions (rows u.q) and metrics, from the state before the step
            others(K, X, E, j, kk)
        v = X[VLOAD, j]  # the load's voltage (v_C without lines)
        i = X[XS[1], j]
        z1 = X[Z1, j]
        z2 = X[Z2, j]
        if EST:
            est(X, j, act, v, i, z1, z2)
        always(X, j, act, v, i, z1, z2, u, up)
        io = i
        if IO:
            dv = K[DV[0], j] * X[XS[0], j]
            for r in range(1, n):
                dv = dv + K[DV[r], j] * X[XS[r], j]
            io = i - K[C0, j] * dv
        in_window(X, j, act & (kk >= E[K_WIN, j]), v, io, z1, z2, u, up)
        in_prev(X, j, act & (kk >= E[K_PREV, j]) & (kk < E[K_WIN, j]), v, i, z1, z2, u, up)
        plant(K, X, j, u, act)
        cw = X[COS, j]
        sw = X[SIN, j]
        X[Z1, j] = where(act, cw * z1 + sw * z2, z1)
        X[Z2, j] = where(act, cw * z2 - sw * z1, z2)
        for q in range(NREF):
            a1 = X[RZ1[q], j]
            a2 = X[RZ2[q], j]
            X[RZ1[q], j] = where(act, X[RC[q], j] * a1 + X[RS[q], j] * a2, a1)
            X[RZ2[q], j] = where(act, X[RC[q], j] * a2 - X[RS[q], j] * a1, a2)
        X[UP, j] = where(act, u, up)
        acc(X, j, act, v)

    control = droop.make_control(layout, ops, window) if layout.droop else None
    return ops.compile(advance), control
