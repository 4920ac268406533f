"""The certified bound of the sampled law (DESIGN.md 5.7, hybrid_inverter.model.certificate):
a theorem, so every simulation must stay below it at every sample, a disturbance within
its bound included; where it does not apply it is NaN, where it gives nothing inf; and a
wrong bound is caught by the check the report applies."""

import numpy as np
import pytest

from hybrid_inverter import Params, simulate
from hybrid_inverter.analysis import criteria
from hybrid_inverter.analysis.certify import sampled_P
from hybrid_inverter.analysis.robust_floor import robust_floor
from hybrid_inverter.model import certificate
from hybrid_inverter.model.params import PARAMETERS
from hybrid_inverter.sim import program

#: The cases a certificate covers: load types, the law's variants, a start far outside
CASES = [
    {},
    {"load": "RL"},
    {"load": "RLC", "r_L": 0.1},
    {"delay": 2},
    {"dwell": 3},
    {"hysteresis": 0.5},
    {"delay": 1, "dwell": 2, "hysteresis": 0.2},
    {"R": 2.0, "V_m": 300.0},
]
#: a start far outside the ultimate set (W(0) well above its level): the transient
FAR = {"v_C0": 40000.0, "i_L0": -3000.0}
CASES.append(FAR)


def _traced(params):
    """A batch's run with every sample traced, its |v_C - v_C_ref| (systems, samples), the
    certified bound at each sample's time from each run's start, and the certificates."""
    r = simulate(params, save_every=1)
    tr = r.trace.transpose("system", "t")
    t = np.asarray(tr["t"].values)
    err = np.abs(np.asarray(tr["v_C"].values) - np.asarray(tr["v_C_ref"].values))
    prog = program.build(params)
    W0 = prog.info["certified_W0"]
    bound = np.full(err.shape, np.nan)
    for at, _, _, _, _, b in prog.info["certificates"]:
        bound[at] = certificate.bound_at(b.gamma[:, None], b.mu[:, None], b.pinv11[:, None],
                                         W0[at, None], t[None, :])
    return r, err, bound, prog.info["certificates"]


def test_every_sample_of_every_run_stays_below_its_certified_bound():
    # the cases in one batch (one trace kernel): every sample of each against the bound at
    # its time, from its own start
    keys = sorted({k for kw in CASES for k in kw})
    default = {**{k: PARAMETERS[k].default for k in keys}, "load": "R"}
    values = {k: [kw.get(k, default[k]) for kw in CASES] for k in keys}
    r, err, bound, certificates = _traced(Params.create(f_s=1e5, t_end=0.1, **values))
    ultimate = np.full(len(CASES), np.nan)
    for at, _, _, _, _, b in certificates:
        ultimate[at] = b.error
    assert np.all(np.isfinite(bound))
    assert np.all(err <= bound * (1 + criteria.ROUNDING))
    # the metrics are the same bound: the ultimate one, and the window's from this start
    np.testing.assert_allclose(r.metrics["certified_error_sampled"], ultimate, rtol=1e-12)
    assert np.all(r.metrics["tracking_error"] <= r.metrics["certified_error_window"])
    far = CASES.index(FAR)  # the transient is what bounds its start
    assert bound[far, 0] > 3 * ultimate[far] and err[far, 0] > ultimate[far]
    assert err[far, -1] < ultimate[far]  # and it entered


@pytest.mark.parametrize("kw", [{}, {"R": 2.0}, {"f_s": 2e5}])
def test_a_disturbance_within_its_bound_stays_below_it_too(kw):
    # the witness holds the error as high as a held disturbance |w| <= V_m ||Gamma|| can:
    # the theorem covers it, so its bound is above
    params = Params.create(**kw)
    fl = robust_floor(params, t_end=1.5)
    bound = float(simulate(Params.create(t_end=0.01, **kw)).metrics["certified_error_sampled"])
    assert fl.floor <= bound
    assert fl.floor > 0.03 * bound  # not far below either: 6.5x for Table I, 20x at R = 2


def test_a_wrong_bound_is_caught_by_the_check():
    # the same argument without the sampling terms (a decision of age 0) claims what the
    # simulation does not do: the report's check fails on it
    params = Params.create(f_s=1e5, t_end=0.3, R=[5.0, 50.0], V_m=[100.0, 177.0])
    r = simulate(params)
    err, right = r.metrics["tracking_error"], r.metrics["certified_error_window"]
    assert criteria.bound_holds(err, right)["holds"]
    prog = program.build(params)
    (_, A, B, P, K, b), = prog.info["certificates"]
    wrong = certificate.sampled_bound(A, B, P, b.u_bar, 1e-12 * b.T, K=K)
    check = criteria.bound_holds(err, wrong.error)
    assert not check["holds"] and check["violations"] == 2


def test_where_it_does_not_apply_it_is_nan_and_where_it_gives_nothing_inf():
    # (what the metrics report: the program's numbers, built without running)
    nan = [{"R_hat": 60.0}, {"noise_v": 0.1}, {"load": "rectifier"}, {"n_inverters": 2},
           {"controller": "feedforward"}, {"estimator": "on"}]
    for kw in nan:
        info = program.build(Params.create(t_end=0.01, f_s=1e5, **kw)).info
        assert np.isnan(info["certified"][0]) and np.isnan(info["certified_window"][0]), kw
    info = program.build(Params.create(t_end=0.01, f_s=1e5, V_m=800.0)).info  # margin > 1
    assert np.isinf(info["certified"][0]) and np.isinf(info["certified_window"][0])
    # a Hurwitz plant under a bounded input stays bounded however old the decision: the
    # bound exists, and says so only
    prog = program.build(Params.create())
    (_, A, B, P, K, b), = prog.info["certificates"]
    old = certificate.sampled_bound(A, B, P, b.u_bar, 1e-2, K=K).error[0]
    assert np.isfinite(old) and old > 1e6


