"""The general core: any linear load, the theory for it, the law variants, the metrics.

Every engine is checked against an independent per-step NumPy reference written here from
DESIGN.md 5.1-5.3: the circuit equations typed out again, the ZOH from scipy's expm, P
from scipy's Lyapunov solver, Pi and Gamma from the transfer function (not from the
tool's linear system), the reference from sin/cos, and the law's variants as a plain loop.
"""

import math

import numpy as np
import pytest
import scipy.linalg

from hybrid_inverter import Params, simulate
from hybrid_inverter.core import metrics
from hybrid_inverter.model import closed_form as model
from hybrid_inverter.model import plant, theory
from hybrid_inverter.model.params import ParameterError
from hybrid_inverter.sim import program
from hybrid_inverter.sim.engines import numba_cpu
from hybrid_inverter.util.status import Status

OMEGA = 2 * math.pi * 60
#: Metrics of two float64 implementations of the same sampled system (same decisions).
RTOL = 1e-9


def circuit(load, R, L, C, V_DC, L_o, C_o, r_L):
    """The circuit equations of DESIGN.md 5.1, typed out again."""
    if load == "R":
        A = [[-1 / (R * C), 1 / C], [-1 / L, -r_L / L]]
    elif load == "RL":
        A = [[0, 1 / C, -1 / C], [-1 / L, -r_L / L, 0], [1 / L_o, 0, -R / L_o]]
    else:
        Ct = C + C_o
        A = [[-1 / (R * Ct), 1 / Ct, -1 / Ct], [-1 / L, -r_L / L, 0], [1 / L_o, 0, 0]]
    A = np.array(A, float)
    B = np.zeros(len(A))
    B[1] = V_DC / (2 * L)
    return A, B


def regulator_by_transfer_function(A, B, omega):
    """Pi, Gamma from q = p1 + j p2 = -(A - j omega I)^-1 B gamma with q_1 = 1."""
    r = np.linalg.solve(A - 1j * omega * np.eye(len(A)), B)
    gamma = -1.0 / r[0]
    q = -r * gamma
    return np.stack([q.real, q.imag], axis=1), np.array([gamma.real, gamma.imag])


def reference_run(d, load, n_steps, delay=0, dwell=1, hysteresis=0.0):
    """One system, sample by sample (DESIGN.md 2, 5.2, 5.3)."""
    vals = [d[k] for k in ("R", "L", "C", "V_DC", "L_o", "C_o", "r_L")]
    hats = [d[k + "_hat"] if k + "_hat" in d else d[k] for k in
            ("R", "L", "C", "V_DC", "L_o", "C_o", "r_L")]
    A, B = circuit(load, *vals)
    A_h, B_h = circuit(load, *hats)
    n = len(A)
    P = scipy.linalg.solve_continuous_lyapunov(A_h.T, -d["alpha"] * np.eye(n))
    Pi, _ = regulator_by_transfer_function(A_h, B_h, d["omega"])
    g = B_h @ P
    band = hysteresis * g[1]
    dt = 1.0 / d["f_s"]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, B
    E = scipy.linalg.expm(M * dt)
    Ad, Bd = E[:n, :n], E[:n, n]
    n_T = max(1, round(2 * math.pi * d["f_s"] / d["omega"]))
    k_win = max(0, n_steps - n_T + 1)
    x = np.zeros(n)
    x[0], x[1] = d["v_C0"], d["i_L0"]
    if n > 2:
        x[2] = d["i_o0"]

    def z_at(k):
        return d["V_m"] * np.array([math.sin(d["omega"] * k * dt), math.cos(d["omega"] * k * dt)])

    sigmas = []
    us = []
    u_prev = None
    k_last = 0
    errs, vs, za, zb, peak = [], [], [], [], 0.0
    for k in range(n_steps + 1):
        z = z_at(k)
        e_v = x[0] - z[0]
        peak = max(peak, abs(x[1]))
        if k >= k_win:
            errs.append(e_v)
            vs.append(x[0])
            za.append(x[0] * z[0] / np.hypot(*z))
            zb.append(x[0] * z[1] / np.hypot(*z))
        if k == n_steps:
            break
        sigmas.append(g @ (x - Pi @ z))
        s = sigmas[k - delay] if k >= delay else sigmas[0]
        w = -1.0 if s >= 0 else 1.0
        if u_prev is None:
            u_prev = -1.0 if sigmas[0] >= 0 else 1.0
        if abs(s) < band:
            w = u_prev
        u = w
        if w != u_prev:
            if k - k_last >= dwell:
                k_last = k
            else:
                u = u_prev
        us.append(u)
        u_prev = u
        x = Ad @ x + Bd * u
    errs, vs = np.asarray(errs), np.asarray(vs)
    a, b = 2 * np.mean(za), 2 * np.mean(zb)
    v1 = (a * a + b * b) / 2
    us = np.asarray(us)
    return dict(tracking_error=np.max(np.abs(errs)), rms_error=np.sqrt(np.mean(errs**2)),
                thd=math.sqrt(max(np.mean(vs**2) - v1, 0.0) / v1),
                switchings=int(np.sum(us[1:] != us[:-1])), peak_i_L=peak, v_C_final=x[0],
                i_L_final=x[1])


