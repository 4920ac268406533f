"""Every criterion of the beyond-the-paper report fed a case it must pass and one it must
fail (hybrid_inverter.analysis.criteria): a criterion that a wrong implementation would meet is a
bug of the report."""

from __future__ import annotations

import numpy as np
import pytest

from hybrid_inverter.analysis import criteria

C, B, L = 0, 1, 2  # converged, bounded, lost


def test_within_one_cell_passes_a_boundary_one_cell_off():
    sim = np.array([[C, C, B, B, L],
                    [C, C, B, L, L]])
    est = np.array([[C, B, B, B, L],   # (0, 1): a neighbour is bounded
                    [C, C, B, B, L]])  # (1, 3): a neighbour is bounded
    got = criteria.within_one_cell(sim, est)
    assert got["holds"] and got["n"] == 10 and got["off_boundary"] == 0
    assert got["agree"] == pytest.approx(0.8)


def test_within_one_cell_fails_an_estimate_wrong_inside_a_region():
    sim = np.full((4, 4), C)
    est = sim.copy()
    est[1, 2] = L  # no neighbour is lost
    got = criteria.within_one_cell(sim, est)
    assert not got["holds"] and got["off_boundary"] == 1
    # the far edge is no neighbour of the first column (no wrap-around)
    sim = np.array([[L, C, C, C]])
    est = np.array([[L, C, C, L]])
    assert not criteria.within_one_cell(sim, est)["holds"]
    # nothing compared: no verdict
    assert not criteria.within_one_cell(np.full(3, -1), np.full(3, C))["holds"]
    # an estimate of one class everywhere on a banded map: every point is on a boundary of
    # the simulation, but the estimate has no boundary at all
    sim = np.array([[C, B, L]] * 3)
    got = criteria.within_one_cell(sim, np.full((3, 3), B))
    assert not got["holds"] and got["off_boundary"] == 6


def test_monotone_passes_and_fails():
    a = np.array([[1.0, 2.0, np.nan, 3.0], [0.5, 0.6, 0.7, 0.8]])
    assert criteria.monotone(a, 1, increasing=True)
    assert not criteria.monotone(a, 1, increasing=False)
    a[1, 2] = 0.6  # not strictly
    assert not criteria.monotone(a, 1, increasing=True)
    assert not criteria.monotone(np.array([[np.nan, 1.0]]), 1, True)  # nothing compared


def test_loglog_slope_of_a_power_law():
    f = np.logspace(4, 7, 7)
    assert criteria.loglog_slope(f, 3.0 / f) == pytest.approx(-1.0)
    assert criteria.loglog_slope(f, 3.0 / f ** 2) == pytest.approx(-2.0)  # fails |s + 1| < 0.1
    assert np.isnan(criteria.loglog_slope([1.0], [1.0]))


def test_divides_rate_passes_the_rate_over_m_and_fails_m_plus_one():
    m = np.array([1.0, 2.0, 4.0, 8.0])
    rate = 842e3 / m[None, :] * np.array([[1.0], [0.1]])
    kept = np.ones(rate.shape, bool)
    assert criteria.divides_rate(rate, m, kept, 0.02)["holds"]
    wrong = 842e3 / (m + 1)[None, :].repeat(2, 0)  # a dwell of m + 1 samples
    wrong[:, 0] = 842e3
    got = criteria.divides_rate(wrong, m, kept, 0.02)
    assert not got["holds"] and got["worst"] > 0.3
    # m = 1's own ratio is 1 by construction: it alone judges nothing
    only_one = kept.copy()
    only_one[:, 1:] = False
    assert not criteria.divides_rate(rate, m, only_one, 0.02)["holds"]
    # lost points are left out
    bad = rate.copy()
    bad[1, 3] *= 2
    assert not criteria.divides_rate(bad, m, kept, 0.02)["holds"]
    kept[1, 3] = False
    assert criteria.divides_rate(bad, m, kept, 0.02)["holds"]


def test_ratio_within():
    assert criteria.ratio_within([4.03, 7.27, np.nan], [4.0, 7.0, 10.0], 0.10)
    assert not criteria.ratio_within([4.03, 8.0], [4.0, 7.0], 0.10)
    assert not criteria.ratio_within([4.0], [4.0], 0.10)  # one point is no law


def test_sufficient():
    stable = np.array([True, True, False])
    assert criteria.sufficient(stable, [True, True, False])
    assert not criteria.sufficient(stable, [True, False, True])  # a stable point fails
    assert not criteria.sufficient([False, False], [True, True])  # nothing predicted


def test_settles_at_offset():
    offset = np.array([14.97, 5.63, 2.50, 0.94, np.nan])
    fe = offset + np.array([0.34, 0.35, 0.36, 0.35, 0.0])
    where = np.array([True, True, True, True, False])
    got = criteria.settles_at_offset(fe, offset, 0.35, where, 0.10)
    assert got["holds"] and got["n"] == 4
    # an error left at 15 V where the theory says 0.94 V: not kept (the old "not lost")
    fe[3] = 15.4
    assert not criteria.settles_at_offset(fe, offset, 0.35, where, 0.10)["holds"]
    # too few points: no claim
    assert not criteria.settles_at_offset(fe[:2], offset[:2], 0.35, where[:2], 0.10)["holds"]


