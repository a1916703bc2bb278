"""The package map and the layering: every package folder is in pyproject, and the import-linter contracts hold.

``catfree3d`` is one distribution spread over four top-level folders (``sdk/`` -> ``catfree3d``, ``runtime/`` ->
``catfree3d.runtime``, ``export/`` -> ``catfree3d.export``, ``models_spec/`` -> ``catfree3d.models_spec``; pyproject's
``[tool.setuptools.package-dir]``). import-linter reads a package from one folder, so :func:`package_view` lays the
files out as the package in a temporary folder and ``lint-imports`` runs there with pyproject's contracts.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
#: The folders that hold the package's code.
CODE_FOLDERS = ("sdk", "runtime", "export", "models_spec")


def _setuptools() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]


def package_folders() -> dict[str, Path]:
    """Package name -> its folder (relative to the repository), for every package pyproject lists."""
    config = _setuptools()
    mapping = config["package-dir"]
    out = {}
    for package in config["packages"]:
        parent = max((p for p in mapping if package == p or package.startswith(p + ".")), key=len)
        rest = package[len(parent):].lstrip(".")
        out[package] = Path(mapping[parent], *rest.split(".")) if rest else Path(mapping[parent])
    return out


def package_view(root: Path) -> Path:
    """The package's modules copied to ``root/catfree3d/...`` as Python sees them once installed."""
    for package, folder in package_folders().items():
        target = root.joinpath(*package.split("."))
        target.mkdir(parents=True, exist_ok=True)
        for source in (REPO / folder).glob("*.py"):
            shutil.copyfile(source, target / source.name)
    return root


def test_every_package_folder_is_listed_in_pyproject():
    listed = {folder.as_posix() for folder in package_folders().values()}
    found = {init.parent.relative_to(REPO).as_posix()
             for top in CODE_FOLDERS for init in (REPO / top).rglob("__init__.py")}
    assert found - listed == set(), "package folders missing from pyproject's packages / package-dir"
    assert listed - found == set(), "pyproject lists folders that are not packages"


def test_the_sdk_contract_names_every_sdk_module():
    contracts = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["importlinter"]
    sdk = next(c for c in contracts["contracts"] if "catfree3d.export" in c["forbidden_modules"])
    modules = {f"catfree3d.{p.stem}" for p in (REPO / "sdk").glob("*.py") if p.stem != "__init__"}
    packages = {name for name, folder in package_folders().items() if name.count(".") == 1
                and folder.parts[0] == "sdk"}
    assert modules | packages <= set(sdk["source_modules"])


def test_import_linter_contracts_hold(tmp_path):
    pytest.importorskip("importlinter")
    script = Path(sys.executable).with_name("lint-imports")
    if not script.exists():
        pytest.skip("lint-imports is not installed beside this interpreter")
    view = package_view(tmp_path / "view")
    run = subprocess.run([str(script), "--no-cache", str(REPO / "pyproject.toml")], cwd=tmp_path,
                         env={**os.environ, "PYTHONPATH": str(view)}, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]
    assert "Contracts: 3 kept, 0 broken." in run.stdout
