"""The scripts of examples/ run as a user runs them (each in its own process)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.mark.parametrize("script, outputs", [
    ("custom_map.py", ["map.png", "store/results.zarr"]),
    ("custom_schedule.py", ["schedule.png"]),
])
def test_an_example_runs_and_writes_its_outputs(tmp_path, script, outputs):
    proc = subprocess.run([sys.executable, str(EXAMPLES / script), str(tmp_path / "out")],
                          cwd=tmp_path, capture_output=True, text=True, timeout=900,
                          env=dict(os.environ, CI="1"))
    assert proc.returncode == 0, proc.stderr
    assert "wrote" in proc.stdout
    for name in outputs:
        assert (tmp_path / "out" / name).exists()


def test_reading_a_store_with_xarray(tmp_path):
    proc = subprocess.run([sys.executable, str(EXAMPLES / "read_store.py"),
                           str(tmp_path / "store"), str(tmp_path / "out")], cwd=tmp_path,
                          capture_output=True, text=True, timeout=900,
                          env=dict(os.environ, CI="1"))
    assert proc.returncode == 0, proc.stderr
    assert "status: ok 120" in proc.stdout and "CF-1.10" not in proc.stderr
    assert (tmp_path / "out" / "read_store.png").exists()
    assert (tmp_path / "out" / "read_store.csv").read_text().startswith("V_m,omega,")
