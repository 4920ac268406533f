"""The scripts of examples/ run as a user runs them (``python SCRIPT ARGS``, here through
runpy in this process: the same code as __main__, without a new interpreter's start)."""

from __future__ import annotations

import runpy
import sys
import warnings
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def run_example(monkeypatch, capsys, cwd, script, *args):
    """Run ``python examples/SCRIPT ARGS`` from ``cwd``: its stdout, stderr and warnings (a
    script that fails raises, or exits non-zero: SystemExit)."""
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("CI", "1")
    monkeypatch.setattr(sys, "argv", [str(EXAMPLES / script), *args])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            runpy.run_path(str(EXAMPLES / script), run_name="__main__")
        except SystemExit as exc:
            assert exc.code in (0, None), exc.code
    out, err = capsys.readouterr()
    return out, err, [str(w.message) for w in caught]


@pytest.mark.parametrize("script, outputs", [
    ("custom_map.py", ["map.png", "store/results.zarr"]),
    ("custom_schedule.py", ["schedule.png"]),
])
def test_an_example_runs_and_writes_its_outputs(tmp_path, monkeypatch, capsys, script, outputs):
    out, _, _ = run_example(monkeypatch, capsys, tmp_path, script, str(tmp_path / "out"))
    assert "wrote" in out
    for name in outputs:
        assert (tmp_path / "out" / name).exists()


def test_reading_a_store_with_xarray(tmp_path, monkeypatch, capsys):
    out, _, caught = run_example(monkeypatch, capsys, tmp_path, "read_store.py",
                                 str(tmp_path / "store"), str(tmp_path / "out"))
    assert "status: ok 120" in out
    assert not [w for w in caught if "consolidated" in w], caught  # plain xr.open_zarr
    assert (tmp_path / "out" / "read_store.png").exists()
    assert (tmp_path / "out" / "read_store.csv").read_text().startswith("V_m,omega,")
