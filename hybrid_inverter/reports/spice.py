"""Validation against an independent circuit simulator: the same inverter in ngspice.

The netlist is the circuit itself, not our equations: the bridge is a controlled source of
+/- V_DC / 2, then L, C and R; the switching function
sigma = g1 v_C + g2 i_L - (h1 V_m sin(omega t) + h2 V_m cos(omega t)) is a behavioural
source; an XSPICE comparator (``adc_bridge`` at 0) feeds a D flip-flop clocked at f_s, so
the sign law is sampled at t_k = k / f_s and held, exactly the sampled-data contract; the
flip-flop drives the bridge through a ``dac_bridge``.  ngspice integrates the continuous
plant with its own time step (at most ``max_step``), so agreement with our exact ZOH
update measures both implementations at once.

    hybrid-inverter validate --spice                  # Fig. 3's start, 20 ms
    hybrid-inverter validate --spice --t-end 0.005 --set R=60 --json

Needs the ``ngspice`` program (Debian/Ubuntu: ``apt-get install ngspice``).
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..model import circuits
from ..model import plant as plant_mod
from ..model.params import Params
from ..sim import program
from ..sim.simulate import simulate

__all__ = ["SpiceError", "available", "netlist", "run_ngspice", "validate", "validate_rates",
           "check_representable", "default_max_step", "F_S_MAX", "DIODES", "LOAD_NETLISTS"]


class SpiceError(RuntimeError):
    """ngspice is missing or failed (one-line message)."""


def available() -> str | None:
    """The path of the ngspice program, or None."""
    return shutil.which("ngspice")


#: The netlist's time resolution: the flip-flop's and converters' delays (1 ps).  A clock
#: edge must be much longer than that, and the clock's edges are dt / EDGE_FRACTION.
DIGITAL_DELAY = 1e-12
EDGE_FRACTION = 1000
#: Largest ngspice time step, as a fraction of the sampling period (and at most 50 ns).
STEPS_PER_SAMPLE = 20
MAX_STEP = 50e-9
#: Highest sampling rate the netlist represents: edges of dt / 1000 stay >= 10 x the 1 ps
#: digital delays.
F_S_MAX = 1.0 / (10 * DIGITAL_DELAY * EDGE_FRACTION)


def default_max_step(f_s: float) -> float:
    """ngspice's largest time step for sampling rate ``f_s``: min(50 ns, dt / 20)."""
    return min(MAX_STEP, 1.0 / (f_s * STEPS_PER_SAMPLE))


def check_representable(f_s: float, max_step: float) -> None:
    """Refuse (SpiceError) a run the netlist cannot represent faithfully."""
    dt = 1.0 / f_s
    if f_s > F_S_MAX:
        raise SpiceError(f"f_s = {f_s:g} Hz is too fast for the ngspice netlist: its clock "
                         f"edges (dt / {EDGE_FRACTION}) would not be well above the 1 ps "
                         f"delays of its digital parts (at most f_s = {F_S_MAX:g} Hz)")
    if not 0 < max_step <= dt / STEPS_PER_SAMPLE:
        raise SpiceError(f"max_step = {max_step:g} s is coarser than the sampling period "
                         f"allows: ngspice's time step must be at most dt / {STEPS_PER_SAMPLE} "
                         f"= {dt / STEPS_PER_SAMPLE:g} s")


#: The diode models of the rectifier's bridge, and the series resistance of each diode
#: (folded into R_s: two diodes conduct at a time, so R_s + 2 r_D is the same circuit, and
#: ngspice's time step collapses with a diode's own RS of milliohms).  ``ideal``: a sharp
#: junction (n V_T = 0.26 mV: about 8 mV at 10 A, the tool's V_f = 0 within that).
#: ``real``: the 1N4007 silicon rectifier as vendors' SPICE libraries give it (IS 7.03 nA,
#: N 1.81, RS 34 mohm: about 0.9 V at 10 A; compare with the tool's V_f).  Both with 100 pF
#: of junction capacitance, which keeps ngspice's time step from collapsing at turn-off
#: (10 pF or none stopped it at 200 kHz).
DIODES = {
    "ideal": ("D(IS=1e-12 N=0.01 CJO=100p)", 0.0),
    "real": ("D(IS=7.02767n N=1.80803 CJO=100p)", 0.0341512),
}


def _load_r(v, run, diode=None):
    return [f"R1 out 0 {v['R']!r}"]


