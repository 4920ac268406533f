"""CPU engine: the step of :mod:`hybrid_inverter.core.step` compiled by numba, blocks of lanes.

XLA:CPU runs the vectorized step as one pass over memory per fused output, several
nanoseconds per system-step on a 2-vCPU machine; this kernel loads a block of ``LANES``
systems into local arrays, runs the whole span over them (the inner loop over lanes calls
the one step definition, compiled with scalar ops, and vectorizes), and writes them back
once.  Blocks run in parallel (``prange``); each system's arithmetic is independent of its
block mates, so results do not depend on the thread count, the batch or the block size.
A trace is recorded inside the same loop (a compile-time variant of the kernel).

The compiled kernels are cached on disk (``cache=True``).  numba checks only the stamp of
the file that calls it, so the kernels' names carry a hash of every file whose code they
compile (:func:`source_key`: this file, the core's modules and those the layout's layers
name, :attr:`hybrid_inverter.core.step.Layout.sources`) and of the layout: an edit of any of
them compiles afresh instead of serving a stale kernel.  The cache entries are
keyed on that name (not on numba's pickle of the closure, which differs in every process),
so a second process loads the kernels instead of compiling them.
"""

from __future__ import annotations

import numpy as np

from ...core.step import CORE_SOURCES, E_ROWS, TRACE_AFTER, Layout, Ops, make_step, trace_rows
from .spans import multiples

__all__ = ["available", "prepare", "cache_dir", "LANES", "lanes", "source_key", "sources"]

#: Systems per register block (four AVX-512 vectors of float64 per state field), at most.
LANES = 32
#: A block's rows (K, X, E of its lanes) are to fit this much of the L1 data cache: a
#: larger layout (several parallel inverters) runs fewer lanes per block (:func:`lanes`).
BLOCK_BYTES = 24 * 1024
#: ... and the rows it streams through (the delay's ring), in L2 (a slot written d samples
#: ago is read again: a ring of 2000 slots runs 16 lanes per block).
STREAM_BYTES = 256 * 1024


def lanes(layout) -> int:
    """Systems per block for ``layout``: :data:`LANES`, halved (down to 4) until the
    block's rows fit :data:`BLOCK_BYTES`.  The rows of a block the step indexes at run time
    (:attr:`~hybrid_inverter.core.step.Layout.blocks`, the delay's ring) do not count: a sample
    touches one of them, and they stream through the cache.  Results do not depend on it
    (each lane's arithmetic is its own)."""

    streamed = sum(size for _, size in layout.blocks)
    row_bytes = 8 * (len(layout.k_rows) + len(layout.x_rows) - streamed + len(E_ROWS))
    n = LANES
    while n > 4 and (n * row_bytes > BLOCK_BYTES or n * 8 * streamed > STREAM_BYTES):
        n //= 2
    return n


def sources(layout) -> tuple[str, ...]:
    """Every file whose code the kernels of ``layout`` compile: this engine's, the core's
    and its layers' (:attr:`hybrid_inverter.core.step.Layout.sources`: derived from what the
    layout holds, not a hand list)."""
    return (__file__,) + tuple(layout.sources)


_KEYS: dict[tuple[str, ...], str] = {}


def _snapshot() -> dict[str, bytes]:
    """The package's files a kernel compiles from (the core's, the layers', the engines'),
    as they are now: at import, beside the code Python has just imported from them."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    return {str(path): path.read_bytes() for folder in ("core", "layers", "sim/engines")
            for path in sorted((root / folder).glob("*.py"))}


#: What the kernels' keys hash for the package's own files: their text when the package
#: was imported, not when a kernel is first compiled (a file edited in between would key
#: the old code, which this process compiles, on the new text: a later process would load
#: the stale kernel).  Files outside the package (a layer registered from elsewhere) are
#: read at their first kernel.
_SOURCES = _snapshot()


def _hash(files: tuple[str, ...], length: int) -> str:
    import hashlib
    from pathlib import Path

    if (files, length) not in _KEYS:
        h = hashlib.sha256()
        for path in files:
            text = _SOURCES.get(str(Path(path).resolve()))
            h.update(text if text is not None else Path(path).read_bytes())
        _KEYS[files, length] = h.hexdigest()[:length]
    return _KEYS[files, length]


def _core() -> tuple[str, ...]:

    return (__file__,) + tuple(CORE_SOURCES)


def core_key() -> str:
    """A hash of this engine's file and the core's (:data:`hybrid_inverter.core.step.
    CORE_SOURCES`): the part of every kernel's name that every layout shares."""
    return _hash(_core(), 12)


def source_key(layout) -> str:
    """:func:`core_key` and a hash of the files of the layout's layers (part of every
    kernel's name, so numba's on-disk cache is keyed on all of its sources)."""
    core = set(_core())
    return core_key() + _hash(tuple(s for s in sources(layout) if s not in core), 8)


