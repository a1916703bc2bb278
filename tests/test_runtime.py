"""The numpy + onnxruntime runtime: letterbox, DDIM, bundle verification, providers, threads, Pipeline behaviour.

Bundle tests use the tiny random-weight bundle of test_export_parity.py (exported once per session; needs torch
to build, not to run).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from catfree3d.errors import BundleError, InputError
from catfree3d.models_spec import load_spec, parse_spec, template_dict
from catfree3d.runtime.bundle import Bundle, default_bundle_path, sha256_file
from catfree3d.runtime.ddim import ddim_step, draw_noise, time_pairs
from catfree3d.runtime.geometry import project_points
from catfree3d.runtime.onnx_proto import read_onnx_header
from catfree3d.runtime.preprocess import LetterboxTransform, letterbox, preprocess
from catfree3d.runtime.sessions import resolve_providers, shared_thread_pool

SPEC = load_spec()
#: The template as spec format 4 had it: the backbone takes the normalised float32 (1, 3, H, W) image.
LEGACY_SPEC = parse_spec({**template_dict(), "format_version": 4, "graphs": {
    **template_dict()["graphs"], "backbone": {**template_dict()["graphs"]["backbone"], "inputs": [
        {"name": "image", "dtype": "float32", "shape": [1, 3, "H", "W"]}]}}})
K0 = np.array([[500.0, 0.0, 319.5], [0.0, 480.0, 241.0], [0.0, 0.0, 1.0]])


# --- preprocessing -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("size", [(640, 480), (300, 500), (384, 384), (100, 37)])
def test_letterbox_shape_and_padding(size):
    W, H = size
    image = np.full((H, W, 3), 200, dtype=np.uint8)
    padded, tf = letterbox(image, SPEC.image)
    assert padded.shape[0] % 32 == 0 and padded.shape[1] % 32 == 0
    im = SPEC.image
    w, h = tf.resized_size
    # the pixel budget: about input_pixels pixels (rounding of each side), the long side capped
    assert max(w, h) == im.input_long_side or abs(w * h / im.input_pixels - 1) < 2.5 * (w + h) / (w * h)
    assert max(w, h) <= im.input_long_side and abs(w / h - W / H) <= (W / H) / min(w, h)
    assert np.all(padded[:h, :w] == 200) and np.all(padded[h:] == 0) and np.all(padded[:, w:] == 0)
    tensor, _ = preprocess(image, SPEC)  # spec format 5: the backbone graph normalises the letterboxed image
    assert tensor.dtype == np.uint8 and tensor.flags.c_contiguous
    np.testing.assert_array_equal(tensor, padded[None])
    tensor, _ = preprocess(image, LEGACY_SPEC)  # format 4: normalised here, planes first
    assert tensor.shape == (1, 3) + padded.shape[:2] and tensor.dtype == np.float32
    assert np.isclose(tensor[0, 0, 0, 0], (200 - 127) / 128) and tensor[0, 2, -1, -1] == (int(padded[-1, -1, 2]) - 127) / 128


def test_pixel_budget_keeps_the_cost_of_a_square_image_and_gives_wide_frames_more_rows():
    square = LetterboxTransform.for_spec(512, 512, SPEC.image)
    kitti = LetterboxTransform.for_spec(1242, 375, SPEC.image)
    long_side = LetterboxTransform.fit(1242, 375, 384, 32)
    assert square.input_size == (384, 384)
    assert kitti.resized_size[1] > 1.8 * long_side.resized_size[1]
    assert kitti.input_size[0] * kitti.input_size[1] <= 1.1 * 384 * 384


def test_letterbox_round_trip_of_points_boxes_and_K():
    tf = LetterboxTransform.fit(640, 480, 384, 32)
    assert tf.input_size == (384, 288)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, 639.5, (20, 2))
    assert np.allclose(tf.points_to_original(tf.points_to_input(pts)), pts)
    boxes = np.concatenate([pts[:10], pts[10:]], axis=1)
    assert np.allclose(tf.boxes_to_original(tf.boxes_to_input(boxes)), boxes)
    assert np.allclose(tf.K_to_original(tf.K_to_input(K0)), K0)
    # K maps consistently with the points: projecting with the input K lands where the mapped pixel lands
    X = np.column_stack([rng.uniform(-2, 2, 20), rng.uniform(-1, 1, 20), rng.uniform(2, 9, 20)])
    assert np.allclose(project_points(X, tf.K_to_input(K0)), tf.points_to_input(project_points(X, K0)))
    # the image border [-0.5, W - 0.5] maps onto the resized border
    assert np.allclose(tf.points_to_input(np.array([[-0.5, -0.5], [639.5, 479.5]])), [[-0.5, -0.5], [383.5, 287.5]])


def test_letterbox_moves_content_where_the_transform_says():
    image = np.zeros((400, 600, 3), dtype=np.uint8)
    image[180:220, 380:420] = 255  # a bright square centred at (399.5, 199.5)
    padded, tf = letterbox(image, SPEC.image)
    ys, xs = np.nonzero(padded[:, :, 0] > 127)
    expected = tf.points_to_input(np.array([399.5, 199.5]))
    assert np.allclose([xs.mean(), ys.mean()], expected, atol=0.5)


def test_bad_images_are_input_errors():
    with pytest.raises(InputError, match="uint8"):
        preprocess(np.zeros((10, 10, 3), dtype=np.float32), SPEC)
    with pytest.raises(InputError, match=r"shape \(H, W, 3\)"):
        preprocess(np.zeros((10, 10), dtype=np.uint8), SPEC)


# --- DDIM ----------------------------------------------------------------------------------------------------

def test_time_pairs_follow_the_actual_timestep_list():
    assert time_pairs(1000, 1) == [(999, -1)]
    assert time_pairs(1000, 3) == [(999, 665), (665, 332), (332, -1)]
    pairs = time_pairs(10, 10)
    assert [a for a, _ in pairs] == list(range(9, -1, -1)) and pairs[-1] == (0, -1)
    with pytest.raises(ValueError):
        time_pairs(10, 11)


def test_ddim_step_is_exact_on_a_consistent_sample():
    """With x_t = sqrt(a) x0 + sqrt(1-a) eps and the true x0, deterministic DDIM lands on the same eps at t_next."""
    rng = np.random.default_rng(1)
    alphas = np.linspace(0.999, 0.01, 100)
    x0, eps = rng.standard_normal((3, 4, 11)), rng.standard_normal((3, 4, 11))
    x_t = np.sqrt(alphas[80]) * x0 + np.sqrt(1 - alphas[80]) * eps
    out = ddim_step(x_t, x0, 80, 30, alphas, 0.0, None)
    assert np.allclose(out, np.sqrt(alphas[30]) * x0 + np.sqrt(1 - alphas[30]) * eps)
    assert np.array_equal(ddim_step(x_t, x0, 80, -1, alphas, 0.5, None), x0)
    noisy = ddim_step(x_t, x0, 80, 30, alphas, 1.0, np.ones_like(x0))
    assert not np.allclose(noisy, out)
    with pytest.raises(ValueError, match="needs noise"):
        ddim_step(x_t, x0, 80, 30, alphas, 1.0, None)


def test_noise_is_drawn_in_the_documented_order():
    x_T, steps = draw_noise(np.random.default_rng(3), 2, 5, 3, eta=0.5, size=11)
    rng = np.random.default_rng(3)
    assert np.array_equal(x_T, rng.standard_normal((2, 5, 11)))
    assert len(steps) == 3 and all(np.array_equal(s, rng.standard_normal((2, 5, 11))) for s in steps)
    assert draw_noise(np.random.default_rng(3), 2, 5, 3, eta=0.0, size=11)[1] is None


# --- providers, threads, bundle paths ------------------------------------------------------------------------

def test_provider_selection():
    assert resolve_providers(None) == ["CPUExecutionProvider"]
    assert resolve_providers("cpu") == ["CPUExecutionProvider"]
    import onnxruntime as ort

    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("CUDA is installed here")
    with pytest.raises(InputError, match=r"'CUDAExecutionProvider' is not available; available: .*CPUExecution"):
        resolve_providers(["CUDAExecutionProvider"])


def test_default_bundle_path_is_package_data():
    import catfree3d

    path = default_bundle_path()
    assert path.parts[-2:] == ("models", "default")
    assert path.parent.parent == Path(catfree3d.__file__).parent


def test_onnx_header_reader_rejects_garbage():
    with pytest.raises(ValueError):
        read_onnx_header(b"\xff\xff\xff")


# --- bundles -------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory) -> Path:
    pytest.importorskip("torch")
    from conftest import build_tiny_bundle

    return build_tiny_bundle(tmp_path_factory)[0]


@pytest.fixture(scope="module")
def pipe(bundle_dir):
    from catfree3d.runtime.pipeline import Pipeline

    return Pipeline(bundle_dir)


@pytest.fixture
def copy_of(bundle_dir, tmp_path) -> Path:
    return Path(shutil.copytree(bundle_dir, tmp_path / "bundle"))


def _rehash(folder: Path, name: str) -> None:
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["files"][name] = {"sha256": sha256_file(folder / name), "size": (folder / name).stat().st_size}
    (folder / "manifest.json").write_text(json.dumps(manifest))


@pytest.mark.parametrize("name", ["backbone.onnx", "prompt_encoder.onnx", "denoise_step.onnx", "spec.json"])
def test_one_changed_byte_is_refused_naming_the_file(copy_of, name):
    data = bytearray((copy_of / name).read_bytes())
    data[len(data) // 2] ^= 0x01
    (copy_of / name).write_bytes(bytes(data))
    with pytest.raises(BundleError, match=rf"^{name}: sha256 differs from the manifest"):
        Bundle.load(copy_of)


def test_graph_from_another_checkpoint_is_refused(copy_of):
    onnx = pytest.importorskip("onnx")
    model = onnx.load(str(copy_of / "denoise_step.onnx"))
    for entry in model.metadata_props:
        if entry.key == "catfree3d.checkpoint_sha256":
            entry.value = "f" * 64
    onnx.save_model(model, str(copy_of / "denoise_step.onnx"))
    _rehash(copy_of, "denoise_step.onnx")  # a consistent manifest: only the stamp tells
    with pytest.raises(BundleError, match=r"^denoise_step.onnx: exported from checkpoint ffffffffffff, not the bundle"):
        Bundle.load(copy_of)


def test_swapped_graph_files_are_refused(copy_of):
    (copy_of / "denoise_step.onnx").write_bytes((copy_of / "prompt_encoder.onnx").read_bytes())
    _rehash(copy_of, "denoise_step.onnx")
    with pytest.raises(BundleError, match=r"^denoise_step.onnx: is the 'prompt_encoder' graph"):
        Bundle.load(copy_of)


def test_missing_or_foreign_manifest_is_refused(copy_of, tmp_path):
    manifest = json.loads((copy_of / "manifest.json").read_text())
    manifest["format_version"] = 99
    (copy_of / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match=r"^manifest.json: format_version 99"):
        Bundle.load(copy_of)
    (copy_of / "manifest.json").unlink()
    with pytest.raises(BundleError, match=r"^manifest.json: missing"):
        Bundle.load(copy_of)
    with pytest.raises(BundleError, match="bundle folder not found"):
        Bundle.load(tmp_path / "nowhere")


def test_missing_graph_is_refused(copy_of):
    (copy_of / "backbone.onnx").unlink()
    with pytest.raises(BundleError, match=r"^backbone.onnx: listed in manifest.json but missing"):
        Bundle.load(copy_of)


def test_sessions_are_checked_against_the_spec(copy_of):
    from catfree3d.runtime.pipeline import Pipeline

    spec = json.loads((copy_of / "spec.json").read_text())
    spec["dims"]["D"] = spec["dims"]["D"] + 1
    (copy_of / "spec.json").write_text(json.dumps(spec))
    _rehash(copy_of, "spec.json")
    with pytest.raises(BundleError, match=r"^prompt_encoder.onnx: cond axis 1 is 32, the spec says D = 33"):
        Pipeline(copy_of)
    spec["dims"]["D"] -= 1
    spec["graphs"]["denoise_step"]["outputs"][1]["name"] = "sigma"
    (copy_of / "spec.json").write_text(json.dumps(spec))
    _rehash(copy_of, "spec.json")
    with pytest.raises(BundleError, match=r"^denoise_step.onnx: outputs are \['x0', 'mu'\], the spec says"):
        Pipeline(copy_of)


def test_invalid_bundle_spec_is_a_bundle_error(copy_of):
    spec = json.loads((copy_of / "spec.json").read_text())
    spec["diffusion"]["alphas_cumprod"] = spec["diffusion"]["alphas_cumprod"][:-1]
    (copy_of / "spec.json").write_text(json.dumps(spec))
    _rehash(copy_of, "spec.json")
    with pytest.raises(BundleError, match=r"^spec.json: diffusion.alphas_cumprod: expected a list of T=1000"):
        Bundle.load(copy_of)


# --- Pipeline ------------------------------------------------------------------------------------------------

def _scene(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
    xy = rng.uniform(0, 200, (n, 2))
    boxes = np.concatenate([xy, xy + rng.uniform(20, 100, (n, 2))], axis=1)
    return image, boxes, rng.uniform(1, 10, n), np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])


def test_predict_shapes_selection_and_confidence(pipe):
    image, boxes, depths, K = _scene(5)
    pred = pipe.predict(image, boxes, depths, K, samples=7, return_proposals=True)
    assert pred.center.shape == (5, 3) and pred.dims.shape == (5, 3) and pred.R.shape == (5, 3, 3)
    assert pred.corners.shape == (5, 8, 3) and pred.params.shape == (5, len(pipe.spec.box_params.names))
    assert np.allclose(pred.confidence, np.exp(-pred.mu))
    best = np.argmin(pred.proposals["mu"], axis=1)
    assert np.allclose(pred.corners, pred.proposals["corners"][np.arange(5), best])
    assert np.allclose(pred.mu, pred.proposals["mu"].min(axis=1))
    assert np.allclose(pred.center[:, 2], depths)  # depth is the prompt, not predicted
    assert np.allclose(np.linalg.det(pred.R), 1.0)
    assert pipe.predict(image, boxes, depths, K).proposals is None


def test_objects_are_independent_of_the_batch(pipe):
    """All objects run in one batch, yet an object's box does not depend on the others: alone, object 0 gets the
    same noise (x_T is drawn row-major, so its rows come first) and must get the same box."""
    image, boxes, depths, K = _scene(3)
    whole = pipe.predict(image, boxes, depths, K, seed=0)
    alone = pipe.predict(image, boxes[:1], depths[:1], K, seed=0)
    assert np.allclose(alone.corners[0], whole.corners[0], atol=1e-5)
    assert np.isclose(alone.mu[0], whole.mu[0], atol=1e-6)


def test_predict_is_deterministic_for_a_seed(pipe):
    image, boxes, depths, K = _scene(4)
    a = pipe.predict(image, boxes, depths, K, steps=2, eta=0.5, seed=11)
    b = pipe.predict(image, boxes, depths, K, steps=2, eta=0.5, seed=11)
    c = pipe.predict(image, boxes, depths, K, steps=2, eta=0.5, seed=12)
    assert np.array_equal(a.corners, b.corners) and np.array_equal(a.mu, b.mu)
    assert not np.allclose(a.params, c.params)


def test_predict_is_thread_safe(pipe):
    image, boxes, depths, K = _scene(3)
    expected = [pipe.predict(image, boxes, depths, K, seed=s).corners for s in range(6)]
    results: dict[int, np.ndarray] = {}

    def work(seed: int) -> None:
        results[seed] = pipe.predict(image, boxes, depths, K, seed=seed).corners

    threads = [threading.Thread(target=work, args=(s,)) for s in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(np.array_equal(results[s], expected[s]) for s in range(6))


def test_no_objects_gives_empty_results(pipe):
    image, _, _, K = _scene(1)
    pred = pipe.predict(image, np.zeros((0, 4)), np.zeros(0), K, return_proposals=True)
    assert pred.corners.shape == (0, 8, 3) and pred.confidence.shape == (0,)
    assert pred.proposals["corners"].shape == (0, 10, 8, 3)


@pytest.mark.parametrize(("change", "message"), [
    ({"boxes": np.array([[10.0, 10, 5, 50]])}, r"boxes\[0\] = .*need finite x1 < x2"),
    ({"boxes": np.zeros((1, 3))}, r"boxes must have shape \(N, 4\)"),
    ({"depths": np.array([-1.0])}, r"depths\[0\] = -1.0: need a finite depth > 0"),
    ({"depths": np.array([1.0, 2.0])}, r"depths must have shape \(1,\)"),
    ({"K": np.zeros((3, 3))}, r"K must be a finite \(3, 3\) intrinsics matrix"),
    ({"samples": 0}, r"samples must be a positive integer"),
    ({"steps": 1001}, r"steps must be at most T=1000"),
    ({"eta": -1.0}, r"eta must be a finite number >= 0"),
    ({"image": np.zeros((5, 5, 4), dtype=np.uint8)}, r"image must have shape \(H, W, 3\)"),
])
def test_bad_predict_inputs_are_input_errors(pipe, change, message):
    image, boxes, depths, K = _scene(1)
    args = {"image_rgb": image, "boxes": boxes, "depths": depths, "K": K}
    args.update({("image_rgb" if k == "image" else k): v for k, v in change.items()})
    with pytest.raises(InputError, match=message):
        pipe.predict(**args)


def test_a_second_pipeline_with_another_thread_count_is_refused(pipe, bundle_dir):
    from catfree3d.runtime.pipeline import Pipeline

    existing = shared_thread_pool(None)
    with pytest.raises(InputError, match=r"thread pool already runs .* sizes it once per process"):
        Pipeline(bundle_dir, threads=(existing or 0) + 1)
    assert Pipeline(bundle_dir, threads=existing) is not None


_CHILD = """
import sys, numpy as np
from catfree3d.runtime import Pipeline
image = np.random.default_rng(0).integers(0, 256, (200, 300, 3), dtype=np.uint8)
boxes = np.array([[20.0, 30, 120, 150], [150, 40, 290, 190], [0, 0, 60, 60]])
K = np.array([[280.0, 0, 150], [0, 280.0, 100], [0, 0, 1]])
pred = Pipeline(sys.argv[1], threads=int(sys.argv[2])).predict(image, boxes, np.array([3.0, 5.0, 2.0]), K, steps=2,
                                                               eta=0.3, seed=4)
