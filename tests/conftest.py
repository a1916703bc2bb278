"""Shared test fixtures."""

import sys
from collections.abc import Callable
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: The workspace's shared folder sits beside the checkout (absent on some machines: tests using it skip).
SHARED = REPO.parent / "shared"


@pytest.fixture
def real_mini() -> Path:
    """Path of the real-mini Omni3D JSON (KITTI + SUN RGB-D frames); skips when the shared folder is absent."""
    path = SHARED / "data" / "real-mini" / "real_mini.json"
    if not path.exists():
        pytest.skip("shared/data/real-mini is not available")
    return path


def run_cli(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str, str]:
    """Run ``catfree3d *args`` in-process: (exit code, stdout, stderr)."""
    from catfree3d.cli import main

    monkeypatch.setattr(sys, "argv", ["catfree3d", *map(str, args)])
    monkeypatch.delenv("CATFREE3D_DEBUG", raising=False)
    with pytest.raises(SystemExit) as exc:
        main()
    captured = capsys.readouterr()
    return int(exc.value.code or 0), captured.out, captured.err


@pytest.fixture
def cli(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> Callable[..., tuple[int, str, str]]:
    """``cli(*args)`` runs ``catfree3d *args`` in-process and gives (exit code, stdout, stderr)."""
    return lambda *args: run_cli(monkeypatch, capsys, *args)


#: A small network: the real backbone (frozen ImageNet Lite0), a narrow head.
TINY = {"d_model": 32, "attn_dim": 16, "attn_heads": 2, "stages": 2, "roi_channels": 8, "fourier_bands": 2}


def build_tiny_bundle(tmp_path_factory: pytest.TempPathFactory,
                      extra_fields: tuple[str, ...] = ()) -> tuple[Path, Path]:
    """(bundle folder, checkpoint file) of a tiny random-weight model, exported with ``catfree3d export``'s function
    once per test session into the session's temp folder (skips without torch); ``extra_fields`` are prompt
    fields appended to the template's (a bundle trained with optional fields)."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    from catfree3d.export.model import CatFree3D, ModelConfig
    from catfree3d.export.onnx_export import export_checkpoint

    root = tmp_path_factory.getbasetemp() / "_".join(("tiny_catfree3d", *extra_fields))
    bundle, ckpt = root / "bundle", root / "last.pt"
    if not (bundle / "manifest.json").is_file():
        root.mkdir(exist_ok=True)
        torch.manual_seed(0)
        config = ModelConfig(**TINY)
        model = CatFree3D(ModelConfig(**TINY, prompt_fields=[*config.prompt_fields, *extra_fields]))
        with torch.no_grad():  # random confidences spread over a useful range
            model.denoiser.mu_head[-1].bias.fill_(1.0)
        torch.save({"model": model.state_dict(), "config": model.config.to_dict(),
                    "alphas_cumprod": model.alphas_cumprod.tolist(), "step": 7,
                    "train_config": {"data": str(root / "train.json"), "steps": 7},
                    "metrics": {"val_iou3d": 0.25},
                    "training_ranges": {"depth_m": [0.5, 60.0], "box_px": [8.0, 300.0], "dims_m": [0.05, 12.0]}},
                   ckpt)
        export_checkpoint(ckpt, bundle)
    return bundle, ckpt


@pytest.fixture(scope="session")
def tiny_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny random-weight bundle's folder (see :func:`build_tiny_bundle`)."""
    return build_tiny_bundle(tmp_path_factory)[0]
