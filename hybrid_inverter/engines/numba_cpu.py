"""CPU engine: a numba kernel with the time loop inside and a block of systems in registers.

XLA:CPU runs the vmapped step as one pass over memory per fused output, several
nanoseconds per system-step on a 2-vCPU machine; this kernel loads a block of
``LANES`` systems into local arrays, runs the whole time span over them (the inner loop
over lanes vectorizes), and writes them back once.  Blocks run in parallel (``prange``);
each system's arithmetic is independent of its block mates, so results do not depend on
the thread count, the batch or the block size.

It implements the contract of :func:`hybrid_inverter.kernel.step` (same formulas, same
order of operations, sign(0) = +1, frozen after the system's own last sample) and is
checked against it in ``tests/test_engines.py``; the droop variant implements
:func:`hybrid_inverter.droop.step` with droop's own formula helpers, checked in
``tests/test_droop.py``.  The compiled kernels are cached on disk (``cache=True``).
numba checks only the stamp of the file that calls it, so the kernels' names carry a
hash of every file whose code they compile (:data:`SOURCE_KEY`: this file, ``droop.py``,
``kernel.py``): an edit of any of them compiles afresh instead of serving a stale kernel.
"""

from __future__ import annotations

import numpy as np

from .. import kernel
from ..kernel import State

__all__ = ["available", "integrate", "LANES"]

#: Systems per register block (four AVX-512 vectors of float64 per state field).
LANES = 32

_COEFF_FIELDS = kernel.COEFF_FIELDS
_STATE_FIELDS = kernel.STATE_FIELDS
# the droop layer's rows, after the plain ones (hybrid_inverter.droop)
_DROOP_COEFF_FIELDS = ("cos0", "sin0", "h2_0", "omega_star", "V_star", "P_star", "Q_star",
                       "k_p", "k_q", "inv_R", "cosM0", "sinM0", "lM", "a_lpf", "dt", "inv_M")
_DROOP_STATE_FIELDS = ("cos_wdt", "sin_wdt", "h2", "acc", "xv1", "xv2", "P_f", "Q_f",
                       "omega", "V_m", "omega_min", "omega_max", "V_min", "V_max")
_NK = len(_COEFF_FIELDS) + len(_DROOP_COEFF_FIELDS)
_NX = len(_STATE_FIELDS) + len(_DROOP_STATE_FIELDS)

_KERNELS: dict[tuple[bool, bool], object] = {}


def _source_key() -> str:
    """Hash of the sources compiled into the kernels (this file, droop.py, kernel.py)."""
    import hashlib
    from pathlib import Path

    from .. import droop

    h = hashlib.sha256()
    for path in (__file__, droop.__file__, kernel.__file__):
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


