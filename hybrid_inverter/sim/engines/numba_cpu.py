"""CPU engine: the step of :mod:`hybrid_inverter.core.step` compiled by numba, blocks of lanes.

XLA:CPU runs the vectorized step as one pass over memory per fused output, several
nanoseconds per system-step on a 2-vCPU machine; this kernel loads a block of ``LANES``
systems into local arrays, runs the whole span over them (the inner loop over lanes runs
the one step definition, traced into straight-line code by :mod:`.flat` and inlined, and
vectorizes), and writes them back once.  Blocks run in parallel: the kernel runs a range
of blocks and releases the GIL, and :func:`_blocks` splits a batch's blocks between
threads (numba's ``prange`` would do the same, but its parfor passes double the
compilation).  Each system's arithmetic is independent of its block mates, so results do
not depend on the thread count, the batch or the block size.  A trace is recorded inside
the same loop (where the span asks for one: a runtime argument, so the kernel that records
is the kernel that does not).

The compiled kernels are cached on disk (``cache=True``).  numba checks only the stamp of
the file that calls it, so the kernels' names carry a hash of every file whose code they
compile (:func:`source_key`: this file, the tracer's, the core's modules and those the
layout's layers name, :attr:`hybrid_inverter.core.step.Layout.sources`) and of the
layout: an edit of any of them compiles afresh instead of serving a stale kernel.  The
cache entries are keyed on that name (not on numba's pickle of the closure, which differs
in every process), so a second process loads the kernels instead of compiling them.
"""

from __future__ import annotations

import threading

import numpy as np

from ...core.step import CORE_SOURCES, E_ROWS, TRACE_AFTER, Layout, trace_rows
from . import flat
from .spans import multiples

__all__ = ["available", "prepare", "cache_dir", "LANES", "lanes", "source_key", "sources",
           "threads"]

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
    """Every file whose code the kernels of ``layout`` compile: this engine's and its
    tracer's (:mod:`.flat`), the core's and its layers' (:attr:`hybrid_inverter.core.step.
    Layout.sources`: derived from what the layout holds, not a hand list)."""
    return (__file__, flat.__file__) + tuple(layout.sources)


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

    return (__file__, flat.__file__) + tuple(CORE_SOURCES)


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


def _inline(fn, fast: bool):
    """``fn`` (a traced step function, :func:`.flat.trace_step`) for numba to inline into
    the kernel, with the kernel's arithmetic (``fast``: :data:`FAST`)."""
    import numba as nb

    return nb.njit(inline="always", fastmath=_fastmath(fast), error_model="numpy")(fn)


def _fastmath(fast: bool):
    """numba's ``fastmath`` option for the exact (False) or the fast arithmetic."""
    return set(FAST) if fast else False


_ROWS: dict[tuple, object] = {}


def _rows(first: int, count: int, LN: int, integer: bool):
    """``rows(W)``: rows ``first .. first + count - 1`` of a block's local state ``W`` (one
    float64 vector of ``rows x LN``) as a C-contiguous ``count x LN`` array of float64 or
    (``integer``) int64, with its shape and strides constants of the kernel.

    An intrinsic of numba's (a view built in LLVM, nothing typed or compiled for it): the
    kernel's array calls (``np.empty``, ``view``, ``min``) were each a function numba
    compiled with it, a fifth of Fig. 3's compilation, and the shape stays a constant for
    LLVM as it was with ``np.empty``.  int64 and float64 have the same size: the same bytes,
    read as the other type (``E`` keeps its integers exactly)."""
    key = (first, count, LN, integer)
    if key not in _ROWS:
        from numba.core import types
        from numba.core.imputils import impl_ret_borrowed
        from numba.extending import intrinsic

        item = types.int64 if integer else types.float64
        out = types.Array(item, 2, "C")

        def rows(typingctx, W):
            if W != types.Array(types.float64, 1, "C"):
                return None

            def codegen(context, builder, signature, args):
                src = context.make_array(W)(context, builder, args[0])
                view = context.make_array(out)(context, builder)
                intp = context.get_value_type(types.intp)
                data = builder.bitcast(builder.gep(src.data, [intp(first * LN)]),
                                       context.get_data_type(item).as_pointer())
                context.populate_array(view, data=data, shape=(intp(count), intp(LN)),
                                       strides=(intp(8 * LN), intp(8)), itemsize=8,
                                       meminfo=src.meminfo, parent=src.parent)
                return impl_ret_borrowed(context, builder, out, view._getvalue())

            return out(W), codegen

        rows.__name__ = f"rows_{first}_{count}_{LN}_{'i' if integer else 'f'}"
        _ROWS[key] = intrinsic(rows)
    return _ROWS[key]


_KERNELS: dict[tuple, object] = {}