def available() -> bool:
    """Whether numba can be imported."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


_OPS: dict[bool, Ops] = {}
_SELECT = None

#: The fast arithmetic's LLVM flags (``precision = fast``): contract a * b + c into an FMA,
#: reassociate, reciprocals, no signed zeros.  Not the flags that assume no NaN or inf
#: (numba's fastmath=True has them): an overflow must stay visible in the state.
FAST = frozenset({"contract", "reassoc", "arcp", "nsz"})


def select():
    """``select(c, a, b)``: LLVM's ``select`` instruction (a if c else b, both evaluated).

    ``a if c else b`` compiles to a branch; LLVM sinks the computation of ``a`` into it
    when that is its only use, and a lane loop with a branch in it is not vectorized
    (two or more inverters: their bodies got large enough for that).  A select has no
    branch to sink into; the numbers are the same (both operands are computed either way).
    """
    global _SELECT
    if _SELECT is None:
        from numba.core import types
        from numba.extending import intrinsic

        @intrinsic
        def select_(typingctx, c, a, b):
            t = typingctx.unify_types(a, b)
            if t is None:
                return None

            def codegen(context, builder, signature, args):
                cv, av, bv = args
                return builder.select(context.cast(builder, cv, c, types.boolean),
                                      context.cast(builder, av, a, t),
                                      context.cast(builder, bv, b, t))

            return t(c, a, b), codegen

        _SELECT = select_
    return _SELECT


def ops(fast: bool = False):
    """The step's scalar operations, compiled for numba (with ``fast`` the fast
    arithmetic's flags, :data:`FAST`)."""
    if fast not in _OPS:
        import numba as nb
        from numba.core.registry import CPUDispatcher

        math = set(FAST) if fast else False

        def inline(f):  # (idempotent: a piece compiled already stays as it is)
            if isinstance(f, CPUDispatcher):
                return f
            return nb.njit(inline="always", fastmath=math, error_model="numpy")(f)

        sel = select()

        def ring_set(X, first, size, pos, j, value):
            X[first + pos, j] = value

        _OPS[fast] = Ops(where=inline(lambda c, a, b: sel(c, a, b)), abs=inline(lambda a: abs(a)),
                   sqrt=inline(lambda a: np.sqrt(a)), minimum=inline(lambda a, b: min(a, b)),
                   maximum=inline(lambda a, b: max(a, b)), not_=inline(lambda a: not a),
                   log=inline(lambda a: np.log(a)), cos=inline(lambda a: np.cos(a)),
                   sin=inline(lambda a: np.sin(a)), u64=inline(lambda a: np.uint64(a)),
                   f64=inline(lambda a: np.float64(a)), i64=inline(lambda a: np.int64(a)),
                   rem=inline(lambda a, b: a % b),
                   ring_get=inline(lambda X, first, size, pos, j: X[first + pos, j]),
                   ring_set=inline(ring_set), compile=inline, kind="numba")
    return _OPS[fast]


_KERNELS: dict[tuple, object] = {}