def _make_kernel(window: bool, droop: bool):
    import numba as nb

    from .. import droop as dr

    # the droop formulas are the ones the reference engine uses, compiled for numba
    law, powers, observe = dr.law, dr.powers, dr.observe
    rotate_by, rotation_at, boxcar_gain = dr.rotate_by, dr.rotation_at, dr.boxcar_gain
    delta_max = dr.DELTA_MAX
    nk = _NK if droop else len(_COEFF_FIELDS)
    nx = _NX if droop else len(_STATE_FIELDS)
    # rows of the droop fields in K and X
    ki = {f: i + len(_COEFF_FIELDS) for i, f in enumerate(_DROOP_COEFF_FIELDS)}
    xi = {f: i + len(_STATE_FIELDS) for i, f in enumerate(_DROOP_STATE_FIELDS)}
    K_COS0, K_SIN0, K_H2_0, K_W, K_V = (ki[f] for f in ("cos0", "sin0", "h2_0", "omega_star",
                                                         "V_star"))
    K_P, K_Q, K_KP, K_KQ, K_INVR = (ki[f] for f in ("P_star", "Q_star", "k_p", "k_q", "inv_R"))
    K_CM, K_SM, K_LM, K_A, K_DT, K_INVM = (ki[f] for f in ("cosM0", "sinM0", "lM", "a_lpf",
                                                            "dt", "inv_M"))
    X_COS, X_SIN, X_H2, X_ACC, X_XV1, X_XV2 = (xi[f] for f in ("cos_wdt", "sin_wdt", "h2",
                                                               "acc", "xv1", "xv2"))
    X_PF, X_QF, X_W, X_V = (xi[f] for f in ("P_f", "Q_f", "omega", "V_m"))
    X_WMIN, X_WMAX, X_VMIN, X_VMAX = (xi[f] for f in ("omega_min", "omega_max", "V_min",
                                                      "V_max"))

    # All lane state lives in two local 2-D arrays (K: coefficients, X: state) so that the
    # loop over lanes has one base pointer per array: LLVM then proves the rows
    # independent and vectorizes it, which it does not do across two dozen 1-D arrays.
    def run(C, S, n_end, k_win, n_stop, k0, k1, M):  # pragma: no cover - compiled
        n = C.shape[1]
        n_blocks = (n + LANES - 1) // LANES
        for blk in nb.prange(n_blocks):
            lo = blk * LANES
            m = min(LANES, n - lo)
            K = np.empty((nk, LANES))
            X = np.empty((nx, LANES))
            NE = np.empty((3, LANES), np.int64)
            for j in range(LANES):
                # padding lanes repeat the block's last system; they are never written back
                q = lo + min(j, m - 1)
                for r in range(nk):
                    K[r, j] = C[r, q]
                for r in range(nx):
                    X[r, j] = S[r, q]
                NE[0, j] = min(n_end[q], n_stop[q])  # the system's last sample + 1
                NE[1, j] = k_win[q]
                NE[2, j] = n_stop[q]
            for k in range(k0, k1):
                if droop and k % M == 0 and k > 0:
                    # the droop update, as hybrid_inverter.droop.step
                    for j in range(LANES):  # branch-free, so that it vectorizes
                        live = k < NE[0, j]
                        w_old = X[X_W, j]
                        d = (w_old - K[K_W, j]) * K[K_DT, j]
                        cM, sM = rotate_by(K[K_CM, j], K[K_SM, j], d * M)
                        x1, x2 = observe(X[X_XV1, j], X[X_XV2, j], X[X_ACC, j] * K[K_INVM, j],
                                         K[K_LM, j], cM, sM)
                        G = boxcar_gain(w_old * K[K_DT, j], float(M))
                        g2 = 1.0 / (G * G)
                        P, Q = powers(x1, x2, x1 * K[K_INVR, j], x2 * K[K_INVR, j])
                        P_f = X[X_PF, j] + K[K_A, j] * (P * g2 - X[X_PF, j])
                        Q_f = X[X_QF, j] + K[K_A, j] * (Q * g2 - X[X_QF, j])
                        om, V = law(K[K_W, j], K[K_V, j], K[K_P, j], K[K_Q, j], K[K_KP, j],
                                    K[K_KQ, j], P_f, Q_f)
                        cw, sw, h2 = rotation_at(om, K[K_W, j], K[K_COS0, j], K[K_SIN0, j],
                                                 K[K_H2_0, j], K[K_DT, j])
                        dM = (om - K[K_W, j]) * K[K_DT, j] * M
                        ok = (V > 0.0) & (om > 0.0) & (abs(dM) <= delta_max)
                        go = live & ok
                        # the measurement moves on in every live system, the reference only
                        # where the law's output is in range; out of range: stop here
                        X[X_XV1, j] = x1 if live else X[X_XV1, j]
                        X[X_XV2, j] = x2 if live else X[X_XV2, j]
                        X[X_ACC, j] = 0.0 if live else X[X_ACC, j]
                        stop = live & (not ok)
                        NE[0, j] = k if stop else NE[0, j]
                        NE[2, j] = k if stop else NE[2, j]
                        ratio = V / X[X_V, j] if go else 1.0
                        X[2, j] = X[2, j] * ratio
                        X[3, j] = X[3, j] * ratio
                        X[X_COS, j] = cw if go else X[X_COS, j]
                        X[X_SIN, j] = sw if go else X[X_SIN, j]
                        X[X_H2, j] = h2 if go else X[X_H2, j]
                        X[X_PF, j] = P_f if go else X[X_PF, j]
                        X[X_QF, j] = Q_f if go else X[X_QF, j]
                        X[X_W, j] = om if go else X[X_W, j]
                        X[X_V, j] = V if go else X[X_V, j]
                        if window:
                            w = go & (k >= NE[1, j])
                            X[X_WMIN, j] = min(X[X_WMIN, j], om) if w else X[X_WMIN, j]
                            X[X_WMAX, j] = max(X[X_WMAX, j], om) if w else X[X_WMAX, j]
                            X[X_VMIN, j] = min(X[X_VMIN, j], V) if w else X[X_VMIN, j]
                            X[X_VMAX, j] = max(X[X_VMAX, j], V) if w else X[X_VMAX, j]
                for j in range(LANES):
                    # rows of X: v_C, i_L, z1, z2, u_prev, n_switch, peak, err_max, err_sq
                    # rows of K: a11 a12 a21 a22 b1 b2 cos sin g1 g2 h1 h2 (_COEFF_FIELDS)
                    vj = X[0, j]
                    ij = X[1, j]
                    z1j = X[2, j]
                    z2j = X[3, j]
                    if droop:  # rotation and h2 follow the droop's current omega
                        cw = X[X_COS, j]
                        sw = X[X_SIN, j]
                        h2 = X[X_H2, j]
                    else:
                        cw = K[6, j]
                        sw = K[7, j]
                        h2 = K[11, j]
                    sigma = K[8, j] * vj + K[9, j] * ij - (K[10, j] * z1j + h2 * z2j)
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
                    z1n = cw * z1j + sw * z2j
                    z2n = cw * z2j - sw * z1j
                    X[0, j] = vn if act else vj
                    X[1, j] = i_n if act else ij
                    X[2, j] = z1n if act else z1j
                    X[3, j] = z2n if act else z2j
                    X[4, j] = u if act else X[4, j]
                    if droop:  # v_C at k joins the period's sum (the boxcar).  Unmasked
                        # (a select here costs 7 %): this kernel never runs past k1, so
                        # a lane only counts on after its own end, where no update reads it
                        X[X_ACC, j] += vj
            for j in range(m):
                for r in range(nx):
                    S[r, lo + j] = X[r, j]
                n_stop[lo + j] = NE[2, j]

    # numba names its cache files after the function's qualified name: with the sources'
    # hash in it, a kernel compiled from other sources is never found
    run.__qualname__ = f"run_w{int(window)}_d{int(droop)}_{SOURCE_KEY}"
    return nb.njit(parallel=True, cache=True, fastmath=False, boundscheck=False,
                   error_model="numpy")(run)


