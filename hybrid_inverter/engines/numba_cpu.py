"""CPU engine: the step of :mod:`hybrid_inverter.step` compiled by numba, blocks of lanes.

XLA:CPU runs the vectorized step as one pass over memory per fused output, several
nanoseconds per system-step on a 2-vCPU machine; this kernel loads a block of ``LANES``
systems into local arrays, runs the whole span over them (the inner loop over lanes calls
the one step definition, compiled with scalar ops, and vectorizes), and writes them back
once.  Blocks run in parallel (``prange``); each system's arithmetic is independent of its
block mates, so results do not depend on the thread count, the batch or the block size.

The compiled kernels are cached on disk (``cache=True``).  numba checks only the stamp of
the file that calls it, so the kernels' names carry a hash of every file whose code they
compile (:data:`SOURCE_KEY`: this file and the step's modules) and of the layout: an edit
of any of them compiles afresh instead of serving a stale kernel.
"""

from __future__ import annotations

import numpy as np

__all__ = ["available", "prepare", "LANES", "SOURCE_KEY", "SOURCES"]

#: Systems per register block (four AVX-512 vectors of float64 per state field).
LANES = 32


def _sources() -> tuple[str, ...]:
    from .. import droop, law, metrics, step

    return (__file__, step.__file__, law.__file__, metrics.__file__, droop.__file__)


#: Every file whose code the kernels compile.
SOURCES = _sources()


def _source_key() -> str:
    import hashlib
    from pathlib import Path

    h = hashlib.sha256()
    for path in SOURCES:
        h.update(Path(path).read_bytes())
    return h.hexdigest()[:16]


#: Part of every kernel's name, so numba's on-disk cache is keyed on all of its sources.
SOURCE_KEY = _source_key()


def available() -> bool:
    """Whether numba can be imported."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


_OPS = None


def ops():
    """The step's scalar operations, compiled for numba."""
    global _OPS
    if _OPS is None:
        import numba as nb

        from ..step import Ops

        def inline(f):
            return nb.njit(inline="always", fastmath=False, error_model="numpy")(f)

        _OPS = Ops(where=inline(lambda c, a, b: a if c else b), abs=inline(lambda a: abs(a)),
                   sqrt=inline(lambda a: np.sqrt(a)), minimum=inline(lambda a, b: min(a, b)),
                   maximum=inline(lambda a, b: max(a, b)), not_=inline(lambda a: not a),
                   compile=inline)
    return _OPS


_KERNELS: dict[tuple, object] = {}


def _make_kernel(layout, window: bool):
    import numba as nb

    from ..step import make_step

    advance, control = make_step(layout, ops(), window)
    nk, nx, ne = len(layout.k_rows), len(layout.x_rows), 3
    DROOP = layout.droop
    if not DROOP:
        control = advance  # never called

    # All lane state lives in local 2-D arrays (K, X, E) so that the loop over lanes has
    # one base pointer per array: LLVM then proves the rows independent and vectorizes it.
    def run(C, S, N, k0, k1, M):  # pragma: no cover - compiled
        n = C.shape[1]
        n_blocks = (n + LANES - 1) // LANES
        for blk in nb.prange(n_blocks):
            lo = blk * LANES
            m = min(LANES, n - lo)
            K = np.empty((nk, LANES))
            X = np.empty((nx, LANES))
            E = np.empty((ne, LANES), np.int64)
            for j in range(LANES):
                # padding lanes repeat the block's last system; they are never written back
                q = lo + min(j, m - 1)
                for r in range(nk):
                    K[r, j] = C[r, q]
                for r in range(nx):
                    X[r, j] = S[r, q]
                for r in range(ne):
                    E[r, j] = N[r, q]
            for k in range(k0, k1):
                if DROOP and k % M == 0:
                    for j in range(LANES):
                        control(K, X, E, j, k)
                for j in range(LANES):
                    advance(K, X, E, j, k)
            for j in range(m):
                for r in range(nx):
                    S[r, lo + j] = X[r, j]
                for r in range(ne):
                    N[r, lo + j] = E[r, j]

    # numba names its cache files after the function's qualified name: with the sources'
    # hash and the layout in it, a kernel compiled from other sources is never found
    run.__qualname__ = f"run_{layout.key}_w{int(window)}_{SOURCE_KEY}"
    return nb.njit(parallel=True, cache=True, fastmath=False, boundscheck=False,
                   error_model="numpy")(run)


def kernel(layout, window: bool):
    """The compiled span kernel of ``layout`` (with or without the window's bookkeeping)."""
    key = (layout, window)
    if key not in _KERNELS:
        _KERNELS[key] = _make_kernel(layout, window)
    return _KERNELS[key]


class _Runner:
    def __init__(self, layout, M, K, X, E):
        self.layout, self.M = layout, M
        self.K = np.ascontiguousarray(K, np.float64)
        self.X = np.array(X, np.float64, order="C")
        self.E = np.array(E, np.int64, order="C")

    def span(self, a: int, b: int, window: bool) -> None:
        kernel(self.layout, window)(self.K, self.X, self.E, a, b, self.M)

    def result(self):
        return self.X, self.E


def prepare(layout, M, K, X, E) -> _Runner:
    """A runner for one group (see :func:`hybrid_inverter.engines.integrate`)."""
    return _Runner(layout, M, K, X, E)