def _load_rl(v, run, diode=None):
    return [f"R1 out no {v['R']!r}", f"Lo no 0 {v['L_o']!r} ic={float(run.i_o0)!r}"]


def _load_rlc(v, run, diode=None):
    return [f"R1 out 0 {v['R']!r}", f"Co out 0 {v['C_o']!r} ic={float(run.v_C0)!r}",
            f"Lo out 0 {v['L_o']!r} ic={float(run.i_o0)!r}"]


def _load_rectifier(v, run, diode="ideal"):
    # a full bridge from the capacitor (through R_s) and the neutral onto C_dc || R_1; the
    # DC side floats but for a 1 Gohm reference (spice needs a DC path to ground)
    model, r_D = DIODES[diode]
    return [f"Rs out na {v['R_s'] + 2.0 * r_D!r}", f".model DB {model}",
            "D1 na dcp DB", "D2 0 dcp DB", "D3 dcm na DB", "D4 dcm 0 DB",
            f"Cdc dcp dcm {v['C_dc']!r} ic={float(run.v_dc0)!r}",
            f"R2 dcp dcm {v['R_1']!r}", "Rref dcm 0 1e9"]


def _load_rectifier_ls(v, run, diode="ideal"):
    # the same bridge behind the line inductance L_s (in series with R_s)
    lines = _load_rectifier(v, run, diode)
    return [lines[0].replace(" out na ", " out nl "), f"Ls nl na {v['L_s']!r} ic=0"] + lines[1:]


#: Each load type's elements between the node ``out`` (v_C) and ground: the circuit as
#: drawn, from its values, not from our equations.
LOAD_NETLISTS = {"R": _load_r, "RL": _load_rl, "RLC": _load_rlc, "rectifier": _load_rectifier,
                 "rectifier_ls": _load_rectifier_ls}


def netlist(params: Params, *, t_end: float, max_step: float | None = None,
            out_step: float | None = None, out_file: str = "out.txt",
            diode: str = "ideal") -> str:
    """The ngspice netlist of one system of ``params`` (a plain run, no droop).

    Its clock, time step and output step follow the sampling period dt = 1 / f_s: clock
    edges of dt / 1000, a step of at most min(50 ns, dt / 20), one output point per sample.
    Raises SpiceError where the netlist cannot represent the run (:func:`check_representable`).
    """
    if params.shape != () or params.droop is not None:
        raise ValueError("the ngspice netlist is for one system without droop")
    p0 = params.flat()
    law = p0.law
    load = plant_mod.LOADS[int(p0.plant.load[0])]
    if (load.name not in LOAD_NETLISTS or float(p0.plant.r_L[0]) != 0
            or float(law.delay[0]) != 0 or float(law.dwell[0]) != 1
            or float(law.hysteresis[0]) != 0):
        raise ValueError("the ngspice netlist models the paper's circuit with a load of "
                         f"{', '.join(LOAD_NETLISTS)}, r_L = 0, the plain law")
    if diode not in DIODES:
        raise ValueError(f"diode = {diode!r}: one of {', '.join(DIODES)}")
    f_s = float(np.asarray(params.run.f_s))
    max_step = default_max_step(f_s) if max_step is None else float(max_step)
    check_representable(f_s, max_step)
    out_step = 1.0 / f_s if out_step is None else float(out_step)
    p = params.broadcast()
    prog = program.build(p)
    g1, g2, h1 = (float(prog.k(f)[0]) for f in ("g0", "g1", "h1"))
    h2 = float(prog.x("h2")[0])
    pl, ref, run = p.plant, p.reference, p.run
    V_m, omega, f_s = float(ref.V_m), float(ref.omega), float(run.f_s)
    dt = 1.0 / f_s
    edge = dt / EDGE_FRACTION
    sigma = (f"{g1!r}*V(out) + {g2!r}*I(Vsense) - {h1 * V_m!r}*sin({omega!r}*time) "
             f"- {h2 * V_m!r}*cos({omega!r}*time)")
    u0 = -1.0 if g1 * float(run.v_C0) + g2 * float(run.i_L0) - h2 * V_m >= 0 else 1.0
    values = circuits.circuit_values(p.flat(), np.arange(1), hat=False)
    lines = LOAD_NETLISTS[load.name]({k: float(a[0]) for k, a in values.items()}, run,
                                     diode=diode)
    rectifier = "v_dc" in load.states  # a bridge: its DC side too
    elements = "\n".join([f"* the load: {load.name}"] + lines)
    return f"""* hybrid_inverter: half-bridge inverter under the sampled sign law
.options noacct interp
* the sampling clock: a rising edge just after every t_k = k / f_s
Vclk clk 0 PULSE(0 1 0 {edge!r} {edge!r} {dt / 2 - edge!r} {dt!r})
* the switching function B^T P e (the controller's model), from the measured v_C and i_L
Bsig sig 0 V = {sigma}
aadc [sig] [dsig] adc_zero
.model adc_zero adc_bridge(in_low=0 in_high=0)
Vzero zr 0 0
aclk [clk zr] [dclk dlow] adc_half
.model adc_half adc_bridge(in_low=0.5 in_high=0.5)
* sampled and held: q = 1 means sigma >= 0 at the last sample, u = -1
aff dsig dclk dlow dlow dq dqb dff_hold
.model dff_hold d_dff(clk_delay=1e-12 set_delay=1e-12 reset_delay=1e-12 ic={1 if u0 < 0 else 0})
adac [dq] [q] dac_unit
.model dac_unit dac_bridge(out_low=0 out_high=1 t_rise=1e-12 t_fall=1e-12)
* the bridge: +/- V_DC / 2; then the LC filter and the load
Bsw sw 0 V = {float(pl.V_DC) / 2!r}*(1 - 2*V(q))
L1 sw n1 {float(pl.L)!r} ic={float(run.i_L0)!r}
Vsense n1 out 0
C1 out 0 {float(pl.C)!r} ic={float(run.v_C0)!r}
{elements}
.tran {out_step!r} {t_end!r} 0 {max_step!r} uic
.control
set wr_singlescale
run
wrdata {out_file} V(out) I(Vsense){' V(dcp,dcm)' if rectifier else ''}
quit
.endc
.end
"""


