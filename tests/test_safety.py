"""Safe to install, safe with the user's files: every class of issue 12 has a test here.

1. packaging: the wheel holds every subpackage and data file; one version number;
2. nothing the tool did not write is ever deleted or overwritten;
3. stores verify themselves: damaged chunks are recomputed, bad metadata named, one writer;
4. every input is checked before any work (grid points, sizes, types, paths, terminals);
5. strict JSON; 6. the Python API checks what the CLI checks; 7. the ngspice netlist.
"""

import json
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import cli

from hybrid_inverter import Params, simulate
from hybrid_inverter.model.params import ParameterError
from hybrid_inverter.sweeps.spec import parse_spec
from hybrid_inverter.sweeps.store import MARKER, SweepStore
from hybrid_inverter.sweeps.sweep import SweepError, open_sweep, run_sweep, verify_store
from hybrid_inverter.util.checks import ArgumentError

ROOT = Path(__file__).resolve().parent.parent


def run(*args, cwd=None, timeout=600):
    return cli(*args, cwd=cwd)  # the command line's main, in this process


def one_line_error(proc, fragment, code=2):
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert fragment in lines[0], lines[0]


def strict_json(text):
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def tiny_spec(**fixed):
    return parse_spec({"sweep": {"name": "tiny"}, "fixed": {"t_end": 0.01, **fixed},
                       "axes": {"V_m": [100.0, 200.0, 300.0, 400.0], "omega": [300.0, 377.0]},
                       "metrics": {"tracked_below": 0.5}})


SPEC_TOML = ('[sweep]\nname = "tiny"\n[fixed]\nt_end = 0.01\n[axes]\n'
             'V_m = [100.0, 200.0, 300.0, 400.0]\nomega = [300.0, 377.0]\n'
             '[metrics]\ntracked_below = 0.5\n')


def same_store(a, b):
    da, db = open_sweep(a), open_sweep(b)
    for name in list(da.data_vars) + list(da.coords):
        np.testing.assert_array_equal(da[name].values, db[name].values, err_msg=name)


# -- 1. packaging ------------------------------------------------------------------------------