def _make_kernel(layout, window: bool, fast: bool = False):
    traced = flat.trace_step(layout, window, select())
    # each traced function, with the loops over lanes before and after it (the ring's
    # hoisted reads and deferred writes; None: none), and the rows of G between them
    (advance, advance_pre, advance_post), (control, control_pre, control_post) = (
        (None, None, None) if fn is None else
        tuple(None if f is None else _inline(f, fast) for f in (fn, fn.pre, fn.post))
        for fn in traced)
    ng = max([1] + [fn.g_rows for fn in traced if fn is not None])
    nk, nx, ne = len(layout.k_rows), len(layout.x_rows), len(E_ROWS)
    CONTROL = control is not None
    A_PRE, A_POST = advance_pre is not None, advance_post is not None
    C_PRE, C_POST = control_pre is not None, control_post is not None
    ROWS = np.array([layout.x[r] for r in trace_rows(layout)], np.int64)
    NR, UP = len(ROWS), layout.x[TRACE_AFTER]
    LN = lanes(layout)
    K_rows, X_rows = _rows(0, nk, LN, False), _rows(nk, nx, LN, False)
    E_rows = _rows(nk + nx, ne, LN, True)
    G_rows = _rows(nk + nx + ne, ng, LN, False)

    # All lane state lives in one array W (K, X and E its rows, E read as int64), the
    # caller's (one per thread: :func:`_scratch`), with a constant shape (:func:`_rows`), so
    # that every row of the loop over lanes is at a constant offset from one base pointer:
    # LLVM then proves the rows independent and vectorizes the loop without runtime alias
    # checks (three separate arrays needed more checks than it allows from four inverters
    # on: the loop stayed scalar).
    # The kernel runs blocks b0 .. b1 - 1 of LN systems (the caller's threads split the
    # blocks between them).  The multiples f, f + every, ... of the span are recorded into
    # T[s, :, system] (f = -1: no trace; a runtime value, so one kernel does both).  No
    # call in it but the step's own primitives: each call (a recorder of its own, numba's
    # np.empty, view or min) was a function numba compiled with the kernel.
    def run(W, C, S, N, k0, k1, M, T, f, every, b0, b1):  # pragma: no cover - compiled
        n = C.shape[1]
        K = K_rows(W)
        X = X_rows(W)
        E = E_rows(W)
        G = G_rows(W)
        for blk in range(b0, b1):
            lo = blk * LN
            m = n - lo if n - lo < LN else LN
            for j in range(LN):
                # padding lanes repeat the block's last system; they are never stepped
                # (the loops over lanes run over the block's m systems: one system costs
                # one lane, not a block) nor written back
                q = lo + (j if j < m else m - 1)
                for r in range(nk):
                    K[r, j] = C[r, q]
                for r in range(nx):
                    X[r, j] = S[r, q]
                for r in range(ne):
                    E[r, j] = N[r, q]
            nxt = f
            s = 0
            for k in range(k0, k1):
                if k == nxt:  # the sample's rows before its step
                    for r in range(NR):
                        for j in range(m):
                            T[s, r, lo + j] = X[ROWS[r], j]
                if CONTROL and k % M == 0:
                    if C_PRE:
                        for j in range(m):
                            control_pre(K, X, E, G, j, k)
                    for j in range(m):
                        control(K, X, E, G, j, k)
                    if C_POST:
                        for j in range(m):
                            control_post(K, X, E, G, j, k)
                if A_PRE:
                    for j in range(m):
                        advance_pre(K, X, E, G, j, k)
                for j in range(m):
                    advance(K, X, E, G, j, k)
                if A_POST:
                    for j in range(m):
                        advance_post(K, X, E, G, j, k)
                if k == nxt:  # and the row recorded after it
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
    run.__qualname__ = (f"run_{layout.key}_w{int(window)}_l{LN}_"
                        f"{'f_' if fast else ''}{source_key(layout)}")
    # no parallel=True: numba's parfor passes doubled the compilation; the blocks are
    # split between threads by the caller (:func:`_blocks`), the kernel releasing the GIL
    disp = _compiled(run, nogil=True, fastmath=_fastmath(fast), boundscheck=False,
                     error_model="numpy")
    disp.scratch_rows = nk + nx + ne + ng  # W's rows (:func:`_scratch`)
    return disp


def _compiled(fn, **options):
    """``fn`` compiled by numba with ``options``, cached on disk with its entries keyed on
    its qualified name (:func:`_keyed_cache`: the name carries the hash of its sources);
    where no cache location is writable anywhere, compiled in this process only."""
    import numba as nb

    try:
        disp = nb.njit(cache=True, **options)(fn)
    except RuntimeError:  # no writable cache location anywhere: compile in this process
        return nb.njit(**options)(fn)
    disp._cache = _keyed_cache(fn, fn.__qualname__)
    return disp


def cache_dir() -> str | None:
    """Where the kernels are cached (None: nowhere writable, they compile per process)."""

    disp = kernel(Layout(n=2), True)  # the paper's kernel: a name, no compilation
    cache = getattr(disp, "_cache", None)
    return getattr(cache, "_cache_path", None)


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