def _kernel(window: bool, droop: bool = False):
    if (window, droop) not in _KERNELS:
        _KERNELS[window, droop] = _make_kernel(window, droop)
    return _KERNELS[window, droop]


def _rows(obj, fields):
    return [np.asarray(getattr(obj, f), np.float64) for f in fields]


def integrate(c, s, *, k_start: int = 0, k_stop: int | None = None,
              block_steps: int = 1 << 17, progress=None):
    """Same contract as :func:`hybrid_inverter.kernel.integrate`, on the CPU with numba.

    ``c, s`` are plain (:class:`~hybrid_inverter.kernel.Coeffs`, ``State``) or droop
    (:class:`~hybrid_inverter.droop.DroopCoeffs`, ``DroopState``) batches.
    """
    from ..droop import DroopCoeffs

    droop = isinstance(c, DroopCoeffs)
    base_c, base_s = (c.base, s.base) if droop else (c, s)
    rows_c = _rows(base_c, _COEFF_FIELDS) + (_rows(c, _DROOP_COEFF_FIELDS) if droop else [])
    rows_s = _rows(base_s, _STATE_FIELDS) + (_rows(s, _DROOP_STATE_FIELDS) if droop else [])
    C = np.ascontiguousarray(np.stack(rows_c))
    S = np.ascontiguousarray(np.stack(rows_s))
    n_end = np.ascontiguousarray(np.asarray(base_c.n_end, np.int64))
    k_win = np.ascontiguousarray(np.asarray(base_c.k_win, np.int64))
    n_stop = (np.array(s.n_stop, np.int64) if droop
              else np.full(n_end.shape, np.iinfo(np.int64).max, np.int64))
    if k_stop is None:
        k_stop = int(n_end.max())
    if droop:  # one kernel call per droop period M (the update is a branch on k)
        M_all = np.asarray(c.M, np.int64)
        groups = [(int(M), np.nonzero(M_all == M)[0]) for M in np.unique(M_all)]
    else:
        groups = [(1, None)]
    first_win = int(k_win.min())
    k = k_start
    while k < k_stop:
        k_next = min(k_stop, k + max(1, block_steps))
        for M, idx in groups:
            if idx is None or idx.size == n_end.size:
                _span(C, S, n_end, k_win, n_stop, k, k_next, M, first_win, droop)
                continue
            Cg, Sg = np.ascontiguousarray(C[:, idx]), np.ascontiguousarray(S[:, idx])
            stop_g = np.ascontiguousarray(n_stop[idx])
            _span(Cg, Sg, np.ascontiguousarray(n_end[idx]), np.ascontiguousarray(k_win[idx]),
                  stop_g, k, k_next, M, first_win, droop)
            S[:, idx] = Sg
            n_stop[idx] = stop_g
        if progress is not None:
            progress(k_next - k)
        k = k_next
    fields = dict(zip(_STATE_FIELDS, S, strict=False))
    fields["n_switch"] = fields["n_switch"].astype(np.int64)
    out = State(**fields)
    if not droop:
        return out
    extra = dict(zip(_DROOP_STATE_FIELDS, S[len(_STATE_FIELDS):], strict=True))
    return type(s)(base=out, n_stop=n_stop, **extra)


def _span(C, S, n_end, k_win, n_stop, k, k_next, M, first_win, droop):
    # the window bookkeeping only where some system's window may start
    if k_next <= first_win:
        _kernel(False, droop)(C, S, n_end, k_win, n_stop, k, k_next, M)
    elif k >= first_win:
        _kernel(True, droop)(C, S, n_end, k_win, n_stop, k, k_next, M)
    else:
        _kernel(False, droop)(C, S, n_end, k_win, n_stop, k, first_win, M)
        _kernel(True, droop)(C, S, n_end, k_win, n_stop, first_win, k_next, M)