def test_the_bound_falls_with_the_rate_and_grows_with_the_delay():
    f_s = np.array([2e4, 1e5, 1e6, 1e7])
    b0 = simulate(Params.create(t_end=0.001, f_s=f_s)).metrics["certified_error_sampled"]
    b1 = simulate(Params.create(t_end=0.001, f_s=f_s, delay=1)).metrics[
        "certified_error_sampled"]
    assert np.all(np.diff(b0) < 0) and np.all(b1 > b0)
    assert b0[2] == pytest.approx(968.5, abs=0.5)  # Table I at 1 MHz (DESIGN.md 5.7: 970)


def test_the_time_to_enter_and_the_bound_at_a_time():
    g, mu, pinv = np.array([4.0]), np.array([2.0]), np.array([0.25])
    assert certificate.bound_at(g, mu, pinv, [100.0], [0.0])[0] == pytest.approx(5.0)
    assert certificate.bound_at(g, mu, pinv, [1.0], [0.0])[0] == pytest.approx(1.0)  # inside
    t = certificate.entry_time(g, mu, [100.0], eta=0.01)[0]
    assert t == pytest.approx(np.log(96.0 / 0.04) / 2.0)
    assert certificate.bound_at(g, mu, pinv, [100.0], [t])[0] ** 2 / 0.25 == pytest.approx(
        4.04)
    assert certificate.entry_time(g, mu, [3.0])[0] == 0.0
    assert np.isinf(certificate.entry_time(np.array([np.inf]), mu, [3.0])[0])


def test_a_P_chosen_by_an_SDP_sharpens_the_RL_bound_and_is_verified_afresh():
    pytest.importorskip("cvxpy")
    for kw, better in (({"load": "RL"}, 3.0), ({}, 1.0)):
        prog = program.build(Params.create(**kw))
        (_, A, B, P, K, b), = prog.info["certificates"]
        r = sampled_P(A[0], B[0], P[0], K[0], b.u_bar[0], float(b.T[0]))
        assert r.law_error == pytest.approx(float(b.error[0]))
        assert r.error <= r.law_error / better
        if r.improved:  # its P is any P > 0 with P B = K: the bound of that P, recomputed
            assert np.all(np.linalg.eigvalsh(r.P) > 0)
            again = certificate.sampled_bound(A, B, r.P[None], b.u_bar, b.T, K=K)
            assert float(again.error[0]) == pytest.approx(r.error, rel=1e-12)
    # and it is a certificate: a run of the RL load stays below it
    params = Params.create(load="RL", f_s=1e5, t_end=0.2)
    prog = program.build(params)
    (_, A, B, P, K, b), = prog.info["certificates"]
    r = sampled_P(A[0], B[0], P[0], K[0], b.u_bar[0], float(b.T[0]))
    assert r.improved
    assert float(simulate(params).metrics["tracking_error"]) <= r.error


def test_parallel_inverters_under_the_centralised_law_stay_below_theirs():
    # DESIGN.md 5.5: one W for the whole circuit, one term per bridge; two mismatched
    # inverters (and three with hysteresis) on one node, every sample against the bound
    params = Params.create(f_s=1e5, t_end=0.1, n_inverters=[2, 3], R=[25.0, 50.0 / 3],
                           r_L=0.1, coordination="centralised", **{"L.1": [540e-6, 450e-6]},
                           hysteresis=[0.0, 0.5], v_C0=[70.0, 3000.0])
    r, err, bound, certificates = _traced(params)
    assert all(B.shape[-1] in (2, 3) for _, _, B, _, _, _ in certificates)  # one per bridge
    assert np.all(np.isfinite(bound))
    assert np.all(err <= bound * (1 + criteria.ROUNDING))
    assert np.all(r.metrics["tracking_error"] <= r.metrics["certified_error_window"])
    # the decentralised law and lines are not covered
    for kw in ({"coordination": "decentralised"}, {"L_line": 1e-3}):
        info = program.build(Params.create(n_inverters=2, R=25.0, r_L=0.1, **kw)).info
        assert np.isnan(info["certified"][0]), kw


def test_after_an_event_the_window_bound_is_not_claimed():
    # the window's bound is from the run's start under one set of parameters: a scheduled
    # run has no such bound (the ultimate one is its last segment's); horizons change
    # nothing (the last window is the run's own)
    from hybrid_inverter import Event, Scenario, run_scenario

    r = simulate(Params.create(f_s=1e5, t_end=0.2), horizons=[0.1])
    assert float(r.metrics["certified_error_window"]) == float(simulate(Params.create(
        f_s=1e5, t_end=0.2)).metrics["certified_error_window"])
    step = run_scenario(Scenario({"f_s": 1e5, "t_end": 0.2},
                                 (Event(t=0.1, changes={"R": 25.0}, controller="updated"),)))
    assert np.isnan(float(step.metrics["certified_error_window"]))
    after = simulate(Params.create(f_s=1e5, t_end=0.2, R=25.0)).metrics
    assert float(step.metrics["certified_error_sampled"]) == float(
        after["certified_error_sampled"])
