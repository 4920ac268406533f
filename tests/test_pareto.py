"""Pareto fronts of switchings against error (issue: fewer switchings for a little error)."""


import numpy as np
import pytest
from conftest import cli

from hybrid_inverter.analysis.pareto import front, fronts
from hybrid_inverter.sweeps.spec import parse_spec
from hybrid_inverter.sweeps.sweep import open_sweep, run_sweep


def test_front_keeps_exactly_the_non_dominated_points():
    rate = [10, 20, 30, 40, 15, 25, np.nan, 10]
    err = [5.0, 3.0, 1.0, 0.5, 6.0, 3.0, 0.1, 5.0]
    # 4 (15, 6) is dominated by 0 (10, 5); 5 (25, 3) by 1 (20, 3); 6 is NaN; 7 ties 0
    assert list(front(rate, err)) == [0, 1, 2, 3]
    assert list(front([1, 2, 3], [3, 2, 1])) == [0, 1, 2]
    assert list(front([1, 2, 3], [1, 2, 3])) == [0]
    assert front([], []).size == 0


@pytest.mark.slow  # CI checks the Pareto claims in reproduce --beyond --quick (.ci/run)
def test_a_law_sweep_has_a_front_per_f_s_and_the_plot_says_its_ends(tmp_path):
    spec = parse_spec({"fixed": {"t_end": 0.2, "v_C0": 0.0},
                       "axes": {"f_s": [1e5, 1e6], "hysteresis": [0.0, 2.0],
                                "dwell": [1, 3]}})
    run_sweep(spec, tmp_path / "s")
    ds = open_sweep(tmp_path / "s")
    fr = fronts(ds)
    assert [f["group"] for f in fr] == [{"f_s": 1e5}, {"f_s": 1e6}]
    for f in fr:
        rates = [p["rate"] for p in f["front"]]
        errs = [p["error"] for p in f["front"]]
        assert rates == sorted(rates) and errs == sorted(errs, reverse=True)
        assert all(set(p) == {"rate", "error", "f_s", "hysteresis", "dwell"}
                   for p in f["front"])
    proc = cli("plot", tmp_path / "s", "--pareto", "--error", "thd")
    assert proc.returncode == 0, proc.stderr
    assert "f_s = 100000:" in proc.stdout and "points on the front" in proc.stdout
    assert (tmp_path / "s" / "pareto.png").stat().st_size > 10_000