def _make_kernel(layout, window: bool, trace: bool, fast: bool = False):
    import numba as nb


    _register(layout)
    advance, control = make_step(layout, ops(fast), window)
    nk, nx, ne = len(layout.k_rows), len(layout.x_rows), len(E_ROWS)
    CONTROL, TRACE = control is not None, trace
    if not CONTROL:
        control = advance  # never called
    ROWS = tuple(layout.x[r] for r in trace_rows(layout))
    NR, UP = len(ROWS), layout.x[TRACE_AFTER]
    LN = lanes(layout)

    # All lane state lives in one local 2-D array W (K, X and E its slices, E viewed as
    # int64) so that every row of the loop over lanes is at a constant offset from one
    # base pointer: LLVM then proves the rows independent and vectorizes the loop without
    # runtime alias checks (three separate arrays needed more checks than it allows from
    # four inverters on: the loop stayed scalar).
    # With TRACE (a compile-time constant: the metrics-only kernel has no trace code) the
    # multiples f, f + every, ... of the span are recorded into T[s, :, system].
    def run(C, S, N, k0, k1, M, T, f, every):  # pragma: no cover - compiled
        n = C.shape[1]
        n_blocks = (n + LN - 1) // LN
        for blk in nb.prange(n_blocks):
            lo = blk * LN
            m = min(LN, n - lo)
            W = np.empty((nk + nx + ne, LN))
            K = W[:nk]
            X = W[nk:nk + nx]
            E = W[nk + nx:].view(np.int64)
            for j in range(LN):
                # padding lanes repeat the block's last system; they are never stepped
                # (the loops over lanes run over the block's m systems: one system costs
                # one lane, not a block) nor written back
                q = lo + min(j, m - 1)
                for r in range(nk):
                    K[r, j] = C[r, q]
                for r in range(nx):
                    X[r, j] = S[r, q]
                for r in range(ne):
                    E[r, j] = N[r, q]
            nxt = f
            s = 0
            for k in range(k0, k1):
                if TRACE and k == nxt:
                    for q in range(NR):
                        for j in range(m):
                            T[s, q, lo + j] = X[ROWS[q], j]
                if CONTROL and k % M == 0:
                    for j in range(m):
                        control(K, X, E, j, k)
                for j in range(m):
                    advance(K, X, E, j, k)
                if TRACE and k == nxt:
                    for j in range(m):
                        T[s, NR, lo + j] = X[UP, j]
                    nxt += every
                    s += 1
            for j in range(m):
                for r in range(nx):
                    S[r, lo + j] = X[r, j]
                for r in range(ne):
                    N[r, lo + j] = E[r, j]

    # numba names its cache files after the function's qualified name: with the sources'
    # hash, the layout and the block size in it, a kernel compiled from other sources (or
    # for other blocks) is never found
    run.__qualname__ = (f"run_{layout.key}_w{int(window)}_t{int(trace)}_l{LN}_"
                        f"{'f_' if fast else ''}{source_key(layout)}")
    options = dict(parallel=True, fastmath=set(FAST) if fast else False, boundscheck=False,
                   error_model="numpy")
    try:
        disp = nb.njit(cache=True, **options)(run)
    except RuntimeError:  # no writable cache location anywhere: compile in this process
        return nb.njit(**options)(run)
    disp._cache = _keyed_cache(run, run.__qualname__)
    return disp


def cache_dir() -> str | None:
    """Where the kernels are cached (None: nowhere writable, they compile per process)."""

    disp = kernel(Layout(n=2), True)  # the paper's kernel: a name, no compilation
    cache = getattr(disp, "_cache", None)
    return getattr(cache, "_cache_path", None)


_REGISTERED: set = set()


def _register(layout) -> None:
    """Make the plain helpers the layout's layers call from the step callable from numba-
    compiled code (:meth:`hybrid_inverter.core.layer.Layer.jitables`; once each)."""
    from numba.extending import register_jitable

    for layer in layout.layers:
        for fn in layer.jitables():
            if fn not in _REGISTERED:
                register_jitable(fn)
                _REGISTERED.add(fn)


def _keyed_cache(py_func, key: str):
    """numba's on-disk cache for ``py_func``, its entries keyed on ``key`` and the bytecode.

    numba keys a closure's entries on the pickled closure, and the compiled step functions
    in this one pickle with a fresh id in every process: the cache would never hit, and
    every process would compile for seconds.  ``key`` (the sources' hash, the layout, the
    variant) determines everything the closure holds, so it replaces the pickle.
    """
    import hashlib

    from numba.core.caching import FunctionCache

    class KeyedCache(FunctionCache):
        def _index_key(self, sig, codegen):
            code = hashlib.sha256(self._py_func.__code__.co_code).hexdigest()
            return (sig, codegen.magic_tuple(), (code, key))

    return KeyedCache(py_func)


def kernel(layout, window: bool, trace: bool = False, fast: bool = False):
    """The compiled span kernel of ``layout`` (with or without the window's bookkeeping,
    with or without recording a trace, with the exact or the fast arithmetic)."""
    key = (layout, window, trace, fast)
    if key not in _KERNELS:
        _KERNELS[key] = _make_kernel(layout, window, trace, fast)
    return _KERNELS[key]


_NO_TRACE = np.zeros((1, 1, 1))


class _Runner:
    def __init__(self, layout, M, K, X, E, fast=False):
        self.layout, self.M, self.fast = layout, M, fast
        self.K = np.ascontiguousarray(K, np.float64)
        self.X = np.array(X, np.float64, order="C")
        self.E = np.array(E, np.int64, order="C")

    def span(self, a: int, b: int, window: bool) -> None:
        kernel(self.layout, window, False, self.fast)(self.K, self.X, self.E, a, b, self.M,
                                                      _NO_TRACE, -1, 1)

    def record(self, a: int, b: int, window: bool, every: int, out: np.ndarray) -> None:

        f = multiples(a, b, every)[0]
        kernel(self.layout, window, True, self.fast)(self.K, self.X, self.E, a, b, self.M,
                                                     out, f, every)

    def result(self):
        return self.X, self.E


def prepare(layout, M, K, X, E, fast: bool = False) -> _Runner:
    """A runner for one group (see :func:`hybrid_inverter.sim.engines.integrate`); ``fast``:
    the fast arithmetic (``precision = fast``, :data:`FAST`)."""
    return _Runner(layout, M, K, X, E, fast)
