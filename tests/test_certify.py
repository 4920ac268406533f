"""cvxpy certificates: the closed form, both sides of every margin, robust P, failures."""

import json
import sys

import numpy as np
import pytest
from conftest import cli

from hybrid_inverter.analysis import certify as cert
from hybrid_inverter.model import plant
from hybrid_inverter.sweeps.certify import certify_sweep
from hybrid_inverter.sweeps.spec import parse_spec
from hybrid_inverter.sweeps.sweep import open_sweep, run_sweep

#: The SDP solves an equality system; Clarabel reaches it to about 1e-10 relative.
RTOL_SDP = 1e-8


def test_sdp_matches_closed_form_over_random_parameters():
    rng = np.random.default_rng(11)
    sdp = cert.LyapunovSDP()
    for _ in range(25):
        R, L, C = rng.uniform(2, 300), rng.uniform(50e-6, 5e-3), rng.uniform(50e-6, 10e-3)
        alpha = rng.uniform(0.1, 10)
        r = sdp.solve(R, L, C, alpha)
        assert r.certified, r.message
        assert r.relative_difference < RTOL_SDP
        np.testing.assert_allclose(r.eig_lyapunov, [-alpha, -alpha], rtol=1e-6)


def test_table_I_certificate_fields():
    r = cert.certify_P().to_dict()
    for key in ("P_closed_form", "P_certified", "relative_difference", "solver", "status",
                "eig_lyapunov", "eig_P", "tolerances"):
        assert key in r
    assert r["solver"] == "CLARABEL" and r["status"] == "optimal" and r["certified"]


def test_infeasible_problem_is_reported_not_raised():
    """An unstable A has no P > 0 with A^T P + P A = -I: not certified, no exception."""
    r = cert.LyapunovSDP().solve_matrix(np.array([[1.0, 0.0], [0.0, -1.0]]))
    assert not r.certified
    assert r.status.startswith("infeasible") or r.P_certified is None or r.eig_P[0] <= 0


def test_fixed_controller_range_both_sides():
    r = cert.fixed_controller_range(50.0)
    assert r.checked
    assert r.R_max == pytest.approx(58.99997, rel=1e-5)  # = p22 / C of the model
    P = np.asarray(cert._P_closed(50.0, 450e-6, 2.5e-3, 1.0))
    for eps in (1e-3, 1e-6):
        assert cert.lyapunov_max_eig(P, r.R_max * (1 - eps), 450e-6, 2.5e-3) < 0
        assert cert.lyapunov_max_eig(P, r.R_max * (1 + eps), 450e-6, 2.5e-3) > 0
        assert cert.lyapunov_max_eig(P, r.R_min * (1 + eps), 450e-6, 2.5e-3) < 0
        assert cert.lyapunov_max_eig(P, r.R_min * (1 - eps), 450e-6, 2.5e-3) > 0
    # a mismatched inductance takes the numerical path and still checks both sides
    m = cert.fixed_controller_range(50.0, L_hat=600e-6)
    assert m.checked and m.R_max < 100


def test_robust_P_holds_at_many_interior_points():
    L, C = (449e-6, 451e-6), (2.495e-3, 2.505e-3)  # +-0.2 %
    r = cert.robust_common_P((30.0, 80.0), L, C)
    assert r.certified, r.message
    P = np.asarray(r.P)
    rng = np.random.default_rng(5)
    for _ in range(500):
        assert cert.lyapunov_max_eig(P, rng.uniform(30, 80), rng.uniform(*L),
                                     rng.uniform(*C)) < 0


def test_no_common_P_for_a_one_percent_inductance_range():
    """Damping (4 1/s) is tiny against the resonance (943 rad/s): one quadratic function
    cannot serve a 1 % range of L. Reported as not certified, not raised."""
    r = cert.robust_common_P((50.0, 50.0), (445.5e-6, 454.5e-6))
    assert not r.certified and r.decay_rate < 0


def test_robust_range_bisection_both_sides():
    g = cert.largest_robust_range(50.0, min_decay_rate=1.0, iterations=20)
    assert g["certified"] and 1.5 < g["rho"] < 5
    inside = cert.robust_common_P((50 / (g["rho"] * 0.98), 50 * g["rho"] * 0.98),
                                  min_decay_rate=1.0)
    outside = cert.robust_common_P((50 / (g["rho"] * 1.05), 50 * g["rho"] * 1.05),
                                   min_decay_rate=1.0)
    assert inside.certified and not outside.certified
    assert "decay rate" in outside.message