def test_matches_drop():
    drop = np.array([0.5, 2.0, 13.3])
    assert criteria.matches_drop(drop + 0.3, drop, 0.35, 0.10)["holds"]
    assert not criteria.matches_drop(drop + 0.6, drop, 0.35, 0.10)["holds"]


def test_sign_switch():
    L = np.array([1e-3, 2e-3, 2.5e-3, 2.75e-3, 2.85e-3, 3.2e-3, 5e-3])
    k_p = np.array([-1e-4, 0.0, 1e-4])
    sync = np.array([L < 2.8e-3, np.zeros(L.size, bool), L > 2.8e-3])
    sync[0, 3] = False  # inside the band (2.52 to 3.08 mH): not judged
    got = criteria.sign_switch(sync, k_p, L, 2.8e-3, 0.1)  # (k_p = 0 is neither)
    assert got["holds"] and got["below"] == 2.5e-3 and got["above"] == 3.2e-3
    late = np.array([L < 4e-3, L < 0, L > 4e-3])  # the switch between 3.2 and 5 mH
    assert not criteria.sign_switch(late, k_p, L, 2.8e-3, 0.1)["holds"]
    assert not criteria.sign_switch(sync[:1], k_p[:1], L, 2.8e-3, 0.1)["holds"]  # one sign
    # no judged line above the band: no claim
    assert not criteria.sign_switch(sync[:, :5], k_p, L[:5], 2.8e-3, 0.1)["holds"]
    # a grid too coarse for the precision (0.5 and 10 mH around 2.8 mH): no claim
    coarse = np.array([0.5e-3, 10e-3])
    assert not criteria.sign_switch(np.array([[True, False], [False, False], [False, True]]),
                                    k_p, coarse, 2.8e-3, 0.1)["holds"]


def test_fewer_switchings_and_dominated():
    front = [{"rate": 1e5, "error": 3.0}, {"rate": 1.4e5, "error": 0.4},
             {"rate": 4e5, "error": 0.24}]
    plain = {"rate": 8.4e5, "error": 0.36}
    got = criteria.fewer_switchings(front, plain, 1.77, 4.0)
    assert got["holds"] and got["best"]["rate"] == 1.4e5 and got["factor"] == 6.0
    assert not criteria.fewer_switchings(front, plain, 0.3, 4.0)["holds"]  # 2.1 times only
    assert not criteria.fewer_switchings(front[:1], plain, 1.77, 4.0)["holds"]  # none below
    assert criteria.dominated(front, plain) == [front[2]]
    assert criteria.dominated(front, {"rate": 1e5, "error": 0.2}) == []  # on the front


def test_all_below():
    assert criteria.all_below([0.3, 0.5], 1.77)
    assert not criteria.all_below([0.3, 2.0], 1.77)
    assert not criteria.all_below([0.3, np.nan], 1.77)  # a point that did not run
    assert not criteria.all_below([0.3, 0.5], 1.77, [True, False])  # a status not ok
    assert not criteria.all_below([], 1.77)


def test_shares_as_predicted_and_smaller_everywhere():
    err, circ = np.array([0.001, 0.02, 0.005]), np.array([0.01, 0.01, 0.3])
    lost = np.array([False, False, False])
    assert criteria.shares_as_predicted(err, circ, lost, [True, False, False], 0.01, 0.05)
    assert not criteria.shares_as_predicted(err, circ, lost, [True, True, False], 0.01, 0.05)
    assert not criteria.shares_as_predicted(err, circ, lost, [True, False, True], 0.01, 0.05)
    assert not criteria.shares_as_predicted(err, circ, ~lost, [True, False, False], 0.01,
                                            0.05)
    assert not criteria.shares_as_predicted(err, circ, lost, [False] * 3, 0.01, 0.05)
    assert criteria.smaller_everywhere([0.009, 0.007], [0.015, 0.012])
    assert not criteria.smaller_everywhere([0.009, 0.013], [0.015, 0.012])


def test_bound_holds_passes_a_bound_above_and_fails_one_below_or_unchecked():
    measured = np.array([1.0, 2.0, 3.0, np.nan])
    bound = np.array([2.0, 2.0, np.inf, np.nan])  # equal counts; inf, NaN are not checked
    r = criteria.bound_holds(measured, bound)
    assert r["holds"] and r["n_bounded"] == 2 and r["n_no_certificate"] == 1
    assert r["n_not_covered"] == 1 and r["worst_ratio"] == 1.0
    assert not criteria.bound_holds([2.0 + 1e-9, 1.0], [2.0, 2.0])["holds"]  # past rounding
    assert criteria.bound_holds([2.0 * (1 + 1e-13)], [2.0])["holds"]  # within rounding
    assert not criteria.bound_holds([np.nan, 1.0], [2.0, 2.0])["holds"]  # not run: no check
    assert not criteria.bound_holds([1.0], [np.inf])["holds"]  # nothing certified at all
