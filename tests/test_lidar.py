"""A LiDAR's points as a depth map (catfree3d.lidar): what a driving user gives ``predict``."""

from __future__ import annotations

import numpy as np
import pytest
from catfree3d.detector import Detector3D
from catfree3d.errors import InputError
from catfree3d.lidar import depth_map_from_points

K = np.array([[200.0, 0.0, 160.0], [0.0, 200.0, 120.0], [0.0, 0.0, 1.0]])


def test_each_point_marks_its_pixel_with_the_nearest_camera_z() -> None:
    """A point lands on the pixel nearest its projection with its camera z; of two on one pixel the nearer one
    wins; points behind the camera or outside the image leave no mark; every other pixel has no depth (NaN)."""
    points = np.array([[0.0, 0.0, 4.0],     # the principal point (160, 120)
                       [0.0, 0.0, 9.0],     # behind it on the same ray: hidden
                       [1.0, 0.5, 5.0],     # (200, 140)
                       [0.0, 0.0, -3.0],    # behind the camera
                       [50.0, 0.0, 5.0]])   # far outside the image
    depth = depth_map_from_points(points, K, (320, 240))
    assert depth.shape == (240, 320)
    assert depth[120, 160] == 4.0 and depth[140, 200] == 5.0
    assert np.isfinite(depth).sum() == 2


def test_scanner_points_are_moved_into_the_camera_frame_first() -> None:
    """With T_cam_from_lidar the points are the scanner's: for a scanner 1 m above the camera (camera y down), a
    point 2 m below the scanner and 10 m ahead lies 1 m below the camera's axis, 20 px below the principal point."""
    T = np.eye(4)
    T[1, 3] = -1.0  # the scanner's origin is 1 m above the camera: camera y = scanner y - 1
    depth = depth_map_from_points(np.array([[0.0, 2.0, 10.0]]), K, (320, 240), T)
    assert depth[round(120 + 200 * 1.0 / 10.0), 160] == 10.0


def test_the_shipped_bundle_reads_a_scanned_wall() -> None:
    """Rows of returns off a wall 6 m ahead, as a sparse depth map: every box reads the wall as a surface depth."""
    u, v = np.meshgrid(np.arange(0, 320, 1.0), np.arange(0, 240, 6.0))  # a return every pixel of every 6th row
    rays = np.stack([(u - 160) / 200, (v - 120) / 200, np.ones_like(u)], axis=-1).reshape(-1, 3)
    depth = depth_map_from_points(rays * 6.0, K, (320, 240))
    assert 0.1 < np.isfinite(depth).mean() < 0.2
    image = np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    boxes = Detector3D().predict(image, [[100, 80, 140, 100], [10, 10, 300, 230]], depth_map=depth, K=K)
    assert [b.depth for b in boxes] == [6.0, 6.0] and all(b.depth_kind == "surface" for b in boxes)


@pytest.mark.parametrize("points, T, size, message", [
    (np.zeros((3, 2)), None, (320, 240), "points: expected an"),
    (np.array([[0.0, 0.0, np.nan]]), None, (320, 240), "points: every coordinate must be finite"),
    (np.zeros((1, 3)), np.eye(3), (320, 240), "T_cam_from_lidar: expected a"),
    (np.zeros((1, 3)), None, (0, 240), "size: expected"),
    ([["a", 0, 1]], None, (320, 240), "points:"),
])
def test_bad_points_are_a_one_line_error(points: object, T: object, size: tuple, message: str) -> None:
    with pytest.raises(InputError, match=message):
        depth_map_from_points(points, K, size, T)
