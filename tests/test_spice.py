"""Validation against ngspice (skipped, with the reason, where ngspice is not installed)."""

import pytest

from hybrid_inverter import Params
from hybrid_inverter.cli import main
from hybrid_inverter.reports import spice

#: ngspice integrates the continuous plant (max step 50 ns) and switches a fraction of a
#: nanosecond after each sample; our update is the exact ZOH.  Over 3 ms from the Fig. 3
#: start the two v_C traces differ by about 0.01 V (measured).
V_C_ATOL = 0.1


def test_netlist_is_the_circuit_with_a_clocked_sign_law():
    text = spice.netlist(Params.create(), t_end=0.001)
    for part in ("PULSE(0 1 0", "adc_bridge", "d_dff", "dac_bridge", "Bsw sw 0 V = 600.0",
                 "L1 sw n1 0.00045", "C1 out 0 0.0025 ic=70.0", "R1 out 0 50.0", ".tran"):
        assert part in text, part
    with pytest.raises(ValueError, match="one system without droop"):
        spice.netlist(Params.create(R=[40.0, 50.0]), t_end=0.001)


@pytest.mark.skipif(spice.available() is None,
                    reason="ngspice is not installed (apt-get install ngspice)")
def test_ngspice_agrees_with_the_simulator():
    r = spice.validate(Params.create(), t_end=0.003)
    assert r["max_abs_v_C_difference"] < V_C_ATOL
    assert r["tracking_error_relative_difference"] < 1e-3
    assert r["ngspice_s"] > r["ours_trace_s"]


def test_validate_without_ngspice_is_a_one_line_error(monkeypatch, capsys):
    monkeypatch.setattr(spice, "available", lambda: None)
    assert main(["validate", "--spice", "--t-end", "0.001"]) == 2
    assert "ngspice is not installed" in capsys.readouterr().err
