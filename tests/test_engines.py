"""Every engine against the reference engine (xla), and engine selection."""

import contextlib

import numpy as np
import pytest

from hybrid_inverter import Params, simulate
from hybrid_inverter.sim import engines
from hybrid_inverter.sim.engines import EngineError, numba_cpu
from hybrid_inverter.util.status import Status

#: The switching law is discontinuous: engines that round differently (XLA may contract
#: a multiply-add into an FMA, numba does not) can flip a decision where B^T P e is within
#: rounding of zero.  Trajectories then differ by one switching instant, so metrics agree
#: to a relative tolerance and switching counts to a few switchings.
RTOL_ENGINE = 1e-6
SWITCHINGS_ATOL = 4

pytestmark = pytest.mark.skipif(not numba_cpu.available(), reason="numba is not installed")


def varied_batch(n=45):
    rng = np.random.default_rng(3)
    return Params.create(
        R=rng.uniform(10, 120, n), V_m=rng.uniform(50, 900, n), f=rng.uniform(30, 120, n),
        f_s=rng.choice([2e5, 5e5, 1e6], n), t_end=rng.uniform(0.005, 0.03, n),
        v_C0=rng.uniform(-100, 100, n), i_L0=rng.uniform(-20, 20, n),
        R_hat=rng.uniform(10, 120, n),
    )


def assert_metrics_agree(a, b):
    np.testing.assert_array_equal(a.metrics["status"], b.metrics["status"])
    ok = a.metrics["status"] == Status.OK
    for name in ("tracking_error", "rms_error", "peak_i_L"):
        np.testing.assert_allclose(b.metrics[name][ok], a.metrics[name][ok], rtol=RTOL_ENGINE,
                                   err_msg=name)
    diff = np.abs(a.metrics["switchings"].astype(np.int64) - b.metrics["switchings"])
    assert np.all(diff[ok] <= SWITCHINGS_ATOL), diff


def test_numba_engine_matches_reference_on_a_varied_batch():
    p = varied_batch()
    assert_metrics_agree(simulate(p, engine="xla"), simulate(p, engine="numba"))


def test_numba_engine_single_system_and_non_finite_point():
    p = Params.create(L=np.array([450e-6, 1e-300, 450e-6]), V_m=np.array([177.0, 177.0, 800.0]),
                      t_end=0.02)
    a, b = simulate(p, engine="xla"), simulate(p, engine="numba")
    assert b.summary(1)["status"] == "non-finite"
    assert_metrics_agree(a, b)
    one = Params.create(t_end=0.01)
    assert_metrics_agree(simulate(one, engine="xla"), simulate(one, engine="numba"))


@contextlib.contextmanager
def numba_threads(n: int):
    """numba's thread count set to ``n`` for the block, then put back."""
    import numba

    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(n)
        yield
    finally:
        numba.set_num_threads(threads)


def test_numba_results_do_not_depend_on_blocking_threads_or_batch_mates():

    p = varied_batch(70)
    ref = simulate(p, engine="numba")
    blocked = simulate(p, engine="numba", block_steps=1234)
    with numba_threads(1):
        serial = simulate(p, engine="numba")
    sub = simulate(p.flat()[np.arange(5, 12)], engine="numba")
    for name in ref.metrics:
        np.testing.assert_array_equal(ref.metrics[name], blocked.metrics[name])
        np.testing.assert_array_equal(ref.metrics[name], serial.metrics[name])
        np.testing.assert_array_equal(ref.metrics[name][5:12], sub.metrics[name])


