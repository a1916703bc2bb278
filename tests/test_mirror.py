"""The mirrored view: the mirror maps of catfree3d.runtime.mirror, and the sampler that predicts in the mirrored
image too and selects among both views' proposals in the original camera frame."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from catfree3d.runtime import box_params
from catfree3d.runtime.geometry import box_corners, project_points
from catfree3d.runtime.mirror import mirror_boxes, mirror_input, mirror_K, mirror_poses
from catfree3d.runtime.sampler import ObjectPrompts, Samples

REPO = Path(__file__).resolve().parents[1]
K = np.array([[300.0, 0.0, 150.0], [0.0, 310.0, 118.0], [0.0, 0.0, 1.0]])
W, H = 320, 240


def _rotations(n: int, seed: int) -> np.ndarray:
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((n, 3, 3)))
    return q * np.sign(np.linalg.det(q))[:, None, None]


def test_mirror_maps_are_involutions_and_mirror_the_corner_set() -> None:
    rng = np.random.default_rng(0)
    center, dims, R = rng.uniform(-2, 2, (4, 3)) + [0, 0, 8], rng.uniform(0.3, 3, (4, 3)), _rotations(4, 1)
    mc, mR = mirror_poses(center, R)
    np.testing.assert_allclose(np.linalg.det(mR), 1.0)
    corners, mirrored = box_corners(center, dims, R) * [-1.0, 1.0, 1.0], box_corners(mc, dims, mR)
    for a, b in zip(corners, mirrored):  # the same 8 points, in another order
        np.testing.assert_allclose(np.sort(a.round(9), axis=0), np.sort(b.round(9), axis=0))
    back = mirror_poses(mc, mR)
    np.testing.assert_allclose(back[0], center)
    np.testing.assert_allclose(back[1], R)
    boxes = np.array([[10.0, 20.0, 50.0, 90.0]])
    np.testing.assert_allclose(mirror_boxes(mirror_boxes(boxes, W), W), boxes)
    # a 3D point and its pixel mirror together: u -> W - 1 - u under the mirrored K
    uv, muv = project_points(center, K), project_points(mc, mirror_K(K, W))
    np.testing.assert_allclose(muv[:, 0], W - 1 - uv[:, 0])
    np.testing.assert_allclose(muv[:, 1], uv[:, 1])



@pytest.mark.parametrize("size", [(320, 240), (1242, 375), (97, 211)])
def test_the_mirrored_input_is_the_mirror_images_input(size: tuple[int, int]) -> None:
    """Letterboxing then mirroring the content in place gives the letterboxed mirror image (resizing commutes with
    the mirror; cv2's fixed-point interpolation may differ by one grey level) and keeps the padding."""
    from catfree3d.models_spec import load_spec
    from catfree3d.runtime.preprocess import letterbox

    spec = load_spec().image
    image = cv2.GaussianBlur(np.random.default_rng(1).integers(0, 256, (size[1], size[0], 3), dtype=np.uint8),
                             (0, 0), 2.0)
    padded, tf = letterbox(image, spec)
    direct, tf_m = letterbox(np.ascontiguousarray(image[:, ::-1]), spec)
    flipped = mirror_input(padded, tf.resized_size)
    assert tf_m == tf and flipped.shape == padded.shape and flipped.dtype == np.uint8 and flipped.flags.c_contiguous
    assert np.abs(flipped.astype(int) - direct).max() <= 1
    w, h = tf.resized_size
    np.testing.assert_array_equal(flipped[h:], padded[h:])
    np.testing.assert_array_equal(flipped[:, w:], padded[:, w:])
    np.testing.assert_array_equal(flipped[:h, :w], padded[:h, w - 1::-1])
    np.testing.assert_array_equal(mirror_input(flipped, tf.resized_size), padded)


@pytest.fixture(scope="module")
def tiny_bundle(tmp_path_factory) -> Path:
    pytest.importorskip("torch")
    from conftest import build_tiny_bundle

    return build_tiny_bundle(tmp_path_factory)[0]


def test_a_mirrored_proposal_decodes_to_its_box_in_the_original_frame(tiny_bundle: Path) -> None:
    """Samples whose mirrored view holds a known box (encoded in the mirrored image) and lower mu than every
    original proposal: the prediction is that box, in the original camera frame, with its parameters re-encoded
    there; the proposals list both views, the original first."""
    from catfree3d.runtime.pipeline import Pipeline

    pipe = Pipeline(tiny_bundle, mirror=True)
    bp = pipe.spec.box_params
    rng = np.random.default_rng(3)
    n, p = 2, 3
    boxes = np.array([[40.0, 50.0, 120.0, 160.0], [200.0, 30.0, 260.0, 110.0]])
    depths = np.array([6.0, 11.0])
    surface = np.array([False, True])
    center = np.array([[-0.9, 0.4, 6.0], [2.6, -0.8, 11.7]])
    dims, R = np.array([[1.0, 1.5, 2.0], [0.6, 1.8, 0.7]]), _rotations(n, 4)
    boxes_in = boxes * 0.5
    fb, fK = mirror_boxes(boxes, W), mirror_K(K, W)
    mirrored_prompts = ObjectPrompts(fb, depths, surface, fK, (W, H), np.full(n, "tight"), boxes_in)
    prompts = ObjectPrompts(boxes, depths, surface, K, (W, H), np.full(n, "tight"), boxes_in, mirrored_prompts)
    mc, mR = mirror_poses(center, R)
    known = box_params.encode(bp, mc, dims, mR, fb, depths, surface, fK, np.array([W, H]))
    mirrored = Samples(np.repeat(known[:, None], p, axis=1), np.full((n, p), 0.5))
    drawn = Samples(rng.normal(size=(n, p, len(bp.names))), np.full((n, p), 2.0), mirrored)
    pred = pipe.decode(drawn, prompts, return_proposals=True)
    np.testing.assert_allclose(pred.center, center, atol=1e-9)
    np.testing.assert_allclose(pred.dims, dims, atol=1e-9)
    np.testing.assert_allclose(pred.R, R, atol=1e-9)
    np.testing.assert_allclose(pred.params, box_params.encode(bp, center, dims, R, boxes, depths, surface, K,
                                                              np.array([W, H])), atol=1e-9)
    assert pred.proposals["corners"].shape == (n, 2 * p, 8, 3) and np.all(pred.mu == 0.5)
    np.testing.assert_array_equal(pred.proposals["mu"][:, :p], 2.0)


def test_the_mirrored_view_doubles_the_proposals_and_keeps_objects_independent(tiny_bundle: Path) -> None:
    from catfree3d.runtime.pipeline import Pipeline

    plain, both = Pipeline(tiny_bundle, mirror=False), Pipeline(tiny_bundle, mirror=True)
    assert not plain.mirror and both.mirror and Pipeline(tiny_bundle).mirror == plain.spec.sampling.mirror
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    boxes = np.array([[40.0, 50.0, 120.0, 160.0], [200.0, 30.0, 260.0, 110.0], [100.0, 100.0, 180.0, 200.0]])
    depths = np.array([6.0, 11.0, 4.0])
    one = plain.predict(image, boxes, depths, K, samples=4, seed=2, return_proposals=True)
    two = both.predict(image, boxes, depths, K, samples=4, seed=2, return_proposals=True)
    assert one.proposals["mu"].shape == (3, 4) and two.proposals["mu"].shape == (3, 8)
    best = np.argmin(two.proposals["mu"], axis=1)
    np.testing.assert_allclose(two.corners, two.proposals["corners"][np.arange(3), best])
    alone = both.predict(image, boxes[:1], depths[:1], K, samples=4, seed=2, return_proposals=True)
    np.testing.assert_allclose(alone.proposals["corners"][0], two.proposals["corners"][0], atol=1e-5)
    np.testing.assert_allclose(two.center[:, 2], depths)  # centre depths stay the prompt in both views


def test_default_bundle_mirrored_boxes_stay_on_their_objects() -> None:
    """With the shipped bundle on the shipped example, the mirrored view's proposals come back in the original
    frame: every proposal's centre projects into its object's 2D box, and the two views agree on the boxes."""
    import json

    from catfree3d.detector import Detector3D

    records = json.loads((REPO / "examples" / "boxes.json").read_text())
    K_ex = np.array(json.loads((REPO / "examples" / "K.json").read_text()))
    xyxy = np.array([r["bbox"] for r in records], dtype=np.float64)
    depths = np.array([r["depth"] for r in records])
    det = Detector3D(mirror=True)
    out = det.predict(REPO / "examples" / "scene.jpg", xyxy, depths, K_ex, return_proposals=True)
    for box, b3 in zip(xyxy, out):
        centres = np.array([p.center_cam for p in b3.proposals])
        uv = project_points(centres, K_ex)
        inside = (uv[:, 0] >= box[0]) & (uv[:, 0] <= box[2]) & (uv[:, 1] >= box[1]) & (uv[:, 1] <= box[3])
        assert len(centres) == 2 * det.bundle.spec.sampling.samples and inside.all()
    assert det.mirror and not Detector3D(mirror=False).mirror
    with pytest.raises(TypeError, match="mirror"):
        Detector3D(mirror="yes")  # type: ignore[arg-type]