np.save(sys.argv[3], pred.corners)
heavy = sorted({"torch", "onnx", "onnxscript"} & set(sys.modules))
assert not heavy, heavy
"""


def test_results_agree_across_thread_counts_and_need_no_torch(bundle_dir, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    corners = []
    for threads in (1, 2):
        out = tmp_path / f"corners{threads}.npy"
        subprocess.run([sys.executable, "-c", _CHILD, str(bundle_dir), str(threads), str(out)], check=True,
                       env=env, timeout=120)
        corners.append(np.load(out))
    assert np.max(np.abs(corners[0] - corners[1])) <= SPEC.parity.corners_m


def test_default_bundle_predicts_without_torch(tmp_path):
    path = default_bundle_path()
    if not (path / "manifest.json").is_file():
        pytest.skip("the default bundle is not exported yet")
    bundle = Bundle.load(path)
    checks = bundle.manifest["export_check"]["pipeline"]
    assert checks["corners_m"] <= bundle.spec.parity.corners_m
    assert checks["confidence"] <= bundle.spec.parity.confidence_abs
    out = tmp_path / "corners.npy"
    subprocess.run([sys.executable, "-c", _CHILD, str(path), "1", str(out)], check=True, timeout=120)
    assert np.all(np.isfinite(np.load(out)))


def test_importing_the_geometry_loads_no_onnxruntime():
    code = ("import sys, catfree3d.runtime.geometry, catfree3d.runtime.ddim; "
            "assert 'onnxruntime' not in sys.modules and 'cv2' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_letterbox_interpolation_follows_the_spec_resize_rule() -> None:
    """Format-3 specs name the rule; ``linear`` is cv2.INTER_LINEAR, ``area`` (formats 1 and 2) INTER_AREA."""
    from dataclasses import replace

    import cv2

    from catfree3d.models_spec import load_spec
    from catfree3d.runtime.preprocess import letterbox

    image_spec = load_spec().image
    assert image_spec.resize == "linear"
    img = np.random.default_rng(3).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    for rule, interp in (("linear", cv2.INTER_LINEAR), ("area", cv2.INTER_AREA)):
        padded, tf = letterbox(img, replace(image_spec, resize=rule))
        w, h = tf.resized_size
        np.testing.assert_array_equal(padded[:h, :w], cv2.resize(img, (w, h), interpolation=interp))


def test_the_prompt_encoder_runs_in_chunks_that_give_the_same_conditions(pipe, monkeypatch):
    """OrtEngine feeds the prompt encoder at most PROMPT_CHUNK boxes per call (its working memory is bounded for a
    thousand boxes); the conditions, and so the boxes, are those of one call."""
    import catfree3d.runtime.pipeline as pipeline_module

    image, boxes, depths, K = _scene(5)
    features = pipe.encode_image(image)
    whole = pipe.encode_prompts(features, boxes, depths, K)
    calls = []
    run = pipe.engine._run
    monkeypatch.setattr(pipeline_module, "PROMPT_CHUNK", 2)
    monkeypatch.setattr(pipe.engine, "_run", lambda graph, *a: calls.append((graph, len(a[-1]))) or run(graph, *a))
    chunked = pipe.encode_prompts(features, boxes, depths, K)
    views = 2 if pipe.mirror else 1
    assert [n for graph, n in calls if graph == "prompt_encoder"] == [2, 2, 1] * views
    np.testing.assert_allclose(chunked.cond, whole.cond, rtol=1e-5, atol=1e-6)
    if whole.mirrored is not None:
        np.testing.assert_allclose(chunked.mirrored.cond, whole.mirrored.cond, rtol=1e-5, atol=1e-6)
