"""`catfree3d fit-confidence`: a bundle's confidence fitted anew on held-out data, graphs untouched, nothing lost
when the fit cannot be made."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from catfree3d.runtime.bundle import Bundle, default_bundle_path


def _cli(*args: str | Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-c", "from catfree3d.cli import main; main()", *map(str, args)],
                          check=False, capture_output=True, text=True, env=env, timeout=300)


@pytest.fixture(scope="module")
def held_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small rendered val split with 3D ground truth (catfree3d.synth)."""
    from catfree3d.synth.writer import generate

    path, _ = generate(tmp_path_factory.mktemp("val") / "val", 32, seed=11, size=160, split="val")
    return Path(path)


@pytest.fixture
def bundle_copy(tmp_path: Path) -> Path:
    """A private copy of the shipped bundle."""
    return Path(shutil.copytree(default_bundle_path(), tmp_path / "bundle"))


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_fit_writes_a_verified_bundle_with_the_new_confidence_and_the_same_graphs(bundle_copy, held_out, tmp_path):
    before = _files(bundle_copy)
    out = tmp_path / "refit"
    result = _cli("fit-confidence", bundle_copy, "--data", held_out, "--out", out)
    assert result.returncode == 0, result.stderr
    fitted = json.loads(result.stdout)
    assert fitted["fit_objects"] >= 50 and fitted["mu_weight"] > 0
    assert fitted["box_height_weight"] >= 0 and fitted["spread_weight"] >= 0
    assert _files(bundle_copy) == before  # the source bundle is untouched
    bundle = Bundle.load(out)  # every hash checks out
    assert bundle.spec.confidence is not None and bundle.spec.confidence.fit_objects == fitted["fit_objects"]
    refine = bundle.spec.sampling.refine  # the refinement's ratio, fitted on the same predictions
    assert refine is not None and all(0.5 < r < 1.2 for r in refine.tight_over_projected)
    assert refine.tight_over_projected != Bundle.load(bundle_copy).spec.sampling.refine.tight_over_projected
    assert bundle.manifest["confidence_fit"]["images"] == 200
    after = _files(out)
    assert {k: v for k, v in after.items() if k.endswith(".onnx")} == {k: v for k, v in before.items()
                                                                      if k.endswith(".onnx")}
    assert after["spec.json"] != before["spec.json"]
    # in place, on fewer images: the folder is replaced by the verified refit, graphs still the same
    result = _cli("fit-confidence", out, "--data", held_out, "--out", out, "--images", "24")
    assert result.returncode == 0, result.stderr
    again = Bundle.load(out)
    assert again.manifest["confidence_fit"]["images"] == 24
    assert again.spec.confidence is not None and again.spec.confidence.fit_objects == json.loads(result.stdout)[
        "fit_objects"] < fitted["fit_objects"]
    assert {k: v for k, v in _files(out).items() if k.endswith(".onnx")} == {
        k: v for k, v in before.items() if k.endswith(".onnx")}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle", "refit"]


def test_a_fit_that_cannot_be_made_leaves_the_bundle_as_it_was(bundle_copy, held_out, tmp_path):
    before = _files(bundle_copy)
    result = _cli("fit-confidence", bundle_copy, "--data", held_out, "--out", bundle_copy, "--images", "2")
    assert result.returncode == 2
    assert result.stderr.strip().startswith("error: confidence fit: ") and "at least 50 needed" in result.stderr
    assert _files(bundle_copy) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]  # no staging folder left behind


def test_bad_input_is_one_line_and_exit_2(bundle_copy, held_out, tmp_path):
    result = _cli("fit-confidence", bundle_copy, "--data", tmp_path / "val.json", "--out", bundle_copy)
    assert result.returncode == 2
    assert result.stderr.strip() == f"error: {tmp_path / 'val.json'}: confidence data not found"
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    result = _cli("fit-confidence", bundle_copy, "--data", held_out, "--out", mine)
    assert result.returncode == 2 and "is not this bundle or an empty folder; refusing to replace it" in result.stderr
    assert (mine / "notes.txt").read_text() == "keep"
    result = _cli("fit-confidence", mine, "--data", held_out, "--out", mine)
    assert result.returncode == 2 and result.stderr.strip() == f"error: manifest.json: missing in {mine}"


def test_the_refit_needs_no_torch(bundle_copy, held_out):
    """As after a plain `pip install catfree3d` (no train extra): torch and onnx cannot be imported."""
    code = ("import sys; sys.modules.update(dict.fromkeys(['torch', 'onnx'])); "
            f"sys.argv = ['catfree3d', 'fit-confidence', {str(bundle_copy)!r}, '--data', {str(held_out)!r}, "
            f"'--out', {str(bundle_copy)!r}]; from catfree3d.cli import main; main()")
    done = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["fit_objects"] == Bundle.load(bundle_copy).spec.confidence.fit_objects
