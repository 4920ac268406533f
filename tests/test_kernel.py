"""The sampled-data kernel: the contract, batching, blocking, metrics and the physics."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from hybrid_inverter import Params, simulate
from hybrid_inverter.core.step import JAX_OPS, NUMPY_OPS, Rows, make_decide
from hybrid_inverter.sim import engines, program
from hybrid_inverter.sim.engines import xla
from hybrid_inverter.util.status import Status
from hybrid_inverter.util.x64 import require_float64

#: Metrics of two float64 implementations of the same sampled system (same decisions).
RTOL_METRIC = 1e-9
#: The same program batched or not: XLA may fuse (and round) the error e = v_C - z1
#: differently, so the window metrics agree to rounding while the trajectory is identical.
RTOL_FUSION = 1e-12


def numpy_reference(R, L, C, V_DC, V_m, omega, f_s, n_steps, v0, i0):
    """An independent implementation of the contract: a plain per-step NumPy loop.

    P from scipy's Lyapunov solver, the ZOH from scipy's expm, the reference from sin/cos.
    """
    A = np.array([[-1 / (R * C), 1 / C], [-1 / L, 0.0]])
    B = np.array([0.0, V_DC / (2 * L)])
    P = scipy.linalg.solve_continuous_lyapunov(A.T, -np.eye(2))
    dt = 1.0 / f_s
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = A, B
    E = scipy.linalg.expm(M * dt)
    Ad, Bd = E[:2, :2], E[:2, 2]
    Pi = np.array([[1.0, 0.0], [1 / R, omega * C]])
    n_T = max(1, round(2 * math.pi * f_s / omega))
    k_win = max(0, n_steps - n_T + 1)
    x = np.array([v0, i0])
    errs, us, peak = [], [], 0.0
    for k in range(n_steps + 1):
        z = V_m * np.array([math.sin(omega * k * dt), math.cos(omega * k * dt)])
        e = x - Pi @ z
        peak = max(peak, abs(x[1]))
        if k >= k_win:
            errs.append(e[0])
        if k == n_steps:
            break
        u = -1.0 if B @ P @ e >= 0 else 1.0
        us.append(u)
        x = Ad @ x + Bd * u
    errs = np.asarray(errs)
    us = np.asarray(us)
    return dict(tracking_error=np.max(np.abs(errs)), rms_error=np.sqrt(np.mean(errs**2)),
                switchings=int(np.sum(us[1:] != us[:-1])), peak_i_L=peak, v_C_final=x[0],
                i_L_final=x[1])


@pytest.mark.parametrize(
    "overrides",
    [dict(t_end=0.02), dict(t_end=0.01, R=20.0, V_m=300.0, f=50.0, v_C0=-20.0, i_L0=5.0),
     dict(t_end=0.02, f_s=2e5, C=1e-4, L=2e-3)],
)
def test_kernel_matches_independent_numpy_loop(overrides):
    p = Params.create(**overrides)
    d = {k: float(v) for k, v in p.as_dict().items()}
    ref = numpy_reference(d["R"], d["L"], d["C"], d["V_DC"], d["V_m"], d["omega"], d["f_s"],
                          int(p.n_steps), d["v_C0"], d["i_L0"])
    got = simulate(p).summary()
    assert got["switchings"] == ref["switchings"]
    for name in ("tracking_error", "rms_error", "peak_i_L", "v_C_final", "i_L_final"):
        assert got[name] == pytest.approx(ref[name], rel=RTOL_METRIC, abs=1e-9), name


@pytest.mark.parametrize("ops", [NUMPY_OPS, JAX_OPS], ids=["numpy", "jax"])
def test_sign_of_zero_is_plus_one(ops):
    """u = -sign(B^T P e) with sign(0) = +1: a zero switching function gives u = -1."""
    prog = program.build(Params.create(R=[40.0, 50.0, 60.0], t_end=1e-5))
    lay = prog.layout
    _, decide = make_decide(lay, ops)
    K, X = np.zeros_like(prog.K), np.zeros_like(prog.X)
    K[lay.k["g0"]] = [0.0, 1.0, 1.0]
    act = np.zeros(3, bool)
    for v, want in (([0.0, 0.0, -0.0], [-1.0, -1.0, -1.0]),  # B^T P e = +0.0 and -0.0
                    ([0.0, 1e-300, -1e-300], [-1.0, -1.0, 1.0])):
        X[lay.x["x0"]] = v
        u = decide(Rows(K), Rows(X), None, 0, act)
        np.testing.assert_array_equal(np.asarray(u), want)


def test_vmap_batch_equals_loop_of_single_runs():
    R = np.array([20.0, 50.0, 90.0])
    V_m = np.array([100.0, 177.0, 400.0])
    batch = simulate(Params.create(R=R, V_m=V_m, t_end=0.05))
    for j in range(3):
        single = simulate(Params.create(R=R[j], V_m=V_m[j], t_end=0.05))
        for name in ("switchings", "peak_i_L", "v_C_final", "i_L_final", "status"):
            assert batch.metrics[name][j] == single.metrics[name], name
        for name in ("tracking_error", "rms_error"):
            assert batch.metrics[name][j] == pytest.approx(single.metrics[name],
                                                           rel=RTOL_FUSION), name


def test_results_do_not_depend_on_block_size_or_batch_mates():
    p = Params.create(R=np.array([30.0, 60.0]), t_end=np.array([0.013, 0.0201]))
    a = simulate(p)
    b = simulate(p, block_steps=997)
    c = simulate(Params.create(R=30.0, t_end=0.013))
    for name in a.metrics:
        np.testing.assert_array_equal(a.metrics[name], b.metrics[name])
    assert a.metrics["tracking_error"][0] == pytest.approx(c.metrics["tracking_error"],
                                                           rel=RTOL_FUSION)
    assert a.metrics["switchings"][0] == c.metrics["switchings"]


def test_trace_agrees_with_running_metrics():
    p = Params.create(t_end=0.03)
    r = simulate(p, save_every=1)
    tr = r.trace
    assert tr.sizes["t"] == int(p.n_steps) + 1
    n_T = round(2 * math.pi * 1e6 / float(p.reference.omega))
    err = np.abs(tr["v_C"].values - tr["v_C_ref"].values)[-n_T:]
    assert float(r.metrics["tracking_error"]) == pytest.approx(err.max(), rel=1e-15)
    assert float(r.metrics["rms_error"]) == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-12)
    u = tr["u"].values[:-1]
    assert int(r.metrics["switchings"]) == int(np.sum(u[1:] != u[:-1]))
    assert float(r.metrics["v_C_final"]) == tr["v_C"].values[-1]
    # decimated traces are samples of the same trajectory
    d = simulate(p, save_every=7).trace
    np.testing.assert_array_equal(d["v_C"].values[:-1], tr["v_C"].values[:-1:7])
    assert d["t"].values[-1] == pytest.approx(0.03)


def test_fig3_converges_and_above_cutoff_does_not():
    """Fig. 3: the error shrinks from 0.5 s to 4 s; V_m above the predicted cutoff fails."""
    t_end = np.array([0.5, 1.0, 2.0, 3.0, 4.0, 4.0])
    V_m = np.array([177.0] * 5 + [800.0])
    r = simulate(Params.create(t_end=t_end, V_m=V_m))
    err = r.metrics["tracking_error"]
    assert np.all(r.metrics["status"] == Status.OK)
    assert np.all(np.diff(err[:5]) < 0), err
    assert err[0] > 10.0  # still far off at 0.5 s: the 70 V offset decays slowly
    assert err[4] < 0.01 * 177.0  # within 1 % of V_m at 4 s
    assert r.metrics["predicted_stable"][4] and not r.metrics["predicted_stable"][5]
    assert err[5] > 0.1 * 800.0  # above the cutoff the bridge cannot follow


def test_non_finite_system_is_data_and_spares_its_batch_mates():
    """An absurd grid point (L = 1e-300 H overflows the ZOH) is flagged, not raised."""
    r = simulate(Params.create(L=np.array([450e-6, 1e-300]), t_end=1e-3))
    assert r.summary(0)["status"] == "ok" and r.summary(1)["status"] == "non-finite"
    alone = simulate(Params.create(t_end=1e-3))
    assert r.metrics["v_C_final"][0] == alone.metrics["v_C_final"]


def test_float32_inputs_are_refused():
    with pytest.raises(RuntimeError, match="float64"):
        require_float64(jnp.zeros(3, jnp.float32))
    require_float64(jnp.zeros(3))  # float64: fine


def test_block_plan_splits_evenly():
    assert engines.block_plan(100_000, 65_536) == (2, 50_000)
    n_blocks, per = engines.block_plan(4_000_000, 1 << 17)
    assert n_blocks * per >= 4_000_000 and n_blocks * per - 4_000_000 < n_blocks


def test_window_split():
    assert engines.window_split(0, 10, 20) == [(0, 10, False)]
    assert engines.window_split(0, 30, 20) == [(0, 20, False), (20, 30, True)]
    assert engines.window_split(25, 30, 20) == [(25, 30, True)]


def test_blocks_compile_once_and_do_not_retrace():
    """The span program is compiled once per (batch size, layout, window) and reused for
    every block of a long horizon and for new parameter values."""
    p = Params.create(R=np.array([40.0, 60.0]), t_end=0.03)
    simulate(p, engine="xla", block_steps=10_000)  # 3 blocks: lean, lean, window
    before = xla._span._cache_size()
    simulate(Params.create(R=np.array([45.0, 70.0]), t_end=0.03), engine="xla",
             block_steps=10_000)
    assert xla._span._cache_size() == before