def test_the_wheel_holds_every_subpackage_and_data_file(tmp_path):
    """A regular (not editable) install must get engines/ and the shipped TOML files."""
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                           str(tmp_path), str(ROOT)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (wheel,) = tmp_path.glob("hybrid_inverter-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    src = ROOT / "hybrid_inverter"
    needed = {str(p.relative_to(ROOT)) for p in src.rglob("*")
              if p.is_file() and p.suffix in (".py", ".toml") and "__pycache__" not in p.parts}
    assert needed - names == set()
    assert "hybrid_inverter/sim/engines/numba_cpu.py" in names
    assert "hybrid_inverter/data/scenarios/fig6_droop.toml" in names
    from hybrid_inverter import __version__

    assert wheel.name.startswith(f"hybrid_inverter-{__version__}-")


def test_one_version_number():
    from importlib.metadata import version

    from hybrid_inverter import __version__

    proc = run("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"hybrid-inverter {__version__}"
    assert version("hybrid_inverter") == __version__
    assert "version =" not in (ROOT / "pyproject.toml").read_text().split("[project]")[1] \
        .split("[")[0].replace("dynamic", "")


def test_shipped_files_are_used_by_name_from_any_folder(tmp_path):
    from hybrid_inverter.reports import paper

    scn = paper.fig6_scenario()  # read from the package's data, not the checkout
    assert scn.events[0].changes["V_m"] == 185.0 and scn.values["k_p"] == 0.01
    proc = run("sweep", "quick", "--out", "q", "--set", "t_end=0.01", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "q" / MARKER).exists()


def test_numba_cache_is_keyed_on_every_compiled_source():
    import hashlib

    from hybrid_inverter.core import law, layer, metrics, step
    from hybrid_inverter.layers import LAYERS
    from hybrid_inverter.sim import program
    from hybrid_inverter.sim.engines import flat, numba_cpu

    # a layout with every layer: its kernels' names hash the core's files and every
    # layer's (what each layer class says it compiles, derived, not a hand list)
    p = Params.create(t_end=1e-5, delay=[0, 2], dwell=[1, 3], hysteresis=[0.0, 0.5],
                      noise_v=[0.0, 1.0], estimator=["off", "on"])
    lay = program.build(p).layout
    assert {type(x) for x in lay.layers} >= {k for k in LAYERS if k.name in
                                             ("noise", "delay", "hysteresis", "dwell",
                                              "estimator")}
    files = {Path(f).name for f in numba_cpu.sources(lay)}
    assert ({Path(m.__file__).name for m in (numba_cpu, flat, step, law, metrics, layer)}
            <= files)
    assert {"noise.py", "variants.py", "estimator.py"} <= files
    droop_lay = program.build(Params.create(t_end=1e-5, k_p=0.01)).layout
    assert "droop.py" in {Path(f).name for f in numba_cpu.sources(droop_lay)}
    # a module written in the step's scalar row form (ops.where, ops.compile) is the core's
    # or a registered layer's: none is left out of the key
    package = Path(step.__file__).parent
    row_form = {p.name for p in package.rglob("*.py")
                if "ops.where" in p.read_text() or "ops.compile" in p.read_text()}
    known = {Path(f).name for f in step.CORE_SOURCES} | {Path(numba_cpu.__file__).name,
                                                          Path(flat.__file__).name}
    for kind in LAYERS:
        known |= {Path(s).name for s in kind.sources(kind.__new__(kind))}
    assert row_form <= known, row_form - known
    h = hashlib.sha256()
    for path in (numba_cpu.__file__, flat.__file__) + tuple(step.CORE_SOURCES):
        h.update(Path(path).read_bytes())
    assert numba_cpu.core_key() == h.hexdigest()[:12]
    layout = program.build(Params.create(t_end=1e-5)).layout
    kernel_ = numba_cpu.kernel(layout, True)
    assert numba_cpu.source_key(layout) in kernel_.py_func.__qualname__  # its cache files
    assert layout.key in kernel_.py_func.__qualname__  # and the layout it was built for
    # an edit of a layer's file changes the key of the layouts that hold it only
    assert numba_cpu.source_key(lay) != numba_cpu.source_key(layout)


def test_the_numba_keys_hash_the_code_as_imported_not_a_later_edit(monkeypatch, tmp_path):
    # the package's files are read at import: a file edited before the first kernel is
    # compiled must not key the imported (old) code on its new text
    from hybrid_inverter.core import step
    from hybrid_inverter.sim.engines import numba_cpu

    layout = step.Layout(n=2)
    before = numba_cpu.source_key(layout)
    real = Path.read_bytes
    monkeypatch.setattr(Path, "read_bytes", lambda self: b"# edited\n" + real(self))
    monkeypatch.setattr(numba_cpu, "_KEYS", {})
    assert numba_cpu.source_key(layout) == before
    # a file outside the package (a layer registered from elsewhere) is read when keyed
    other = tmp_path / "my_layer.py"
    other.write_text("X = 1\n")
    key = numba_cpu._hash((str(other),), 8)
    other.write_text("X = 2\n")
    monkeypatch.setattr(numba_cpu, "_KEYS", {})
    assert numba_cpu._hash((str(other),), 8) != key


def test_a_second_process_loads_the_numba_kernels_instead_of_compiling_them():
    # numba keys a closure's cache entries on its pickle, which differs in every process:
    # the kernels' own key replaces it, so a new process finds what an earlier one compiled
    import subprocess
    import sys

    code = ("from hybrid_inverter import Params, simulate\n"
            "from hybrid_inverter.sim.engines import numba_cpu\n"
            "simulate(Params.create(t_end=1e-4, V_m=123.0), save_every=10)\n"
            "ks = numba_cpu._KERNELS.values()\n"
            "print(sum(sum(k.stats.cache_hits.values()) for k in ks),"
            " sum(sum(k.stats.cache_misses.values()) for k in ks))\n")
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           check=True).stdout.split() for _ in range(2)]
    hits, misses = (int(x) for x in runs[1])
    assert hits >= 1 and misses == 0, runs


# -- 2. never delete or overwrite what the tool did not write ----------------------------------

def users_folder_and_spec(tmp_path, name, text):
    """A folder holding one file of the user's, and a spec file beside it."""
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / name).write_text(text)
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC_TOML)
    return folder, spec


