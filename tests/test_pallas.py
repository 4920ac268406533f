"""The Pallas engine (GPU kernel with the time loop inside), run here in interpret mode."""

import numpy as np
import pytest

from hybrid_inverter import Params, simulate
from hybrid_inverter.core.step import E_ROWS, K_PREV
from hybrid_inverter.sim import engines, program
from hybrid_inverter.sim.engines import pallas_gpu

pytestmark = pytest.mark.skipif(not pallas_gpu.available(), reason="Pallas does not import")


def small_varied_batch(n=21):
    rng = np.random.default_rng(5)
    return Params.create(
        R=rng.uniform(10, 120, n), V_m=rng.uniform(50, 900, n), f=rng.uniform(30, 120, n),
        f_s=rng.choice([5e5, 1e6], n), t_end=rng.uniform(0.001, 0.004, n),
        v_C0=rng.uniform(-100, 100, n), R_hat=rng.uniform(10, 120, n),
        L=np.where(np.arange(n) == 3, 1e-300, 450e-6))  # one system overflows


def test_pallas_kernel_runs_the_reference_step_exactly():
    # the kernel runs the reference engine's loop of the one step on blocks of systems: on
    # the CPU (interpret mode) the arithmetic is XLA's, so the results are bit for bit
    p = small_varied_batch()
    a = simulate(p, engine="xla")
    b = simulate(p, engine="pallas")
    assert b.engine == "pallas"
    assert a.summary(3)["status"] == "non-finite" == b.summary(3)["status"]
    for name in ("tracking_error", "rms_error", "switchings", "peak_i_L", "v_C_final"):
        np.testing.assert_array_equal(b.metrics[name], a.metrics[name], err_msg=name)


def run_blocked(prog, block, block_steps):
    r = pallas_gpu.prepare(prog.layout, 1, prog.K, prog.X, prog.E, block=block)
    k, n = 0, int(prog.n_end.max())
    while k < n:
        b = min(n, k + block_steps)
        for a, c, window in engines.window_split(k, b, int(prog.E[K_PREV].min())):
            r.span(a, c, window)
        k = b
    X, E = r.result()
    return program.finish(prog.replace(X=X, E=E))


def test_pallas_blocking_and_padding_do_not_change_results():
    prog = program.build(small_varied_batch(13))
    ref = run_blocked(prog, 8, 1 << 17)
    other = run_blocked(prog, 4, 777)
    for name in ("tracking_error", "switchings", "v_C_final"):
        np.testing.assert_array_equal(other[name], ref[name])


def test_auto_picks_pallas_on_a_gpu_and_runs_droop_and_variants(monkeypatch):
    import jax

    monkeypatch.setattr(pallas_gpu, "_WORKS", {})
    assert pallas_gpu.works()  # the probe itself, here in interpret mode on the CPU
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    monkeypatch.setattr(pallas_gpu, "_WORKS", {"gpu": True})
    assert engines.resolve("auto") == "pallas"
    monkeypatch.setattr(pallas_gpu, "_WORKS", {"gpu": False})
    assert engines.resolve("auto") == "xla"  # a GPU stack that cannot lower the kernel
    monkeypatch.undo()
    p = Params.create(t_end=0.002, k_p=0.01)  # the droop layer runs in the kernel too
    np.testing.assert_array_equal(simulate(p, engine="pallas").metrics["omega_final"],
                                  simulate(p, engine="xla").metrics["omega_final"])
    p = Params.create(t_end=0.002, load="RL", delay=[0, 2], dwell=3, hysteresis=0.3)
    a, b = simulate(p, engine="pallas"), simulate(p, engine="xla")
    for name in ("tracking_error", "switchings", "thd"):
        np.testing.assert_array_equal(a.metrics[name], b.metrics[name], err_msg=name)


def test_pallas_records_traces_in_its_kernel():
    p = Params.create(t_end=0.002, load="RL", delay=1)
    a, b = simulate(p, engine="xla", save_every=9), simulate(p, engine="pallas", save_every=9)
    assert b.engine == "pallas"
    np.testing.assert_array_equal(b.trace["u"].values, a.trace["u"].values)
    for name in ("v_C", "i_L", "v_C_ref", "i_L_ref", "i_o"):  # the rotation's rounding
        np.testing.assert_allclose(b.trace[name].values, a.trace[name].values, rtol=0,
                                   atol=1e-9, err_msg=name)


