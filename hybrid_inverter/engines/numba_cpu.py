"""CPU engine: a numba kernel with the time loop inside and a block of systems in registers.

XLA:CPU runs the vmapped step as one pass over memory per fused output, several
nanoseconds per system-step on a 2-vCPU machine; this kernel loads a block of
``LANES`` systems into local arrays, runs the whole time span over them (the inner loop
over lanes vectorizes), and writes them back once.  Blocks run in parallel (``prange``);
each system's arithmetic is independent of its block mates, so results do not depend on
the thread count, the batch or the block size.

It implements the contract of :func:`hybrid_inverter.kernel.step` (same formulas, same
order of operations, sign(0) = +1, frozen after the system's own last sample) and is
checked against it in ``tests/test_engines.py``.
"""

from __future__ import annotations

import numpy as np

from ..kernel import Coeffs, State

__all__ = ["available", "integrate", "LANES"]

#: Systems per register block (four AVX-512 vectors of float64 per state field).
LANES = 32

_COEFF_FIELDS = ("a11", "a12", "a21", "a22", "b1", "b2", "cos_wdt", "sin_wdt",
                 "g1", "g2", "h1", "h2")
_STATE_FIELDS = ("v_C", "i_L", "z1", "z2", "u_prev", "n_switch", "peak_i_L", "err_max",
                 "err_sq")

_KERNELS: dict[bool, object] = {}


def available() -> bool:
    """Whether numba can be imported."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def _make_kernel(window: bool):
    import numba as nb

    # All lane state lives in two local 2-D arrays (K: coefficients, X: state) so that the
    # loop over lanes has one base pointer per array: LLVM then proves the rows
    # independent and vectorizes it, which it does not do across two dozen 1-D arrays.
    @nb.njit(parallel=True, cache=True, fastmath=False, boundscheck=False,
             error_model="numpy")
    def run(C, S, n_end, k_win, k0, k1):  # pragma: no cover - compiled
        n = C.shape[1]
        n_blocks = (n + LANES - 1) // LANES
        for blk in nb.prange(n_blocks):
            lo = blk * LANES
            m = min(LANES, n - lo)
            K = np.empty((12, LANES))
            X = np.empty((9, LANES))
            NE = np.empty((2, LANES), np.int64)
            for j in range(LANES):
                # padding lanes repeat the block's last system; they are never written back
                q = lo + min(j, m - 1)
                for r in range(12):
                    K[r, j] = C[r, q]
                for r in range(9):
                    X[r, j] = S[r, q]
                NE[0, j] = n_end[q]
                NE[1, j] = k_win[q]
            for k in range(k0, k1):
                for j in range(LANES):
                    # rows of X: v_C, i_L, z1, z2, u_prev, n_switch, peak, err_max, err_sq
                    # rows of K: a11 a12 a21 a22 b1 b2 cos sin g1 g2 h1 h2 (_COEFF_FIELDS)
                    vj = X[0, j]
                    ij = X[1, j]
                    z1j = X[2, j]
                    z2j = X[3, j]
                    sigma = K[8, j] * vj + K[9, j] * ij - (K[10, j] * z1j + K[11, j] * z2j)
                    u = -1.0 if sigma >= 0.0 else 1.0  # sign(0) = +1
                    act = k < NE[0, j]
                    X[5, j] += 1.0 if (act & (u != X[4, j])) else 0.0
                    ai = abs(ij)
                    X[6, j] = ai if (act & (ai > X[6, j])) else X[6, j]
                    if window:
                        e = vj - z1j
                        ae = abs(e)
                        inw = act & (k >= NE[1, j])
                        X[7, j] = ae if (inw & (ae > X[7, j])) else X[7, j]
                        X[8, j] = (X[8, j] + e * e) if inw else X[8, j]
                    vn = K[0, j] * vj + K[1, j] * ij + K[4, j] * u
                    i_n = K[2, j] * vj + K[3, j] * ij + K[5, j] * u
                    z1n = K[6, j] * z1j + K[7, j] * z2j
                    z2n = K[6, j] * z2j - K[7, j] * z1j
                    X[0, j] = vn if act else vj
                    X[1, j] = i_n if act else ij
                    X[2, j] = z1n if act else z1j
                    X[3, j] = z2n if act else z2j
                    X[4, j] = u if act else X[4, j]
            for j in range(m):
                for r in range(9):
                    S[r, lo + j] = X[r, j]

    return run


def _kernel(window: bool):
    if window not in _KERNELS:
        _KERNELS[window] = _make_kernel(window)
    return _KERNELS[window]


def integrate(c: Coeffs, s: State, *, k_start: int = 0, k_stop: int | None = None,
              block_steps: int = 1 << 17, progress=None) -> State:
    """Same contract as :func:`hybrid_inverter.kernel.integrate`, on the CPU with numba."""
    C = np.ascontiguousarray(np.stack([np.asarray(getattr(c, f), np.float64)
                                       for f in _COEFF_FIELDS]))
    S = np.ascontiguousarray(np.stack([np.asarray(getattr(s, f), np.float64)
                                       for f in _STATE_FIELDS]))
    n_end = np.ascontiguousarray(np.asarray(c.n_end, np.int64))
    k_win = np.ascontiguousarray(np.asarray(c.k_win, np.int64))
    if k_stop is None:
        k_stop = int(n_end.max())
    first_win = int(k_win.min())
    k = k_start
    while k < k_stop:
        k_next = min(k_stop, k + max(1, block_steps))
        # the window bookkeeping only where some system's window may start
        if k_next <= first_win:
            _kernel(False)(C, S, n_end, k_win, k, k_next)
        elif k >= first_win:
            _kernel(True)(C, S, n_end, k_win, k, k_next)
        else:
            _kernel(False)(C, S, n_end, k_win, k, first_win)
            _kernel(True)(C, S, n_end, k_win, first_win, k_next)
        if progress is not None:
            progress(k_next - k)
        k = k_next
    fields = dict(zip(_STATE_FIELDS, S, strict=True))
    fields["n_switch"] = fields["n_switch"].astype(np.int64)
    return State(**fields)