@pytest.mark.parametrize("flags", [[], ["--overwrite"]])
def test_sweep_never_replaces_a_folder_that_is_not_a_store(tmp_path, flags):
    folder, spec = users_folder_and_spec(tmp_path, "notes.txt", "keep me")
    proc = run("sweep", str(spec), "--out", str(folder), *flags)
    one_line_error(proc, "is not a sweep store (notes.txt)")
    assert "--overwrite" not in proc.stderr  # the refusal does not invite deleting it
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]
    assert (folder / "notes.txt").read_text() == "keep me"


def test_a_users_folder_with_store_like_names_is_not_a_store(tmp_path):
    """results.zarr/ and chunks_done/ of the user's own, without the store's identity."""
    folder = tmp_path / "mine"
    (folder / "results.zarr").mkdir(parents=True)
    (folder / "results.zarr" / "data").write_text("their zarr")
    (folder / "chunks_done").mkdir()
    with pytest.raises(SweepError, match=r"is not a sweep store \(chunks_done, results.zarr\)"):
        run_sweep(tiny_spec(), folder, overwrite=True, progress=False)
    assert (folder / "results.zarr" / "data").read_text() == "their zarr"


def test_overwrite_never_removes_hidden_files_or_lock_files_of_the_user(tmp_path):
    out = tmp_path / "s"
    run_sweep(tiny_spec(), out, progress=False)
    (out / ".draft.2.tmp").write_text("mine")  # looks like a temporary file, is not the tool's
    with pytest.raises(SweepError, match=r"did not write \(.draft.2.tmp\)"):
        run_sweep(tiny_spec(), out, overwrite=True, progress=False)
    assert (out / ".draft.2.tmp").read_text() == "mine"
    mine = tmp_path / "m"
    mine.mkdir()
    (mine / ".lock").write_text("my lock")  # a lock of the user's is not the store's
    with pytest.raises(SweepError, match="is not a sweep store"):
        run_sweep(tiny_spec(), mine, progress=False)
    assert (mine / ".lock").read_text() == "my lock"


def test_a_store_killed_while_being_cleared_or_without_records_recovers(tmp_path):
    out = tmp_path / "s"
    run_sweep(tiny_spec(), out, chunk_points=2, progress=False)
    shutil.rmtree(out / "chunks_done")  # what clear() removes first
    summary = run_sweep(tiny_spec(), out, chunk_points=2, progress=False)
    assert summary["complete"] and verify_store(out)["intact"]
    shutil.rmtree(out / "chunks_done")
    shutil.rmtree(out / "results.zarr")  # and then: only the identity is left
    assert run_sweep(tiny_spec(), out, chunk_points=2, progress=False)["complete"]
    assert verify_store(out)["verified_chunks"] == 4


def test_a_chunk_of_negative_nans_reads_back_as_written(tmp_path):
    """All-NaN chunks equal zarr's fill value; they are still written, bit for bit."""
    from hybrid_inverter.sweeps.sweep import _chunks
    from hybrid_inverter.sweeps.variables import variables_of

    out = tmp_path / "s"
    run_sweep(tiny_spec(), out, chunk_points=2, stop_after_chunks=0, progress=False)
    store = SweepStore(out)
    ch = _chunks(tiny_spec().shape, (1, 2))[0]
    values = {name: np.full((1, 2), -np.nan) if dtype == "f8" else np.zeros((1, 2), dtype)
              for name, (dtype, *_rest) in variables_of(tiny_spec()).items()}
    with store.lock():
        store.write_chunk(ch.index, ch.region, values)
    assert verify_store(out)["verified_chunks"] == 1


