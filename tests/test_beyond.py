"""`reproduce --beyond`: the report beyond the paper (hybrid_inverter.reports.beyond).

Verdicts from constructed data (a claim fails when its criterion fails), the command line,
the refusal to replace what the tool did not write, a tiny run end to end, and adding a
section (one function, one entry).  The quick run with every claim holding is in
test_slow.py.
"""

import dataclasses
import json

import numpy as np
import pytest
import xarray as xr
from conftest import cli

from hybrid_inverter.reports import beyond
from hybrid_inverter.reports.beyond.context import Context, Section, SweepRun, _monotone
from hybrid_inverter.reports.reproduce import Claim
from hybrid_inverter.sweeps.spec import load_spec
from hybrid_inverter.sweeps.sweep import agreement, verdicts


def run(*args, timeout=300):
    return cli(*args)  # the command line's main, in this process


def one_line_error(proc, fragment):
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], proc.stderr


class Constructed(Context):
    """A context whose sweeps are data sets made by the test (no simulation)."""

    def __init__(self, tmp_path, datasets):
        super().__init__(out=tmp_path)
        self.datasets = datasets

    def sweep(self, name, quick=None):
        ds = self.datasets[name]
        return SweepRun(load_spec(name), {**agreement(ds), "verdicts": verdicts(ds)}, ds)

    def figure(self, fig, name):
        assert name in self.section.figures


def sampling_delay_ds(fundamental, predicted_off=0, bound=None):
    """An f_s x delay data set: every point bounded, the prediction wrong at
    ``predicted_off`` points; ``fundamental`` (n_f_s, n_delay) the fundamental error, the
    certified bound ``bound`` (default 100 times it)."""
    fundamental = np.asarray(fundamental, float)
    bound = 100 * fundamental if bound is None else np.asarray(bound, float)
    f_s = np.geomspace(1e4, 1e6, fundamental.shape[0])
    delay = np.arange(fundamental.shape[1], dtype=float)
    shape = fundamental.shape
    verdict = np.ones(shape, np.int8)
    pred = verdict.copy()
    pred.reshape(-1)[:predicted_off] = 2
    dims = ("f_s", "delay")
    return xr.Dataset(
        {"fundamental_error": (dims, fundamental), "tracking_error": (dims, 2 * fundamental),
         "switching_frequency": (dims, f_s[:, None] / (1 + delay[None, :])),
         "verdict": (dims, verdict), "estimated_verdict": (dims, pred),
         "status": (dims, np.zeros(shape, np.int8)), "tracked": (dims, np.zeros(shape, bool)),
         "predicted_stable": (dims, np.ones(shape, bool)),
         "predicted_margin": (dims, np.full(shape, 0.25)),
         "predicted_margin_sampled": (dims, np.full(shape, 0.25)),
         "certified_error_sampled": (dims, bound), "certified_error_window": (dims, bound)},
        coords={"f_s": f_s, "delay": delay})


def run_section(ctx, title):
    sec = next(s for s in beyond.SECTIONS if s.title == title)
    ctx.section = sec
    return sec.run(ctx)


def test_monotone_leaves_out_nan_and_needs_a_comparison():
    assert _monotone(np.array([[1.0, np.nan, 3.0], [0.0, 1.0, 2.0]]), 1, True)
    assert not _monotone(np.array([[1.0, 3.0, 2.0]]), 1, True)
    assert _monotone(np.array([[3.0, 2.0, 1.0]]), 1, False)
    assert not _monotone(np.array([[1.0, 1.0]]), 1, True)  # strictly
    assert not _monotone(np.array([[1.0, np.nan]]), 1, True)  # nothing compared