def _spills(monkeypatch) -> list:
    """A list that grows where a kernel traced from here on stores a row over a hook."""
    import jax

    jax.clear_caches()  # a kernel compiled by an earlier test would not be traced again
    stored = []
    original = pallas_gpu._Spill.store
    monkeypatch.setattr(pallas_gpu._Spill, "store",
                        lambda self, k, value: stored.append(1) or original(self, k, value))
    return stored


def test_over_a_control_hook_the_state_waits_in_memory_and_comes_back_the_same(monkeypatch):
    # the droop's update (once a period) with the carried rows stored before it and loaded
    # after it (pallas_gpu._Spill): the droop kernel's registers 122 -> 80 (.ci/ptx_check.py);
    # the numbers are the reference engine's
    stored = _spills(monkeypatch)
    p = Params.create(t_end=5e-4, k_p=[0.01, 0.02], V_m=[177.0, 150.0])
    a, b = simulate(p, engine="xla"), simulate(p, engine="pallas")
    assert stored  # the kernel took the path
    for name in ("tracking_error", "switchings", "omega_final", "V_m_final", "thd"):
        np.testing.assert_array_equal(b.metrics[name], a.metrics[name], err_msg=name)
    stored.clear()
    simulate(Params.create(t_end=5e-4), engine="pallas")
    assert not stored  # no control hook, nothing to wait over


@pytest.mark.slow
def test_two_inverters_with_lines_and_droop_wait_over_the_hook_with_a_trace(monkeypatch):
    stored = _spills(monkeypatch)
    p = Params.create(t_end=5e-4, n_inverters=2, R_line=0.1, L_line=1e-4, k_p=0.01)
    a, b = simulate(p, engine="xla", save_every=7), simulate(p, engine="pallas", save_every=7)
    assert stored
    for name in ("tracking_error", "switchings", "omega_final", "omega_final.1", "power.1"):
        np.testing.assert_array_equal(b.metrics[name], a.metrics[name], err_msg=name)
    np.testing.assert_array_equal(b.trace["u"].values, a.trace["u"].values)
    np.testing.assert_allclose(b.trace["v_C"].values, a.trace["v_C"].values, rtol=0, atol=1e-9)


@pytest.mark.parametrize("kw", [{}, {"k_p": 0.01}, {"load": "RLC", "delay": 2, "dwell": 3}])
@pytest.mark.parametrize("every", [0, 10])
def test_pallas_kernel_lowers_to_triton_for_cuda_on_a_machine_without_a_gpu(kw, every):
    # JAX sends a pallas_call without compiler parameters to Mosaic GPU, which cannot lower
    # this kernel: the engine asks for Triton, and the export for CUDA (no GPU needed)
    # holds the kernel as one Triton custom call
    text = pallas_gpu.lower_for_cuda(program.build(Params.create(t_end=1e-5, **kw)),
                                     save_every=every)
    assert pallas_gpu.TRITON_CALL in text and f'name = "{pallas_gpu.KERNEL_NAME}"' in text
    assert text.count("stablehlo.custom_call") == 1


def test_the_kernel_with_measurement_noise_and_the_estimator_lowers_for_cuda():
    # the noise's integer hash (uint64: no constant >= 2^63 reaches Triton) and the
    # estimator's sums inside the one span kernel
    text = pallas_gpu.lower_for_cuda(program.build(Params.create(
        t_end=1e-5, noise_v=1.0, noise_i=0.1, estimator="on")))
    assert text.count("stablehlo.custom_call") == 1


def test_the_time_loop_is_inside_the_triton_kernel():
    ir = pallas_gpu.lower_for_cuda(triton_ir=True)
    assert "tt.func public @" + pallas_gpu.KERNEL_NAME in ir
    assert ir.count("scf.for") == 1  # the span's samples, over one block of 128 systems
    assert "tensor<128xf64>" in ir
    assert pallas_gpu.lowering_report()["lowers"]


