"""Export of a tiny random-weight CatFree3D and parity of the numpy + onnxruntime runtime with the torch sampler.

The bundle is exported once per test session (into pytest's session temp folder, shared with the other test files
through conftest's :func:`build_tiny_bundle`); no trained model is needed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")

from conftest import TINY, build_tiny_bundle


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from catfree3d.export.checkpoint import load_checkpoint
    from catfree3d.runtime.pipeline import Pipeline

    bundle, ckpt = build_tiny_bundle(tmp_path_factory)
    model, _ = load_checkpoint(ckpt)
    return bundle, ckpt, model, Pipeline(bundle)


def test_manifest_records_checkpoint_versions_and_training(exported):
    from catfree3d.runtime.bundle import sha256_file

    bundle, ckpt, _, _ = exported
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert manifest["checkpoint"]["sha256"] == sha256_file(ckpt)
    assert manifest["checkpoint"]["step"] == 7
    assert set(manifest["files"]) == {"backbone.onnx", "prompt_encoder.onnx", "denoise_step.onnx", "spec.json"}
    for name, entry in manifest["files"].items():
        assert entry == {"sha256": sha256_file(bundle / name), "size": (bundle / name).stat().st_size}
    assert manifest["versions"]["opset"] == 18 and manifest["versions"]["torch"] == torch.__version__
    assert manifest["training"]["metrics"] == {"val_iou3d": 0.25}
    # the bundle is shipped: no path of the exporting machine in it
    assert manifest["training"]["train_config"]["data"] == "train.json"
    assert str(bundle.parent) not in (bundle / "manifest.json").read_text()
    assert manifest["export_check"]["pipeline"]["corners_m"] < 1e-3


def test_every_graph_is_stamped_and_dynamic(exported):
    bundle, ckpt, _, pipe = exported
    manifest = json.loads((bundle / "manifest.json").read_text())
    for name, graph in pipe.spec.graphs.items():
        model = onnx.load(str(bundle / graph.file))
        meta = {p.key: p.value for p in model.metadata_props}
        assert meta["catfree3d.checkpoint_sha256"] == manifest["checkpoint"]["sha256"]
        assert meta["catfree3d.graph"] == name
        assert not any(n.op_type == "Pad" for n in model.graph.node)  # TF-SAME pads folded into Conv
    x_t = onnx.load(str(bundle / "denoise_step.onnx")).graph.input[0]
    assert [d.dim_param or d.dim_value for d in x_t.type.tensor_type.shape.dim][2] == len(pipe.spec.box_params.names)
    assert all(d.dim_param for d in x_t.type.tensor_type.shape.dim[:2])


def test_graphs_carry_no_path_of_the_exporting_machine(exported):
    import torch as torch_module

    bundle, _, _, pipe = exported
    here = str(Path(__file__).resolve().parents[1]).encode()
    packages = str(Path(torch_module.__file__).resolve().parents[1]).encode()  # site-packages
    for graph in pipe.spec.graphs.values():
        data = (bundle / graph.file).read_bytes()
        assert here not in data and packages not in data, graph.file


def test_spec_carries_the_trained_values(exported):
    _, _, model, pipe = exported
    spec = pipe.spec
    assert np.array_equal(np.asarray(spec.diffusion.alphas_cumprod), model.alphas_cumprod)
    assert spec.dims["D"] == TINY["d_model"]
    assert spec.box_params.scale == model.config.scale
    assert spec.box_params.log_dims_range == model.config.log_dims_range and spec.box_params.encoding == "relative"
    assert spec.training_ranges is not None and spec.training_ranges.depth_m == (0.5, 60.0)


def _scene(size, n, seed):
    rng = np.random.default_rng(seed)
    W, H = size
    image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    xy = rng.uniform(0, 0.6, (n, 2)) * (W, H)
    boxes = np.concatenate([xy, xy + rng.uniform(0.1, 0.4, (n, 2)) * (W, H)], axis=1)
    K = np.array([[1.3 * W, 0, W / 2 + 4], [0, 1.3 * W, H / 2 - 5], [0, 0, 1.0]])
    return image, boxes, rng.uniform(1.0, 12.0, n), K


@pytest.mark.parametrize(("size", "n", "samples", "steps", "eta"), [
    ((160, 120), 1, 10, 1, 0.0),    # one object
    ((120, 200), 4, 1, 1, 0.0),     # one proposal, portrait image
    ((200, 90), 3, 37, 1, 0.0),     # 37 proposals
    ((160, 120), 2, 10, 3, 0.0),    # three DDIM steps
    ((160, 120), 2, 10, 3, 0.8),    # stochastic DDIM
])
def test_runtime_matches_torch_sampler_on_the_same_noise(exported, size, n, samples, steps, eta):
    from catfree3d.export.torch_engine import torch_sampler

    _, _, model, pipe = exported
    spec = pipe.spec
    image, boxes, depths, K = _scene(size, n, seed=n * 10 + steps)
    got = pipe.predict(image, boxes, depths, K, samples=samples, steps=steps, seed=5, eta=eta, return_proposals=True)
    ref = torch_sampler(model, spec).predict(image, boxes, depths, K, samples=samples, steps=steps, seed=5,
                                                     eta=eta, return_proposals=True)
    assert np.max(np.abs(got.corners - ref.corners)) <= spec.parity.corners_m
    assert np.max(np.abs(got.confidence - ref.confidence)) <= spec.parity.confidence_abs
    views = 2 if spec.sampling.mirror else 1  # the mirrored view's proposals follow the original ones
    assert got.proposals["corners"].shape == (n, views * samples, 8, 3)
    assert np.max(np.abs(got.proposals["corners"] - ref.proposals["corners"])) <= spec.parity.corners_m
    assert np.max(np.abs(got.proposals["confidence"] - ref.proposals["confidence"])) <= spec.parity.confidence_abs


def test_check_fails_loudly_on_a_model_that_differs_from_its_graphs(exported):
    from catfree3d.export.checkpoint import load_checkpoint
    from catfree3d.export.parity import ParityError, check_graphs

    bundle, ckpt, _, pipe = exported
    changed, _ = load_checkpoint(ckpt)
    with torch.no_grad():
        changed.denoiser.stages[-1].out.bias.add_(0.01)
    with pytest.raises(ParityError, match=r"denoise_step\.x0 at .*differs from torch by up to"):
        check_graphs(changed, bundle, pipe.spec)


def test_the_int8_variant_takes_the_uint8_image_and_predicts_like_fp32(exported, tmp_path):
    """`catfree3d export --int8` calibrates and checks the static-QDQ backbone on the uint8 input the graph
    normalises itself, and the int8 pipeline's boxes stay near fp32's. (A subprocess, as a user runs it:
    onnxruntime's quantizer makes sessions with threads of their own, which a process that already runs the shared
    pool refuses.)"""
    from catfree3d.runtime.bundle import Bundle
    from catfree3d.runtime.pipeline import Pipeline

    result = _cli("synth", "--out", str(tmp_path / "calib"), "--images", "6", "--size", "96", "--seed", "5")
    assert result.returncode == 0, result.stderr
    result = _cli("export", "--ckpt", str(exported[1]), "--out", str(tmp_path / "b"), "--int8", "--calib",
                  str(tmp_path / "calib" / "train.json"), "--calib-images", "6")
    assert result.returncode == 0, result.stderr
    assert min(json.loads(result.stdout)["variants"]["int8"]["feature_cosine_vs_fp32"].values()) >= 0.9
    int8 = Bundle.load(tmp_path / "b", variant="int8")
    assert [(i.type, i.shape[3]) for i in int8.open_sessions()["backbone"].get_inputs()] == [("tensor(uint8)", 3)]
    image, boxes, depths, K = _scene((128, 96), 2, seed=9)
    fp32_box = Pipeline(tmp_path / "b").predict(image, boxes, depths, K, seed=1)
    int8_box = Pipeline(int8).predict(image, boxes, depths, K, seed=1)
    assert np.all(np.isfinite(int8_box.corners)) and np.max(np.abs(int8_box.center - fp32_box.center)) < 2.0


def test_export_refuses_to_replace_a_folder_that_is_not_a_bundle(exported, tmp_path):
    from catfree3d.errors import InputError
    from catfree3d.export.bundle_writer import export_bundle

    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="is not a bundle folder"):
        export_bundle(exported[2], tmp_path, {"sha256": "0" * 64})
    assert (tmp_path / "notes.txt").read_text() == "mine"


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-c", "from catfree3d.cli import main; main()", *args],
                          capture_output=True, text=True, env=env, timeout=120)


def test_cli_reports_bad_input_in_one_line(tmp_path):
    result = _cli("export", "--ckpt", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "b"))
    assert result.returncode == 2 and result.stderr.strip() == f"error: {tmp_path / 'missing.pt'}: checkpoint not found"
    (tmp_path / "last.pt").write_bytes(b"not read: the options are checked first")
    result = _cli("export", "--ckpt", str(tmp_path / "last.pt"), "--out", str(tmp_path / "b"), "--int8")
    assert result.returncode == 2 and "--int8 needs --calib" in result.stderr
    result = _cli("export", "--ckpt", str(tmp_path / "last.pt"), "--out", str(tmp_path / "b"),
                  "--confidence-data", str(tmp_path / "val.json"))
    assert result.returncode == 2
    assert result.stderr.strip() == f"error: {tmp_path / 'val.json'}: confidence data not found"
    assert not (tmp_path / "b").exists()


def test_a_file_that_is_not_a_checkpoint_is_an_input_error(tmp_path):
    from catfree3d.errors import InputError
    from catfree3d.export.checkpoint import load_checkpoint

    (tmp_path / "last.pt").write_bytes(b"garbage")
    with pytest.raises(InputError, match=r"last.pt: not a catfree3d checkpoint"):
        load_checkpoint(tmp_path / "last.pt")
