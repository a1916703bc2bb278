"""What the real-world model promises a user: scale equivariance, surface depths, depth maps, out-of-range flags."""

from pathlib import Path

import numpy as np
import pytest

from catfree3d import Detector3D
from catfree3d.errors import InputError

K = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
BOXES = np.array([[40.0, 60.0, 120.0, 200.0], [150.0, 90.0, 300.0, 170.0], [10.0, 10.0, 60.0, 40.0]])


@pytest.fixture(scope="module")
def detector(tmp_path_factory: pytest.TempPathFactory) -> Detector3D:
    from conftest import build_tiny_bundle

    return Detector3D(build_tiny_bundle(tmp_path_factory)[0])


@pytest.fixture(scope="module")
def image() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8)


@pytest.mark.parametrize("kind", ["center", "surface"])
def test_scaling_the_scene_scales_the_boxes_and_keeps_the_confidence(detector, image, kind) -> None:
    z = np.array([2.0, 7.5, 30.0])
    base = detector.predict(image, BOXES, z, K, depth_kind=kind, seed=3)
    for k in (0.2, 5.0):
        scaled = detector.predict(image, BOXES, k * z, K, depth_kind=kind, seed=3)
        for a, b in zip(base, scaled):
            np.testing.assert_allclose(b.center_cam, k * a.center_cam, rtol=1e-5)
            np.testing.assert_allclose(b.dimensions, k * a.dimensions, rtol=1e-5)
            np.testing.assert_allclose(b.R_cam, a.R_cam, atol=1e-6)
            assert b.confidence == pytest.approx(a.confidence, rel=1e-5)  # it does not grow with depth


def test_a_centre_depth_is_never_shifted_and_a_surface_depth_is(detector, image) -> None:
    z = np.array([3.0, 3.0, 3.0])
    centre = detector.predict(image, BOXES, z, K)
    surface = detector.predict(image, BOXES, z, K, depth_kind="surface")
    assert all(b.center_cam[2] == pytest.approx(3.0) and b.depth_kind == "center" for b in centre)
    assert all(b.depth_kind == "surface" and b.center_cam[2] >= 1.5 for b in surface)
    assert any(abs(b.center_cam[2] - 3.0) > 1e-4 for b in surface)
    mixed = detector.predict(image, BOXES, z, K, depth_kind=["center", "surface", "center"])
    assert [b.depth_kind for b in mixed] == ["center", "surface", "center"]
    np.testing.assert_allclose(mixed[1].center_cam, surface[1].center_cam)
    with pytest.raises(InputError, match="depth_kind"):
        detector.predict(image, BOXES, z, K, depth_kind="middle")


def test_depth_map_in_python_treats_zero_and_nan_as_missing(detector, image, tmp_path: Path) -> None:
    depth = np.full((240, 320), 4.0)
    depth[:, :140] = 0.0  # the first box's centre region: no depth but its right edge
    depth[120:125, 190:260] = np.nan
    boxes = np.array([[150.0, 90.0, 300.0, 170.0], [200.0, 150.0, 300.0, 230.0]])
    got = detector.predict(image, boxes, depth_map=depth, K=K)
    assert [b.depth for b in got] == [4.0, 4.0] and all(b.depth_kind == "surface" for b in got)
    np.save(tmp_path / "d.npy", depth * 1000.0)
    again = detector.predict(image, boxes, depth_map=tmp_path / "d.npy", depth_scale=0.001, K=K)
    assert [b.to_dict() for b in again] == [b.to_dict() for b in got]
    with pytest.raises(InputError, match="box 0: no valid depth"):
        detector.predict(image, BOXES[:1], depth_map=depth, K=K)
    with pytest.raises(InputError, match="give depth"):
        detector.predict(image, BOXES, None, K)
    # With both, the map gives the depths of the boxes whose depth is NaN, as surface depths.
    mixed = detector.predict(image, boxes, [np.nan, 2.5], K, depth_map=depth)
    assert [b.depth for b in mixed] == [4.0, 2.5] and [b.depth_kind for b in mixed] == ["surface", "center"]
    assert mixed[0].to_dict() == got[0].to_dict()


def test_results_outside_the_training_ranges_are_flagged(detector, image) -> None:
    inside = detector.predict(image, BOXES[:2], [3.0, 5.0], K)
    far = detector.predict(image, BOXES[:2], [300.0, 500.0], K)
    assert all("depth" in b.out_of_range for b in far)
    assert all("depth" not in b.out_of_range for b in inside)
    doc = far[0].to_dict()
    assert doc["out_of_range"] is True and "depth" in doc["out_of_range_reason"]
    tiny = detector.predict(image, [[100.0, 100.0, 103.0, 104.0]], 3.0, K)[0]
    assert "box_size" in tiny.out_of_range