def test_overwrite_of_the_parent_folder_is_refused(tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    (tmp_path / "precious.dat").write_text("x")
    spec = work / "s.toml"
    spec.write_text(SPEC_TOML)
    one_line_error(run("sweep", "s.toml", "--out", "..", "--overwrite", cwd=work),
                   "is the current folder or one of its parents")
    one_line_error(run("sweep", "s.toml", "--out", ".", "--overwrite", cwd=work),
                   "is the current folder or one of its parents")
    assert (tmp_path / "precious.dat").read_text() == "x" and spec.exists()


def test_certify_spec_never_deletes(tmp_path):
    folder, spec = users_folder_and_spec(tmp_path, "data.csv", "1,2")
    one_line_error(run("certify", "--spec", str(spec), "--out", str(folder)),
                   "is not a sweep store (data.csv)")
    assert sorted(p.name for p in folder.iterdir()) == ["data.csv"]


def test_a_store_with_a_users_file_resumes_but_is_never_overwritten(tmp_path):
    out = tmp_path / "s"
    run_sweep(tiny_spec(), out, progress=False)
    (out / "notes.txt").write_text("mine")
    assert run_sweep(tiny_spec(), out, progress=False)["complete"]  # resuming is fine
    with pytest.raises(SweepError, match=r"holds files hybrid-inverter did not write "
                                         r"\(notes.txt\)"):
        run_sweep(tiny_spec(), out, overwrite=True, progress=False)
    assert (out / "notes.txt").read_text() == "mine" and (out / MARKER).exists()


def test_overwrite_removes_only_the_stores_own_entries(tmp_path):
    out = tmp_path / "s"
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC_TOML)
    assert run("sweep", str(spec), "--out", str(out)).returncode == 0
    assert run("plot", str(out)).returncode == 0  # the tool's own figure in the store
    assert (out / "map.png").exists()
    (tmp_path / "s.creating").mkdir()  # a sibling the old code deleted
    (tmp_path / "s.creating" / "x").write_text("x")
    before = SweepStore(out).identity()["store_id"]
    proc = run("sweep", str(spec), "--out", str(out), "--overwrite", "--set", "t_end=0.02")
    assert proc.returncode == 0, proc.stderr
    assert SweepStore(out).identity()["store_id"] != before
    assert not (out / "map.png").exists()
    assert (tmp_path / "s.creating" / "x").read_text() == "x"


def test_simulate_refuses_to_overwrite_a_file_it_did_not_write(tmp_path):
    (tmp_path / "fig3.nc").write_text("an earlier result of mine")
    t0 = time.perf_counter()
    one_line_error(run("simulate", cwd=tmp_path), "--out fig3.nc: exists and was not "
                   "written by hybrid-inverter")
    assert time.perf_counter() - t0 < 60  # refused before the 4 s run, not after it
    assert (tmp_path / "fig3.nc").read_text() == "an earlier result of mine"
    assert not (tmp_path / "fig3.png").exists()


def test_simulate_replaces_its_own_outputs_but_not_edited_ones(tmp_path):
    args = ("simulate", "--set", "t_end=0.01", "--out-dir", str(tmp_path))
    assert run(*args).returncode == 0
    assert run(*args).returncode == 0  # its own files: replaced
    with open(tmp_path / "simulate.png", "ab") as fh:
        fh.write(b"annotated by hand")
    one_line_error(run(*args), "--figure")
    assert (tmp_path / "simulate.png").read_bytes().endswith(b"annotated by hand")


@pytest.mark.parametrize("command, name", [(["fig4", "a"], "fig4a.json"),
                                           (["fig6"], "fig6.nc"),
                                           (["reproduce", "--quick"], "report.md")])
def test_figure_commands_check_their_outputs_before_any_work(tmp_path, command, name):
    (tmp_path / name).write_text("mine")
    one_line_error(run(*command, "--out-dir", str(tmp_path), timeout=120),
                   f"{name}: exists and was not written by hybrid-inverter")
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_reproduce_refuses_a_stores_folder_it_did_not_write(tmp_path):
    (tmp_path / "stores" / "fig5_top").mkdir(parents=True)
    (tmp_path / "stores" / "fig5_top" / "x.txt").write_text("mine")
    one_line_error(run("reproduce", "--quick", "--out-dir", str(tmp_path), timeout=120),
                   "is not a sweep store (x.txt)")


def test_write_file_is_atomic_and_records_what_it_wrote(tmp_path):
    from hybrid_inverter.util import outputs

    target = tmp_path / "a.txt"
    outputs.write_text(target, "one")
    assert outputs.is_owned(target)

    def failing(tmp):
        tmp.write_text("half")
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError):
        outputs.write_file(target, failing)
    assert target.read_text() == "one"  # the earlier file is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == [outputs.MANIFEST, "a.txt"]
    (tmp_path / "b.txt").write_text("theirs")
    with pytest.raises(outputs.OutputError, match="b.txt: exists and was not written"):
        outputs.write_text(tmp_path / "b.txt", "ours")
    assert (tmp_path / "b.txt").read_text() == "theirs"


