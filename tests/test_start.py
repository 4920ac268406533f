"""Steady-state starts (``start = "reference"``) and the convergence metric."""

from __future__ import annotations

import numpy as np
import pytest

from hybrid_inverter import Params, simulate
from hybrid_inverter.model import theory


@pytest.mark.parametrize("load, extra", [("R", {}), ("RL", {"r_L": 0.05}),
                                         ("RLC", {"r_L": 0.05})])
def test_a_reference_start_is_pi_z0_and_tracks_from_the_first_period(load, extra):
    from hybrid_inverter.model import plant as plant_mod
    from hybrid_inverter.model.circuits import circuit_values

    p = Params.create(load=load, R=30.0, t_end=0.01, start="reference", **extra)
    r = simulate(p, save_every=1)
    lt = plant_mod.LOADS[plant_mod.LOAD_NAMES.index(load)]
    A, B = plant_mod.circuit(lt, circuit_values(p.flat(), np.arange(1), hat=True))
    Pi = theory.solve(A, B, np.asarray([p.reference.omega])).Pi[0]
    x0 = Pi @ np.array([0.0, p.reference.V_m])
    tr = r.trace
    assert tr["v_C"].values[0] == pytest.approx(x0[0], abs=1e-9)
    assert tr["i_L"].values[0] == pytest.approx(x0[1], rel=1e-12)
    assert tr["i_L"].values[0] == pytest.approx(tr["i_L_ref"].values[0], rel=1e-12)
    # from the 70 V offset the first period is far off; from the reference it tracks
    given = simulate(Params.create(load=load, R=30.0, t_end=0.01, **extra))
    assert r.metrics["tracking_error"] < 0.02 * 177.0 < given.metrics["tracking_error"]


def test_a_reference_start_of_parallel_inverters_and_in_a_batch():
    p = Params.create(n_inverters=2, R=25.0, r_L=0.01, t_end=0.01,
                      start=np.array(["given", "reference"]))
    r = simulate(p)
    te = r.metrics["tracking_error"]
    assert te[1] < 0.02 * 177.0 < te[0]
    # the same system alone: a batch does not change it
    alone = simulate(Params.create(n_inverters=2, R=25.0, r_L=0.01, t_end=0.01,
                                   start="reference"))
    assert alone.metrics["tracking_error"] == pytest.approx(te[1], rel=1e-12)


def test_the_error_decay_rate_separates_converging_slowly_from_not_tracking():
    # the case: R = 150 ohm, V_m = 200 V converges slowly from the 70 V start
    slow = simulate(Params.create(R=150.0, V_m=200.0, t_end=0.5))
    m = slow.metrics
    assert m["tracking_error"] > 0.01 * 200.0 and m["error_decay_rate"] > 0.1
    period = round(1e6 / 60.0) / 1e6  # the window: a whole number of samples
    assert m["error_decay_rate"] == pytest.approx(
        -np.log(m["tracking_error"] / m["previous_error"]) / period, rel=1e-9)
    # the rate foretells the error 1.5 s later (measured: 5.00 V predicted, 5.30 V run)
    later = simulate(Params.create(R=150.0, V_m=200.0, t_end=2.0)).metrics
    predicted = m["tracking_error"] * np.exp(-m["error_decay_rate"] * 1.5)
    assert predicted == pytest.approx(later["tracking_error"], rel=0.25)
    # started on the reference the same point is tracked at once (what is left is the
    # sampled law's ripple, whose period-to-period changes the rate then measures)
    on_ref = simulate(Params.create(R=150.0, V_m=200.0, t_end=0.5, start="reference"))
    assert on_ref.metrics["tracking_error"] < 0.01 * 200.0
    short = simulate(Params.create(t_end=0.01))  # shorter than two periods: no rate
    assert np.isnan(short.metrics["error_decay_rate"])
