"""The one definition of the sampled-data step, in scalar row form, for every engine.

At each sample t_k = k dt the controller measures x_k and the reference z_k, decides u_k
(:mod:`hybrid_inverter.core.law`), and holds it over [t_k, t_k + dt); the plant advances by the
exact ZOH update x_{k+1} = A_d x_k + B_d u_k and the reference by the exact rotation
z_{k+1} = [[c, s], [-s, c]] z_k.  The running metrics (:mod:`hybrid_inverter.core.metrics`) see
every sample.  A system is frozen once k reaches its own last sample.

A batch lives in three 2-D arrays, one column per system: ``K`` (coefficients), ``X`` (the
float state) and ``E`` (int64: the system's end, the window's first sample, a layer's
stop sample).  Rows are found by name through a :class:`Layout`, never by a literal
index.  The step is written for one column ``j`` in scalar arithmetic through an ``Ops``
namespace (select, abs, sqrt):

* numba compiles it with scalar ops and calls it per lane (``X[r, j]`` is an element);
* JAX traces it with ``jnp`` ops and :class:`Rows` views, whose ``X[r, j]`` is the whole row
  (every lane at once), for the xla and Pallas engines.

So there is one definition of the update; engines differ only in how they loop.

What the step knows: the plant of one or several inverters, each inverter's law, the
reference, the metrics.  Every feature on top (the law's variants, noise, the estimator,
droop, the parallel inverters' own results) is a layer of the layout
(:class:`hybrid_inverter.core.layer.Layer`): the step calls each layer's hooks in the layout's
order and names none of them.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cache, cached_property
from typing import Any

import numpy as np

from ..util import x64 as _x64  # noqa: F401
from . import law as law_mod
from . import metrics as metrics_mod
from .layer import chain, compose

__all__ = ["Layout", "Ops", "Rows", "NUMPY_OPS", "make_step", "E_ROWS", "END", "IO_NOISE",
           "K_WIN", "N_STOP", "K_PREV", "trace_rows", "TRACE_AFTER", "stack_blocks",
           "unstack_blocks", "make_decide", "make_output_current", "make_vdot", "VDOT",
           "CORE_SOURCES", "advance_writes", "event_writes", "inverse_amplitude"]

#: The int64 rows of ``E``: the system's end (its last sample N, or where a layer stopped
#: it), the tracking window's first sample, a layer's stop sample (else max), and
#: the first sample of the reference period before the window (the "previous" window).
E_ROWS = ("end", "k_win", "n_stop", "k_prev")
END, K_WIN, N_STOP, K_PREV = (E_ROWS.index(name)
                              for name in ("end", "k_win", "n_stop", "k_prev"))


@dataclass(frozen=True)
class Layout:
    """What a batch's loop carries: n plant states for ``inverters`` half-bridges (with or
    without ``lines`` to the load), the metrics, and the layers on top of the law
    (:class:`hybrid_inverter.core.layer.Layer` instances, in the registry's order).

    Static (hashable): one compiled program per layout.
    """

    n: int
    metrics: tuple[str, ...] = metrics_mod.DEFAULT
    #: half-bridges on the load: inverter q >= 1 has its own input column ``Bd{r}.{q}``,
    #: law rows (suffix ``.{q}``) and decision row ``u.{q}``
    inverters: int = 1
    #: the inverters have lines to the load: each its own capacitor node and line
    #: current, and the load's voltage a row of its own
    lines: bool = False
    layers: tuple = ()
    #: the plant's modes (a piecewise-linear load, :attr:`hybrid_inverter.model.plant.Load.modes`):
    #: mode m >= 1 has its own affine ZOH (rows ``Ad{r}_{c}@m``, ``Bd{r}@m``, ``Fd{r}@m``;
    #: inverter q >= 1's input column ``Bd{r}.{q}@m``)
    #: and guard ``G{m}_{c} . x > Gd{m}``; the first guard that holds at the sample picks
    #: the mode, none of them mode 0 (rows ``Ad{r}_{c}``, ``Bd{r}``)
    modes: int = 1
    #: the A_d entries zero in every system (:attr:`hybrid_inverter.model.plant.Load.pattern`):
    #: their terms are left out of the update (the rows stay, holding 0)
    zeros: tuple[tuple[int, int], ...] = ()
    #: the same for the modes after mode 0: ``(m, r, c)`` zero in mode m's A_d and its
    #: guard's column c (``(m, -1, c)``) for every system
    mode_zeros: tuple[tuple[int, int, int], ...] = ()

    def union(self, other: Layout) -> Layout:
        """A layout that can run both (scheduled runs: every segment shares one)."""
        if (self.metrics != other.metrics or self.inverters != other.inverters
                or self.lines != other.lines):
            raise ValueError("layouts differ in the metrics, the number of inverters or "
                             "their lines")
        mine = {type(layer): layer for layer in self.layers}
        theirs = {type(layer): layer for layer in other.layers}
        order = [type(layer) for layer in self.layers]
        order += [t for t in (type(layer) for layer in other.layers) if t not in mine]
        layers = tuple(mine[t].union(theirs[t]) if t in mine and t in theirs
                       else mine.get(t, theirs.get(t)) for t in order)
        layers = tuple(sorted(layers, key=lambda layer: layer.rank))  # the registry's order
        n_load = max(self.n_load, other.n_load)
        n = self.n - self.n_load + n_load
        modes = max(self.modes, other.modes)
        zeros, mode_zeros = (), ()
        if self.zeros or other.zeros:  # zero in both (a smaller plant's padding is zero)
            def zero(lay):
                out = {(r, c) for r in range(n) for c in range(n)
                       if r >= lay.n_load or c >= lay.n_load} if not lay.parallel else set()
                return out | set(lay.zeros)
            zeros = tuple(sorted(zero(self) & zero(other)))
        if self.mode_zeros or other.mode_zeros:  # (a layout without mode m: all zero)
            def mode_zero(lay):
                out = set(lay.mode_zeros)
                for m in range(1, modes):
                    for r in range(-1, n):
                        out |= {(m, r, c) for c in range(n)
                                if m >= lay.modes or r >= lay.n or c >= lay.n}
                return out
            mode_zeros = tuple(sorted(mode_zero(self) & mode_zero(other)))
        return Layout(n, self.metrics, self.inverters, self.lines, layers, modes, zeros,
                      mode_zeros)

    def layer(self, kind):
        """The layout's layer of class ``kind`` (or a name), None if it has none."""
        for layer in self.layers:
            if (layer.name == kind) if isinstance(kind, str) else isinstance(layer, kind):
                return layer
        return None

    @property
    def parallel(self) -> bool:
        """Whether the circuit has several inverters, or lines."""
        return self.inverters > 1 or self.lines

    @cached_property
    def owned_metrics(self) -> tuple[str, ...]:
        """The registry's metrics a layer computes itself (the step leaves them out)."""
        return tuple(m for layer in self.layers for m in layer.owned_metrics(self))

    @cached_property
    def output_current(self) -> bool:
        """Whether the loop computes the inverters' output currents (an output metric of
        the window, or a layer that reads them)."""
        return (any(m in self.metrics for m in metrics_mod.OUTPUT_METRICS)
                or any(layer.needs_output_current(self) for layer in self.layers))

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
        """The row suffixes of the inverters after the first (``.1``, ...)."""
        return tuple(f".{q}" for q in range(1, self.inverters))

    @property
    def all_suffixes(self) -> tuple[str, ...]:
        """Every inverter's row suffix (``""`` for the first)."""
        return ("",) + self.suffixes

    @cached_property
    def k_rows(self) -> tuple[str, ...]:
        n = self.n
        rows = (tuple(f"Ad{r}_{c}" for r in range(n) for c in range(n))
                + tuple(f"Bd{r}" for r in range(n)) + law_mod.k_rows(n))
        for sfx in self.suffixes:
            rows += tuple(f"Bd{r}{sfx}" for r in range(n)) + law_mod.k_rows(n, sfx)
        for m in range(1, self.modes):  # each further mode's affine ZOH and its guard
            rows += (tuple(f"Ad{r}_{c}@{m}" for r in range(n) for c in range(n))
                     + tuple(f"{a}{r}@{m}" for a in ("Bd", "Fd") for r in range(n))
                     + tuple(f"Bd{r}{sfx}@{m}" for sfx in self.suffixes for r in range(n))
                     + tuple(f"G{m}_{c}" for c in range(n)) + (f"Gd{m}",))
        if self.output_current:  # each inverter's C, and v_C' (the continuous A's first)
            rows += tuple(f"C{q}" for q in range(self.inverters))
            if not self.lines:
                rows += tuple(f"dv{r}" for r in range(n))
                for m in range(1, self.modes):  # (each mode's, and its affine term)
                    rows += tuple(f"dv{r}@{m}" for r in range(n)) + (f"dvf@{m}",)
        return rows + tuple(r for layer in self.layers for r in layer.k_rows(self))

    @cached_property
    def x_rows(self) -> tuple[str, ...]:
        n = self.n
        # z_inv: 1 / |z|, kept by whatever rescales the reference (a scheduled amplitude, the
        # droop), so that a sample's phase z / |z| costs two products, no division; only
        # where a metric or a layer reads it (a row no one reads costs a kernel its copy)
        wanted = {r for name in self.metrics for r in metrics_mod.REGISTRY[name].reads}
        wanted.update(r for layer in self.layers for r in layer.reads(self))
        rows = tuple(f"x{r}" for r in range(n)) + ("z1", "z2", "cos", "sin")
        rows += ("z_inv",) if "z_inv" in wanted else ()
        for sfx in self.all_suffixes:
            rows += law_mod.x_rows(sfx)
        rows += tuple(f"u.{q}" for q in range(1, self.inverters))
        if self.output_current and not self.lines:
            rows += (VDOT,)
        for name in self.metrics:
            rows += metrics_mod.REGISTRY[name].rows
        return rows + tuple(r for layer in self.layers for r in layer.x_rows(self))

    @cached_property
    def blocks(self) -> tuple[tuple[int, int], ...]:
        """``(first, size)`` of each block of state rows the step indexes at run time (a
        layer's ring): consecutive rows, which the JAX engines keep as one array
        (:func:`stack_blocks`)."""
        return tuple((self.x[first], size) for layer in self.layers
                     for first, size in layer.blocks(self))

    @cached_property
    def k(self) -> dict[str, int]:
        return {name: i for i, name in enumerate(self.k_rows)}

    @cached_property
    def x(self) -> dict[str, int]:
        return {name: i for i, name in enumerate(self.x_rows)}

    @cached_property
    def key(self) -> str:
        """A short stable name of the layout (part of compiled kernels' names)."""
        text = repr((self.n, self.metrics, self.inverters, self.lines, self.layers)
                    + ((self.modes,) if self.modes > 1 else ())
                    + ((self.zeros,) if self.zeros else ())
                    + ((self.mode_zeros,) if self.mode_zeros else ()))
        return hashlib.sha256(text.encode()).hexdigest()[:10]

    @cached_property
    def sources(self) -> tuple[str, ...]:
        """Every file whose code the layout's step compiles: the core's and its layers'."""
        out = list(CORE_SOURCES)
        for layer in self.layers:
            out += [s for s in layer.sources() if s not in out]
        return tuple(out)


#: On one node, the row holding this sample's v_C' (the output currents need it).
VDOT = "vdot"
#: The row holding this sample's noise on a measured output current: a layer that adds
#: sensor noise writes it, a law that measures the output current reads it where present.
IO_NOISE = "noise_o_k"

#: The files of the core's code the step compiles (a layer adds its own,
#: :meth:`hybrid_inverter.core.layer.Layer.sources`; an engine its own file).
CORE_SOURCES = tuple(m.__file__ for m in (law_mod, metrics_mod)) + (
    __file__, __import__("hybrid_inverter.core.layer", fromlist=["Layer"]).__file__)


def inverse_amplitude(V) -> np.ndarray:
    """The row ``z_inv`` of a reference of amplitude ``V``: 1 / |V| (inf at 0: no phase, its
    metrics NaN), set wherever the host sets or rescales the reference (the droop's update
    sets it in the step)."""
    with np.errstate(divide="ignore"):
        return 1.0 / np.abs(np.asarray(V, np.float64))


def trace_rows(layout: Layout) -> tuple[str, ...]:
    """The state rows a trace records at a sample, before its step: the plant, the reference,
    the layers'.  Then :data:`TRACE_AFTER` after the step (the decision held from it)."""
    rows = tuple(f"x{r}" for r in range(layout.n)) + ("z1", "z2")
    return rows + tuple(r for layer in layout.layers for r in layer.trace_rows(layout))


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
    # no field says which engine executes: the step's control flow depends on its layout
    # alone (:func:`advance_writes` and :func:`event_writes` find the rows it writes by
    # running it once with NumPy's operations, for every engine)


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


def stack_blocks(layout: Layout, X: np.ndarray) -> list:
    """The rows of ``X`` (a 2-D array) as the JAX engines carry them: each of
    :attr:`Layout.blocks` as one ``(size, n)`` array at its first row, None in the rows it
    absorbed, the others as they are."""
    out = list(X)
    for first, size in layout.blocks:
        out[first] = X[first:first + size]
        out[first + 1:first + size] = [None] * (size - 1)
    return out


def unstack_blocks(layout: Layout, rows):
    """The inverse of :func:`stack_blocks`: every row a vector again."""
    out = list(rows)
    for first, size in layout.blocks:
        block = out[first]
        for s in range(size):
            out[first + s] = block[s]
    return out


def _chain(fns):
    """One metric update calling each of ``fns`` in turn."""
    return chain(fns, "X, j, act, v, i, z1, z2, u, up")


def metric_updates(layout: Layout, ops: Ops, window):
    """The loop metrics' updates of ``layout`` whose ``window`` is this one (False: every
    sample, the segment's metrics too; True: the tracking window, "previous": the period
    before it), as one function
    (the metrics a layer computes itself, :attr:`Layout.owned_metrics`, left out)."""
    fns = []
    for name in layout.metrics:
        if name in layout.owned_metrics:
            continue
        m = metrics_mod.REGISTRY[name]
        if m.update is not None and (m.every_sample if window is False
                                     else m.window == window):
            fns.append(m.update(m.row_map(layout.x), ops))
    return _chain(fns)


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
    lines += _mode_guards(layout, "K", "X")
    zero, mode_zero = set(layout.zeros), set(layout.mode_zeros)
    for r in range(n):
        terms = [f"K[{k[f'Ad{r}_{c}']}, j] * X[{x[f'x{c}']}, j]" for c in range(n)
                 if (r, c) not in zero]
        terms.append(f"K[{k[f'Bd{r}']}, j] * u")
        terms += [f"K[{k[f'Bd{r}.{q}']}, j] * X[{x[f'u.{q}']}, j]" for q in range(1, NQ)]
        lines.append(f"    y{r} = " + " + ".join(terms))
        for m in range(1, layout.modes):  # mode m's affine update, where its guard picks it
            terms = [f"K[{k[f'Ad{r}_{c}@{m}']}, j] * X[{x[f'x{c}']}, j]" for c in range(n)
                     if (m, r, c) not in mode_zero]
            terms.append(f"K[{k[f'Bd{r}@{m}']}, j] * u")
            terms += [f"K[{k[f'Bd{r}.{q}@{m}']}, j] * X[{x[f'u.{q}']}, j]"
                      for q in range(1, NQ)]
            terms.append(f"K[{k[f'Fd{r}@{m}']}, j]")
            lines.append(f"    y{r}_{m} = " + " + ".join(terms))
        for m in range(layout.modes - 1, 0, -1):
            lines.append(f"    y{r} = where(mode{m}, y{r}_{m}, y{r})")
    for r in range(n):
        lines.append(f"    X[{x[f'x{r}']}, j] = where(act, y{r}, X[{x[f'x{r}']}, j])")
    for q in range(1, NQ):
        U, UP = x[f"u.{q}"], x[f"u_prev.{q}"]
        lines.append(f"    X[{UP}, j] = where(act, X[{U}, j], X[{UP}, j])")
    namespace = {"where": ops.where, "not_": ops.not_}
    exec(compile("\n".join(lines), f"<plant of layout {layout.key}>", "exec"), namespace)
    return namespace["plant"]


def _mode_guards(layout: Layout, K: str, X: str) -> list[str]:
    """Lines setting ``mode1``, ``mode2``, ...: whether the sampled state is in that mode
    (its guard holds and no earlier one does), for a layout with modes."""
    n, x, k = layout.n, layout.x, layout.k
    out, before = [], ""
    zero = set(layout.mode_zeros)
    for m in range(1, layout.modes):
        terms = [f"{K}[{k[f'G{m}_{c}']}, j] * {X}[{x[f'x{c}']}, j]" for c in range(n)
                 if (m, -1, c) not in zero] or ["0.0"]
        guard = f"({' + '.join(terms)} > {K}[{k[f'Gd{m}']}, j])"
        out.append(f"    mode{m} = {guard}" if not before else
                   f"    mode{m} = {guard} & not_({before})")
        before = f"mode{m}" if not before else f"{before} | mode{m}"
    return out


def make_vdot(layout: Layout, ops: Ops):
    """``vdot(K, X, j)``: this sample's v_C' = A[0] x (from the ``dv`` rows) into the row
    :data:`VDOT`, once for every output current of the sample (on one node)."""
    x, k, n = layout.x, layout.k, layout.n
    XS = tuple(x[f"x{r}"] for r in range(n))
    DV = tuple(k[f"dv{r}"] for r in range(n))
    VD = x[VDOT]
    if layout.modes > 1:  # each mode's row and affine term, as the plant picks its mode
        lines = ["def vdot(K, X, j):"] + _mode_guards(layout, "K", "X")
        lines.append("    dv = " + " + ".join(f"K[{k[f'dv{r}']}, j] * X[{XS[r]}, j]"
                                             for r in range(n)))
        zero = set(layout.mode_zeros)
        for m in range(1, layout.modes):  # (the first row of mode m's A: its A_d's zeros)
            lines.append(f"    dv{m} = " + " + ".join(
                [f"K[{k[f'dv{r}@{m}']}, j] * X[{XS[r]}, j]" for r in range(n)
                 if (m, 0, r) not in zero] + [f"K[{k[f'dvf@{m}']}, j]"]))
        for m in range(layout.modes - 1, 0, -1):
            lines.append(f"    dv = where(mode{m}, dv{m}, dv)")
        lines.append(f"    X[{VD}, j] = dv")
        namespace = {"where": ops.where, "not_": ops.not_}
        exec(compile("\n".join(lines), f"<vdot of layout {layout.key}>", "exec"), namespace)
        return namespace["vdot"]

    def vdot(K, X, j):
        dv = K[DV[0], j] * X[XS[0], j]
        for r in range(1, n):
            dv = dv + K[DV[r], j] * X[XS[r], j]
        X[VD, j] = dv

    return vdot


def make_output_current(layout: Layout, ops: Ops):
    """``out_current(K, X, j, q)``: inverter q's output current, what it feeds past its own
    capacitor: its line's current with lines (a state), else i_Lq - C_q v_C' (v_C' the row
    :data:`VDOT`, set for the sample by :func:`make_vdot`)."""
    x, k = layout.x, layout.k
    NQ = layout.inverters
    if layout.lines:  # the output currents are the lines', states
        IO = tuple(x[f"x{layout.line_row(q)}"] for q in range(NQ))

        def out_current(K, X, j, q):
            return X[IO[q], j]
    else:
        IL = tuple(x[f"x{layout.current_row(q)}"] for q in range(NQ))
        CQ = tuple(k[f"C{q}"] for q in range(NQ))
        VD = x[VDOT]

        def out_current(K, X, j, q):
            return X[IL[q], j] - K[CQ[q], j] * X[VD, j]

    return out_current


def make_decide(layout: Layout, ops: Ops, sfx: str = ""):
    """``decide(K, X, j, kk, act) -> u``: inverter ``sfx``'s law at sample kk with every
    layer's measurement term, sigma filter and decision filter (:mod:`hybrid_inverter.core.law`)."""
    terms = [f for layer in layout.layers
             if (f := layer.make_measure_term(layout, ops, sfx)) is not None]
    sigmas = [f for layer in layout.layers
              if (f := layer.make_sigma(layout, ops, sfx)) is not None]
    switches = [f for layer in layout.layers
                if (f := layer.make_switch(layout, ops, sfx)) is not None]
    term = None
    if terms:
        term = terms[0] if len(terms) == 1 else _sum_terms(terms)
    return law_mod.make_decide(layout.k, layout.x, layout.n, ops, sfx, term=term,
                               sigma=compose(sigmas,
                                             "K, X, j, kk, act, sigma, s", "s"),
                               switch=compose(switches,
                                              "K, X, j, kk, act, s, u, up", "u"))


def _sum_terms(terms):
    namespace = {f"t{i}": t for i, t in enumerate(terms)}
    body = " + ".join(f"t{i}(K, X, j)" for i in range(len(terms)))
    exec(f"def term(K, X, j):\n    return {body}\n", namespace)
    return namespace["term"]


def make_step(layout: Layout, ops: Ops, window: bool):
    """``(advance, control)`` for ``layout``: the sample's step, and the layers' control
    hook.

    ``advance(K, X, E, j, k)`` runs sample k of column j.  ``control`` (None without a
    layer that has one) runs before it at the control period's samples (k a positive
    multiple of the system's M).  ``window`` False leaves out the windows' bookkeeping (for
    spans before the earliest window, the previous period's).
    """
    n, x = layout.n, layout.x
    where = ops.where
    XS = tuple(x[f"x{r}"] for r in range(n))
    Z1, Z2, COS, SIN, UP = x["z1"], x["z2"], x["cos"], x["sin"], x["u_prev"]
    decide = make_decide(layout, ops)[1]
    NQ = layout.inverters
    OTHERS = NQ > 1
    # the other inverters' decisions into rows u.q (before the plant's update)
    others = chain([_decision(make_decide(layout, ops, sfx)[1], x[f"u{sfx}"])
                    for sfx in layout.suffixes], "K, X, E, j, kk")
    always = metric_updates(layout, ops, window=False)
    nothing = _chain([])
    in_window = metric_updates(layout, ops, window=True) if window else nothing
    in_prev = metric_updates(layout, ops, window="previous") if window else nothing
    hooks = [(f, layer) for layer in layout.layers
             if (f := layer.make_measure(layout, ops)) is not None]
    measure = chain([f for f, _ in hooks], "K, X, E, j, kk")
    sample = chain([f for layer in layout.layers
                    if (f := layer.make_sample(layout, ops, window)) is not None],
                   "K, X, E, j, kk")
    after = chain([f for layer in layout.layers
                   if (f := layer.make_after(layout, ops)) is not None], "K, X, E, j, kk")
    MEASURE = bool(hooks)
    VLOAD = XS[layout.load_voltage_row]
    # the output currents (v_C' once per sample, on one node): every sample where a layer
    # reads them, else in the window for the window's output metrics
    EVERY = any(layer.needs_output_current(layout) is True for layer in layout.layers)
    VDOT_ON = layout.output_current and not layout.lines and (window or EVERY)
    vdot = make_vdot(layout, ops) if VDOT_ON else _no_vdot
    # the window's metrics see the first inverter's output current (past its capacitor)
    IO = window and layout.output_current
    out_current = make_output_current(layout, ops) if IO else _no_current
    plant = make_plant(layout, ops)

    def advance(K, X, E, j, kk):
        act = kk < E[END, j]
        up = X[UP, j]
        if VDOT_ON:  # this sample's v_C' (its output currents), before anything reads it
            vdot(K, X, j)
        if MEASURE:  # this sample's measurement, before the laws measure
            measure(K, X, E, j, kk)
        u = decide(K, X, j, kk, act)
        if OTHERS:  # the other inverters' decisions (rows u.q), from the state before the step
            others(K, X, E, j, kk)
        sample(K, X, E, j, kk)
        v = X[VLOAD, j]  # the load's voltage (v_C without lines)
        i = X[XS[1], j]
        z1 = X[Z1, j]
        z2 = X[Z2, j]
        always(X, j, act, v, i, z1, z2, u, up)
        io = i
        if IO:
            io = out_current(K, X, j, 0)
        in_window(X, j, act & (kk >= E[K_WIN, j]), v, io, z1, z2, u, up)
        in_prev(X, j, act & (kk >= E[K_PREV, j]) & (kk < E[K_WIN, j]), v, i, z1, z2, u, up)
        plant(K, X, j, u, act)
        cw = X[COS, j]
        sw = X[SIN, j]
        X[Z1, j] = where(act, cw * z1 + sw * z2, z1)
        X[Z2, j] = where(act, cw * z2 - sw * z1, z2)
        X[UP, j] = where(act, u, up)
        after(K, X, E, j, kk)

    controls = [f for layer in layout.layers
                if (f := layer.make_control(layout, ops, window)) is not None]
    control = chain(controls, "K, X, E, j, kk") if controls else None
    return advance, control


def _decision(dec, U):
    def decide(K, X, E, j, kk):
        X[U, j] = dec(K, X, j, kk, kk < E[END, j])

    return decide


def _no_vdot(K, X, j):
    return None


def _no_current(K, X, j, q):
    return 0.0


class _Writes(Rows):
    __slots__ = ("written",)

    def __init__(self, rows):
        super().__init__(rows)
        self.written = set()

    def __setitem__(self, index, value):
        self.written.add(index[0])
        super().__setitem__(index, value)


@cache
def _step_writes(layout: Layout, window: bool) -> tuple[frozenset[int], frozenset[int]]:
    """The rows of ``X`` that ``advance`` writes and the rows of ``E`` that ``advance`` or
    ``control`` writes, run once on idle NumPy rows."""
    advance, control = make_step(layout, NUMPY_OPS, window)
    K, X, E = idle_rows(layout)
    K, X, E = Rows(K), _Writes([np.array(r) for r in X]), _Writes(np.array(E))
    with np.errstate(all="ignore"):
        advance(K, X, E, None, np.zeros(1, np.int64))
        x_written = frozenset(X.written)
        if control is not None:
            control(K, X, E, None, np.ones(1, np.int64))
    return x_written, frozenset(E.written)


def advance_writes(layout: Layout, window: bool) -> frozenset[int]:
    """The rows of ``X`` the sample's step (``advance`` of :func:`make_step`) writes: found
    by running it once on idle NumPy rows.  The others change only in a control hook, if
    at all (an engine may keep them in memory instead of in its loop's carry)."""
    return _step_writes(layout, window)[0]


def event_writes(layout: Layout, window: bool) -> frozenset[int]:
    """The rows of ``E`` (:data:`E_ROWS`) the step writes, in ``advance`` or ``control``
    (the droop's stop: ``end`` and ``n_stop``); the others stay as the program set them
    (an engine may read them once and not write them back).  Found on idle rows, so a
    layer writes an event row unconditionally (``ops.where``: the step's control flow
    depends on its layout alone, never on a value or on the engine's ops)."""
    return _step_writes(layout, window)[1]


def decide_at(layout: Layout, K, X, E, k: int) -> np.ndarray:
    """The decision the law would take at sample ``k`` from the rows ``K``, ``X``, ``E``
    of ``layout`` (nothing changes): each layer's measurement, then the law."""
    _, decide = make_decide(layout, NUMPY_OPS)
    n = np.shape(K)[1]
    K, X, E = Rows(K), Rows([np.array(r) for r in X]), Rows(np.array(E))
    with np.errstate(invalid="ignore", over="ignore"):
        for layer in layout.layers:  # the measurement the law would take there
            measure = layer.make_measure(layout, NUMPY_OPS)
            if measure is not None:
                measure(K, X, E, None, np.full(n, k))
        return np.asarray(decide(K, X, None, k, np.zeros(n, bool)))


def idle_rows(layout: Layout, n: int = 1, samples: int = 4):
    """Rows ``K``, ``X``, ``E`` of ``n`` idle systems of ``layout`` (every value 0, run
    for ``samples`` samples): what an engine compiles and runs to see whether it works on
    this machine, without a program."""
    K = np.zeros((len(layout.k_rows), n))
    X = np.zeros((len(layout.x_rows), n))
    E = np.zeros((len(E_ROWS), n), np.int64)
    E[E_ROWS.index("end")] = samples
    E[E_ROWS.index("n_stop")] = np.iinfo(np.int64).max
    return K, X, E
