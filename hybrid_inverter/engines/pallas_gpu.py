"""GPU engine: a Pallas kernel with the whole time span inside, one lane per system.

On GPUs, XLA drives ``while`` loops from the host at a few microseconds per iteration
whatever the batch, so the reference engine spends seconds per million steps before any
arithmetic.  Here each program of the Pallas grid loads a block of ``BLOCK`` systems'
rows into registers, runs the span with the loop compiled into the kernel, and writes the
rows back once.

The loop inside is :func:`hybrid_inverter.engines.xla.run_rows`, the one step definition
traced by JAX on vectors of ``BLOCK`` systems, so the update is defined once (droop
included).  Off GPU the same kernel runs in Pallas' interpret mode (slow; it is how the
tests exercise this code on CPU).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["available", "works", "prepare", "BLOCK"]

#: Systems per program (a power of two, as Triton's blocks must be).
BLOCK = 128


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
            from .. import program
            from ..params import Params

            prog = program.build(Params.create(t_end=4e-6))
            r = prepare(prog.layout, 1, prog.K, prog.X, prog.E, interpret=backend != "gpu")
            r.span(0, 4, True)
            _WORKS[backend] = bool(np.isfinite(r.result()[0]).all())
        except Exception as exc:  # noqa: BLE001 - any lowering or runtime failure
            import warnings

            warnings.warn(f"the Pallas engine does not run here ({type(exc).__name__}: "
                          f"{exc}); using the xla engine", RuntimeWarning, stacklevel=2)
            _WORKS[backend] = False
    return _WORKS[backend]


def _kernel(layout, M: int, window: bool, nk: int, nx: int):
    from .xla import run_rows

    def run(kk_ref, *refs):
        K = tuple(r[...] for r in refs[:nk])
        X = tuple(r[...] for r in refs[nk:nk + nx])
        E = tuple(r[...] for r in refs[nk + nx:nk + nx + 3])
        out = refs[nk + nx + 3:]
        X, E = run_rows(layout, M, window, K, X, E, kk_ref[0], kk_ref[1])
        for r, value in zip(out, X + E, strict=True):
            r[...] = value

    return run


@partial(jax.jit, static_argnames=("layout", "M", "window", "interpret", "block"))
def _call(kk, K, X, E, *, layout, M, window: bool, interpret: bool, block: int):
    from jax.experimental import pallas as pl

    n = K[0].shape[0]
    spec = pl.BlockSpec((block,), lambda i: (i,))
    out_shape = [jax.ShapeDtypeStruct((n,), x.dtype) for x in X + E]
    res = pl.pallas_call(
        _kernel(layout, M, window, len(K), len(X)),
        out_shape=out_shape,
        grid=(n // block,),
        in_specs=[pl.BlockSpec((2,), lambda i: (0,))] + [spec] * (len(K) + len(X) + len(E)),
        out_specs=[spec] * (len(X) + len(E)),
        interpret=interpret,
    )(kk, *K, *X, *E)
    return tuple(res[:len(X)]), tuple(res[len(X):])


class _Runner:
    def __init__(self, layout, M, K, X, E, interpret, block):
        self.layout, self.M, self.block = layout, M, block
        self.interpret = jax.default_backend() != "gpu" if interpret is None else interpret
        self.n = K.shape[1]
        pad = -self.n % block

        def prep(rows):
            rows = np.asarray(rows)
            if pad:  # copies of the last system
                rows = np.concatenate([rows, np.repeat(rows[:, -1:], pad, axis=1)], axis=1)
            return tuple(jnp.asarray(r) for r in rows)

        self.K, self.X, self.E = prep(K), prep(X), prep(E)

    def span(self, a: int, b: int, window: bool) -> None:
        kk = jnp.asarray([a, b], jnp.int64)
        self.X, self.E = _call(kk, self.K, self.X, self.E, layout=self.layout, M=self.M,
                               window=window, interpret=self.interpret, block=self.block)

    def result(self):
        return (np.stack([np.asarray(r)[:self.n] for r in self.X]),
                np.stack([np.asarray(r)[:self.n] for r in self.E]))


def prepare(layout, M, K, X, E, *, interpret: bool | None = None, block: int = BLOCK):
    """A runner for one group (see :func:`hybrid_inverter.engines.integrate`).

    ``interpret`` defaults to True off GPU (Pallas' interpreter, for testing).
    """
    return _Runner(layout, M, K, X, E, interpret, block)