ENGINES = ["xla", pytest.param("numba", marks=pytest.mark.skipif(
    not numba_cpu.available(), reason="numba is not installed")), "pallas"]

CASES = [
    dict(load="RL", t_end=0.004),
    dict(load="RL", t_end=0.004, L_o=5e-3, R=20.0, r_L=0.2, v_C0=-30.0, i_o0=2.0,
         R_hat=30.0, L_o_hat=8e-3),
    dict(load="RLC", t_end=0.004, r_L=0.1, i_L0=4.0, i_o0=-1.0),
    dict(load="RLC", t_end=0.004, r_L=0.3, C_o=1e-4, C_o_hat=2e-4, f_s=2e5),
    dict(t_end=0.004, delay=1),
    dict(t_end=0.004, delay=3, R=20.0),
    dict(t_end=0.004, dwell=5),
    dict(t_end=0.004, hysteresis=0.5),
    dict(load="RL", t_end=0.004, delay=2, dwell=3, hysteresis=0.3, alpha=7.0),
]


@pytest.mark.parametrize("engine", ENGINES)
def test_every_engine_matches_the_numpy_reference(engine):
    """RL and RLC loads, model mismatch, every law variant and their combination, in one
    batch (systems of different load types and variants share one program)."""
    cases = CASES if engine != "pallas" else CASES[::2]  # interpret mode is slow
    keys = sorted({k for c in cases for k in c})
    defaults = Params.create().as_dict()

    def col(k):
        if k == "load":
            return [c.get("load", "R") for c in cases]
        return [float(c.get(k, defaults[k] if k in defaults else 0.0)) for c in cases]

    p = Params.create({k: col(k) for k in keys})
    got = simulate(p, engine=engine)
    flat = p.flat()
    for j, case in enumerate(cases):
        d = {k: float(np.asarray(v).reshape(-1)[j]) for k, v in flat.as_dict().items()}
        ref = reference_run(d, case.get("load", "R"), int(flat.n_steps[j]),
                            delay=int(d["delay"]), dwell=int(d["dwell"]),
                            hysteresis=d["hysteresis"])
        summary = got.summary(j)
        assert summary["status"] == "ok"
        assert summary["switchings"] == ref["switchings"], case
        for name in ("tracking_error", "rms_error", "peak_i_L", "v_C_final", "i_L_final"):
            assert summary[name] == pytest.approx(ref[name], rel=RTOL, abs=1e-9), (case, name)
        # 4 ms, less than a reference period: no fundamental, so no THD (a number over part
        # of a period would be wrong)
        assert summary["thd"] is None and summary["fundamental_error"] is None, case