def test_sampling_delay_claims_follow_their_criteria(tmp_path):
    f_s = np.geomspace(1e4, 1e6, 5)
    good = 3e5 / f_s[:, None] * np.array([1.0, 1.6, 2.2, 3.5])[None, :]  # 1/f_s, grows
    claims = run_section(Constructed(tmp_path, {"sampling_delay": sampling_delay_ds(good)}),
                         "Sampling rate and delay")
    assert [c.holds for c in claims] == [True] * 5
    assert [c.image for c in claims] == ["sampling_delay.png"] * 2 + [
        "certified_sampling.png"] * 2 + ["sampling_delay.png"]
    assert all(isinstance(c, Claim) for c in claims)

    # the simulated error above its certified bound at one point: the check fails, only it
    below = 100 * good
    below[3, 1] = 2 * good[3, 1] * (1 - 1e-9)  # (the tracking error is 2 x fundamental)
    claims = run_section(Constructed(tmp_path, {"sampling_delay": sampling_delay_ds(
        good, bound=below)}), "Sampling rate and delay")
    assert [c.holds for c in claims] == [True, True, False, True, True]
    assert "1 violations" in claims[2].measured
    # no certificate (inf) at 31.6 kHz: the existence claim fails; at 10 kHz it may be
    none = 100 * good
    none[0, 3] = np.inf
    assert run_section(Constructed(tmp_path, {"sampling_delay": sampling_delay_ds(
        good, bound=none)}), "Sampling rate and delay")[3].holds
    none[1, 3] = np.inf
    claims = run_section(Constructed(tmp_path, {"sampling_delay": sampling_delay_ds(
        good, bound=none)}), "Sampling rate and delay")
    assert [c.holds for c in claims] == [True, True, True, False, True]

    # the prediction wrong at 3 of 20 points (85 %): the agreement claim fails, only it
    ctx = Constructed(tmp_path, {"sampling_delay": sampling_delay_ds(good, predicted_off=3)})
    claims = run_section(ctx, "Sampling rate and delay")
    assert [c.holds for c in claims] == [False, True, True, True, True]
    assert "85.0 %" in claims[0].measured
    assert ctx.numbers["sampling_delay"]["verdicts"]["all"]["estimate_agrees"] == 0.85

    # the error falls with the delay somewhere: not monotone, the scaling claim fails
    bad = good.copy()
    bad[2, 3] = bad[2, 0] / 2
    claims = run_section(Constructed(tmp_path, {"sampling_delay": sampling_delay_ds(bad)}),
                         "Sampling rate and delay")
    assert [c.holds for c in claims] == [True, False, True, True, True]
    assert "grows with the delay at every f_s: no" in claims[1].measured

    # 1/sqrt(f_s) instead of 1/f_s: monotone, but the slope is off
    half = 3e2 / np.sqrt(f_s)[:, None] * np.array([1.0, 1.6, 2.2, 3.5])[None, :]
    claims = run_section(Constructed(tmp_path, {"sampling_delay": sampling_delay_ds(half)}),
                         "Sampling rate and delay")
    assert not claims[1].holds and "-0.500" in claims[1].measured


def certified_ds(error, bound, margin=0.25):
    """A V_m x R data set at 1 MHz: the tracking error, the certified bound (the window's
    too) and Theorem 1's margin."""
    error = np.asarray(error, float)
    dims, shape = ("V_m", "R"), error.shape
    V_m, R = np.geomspace(20, 400, shape[0]), np.geomspace(2, 200, shape[1])
    return xr.Dataset(
        {"tracking_error": (dims, error), "certified_error_sampled": (dims, bound),
         "certified_error_window": (dims, bound),
         "predicted_margin": (dims, np.broadcast_to(margin, shape).astype(float)),
         "status": (dims, np.zeros(shape, np.int8)), "tracked": (dims, np.ones(shape, bool)),
         "verdict": (dims, np.zeros(shape, np.int8)),
         "estimated_verdict": (dims, np.zeros(shape, np.int8)),
         "predicted_stable": (dims, np.ones(shape, bool))},
        coords={"V_m": V_m, "R": R})


