"""The band bound's refinement by the rotation's worst case (hybrid_inverter.analysis.band_dp):
the game's value against cases whose value is known and against sampled play, the bound
for Table I, and where it must say it has none."""

import json
import math

import numpy as np
import pytest
from conftest import cli

from hybrid_inverter import Params
from hybrid_inverter.analysis import band_dp as dp


def _play(alo, ahi, lam, rng, steps=400):
    """One admissible play: a random start and random angles in the intervals; the sum
    sum_i lam^i f(theta_{k-i}) at its last sample (the schedule cycled)."""
    P = alo.size
    theta, total = rng.uniform(), 0.0
    for j in range(steps):
        k = j % P
        theta = (theta + rng.uniform(alo[k], ahi[k])) % 1.0
        total = lam * total + 2.0 * theta - 1.0
    return total


def test_the_value_of_a_locked_rotation_is_reached_and_bounded():
    # alpha = 1/2 exactly: the orbit alternates and the best start gives 1 / (1 - lam^2).
    # The cells over-approximate: up to two cells of freedom a step, which the phase can
    # accumulate over the lags, sum_i lam^i (2 / N)(1 + 2 i)
    lam, N = 0.9, 512
    half = np.full(8, 0.5)
    exact = 1.0 / (1.0 - lam**2)
    slack = 2.0 / N / (1.0 - lam) + 4.0 * lam / N / (1.0 - lam) ** 2
    for sign in (1, -1):
        value = dp._value(half, half, lam, N, sign)
        assert exact <= value <= exact + slack


def test_the_value_bounds_every_sampled_play():
    rng = np.random.default_rng(7)
    lam = 0.95
    centre = 0.5 + 0.12 * np.sin(2 * np.pi * np.arange(37) / 37)
    alo, ahi = centre - 0.02, centre + 0.02
    up, down = dp._value(alo, ahi, lam, 256, 1), dp._value(alo, ahi, lam, 256, -1)
    plays = np.array([_play(alo, ahi, lam, rng) for _ in range(3000)])
    assert plays.max() <= up and -plays.min() <= down
    assert up < 1.0 / (1.0 - lam)  # and the freedom it has is less than anything


def test_the_schedule_period_is_a_whole_number_of_samples_or_none():
    assert dp._period(1e6, 2 * math.pi * 60.0) == 50_000  # three periods of 16,666.7
    assert dp._period(1e5, 2 * math.pi * 60.0) == 5_000
    assert dp._period(1e6, 2 * math.pi * 61.234567) is None


def test_table_one_at_one_megahertz_is_certified_below_its_amplitude():
    # through the command line: the least of the bounds is the DP's, named and certified
    out = cli("certify", "--sampled", "--json")
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    r = got["dp"]
    assert got["status"] == "certified" and got["error"] == pytest.approx(r["error"])
    assert 130.0 < r["error"] < 140.0 < got["band"]["error"] < got["law_error"]
    assert r["period"] == 50_000 and r["cells"] == dp.CELLS
    deltas = [d for d, _ in r["steps"]]
    assert all(b < a for a, b in zip(deltas, deltas[1:], strict=False))  # each step sharper
    assert r["slow"] == pytest.approx(min(e for _, e in r["steps"]))


def test_the_ultimate_bound_is_above_the_simulated_error_and_within_ten_times_at_two_ohm():
    from hybrid_inverter.analysis.sigma_delta import sigma_delta

    params = Params.create(R=2.0, start="reference", t_end=0.5)
    r = dp.band_dp(params, cells=256)  # (1,024, the default: 1.613 V)
    simulated = sigma_delta(params).error  # the last period's max |v_C - v_C_ref|
    assert r.status == "certified" and simulated <= r.error < 10.0 * simulated


def test_where_the_band_gives_nothing_the_dp_says_so():
    r = dp.band_dp(Params.create(f_s=1e5))
    assert r.status == "not certified" and "band theorem gives no bound" in r.reason
    odd = dp.band_dp(Params.create(omega=2 * math.pi * 61.234567, R=2.0))
    assert odd.status == "not certified" and "whole number" in odd.reason


def test_the_slow_game_bounds_its_plays_and_lies_between_its_relaxations():
    rng = np.random.default_rng(11)
    lam, P, block = 0.95, 40, 10
    centre = 0.5 + 0.1 * np.sin(2 * np.pi * np.arange(P) / P)
    alo, ahi = centre - 0.004, centre + 0.004
    shifts = np.array([-0.03, 0.0, 0.03])
    slow = dp._value(alo, ahi, lam, 256, 1, shifts=shifts, block=block)
    # one offset only: the plain game with the same intervals
    one = dp._value(alo, ahi, lam, 256, 1, shifts=np.array([0.0]), block=block)
    assert one == pytest.approx(dp._value(alo, ahi, lam, 256, 1), rel=1e-12)
    # an offset free at every step (the plain game over the union) can only do better
    free = dp._value(alo - 0.03, ahi + 0.03, lam, 256, 1)
    assert one <= slow <= free
    best = -np.inf
    for _ in range(1500):  # plays: one offset a block, any angle within its interval
        theta, total = rng.uniform(), 0.0
        for j in range(6 * P):
            k = j % P
            if k % block == 0:
                shift = rng.choice(shifts)
            theta = (theta + rng.uniform(alo[k], ahi[k]) + shift) % 1.0
            total = lam * total + 2.0 * theta - 1.0
        best = max(best, total)
    assert best <= slow