def test_a_full_disk_is_one_line_and_keeps_earlier_files(tmp_path, monkeypatch):
    from hybrid_inverter import cli
    from hybrid_inverter.sim import io

    def full(ds, path, what="--out"):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(io, "write_trace", full)
    (tmp_path / "keep.txt").write_text("x")
    code = cli.main(["simulate", "--set", "t_end=0.001", "--out-dir", str(tmp_path),
                     "--no-figure"])
    assert code == 1 and (tmp_path / "keep.txt").read_text() == "x"


# -- 3. stores verify themselves ---------------------------------------------------------------

@pytest.fixture(scope="module")
def reference_store(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "s"
    run_sweep(tiny_spec(), out, chunk_points=2, progress=False)
    return out


def _chunk_file(store, name, *index):
    return store / "results.zarr" / name / "c" / "/".join(map(str, index))


@pytest.mark.parametrize("damage", ["metric", "status", "coordinate", "truncated", "record"])
def test_resume_recomputes_damaged_chunks_and_equals_the_undamaged_store(
        tmp_path, reference_store, damage):
    out = tmp_path / "s"
    shutil.copytree(reference_store, out)
    if damage == "metric":
        _chunk_file(out, "tracking_error", 1, 0).unlink()
    elif damage == "status":
        _chunk_file(out, "status", 2, 0).unlink()
    elif damage == "coordinate":
        _chunk_file(out, "V_m", 0).unlink()
    elif damage == "truncated":
        f = _chunk_file(out, "rms_error", 3, 0)
        f.write_bytes(f.read_bytes()[:7])
    else:
        (out / "chunks_done" / "1.json").write_text("{not json")
    report = verify_store(out)
    if damage == "coordinate":
        assert report["coordinates_rewritten"] == ["V_m"] and report["intact"]
    else:
        assert not report["intact"] and len(report["damaged_chunks"]) == 1
        summary = run_sweep(tiny_spec(), out, chunk_points=2, progress=False)
        assert summary["complete"] and len(summary["recomputed_chunks"]) == 1
    assert verify_store(out)["intact"]
    same_store(out, reference_store)


def test_verify_command_reports_damage_with_exit_1(tmp_path, reference_store):
    out = tmp_path / "s"
    shutil.copytree(reference_store, out)
    assert run("sweep", "--verify", str(out)).returncode == 0
    _chunk_file(out, "switchings", 0, 0).unlink()
    proc = run("sweep", "--verify", str(out))
    assert proc.returncode == 1 and "chunk 0: switchings differs" in proc.stdout
    assert "sweep --resume" in proc.stdout
    proc = run("sweep", "--resume", str(out))
    assert proc.returncode == 0, proc.stderr
    same_store(out, reference_store)


def test_plot_of_a_damaged_chunk_is_one_line(tmp_path, reference_store):
    out = tmp_path / "s"
    shutil.copytree(reference_store, out)
    f = _chunk_file(out, "tracking_error", 0, 0)
    f.write_bytes(f.read_bytes()[:5])
    one_line_error(run("plot", str(out)), "sweep --verify")


@pytest.mark.parametrize("meta", ["results.zarr/zarr.json", "results.zarr/rms_error/zarr.json",
                                  MARKER])
def test_corrupt_metadata_is_one_line_naming_the_file(tmp_path, reference_store, meta):
    out = tmp_path / "s"
    shutil.copytree(reference_store, out)
    (out / meta).write_text("{garbage")
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC_TOML)
    proc = run("sweep", str(spec), "--out", str(out))
    one_line_error(proc, meta.split("/")[-1])
    assert "--overwrite" in proc.stderr  # what to do
    assert (out / meta).read_text() == "{garbage"  # nothing touched


def test_a_store_killed_while_being_created_starts_again(tmp_path):
    out = tmp_path / "s"
    out.mkdir()
    from hybrid_inverter.sweeps.store import FORMAT_VERSION

    (out / MARKER).write_text(json.dumps({"format": "hybrid_inverter sweep store",
                                          "format_version": FORMAT_VERSION, "store_id": "x"}))
    assert run_sweep(tiny_spec(), out, progress=False)["complete"]
    assert verify_store(out)["intact"]


