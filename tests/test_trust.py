"""Numbers a reader can trust (issue 27): verdicts that agree with the data, inputs that are
refused instead of dropped, a run time that does not grow with a law variant's value."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hybrid_inverter import Params, simulate
from hybrid_inverter.cli import main
from hybrid_inverter.core.verdict import Verdict, kept_tracking, prediction_words
from hybrid_inverter.model.params import ParameterError


def cli(capsys, *args):
    """Run the CLI in this process: (exit status, stdout, stderr)."""
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def one_line(capsys, fragment, *args, code=2):
    got, _, err = cli(capsys, *args)
    assert got == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], err
    return lines[0]


# -- verdicts that agree with the data -------------------------------------------------------

def test_a_droop_that_lost_v_C_never_settled():
    """k_p = 0: omega never moves, so its spread is 0 and the old droop_settled said True,
    while V_m = 900 V (past the cutoff) loses tracking."""
    m = simulate(Params.create(k_p=0.0, V_m=900.0, t_end=0.05)).metrics
    assert m["omega_spread"] == 0.0 and m["V_m_spread"] == 0.0
    assert m["verdict"] == Verdict.LOST and not m["droop_settled"]
    ok = simulate(Params.create(k_p=0.0, t_end=0.05, start="reference")).metrics
    assert ok["verdict"] != Verdict.LOST and ok["droop_settled"]
    assert list(kept_tracking([0, 1, 2, -1])) == [True, True, False, False]


def test_the_words_of_a_prediction_say_when_no_theorem_applies():
    assert prediction_words("ok", True) == "predicted stable"
    assert prediction_words("ok", False) == "NOT predicted stable"
    assert "no theorem covers this law" in prediction_words("not covered", False)
    assert "does not apply" in prediction_words("model not Hurwitz", False)


@pytest.mark.slow  # over 15 s here: the slow suite (python -m pytest -m slow)
def test_the_decentralised_law_is_said_to_have_no_theorem(capsys, tmp_path):
    code, out, _ = cli(capsys, "simulate", "--set", "n_inverters=2", "--set", "t_end=0.002",
                       "--no-figure", "--out", "x.nc", "--out-dir", str(tmp_path))
    assert code == 0 and "no theorem covers this law" in out
    assert "NOT predicted stable" not in out


def test_a_run_with_no_controller_is_refused_before_work(capsys, tmp_path):
    for args, fragment in ((("--set", "n_inverters=2", "--set", "coordination=centralised"),
                            "r_L = 0 is out of range for the centralised law"),
                           (("--set", "load=RLC"), "r_L = 0 is out of range for the RLC load")):
        one_line(capsys, fragment, "simulate", *args, "--out-dir", str(tmp_path / "o"))
        assert not (tmp_path / "o").exists()  # nothing written
    with pytest.raises(ParameterError, match="r_L and each r_L.q must be > 0"):
        simulate(Params.create(n_inverters=2, coordination="centralised", t_end=0.001))


def test_certify_exits_1_when_an_asked_certificate_fails(capsys):
    # one P for R from 1 to 1000 ohm at a decay rate of 50 1/s does not exist
    code, out, _ = cli(capsys, "certify", "--robust", "R=1:1000", "--min-decay-rate", "50",
                       "--json")
    rep = json.loads(out)
    assert rep["certified"] and not rep["robust"]["certified"]
    assert code == 1 and not rep["all_certified"]
    code, out, _ = cli(capsys, "certify", "--robust", "R=45:55", "--json")
    assert code == 0 and json.loads(out)["all_certified"]


def test_the_estimate_says_lost_past_its_own_cutoff():
    m = simulate(Params.create(V_m=900.0, t_end=0.02)).metrics
    assert m["predicted_margin_sampled"] > 1
    assert m["estimated_verdict"] == Verdict.LOST


# -- inputs refused, not dropped -------------------------------------------------------------

def test_a_value_for_an_inverter_the_system_lacks_is_refused_on_every_path(capsys, tmp_path):
    with pytest.raises(ParameterError, match=r"L\.3 is out of range: it sets inverter 4, but "
                                             r"n_inverters = 2"):
        Params.create(n_inverters=2, **{"L.3": 5e-4})
    with pytest.raises(ParameterError, match="L.1 is out of range"):
        Params.create(**{"L.1": 5e-4})
    one_line(capsys, "L.3 is out of range", "simulate", "--set", "n_inverters=2", "--set",
             "L.3=5e-4")
    spec = tmp_path / "s.toml"
    spec.write_text("[fixed]\nn_inverters = 2\nL = [450e-6, 500e-6, 550e-6]\nt_end = 0.01\n"
                    "[axes]\nR = [20.0, 30.0]\n")
    one_line(capsys, "L.2 is out of range", "sweep", str(spec), "--out", str(tmp_path / "o"))
    # a value for an inverter some grid point has is fine, whatever the chunk
    ok = tmp_path / "ok.toml"
    ok.write_text("[fixed]\n\"L.1\" = 500e-6\nt_end = 0.002\n[axes]\n"
                  "n_inverters = [1, 2]\n")
    from hybrid_inverter.sweeps.spec import load_spec

    spec_ok = load_spec(ok)  # a chunk of the n = 1 point alone builds without L.1
    assert "L.1" not in spec_ok.params(np.array([0])).as_dict()
    assert spec_ok.params(np.array([1])).as_dict()["L.1"] == 500e-6


def test_an_axis_given_twice_on_the_command_line_is_refused(capsys, tmp_path):
    out = str(tmp_path / "o")
    one_line(capsys, "--axis R: given twice", "sweep", "--axis", "R=10:20:3", "--axis",
             "R=1,2", "--out", out)
    one_line(capsys, "--axis R: given as --fixed and as --axis", "sweep", "--axis",
             "R=10:20:3", "--fixed", "R=2", "--out", out)
    one_line(capsys, "--fixed t_end: given twice", "sweep", "--fixed", "t_end=1", "--fixed",
             "t_end=2", "--axis", "R=1,2", "--out", out)


def test_sampling_rates_that_measure_nothing_or_no_converter_reaches_are_refused():
    with pytest.raises(ParameterError, match="at least 10 samples per reference period"):
        Params.create(f_s=500.0)
    with pytest.raises(ParameterError, match="at least 10 samples per reference period"):
        Params.create(f_s=5e4, f=6e3)
    with pytest.raises(ParameterError, match=r"f_s = 2e\+08 is out of range.*<= 1e\+08 Hz"):
        Params.create(f_s=2e8)
    Params.create(f_s=600.0)  # ten samples per period of 60 Hz: allowed


def test_the_current_folder_is_no_sweep_store(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for target in (".", ".."):
        one_line(capsys, "is the current folder or one of its parents", "sweep", "quick",
                 "--out", target, "--set", "t_end=0.01")
    assert list(tmp_path.iterdir()) == []


def test_verdict_thresholds_are_checked_by_the_api_as_by_specs():
    from hybrid_inverter.core.verdict import ThresholdError, classify, predict

    r = simulate(Params.create(t_end=0.001), metrics=["tracking_error"])
    with pytest.raises(ThresholdError, match="tracked_below = -0.1 must be a number > 0"):
        r.tracked(-0.1)
    with pytest.raises(ThresholdError, match="growth = 0.5 must be a number > 1"):
        classify(0, 1.0, 1.0, 1.0, 177.0, growth=0.5)
    with pytest.raises(ThresholdError, match="lost_above = 0 must be"):
        predict(0.5, 1.0, 177.0, lost_above=0)


def test_one_line_messages_for_numbers_folders_and_indices(capsys, tmp_path):
    with pytest.raises(ParameterError, match=r"dwell = 1e\+25 is out of range.*at most 2\^53"):
        Params.create(dwell=10**25)
    with pytest.raises(ParameterError, match=r"delay = 1e\+25 is out of range.*<= 65536"):
        Params.create(delay=10**25)
    with pytest.raises(ParameterError, match="delay = inf is out of range"):
        Params.create(delay=10**400)
    one_line(capsys, "is a folder, not a trace file", "spectrum", str(tmp_path))
    one_line(capsys, "is not a regular file", "spectrum", "/dev/null")
    r = simulate(Params.create(t_end=0.001), metrics=["tracking_error"])
    with pytest.raises(IndexError, match="is not one system of a result of one system"):
        r.summary(0)
    batch = simulate(Params.create(t_end=0.001, R=[10.0, 20.0]), metrics=["tracking_error"])
    assert batch.summary(-1)["R"] == 20.0
    with pytest.raises(IndexError, match=r"a batch of shape \(2,\)"):
        batch.summary(2)


# -- a law variant's value does not cost run time --------------------------------------------

@pytest.mark.parametrize("engine", [pytest.param("numba", marks=pytest.mark.slow), "xla"])
def test_the_delays_ring_gives_the_shifted_history_and_is_one_block(engine):
    """The ring of D slots acts on sigma_{k-d} as the former shift register did: a run with
    delays 0 .. D in one batch equals each delay run alone (the slot read depends on the
    system's own d only), and the layout holds one block of D rows."""
    from hybrid_inverter.sim import program

    p = Params.create(t_end=2e-3, delay=[0, 1, 3, 7], R=[20.0, 50.0, 70.0, 90.0])
    lay = program.build(p).layout
    assert lay.blocks == ((lay.x["ring0"], 7),)
    batch = simulate(p, engine=engine).metrics
    for q, d in enumerate((0, 1, 3, 7)):
        one = simulate(Params.create(t_end=2e-3, delay=d, R=[20.0, 50.0, 70.0, 90.0][q]),
                       engine=engine).metrics
        for name in ("switchings", "tracking_error", "v_C_final"):
            assert np.asarray(batch[name])[q] == np.asarray(one[name]), (d, name)


def test_the_delays_ring_gives_what_the_shift_register_gave():
    """Against numbers recorded from the former implementation (a shift register of D
    rows, commit 760cc39, xla: ``tests/golden/delay_shift_register.json``): the switch
    counts exactly, the rest to 1e-12 on both engines (the numbers were recorded on another
    CPU: XLA's CPU compiler fuses multiply-adds into FMAs where LLVM finds them, which
    depends on the CPU, so xla's last bits do not carry over from one machine to
    another; on the machine that recorded them, xla gave them bit for bit)."""
    from pathlib import Path

    golden = json.loads((Path(__file__).parent / "golden" / "delay_shift_register.json")
                        .read_text())
    p = Params.create(t_end=5e-3, delay=[0, 1, 3, 7], R=[20.0, 50.0, 70.0, 90.0],
                      dwell=[1, 1, 3, 1], hysteresis=[0.0, 0.2, 0.0, 0.0])
    for engine in ("xla", "numba"):
        m = simulate(p, engine=engine).metrics
        for name, want in golden.items():
            if name == "switchings":
                np.testing.assert_array_equal(np.asarray(m[name]), want, err_msg=(engine, name))
            else:
                np.testing.assert_allclose(np.asarray(m[name]), want, rtol=1e-12,
                                           err_msg=(engine, name))


def test_a_delay_as_long_as_the_run_or_a_huge_one_is_refused():
    with pytest.raises(ParameterError, match="the run has 1000 samples"):
        Params.create(delay=1000, t_end=1e-3)
    with pytest.raises(ParameterError, match="<= 65536 samples"):
        Params.create(delay=10**6)