def test_the_variants_change_the_run_and_each_one_is_off_at_its_default():
    base = simulate(Params.create(t_end=0.01)).summary()
    # one batch, one layout with every variant: system 0 has each at its default value
    batch = simulate(Params.create(t_end=0.01, delay=[0, 2, 0, 0], dwell=[1, 1, 4, 1],
                                   hysteresis=[0.0, 0.0, 0.0, 0.4]))
    sw = batch.metrics["switchings"]
    for name in ("tracking_error", "rms_error", "peak_i_L", "v_C_final", "i_L_final"):
        assert batch.metrics[name][0] == base[name], name
    assert sw[0] == base["switchings"]
    assert np.all(sw[1:] < base["switchings"]), sw


def test_dwell_bounds_the_switching_frequency():
    for m in (2, 5, 20):
        r = simulate(Params.create(t_end=0.02, dwell=m)).summary()
        assert r["switching_frequency"] <= 1e6 / m + 100


# -- the theory ---------------------------------------------------------------------------

def values(**kw):
    v = dict(R=50.0, L=450e-6, C=2.5e-3, V_DC=1200.0, L_o=20e-3, C_o=plant.C_O_DEFAULT,
             r_L=0.0)
    v.update(kw)
    return v


COVERED = [load for load in plant.LOADS if load.covered]  # the linear passive loads


