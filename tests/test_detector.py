"""The Python API: Detector3D / Box3D on a tiny random-weight bundle built with the exporter."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from catfree3d.detector import ROUND_DIGITS, Box3D, Detector3D, json_ready
from catfree3d.errors import BundleError, InputError
from catfree3d.inputs import default_intrinsics
from catfree3d.runtime.geometry import box_corners, box_to_2d


K = np.array([[400.0, 0.0, 160.0], [0.0, 400.0, 120.0], [0.0, 0.0, 1.0]])
BOXES = np.array([[40.0, 50.0, 120.0, 170.0], [150.0, 80.0, 300.0, 200.0], [10.0, 10.0, 30.0, 40.0]])
DEPTHS = np.array([3.0, 5.5, 8.0])


@pytest.fixture(scope="module")
def image() -> np.ndarray:
    rng = np.random.default_rng(3)
    return rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def detector(tiny_bundle: Path) -> Detector3D:
    return Detector3D(tiny_bundle)


def _dicts(boxes: list[Box3D]) -> str:
    return json.dumps([b.to_dict() for b in boxes])


# ------------------------------------------------------------------------------------------- no model needed


def test_import_catfree3d_is_lazy() -> None:
    code = "import sys, catfree3d; print(any(m in sys.modules for m in ('catfree3d.detector', 'onnxruntime', 'cv2')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
    code = "import catfree3d; print(catfree3d.Box3D.__name__, catfree3d.Detector3D.__name__)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split() == [
        "Box3D", "Detector3D"
    ]


def test_proposals_centre_dims_and_rotation_give_their_corners(detector: Detector3D, image: np.ndarray) -> None:
    """Every proposal's center_cam, dimensions and R_cam (decoded once, as the box's) rebuild its corners."""
    for box in detector.predict(image, BOXES, DEPTHS, K, samples=4, return_proposals=True):
        for p in box.proposals:
            np.testing.assert_allclose(box_corners(p.center_cam, p.dimensions, p.R_cam), p.bbox3D_cam, atol=1e-12)
            np.testing.assert_allclose(p.R_cam @ p.R_cam.T, np.eye(3), atol=1e-12)


def test_json_ready_rounds_and_maps_non_finite() -> None:
    values = np.array([1.23456789, -1e-9, np.nan, np.inf])
    assert json_ready(values) == [round(1.23456789, ROUND_DIGITS), 0.0, None, None]
    assert json.dumps(json_ready(-1e-12)) == "0.0"  # never "-0.0"


# ----------------------------------------------------------------------------------------------- with a model


def test_predict_returns_consistent_boxes_in_input_order(detector: Detector3D, image: np.ndarray) -> None:
    boxes = detector.predict(image, BOXES, DEPTHS, K, labels=["a", None, {"k": 1}])
    assert len(boxes) == 3
    for box, xyxy, z, label in zip(boxes, BOXES, DEPTHS, ["a", None, {"k": 1}]):
        assert box.bbox2D.tolist() == xyxy.tolist() and box.depth == z and box.label == label
        assert box.center_cam[2] == pytest.approx(z)
        np.testing.assert_allclose(box.bbox3D_cam, box_corners(box.center_cam, box.dimensions, box.R_cam), atol=1e-9)
        np.testing.assert_allclose(box.R_cam @ box.R_cam.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(box.R_cam) == pytest.approx(1.0)
        np.testing.assert_allclose(box.bbox2D_proj, box_to_2d(box.bbox3D_cam, K, (320, 240))[0], atol=1e-9)
        assert np.all(box.dimensions > 0) and box.confidence > 0 and box.proposals is None
        with pytest.raises(ValueError):
            box.center_cam[0] = 1.0  # read-only
    doc = json.loads(json.dumps(boxes[0].to_dict()))
    assert list(doc) == ["label", "bbox2D", "depth", "depth_kind", "box_kind", "center_cam", "dimensions", "R_cam",
                         "bbox3D_cam", "bbox2D_proj", "confidence", "spread_m", "spread_deg", "out_of_range",
                         "out_of_range_reason"]
    assert np.array(doc["bbox3D_cam"]).shape == (8, 3) and np.array(doc["R_cam"]).shape == (3, 3)


def test_same_seed_same_result_other_seed_other_result(detector: Detector3D, image: np.ndarray) -> None:
    a = _dicts(detector.predict(image, BOXES, DEPTHS, K, seed=7))
    assert _dicts(detector.predict(image, BOXES, DEPTHS, K, seed=7)) == a
    assert _dicts(detector.predict(image, BOXES, DEPTHS, K, seed=8)) != a


def test_path_array_scalar_depth_and_default_K(detector: Detector3D, image: np.ndarray, tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "im.png"), image[:, :, ::-1])
    from_path = detector.predict(tmp_path / "im.png", BOXES.tolist(), 4.0)
    from_array = detector.predict(image, BOXES, np.full(3, 4.0), default_intrinsics((320, 240)))
    assert _dicts(from_path) == _dicts(from_array)
    assert len(detector.predict(image, np.zeros((0, 4)), 1.0, K)) == 0


def test_proposals(detector: Detector3D, image: np.ndarray) -> None:
    boxes = detector.predict(image, BOXES, DEPTHS, K, samples=6, return_proposals=True)
    views = 2 if detector.mirror else 1  # the mirrored view's proposals follow the original ones
    for box in boxes:
        assert box.proposals is not None and len(box.proposals) == 6 * views
        best = max(box.proposals, key=lambda p: p.confidence)  # the box is its most confident proposal
        assert best.confidence == pytest.approx(box.confidence)
        np.testing.assert_allclose(best.bbox3D_cam, box.bbox3D_cam, atol=1e-9)
        np.testing.assert_allclose(best.center_cam, box.center_cam, atol=1e-9)
        np.testing.assert_allclose(best.dimensions, box.dimensions, atol=1e-9)
        np.testing.assert_allclose(best.R_cam, box.R_cam, atol=1e-9)
        assert len(box.to_dict()["proposals"]) == 6 * views


def test_spread_measures_the_proposals_scatter(detector: Detector3D, image: np.ndarray) -> None:
    """spread_m is the RMS corner distance of the proposals from the chosen box; one proposal (one sample without
    the mirrored view) has none."""
    from catfree3d.runtime.spread import corner_distance

    boxes = detector.predict(image, BOXES, DEPTHS, K, samples=6, steps=3, return_proposals=True)
    for box in boxes:
        d = [corner_distance(p.bbox3D_cam, box.bbox3D_cam) for p in box.proposals]
        assert box.spread_m == pytest.approx(float(np.sqrt(np.mean(np.square(d)))))
        assert box.spread_m > 0 and box.spread_deg >= 0
        assert box.to_dict()["spread_m"] == json_ready(box.spread_m)
    np.testing.assert_array_equal(boxes.spread_m, [b.spread_m for b in boxes])
    single = Detector3D(detector.bundle, mirror=False).predict(image, BOXES, DEPTHS, K, samples=1)
    assert np.all(single.spread_m == 0) and np.all(single.spread_deg < 1e-4)  # arccos rounding near 1


def test_threads_give_the_sequential_results(detector: Detector3D, image: np.ndarray) -> None:
    jobs = [(BOXES[i % 3 : i % 3 + 1 + i % 2], DEPTHS[i % 3 : i % 3 + 1 + i % 2] * (1 + i / 10), i) for i in range(8)]
    sequential = [_dicts(detector.predict(image, b, z, K, seed=s)) for b, z, s in jobs]
    results: list[str | None] = [None] * len(jobs)

    def work(i: int) -> None:
        b, z, s = jobs[i]
        results[i] = _dicts(detector.predict(image, b, z, K, seed=s))

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(jobs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results == sequential


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(boxes=[[10, 10, 5, 20]]), r"boxes: box 0: x2 \(5\.0\) <= x1 \(10\.0\)"),
        (dict(depth=[1.0, 0.0, 2.0]), r"depth: box 1: depth must be finite and in \(0\.001, 10000\)"),
        (dict(K=[[0, 0, 160], [0, 400, 120], [0, 0, 1]]), r"K: singular intrinsics matrix"),
        (dict(labels=["a"]), r"labels: expected one label per box \(3\)"),
        (dict(samples=0), r"samples: must be in 1\.\.256, got 0"),
        (dict(seed=-1), r"seed: must be >= 0, got -1"),
    ],
)
def test_bad_input(detector: Detector3D, image: np.ndarray, kwargs: dict, message: str) -> None:
    args = dict(boxes=BOXES, depth=DEPTHS, K=K)
    args.update({k: v for k, v in kwargs.items() if k in args})
    extra = {k: v for k, v in kwargs.items() if k not in args}
    with pytest.raises(InputError, match=message):
        detector.predict(image, args["boxes"], args["depth"], args["K"], **extra)


def test_bad_bundle_and_provider(tiny_bundle: Path, tmp_path: Path) -> None:
    with pytest.raises(BundleError, match="not found"):
        Detector3D(tmp_path / "none")
    with pytest.raises(InputError, match="'NoSuchExecutionProvider' is not available"):
        Detector3D(tiny_bundle, providers=["NoSuchExecutionProvider"])


def test_the_shipped_bundle_reads_a_thin_pole_over_its_mask() -> None:
    """A thin pole 2 m before a wall at 6 m, in the left side of its box: the shipped bundle, told the pole's mask,
    returns a thin box at the pole; by the box rule alone it sees the wall behind (its depth is the wall's)."""
    rng = np.random.default_rng(5)
    image = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
    box = [40, 48, 129, 167]
    pole = np.zeros((240, 320), dtype=bool)
    pole[48:168, 44:53] = True
    depth_map = np.where(pole, 2.0, 6.0)
    detector = Detector3D()
    masked = detector.predict(image, [box], depth_map=depth_map, masks=pole[None], K=K)[0]
    rule = detector.predict(image, [box], depth_map=depth_map, K=K)[0]
    assert (masked.depth, rule.depth) == (2.0, 6.0)
    assert 2.0 < masked.center_cam[2] < 2.5 and sorted(masked.dimensions)[1] < 0.5
    assert rule.center_cam[2] > 5.0


def test_mask_erode_px_reads_the_core_of_a_mask_that_spills_past_the_object() -> None:
    """A 3 px pole 2 m before a wall at 6 m, whose map smears each edge (a pixel of half pole, half wall), and a
    segmenter's mask that spills 3 px past it on each side: the masked median reads the wall. Eroding the mask by
    4 px reads the pole's own pixels; an erosion that would empty a mask keeps it whole; a bad value or no masks
    is a one-line error."""
    rng = np.random.default_rng(5)
    image = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
    box = [40, 48, 129, 167]
    depth_map = np.full((240, 320), 6.0)
    depth_map[48:168, 46:49] = 2.0
    depth_map[48:168, [45, 49]] = 4.0
    spilled = np.zeros((240, 320), dtype=bool)
    spilled[48:168, 42:53] = True
    detector = Detector3D()
    as_given = detector.predict(image, [box], depth_map=depth_map, masks=spilled[None], K=K)[0]
    eroded = detector.predict(image, [box], depth_map=depth_map, masks=spilled[None], mask_erode_px=4, K=K)[0]
    assert as_given.depth == 6.0 and eroded.depth == 2.0
    thin = np.zeros_like(spilled)
    thin[100:103, 46:49] = True  # 3 x 3 px: a 4 px erosion would leave nothing
    kept = detector.predict(image, [box], depth_map=depth_map, masks=thin[None], mask_erode_px=4, K=K)[0]
    assert kept.depth == 2.0
    for wrong, message in ((51, "mask_erode_px: must be a whole number of pixels in 0..50"),
                           (1.5, "mask_erode_px: must be a whole number"), (True, "mask_erode_px: must be")):
        with pytest.raises(InputError, match=message):
            detector.predict(image, [box], depth_map=depth_map, masks=spilled[None], mask_erode_px=wrong, K=K)
    with pytest.raises(InputError, match="mask_erode_px: give masks too"):
        detector.predict(image, [box], depth_map=depth_map, mask_erode_px=1, K=K)
