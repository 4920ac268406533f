"""The console script's launcher: --help and --version without importing the package, the
same text as the command line's own, and never an answer kept for other sources."""

import os
import shutil
import subprocess
import sys

import pytest

import hybrid_inverter_launch as launch

FORMS = [[], ["--version"], ["simulate", "--help"], ["bogus", "--help"]]


def cli(argv, cache, *flags):
    env = dict(os.environ, HYBRID_INVERTER_CACHE_DIR=str(cache), COLUMNS="100")
    code = ("import sys, hybrid_inverter_launch as l\n"
            f"rc = l.main({argv!r})\n"
            "print('numpy imported' if 'numpy' in sys.modules else 'numpy not imported',"
            " file=sys.stderr)\n"
            "sys.exit(rc)\n")
    return subprocess.run([sys.executable, *flags, "-c", code], env=env, capture_output=True,
                          text=True, timeout=300)


def live(argv):
    env = dict(os.environ, COLUMNS="100")
    return subprocess.run([sys.executable, "-m", "hybrid_inverter", *argv], env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("argv", FORMS)
def test_the_help_is_the_command_lines_own_and_the_second_call_imports_nothing(tmp_path, argv):
    first, second, real = cli(argv, tmp_path), cli(argv, tmp_path), live(argv)
    for proc in (first, second):
        assert proc.returncode == real.returncode
        assert proc.stdout == real.stdout
        assert proc.stderr.rsplit("numpy", 1)[0] == real.stderr  # then the import note
    assert "numpy imported" in first.stderr  # the first asked the real parser
    assert "numpy not imported" in second.stderr  # the second did not import it
    assert len(list((tmp_path / "help").iterdir())) == 1


def test_anything_else_runs_the_command_line(tmp_path):
    proc = cli(["simulate", "--set", "R=-1"], tmp_path)
    assert proc.returncode == 2 and "R" in proc.stderr and "numpy imported" in proc.stderr
    assert not (tmp_path / "help").exists()
    assert not launch.asks_help(["simulate", "--set", "R=1", "--help"])
    assert not launch.asks_help(["-q", "--help"]) and not launch.asks_help(["a", "b", "-h"])
    assert all(launch.asks_help(a) for a in ([], ["-h"], ["--help"], ["sweep", "-h"]))


def test_an_edit_of_any_file_of_the_package_misses_the_cache(tmp_path):
    package = tmp_path / "hybrid_inverter"
    shutil.copytree(launch.package_dir(), package,
                    ignore=shutil.ignore_patterns("__pycache__"))
    key = launch.help_key(["--help"], package)
    assert launch.help_key(["--help"], package) == key
    assert launch.help_key(["simulate", "--help"], package) != key
    shipped = package / "data" / "sweeps" / "quick.toml"
    shipped.write_text(shipped.read_text() + "\n")  # a data file, not only the code
    assert launch.help_key(["--help"], package) != key
    (package / "data" / "sweeps" / "quick.toml").unlink()
    assert launch.help_key(["--help"], package) != key


def test_a_damaged_or_foreign_entry_is_not_served(tmp_path):
    key = launch.help_key(["--version"], launch.package_dir())
    (tmp_path / "help").mkdir()
    (tmp_path / "help" / f"{key}.json").write_text("{not json")
    proc = cli(["--version"], tmp_path)
    assert proc.returncode == 0 and proc.stdout.startswith("hybrid-inverter ")
    assert "numpy imported" in proc.stderr  # answered by the command line, then kept
    assert cli(["--version"], tmp_path).stdout == proc.stdout


def test_an_unwritable_cache_still_answers(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("mine")  # the cache's folder cannot be made under a file
    proc = cli(["--help"], blocker)
    assert proc.returncode == 0 and "usage: hybrid-inverter" in proc.stdout
    assert blocker.read_text() == "mine"


def test_no_cache_folder_without_a_home_or_with_a_relative_one(tmp_path, monkeypatch):
    monkeypatch.delenv("HYBRID_INVERTER_CACHE_DIR", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setattr(os.path, "expanduser", lambda path: path)  # no home folder
    assert launch.cache_dir() is None
    monkeypatch.setenv("HYBRID_INVERTER_CACHE_DIR", "relative")
    assert launch.cache_dir() is None
    monkeypatch.setenv("HYBRID_INVERTER_CACHE_DIR", str(tmp_path))
    assert launch.cache_dir() == tmp_path / "help"