def test_missing_solver_and_failing_solver(monkeypatch):
    with pytest.raises(cert.CertifyError, match="is not installed"):
        cert.LyapunovSDP(solver="NOPE")
    sdp = cert.LyapunovSDP()
    import cvxpy as cp

    def boom(*a, **k):
        raise cp.error.SolverError("the solver failed")

    monkeypatch.setattr(sdp.problem, "solve", boom)
    r = sdp.solve(50.0, 450e-6, 2.5e-3)
    assert not r.certified and r.status == "solver_error"


def test_certificate_maps_join_the_sweep_store(tmp_path):
    spec = parse_spec({"fixed": {"t_end": 0.01, "R_hat": 50.0},
                       "axes": {"R": [40.0, 50.0, 58.0, 60.0, 80.0]}})
    run_sweep(spec, tmp_path / "s")
    summary = certify_sweep(spec, tmp_path / "s")
    assert summary["n_unique"] == 1 and summary["n_P_certified"] == 5
    ds = open_sweep(tmp_path / "s").load()
    np.testing.assert_array_equal(ds["certified_plant"].values, [True, True, True, False, False])
    np.testing.assert_array_equal(ds["certified_stable"].values,
                                  [False, True, False, False, False])  # matched only at 50
    assert np.isfinite(ds["tracking_error"].values).all()  # simulation results kept


# -- any load type -----------------------------------------------------------------------------

@pytest.mark.parametrize("load", ["RL", "RLC"])
def test_every_certificate_works_for_other_loads(load):
    from hybrid_inverter import Params
    from hybrid_inverter.model import theory

    p = Params.create(load=load, r_L=0.1)
    r = cert.certify_P(params=p)
    assert r.certified and r.relative_difference < RTOL_SDP
    assert np.asarray(r.P_certified).shape == (3, 3)
    A = cert.plant_A(p)(50.0)
    np.testing.assert_allclose(r.P_closed_form, theory.lyapunov(A, 1.0), rtol=1e-12)
    # a controller built for R_hat = 50: the certified plant loads, checked on both sides
    rng = cert.fixed_controller_range(50.0, params=p)
    assert rng.checked and rng.R_min < 50.0 < rng.R_max
    P = cert.model_P(p)
    eps = 1e-3
    for R in (rng.R_min * (1 + eps), min(rng.R_max * (1 - eps), 1e6)):
        assert cert.lyapunov_max_eig(P, R, A_of=cert.plant_A(p)) < 0
    # one P for an interval of R, verified inside
    b = cert.robust_common_P((30.0, 80.0), params=p, min_decay_rate=1e-3)
    assert b.certified and b.verified_points > 100
    with pytest.raises(ValueError, match="range of R only"):
        cert.robust_common_P((30.0, 80.0), (4e-4, 5e-4), params=p)


def test_a_model_that_is_not_hurwitz_is_not_certified_and_does_not_raise():
    from hybrid_inverter import Params

    p = Params.create(load="RLC", r_L=0.0)
    r = cert.certify_P(params=p)
    assert not r.certified and r.status == "not_hurwitz" and r.P_closed_form is None
    assert not cert.fixed_controller_range(50.0, params=p).checked


def test_certificate_maps_over_load_types(tmp_path):
    spec = parse_spec({"fixed": {"t_end": 0.005, "r_L": 0.1},
                       "axes": {"load": ["R", "RL", "RLC"], "R": [30.0, 50.0]}})
    summary = certify_sweep(spec, tmp_path / "s")
    assert summary["n_unique"] == 6 and summary["n_P_certified"] == 6
    run_sweep(spec, tmp_path / "s")
    ds = open_sweep(tmp_path / "s").load()
    assert ds["certified_stable"].values.all()
    assert list(ds["load"].values) == [0.0, 1.0, 2.0]
    assert ds["load"].attrs["choices"] == list(plant.LOAD_NAMES)
    assert (ds["status"].values == 0).all()


def run_cli(*args):
    return cli("certify", *args)  # the command line's main, in this process


@pytest.mark.slow  # over 15 s here: the slow suite (python -m pytest -m slow)
def test_cli_certify_json_and_options():
    proc = run_cli("--json", "--set", "R=80", "--robust", "R=30:80",
                   "--fixed-controller", "R_hat=50", "--plant-range", "R=40:55")
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    for key in ("P_closed_form", "P_certified", "relative_difference", "solver", "status"):
        assert key in d
    assert d["parameters"]["R"] == 80.0
    assert d["robust"]["certified"]
    assert d["fixed_controller"]["plant_range_certified"] is True
    text = run_cli()
    assert text.returncode == 0 and "CERTIFIED" in text.stdout
    rl = run_cli("--set", "load=RL", "--fixed-controller", "R_hat=50")
    assert rl.returncode == 0 and "load = RL" in rl.stdout and "CERTIFIED" in rl.stdout
    bad = run_cli("--set", "load=RLC")  # r_L = 0: not Hurwitz, no P; said, not raised
    assert bad.returncode == 1 and "not Hurwitz" in bad.stdout and not bad.stderr