def kernel(layout, window: bool, fast: bool = False):
    """The compiled span kernel of ``layout`` (with or without the window's bookkeeping,
    with the exact or the fast arithmetic; it records a trace where asked)."""
    key = (layout, window, fast)
    if key not in _KERNELS:
        _KERNELS[key] = _make_kernel(layout, window, fast)
    return _KERNELS[key]


_NO_TRACE = np.zeros((1, 1, 1))
_POOL: list = []


def threads() -> int:
    """The threads a batch's blocks are split between: numba's thread count
    (``NUMBA_NUM_THREADS``, :func:`numba.set_num_threads`)."""
    import numba as nb

    return nb.get_num_threads()


#: Below this many system-steps a span is split in one part per thread (each part a
#: thread's wake-up, about 0.1 ms here), above it in a few per thread (load balance when
#: systems end early).
_SMALL_SPAN = 1 << 24


def _blocks(run, n: int, LN: int, args: tuple, steps: int) -> None:
    """``run(*args, b0, b1)`` over the blocks of ``n`` systems, split between
    :func:`threads` threads, the calling one among them (the kernel releases the GIL); each
    block's arithmetic is its own, so the numbers do not depend on the split.  It returns
    (or raises the first error, after which no thread takes another part) only once every
    thread is done with the caller's arrays."""
    n_blocks = (n + LN - 1) // LN
    workers = min(threads(), n_blocks)
    if workers <= 1:
        run(*args, 0, n_blocks)
        return
    parts = min(n_blocks, workers if n * steps <= _SMALL_SPAN else 4 * workers)
    edges = [n_blocks * i // parts for i in range(parts + 1)]
    todo = iter([(b0, b1) for b0, b1 in zip(edges[:-1], edges[1:], strict=True) if b1 > b0])
    lock, failed = threading.Lock(), threading.Event()

    def work():  # take the next part until none is left or a part failed
        while not failed.is_set():
            with lock:
                part = next(todo, None)
            if part is None:
                return
            try:
                run(*args, *part)
            except BaseException:
                failed.set()
                raise

    futures = _submit(work, workers - 1)
    error = None
    try:
        work()
    except BaseException as exc:  # noqa: BLE001 - raised below, once every thread is done
        error = exc
    for future in futures:
        try:
            future.result()
        except BaseException as exc:  # noqa: BLE001
            if error is None:
                error = exc
    if error is not None:
        raise error


_POOL_LOCK = threading.Lock()


def _submit(fn, count: int) -> list:
    """``fn`` submitted ``count`` times to the engine's thread pool, grown to ``count``
    threads where it has fewer (under a lock: callers in several threads share it; a
    replaced pool finishes what it was given)."""
    from concurrent.futures import ThreadPoolExecutor

    with _POOL_LOCK:
        if not _POOL or _POOL[0][1] < count:  # (pool, its threads)
            old = _POOL.pop()[0] if _POOL else None
            _POOL.append((ThreadPoolExecutor(count, thread_name_prefix="hybrid-inverter"),
                          count))
            if old is not None:
                old.shutdown(wait=False)
        return [_POOL[0][0].submit(fn) for _ in range(count)]


class _Runner:
    def __init__(self, layout, M, K, X, E, fast=False):
        self.layout, self.M, self.fast = layout, M, fast
        self.K = np.ascontiguousarray(K, np.float64)
        self.X = np.array(X, np.float64, order="C")
        self.E = np.array(E, np.int64, order="C")

    def _run(self, a, b, window, T, f, every):
        _blocks(_scratch(kernel(self.layout, window, self.fast), self.layout),
                self.K.shape[1], lanes(self.layout),
                (self.K, self.X, self.E, a, b, self.M, T, f, every), b - a)

    def span(self, a: int, b: int, window: bool) -> None:
        self._run(a, b, window, _NO_TRACE, -1, 1)

    def record(self, a: int, b: int, window: bool, every: int, out: np.ndarray) -> None:
        self._run(a, b, window, out, multiples(a, b, every)[0], every)

    def result(self):
        return self.X, self.E


def _scratch(run, layout):
    """``run`` called with a block's local state of its own (:func:`_rows`) ahead of its
    arguments: each call, so each of the threads running parts of a span, gets its own,
    aligned to a cache line (as numba's ``np.empty`` in the kernel was: from NumPy's
    allocator, with 16 bytes, the kernel's time moved by up to half from call to call)."""
    size = run.scratch_rows * lanes(layout)
    return lambda *args: run(_aligned(size), *args)


def _aligned(size: int, align: int = 64) -> np.ndarray:
    """An uninitialized float64 vector of ``size`` whose data starts at a multiple of
    ``align`` bytes."""
    raw = np.empty(size + align // 8)
    skip = (-raw.ctypes.data % align) // 8
    return raw[skip:skip + size]


def prepare(layout, M, K, X, E, fast: bool = False) -> _Runner:
    """A runner for one group (see :func:`hybrid_inverter.sim.engines.integrate`); ``fast``:
    the fast arithmetic (``precision = fast``, :data:`FAST`)."""
    return _Runner(layout, M, K, X, E, fast)
