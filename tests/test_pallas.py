"""The Pallas engine (GPU kernel with the time loop inside), run here in interpret mode."""

import numpy as np
import pytest

from hybrid_inverter import Params, engines, kernel, simulate
from hybrid_inverter.engines import pallas_gpu

pytestmark = pytest.mark.skipif(not pallas_gpu.available(), reason="Pallas does not import")


def small_varied_batch(n=21):
    rng = np.random.default_rng(5)
    return Params.create(
        R=rng.uniform(10, 120, n), V_m=rng.uniform(50, 900, n), f=rng.uniform(30, 120, n),
        f_s=rng.choice([5e5, 1e6], n), t_end=rng.uniform(0.001, 0.004, n),
        v_C0=rng.uniform(-100, 100, n), R_hat=rng.uniform(10, 120, n),
        L=np.where(np.arange(n) == 3, 1e-300, 450e-6))  # one system overflows


def test_pallas_kernel_runs_the_reference_step_exactly():
    # the kernel applies kernel.step itself to blocks of systems: on the CPU (interpret
    # mode) the arithmetic is XLA's, so the results are the reference's bit for bit
    p = small_varied_batch()
    a = simulate(p, engine="xla")
    b = simulate(p, engine="pallas")
    assert b.engine == "pallas"
    assert a.summary(3)["status"] == "non-finite" == b.summary(3)["status"]
    for name in ("tracking_error", "rms_error", "switchings", "peak_i_L", "v_C_final"):
        np.testing.assert_array_equal(b.metrics[name], a.metrics[name], err_msg=name)


def test_pallas_blocking_and_padding_do_not_change_results():
    p = small_varied_batch(13).broadcast()
    c = kernel.make_coeffs(p)
    s = kernel.init_state(p, c)
    ref = kernel.finalize(c, pallas_gpu.integrate(c, s, block=8))
    other = kernel.finalize(c, pallas_gpu.integrate(c, s, block=4, block_steps=777))
    for name in ("tracking_error", "switchings", "v_C_final"):
        np.testing.assert_array_equal(getattr(other, name), getattr(ref, name))


def test_auto_picks_pallas_on_a_gpu_and_droop_runs_on_the_reference(monkeypatch):
    import jax

    monkeypatch.setattr(pallas_gpu, "_WORKS", {})
    assert pallas_gpu.works()  # the probe itself, here in interpret mode on the CPU
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    monkeypatch.setattr(pallas_gpu, "_WORKS", {"gpu": True})
    assert engines.resolve("auto") == "pallas"
    monkeypatch.setattr(pallas_gpu, "_WORKS", {"gpu": False})
    assert engines.resolve("auto") == "xla"  # a GPU stack that cannot lower the kernel
    monkeypatch.undo()
    p = Params.create(t_end=0.002, k_p=0.01)
    np.testing.assert_array_equal(simulate(p, engine="pallas").metrics["omega_final"],
                                  simulate(p, engine="xla").metrics["omega_final"])
