"""Long checks (``python -m pytest -m slow``): the shipped Fig. 5 and droop specs, 10 MHz."""

from pathlib import Path

import pytest

from hybrid_inverter import Params, simulate
from hybrid_inverter.sweeps.spec import load_spec
from hybrid_inverter.sweeps.sweep import run_sweep

SWEEPS = Path(__file__).resolve().parent.parent / "sweeps"

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name, axis, predicted", [("fig5_top", "V_m", 714.2),
                                                   ("fig5_bottom", "omega", 1975.0)])
def test_shipped_fig5_specs_agree_with_the_theorem(tmp_path, name, axis, predicted):
    summary = run_sweep(load_spec(SWEEPS / f"{name}.toml"), tmp_path / name)
    a = summary["agreement"]
    assert a["confusion"]["accuracy"] > 0.97
    assert a["confusion"]["predicted_stable_not_tracked"] == 0
    b = a["boundaries"][axis]
    assert b["predicted"] == pytest.approx(predicted, rel=1e-3)
    assert 0 <= b["empirical"] - b["predicted"] <= 2 * b["grid_step"]


def test_fig3_error_is_set_by_the_dynamics_not_the_sampling_rate():
    """At 10 MHz the 4 s error is within 5 % of the 1 MHz one (0.385 V)."""
    fast = simulate(Params.create(f_s=1e7)).summary()["tracking_error"]
    base = simulate(Params.create()).summary()["tracking_error"]
    assert fast == pytest.approx(base, rel=0.05)


def test_shipped_droop_maps():
    """The droop maps: Theorem 1 at the droop's operating point predicts the k_q limit, and
    the paper's gains (k_p = 0.01 with a 10 Hz filter) lie well inside the settling region."""
    import tempfile

    import numpy as np

    from hybrid_inverter.sweeps.sweep import open_sweep

    with tempfile.TemporaryDirectory() as d:
        s = run_sweep(load_spec(SWEEPS / "droop_kp_kq.toml"), Path(d) / "kq")
        assert s["agreement"]["confusion"]["accuracy"] > 0.9
        run_sweep(load_spec(SWEEPS / "droop_kp_flpf.toml"), Path(d) / "flpf")
        ds = open_sweep(Path(d) / "flpf").load()
        near = ds.sel(k_p=0.01, f_lpf=10.0, method="nearest")
        assert bool(near["droop_settled"]) and bool(near["tracked"])
        # settling fails somewhere on the grid: the map is not trivially all-safe
        assert not np.all(ds["droop_settled"].values)
        assert np.any(ds["status"].values == 2)


def test_reproduce_beyond_quick_every_claim_holds(tmp_path):
    """`hybrid-inverter reproduce --beyond --quick`: every map's figure, the beyond report,
    every claim holding; the paper's report is not written."""
    import json

    from hybrid_inverter.cli import main
    from hybrid_inverter.reports import beyond

    assert main(["reproduce", "--beyond", "--quick", "--out-dir", str(tmp_path)]) == 0
    rep = json.loads((tmp_path / "report_beyond.json").read_text())
    assert rep["all_hold"] and rep["size"] == "quick" and len(rep["claims"]) == 38
    for name in beyond.output_files():
        if name.endswith(".png"):
            assert (tmp_path / name).stat().st_size > 10_000, name
    assert not (tmp_path / "report.md").exists()
    text = (tmp_path / "report_beyond.md").read_text()
    assert "DOES NOT HOLD" not in text and "What this run changes" in text


def test_reproduce_quick_every_claim_holds(tmp_path):
    """`hybrid-inverter reproduce --quick`: figures, report.md and report.json, all claims."""
    import json

    from hybrid_inverter.cli import main

    assert main(["reproduce", "--quick", "--out-dir", str(tmp_path)]) == 0
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["all_hold"] and len(rep["claims"]) == 9
    for c in rep["claims"]:
        if c["image"]:
            assert (tmp_path / c["image"]).stat().st_size > 10_000
    text = (tmp_path / "report.md").read_text()
    assert "DOES NOT HOLD" not in text and "\\|\\|Gamma\\|\\|" in text
