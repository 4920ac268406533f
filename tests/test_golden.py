"""Golden values of the "R" load on the numba engine, recorded from main before the core
rewrite (issue 13): metrics must stay equal to a relative 1e-12, switch counts exactly.
Re-recorded once since (issue 14), when the ZOH set-up moved from JAX's expm to SciPy's
(the coefficients differ in the last bit: metrics moved by at most 9e-11 relative, every
switch count and status stayed the same).  A value near 0 (a state at a zero crossing) is
compared to 1e-12 of its batch's largest value instead: builds of NumPy/SciPy differ in the
last bit of expm (numpy 2.4.6, scipy 1.17.1: 7.5e-13 V on -0.522 V, 1.4e-12 relative).
One value changed by intent since (issue 17): the fixed controller's predicted_margin after
its load step is the model's law's input on the plant (theory.mismatch), no longer the
plant's own V_m ||Gamma||.

Regenerate (only when a change of the numbers is intended, and say why in the commit):
    python tests/test_golden.py
"""

import json
import sys
from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).resolve().parent / "golden" / "r_load_numba.json"
RTOL_GOLDEN = 1e-12
METRICS = ("tracking_error", "rms_error", "switchings", "peak_i_L", "v_C_final", "i_L_final",
           "status", "predicted_margin")


def compute() -> dict:
    """The recorded runs: Fig. 3, a batch over R x V_m x omega, f_s = 100 kHz, a droop run,
    a scheduled load step (fixed controller), all on the numba engine."""
    from hybrid_inverter import Params, simulate
    from hybrid_inverter.sim.scenario import parse_scenario, run_scenario

    runs = {}

    def keep(name, metrics):
        runs[name] = {m: np.asarray(metrics[m]).reshape(-1).tolist() for m in METRICS}

    keep("fig3_4s", simulate(Params.create(), engine="numba").metrics)
    R, V, W = np.meshgrid([20.0, 50.0, 90.0], [100.0, 177.0, 700.0], [300.0, 377.0, 1500.0],
                          indexing="ij")
    keep("batch_R_Vm_omega_0.2s", simulate(Params.create(R=R.ravel(), V_m=V.ravel(),
                                                         omega=W.ravel(), t_end=0.2),
                                           engine="numba").metrics)
    keep("f_s_100kHz_1s", simulate(Params.create(f_s=1e5, t_end=1.0), engine="numba").metrics)
    keep("droop_0.5s", simulate(Params.create(k_p=0.01, k_q=0.0025, t_end=0.5, v_C0=0.0,
                                              i_L0=166.8186), engine="numba").metrics)
    scn = parse_scenario({"fixed": {"t_end": 1.5},
                          "events": [{"t": 0.5, "R": 80.0, "controller": "fixed"}]})
    keep("load_step_fixed_1.5s", run_scenario(scn, engine="numba").metrics)
    return runs


def test_r_load_metrics_equal_the_recorded_main():
    golden = json.loads(GOLDEN.read_text())
    now = compute()
    assert set(now) == set(golden)
    for run, metrics in golden.items():
        for name, want in metrics.items():
            got = np.asarray(now[run][name])
            if name in ("switchings", "status"):
                np.testing.assert_array_equal(got, want, err_msg=f"{run}: {name}")
            else:  # relative to the value, or to the batch's scale for a value near 0 (a
                # state at a zero crossing: numpy/SciPy builds differ in the last bit of expm)
                scale = float(np.nanmax(np.abs(np.asarray(want, float)), initial=0.0))
                np.testing.assert_allclose(got, want, rtol=RTOL_GOLDEN,
                                           atol=RTOL_GOLDEN * scale, err_msg=f"{run}: {name}")


if __name__ == "__main__":
    sys.path.insert(0, str(GOLDEN.parents[2]))
    GOLDEN.write_text(json.dumps(compute(), indent=1) + "\n")
    print(f"wrote {GOLDEN}")
