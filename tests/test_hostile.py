"""A campaign of hostile inputs through the installed command line (slow: one process each).

Every case must end with exit status 0, 1 or 2, never a traceback; a refusal (2) is one
line on stderr; and files that were there before are still there, unchanged.
Run with ``python -m pytest -m slow tests/test_hostile.py``.
"""

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

SPEC = "[fixed]\nt_end = 0.005\n[axes]\nV_m = [100.0, 200.0]\n"

# (name, files to create {name: text}, arguments, allowed exit statuses)
CASES = [
    ("t_end nan", {}, ["simulate", "--set", "t_end=nan"], {2}),
    ("t_end 1e400", {}, ["simulate", "--set", "t_end=1e400"], {2}),
    ("t_end negative", {}, ["simulate", "--set", "t_end=-1"], {2}),
    ("f_s below one sample", {}, ["simulate", "--set", "f_s=0.1", "--set", "t_end=1"], {2}),
    # no controller can be built (the model's A overflows): refused before any work
    ("tiny R", {}, ["simulate", "--set", "R=1e-300", "--set", "t_end=0.001", "--json"], {2}),
    ("huge V_DC overflows", {}, ["simulate", "--set", "V_DC=1e305", "--set", "t_end=0.01",
                                 "--json", "--no-figure"], {0, 1}),
    ("save-every huge", {}, ["simulate", "--set", "t_end=0.001", "--save-every",
                             "100000000000000000000"], {0}),
    ("save-every negative", {}, ["simulate", "--save-every", "-5"], {2}),
    ("figure is a device", {}, ["simulate", "--set", "t_end=0.001", "--figure", "/dev/null"],
     {2}),
    ("trace into a file as folder", {"f": "x"}, ["simulate", "--out", "f/trace.nc"], {2}),
    ("trace path is a folder", {"t.nc/x": "1"}, ["simulate", "--out", "t.nc"], {2}),
    ("figure path is a folder", {"f.png/x": "1"}, ["simulate", "--figure", "f.png"], {2}),
    ("figure and trace the same", {}, ["simulate", "--out", "a.nc", "--figure", "a.nc"], {2}),
    ("unicode out-dir", {}, ["simulate", "--set", "t_end=0.001", "--out-dir", "résultats ☃"],
     {0}),
    ("escape in out name", {}, ["simulate", "--set", "t_end=0.001", "--out", "a\x1b[2J.nc"],
     {0}),
    ("set without name", {}, ["simulate", "--set", "=5"], {2}),
    ("set twice f and omega", {}, ["simulate", "--set", "f=50", "--set", "omega=3"], {2}),
    ("scenario events out of order", {"s.toml": "[[events]]\nt = 2.0\nV_m = 100\n"
                                                "[[events]]\nt = 1.0\nV_m = 120\n"},
     ["simulate", "--scenario", "s.toml"], {2}),
    ("scenario event past t_end", {"s.toml": "[fixed]\nt_end = 1\n[[events]]\nt = 2.0\n"
                                             "V_m = 100\n"}, ["simulate", "--scenario", "s.toml"],
     {2}),
    ("scenario controller typo", {"s.toml": "[[events]]\nt = 1.0\nR = 60\n"
                                            "controller = \"fixd\"\n"},
     ["simulate", "--scenario", "s.toml"], {2}),
    ("scenario huge integer t", {"s.toml": f"[[events]]\nt = {10**30}\nV_m = 1\n"},
     ["simulate", "--scenario", "s.toml"], {2}),
    ("scenario not UTF-8", {"s.toml": b"\xff\xfe[fixed]"}, ["simulate", "--scenario", "s.toml"],
     {2}),
    ("scenario binary junk", {"s.toml": b"\x00\x01\x02\x03"}, ["simulate", "--scenario",
                                                                "s.toml"], {2}),
    ("spec nested list", {"s.toml": "[axes]\nR = [[1.0, 2.0]]\n"}, ["sweep", "s.toml",
                                                                     "--out", "o"], {2}),
    ("spec huge integer", {"s.toml": f"[axes]\nR = [{10**400}]\n"},
     ["sweep", "s.toml", "--out", "o"], {2}),
    ("spec empty file", {"s.toml": ""}, ["sweep", "s.toml", "--out", "o"], {2}),
    ("spec axis num float", {"s.toml": "[axes]\nR = { start = 1, stop = 2, num = 2.0 }\n"},
     ["sweep", "s.toml", "--out", "o"], {2}),
    ("spec log scale at 0", {"s.toml": "[axes]\nR = { start = 0, stop = 2, num = 3, "
                                       "scale = \"log\" }\n"}, ["sweep", "s.toml", "--out", "o"],
     {2}),
    ("spec f and omega", {"s.toml": "[fixed]\nf = 50\n[axes]\nomega = [1.0]\n"},
     ["sweep", "s.toml", "--out", "o"], {2}),
    ("spec set an axis", {"s.toml": SPEC}, ["sweep", "s.toml", "--out", "o", "--set",
                                            "V_m=3"], {2}),
    ("chunk-points huge", {"s.toml": SPEC}, ["sweep", "s.toml", "--out", "o",
                                             "--chunk-points", "1000000000000000000000000"],
     {0}),
    ("memory budget nan", {"s.toml": SPEC}, ["sweep", "s.toml", "--out", "o",
                                             "--memory-budget", "nan"], {2}),
    ("workers absurd", {"s.toml": SPEC}, ["sweep", "s.toml", "--out", "o", "--executor",
                                          "dask", "--workers", "100000"], {2}),
    ("out is a file", {"s.toml": SPEC, "o": "mine"}, ["sweep", "s.toml", "--out", "o"], {2}),
    ("out is a file, overwrite", {"s.toml": SPEC, "o": "mine"},
     ["sweep", "s.toml", "--out", "o", "--overwrite"], {2}),
    ("spec without out", {"s.toml": SPEC}, ["sweep", "s.toml"], {2}),
    ("verify and spec", {"s.toml": SPEC}, ["sweep", "s.toml", "--verify", "o"], {2}),
    ("verify a plain folder", {"d/x": "1"}, ["sweep", "--verify", "d"], {2}),
    ("resume a missing store", {}, ["sweep", "--resume", "nothing"], {2}),
    ("plot a file", {"f": "x"}, ["plot", "f"], {2}),
    ("plot into /proc", {}, ["plot", "nothing", "--out", "/proc/x.png"], {2}),
    ("certify range reversed", {}, ["certify", "--robust", "R=80:30"], {2}),
    ("certify range to inf", {}, ["certify", "--robust", "R=1:inf"], {2}),
    ("certify decay nan", {}, ["certify", "--min-decay-rate", "nan"], {2}),
    ("certify hat typo", {}, ["certify", "--fixed-controller", "Rhat=50"], {2}),
    ("certify spec into a file", {"s.toml": SPEC, "o": "x"},
     ["certify", "--spec", "s.toml", "--out", "o"], {2}),
    ("validate t_end 0", {}, ["validate", "--spice", "--t-end", "0"], {2}),
    ("validate with droop", {}, ["validate", "--spice", "--set", "k_p=0.01"], {2}),
    ("fig6 without droop", {"s.toml": "[fixed]\nt_end = 0.01\n"}, ["fig6", "--scenario",
                                                                  "s.toml"], {2}),
    ("reproduce into a file", {"f": "x"}, ["reproduce", "--out-dir", "f"], {2}),
    ("unknown command", {}, ["simulat"], {2}),
]


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in folder.rglob("*") if p.is_file()}


@pytest.mark.parametrize("name, files, args, allowed", CASES, ids=[c[0] for c in CASES])
def test_hostile_input(tmp_path, name, files, args, allowed):
    for rel, content in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)
    before = _digest(tmp_path)
    proc = subprocess.run([sys.executable, "-m", "hybrid_inverter", *args], cwd=tmp_path,
                          capture_output=True, text=True, env=dict(os.environ, CI="1"),
                          timeout=600)
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr
    assert proc.returncode in allowed, (proc.returncode, proc.stderr[-500:])
    if proc.returncode == 2:
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "\x1b" not in proc.stderr + proc.stdout  # nothing reaches the terminal raw
    after = _digest(tmp_path)
    for rel, digest in before.items():
        assert after.get(rel) == digest, f"{rel} was changed or removed"
