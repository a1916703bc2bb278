"""`catfree3d soup`: fine-tunes' weights averaged into one checkpoint that exports like a trained one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from catfree3d.export.contract import contract_record
from catfree3d.models_spec import DepthMapRule
from conftest import TINY

RULE = DepthMapRule(percentile=25)


def _checkpoint(path: Path, seed: int, ranges: dict[str, list[float]], rule: DepthMapRule = RULE,
                legacy_contract: bool = False, legacy_config: bool = False, **config: int) -> Path:
    """A tiny random-weight checkpoint (weights drawn from ``seed``, the trained ones moved off their init so
    that no two are alike, as after training) whose contract records ``rule`` (written without the region field,
    as before it, when ``legacy_contract``; its model config without the later ``surface_adapter`` option when
    ``legacy_config``)."""
    from catfree3d.export.model import CatFree3D, ModelConfig

    torch.manual_seed(seed)
    model = CatFree3D(ModelConfig(**{**TINY, **config}))
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.startswith(("prompt_encoder.", "denoiser.")):
                p.add_(0.01 * torch.randn(p.shape))
    contract = contract_record(rule)
    if legacy_contract:
        del contract["depth_map_region"]
    saved_config = model.config.to_dict()
    if legacy_config:
        del saved_config["surface_adapter"]
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"model": model.state_dict(), "config": saved_config,
                "alphas_cumprod": model.alphas_cumprod.tolist(), "step": 10 + seed, "train_config": {"seed": seed},
                "metrics": {"val_iou": 50.0}, "contract": contract, "training_ranges": ranges,
                "optimizer": {}, "scheduler": {}}, path)
    return path


@pytest.fixture
def ingredients(tmp_path: Path) -> list[Path]:
    """Three fine-tunes of one architecture and depth-map rule (one with a contract from before the region
    field, one with a model config from before the surface adapter), trained on data of different ranges."""
    return [_checkpoint(tmp_path / "a" / "last.pt", 1, {"depth_m": [0.5, 60.0], "box_px": [4.0, 300.0], "dims_m": [0.05, 12.0]}),
            _checkpoint(tmp_path / "b" / "last.pt", 2, {"depth_m": [0.4, 50.0], "box_px": [5.0, 320.0], "dims_m": [0.02, 11.0]},
                        legacy_contract=True),
            _checkpoint(tmp_path / "c" / "last.pt", 3, {"depth_m": [0.6, 75.0], "box_px": [3.0, 280.0], "dims_m": [0.04, 12.5]},
                        legacy_config=True)]


def test_the_soup_is_the_mean_of_the_weights_and_exports_as_a_bundle(ingredients: list[Path], tmp_path: Path,
                                                                     cli) -> None:
    from catfree3d import Detector3D

    soup = tmp_path / "soup.pt"
    code, stdout, stderr = cli("soup", *ingredients, "--out", soup)
    assert code == 0, stderr
    report = json.loads(stdout)
    assert [i["file"] for i in report["ingredients"]] == ["a/last.pt", "b/last.pt", "c/last.pt"]
    saved = torch.load(soup, weights_only=False)
    weights = [torch.load(p, weights_only=False)["model"] for p in ingredients]
    for name, tensor in saved["model"].items():
        if tensor.is_floating_point():
            mean = (weights[0][name].double() + weights[1][name].double() + weights[2][name].double()) / 3
            assert torch.allclose(tensor.double(), mean, atol=1e-6), name
    assert saved["training_ranges"] == {"box_px": [3.0, 320.0], "depth_m": [0.4, 75.0], "dims_m": [0.02, 12.5]}
    assert saved["contract"]["depth_map_percentile"] == 25 and saved["contract"]["depth_map_region"] == 0.5
    assert "optimizer" not in saved and saved["step"] is None

    code, _, stderr = cli("export", "--ckpt", soup, "--out", tmp_path / "bundle")
    assert code == 0, stderr
    manifest = json.loads((tmp_path / "bundle" / "manifest.json").read_text())
    assert [i["sha256"] for i in manifest["training"]["soup"]] == [i["sha256"] for i in report["ingredients"]]
    spec = json.loads((tmp_path / "bundle" / "spec.json").read_text())
    assert spec["training_ranges"]["depth_m"] == [0.4, 75.0]
    rgb = np.full((96, 128, 3), 120, np.uint8)
    K = [[110.0, 0.0, 64.0], [0.0, 110.0, 48.0], [0.0, 0.0, 1.0]]
    result = Detector3D(tmp_path / "bundle").predict(rgb, [[20.0, 20.0, 80.0, 70.0]], depth=3.0, K=K)
    assert result.centers.shape == (1, 3) and np.isfinite(result.centers).all()


@pytest.mark.parametrize("odd, message", [
    ({"rule": DepthMapRule(percentile=25, region=1.0)}, "contract"),
    ({"d_model": 48}, "model config"),
])
def test_ingredients_of_another_rule_or_architecture_are_refused(ingredients: list[Path], tmp_path: Path, cli,
                                                                 odd: dict, message: str) -> None:
    other = _checkpoint(tmp_path / "odd" / "last.pt", 4, {"depth_m": [0.5, 60.0]}, **odd)
    code, stdout, stderr = cli("soup", ingredients[0], other, "--out", tmp_path / "soup.pt")
    assert (code, stdout) == (2, "") and len(stderr.strip().splitlines()) == 1
    assert "odd/last.pt" in stderr and message in stderr
    assert not (tmp_path / "soup.pt").exists()


def test_no_file_is_replaced_and_one_checkpoint_is_no_soup(ingredients: list[Path], tmp_path: Path, cli) -> None:
    before = ingredients[1].read_bytes()
    code, _, stderr = cli("soup", *ingredients, "--out", ingredients[1])
    assert code == 2 and "exists" in stderr and ingredients[1].read_bytes() == before
    code, _, stderr = cli("soup", ingredients[0], "--out", tmp_path / "soup.pt")
    assert code == 2 and "two or more" in stderr
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    code, _, stderr = cli("soup", ingredients[0], tmp_path / "junk.pt", "--out", tmp_path / "soup.pt")
    assert code == 2 and "junk.pt: not a catfree3d checkpoint" in stderr
    assert not (tmp_path / "soup.pt").exists()


def test_a_soup_is_not_a_run_to_resume(ingredients: list[Path], tmp_path: Path) -> None:
    from catfree3d.errors import InputError
    from catfree3d.export.config import TrainConfig
    from catfree3d.export.soup import write_soup
    from catfree3d.export.train import train

    write_soup(ingredients, tmp_path / "run" / "last.pt")
    config = TrainConfig(data=str(tmp_path / "absent.json"), out=str(tmp_path / "run"), steps=1)
    with pytest.raises(InputError, match="weight average .* init_from"):
        train(config, resume=True)


def test_a_bundle_joins_a_soup_as_the_checkpoint_it_was_exported_from(ingredients: list[Path], tmp_path: Path,
                                                                      cli) -> None:
    """A shipped bundle comes without its checkpoint: the soup reads its trained weights from its graphs."""
    from catfree3d.runtime.bundle import sha256_file

    code, _, stderr = cli("export", "--ckpt", ingredients[0], "--out", tmp_path / "shipped")
    assert code == 0, stderr
    from_files, from_bundle = tmp_path / "files.pt", tmp_path / "bundle.pt"
    assert cli("soup", ingredients[0], ingredients[1], "--out", from_files)[0] == 0
    code, stdout, stderr = cli("soup", tmp_path / "shipped", ingredients[1], "--out", from_bundle)
    assert code == 0, stderr
    first = json.loads(stdout)["ingredients"][0]
    assert first["sha256"] == sha256_file(ingredients[0]) and first["step"] == 11
    want, got = (torch.load(p, weights_only=False) for p in (from_files, from_bundle))
    assert got["contract"] == want["contract"] and got["training_ranges"] == want["training_ranges"]
    trained = [k for k in want["model"] if k.startswith(("prompt_encoder.", "denoiser."))]
    assert trained and all(torch.equal(got["model"][k], want["model"][k]) for k in trained)