def test_a_store_of_the_previous_format_is_refused_with_what_to_do(tmp_path, reference_store):
    """Format 4 (before error_decay_rate) cannot be resumed."""
    from hybrid_inverter.sweeps.store import FORMAT_VERSION

    out = tmp_path / "s"
    shutil.copytree(reference_store, out)
    marker = json.loads((out / MARKER).read_text())
    (out / MARKER).write_text(json.dumps({**marker, "format_version": FORMAT_VERSION - 1}))
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC_TOML)
    proc = run("sweep", str(spec), "--out", str(out))
    one_line_error(proc, f"store format {FORMAT_VERSION - 1}, this version reads format "
                         f"{FORMAT_VERSION}")
    assert "--overwrite" in proc.stderr
    assert run("sweep", str(spec), "--out", str(out), "--overwrite").returncode == 0
    assert verify_store(out)["intact"]


def test_a_second_writer_gets_a_clear_message(tmp_path, reference_store):
    out = tmp_path / "s"
    shutil.copytree(reference_store, out)
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC_TOML)
    with SweepStore(out).lock():
        proc = run("sweep", str(spec), "--out", str(out))
        one_line_error(proc, "is in use by another hybrid-inverter process (pid "
                       f"{os.getpid()}")
    assert run("sweep", str(spec), "--out", str(out)).returncode == 0


def test_two_sweeps_started_together_leave_one_good_store(tmp_path, reference_store):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC_TOML)
    out = tmp_path / "fresh"
    env = dict(os.environ, CI="1")
    cmd = [sys.executable, "-m", "hybrid_inverter", "sweep", str(spec), "--out", str(out),
           "--chunk-points", "2"]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              env=env) for _ in range(2)]
    results = [(p.wait(timeout=600), p.stderr.read()) for p in procs]
    codes = sorted(code for code, _ in results)
    assert codes in ([0, 0], [0, 2]), results
    if codes == [0, 2]:
        assert "is in use by another" in [err for code, err in results if code == 2][0]
    assert verify_store(out)["intact"]
    same_store(out, reference_store)


# -- 4. every input checked before any work ----------------------------------------------------

@pytest.mark.parametrize("text, fragment", [
    ("[axes]\nt_end = [1e-3, 2e-6]\nf_s = [1e6, 1e5]\n",
     "at the grid point t_end = 2e-06, f_s = 100000: t_end = 2e-06 s at f_s = 100000 Hz is "
     "shorter than one sample"),
    ('[axes]\nR = ["100", "2e2"]\n', "axes.R[0] = '100' must be a number"),
    ("[axes]\nR = [true]\n", "axes.R[0] = True must be a number"),
    ("fixed = 5\n[axes]\nR = [1.0]\n", "[fixed] must be a table, got 5"),
    ("axes = 5\n", "[axes] must be a table"),
    ('[fixed]\nR = "50"\n[axes]\nV_m = [1.0]\n', "fixed.R = '50' must be a number"),
    ('[axes]\nR = { start = "1", stop = 2, num = 2 }\n', "axes.R.start = '1' must be a number"),
    ("[sweep]\nname = 5\n[axes]\nR = [1.0]\n", "sweep.name = 5 must be a string"),
    ("[sweep]\ntitle = 'x'\n[axes]\nR = [1.0]\n", "[sweep]: unknown key(s) title"),
    ("[axes]\nR = { values = [1.0], num = 3 }\n", "axes.R: unknown key(s) num"),
    ("[axes]\nR = { start = 1, stop = 2, num = 100000000 }\n", "at most 10,000,000"),
    ("[axes]\nV_m = { start = 1, stop = 2, num = 2000000 }\n"
     "R = { start = 1, stop = 2, num = 2000000 }\nL = { start = 1, stop = 2, num = 2000000 }\n",
     "8,000,000,000,000,000,000 points, more than any store can hold"),
    ('[fixed]\nk_p = 0.01\n[[events]]\nt = 0.5\nV_m = 100\n[axes]\n'
     '"events.0.omega" = [300.0, 3000.0, 6000.0]\n',
     "at the grid point events.0.omega = 6000: events[0] (t = 0.5 s): f_droop = 10000 Hz is "
     "out of range"),
])
def test_bad_specs_are_refused_before_any_store_exists(tmp_path, text, fragment):
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    proc = run("sweep", str(spec), "--out", str(tmp_path / "out"), "--yes", timeout=120)
    one_line_error(proc, fragment)
    assert not (tmp_path / "out").exists()