def test_certified_claims_follow_their_criteria(tmp_path, monkeypatch):
    from hybrid_inverter.reports.beyond import certified as section

    class Run:  # Table I: simulated and certified, without running
        def __init__(self, simulated, certified):
            self.metrics = {"tracking_error": simulated, "certified_error_sampled": certified}

    class Floor:
        floor = 148.7

    class DP:  # the DP's bound for Table I, without its 20 s
        def __init__(self, error):
            self.error, self.status, self.seconds = error, "certified", 0.0

    monkeypatch.setattr(section, "simulate", lambda params: Run(0.68, 968.5))
    monkeypatch.setattr(section, "robust_floor", lambda params: Floor())
    monkeypatch.setattr(section, "band_dp", lambda params: DP(133.4))
    title = "A certified bound at finite f_s"
    err = np.full((3, 4), 0.5)
    bound = np.full((3, 4), 900.0)
    bound[2, 0] = 100.0  # below V_m (400 V) at one point
    ctx = Constructed(tmp_path, {"certified_r_vm": certified_ds(err, bound)})
    claims = run_section(ctx, title)
    assert [c.holds for c in claims] == [True, True, True, True, True]
    assert ctx.numbers["certified"]["below_V_m"] == 1
    band = ctx.numbers["certified"]["band"]  # the band's theorem, run at each point
    assert band["check"]["holds"] and band["check"]["n_bounded"] > 0
    assert band["below_V_m"] > 1
    # a violation: the check fails
    bad = bound.copy()
    bad[1, 1] = 0.4
    claims = run_section(Constructed(tmp_path, {"certified_r_vm": certified_ds(err, bad)}),
                         title)
    assert [c.holds for c in claims] == [False, True, True, True, True]
    # no bound where the margin is below 1: existence fails; where it is above, none is due
    none = bound.copy()
    none[0, 0] = np.inf
    margin = np.full((3, 4), 0.25)
    margin[0, 0] = 1.2
    assert run_section(Constructed(tmp_path, {"certified_r_vm": certified_ds(
        err, none, margin)}), title)[1].holds
    claims = run_section(Constructed(tmp_path, {"certified_r_vm": certified_ds(err, none)}),
                         title)
    assert [c.holds for c in claims] == [True, False, True, True, True]
    # the DP's bound above V_m, or below the simulated error: its claim fails
    for error in (180.0, 0.5):
        monkeypatch.setattr(section, "band_dp", lambda params, e=error: DP(e))
        assert not run_section(ctx, title)[3].holds
    monkeypatch.setattr(section, "band_dp", lambda params: DP(133.4))
    # the witness within 10 times the simulated error, or a bound below the witness: fails
    monkeypatch.setattr(section, "simulate", lambda params: Run(20.0, 968.5))
    assert not run_section(ctx, title)[4].holds
    monkeypatch.setattr(section, "simulate", lambda params: Run(0.68, 100.0))
    assert not run_section(ctx, title)[4].holds
    # a run above the band's bound at one point: the band's claim fails
    real = section.band_check
    calls = []

    def one_bad(params, band):
        c = real(params, band=band)
        calls.append(c)
        return dataclasses.replace(c, holds=False) if len(calls) == 2 else c

    monkeypatch.setattr(section, "band_check", one_bad)
    assert [c.holds for c in run_section(ctx, title)][2] is False


def pareto_ds(rates, errors):
    """f_s (1e5, 1e6) x hysteresis (0, 4) x dwell (1, 2): ``rates`` and ``errors`` at 1 MHz
    as {(h, m): value}; 100 kHz all alike."""
    f_s, h, m = np.array([1e5, 1e6]), np.array([0.0, 4.0]), np.array([1.0, 2.0])
    rate = np.full((2, 2, 2), 5e4)
    err = np.full((2, 2, 2), 5.0)
    for (hh, mm), r in rates.items():
        rate[1, list(h).index(hh), list(m).index(mm)] = r
    for (hh, mm), e in errors.items():
        err[1, list(h).index(hh), list(m).index(mm)] = e
    dims = ("f_s", "hysteresis", "dwell")
    return xr.Dataset({"switching_frequency": (dims, rate), "tracking_error": (dims, err),
                       "status": (dims, np.zeros(rate.shape, np.int8)),
                       "verdict": (dims, np.ones(rate.shape, np.int8))},
                      coords={"f_s": f_s, "hysteresis": h, "dwell": m})


def test_pareto_claims_follow_their_criteria(tmp_path):
    title = "Fewer switchings for a little error: Pareto fronts"
    plain = {(0.0, 1.0): 8e5}
    # h = 4 A: 1/6 of the plain law's switching, 0.4 V (< 1.77 V), and less error too
    ds = pareto_ds({**plain, (4.0, 1.0): 1.3e5, (0.0, 2.0): 4e5, (4.0, 2.0): 1e5},
                   {(0.0, 1.0): 0.36, (4.0, 1.0): 0.3, (0.0, 2.0): 1.7, (4.0, 2.0): 3.0})
    ctx = Constructed(tmp_path, {"pareto_law": ds})
    ctx.sweep = lambda name, quick=None: SweepRun(load_spec(name), {}, ds)
    claims = run_section(ctx, title)
    assert [c.holds for c in claims] == [True, True]
    assert "6.15 times fewer" in claims[0].measured
    # the only setting below 1 % of V_m switches at half the plain law's rate: not 4 times
    ds = pareto_ds({**plain, (4.0, 1.0): 4e5, (0.0, 2.0): 4e5, (4.0, 2.0): 1e5},
                   {(0.0, 1.0): 0.36, (4.0, 1.0): 0.5, (0.0, 2.0): 1.9, (4.0, 2.0): 3.0})
    ctx.sweep = lambda name, quick=None: SweepRun(load_spec(name), {}, ds)
    claims = run_section(ctx, title)
    assert [c.holds for c in claims] == [False, False]


