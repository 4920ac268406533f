"""Long checks (``python -m pytest -m slow``): the shipped Fig. 5 specs and a 10 MHz run."""

from pathlib import Path

import pytest

from hybrid_inverter import Params, simulate
from hybrid_inverter.spec import load_spec
from hybrid_inverter.sweep import run_sweep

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