@pytest.mark.parametrize("load", COVERED, ids=[load.name for load in COVERED])
def test_regulator_and_lyapunov_solve_their_equations(load):
    rng = np.random.default_rng(4)
    n = 200
    v = values(R=rng.uniform(5, 200, n), L=rng.uniform(1e-4, 5e-3, n),
               C=rng.uniform(1e-4, 5e-3, n), L_o=rng.uniform(1e-3, 0.2, n),
               C_o=rng.uniform(1e-5, 1e-3, n), r_L=rng.uniform(0.01, 1.0, n))
    omega = rng.uniform(50, 3000, n)
    alpha = rng.uniform(0.1, 10, n)
    A, B = plant.circuit(load, v)
    sol = theory.solve(A, B, omega, alpha)
    assert np.all(sol.status == Status.OK)
    S = np.zeros((n, 2, 2))
    S[:, 0, 1], S[:, 1, 0] = omega, -omega
    lhs = sol.Pi @ S
    rhs = A @ sol.Pi + B[..., None] * sol.Gamma[:, None, :]
    scale = np.abs(A @ sol.Pi).max(axis=(1, 2)) + np.abs(lhs).max(axis=(1, 2))
    assert np.max(np.abs(lhs - rhs).max(axis=(1, 2)) / scale) < 1e-12
    np.testing.assert_array_equal(sol.Pi[:, 0, :], np.tile([1.0, 0.0], (n, 1)))
    lyap = np.swapaxes(A, 1, 2) @ sol.P + sol.P @ A + alpha[:, None, None] * np.eye(load.n)
    assert np.max(np.abs(lyap).max(axis=(1, 2)) / alpha) < 1e-9
    assert np.all(np.linalg.eigvalsh(sol.P) > 0)
    for j in range(0, n, 37):  # against the transfer function, one by one
        Pi, Gamma = regulator_by_transfer_function(A[j], B[j], omega[j])
        np.testing.assert_allclose(sol.Pi[j], Pi, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(sol.Gamma[j], Gamma, rtol=1e-10)


def test_for_the_R_load_the_theory_equals_the_closed_forms():
    R = np.array([10.0, 50.0, 90.0])
    L, C, V_DC, alpha = 450e-6, 2.5e-3, 1200.0, 2.0
    A, B = plant.circuit(plant.LOADS[0], values(R=R))
    sol = theory.solve(A, B, OMEGA, alpha)
    np.testing.assert_allclose(sol.P, model.P_closed_form(R, L, C, alpha), rtol=1e-12)
    np.testing.assert_allclose(sol.Pi, model.Pi_matrix(R, C, OMEGA), rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(sol.Gamma, model.Gamma_vector(R, L, C, V_DC, OMEGA), rtol=1e-12)
    np.testing.assert_allclose(sol.margin(177.0),
                               model.predicted_margin(R, L, C, V_DC, 177.0, OMEGA), rtol=1e-12)


def test_a_tuned_RLC_load_looks_like_R_at_the_reference():
    """L_o C_o resonating at omega: the parallel L_o C_o is open there, so Pi's first two
    rows and Gamma are those of the R load (with r_L > 0, A Hurwitz)."""
    r = theory.solve(*plant.circuit(plant.LOADS[0], values(r_L=0.1)), OMEGA)
    c = theory.solve(*plant.circuit(plant.LOADS[2], values(r_L=0.1)), OMEGA)
    np.testing.assert_allclose(c.Gamma, r.Gamma, rtol=1e-9)
    np.testing.assert_allclose(c.Pi[:2], r.Pi, rtol=1e-9, atol=1e-12)


def test_RLC_without_r_L_is_a_status_per_point_not_an_exception():
    p = Params.create(load=["RLC", "RLC", "RL"], r_L=[0.0, 0.1, 0.0], t_end=0.002)
    r = simulate(p)
    assert [r.summary(j)["status"] for j in range(3)] == ["model not Hurwitz", "ok", "ok"]
    assert r.summary(0)["theory_status"] == "model not Hurwitz"
    assert math.isnan(r.metrics["tracking_error"][0]) and r.metrics["switchings"][0] == -1
    assert math.isnan(r.metrics["predicted_margin"][0])
    assert not r.metrics["predicted_stable"][0]
    assert Status.NOT_HURWITZ.message.startswith("the controller's model A is not Hurwitz")
    # a plant without r_L under a model with r_L_hat > 0: the law exists, the theorem does not
    q = simulate(Params.create(load="RLC", r_L=0.0, r_L_hat=0.1, t_end=0.002)).summary()
    assert q["status"] == "ok" and q["theory_status"] == "model not Hurwitz"
    assert q["predicted_margin"] is None and q["predicted_stable"] is False


def test_singular_regulator_equations_are_a_status():
    A = np.array([[[-1.0, 0.0], [0.0, -2.0]]])  # the input never reaches v_C
    B = np.array([[0.0, 1.0]])
    sol = theory.solve(A, B, OMEGA)
    assert sol.status[0] == Status.REGULATOR_SINGULAR and np.isnan(sol.margin(1.0)[0])


def test_the_hysteresis_band_is_in_amperes_for_every_load():
    for load in COVERED:
        A, B = plant.circuit(load, values(r_L=0.1))
        sol = theory.solve(A, B, OMEGA, 3.0)
        g, _ = sol.gains(B)
        # an error of h amperes in i_L alone is exactly on the band's edge
        assert g[1] == pytest.approx(B[1] * sol.P[1, 1]) and g[1] > 0


# -- parameters and the metrics registry ----------------------------------------------------

def test_new_parameters_are_checked():
    for bad, match in (({"load": "RC"}, "load = 'RC' is unknown"),
                       ({"delay": 1.5}, "delay = 1.5 .*whole number"),
                       ({"delay": -1}, "delay"), ({"dwell": 0}, "dwell"),
                       ({"hysteresis": -0.1}, "hysteresis"), ({"r_L": -1.0}, "r_L"),
                       ({"L_o": 0.0}, "L_o"), ({"C_o_hat": -1.0}, "C_o_hat")):
        with pytest.raises(ParameterError, match=match):
            Params.create(**bad)
    p = Params.create(load=["R", "RL", "RLC"])
    assert list(p.plant.load) == [0.0, 1.0, 2.0]
    assert Params.create(r_L=0.3).controller.r_L_hat == 0.3  # the model follows the plant


def test_the_droop_layer_refuses_loads_it_cannot_measure():
    with pytest.raises(ParameterError, match="R load only"):
        simulate(Params.create(load="RL", k_p=0.01, t_end=0.001))


def test_every_metric_is_in_the_registry_with_units_and_description():
    r = simulate(Params.create(t_end=0.002))
    # a run computes the default loop metrics and what derives from them (the others,
    # asked for, in tests/test_pq_metrics.py: the whole registry)
    assert set(r.metrics) == set(metrics.computed(metrics.DEFAULT))
    for m in metrics.REGISTRY.values():
        assert m.units and m.description and m.dtype in ("f8", "i8", "i1", "bool")
        assert (m.update is None) == (m.name not in metrics.LOOP)
        assert len(m.rows) == len(m.init)


def test_a_run_computes_only_the_metrics_it_asks_for():
    full = simulate(Params.create(t_end=0.005))
    some = simulate(Params.create(t_end=0.005), metrics=["tracking_error", "switchings"])
    assert "thd" not in some.metrics and "rms_error" not in some.metrics
    for name in ("tracking_error", "switchings", "v_C_final", "switching_frequency"):
        assert some.metrics[name] == full.metrics[name], name


def test_thd_of_a_tracked_sinusoid_is_small_and_of_a_distorted_one_is_not():
    good = simulate(Params.create(v_C0=0.0, i_L0=177 * OMEGA * 2.5e-3, t_end=0.1)).summary()
    assert good["thd"] < 0.02
    bad = simulate(Params.create(V_m=800.0, t_end=0.1)).summary()  # beyond the cutoff
    assert bad["thd"] > 0.05


def test_law_variants_of_a_batch():
    from hybrid_inverter.layers.variants import Delay

    p = Params.create(delay=[0, 3], dwell=[1, 1], hysteresis=[0.0, 0.0])
    assert program.layout_of(p).layers == (Delay(3),)  # only the delay, of the longest


def test_a_sweep_over_a_law_variant_plots_the_switching_frequency_too():
    import matplotlib

    matplotlib.use("Agg")
    import xarray as xr

    from hybrid_inverter.plot import plot_sweep

    d = np.arange(4.0)
    ds = xr.Dataset({"tracking_error": ("delay", [0.4, 0.6, 0.9, 1.4]),
                     "tracked": ("delay", [True, True, True, False]),
                     "status": ("delay", [0, 0, 0, 0]),
                     "predicted_margin": ("delay", [0.25] * 4),
                     "switching_frequency": ("delay", [8.4e5, 3.2e5, 1.9e5, 1.4e5])},
                    coords={"delay": ("delay", d, {"units": "samples"})})
    fig, axes = plot_sweep(ds)
    assert len(fig.axes) == 2  # the error, and the switching frequency on a right axis
    assert "switching frequency" in fig.axes[1].get_ylabel()
    plain = ds.rename({"delay": "V_m"})
    fig2, _ = plot_sweep(plain)
    assert len(fig2.axes) == 1  # any other axis: the error alone


def test_the_load_type_can_change_at_an_event():
    """R -> RL at 5 ms (updated controller): the run carries a third state from the start,
    zero until the RL load is connected, and equals a fresh RL run from the event's state."""
    from hybrid_inverter.sim import engines, program
    from hybrid_inverter.sim.scenario import parse_scenario, run_scenario

    scn = parse_scenario({"fixed": {"t_end": 0.01},
                          "events": [{"t": 0.005, "load": "RL", "controller": "updated"}]})
    got = run_scenario(scn, save_every=100)
    assert got.summary()["status"] == "ok" and got.summary()["load"] == "RL"
    i_o = got.trace["i_o"].values
    t = got.trace["t"].values
    assert np.all(i_o[t <= 0.005] == 0.0) and np.any(i_o[t > 0.0052] != 0.0)
    head = engines.integrate(program.build(Params.create(t_end=0.005)), engine="xla")
    tail = program.build(Params.create(load="RL", t_end=0.005))
    X = np.array(tail.X)
    for name in ("x0", "x1", "z1", "z2", "u_prev", "n_switch", "peak_i_L"):
        X[tail.layout.x[name]] = head.x(name)
    fresh = program.finish(engines.integrate(tail.replace(X=X), engine="xla"))
    assert got.metrics["v_C_final"] == pytest.approx(fresh["v_C_final"][0], rel=1e-9)
    assert got.metrics["switchings"] == fresh["switchings"][0]
