"""``hybrid-inverter info``: what a user checks first on a new machine (no GPU needed)."""

import json
import subprocess
import sys

import pytest
from conftest import cli

from hybrid_inverter.sim import engines
from hybrid_inverter.sim.info import PACKAGES, format_info, info


def run(*args):
    return cli(*args)  # the command line's main, in this process


def test_info_json_has_the_documented_keys():
    proc = run("info", "--json")
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)
    assert set(rep) == {"hybrid_inverter", "python", "platform", "cpus", "packages", "jax",
                        "engine", "numba_cache", "pallas_cuda"}
    assert set(rep["packages"]) == set(PACKAGES) and rep["packages"]["jax"]
    assert set(rep["jax"]) == {"backend", "devices", "float64", "plugins", "local_devices"}
    assert rep["jax"]["local_devices"] == 1 and rep["engine"]["threads"] >= 1
    assert rep["jax"]["float64"] is True and rep["jax"]["backend"] == "cpu"
    assert rep["engine"]["auto"] == engines.resolve("auto") and rep["engine"]["why"]
    nc = rep["numba_cache"]
    assert {"available", "source_key", "dir", "writable", "kernels", "stale_kernels"} <= set(nc)
    assert rep["pallas_cuda"]["lowers"] is True and rep["pallas_cuda"]["error"] is None


def test_info_text_names_the_engine_and_the_lowering():
    text = format_info(info(lowering=False))
    assert "engine auto -> numba" in text and "Pallas" not in text
    assert "shard a batch over 1 local device;" in text
    proc = run("info")
    assert proc.returncode == 0 and "lowers to one Triton kernel" in proc.stdout


@pytest.mark.skipif(bool(engines.gpu_plugins()), reason="a JAX GPU plugin is installed")
def test_auto_does_not_import_jax_where_it_can_only_run_on_the_cpu():
    code = ("import sys\nfrom hybrid_inverter import Params, simulate\n"
            "r = simulate(Params.create(t_end=1e-3), save_every=10)\n"
            "print(r.engine, 'jax' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["numba", "False"]