def test_numba_threads_take_parts_until_none_is_left(monkeypatch):
    """A long span is split in several parts per thread, which the threads (the calling one
    among them) take in turn: every block is run once, whoever runs it."""

    p = varied_batch(200)
    ref = simulate(p, engine="numba")
    calls = []
    real = numba_cpu._blocks

    def spy(run, n, LN, args, steps):
        parts = []
        calls.append(((n + LN - 1) // LN, parts))

        def counted(*a):
            parts.append(a[-2:])
            return run(*a)
        return real(counted, n, LN, args, steps)

    monkeypatch.setattr(numba_cpu, "_SMALL_SPAN", 0)  # every span split 4 x threads
    monkeypatch.setattr(numba_cpu, "_blocks", spy)
    with numba_threads(2):
        many = simulate(p, engine="numba")
    for name in ref.metrics:
        np.testing.assert_array_equal(ref.metrics[name], many.metrics[name])
    assert calls
    for n_blocks, parts in calls:
        assert len(parts) == min(n_blocks, 8)
        edges = sorted(parts)
        assert edges[0][0] == 0 and edges[-1][1] == n_blocks
        assert all(a[1] == b[0] for a, b in zip(edges, edges[1:], strict=False))


def test_engine_selection(monkeypatch):
    assert engines.resolve("xla") == "xla"
    assert engines.resolve("auto") == "numba"  # the CPU backend, numba installed
    assert simulate(Params.create(t_end=1e-3)).engine == "numba"
    assert simulate(Params.create(t_end=1e-3), save_every=10).engine == "numba"  # traces too
    with pytest.raises(EngineError, match="unknown"):
        engines.resolve("pallas-cpu")
    monkeypatch.setattr(numba_cpu, "available", lambda: False)
    assert engines.resolve("auto") == "xla"
    with pytest.raises(EngineError, match="needs the numba package"):
        engines.resolve("numba")


# -- traces are recorded inside every engine's loop ------------------------------------------

def assert_traces_agree(a, b, exact=False):
    assert a.trace.sizes == b.trace.sizes
    for name, var in a.trace.data_vars.items():
        if var.dtype.kind not in "fi":
            continue
        if exact or var.dtype.kind == "i":
            np.testing.assert_array_equal(b.trace[name].values, var.values, err_msg=name)
        else:
            scale = np.max(np.abs(var.values)) + 1.0
            np.testing.assert_allclose(b.trace[name].values, var.values, rtol=0,
                                       atol=RTOL_ENGINE * scale, err_msg=name)


@pytest.mark.parametrize("kw", [{}, {"load": "RL", "delay": [0, 2], "dwell": 3},
                                {"k_p": 0.01, "t_end": 0.003},
                                {"k_p": 0.01, "t_end": 0.003, "f_droop": [1e4, 5e3, 1e4]}])
def test_numba_records_the_reference_engines_trace(kw):
    p = Params.create(**{"t_end": 0.004, **kw})
    a = simulate(p, engine="xla", save_every=7)
    b = simulate(p, engine="numba", save_every=7)
    assert b.engine == "numba"
    assert_traces_agree(a, b)
    assert_metrics_agree(a, b)
    # the trace does not change the run: the same metrics as without one
    c = simulate(p, engine="numba")
    for name in ("tracking_error", "switchings", "v_C_final"):
        np.testing.assert_array_equal(c.metrics[name], b.metrics[name], err_msg=name)


@pytest.mark.parametrize("engine", ["numba", "xla"])
def test_traces_do_not_depend_on_blocks_or_the_grid_offset(engine):
    p = Params.create(t_end=0.003, V_m=[100.0, 177.0, 250.0], R=[30.0, 50.0, 90.0])
    ref = simulate(p, engine=engine, save_every=10)
    for kw in ({"block_steps": 777}, {"block_steps": 10}, {"block_steps": 1}):
        if engine == "xla" and kw["block_steps"] < 100:
            continue  # one dispatch per block: thousands of them
        assert_traces_agree(ref, simulate(p, engine=engine, save_every=10, **kw), exact=True)
    t = ref.trace["k"].values
    assert t[0] == 0 and np.all(np.diff(t[:-1]) == 10) and t[-1] == 3000


@pytest.mark.parametrize("engine", ["numba", "xla"])
def test_results_do_not_depend_on_the_window_split(engine, monkeypatch):
    # a small run keeps the windows' bookkeeping on throughout (one kernel); a large one
    # skips it before the earliest window: the same numbers
    p = varied_batch(20)
    whole = simulate(p, engine=engine)
    monkeypatch.setattr(engines, "SPLIT_ABOVE", 0)
    split = simulate(p, engine=engine)
    for name in whole.metrics:
        np.testing.assert_array_equal(whole.metrics[name], split.metrics[name], err_msg=name)


def test_a_failing_part_is_raised_once_every_thread_is_done(monkeypatch):
    """An error in one part (or Ctrl-C) reaches the caller only after every thread has let
    go of the caller's arrays, and no thread starts a part after it."""
    import threading
    import time

    monkeypatch.setattr(numba_cpu, "threads", lambda: 4)
    lock, started, done = threading.Lock(), [], []

    def run(_, b0, b1):
        with lock:
            started.append(b0)
        if b0 == 0:
            raise ValueError("part 0")
        time.sleep(0.2)
        with lock:
            done.append(b0)

    with pytest.raises(ValueError, match="part 0"):
        numba_cpu._blocks(run, 8 * 32, 32, (None,), 1 << 30)  # 8 blocks, 16 parts: 8
    assert sorted(done) == sorted(b for b in started if b != 0)
    assert len(started) < 8  # the others were never started


def test_numba_kernel_rows_are_views_of_the_aligned_scratch():
    # the kernel's K, X and E are rows of one cache-line-aligned vector (numba_cpu._rows):
    # the same memory, E its bytes read as int64, and the shape a constant of the kernel
    import numba as nb

    W = numba_cpu._aligned(5 * 4)
    assert W.ctypes.data % 64 == 0 and W.shape == (20,) and W.flags.c_contiguous
    X_rows, E_rows = numba_cpu._rows(0, 3, 4, False), numba_cpu._rows(3, 2, 4, True)

    @nb.njit
    def touch(W):
        X, E = X_rows(W), E_rows(W)
        X[2, 3] = 1.5
        E[1, 0] = -7
        return X.shape[0], X.shape[1], E.shape[0], E[1, 0] + 1

    W[:] = 0.0
    assert touch(W) == (3, 4, 2, -6)
    assert W[11] == 1.5 and W[3 * 4 + 4:3 * 4 + 5].view(np.int64)[0] == -7
    assert np.count_nonzero(W) == 2


def test_the_numba_kernel_calls_nothing_compiled_on_its_own():
    # each call in the kernel (numba's np.empty, view, min, a recorder function) was a
    # function numba typed and compiled with it: a fifth of Fig. 3's compilation
    from hybrid_inverter.core.step import Layout

    code = numba_cpu.kernel(Layout(n=2), True).py_func.__code__
    assert not set(code.co_names) & {"np", "min", "max", "empty", "view"}, code.co_names
    assert set(code.co_freevars) >= {"K_rows", "X_rows", "E_rows", "advance", "control"}