@pytest.mark.parametrize("kw", [
    {"n_inverters": 3, "r_L": 0.1, "coordination": "centralised"},  # the circulating current
    {"n_inverters": 2, "R_line": 0.1, "L_line": 1e-4},
    {"load": "rectifier_ls", "metrics": "all"},  # every loop metric: the harmonics' sums
])
def test_the_kernel_neither_divides_nor_takes_a_square_root_per_sample(kw):
    # on a GPU an f64 division or square root is a call to a slow path: it kept the
    # three-inverter window kernel at 162 registers, above the 128 of one wave on an H100
    # (.ci/ptx_check.py: 128 without); the phase z / |z| multiplies by the row z_inv, which
    # only the droop's update (once a period) and the host's events divide for
    from hybrid_inverter.core import metrics

    kw = dict(kw)
    loop = metrics.loop() if kw.pop("metrics", None) else None
    ir = pallas_gpu.lower_for_cuda(program.build(Params.create(t_end=1e-5, **kw),
                                                 metrics=loop), triton_ir=True)
    assert ir.count("scf.for") == 1
    for op in ("arith.divf", "math.sqrt", "math.rsqrt"):
        assert op not in ir, op


def test_status_does_not_rest_on_nan_propagating_through_max(monkeypatch):
    # Triton lowers max/min to maxnumf/minnumf, which drop NaN: with those semantics the
    # overflowing system is still non-finite, and none of its metrics is a number
    import jax
    import jax.numpy as jnp

    from hybrid_inverter.core import step
    from hybrid_inverter.sim.engines import xla

    p = small_varied_batch()
    ref = simulate(p, engine="xla")
    import dataclasses

    ops = dataclasses.replace(step.JAX_OPS, minimum=jnp.fmin, maximum=jnp.fmax)
    monkeypatch.setattr(step, "JAX_OPS", ops)
    monkeypatch.setattr(xla, "JAX_OPS", ops)
    xla._steps.cache_clear()
    jax.clear_caches()
    try:
        got = simulate(p, engine="xla")
    finally:
        xla._steps.cache_clear()
        jax.clear_caches()
    np.testing.assert_array_equal(got.metrics["status"], ref.metrics["status"])
    assert got.summary(3)["status"] == "non-finite"
    for name in ("tracking_error", "rms_error", "peak_i_L", "thd"):
        assert np.isnan(got.metrics[name][3]), name
    assert got.metrics["switchings"][3] == -1


SHARDED = """
import json, numpy as np, jax
from hybrid_inverter import Params, simulate
from hybrid_inverter.sim.engines import pallas_gpu
call, meshes = pallas_gpu._call, set()
def spy(*args, **kw):  # the devices each of the run's kernel calls is sharded over
    meshes.add(1 if kw["mesh"] is None else kw["mesh"].size)
    return call(*args, **kw)
pallas_gpu._call = spy
n = 130
rng = np.random.default_rng(3)
p = Params.create(R=rng.uniform(10, 120, n), V_m=rng.uniform(50, 400, n), t_end=0.0003,
                  delay=rng.integers(0, 3, n))
r = simulate(p, engine="pallas", save_every=50)
print(json.dumps({"devices": len(jax.local_devices()), "mesh": sorted(meshes),
                  "tracking_error": np.asarray(r.metrics["tracking_error"]).tolist(),
                  "switchings": np.asarray(r.metrics["switchings"]).tolist(),
                  "v_C": np.asarray(r.trace["v_C"].values).tolist()}))
"""


