"""precision = "exact" | "fast" (issue 31): the fast arithmetic (numba with FMA contraction,
reassociation, reciprocals, no signed zeros) gives the exact run's verdicts and metrics
within the tolerance stated here; exact stays the default, and an engine without the fast
arithmetic refuses it in one line."""

import numpy as np
import pytest

from hybrid_inverter import ParameterError, Params, simulate
from hybrid_inverter.sim import engines

#: The stated tolerance of precision = fast: the relative difference of every float metric
#: from the exact run's (measured on the quick map below: at most 5.2e-9, the THD; the
#: tracking error 1.1e-10; on the sampling grid 7.9e-12), and the same verdicts and
#: switchings at every point (measured: identical).
TOLERANCE = 1e-7
METRICS = ("tracking_error", "previous_error", "fundamental_error", "rms_error", "thd",
           "peak_i_L", "power", "dc_error")


def _map(**extra):
    # the paper's quick map (V_m 100..1200 V x omega 100..3000 rad/s, 2 s): converged,
    # bounded and lost points, 62 of them lost
    V, W = np.meshgrid(np.linspace(100, 1200, 12), np.linspace(100, 3000, 10), indexing="ij")
    return Params.create(t_end=2.0, V_m=V, omega=W, **extra)


@pytest.mark.slow  # two runs of 120 points x 2 s (a fast kernel to compile): about 40 s
def test_fast_gives_the_exact_verdicts_on_the_quick_map_within_the_tolerance():
    exact = simulate(_map(), engine="numba").metrics
    fast = simulate(_map(precision="fast"), engine="numba").metrics
    assert np.array_equal(exact["verdict"], fast["verdict"])
    assert np.array_equal(exact["switchings"], fast["switchings"])
    assert (np.asarray(exact["verdict"]) == 2).sum() == 62
    for name in METRICS:
        a, b = np.asarray(exact[name]), np.asarray(fast[name])
        ok = np.isfinite(a)
        assert np.array_equal(ok, np.isfinite(b)), name
        rel = np.abs(a[ok] - b[ok]) / np.maximum(np.abs(a[ok]), 1e-300)
        assert rel.max() <= TOLERANCE, (name, rel.max())


def test_fast_is_another_arithmetic_within_the_tolerance_and_deterministic():
    params = Params.create(t_end=0.05, f_s=[1e5, 1e6], delay=[0, 1], R=[30.0, 60.0],
                           precision="fast")
    fast = simulate(params, engine="numba").metrics
    exact = simulate(Params.create(t_end=0.05, f_s=[1e5, 1e6], delay=[0, 1], R=[30.0, 60.0]),
                     engine="numba").metrics
    assert np.array_equal(fast["switchings"], exact["switchings"])
    np.testing.assert_allclose(fast["tracking_error"], exact["tracking_error"],
                               rtol=TOLERANCE)
    assert not np.array_equal(fast["v_C_final"], exact["v_C_final"])  # not the same code
    # the same numbers whatever the blocks, and a system alone as in its batch
    again = simulate(params, engine="numba", block_steps=777).metrics
    alone = simulate(Params.create(t_end=0.05, f_s=1e6, delay=1, R=60.0, precision="fast"),
                     engine="numba").metrics
    for name in ("tracking_error", "v_C_final", "i_L_final"):
        assert np.array_equal(again[name], fast[name])
        assert alone[name] == fast[name][1]
    # a batch of both: each system the numbers of its own precision
    both = simulate(Params.create(t_end=0.05, f_s=1e6, delay=1, R=60.0,
                                  precision=["exact", "fast"]), engine="numba").metrics
    assert both["v_C_final"][0] == exact["v_C_final"][1]
    assert both["v_C_final"][1] == fast["v_C_final"][1]


def test_exact_is_the_default_and_other_engines_refuse_fast():
    assert float(Params.create().flat().run.precision[0]) == 0.0
    with pytest.raises(engines.EngineError, match="precision = fast is out of range for "
                       "engine xla"):
        simulate(Params.create(t_end=0.001, precision="fast"), engine="xla")
    with pytest.raises(ParameterError, match="precision"):
        Params.create(precision="quick")


def test_xla_on_the_cpu_fuses_a_multiply_add_and_the_exact_numba_kernel_does_not():
    # what the precision section says of the engines' arithmetic: XLA's CPU compiler
    # always lets LLVM contract a * b + c into one FMA (one rounding); numba's exact
    # arithmetic rounds the product and the sum each (two); with fast it may contract
    import jax
    import numba as nb

    a, c = 1.0 + 2.0**-30, -(1.0 + 2.0**-29)  # a * a = 1 + 2^-29 + 2^-60: the FMA keeps 2^-60
    fused, rounded = 2.0**-60, 0.0
    assert a * a + c == rounded  # Python: two roundings
    out = jax.jit(lambda a, b, c: a * b + c)(a, a, c)  # (the package turned x64 on)
    assert out.dtype == np.float64 and float(out) == fused

    def madd(a, b, c):
        return a * b + c

    assert nb.njit(fastmath=False)(madd)(a, a, c) == rounded
