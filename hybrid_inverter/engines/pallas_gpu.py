"""GPU engine: a Pallas kernel with the whole time loop inside, one lane per system.

On GPUs, XLA drives ``while`` loops from the host at a few microseconds per iteration
whatever the batch, so the reference engine (a ``fori_loop`` of vmapped steps) spends
seconds per million steps before any arithmetic.  Here each program of the Pallas grid
loads a block of ``BLOCK`` systems into registers, runs the time span with a
``fori_loop`` compiled into the kernel, and writes the block back once.

The step inside is :func:`hybrid_inverter.kernel.step` itself, applied to vectors of
``BLOCK`` systems (it is elementwise), so the update is defined once.  Off GPU the same
kernel runs in Pallas' interpret mode (slow; it is how the tests exercise this code on
CPU).  Plain batches only: droop batches run on the reference engine.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .. import kernel
from ..kernel import Coeffs, State

__all__ = ["available", "integrate", "BLOCK"]

#: Systems per program (a power of two, as Triton's blocks must be).
BLOCK = 128

_COEFF_FIELDS = kernel.COEFF_FIELDS
_STATE_FIELDS = kernel.STATE_FIELDS


def available() -> bool:
    """Whether Pallas imports (it ships with JAX)."""
    try:
        from jax.experimental import pallas  # noqa: F401
    except ImportError:  # pragma: no cover
        return False
    return True


_WORKS: dict[str, bool] = {}


def works() -> bool:
    """Whether the kernel compiles and runs on the default backend (probed once, tiny).

    ``auto`` picks this engine on a GPU only when it does, so a JAX/Triton build that
    cannot lower it falls back to the reference engine instead of failing the run.
    """
    backend = jax.default_backend()
    if backend not in _WORKS:
        try:
            from ..params import Params

            p = Params.create(t_end=4e-6).broadcast()
            c = kernel.make_coeffs(p)
            out = integrate(c, kernel.init_state(p, c), interpret=backend != "gpu")
            _WORKS[backend] = bool(np.isfinite(np.asarray(out.v_C)).all())
        except Exception as exc:  # noqa: BLE001 - any lowering or runtime failure
            import warnings

            warnings.warn(f"the Pallas engine does not run here ({type(exc).__name__}: "
                          f"{exc}); using the xla engine", RuntimeWarning, stacklevel=2)
            _WORKS[backend] = False
    return _WORKS[backend]


def _kernel(window: bool, n_c: int, n_s: int):
    def run(kk_ref, *refs):
        c_refs = refs[:n_c]
        ne_ref, kw_ref = refs[n_c], refs[n_c + 1]
        s_refs = refs[n_c + 2:n_c + 2 + n_s]
        out_refs = refs[n_c + 2 + n_s:]
        c = Coeffs(**{f: r[...] for f, r in zip(_COEFF_FIELDS, c_refs, strict=True)},
                   n_end=ne_ref[...], k_win=kw_ref[...])
        s = State(**{f: r[...] for f, r in zip(_STATE_FIELDS, s_refs, strict=True)})

        def body(k, st):
            return kernel.step(c, st, k, window=window)[0]

        s = lax.fori_loop(kk_ref[0], kk_ref[1], body, s)
        for f, r in zip(_STATE_FIELDS, out_refs, strict=True):
            r[...] = getattr(s, f)

    return run


@partial(jax.jit, static_argnames=("window", "interpret", "block"))
def _call(kk, C, n_end, k_win, S, *, window: bool, interpret: bool, block: int):
    from jax.experimental import pallas as pl

    n = n_end.shape[0]
    spec = pl.BlockSpec((block,), lambda i: (i,))
    out_shape = [jax.ShapeDtypeStruct((n,), x.dtype) for x in S]
    return pl.pallas_call(
        _kernel(window, len(C), len(S)),
        out_shape=out_shape,
        grid=(n // block,),
        in_specs=[pl.BlockSpec((2,), lambda i: (0,))] + [spec] * (len(C) + 2 + len(S)),
        out_specs=[spec] * len(S),
        interpret=interpret,
    )(kk, *C, n_end, k_win, *S)


def integrate(c: Coeffs, s: State, *, k_start: int = 0, k_stop: int | None = None,
              block_steps: int = kernel.DEFAULT_BLOCK_STEPS, progress=None,
              interpret: bool | None = None, block: int = BLOCK) -> State:
    """Same contract as :func:`hybrid_inverter.kernel.integrate`, in a Pallas kernel.

    ``interpret`` defaults to True off GPU (Pallas' interpreter, for testing).
    """
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    n = int(np.size(np.asarray(c.n_end)))
    pad = -n % block

    def prep(x, dtype):
        x = np.asarray(x, dtype)
        if pad:
            x = np.concatenate([x, np.repeat(x[-1:], pad)])  # copies of the last system
        return jnp.asarray(x)

    C = [prep(getattr(c, f), np.float64) for f in _COEFF_FIELDS]
    n_end = prep(c.n_end, np.int64)
    k_win = prep(c.k_win, np.int64)
    S = [prep(getattr(s, f), np.int64 if f == "n_switch" else np.float64)
         for f in _STATE_FIELDS]
    if k_stop is None:
        k_stop = int(np.max(np.asarray(c.n_end)))
    first_win = int(np.min(np.asarray(c.k_win)))
    k = k_start
    while k < k_stop:
        k_next = min(k_stop, k + max(1, block_steps))
        spans = ([(k, k_next, False)] if k_next <= first_win else
                 [(k, k_next, True)] if k >= first_win else
                 [(k, first_win, False), (first_win, k_next, True)])
        for a, b, window in spans:
            kk = jnp.asarray([a, b], jnp.int64)
            S = list(_call(kk, C, n_end, k_win, S, window=window, interpret=interpret,
                           block=block))
        if progress is not None:
            progress(k_next - k)
        k = k_next
    out = {f: np.asarray(x)[:n] for f, x in zip(_STATE_FIELDS, S, strict=True)}
    return dataclasses.replace(s, **out)
