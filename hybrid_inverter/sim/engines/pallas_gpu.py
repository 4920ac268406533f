"""GPU engine: a Pallas kernel with the whole time span inside, one lane per system.

On GPUs, XLA drives ``while`` loops from the host at a few microseconds per iteration
whatever the batch, so the reference engine spends seconds per million steps before any
arithmetic.  Here each program of the Pallas grid loads a block of ``BLOCK`` systems'
rows into registers, runs the span with the loop compiled into the kernel, and writes the
rows back once.  A batch that fills several blocks is sharded over the local devices (every
GPU of the machine, as the xla engine does: :func:`mesh_for`), each running the kernel on
its own systems.

The loop inside is :func:`hybrid_inverter.sim.engines.xla.run_rows`, the one step definition
traced by JAX on vectors of ``BLOCK`` systems, so the update is defined once (layers
included).  Off GPU the same kernel runs in Pallas' interpret mode (slow; it is how the
tests exercise this code on CPU).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ...core.step import E_ROWS, Layout, advance_writes, event_writes, idle_rows, trace_rows
from ...model.params import register_pytrees
from .spans import DEFAULT_BLOCK_STEPS
from .xla import Cell, sharded

register_pytrees()  # JAX is loaded: Params records are PyTrees from here on

__all__ = ["available", "works", "prepare", "compiler_params", "lower_for_cuda",
           "lowering_report", "mesh_for", "BLOCK", "TRITON_CALL", "KERNEL_NAME"]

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
            layout = Layout(n=2)  # the paper's plant, no layer
            r = prepare(layout, 1, *idle_rows(layout), interpret=backend != "gpu")
            r.span(0, 2, True)
            out = np.full((1, len(trace_rows(layout)) + 1, 1), np.nan)
            r.record(2, 4, True, 2, out)  # the traced kernel too
            _WORKS[backend] = bool(np.isfinite(r.result()[0]).all() and np.isfinite(out).all())
        except Exception as exc:  # noqa: BLE001 - any lowering or runtime failure
            import warnings

            warnings.warn(f"the Pallas engine does not run here ({type(exc).__name__}: "
                          f"{exc}); using the xla engine", RuntimeWarning, stacklevel=2)
            _WORKS[backend] = False
    return _WORKS[backend]


def _flat_rows(layout) -> tuple[int, ...]:
    """The state rows the kernel takes one by one (into registers): all but the blocks'
    (:attr:`~hybrid_inverter.core.step.Layout.blocks`, each one 2-D array kept in memory)."""
    absorbed = {first + s for first, size in layout.blocks for s in range(size)}
    return tuple(r for r in range(len(layout.x_rows)) if r not in absorbed)


class _InMemory(Cell):
    """A row of the kernel's that stays in memory (cached), not in registers: read and
    written where the step at sample k uses it, at an address that depends on k
    (``min(k, 0)``, which is 0: a sample index is never negative), so that the compiler
    cannot hoist the access out of the time loop.  The coefficients and the state rows the
    sample's step never writes are kept so (a thread's registers then hold the state the
    step changes: every variant fits 128 of them)."""

    __slots__ = ("ref",)

    def __init__(self, ref):
        self.ref = ref

    def _at(self, k):
        from jax.experimental import pallas as pl

        return slice(None) if k is None else pl.ds(jnp.minimum(k, 0), self.ref.shape[0])

    def load(self, k):
        return self.ref[self._at(k)]

    def store(self, k, value):
        self.ref[self._at(k)] = value


class _Spill(Cell):
    """Where a state row the loop carries in a register waits over a control hook (once a
    control period: :func:`~hybrid_inverter.sim.engines.xla.run_rows`' ``spill``): its
    output (written again at the end).  Stored at ``min(k, zero)`` and loaded at
    ``min(k + 1, zero)``, ``zero`` a 0 the kernel reads from its input: the same place, by
    two expressions the compiler cannot prove equal, so it can neither forward the stored
    value past the hook (which would keep its register) nor move the load above the store.
    Over the hook a thread then holds the hook's work only (``.ci/ptx_check.py``, sm_90a:
    droop 122 -> 80 registers; two inverters with lines and droop 254 -> 166 in the
    tracking window, 128 -> 96 before it)."""

    __slots__ = ("ref", "zero")

    def __init__(self, ref, zero):
        self.ref, self.zero = ref, zero

    def _at(self, index):
        from jax.experimental import pallas as pl

        return pl.ds(jnp.minimum(index, self.zero), self.ref.shape[0])

    def load(self, k):
        return self.ref[self._at(k + 1)]

    def store(self, k, value):
        self.ref[self._at(k)] = value


def _in_place(layout, window: bool, nk: int, ne: int, nb: int) -> dict[int, int]:
    """The kernel's inputs (index among its operands) aliased to its outputs: the flat rows
    kept in memory (:class:`_InMemory`), the event rows the step never writes (read once,
    not written back: a row held over the loop only to be stored unchanged cost a thread a
    register pair, which ptxas spilled) and the blocks."""
    flat = _flat_rows(layout)
    held, nf = advance_writes(layout, window), len(flat)
    events = event_writes(layout, window)
    pairs = {1 + nk + q: q for q, r in enumerate(flat) if r not in held}
    pairs |= {1 + nk + nf + q: nf + q for q in range(ne) if q not in events}
    return pairs | {1 + nk + nf + ne + q: nf + ne + q for q in range(nb)}


def _kernel(layout, M: int, window: bool, nk: int, n_s: int):
    from .xla import record_rows, run_rows

    ne = len(E_ROWS)
    flat = _flat_rows(layout)
    nf, nb = len(flat), len(layout.blocks)
    held = advance_writes(layout, window)
    events = event_writes(layout, window)

    def run(kk_ref, *refs):
        # a row in memory and a block are changed in place (its input aliased to its
        # output); the others are read from their inputs and written to their outputs
        out = refs[nk + nf + ne + nb:]
        K = tuple(_InMemory(r) for r in refs[:nk])
        X = [None] * len(layout.x_rows)
        spill = [None] * len(layout.x_rows)  # over a control hook, the carried rows wait
        for r, ref, new in zip(flat, refs[nk:nk + nf], out[:nf], strict=True):
            X[r] = ref[...] if r in held else _InMemory(new)
            if r in held:
                spill[r] = _Spill(new, kk_ref[3])
        E = tuple(r[...] for r in refs[nk + nf:nk + nf + ne])
        for (first, _), ref in zip(layout.blocks, out[nf + ne:nf + ne + nb], strict=True):
            X[first] = ref  # in memory, read and written at run-time indices
        X = tuple(X)
        if n_s:  # a trace: slot s of every row into T_ref[s, q, :]
            T_ref = out[-1]

            def put(T, s, values):
                for q, value in enumerate(values):
                    T_ref[s, q, :] = value
                return T

            X, E, _ = record_rows(layout, M, window, K, X, E, kk_ref[0], kk_ref[1],
                                  kk_ref[2], n_s, put, jnp.int64(0), spill)
        else:
            X, E = run_rows(layout, M, window, K, X, E, kk_ref[0], kk_ref[1], spill)
        for r, ref in zip(flat, out[:nf], strict=True):
            if r in held:
                ref[...] = X[r]
        for q, (ref, value) in enumerate(zip(out[nf:nf + ne], E, strict=True)):
            if q in events:
                ref[...] = value

    return run


def compiler_params():
    """Triton's (not Mosaic GPU's, which JAX picks without them and which cannot lower this
    kernel): one f64 lane per thread, 4 warps = one block of 128 systems."""
    from jax.experimental.pallas import triton as pl_triton

    return pl_triton.CompilerParams(num_warps=BLOCK // 32, num_stages=1)


@partial(jax.jit, static_argnames=("layout", "M", "window", "interpret", "block", "n_s",
                                   "debug", "mesh"))
def _call(kk, K, X, E, B=(), *, layout, M, window: bool, interpret: bool, block: int,
          n_s: int = 0, debug: bool = False, mesh=None):
    """The kernel over rows ``K``, ``X`` (:func:`_flat_rows`), ``E`` and the blocks ``B``
    (``(size, n)`` each).  Returns ``(X, E, B, trace)``.

    With a ``mesh`` (of local devices, axis ``systems``) the rows are sharded over it and
    each device runs the kernel on its own systems (``jax.shard_map``: a Pallas kernel is
    not partitioned by XLA); each system's arithmetic is its own, so the numbers are those
    of one device."""
    kernel = partial(_local_call, layout=layout, M=M, window=window, interpret=interpret,
                     block=block, n_s=n_s, debug=debug)
    if mesh is None:
        return kernel(kk, K, X, E, B)
    P = jax.sharding.PartitionSpec
    row, rows = P("systems"), P(None, "systems")
    specs = (tuple(row for _ in X), tuple(row for _ in E), tuple(rows for _ in B))
    if n_s:  # the trace (slot, row, system) too
        body, out_specs = kernel, specs + (P(None, None, "systems"),)
    else:
        body, out_specs = (lambda *args: kernel(*args)[:3]), specs
    out = jax.shard_map(body, mesh=mesh, in_specs=(P(), tuple(row for _ in K)) + specs,
                        out_specs=out_specs, check_vma=False)(kk, K, X, E, B)
    return out if n_s else out + (None,)


def _local_call(kk, K, X, E, B, *, layout, M, window: bool, interpret: bool, block: int,
                n_s: int, debug: bool):
    """:func:`_call` on one device's rows."""
    from jax.experimental import pallas as pl

    n = K[0].shape[0]
    spec = pl.BlockSpec((block,), lambda i: (i,))
    bspecs = [pl.BlockSpec((b.shape[0], block), lambda i: (0, i)) for b in B]
    out_shape = [jax.ShapeDtypeStruct((n,), x.dtype) for x in X + E] + [
        jax.ShapeDtypeStruct(b.shape, b.dtype) for b in B]
    out_specs = [spec] * (len(X) + len(E)) + bspecs
    if n_s:
        n_t = len(trace_rows(layout)) + 1
        out_shape.append(jax.ShapeDtypeStruct((n_s, n_t, n), jnp.float64))
        out_specs.append(pl.BlockSpec((n_s, n_t, block), lambda i: (0, 0, i)))
    res = pl.pallas_call(
        _kernel(layout, M, window, len(K), n_s),
        out_shape=out_shape,
        grid=(n // block,),
        in_specs=[pl.BlockSpec((4,), lambda i: (0,))] + [spec] * (len(K) + len(X) + len(E))
        + bspecs,
        out_specs=out_specs,
        # the rows in memory and the blocks are changed in place: each output starts as
        # its input
        input_output_aliases=_in_place(layout, window, len(K), len(E), len(B)),
        interpret=interpret,
        compiler_params=None if interpret else compiler_params(),
        name=KERNEL_NAME,
        debug=debug,
    )(kk, *K, *X, *E, *B)
    trace = res[-1] if n_s else None
    nx, ne = len(X), len(E)
    return (tuple(res[:nx]), tuple(res[nx:nx + ne]), tuple(res[nx + ne:nx + ne + len(B)]),
            trace)


def mesh_for(n: int, block: int = BLOCK, devices=None):
    """The mesh (axis ``systems``) of local devices a batch of ``n`` systems is sharded
    over: as many devices as it fills blocks of ``block``, at most every local one (None:
    one device, no sharding)."""
    devices = jax.local_devices() if devices is None else devices
    used = min(len(devices), -(-n // block))
    if used <= 1:
        return None
    return jax.sharding.Mesh(np.array(devices[:used]), ("systems",))


class _Runner:
    def __init__(self, layout, M, K, X, E, interpret, block, shard=True):
        self.layout, self.M, self.block = layout, M, block
        self.interpret = jax.default_backend() != "gpu" if interpret is None else interpret
        self.n = K.shape[1]
        self.mesh = mesh_for(self.n, block) if shard else None
        parts = 1 if self.mesh is None else self.mesh.size
        pad = -self.n % (block * parts)  # whole blocks on every device

        def prep(rows):
            rows = np.asarray(rows)
            if pad:  # copies of the last system
                rows = np.concatenate([rows, np.repeat(rows[:, -1:], pad, axis=1)], axis=1)
            return rows

        def place(x):
            return jnp.asarray(x) if self.mesh is None else sharded(x, self.mesh)

        X = prep(X)
        self.K, self.E = (tuple(place(r) for r in prep(rows)) for rows in (K, E))
        self.X = tuple(place(X[r]) for r in _flat_rows(layout))
        self.B = tuple(place(X[first:first + size]) for first, size in layout.blocks)

    def _run(self, a, b, window, every=1, n_s=0):
        kk = jnp.asarray([a, b, every, 0], jnp.int64)  # the span, the trace's step, _Spill's 0
        self.X, self.E, self.B, T = _call(kk, self.K, self.X, self.E, self.B,
                                          layout=self.layout, M=self.M, window=window,
                                          interpret=self.interpret, block=self.block, n_s=n_s,
                                          mesh=self.mesh)
        return T

    def span(self, a: int, b: int, window: bool) -> None:
        self._run(a, b, window)

    def record(self, a: int, b: int, window: bool, every: int, out: np.ndarray) -> None:
        from .xla import slots

        T = self._run(a, b, window, every, slots(b - a, every))
        out[...] = np.asarray(T[:out.shape[0], :, :self.n])  # only the slots used leave

    def result(self):
        X = np.empty((len(self.layout.x_rows), self.n))
        for r, row in zip(_flat_rows(self.layout), self.X, strict=True):
            X[r] = np.asarray(row)[:self.n]
        for (first, size), block in zip(self.layout.blocks, self.B, strict=True):
            X[first:first + size] = np.asarray(block)[:, :self.n]
        return X, np.stack([np.asarray(r)[:self.n] for r in self.E])


#: The custom call a Triton kernel lowers to (what XLA:GPU compiles and launches).
TRITON_CALL = "__gpu$xla.gpu.triton"
KERNEL_NAME = "hybrid_inverter_span"


def lower_for_cuda(prog=None, *, window: bool = True, save_every: int = 0,
                   triton_ir: bool = False) -> str:
    """The module this engine exports for CUDA: StableHLO with the span kernel as one
    Triton custom call (or, with ``triton_ir``, the kernel's Triton IR: the time loop is
    an ``scf.for`` over one block of systems).  Needs no GPU, only JAX: it is how the
    tests and ``hybrid-inverter info`` check that the kernel lowers for a GPU.

    Args:
        prog: the program to lower (:func:`hybrid_inverter.sim.program.build`; default:
            idle rows of the paper's plant without layers, whose kernel is the paper's).
        save_every: lower the variant that records a trace (every ``save_every`` samples).
    """
    import contextlib
    import io

    from .xla import slots

    if prog is None:
        layout, M, rows = Layout(n=2), 1, idle_rows(Layout(n=2))
    else:
        layout, M, rows = prog.layout, int(prog.M.max()), (prog.K, prog.X, prog.E)
    r = _Runner(layout, M, *rows, False, BLOCK, shard=False)  # one device's program
    n_s = slots(DEFAULT_BLOCK_STEPS, save_every) if save_every else 0  # a full block's
    f = partial(_call, layout=layout, M=r.M, window=window, interpret=False,
                block=BLOCK, n_s=n_s, debug=triton_ir)
    kk = jnp.asarray([0, 8, max(1, save_every), 0], jnp.int64)
    checks = [jax.export.DisabledSafetyCheck.custom_call(TRITON_CALL)]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exp = jax.export.export(jax.jit(f), platforms=["cuda"], disabled_checks=checks)(
            kk, r.K, r.X, r.E, r.B)
    if triton_ir:
        text = out.getvalue()
        return text[text.index("The Triton module"):]
    return exp.mlir_module()


def lowering_report(prog=None) -> dict:
    """Whether the kernel (plain and with a trace) lowers to Triton for CUDA here."""
    report: dict = {"target": TRITON_CALL, "kernel": KERNEL_NAME}
    try:
        for variant, every in (("span", 0), ("trace", 10)):
            text = lower_for_cuda(prog, save_every=every)
            report[variant] = TRITON_CALL in text and KERNEL_NAME in text
        report["lowers"] = report["span"] and report["trace"]
        report["error"] = None
    except Exception as exc:  # noqa: BLE001 - any lowering failure is the answer
        report.update(lowers=False, error=f"{type(exc).__name__}: {exc}".splitlines()[0])
    return report


def prepare(layout, M, K, X, E, *, interpret: bool | None = None, block: int = BLOCK):
    """A runner for one group (see :func:`hybrid_inverter.sim.engines.integrate`).

    ``interpret`` defaults to True off GPU (Pallas' interpreter, for testing).
    """
    return _Runner(layout, M, K, X, E, interpret, block)
