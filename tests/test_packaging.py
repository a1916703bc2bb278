"""The wheel and sdist built from a clean copy of the tree: the models and metadata are in, nothing else is."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(wheel, sdist) built from the files git tracks or would track (no ignored build output, no .venv)."""
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, capture_output=True,
                            check=True).stdout.decode().split("\0")
    tree = tmp_path_factory.mktemp("clean") / "catfree3d"
    for name in filter(None, listed):
        if (REPO / name).is_file():
            (tree / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, tree / name)
    dist = tree / "dist"
    built = []
    for hook in ("build_wheel", "build_sdist"):  # one process each: setuptools keeps state between them
        code = f"import sys; from setuptools import build_meta as b; print('BUILT', b.{hook}(sys.argv[1]))"
        done = subprocess.run([sys.executable, "-c", code, str(dist)], cwd=tree, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr[-2000:]
        log = done.stdout + done.stderr
        assert "SetuptoolsDeprecationWarning" not in log and "warning: no files found" not in log.lower(), log[-3000:]
        built.append(done.stdout.split("BUILT ")[-1].strip())
    wheel, sdist = built
    return dist / wheel, dist / sdist


def test_wheel_holds_the_models_and_no_junk(built: tuple[Path, Path]) -> None:
    names = zipfile.ZipFile(built[0]).namelist()
    manifest = json.loads((REPO / "sdk" / "models" / "default" / "manifest.json").read_text())
    for file in manifest["files"]:
        assert f"catfree3d/models/default/{file}" in names
    assert "catfree3d/py.typed" in names and "catfree3d/__main__.py" in names
    assert "catfree3d/models_spec/spec.json" in names
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    junk = [n for n in names if "__pycache__" in n or n.endswith((".pyc", ".whl", ".pt")) or n.startswith(
        ("tests/", "examples/", "docs/", ".venv", "build/"))]
    assert junk == []
    assert all(n.startswith(("catfree3d/", "catfree3d-")) for n in names)
    metadata = next(zipfile.ZipFile(built[0]).read(n).decode() for n in names if n.endswith("METADATA"))
    assert "License-Expression: Apache-2.0" in metadata and "Classifier: Typing :: Typed" in metadata
    assert "Provides-Extra: dev" in metadata


def test_sdist_holds_examples_and_tests(built: tuple[Path, Path]) -> None:
    with tarfile.open(built[1]) as tar:
        names = [n.split("/", 1)[1] for n in tar.getnames() if "/" in n]
    for needed in ("LICENSE", "pyproject.toml", "examples/scene.jpg", "examples/boxes.json", "examples/K.json",
                   "tests/conftest.py", "sdk/models/default/manifest.json"):
        assert needed in names
    assert not [n for n in names if n.endswith((".whl", ".pyc")) or "__pycache__" in n]