@pytest.mark.parametrize("args, fragment", [
    (["--robust", "R=80:30"], "need 0 < LOW <= HIGH"),
    (["--robust", "V_m=1:2"], "ranges are for R, L or C"),
    (["--plant-range", "R=1:2"], "--plant-range needs --fixed-controller"),
    (["--fixed-controller", "R=50"], "expected R_hat=VALUE"),
    (["--solver", "NOPE"], "solver 'NOPE' is not installed"),
    (["--set", "C=-1"], "C = -1 is out of range"),
])
def test_cli_certify_bad_input(args, fragment):
    proc = run_cli(*args)
    assert proc.returncode == 2
    assert fragment in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_cvxpy_absent_gives_a_clear_message(monkeypatch):
    monkeypatch.setitem(sys.modules, "cvxpy", None)  # import cvxpy now raises ImportError
    with pytest.raises(cert.CertifyError, match="needs cvxpy"):
        cert.certify_P()


def test_cli_fixed_controller_beside_an_empirical_sweep(tmp_path):
    spec = parse_spec({"fixed": {"t_end": 0.01, "R_hat": 50.0},
                       "axes": {"R": [40.0, 50.0, 58.0, 60.0, 80.0]}})
    run_sweep(spec, tmp_path / "s")
    proc = run_cli("--fixed-controller", "R_hat=50", "--empirical", str(tmp_path / "s"),
                   "--json")
    assert proc.returncode == 0, proc.stderr
    e = json.loads(proc.stdout)["fixed_controller"]["empirical"]
    assert e["n_points"] == 5
    assert (e["certified_and_tracked"] + e["certified_not_tracked"]
            + e["tracked_not_certified"] + e["neither"]) == 5
    assert e["certified_and_tracked"] + e["certified_not_tracked"] == 3  # 40, 50, 58 < 59


def test_certify_sampled_says_what_it_certifies_and_exits_by_it():
    out = run_cli("--sampled", "--no-dp")  # (the DP, certified: tests/test_band_dp.py)
    assert out.returncode == 1, out.stderr  # Table I: a bound, but not below V_m
    assert "status: vacuous" in out.stdout and "968.4 V" in out.stdout
    assert "200.2 V" in out.stdout  # the band's bound, the least of them
    assert "148.7 V" in out.stdout  # the witness: no bound of its kind below it
    assert run_cli("--no-dp").returncode == 2  # only with --sampled
    assert run_cli("--sampled", "--no-dp", "--slow-feedback").returncode == 2
    ok = run_cli("--sampled", "--no-dp", "--set", "R=2", "--json")
    assert ok.returncode == 0, ok.stderr
    r = json.loads(ok.stdout)
    assert r["status"] == "certified" and r["error"] < r["V_m"]
    assert r["error"] <= r["law_error"] and r["sdp"]["solves"] > 0
    assert r["ingredients"]["T"] == pytest.approx(1e-6)
    both = run_cli("--sampled", "--robust", "R=30:80")
    assert both.returncode == 2 and "Traceback" not in both.stderr
    assert len(both.stderr.strip().splitlines()) == 1


def test_certify_sampled_names_why_there_is_no_bound():
    from hybrid_inverter import Params
    from hybrid_inverter.sweeps.certify import certify_sampled

    for kw, status, why in (({"V_m": 900.0}, "not certified", "V_m ||Gamma|| = 1.26"),
                            ({"noise_v": 0.1}, "not covered", "noise"),
                            ({"R_hat": 60.0}, "not covered", "model is not the plant"),
                            ({"load": "harmonic"}, "not covered", "no theorem covers it"),
                            ({"n_inverters": 2}, "not covered", "the decentralised law"),
                            ({"n_inverters": 2, "r_L": 0.1, "L_line": 1e-3}, "not covered",
                             "lines to the load")):
        r = certify_sampled(Params.create(**kw), floor=False)
        assert r["status"] == status and why in r["reason"] and r["error"] is None, r
    with pytest.raises(cert.CertifyError, match="one system"):
        certify_sampled(Params.create(R=[10.0, 20.0]))
