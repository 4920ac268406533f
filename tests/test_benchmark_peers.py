"""The benchmark's peers compute the same update as the reference engine (else the
comparison in benchmarks/throughput.py would mean nothing)."""

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

from hybrid_inverter import Params
from hybrid_inverter.sim import engines, program

ROOT = Path(__file__).resolve().parents[1]


def load(name):
    # importable by name: numba's on-disk cache finds the blocked peer's module again
    if str(ROOT / "benchmarks") not in sys.path:
        sys.path.insert(0, str(ROOT / "benchmarks"))
    return importlib.import_module(name)


@pytest.mark.parametrize("peer", ["numpy_loop", "vmap_scan", "blocked_numba", "lean_numba"])
def test_peer_matches_the_reference(peer):
    peers = load("peers")
    rng = np.random.default_rng(11)
    n = 40
    p = Params.create(R=rng.uniform(10, 100, n), V_m=rng.uniform(50, 800, n),
                      t_end=rng.uniform(0.002, 0.004, n), v_C0=rng.uniform(-60, 60, n)
                      ).broadcast()
    prog = program.build(p)
    ref = program.finish(engines.integrate(prog, engine="xla"))
    err, nsw = peers.PEERS[peer](prog, prog, int(np.max(p.n_steps)))
    np.testing.assert_allclose(err, ref["tracking_error"], rtol=1e-6)
    if nsw is not None:  # the lean kernel keeps the tracking error only
        assert np.max(np.abs(nsw - ref["switchings"])) <= 4


@pytest.mark.slow  # .ci/run runs the benchmark's gate itself (throughput.py --quick --check)
def test_throughput_gate_passes_on_ratios(tmp_path):
    tp = load("throughput")
    out = tmp_path / "b.json"
    # a few milliseconds per engine run: a thread descheduled for one time slice (a busy
    # shared machine) does not decide the ratio, as it would on a 0.1 ms run
    rc = tp.main(["--systems", "256", "--steps", "20000", "--numpy-steps", "200",
                  "--scan-steps", "500", "--repeats", "3", "--out", str(out),
                  "--min-vs-numpy", "1", "--max-vs-blocked", "10", "--check"])
    import json

    result = json.loads(out.read_text())
    assert rc == 0 and result["gate"]["passed"]
    names = {r["name"] for r in result["rows"]}
    assert {"numba", "xla", "numpy_loop", "vmap_scan", "blocked_numba", "ngspice"} <= names
    assert all(r["agrees"] for r in result["rows"] if "agrees" in r)


@pytest.mark.slow
def test_the_alternating_ratios_alone(tmp_path):
    import json

    tp = load("throughput")
    out = tmp_path / "r.json"
    assert tp.main(["--systems", "64", "--steps", "2000", "--ratios", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    for key in ("tracking_error_only_vs_lean_time",
                "fast_tracking_error_only_vs_lean_fast_time", "fast_vs_exact_time"):
        assert 0.05 < result[key] < 20.0, (key, result[key])


def test_the_peers_threads_wait_passively():
    """The numba peers' OpenMP threads must not spin after a call: timed in turns with an
    engine, spinning threads took the engine's CPU (its ratio read 1.5 to 2x)."""
    import os

    load("peers")
    assert os.environ.get("OMP_WAIT_POLICY", "").lower() == "passive"


def test_the_cold_start_benchmark_reports_the_median_of_its_pairs(tmp_path):
    import json

    cs = load("cold_start")
    out = tmp_path / "c.json"
    assert cs.main(["--commands", "help", "--pairs", "2", "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert len(row["pairs"]) == 2
    ratios = [p["cold_s"] / p["warm_s"] for p in row["pairs"]]
    assert row["ratio"] == pytest.approx(sum(ratios) / 2, rel=1e-12)  # the median of two
    with pytest.raises(SystemExit):
        cs.main(["--commands", "help", "--pairs", "0"])
