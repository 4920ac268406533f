"""Extending the tool without touching the step, the program or the engines: a layer and a
law variant defined here, in this one file, run on numba, xla and the Pallas interpreter;
a metric added to the registry is computed and stored like the registry's own."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from hybrid_inverter import Params, simulate
from hybrid_inverter.core import metrics
from hybrid_inverter.core.layer import Layer
from hybrid_inverter.core.step import END
from hybrid_inverter.layers import LAYERS, register
from hybrid_inverter.sim import engines, program
from hybrid_inverter.sim.engines import pallas_gpu


@dataclass(frozen=True)
class Count(Layer):
    """A dummy layer: counts the samples each system advanced (a per-sample update, a
    coefficient row as its step), and its control hook's calls every M = 50 samples."""

    name = "count"

    @classmethod
    def of(cls, p):
        return cls()

    def k_rows(self, layout):
        return ("count_step",)

    def x_rows(self, layout):
        return ("count_samples", "count_controls")

    def k_values(self, b):
        return {"count_step": np.full(b.n, 1.0)}

    def x_values(self, b):
        return {"count_samples": np.zeros(b.n), "count_controls": np.zeros(b.n)}

    def control_period(self, b):
        return np.full(b.n, 50, np.int64)

    def make_sample(self, layout, ops, window):
        S, STEP = layout.x["count_samples"], layout.k["count_step"]
        where = ops.where

        def count(K, X, E, j, kk):
            X[S, j] = where(kk < E[END, j], X[S, j] + K[STEP, j], X[S, j])

        return count

    def make_control(self, layout, ops, window):
        C = layout.x["count_controls"]
        where = ops.where

        def control(K, X, E, j, kk):
            X[C, j] = where(kk < E[END, j], X[C, j] + 1.0, X[C, j])

        return control

    def finish(self, f, out):
        out["counted"] = f.rows["count_samples"]
        out["controls"] = f.rows["count_controls"]

    @classmethod
    def summary(cls, s, g):
        return [f"count: {g('counted', '.0f')} samples, {g('controls', '.0f')} controls"]


@dataclass(frozen=True)
class Blank(Layer):
    """A dummy law variant: the law may switch only at even samples (a decision filter,
    on every inverter's law)."""

    name = "blank"

    @classmethod
    def of(cls, p):
        return cls()

    def make_switch(self, layout, ops, sfx):
        where, rem, i64 = ops.where, ops.rem, ops.i64

        def even(K, X, j, kk, act, s, u, up):
            return where(rem(i64(kk), 2) == 0, u, up)

        return even


@pytest.fixture
def registered():
    added = []

    def add(kind):
        register(kind)
        added.append(kind)

    yield add
    for kind in added:
        LAYERS.remove(kind)
    for i, kind in enumerate(LAYERS):
        kind.rank = i


P = dict(t_end=1e-3, R=[20.0, 50.0, 90.0])  # 1,000 samples, three systems


def test_a_layer_runs_on_every_engine_and_changes_nothing_else(registered):
    plain = simulate(Params.create(**P), engine="xla").metrics
    registered(Count)
    prog = program.build(Params.create(**P))
    assert [layer.name for layer in prog.layout.layers] == ["count"]
    for engine in ("numba", "xla"):
        m = simulate(Params.create(**P), engine=engine).metrics
        np.testing.assert_array_equal(m["counted"], [1000.0] * 3)
        np.testing.assert_array_equal(m["controls"], [20.0] * 3)  # k = 0, 50, ..., 950
        for name in ("tracking_error", "switchings", "v_C_final"):
            np.testing.assert_allclose(m[name], plain[name], rtol=1e-12, err_msg=name)
    r = pallas_gpu.prepare(prog.layout, 50, prog.K, prog.X, prog.E, interpret=True)
    r.span(0, 1000, True)
    X, _ = r.result()
    np.testing.assert_array_equal(X[prog.layout.x["count_samples"]], [1000.0] * 3)
    np.testing.assert_array_equal(X[prog.layout.x["count_controls"]], [20.0] * 3)
    ref = engines.integrate(prog, engine="xla")
    np.testing.assert_allclose(X, ref.X, rtol=1e-12, atol=1e-9)
    assert "test_extend.py" in " ".join(__import__(
        "hybrid_inverter.sim.engines.numba_cpu", fromlist=["sources"]).sources(prog.layout))
    # its line in the text summary comes from the layer, not from the command line's code
    import io

    from hybrid_inverter.cli.simulate import _print_summary

    out = io.StringIO()
    _print_summary(simulate(Params.create(t_end=1e-3)).summary(), out)
    assert "count: 1000 samples, 20 controls" in out.getvalue()