def test_sections_declare_what_they_write():
    files, stores = beyond.output_files(), beyond.stores()
    assert len(set(files)) == len(files) and len(set(stores)) == len(stores)
    assert {"report_beyond.md", "report_beyond.json", "sampling_delay.png",
            "fixed_controller.png"} <= set(files)
    from hybrid_inverter.reports.reproduce import OUTPUT_FILES, STORES

    assert not set(files) & set(OUTPUT_FILES) and not set(stores) & set(STORES)
    for name in stores:  # every store is a shipped spec of that name
        assert load_spec(name).name == name


def test_a_section_is_one_function_and_one_entry(tmp_path):
    def mine(ctx):
        from hybrid_inverter.plot.common import _subplots

        fig, ax = _subplots()
        ax.plot([0, 1], [0, 1])
        ctx.figure(fig, "mine.png")
        ctx.numbers["mine"] = {"x": 1.0}
        ctx.note("a note")
        return [Claim("mine", "one is one", "1", "equal", 1 == 1, "mine.png")]

    rep = beyond.reproduce_beyond(tmp_path, sections=[Section("Mine", mine, ("mine.png",))],
                                  log=lambda msg: None)
    assert rep["all_hold"] and rep["numbers"]["mine"] == {"x": 1.0}
    text = (tmp_path / "report_beyond.md").read_text()
    assert "| [mine](mine.png) | one is one | 1 | equal | holds |" in text
    assert "## Mine" in text and "- a note" in text
    assert (tmp_path / "mine.png").stat().st_size > 1000

    def undeclared(ctx):
        ctx.figure(None, "other.png")
        return []

    with pytest.raises(RuntimeError, match="not declared"):
        beyond.reproduce_beyond(tmp_path, sections=[Section("Bad", undeclared)],
                                log=lambda msg: None)


def test_the_command_line_has_beyond():
    from hybrid_inverter.cli import build_parser

    args = build_parser().parse_args(["reproduce", "--beyond", "--quick"])
    assert args.beyond and args.quick and args.out_dir == "reproduce"
    args = build_parser().parse_args(["reproduce"])
    assert not args.beyond
    help_text = run("reproduce", "--help").stdout
    assert "--beyond" in help_text and "reproduce --beyond --quick" in help_text


@pytest.mark.parametrize("name", ["report_beyond.md", "map_rl.png"])
def test_beyond_refuses_a_file_it_did_not_write_before_any_work(tmp_path, name):
    (tmp_path / name).write_text("mine")
    one_line_error(run("reproduce", "--beyond", "--quick", "--out-dir", str(tmp_path)),
                   f"{name}: exists and was not written by hybrid-inverter")
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_beyond_refuses_a_stores_folder_it_did_not_write(tmp_path):
    (tmp_path / "stores" / "map_rlc").mkdir(parents=True)
    (tmp_path / "stores" / "map_rlc" / "x.txt").write_text("mine")
    one_line_error(run("reproduce", "--beyond", "--quick", "--out-dir", str(tmp_path)),
                   "is not a sweep store (x.txt)")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stores"]


@pytest.mark.slow  # compiles every section's kernels (minutes on a cold numba cache); CI
# runs the real thing from the installed wheel: reproduce --beyond --quick
def test_a_tiny_run_writes_every_file_and_computes_every_verdict(tmp_path):
    """Every section on two values per axis and 20 ms: the claims need not hold, but each
    gets a verdict computed from the run, and the files are all written (twice: the tool
    replaces its own outputs)."""
    for _ in range(2):
        rep = beyond.reproduce_beyond(tmp_path, size="tiny", log=lambda msg: None)
    for name in beyond.output_files():
        assert (tmp_path / name).stat().st_size > 0, name
    for name in beyond.stores():
        assert (tmp_path / "stores" / name).is_dir()
    on_disk = json.loads((tmp_path / "report_beyond.json").read_text())
    assert on_disk["size"] == "tiny" and on_disk["all_hold"] == rep["all_hold"]
    assert len(on_disk["claims"]) == 38
    text = (tmp_path / "report_beyond.md").read_text()
    for c in on_disk["claims"]:
        assert isinstance(c["holds"], bool) and c["measured"] and c["criterion"]
        assert c["image"] == "" or c["image"] in beyond.output_files()
        assert f"| {'holds' if c['holds'] else 'DOES NOT HOLD'} |" in text
    assert "t_end = 4.0 -> 0.02" in text  # what the run changed, stated
    assert on_disk["all_hold"] is False  # 20 ms is too short to track: the report says so
