"""Drawing 3D boxes: edges where the box projects, the front face marked, near-plane clipping, labels."""

from __future__ import annotations

import numpy as np
import pytest

from catfree3d.runtime.geometry import box_corners, project_points
from catfree3d.viz import draw_boxes

K = np.array([[200.0, 0.0, 160.0], [0.0, 200.0, 120.0], [0.0, 0.0, 1.0]])


def _grey() -> np.ndarray:
    return np.full((240, 320, 3), 100, dtype=np.uint8)


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.any(a != b, axis=-1)


def test_returns_a_new_image_with_the_edges_drawn() -> None:
    img = _grey()
    corners = box_corners(np.array([0.0, 0.0, 5.0]), np.array([1.0, 1.0, 1.0]), np.eye(3))[None]
    out = draw_boxes(img, corners, K, thickness=1)
    assert out.shape == img.shape and out.dtype == np.uint8
    assert (img == 100).all()  # input untouched
    uv = np.round(project_points(corners[0], K)).astype(int)
    for u, v in uv:  # every projected corner is on a drawn edge
        assert _changed(out, img)[v - 1:v + 2, u - 1:u + 2].any()
    assert not _changed(out, img)[:20].any()  # far from the box nothing changes


def test_front_face_is_marked() -> None:
    """R = I: the front (local +x) face is the box's right side; a yaw of 180 degrees moves it to the left."""
    img = _grey()
    dims = np.array([4.0, 1.0, 1.0])  # [w, h, l]: 4 m deep along z (z = 4..8), 1 m along x
    c = np.array([0.0, 0.0, 6.0])
    right = draw_boxes(img, box_corners(c, dims, np.eye(3))[None], K, thickness=1)
    left = draw_boxes(img, box_corners(c, dims, np.diag([-1.0, 1.0, -1.0]))[None], K, thickness=1)
    # the x = +0.5 face projects to u in [172.5, 185] (its diagonals cross row 120 at u = 176.7)
    u, v = 182, 120
    assert _changed(right, img)[v, u] and not _changed(left, img)[v, u]
    assert _changed(left, img)[v, 320 - u] and not _changed(right, img)[v, 320 - u]


def test_box_crossing_the_camera_plane_is_clipped_not_wrapped() -> None:
    img = _grey()
    corners = box_corners(np.array([0.0, 0.5, 0.3]), np.array([1.0, 0.4, 2.0]), np.eye(3))[None]  # z in -0.7..1.3
    out = draw_boxes(img, corners, K)
    changed = _changed(out, img)
    assert changed.any()
    assert not changed[:60].any()  # the box lies below the optical axis; a wrapped projection would draw above


def test_box_behind_the_camera_draws_nothing() -> None:
    img = _grey()
    corners = box_corners(np.array([0.0, 0.0, -5.0]), np.ones(3), np.eye(3))[None]
    assert (draw_boxes(img, corners, K, labels=["x"]) == img).all()


def test_labels_and_colours() -> None:
    img = _grey()
    corners = box_corners(np.array([0.0, 0.0, 5.0]), np.ones(3), np.eye(3))[None]
    plain = draw_boxes(img, corners, K, colors=[(255, 0, 0)])
    labelled = draw_boxes(img, corners, K, labels=["chair"], colors=[(255, 0, 0)])
    assert _changed(labelled, plain).any()
    red = np.all(plain == [255, 0, 0], axis=-1)
    assert red.sum() > 50


def test_empty_and_bad_inputs() -> None:
    img = _grey()
    assert (draw_boxes(img, np.zeros((0, 8, 3)), K) == img).all()
    with pytest.raises(ValueError):
        draw_boxes(img.astype(np.float32), np.zeros((0, 8, 3)), K)