def run_ngspice(params: Params, *, t_end: float, max_step: float | None = None,
                out_step: float | None = None, timeout: float = 600.0,
                diode: str = "ideal") -> dict[str, Any]:
    """Run the netlist in ngspice's batch mode; the trace and the wall time."""
    exe = available()
    if exe is None:
        raise SpiceError("ngspice is not installed (Debian/Ubuntu: apt-get install ngspice)")
    with tempfile.TemporaryDirectory(prefix="hybrid_inverter_spice_") as d:
        cir = Path(d) / "inverter.cir"
        cir.write_text(netlist(params, t_end=t_end, max_step=max_step, out_step=out_step,
                               diode=diode))
        t0 = time.perf_counter()
        try:
            proc = subprocess.run([exe, "-b", str(cir)], cwd=d, capture_output=True,
                                  text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise SpiceError(f"ngspice did not finish within {timeout:g} s") from None
        elapsed = time.perf_counter() - t0
        out = Path(d) / "out.txt"
        if proc.returncode != 0 or not out.exists():
            tail = (proc.stdout + proc.stderr).strip().splitlines()[-1:] or ["no output"]
            raise SpiceError(f"ngspice failed (exit {proc.returncode}): {tail[0]}")
        data = np.loadtxt(out, ndmin=2)
    step = 1.0 / float(np.asarray(params.run.f_s)) if out_step is None else float(out_step)
    if data[-1, 0] < t_end - 1.5 * step:  # it gave up (a time step too small) but exit 0
        why = [ln for ln in (proc.stdout + proc.stderr).splitlines() if "too small" in ln]
        raise SpiceError(f"ngspice stopped at t = {data[-1, 0]:.6g} s of {t_end:g} s"
                         + (f": {why[0].split('doAnalyses:')[-1].strip()}" if why else ""))
    out = {"t": data[:, 0], "v_C": data[:, 1], "i_L": data[:, 2], "elapsed_s": elapsed}
    if data.shape[1] > 3:  # the rectifier's v_dc
        out["v_dc"] = data[:, 3]
    return out


def validate(params: Params | None = None, *, t_end: float = 0.02,
             max_step: float | None = None, diode: str = "ideal") -> dict[str, Any]:
    """Our simulator against ngspice on the same circuit: v_C and the tracking error.

    Both traces are compared at every sample t_k (ngspice's output interpolated there); the
    tracking error is max |v_C - v_C,ref| over the last reference period of each.  i_L is
    compared too, but it carries the switching ripple (V_DC dt / L, 2.7 A at Table I): where
    ngspice's switch acts a fraction of a nanosecond after t_k, a sample can land on either
    side of the corner, so its difference is about one ripple.
    """

    if params is None:
        params = Params.create()
    p = Params.create({**{k: float(v) for k, v in params.as_dict().items() if k != "f"},
                       "t_end": t_end})
    f_s = float(p.run.f_s)
    max_step = default_max_step(f_s) if max_step is None else float(max_step)
    check_representable(f_s, max_step)  # before anything runs
    if p.droop is not None:
        raise SpiceError("the ngspice netlist is for plain runs (no droop parameters)")
    spice = run_ngspice(p, t_end=t_end, max_step=max_step, diode=diode)
    simulate(p, save_every=1)  # compile first: the times below are warm runs
    t0 = time.perf_counter()
    ours = simulate(p, save_every=1)
    ours_s = time.perf_counter() - t0
    simulate(p)  # metrics only, on the default engine (warm it up too)
    t0 = time.perf_counter()
    simulate(p)
    ours_metrics_s = time.perf_counter() - t0
    tr = ours.trace
    t = np.asarray(tr["t"].values)
    v = np.asarray(tr["v_C"].values)
    v_ref = np.asarray(tr["v_C_ref"].values)
    inside = t >= spice["t"][0]  # (ngspice's first output point may follow t = 0)
    t, v, v_ref = t[inside], v[inside], v_ref[inside]
    v_sp = np.interp(t, spice["t"], spice["v_C"])
    i_sp = np.interp(t, spice["t"], spice["i_L"])
    period = 2 * np.pi / float(p.reference.omega)
    last = t >= t_end - period
    err_ours = float(np.max(np.abs(v - v_ref)[last]))
    err_spice = float(np.max(np.abs(v_sp - v_ref)[last]))
    n_steps = int(p.n_steps)
    extra = {}
    if "v_dc" in spice:  # the rectifier: its DC side, and the diode model
        v_dc = np.asarray(tr["v_dc"].values)[inside]
        extra = {"diode": diode, "V_f": float(p.plant.V_f),
                 "max_abs_v_dc_difference": float(np.max(np.abs(
                     np.interp(t, spice["t"], spice["v_dc"]) - v_dc)))}
    return {
        "t_end": t_end, "n_steps": n_steps, "ngspice_max_step": max_step,
        "load": plant_mod.LOADS[int(p.plant.load)].name, "f_s": f_s, **extra,
        "max_abs_v_C_difference": float(np.max(np.abs(v_sp - v))),
        "rms_v_C_difference": float(np.sqrt(np.mean((v_sp - v) ** 2))),
        "max_abs_i_L_difference": float(np.max(np.abs(
            i_sp - np.asarray(tr["i_L"].values)[inside]))),
        "tracking_error_ours": err_ours, "tracking_error_ngspice": err_spice,
        "tracking_error_relative_difference": abs(err_spice - err_ours) / err_ours,
        "ngspice_s": spice["elapsed_s"], "ours_trace_s": ours_s,
        "ours_metrics_s": ours_metrics_s,
        "ngspice_ns_per_step": spice["elapsed_s"] / n_steps * 1e9,
        "speedup_with_trace": spice["elapsed_s"] / ours_s,
        "speedup_metrics_only": spice["elapsed_s"] / ours_metrics_s,
    }


def validate_rates(params: Params | None = None, rates=(1e6, 5e5, 2e5, 1e5), *,
                   t_end: float = 0.02, diode: str = "ideal") -> dict[str, Any]:
    """:func:`validate` at each sampling rate of ``rates``: how the difference from ngspice
    falls with f_s.  With a nonlinear load the simulator decides the diodes' mode at the
    samples (a mode change inside an interval acts at the next sample), so its error should
    fall like 1 / f_s; ``slope`` is the least-squares slope of log max |v_C difference|
    against log f_s (-1 for 1 / f_s)."""
    if params is None:
        params = Params.create()
    base = {k: float(v) for k, v in params.as_dict().items() if k not in ("f", "f_s")}
    rows = [validate(Params.create({**base, "f_s": float(f_s)}), t_end=t_end, diode=diode)
            for f_s in rates]
    out: dict[str, Any] = {"rates": [float(r) for r in rates], "runs": rows}
    for name in ("max_abs_v_C_difference", "rms_v_C_difference", "max_abs_v_dc_difference"):
        if name in rows[0] and len(rows) >= 2:
            y = np.log([max(r[name], 1e-300) for r in rows])
            out[f"slope_{name}"] = float(np.polyfit(np.log(out["rates"]), y, 1)[0])
    return out
