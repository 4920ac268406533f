"""Parameter records: defaults, aliases, batching and validation messages."""

import math

import jax
import numpy as np
import pytest

from hybrid_inverter import ParameterError, Params
from hybrid_inverter.model.params import PARAMETERS, Plant, Reference


def test_defaults_are_table_I_and_fig3():
    p = Params.create()
    d = p.as_dict()
    assert (d["R"], d["L"], d["C"], d["V_DC"]) == (50.0, 450e-6, 2.5e-3, 1200.0)
    assert d["V_m"] == 177.0 and d["omega"] == pytest.approx(2 * math.pi * 60)
    assert (d["R_hat"], d["L_hat"], d["C_hat"], d["alpha"]) == (50.0, 450e-6, 2.5e-3, 1.0)
    assert (d["f_s"], d["t_end"], d["v_C0"], d["i_L0"]) == (1e6, 4.0, 70.0, 0.0)
    assert int(p.n_steps) == 4_000_000


def test_f_is_an_alias_for_omega_and_both_is_an_error():
    assert float(Params.create(f=50.0).reference.omega) == pytest.approx(100 * math.pi)
    with pytest.raises(ParameterError, match="either omega or f"):
        Params.create(f=50.0, omega=300.0)


def test_controller_model_follows_the_plant_unless_given():
    p = Params.create(R=80.0)
    assert float(p.controller.R_hat) == 80.0
    q = Params.create(R=80.0, R_hat=50.0)
    assert float(q.controller.R_hat) == 50.0 and float(q.plant.R) == 80.0


@pytest.mark.parametrize(
    "name, value, fragment",
    [
        ("R", -1.0, "R = -1 is out of range: load resistance must be a finite number > 0 ohm"),
        ("L", 0.0, "L = 0 is out of range"),
        ("C", float("inf"), "C = inf is out of range"),
        ("V_DC", float("nan"), "V_DC = nan is out of range"),
        ("V_m", -0.5, ">= 0 V"),
        ("f_s", 0.0, "f_s = 0 is out of range"),
        ("t_end", -2.0, "t_end = -2 is out of range"),
        ("alpha", 0.0, "alpha = 0 is out of range"),
        ("R_hat", -3.0, "R_hat = -3 is out of range"),
        ("v_C0", float("nan"), "v_C0 = nan is out of range: initial capacitor voltage must be "
                               "a finite number"),
        ("omega", -1.0, "omega = -1 is out of range"),
    ],
)
def test_validation_names_field_value_and_range(name, value, fragment):
    with pytest.raises(ParameterError) as info:
        Params.create({name: value})
    message = str(info.value)
    assert fragment in message
    assert "\n" not in message


def test_zero_amplitude_is_allowed():
    assert float(Params.create(V_m=0.0).reference.V_m) == 0.0


def test_unknown_name_and_non_number():
    with pytest.raises(ParameterError, match="unknown parameter 'Rload'"):
        Params.create(Rload=3.0)
    with pytest.raises(ParameterError, match="is not a number"):
        Params.create(R="fifty")


def test_horizon_shorter_than_one_sample_is_rejected():
    with pytest.raises(ParameterError, match="shorter than one sample"):
        Params.create(t_end=1e-7)


def test_array_values_broadcast_into_a_batch_and_errors_say_where():
    p = Params.create(R=np.array([10.0, 20.0, 30.0])[:, None], V_m=np.array([100.0, 200.0]))
    assert p.shape == (3, 2)
    assert p.flat().plant.R.shape == (6,)
    assert float(p[1, 0].plant.R) == 20.0 and float(p[1, 0].reference.V_m) == 100.0
    with pytest.raises(ParameterError, match=r"R = -1 \(at index 2\)"):
        Params.create(R=np.array([1.0, 2.0, -1.0]))


def test_records_are_pytrees_that_pass_through_jit():
    plant = Plant.create(R=np.array([10.0, 20.0]))
    leaves = jax.tree_util.tree_leaves(plant)
    # one leaf per plant parameter: load, R, L, C, V_DC, L_o, C_o, r_L, the rectifier's
    # S, R_s, R_1, C_dc, V_f, L_s and the harmonic source's I_h, phi_h
    assert len(leaves) == len(Plant.NAMES) == 26
    doubled = jax.jit(lambda p: jax.tree_util.tree_map(lambda x: 2 * x, p))(plant)
    assert isinstance(doubled, Plant)
    np.testing.assert_allclose(np.asarray(doubled.R), [20.0, 40.0])


def test_every_parameter_has_a_record_and_unit_text():
    for info in PARAMETERS.values():
        assert info.record in {"plant", "reference", "controller", "law", "run", "droop",
                               "parallel"}
        want = ("one of " if info.choices else "a whole number" if info.integer
                else "a finite number")
        assert info.range_text().startswith(want), info.name
    assert Reference.create(f=60.0).f == pytest.approx(60.0)


def test_records_become_pytrees_whenever_jax_is_imported():
    # JAX is imported only where it is used: an import hook registers the records then,
    # also after a mere find_spec("jax") probe
    import subprocess
    import sys

    code = ("import importlib.util, sys\nfrom hybrid_inverter import Params\n"
            "p = Params.create(R=[1.0, 2.0])\nassert 'jax' not in sys.modules\n"
            "importlib.util.find_spec('jax')\nimport jax\n"
            "print(len(jax.tree_util.tree_leaves(p)))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert int(out) > 10


def test_a_parameter_reads_by_its_name():
    import copy
    import pickle

    p = Params.create(V_m=200.0, R=[10.0, 20.0])
    assert float(p.V_m) == 200.0 and list(p.R) == [10.0, 20.0]
    assert float(p.f) == pytest.approx(60.0) and float(p.L_hat) == float(p.L)
    with pytest.raises(AttributeError, match="k_p is not set: this run has no droop layer"):
        _ = p.k_p
    assert float(Params.create(k_p=0.01).k_p) == 0.01
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = p.nope
    q = pickle.loads(pickle.dumps(p))  # attribute lookups of copy and pickle still work
    assert float(copy.deepcopy(q).V_m) == 200.0
