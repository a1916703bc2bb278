"""`catfree3d upgrade-bundle`: a spec-format-4 bundle (normalised float input) rewritten as format 5 (uint8 input)."""

from __future__ import annotations

import json
import shutil
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")

from catfree3d.runtime.bundle import MANIFEST_NAME, SPEC_NAME, Bundle, write_manifest


class _FloatInput(torch.nn.Module):
    """The backbone graph of spec format 4: the normalised image (1, 3, H, W) float32 in, the taps out."""

    def __init__(self, backbone: torch.nn.Module) -> None:
        super().__init__()
        self.backbone = backbone

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.backbone(image)


@pytest.fixture(scope="module")
def legacy(tiny_bundle: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny bundle as catfree3d 0.1 wrote it: spec format 4, a backbone graph taking the normalised float
    image (exported from the same frozen backbone, with the same stamps), no ``upgraded`` record."""
    from catfree3d.export.graphs import export_graph
    from catfree3d.export.model import Backbone
    from catfree3d.models_spec import parse_spec

    folder = tmp_path_factory.mktemp("legacy") / "bundle"
    shutil.copytree(tiny_bundle, folder)
    data = json.loads((folder / SPEC_NAME).read_text())
    data["format_version"] = 4
    del data["image"]["normalize"]
    data["graphs"]["backbone"]["inputs"] = [{"name": "image", "dtype": "float32", "shape": [1, 3, "H", "W"]}]
    spec = parse_spec(data, source=SPEC_NAME, trained=True)
    stamps = {p.key: p.value for p in onnx.load(str(folder / "backbone.onnx")).metadata_props}
    proto = export_graph(_FloatInput(Backbone()), spec, spec.graphs["backbone"],
                         OrderedDict(image=torch.zeros(1, 3, 64, 64)), {**stamps, "catfree3d.spec_format_version": "4"})
    onnx.save_model(proto, folder / "backbone.onnx")
    (folder / SPEC_NAME).write_text(spec.to_json())
    write_manifest(folder, json.loads((folder / MANIFEST_NAME).read_text()))
    assert not Bundle.load(folder).spec.uint8_backbone
    return folder


def _predict(cli, bundle: Path, image: Path, boxes: Path) -> str:
    code, stdout, stderr = cli("predict", image, "--boxes", boxes, "--depth", "4", "--bundle", bundle,
                               "--all-proposals")
    assert code == 0, stderr
    return stdout


def test_an_upgraded_bundle_predicts_exactly_what_the_old_one_did(legacy: Path, tmp_path: Path, cli) -> None:
    import cv2

    rng = np.random.default_rng(3)
    image, boxes = tmp_path / "scene.png", tmp_path / "boxes.json"
    cv2.imwrite(str(image), rng.integers(0, 256, (120, 200, 3), dtype=np.uint8))
    boxes.write_text(json.dumps([[10, 20, 90, 100], [120, 30, 190, 110]]))
    before = {p.name: p.read_bytes() for p in legacy.iterdir()}

    out = tmp_path / "upgraded"
    code, stdout, stderr = cli("upgrade-bundle", legacy, "--out", out)
    assert code == 0, stderr
    record = json.loads(stdout)
    assert record["from_spec_format"] == 4 and record["to_spec_format"] == 5 and record["graphs"] == ["backbone.onnx"]

    new = Bundle.load(out)
    assert new.spec.format_version == 5 and new.spec.uint8_backbone
    assert new.manifest["upgraded"] == record and new.manifest["checkpoint"] == Bundle.load(legacy).manifest["checkpoint"]
    assert (out / "prompt_encoder.onnx").read_bytes() == before["prompt_encoder.onnx"]
    assert {p.name: p.read_bytes() for p in legacy.iterdir()} == before  # the source is left as it was
    assert _predict(cli, out, image, boxes) == _predict(cli, legacy, image, boxes)


def test_upgrading_in_place_and_refusals(legacy: Path, tmp_path: Path, cli) -> None:
    folder = tmp_path / "bundle"
    shutil.copytree(legacy, folder)
    code, stdout, _ = cli("doctor", "--bundle", folder)  # a format-4 bundle runs: a warning that names the fix
    line = next(x for x in stdout.splitlines() if " bundle " in x)
    assert code == 0 and line.split()[0] == "warn" and "spec format 4" in line and "upgrade-bundle" in line
    code, _, stderr = cli("upgrade-bundle", folder, "--out", folder)
    assert code == 0, stderr
    assert Bundle.load(folder).spec.uint8_backbone
    code, stdout, _ = cli("doctor", "--bundle", folder)
    line = next(x for x in stdout.splitlines() if " bundle " in x)
    assert code == 0 and line.split()[0] == "ok" and "spec format 5" in line

    code, _, stderr = cli("upgrade-bundle", folder, "--out", tmp_path / "again")
    assert code == 2 and stderr.count("\n") == 1 and "spec format 5" in stderr
    assert not (tmp_path / "again").exists()

    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "notes.txt").write_text("mine")
    code, _, stderr = cli("upgrade-bundle", legacy, "--out", taken)
    assert code == 2 and "refusing to replace it" in stderr
    assert [p.name for p in taken.iterdir()] == ["notes.txt"]


def test_a_fold_that_changes_the_features_writes_nothing(legacy: Path, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    from dataclasses import replace

    from catfree3d.export import bundle_upgrade
    from catfree3d.export.parity import ParityError

    fold = bundle_upgrade.fold_normalisation
    monkeypatch.setattr(bundle_upgrade, "fold_normalisation",
                        lambda proto, image, name: fold(proto, replace(image, normalize_std=127.0), name))
    with pytest.raises(ParityError, match="differ from the old graph's"):
        bundle_upgrade.upgrade_bundle(legacy, tmp_path / "out")
    assert not (tmp_path / "out").exists() and list(tmp_path.iterdir()) == []