def test_scenario_tables_are_strict(tmp_path):
    from hybrid_inverter.sim.scenario import ScenarioError, parse_scenario

    for data, fragment in [({"scenario": {"title": "x"}}, "[scenario]: unknown key(s) title"),
                           ({"scenario": {"name": 3}}, "scenario.name = 3 must be a string"),
                           ({"fixed": 5}, "[fixed] must be a table"),
                           ({"fixed": {"R": "50"}}, "R = '50' must be a number"),
                           ({"events": [{"t": 1.0, "R": True, "controller": "fixed"}]},
                            "R = True must be a number")]:
        with pytest.raises(ScenarioError) as info:
            parse_scenario(data)
        assert fragment in str(info.value)


def test_spec_paths_that_are_not_regular_files_are_refused(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for path, fragment in [(str(fifo), "is not a regular file"), ("/dev/zero",
                           "is not a regular file"), (str(tmp_path), "is a folder"),
                           (str(tmp_path / "nope.toml"), "no such spec file")]:
        one_line_error(run("sweep", path, "--out", str(tmp_path / "o"), timeout=60), fragment)
        one_line_error(run("simulate", "--scenario", path, "--out-dir", str(tmp_path / "o"),
                           timeout=60), fragment.replace("spec", "scenario"))


def test_text_from_files_is_sanitized_before_it_reaches_the_terminal(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('[sweep]\nname = "\\u001b[2Jevil"\n[fixed]\nt_end = 0.001\n'
                    '[axes]\nR = [50.0]\n')
    proc = run("sweep", str(spec), "--out", str(tmp_path / "o"))
    assert proc.returncode == 0 and "\x1b" not in proc.stdout + proc.stderr
    assert "\\x1b[2Jevil" in proc.stdout
    spec.write_text('[axes]\n"R\\u001b[31m" = [1.0]\n')
    proc = run("sweep", str(spec), "--out", str(tmp_path / "p"))
    assert "\x1b" not in proc.stderr and "R\\x1b[31m" in proc.stderr


def test_step_counts_never_overflow():
    with pytest.raises(ParameterError, match="more than 2\\^53"):
        Params.create(t_end=1e13)
    spec = parse_spec({"axes": {"V_m": {"start": 1, "stop": 2, "num": 1000},
                                "R": {"start": 1, "stop": 2, "num": 1000}},
                       "fixed": {"t_end": 1e9}})
    assert spec.n_points == 10**6 and spec.system_steps == 10**6 * 10**15
    assert isinstance(spec.n_points, int)


def test_runs_far_beyond_the_usual_ask_for_yes(tmp_path):
    proc = run("simulate", "--set", "t_end=1e5", "--out-dir", str(tmp_path))
    one_line_error(proc, "pass --yes to run it anyway")
    assert "100,000,000,000 system-steps" in proc.stderr
    one_line_error(run("simulate", "--set", "t_end=1e13", "--out-dir", str(tmp_path)),
                   "t_end * f_s must be at most 2^53")
    spec = tmp_path / "s.toml"
    spec.write_text("[fixed]\nt_end = 100\n[axes]\nV_m = { start = 1, stop = 2, num = 200 }\n"
                    "R = { start = 1, stop = 2, num = 200 }\n")
    one_line_error(run("sweep", str(spec), "--out", str(tmp_path / "o")), "an estimated")
    assert list(tmp_path.iterdir()) == [spec]


def test_unwritable_output_locations_are_refused_before_the_run(tmp_path):
    t0 = time.perf_counter()
    one_line_error(run("simulate", "--out-dir", "/proc/hybrid_inverter_test"),
                   "--out-dir /proc/hybrid_inverter_test: cannot write in /proc")
    assert time.perf_counter() - t0 < 60
    one_line_error(run("sweep", "quick", "--out", "/proc/hybrid_inverter_test/s"),
                   "--out /proc/hybrid_inverter_test/s: cannot write in /proc")
    (tmp_path / "afile").write_text("x")
    one_line_error(run("simulate", "--out-dir", str(tmp_path / "afile")), "is not a folder")
    one_line_error(run("reproduce", "--out-dir", str(tmp_path / "afile")), "is not a folder")


def test_plot_of_a_store_with_nothing_computed_is_an_error(tmp_path):
    out = tmp_path / "s"
    run_sweep(tiny_spec(), out, stop_after_chunks=0, progress=False)
    one_line_error(run("plot", str(out)), "no grid point is computed yet")
    assert not (out / "map.png").exists()


# -- 5. strict JSON ----------------------------------------------------------------------------

def test_json_has_null_for_non_finite_numbers(tmp_path):
    from hybrid_inverter.util import jsonio

    text = jsonio.dumps({"a": float("nan"), "b": [np.inf, -np.inf, np.float64(1.5)],
                         "c": np.array([np.nan, 2.0]), "d": np.int64(3), "e": np.bool_(True)})
    assert strict_json(text) == {"a": None, "b": [None, None, 1.5], "c": [None, 2.0],
                                 "d": 3, "e": True}
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC_TOML)
    proc = run("sweep", str(spec), "--out", str(tmp_path / "o"), "--json")
    assert proc.returncode == 0
    summary = strict_json(proc.stdout)
    assert None in summary["agreement"]["boundaries"]["V_m"]["empirical"]  # NaN on main
    ds = open_sweep(tmp_path / "o")
    strict_json(ds.attrs["agreement"])
    strict_json(ds.attrs["spec"])
    for meta in (tmp_path / "o").rglob("*.json"):  # zarr metadata, marker, records
        strict_json(meta.read_text())


# -- 6. the Python API checks what the CLI checks ----------------------------------------------

def test_api_arguments_are_checked_with_a_named_error(tmp_path):
    p = Params.create(t_end=0.001)
    for kwargs, name in [({"save_every": 0}, "save_every"), ({"save_every": True}, "save_every"),
                         ({"block_steps": 0}, "block_steps"), ({"block_steps": 2.5},
                                                                "block_steps")]:
        with pytest.raises(ArgumentError, match=name):
            simulate(p, **kwargs)
    with pytest.raises(ArgumentError, match="params must be a Params record"):
        simulate({"R": 50.0})
    with pytest.raises(ParameterError, match="R is an empty array"):
        Params.create(R=[])
    with pytest.raises(ParameterError, match=r"V_m has shape \(3,\) and R has shape \(2,\)"):
        Params.create(R=[10.0, 20.0], V_m=[1.0, 2.0, 3.0])
    with pytest.raises(ParameterError, match="not a number"):
        Params.create(R="50")
    for kwargs, name in [({"chunk_points": 0}, "chunk_points"), ({"workers": 0}, "workers"),
                         ({"executor": "threads"}, "executor"),
                         ({"block_steps": -1}, "block_steps")]:
        with pytest.raises(ArgumentError, match=name):
            run_sweep(tiny_spec(), tmp_path / "o", **kwargs)
    assert not (tmp_path / "o").exists()
    from hybrid_inverter.sim.scenario import run_scenario

    with pytest.raises(ArgumentError, match="scn must be a Scenario"):
        run_scenario({"R": 1.0})


# -- 7. ngspice netlists that represent the run ------------------------------------------------

def test_spice_netlist_follows_the_sampling_period_or_refuses():
    from hybrid_inverter.reports import spice

    def lines(f_s):
        text = spice.netlist(Params.create(f_s=f_s, t_end=1e-3), t_end=1e-3)
        clk = next(ln for ln in text.splitlines() if ln.startswith("Vclk"))
        tran = next(ln for ln in text.splitlines() if ln.startswith(".tran"))
        return [float(x) for x in clk.split("(")[1].rstrip(")").split()], \
            [float(x) for x in tran.split()[1:5]]

    for f_s in (1e4, 1e6, 1e7, 1e8):
        dt = 1 / f_s
        (_, _, _, rise, fall, width, period), (tstep, _, _, tmax) = lines(f_s)
        assert period == pytest.approx(dt) and width > 0 and rise == fall == pytest.approx(dt / 1e3)
        assert tmax <= dt / 20 and tstep == pytest.approx(dt)
    with pytest.raises(ParameterError, match="f_s = 1e[+]09 is out of range"):
        Params.create(f_s=1e9)  # faster than any half-bridge (the netlist's limit too)
    with pytest.raises(spice.SpiceError, match="coarser than the sampling period"):
        spice.validate(Params.create(), t_end=1e-3, max_step=1e-6)
    proc = run("validate", "--spice", "--set", "f_s=1e9", "--t-end", "0.001")
    one_line_error(proc, "f_s = 1e+09 is out of range")