def test_a_law_variant_runs_on_every_engine(registered):
    registered(Blank)
    got = {}
    for engine in ("numba", "xla"):
        r = simulate(Params.create(**P), engine=engine, save_every=1)
        u = np.asarray(r.trace["u"].values)  # (t, system): the decision held from k
        k = np.asarray(r.trace["k"].values)
        changed = np.nonzero(np.any(u[1:] != u[:-1], axis=1))[0] + 1
        assert changed.size and np.all(k[changed] % 2 == 0)  # switched at even samples only
        got[engine] = r.metrics["switchings"]
    np.testing.assert_array_equal(got["numba"], got["xla"])
    prog = program.build(Params.create(**P))
    rp = pallas_gpu.prepare(prog.layout, 1, prog.K, prog.X, prog.E, interpret=True)
    rp.span(0, 1000, True)
    ref = engines.integrate(prog, engine="xla")
    np.testing.assert_allclose(rp.result()[0], ref.X, rtol=1e-12, atol=1e-9)


def test_a_metric_added_to_the_registry_is_computed(request):
    """A metric is one registry entry: rows, their update (in the tracking window), result."""
    def update(r, ops):
        S = r["mean_sum"]
        where = ops.where

        def add(X, j, act, v, i, z1, z2, u, up):
            X[S, j] = where(act, X[S, j] + (v - z1), X[S, j])

        return add

    mean = metrics.Metric("mean_error", "V", "mean of v_C - v_C_ref over the last period",
                          rows=("mean_sum",), init=(0.0,), window=True, update=update,
                          result=lambda rows, ctx: rows["mean_sum"] / ctx["n_win"])
    metrics.register(mean)
    request.addfinalizer(lambda: metrics.REGISTRY.pop("mean_error"))
    p = Params.create(t_end=0.05)
    m = simulate(p, metrics=list(metrics.LOOP) + ["mean_error"], save_every=1).metrics
    r = simulate(p, save_every=1)
    n_T = round(1e6 / 60)
    e = (r.trace["v_C"].values - r.trace["v_C_ref"].values)[-n_T:]
    assert m["mean_error"] == pytest.approx(e.mean(), rel=1e-9)
    assert m["dc_error"] == pytest.approx(m["mean_error"], abs=0.05)  # the fit's DC: close
    # the text summary lists it with its units, from the registry
    import io

    from hybrid_inverter.cli.simulate import _print_summary

    out = io.StringIO()
    _print_summary(simulate(p, metrics=list(metrics.LOOP) + ["mean_error"]).summary(), out)
    assert f"mean_error = {m['mean_error']:.6g} V" in out.getvalue()


# -- a load type: one definition (hybrid_inverter.model.plant.Load), registered here ---------

def _r_c_parallel(v):
    """R and C_o in parallel across C: the R load's circuit with C + C_o."""
    from hybrid_inverter.model import plant

    return plant.LOADS[0].equations({**v, "C": v["C"] + v["C_o"]})


@pytest.fixture
def rc_load():
    from hybrid_inverter.model import plant

    load = plant.register(plant.Load("RCp", (), "R and C_o in parallel across C (a test's)",
                                     _r_c_parallel, values=("C_o",)))
    try:
        yield load
    finally:
        plant.LOADS.remove(load)


@pytest.mark.parametrize("engine", ["numba", "xla"])
def test_a_load_type_defined_in_one_place_runs_everywhere(rc_load, engine):
    # 2.5 mF + 0.5 mF is exactly 3 mF: the circuit is the R load's with C = 3 mF, bit for bit
    new = simulate(Params.create(load="RCp", C_o=0.5e-3, t_end=0.02), engine=engine)
    ref = simulate(Params.create(load="R", C=3e-3, t_end=0.02), engine=engine)
    for name in ("tracking_error", "switchings", "thd", "predicted_margin", "verdict"):
        assert new.metrics[name] == ref.metrics[name], name
    # its text summary names the values its circuit reads
    import io

    from hybrid_inverter.cli.simulate import _print_summary

    out = io.StringIO()
    _print_summary(new.summary(), out)
    assert "load RCp: C_o = 0.0005 F" in out.getvalue()
    # the estimator fits it as a conductance (its type gives no fit of its own)
    est = simulate(Params.create(load="RCp", C_o=0.5e-3, t_end=0.1, estimator="on",
                                 start="reference"), engine=engine)
    assert est.metrics["estimator_updates"] >= 1
    assert est.metrics["R_estimated"] == pytest.approx(50.0, rel=1e-4)


def test_a_load_type_without_lines_runs_in_parallel_on_one_node_and_refuses_lines(rc_load):
    from hybrid_inverter import ParameterError

    two = simulate(Params.create(load="RCp", C_o=0.5e-3, n_inverters=2, t_end=0.02))
    assert two.metrics["status"] == 0
    with pytest.raises(ParameterError, match="load = RCp is out of range with a line"):
        simulate(Params.create(load="RCp", n_inverters=2, L_line=1e-3, t_end=0.02))
