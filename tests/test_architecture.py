"""The architecture as a tool checks it: the import contract of pyproject.toml (import-linter)
is kept, it breaks when a part imports a part above it or a feature, and the project's own
modules import each other at module level (deferred imports are for heavy packages only)."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "hybrid_inverter"
#: The project's modules that import JAX at module level: imported where first used, like
#: JAX itself (a refused input and ``--help`` never wait for it).
HEAVY = {"hybrid_inverter.model.closed_form", "hybrid_inverter.sim.engines.xla",
         "hybrid_inverter.sim.engines.pallas_gpu"}

pytest.importorskip("importlinter", reason="import-linter is in the test extra")


def _lint(cwd: Path, package_parent: Path) -> subprocess.CompletedProcess:
    lint = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    assert lint, "lint-imports is installed with the test extra"
    env = {"PYTHONPATH": str(package_parent), "PATH": str(Path(sys.executable).parent)}
    return subprocess.run([lint, "--config", str(cwd / "pyproject.toml"), "--no-cache"],
                          cwd=cwd, capture_output=True, text=True, env=env, timeout=300)


def test_the_import_contract_is_kept():
    r = _lint(ROOT, ROOT)
    assert r.returncode == 0, r.stdout[-3000:]
    assert "0 broken" in r.stdout


@pytest.mark.parametrize("module, line, contract", [
    ("sim/engines/numba_cpu.py", "from ...layers import droop", "engines know no feature"),
    ("core/step.py", "from ..layers import noise", "know no feature"),
    ("model/theory.py", "from ..sim import program", "Parts import only"),
    ("analysis/spectrum.py", "from ..sweeps import store", "Parts import only"),
    ("util/text.py", "from ..cli import main", "Parts import only"),
    ("sweeps/spec.py", "from . import sweep", "No import cycle"),
])
def test_the_contract_breaks_on_an_import_against_it(tmp_path, module, line, contract):
    shutil.copytree(PACKAGE, tmp_path / "hybrid_inverter",
                    ignore=shutil.ignore_patterns("__pycache__", "data"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    path = tmp_path / "hybrid_inverter" / module
    text = path.read_text()
    path.write_text(text.replace("from __future__ import annotations\n",
                                 f"from __future__ import annotations\n\n{line}\n", 1))
    r = _lint(tmp_path, tmp_path)
    assert r.returncode != 0
    broken = [s for s in r.stdout.splitlines() if s.endswith("BROKEN")]
    assert any(contract in s for s in broken), r.stdout[-3000:]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _absolute(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    base = module.split(".") if is_package else module.split(".")[:-1]
    if node.level:
        base = base[:len(base) - node.level + 1]
        return ".".join(base + ([node.module] if node.module else []))
    return node.module or ""


def test_the_projects_modules_import_each_other_at_module_level():
    deferred = []
    for path in sorted(PACKAGE.rglob("*.py")):
        module = _module_name(path)
        tree = ast.parse(path.read_text())
        for fn in ast.walk(tree):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.ImportFrom):
                    target = _absolute(module, path.name == "__init__.py", node)
                    names = {target} | {f"{target}.{a.name}" for a in node.names}
                elif isinstance(node, ast.Import):
                    names = {a.name for a in node.names}
                else:
                    continue
                ours = {n for n in names if n.split(".")[0] == "hybrid_inverter"}
                if ours and not ours & HEAVY:
                    deferred.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not deferred, "imports of the project's modules inside functions: " + \
        ", ".join(deferred)


def test_the_old_module_paths_import_as_aliases_of_the_new_ones():
    import importlib
    import warnings

    from hybrid_inverter._aliases import OLD_PATHS

    for old, new in OLD_PATHS.items():
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            module = importlib.import_module(f"hybrid_inverter.{old}")
        assert module is importlib.import_module(f"hybrid_inverter.{new}"), old
        if seen:  # the first import of this path in the process warns, naming the new one
            assert f"hybrid_inverter.{new}" in str(seen[0].message)
    # a submodule of an old package is the new package's, never a second copy
    from hybrid_inverter.engines import numba_cpu

    from hybrid_inverter.sim.engines import numba_cpu as new_numba_cpu

    assert numba_cpu is new_numba_cpu
    # the package's functions keep their names; an unknown path is still unknown
    import hybrid_inverter

    assert callable(hybrid_inverter.simulate) and callable(hybrid_inverter.spectrum)
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("hybrid_inverter.no_such_module")


def test_nothing_of_the_project_imports_an_old_path():
    """The aliases are for users' scripts: the package, its tests, benchmarks and examples
    import the new paths (this test file's alias check aside)."""
    from hybrid_inverter._aliases import OLD_PATHS

    root = Path(__file__).resolve().parent.parent
    found = []
    for folder in ("hybrid_inverter", "tests", "benchmarks", "examples", ".ci"):
        for path in (root / folder).rglob("*.py"):
            if path.name == "test_architecture.py":
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                         [f"{node.module}.{a.name}" for a in node.names]
                         + [node.module or ""] if isinstance(node, ast.ImportFrom)
                         and node.level == 0 else [])
                for name in names:
                    parts = name.split(".")
                    if len(parts) > 1 and parts[0] == "hybrid_inverter" and parts[1] in OLD_PATHS:
                        found.append(f"{path.relative_to(root)}:{node.lineno} {name}")
    assert not found, found