def test_pallas_shards_a_batch_over_every_local_device_with_the_same_numbers():
    # two host devices stand for two GPUs: a batch of two blocks runs one on each (the
    # kernel under jax.shard_map), and every number equals one device's
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    proc = subprocess.run([sys.executable, "-c", SHARDED], env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    two = json.loads(proc.stdout.splitlines()[-1])
    assert two["devices"] == 2 and two["mesh"] == [2]  # every call on both devices
    assert pallas_gpu.mesh_for(130, devices=["a"]) is None  # one device: not sharded
    assert pallas_gpu.mesh_for(100, devices=["a", "b"]) is None  # one block: not sharded
    n = 130
    rng = np.random.default_rng(3)
    p = Params.create(R=rng.uniform(10, 120, n), V_m=rng.uniform(50, 400, n), t_end=0.0003,
                      delay=rng.integers(0, 3, n))
    one = simulate(p, engine="pallas", save_every=50)
    for name in ("tracking_error", "switchings"):
        np.testing.assert_array_equal(np.asarray(two[name]), one.metrics[name], err_msg=name)
    np.testing.assert_array_equal(np.asarray(two["v_C"]), one.trace["v_C"].values)


def test_the_rows_the_step_never_writes_are_found_and_kept_in_memory():
    # advance_writes: every row the sample's step changes is in it (a row outside it keeps
    # its value through advance, whatever the values); the kernel keeps the others in
    # memory, changed in place, and its numbers stay the reference engine's
    from hybrid_inverter.core.step import NUMPY_OPS, Rows, advance_writes, event_writes, make_step

    params = Params.create(t_end=0.002, n_inverters=2, R_line=0.1, L_line=1e-4, k_p=0.01)
    prog = program.build(params)
    layout = prog.layout
    for window in (True, False):
        written = advance_writes(layout, window)
        assert {layout.x["x0"], layout.x["z1"], layout.x["u_prev"]} <= written
        assert layout.x["P_f"] not in written  # droop's filter: its control hook's alone
        advance, _ = make_step(layout, NUMPY_OPS, window)
        rng = np.random.default_rng(0)
        X0 = rng.uniform(-1, 1, prog.X.shape)
        X = Rows([r.copy() for r in X0])
        E = prog.E.copy()
        E[E_ROWS.index("k_win")] = 0
        with np.errstate(all="ignore"):
            advance(Rows(prog.K), X, Rows(E), None, np.ones(prog.n, np.int64))
        for r in range(len(layout.x_rows)):
            if r not in written:
                np.testing.assert_array_equal(X.rows[r], X0[r], err_msg=layout.x_rows[r])
        pairs = pallas_gpu._in_place(layout, window, len(layout.k_rows), len(E_ROWS), 0)
        flat = pallas_gpu._flat_rows(layout)
        nf = len(flat)
        assert ({flat[q] for q in pairs.values() if q < nf}
                == set(range(len(layout.x_rows))) - written)
        # the event rows: the droop's stop writes end and n_stop, the windows stay in place
        events = event_writes(layout, window)
        assert events == {E_ROWS.index("end"), E_ROWS.index("n_stop")}
        assert {q - nf for q in pairs.values() if q >= nf} == set(range(len(E_ROWS))) - events
    # to the last bit, not bit for bit: XLA's CPU compiler always lets LLVM fuse a multiply
    # and an add into an FMA, and where it finds one depends on the program (the
    # interpreter's differs from the xla engine's) and on the CPU (an AVX-512 Zen 4 fused
    # the window's sum of squares in one and not the other: 1 ulp of rms_error)
    a, b = simulate(params, engine="pallas"), simulate(params, engine="xla")
    for name, value in a.metrics.items():
        x, y = np.asarray(value), np.asarray(b.metrics[name])
        if x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=1e-13, atol=0, err_msg=name)
        else:
            np.testing.assert_array_equal(x, y, err_msg=name)


def test_the_event_rows_the_step_writes_come_back_and_the_others_stay():
    """A droop that goes out of range stops its system (end and n_stop written in the
    kernel); the windows, never written, are not written back (the kernel aliases them in
    place): every event row as the reference engine leaves it."""
    p = Params.create(t_end=0.004, k_p=[0.01, 20.0, 50.0], f_droop=5e4)
    prog = program.build(p)
    E = prog.E.copy()
    E[E_ROWS.index("k_win")] = [3000, 3100, 3200]
    E[E_ROWS.index("k_prev")] = [1000, 1100, 1200]
    prog = prog.replace(E=E)
    ref = engines.integrate(prog, engine="xla")
    got = engines.integrate(prog, engine="pallas")
    assert (ref.E[E_ROWS.index("n_stop")][1:] < 4000).all()  # two of them stopped
    np.testing.assert_array_equal(got.E, ref.E)

