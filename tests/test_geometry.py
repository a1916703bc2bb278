"""catfree3d.runtime.geometry: hand-computed check values, round trips and the near-plane-safe 2D box."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from catfree3d.runtime.geometry import (
    BOX_EDGES,
    BOX_FACES,
    allocentric_to_egocentric,
    box_corners,
    box_to_2d,
    decode_box,
    egocentric_to_allocentric,
    encode_box,
    matrix_to_rotation_6d,
    project_points,
    ray_rotation,
    rotation_6d_to_matrix,
    unproject,
)

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def _ry(deg: float) -> np.ndarray:
    return Rotation.from_euler("y", deg, degrees=True).as_matrix()


# ---------------------------------------------------------------------------------------------------------------
# Check values computed by hand from the conventions (README, "Conventions").


def test_corner_check_values_and_order() -> None:
    corners = box_corners(np.array([0.0, 0.0, 5.0]), np.array([1.0, 2.0, 3.0]), np.eye(3))
    np.testing.assert_allclose(corners[0], [-1.5, -1.0, 4.5])
    np.testing.assert_allclose(corners[6], [1.5, 1.0, 5.5])
    # l (3) on local x, h (2) on local y, w (1) on local z; v0(-,-,-) v1(+,-,-) v3(-,+,-) v4(-,-,+).
    np.testing.assert_allclose(corners[1] - corners[0], [3.0, 0.0, 0.0])
    np.testing.assert_allclose(corners[3] - corners[0], [0.0, 2.0, 0.0])
    np.testing.assert_allclose(corners[4] - corners[0], [0.0, 0.0, 1.0])


def test_rotation_columns_are_object_axes() -> None:
    R = Rotation.from_euler("xyz", [0.3, -0.7, 1.2]).as_matrix()
    dims = np.array([1.0, 2.0, 3.0])  # w, h, l
    c = box_corners(np.zeros(3), dims, R)
    np.testing.assert_allclose(c[1] - c[0], 3.0 * R[:, 0], atol=1e-12)  # l along local x = column 0
    np.testing.assert_allclose(c[3] - c[0], 2.0 * R[:, 1], atol=1e-12)
    np.testing.assert_allclose(c[4] - c[0], 1.0 * R[:, 2], atol=1e-12)


def test_faces_and_edges_tables() -> None:
    c = box_corners(np.zeros(3), np.array([1.0, 2.0, 3.0]), np.eye(3))
    lengths = np.linalg.norm(c[BOX_EDGES[:, 1]] - c[BOX_EDGES[:, 0]], axis=-1)
    assert sorted(lengths) == [1.0] * 4 + [2.0] * 4 + [3.0] * 4
    for face in BOX_FACES:  # counter-clockwise seen from outside: the normal points away from the centre
        p = c[face]
        normal = np.cross(p[1] - p[0], p[2] - p[0])
        assert normal @ p.mean(axis=0) > 0


def test_6d_rows_check_value() -> None:
    np.testing.assert_allclose(rotation_6d_to_matrix(np.array([1.0, 0, 0, 1, 1, 0])), np.eye(3), atol=1e-15)
    R = Rotation.from_euler("xyz", [0.3, -0.7, 1.2]).as_matrix()
    d6 = matrix_to_rotation_6d(R)
    np.testing.assert_allclose(d6, np.concatenate([R[0], R[1]]))  # rows, not columns (which would transpose R)
    assert not np.allclose(d6, np.concatenate([R[:, 0], R[:, 1]]))


def test_6d_degenerate_input_still_gives_a_rotation() -> None:
    for d6 in ([0.0] * 6, [1.0, 2, 3, 2, 4, 6], [0.0, 0, 0, 0, 1, 0], [1e-300, 0, 0, 0, 0, 0]):
        R = rotation_6d_to_matrix(np.array(d6))
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_allocentric_check_value() -> None:
    """K = [[500,0,320],[0,500,240],[0,0,1]], (u, v) = (820, 240) gives M = R_y(+45 deg); M = I on the axis."""
    np.testing.assert_allclose(ray_rotation(np.array([820.0, 240.0]), K), _ry(45.0), atol=1e-12)
    np.testing.assert_allclose(allocentric_to_egocentric(np.eye(3), np.array([820.0, 240.0]), K), _ry(45.0), atol=1e-12)
    np.testing.assert_allclose(ray_rotation(np.array([320.0, 240.0]), K), np.eye(3), atol=1e-15)


def test_encoded_rotation_is_allocentric() -> None:
    """A box on the ray of pixel (820, 240) turned by M = R_y(45 deg) has allocentric rotation I: p6 = s [1,0,0,0,1,0]."""
    centre = unproject(np.array([820.0, 240.0]), np.array(4.0), K)
    x0 = encode_box(centre, np.array([1.0, 1.0, 1.0]), _ry(45.0), K, np.array([640.0, 480.0]), 2.0, 2.0)
    np.testing.assert_allclose(x0[:2], 2.0 * (2.0 * np.array([820.0, 240.0]) / [640.0, 480.0] - 1.0))
    np.testing.assert_allclose(x0[2:5], 0.0, atol=1e-15)  # dims 1 of max 2 -> 0
    np.testing.assert_allclose(x0[5:], 2.0 * np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]), atol=1e-12)


def test_flip_augmentation_convention() -> None:
    """Mirroring the image: u -> W-1-u, cx -> W-1-cx, R -> diag(-1,1,1) R diag(1,1,-1) mirrors the corner set."""
    R = Rotation.from_euler("xyz", [0.2, 0.9, -0.4]).as_matrix()
    centre, dims = np.array([0.7, -0.2, 6.0]), np.array([0.8, 1.5, 2.2])
    flip = np.diag([-1.0, 1.0, 1.0])
    mirrored = box_corners(centre, dims, R) @ flip
    R_flip = flip @ R @ np.diag([1.0, 1.0, -1.0])
    assert np.linalg.det(R_flip) == pytest.approx(1.0)
    flipped = box_corners(flip @ centre, dims, R_flip)
    dist = np.linalg.norm(flipped[:, None] - mirrored[None], axis=-1)
    assert np.all(dist.min(axis=1) < 1e-12) and np.all(dist.min(axis=0) < 1e-12)  # equal as sets
    W = 640
    K_flip = K.copy()
    K_flip[0, 2] = W - 1 - K[0, 2]
    u = project_points(centre, K)
    np.testing.assert_allclose(project_points(flip @ centre, K_flip)[0], W - 1 - u[0], atol=1e-9)


# ---------------------------------------------------------------------------------------------------------------
# Round trips over random boxes and cameras.


@st.composite
def scenes(draw: st.DrawFn) -> dict:
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n = draw(st.integers(1, 6))
    W, H = rng.integers(200, 2000, 2).astype(float)
    f = rng.uniform(200, 2000)
    cam = np.array([[f, 0, W / 2 + rng.uniform(-20, 20)], [0, f * rng.uniform(0.9, 1.1), H / 2], [0, 0, 1]])
    z = rng.uniform(0.5, 80.0, n)
    uv = rng.uniform([0, 0], [W, H], (n, 2))
    centre = unproject(uv, z, cam)
    dims = rng.uniform(0.05, 4.0, (n, 3))
    R = Rotation.random(n, random_state=rng).as_matrix()
    return dict(K=cam, size=np.array([W, H]), centre=centre, dims=dims, R=R, z=z, uv=uv)


@settings(max_examples=60, deadline=None)
@given(scenes())
def test_encode_decode_round_trip(s: dict) -> None:
    max_dims, scale = np.array([5.0, 4.0, 6.0]), 2.0
    x0 = encode_box(s["centre"], s["dims"], s["R"], s["K"], s["size"], max_dims, scale)
    assert x0.shape == (len(s["z"]), 11)
    assert np.all(np.abs(x0[:, :5]) <= scale + 1e-9)  # centres in the image and dims < max map into [-s, s]
    np.testing.assert_allclose(x0[:, :2], scale * (2.0 * s["uv"] / s["size"] - 1.0), atol=1e-9)
    np.testing.assert_allclose(x0[:, 2:5], scale * (2.0 * s["dims"] / max_dims - 1.0), atol=1e-12)
    centre, dims, R = decode_box(x0, s["z"], s["K"], s["size"], max_dims, scale)
    np.testing.assert_allclose(centre, s["centre"], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(dims, s["dims"], rtol=1e-12)
    np.testing.assert_allclose(R, s["R"], atol=1e-9)
    # corners -> params -> corners
    np.testing.assert_allclose(
        box_corners(centre, dims, R), box_corners(s["centre"], s["dims"], s["R"]), rtol=1e-9, atol=1e-9
    )


@settings(max_examples=60, deadline=None)
@given(scenes())
def test_6d_and_allocentric_round_trips(s: dict) -> None:
    R = s["R"]
    np.testing.assert_allclose(rotation_6d_to_matrix(matrix_to_rotation_6d(R)), R, atol=1e-12)
    allo = egocentric_to_allocentric(R, s["uv"], s["K"])
    np.testing.assert_allclose(allocentric_to_egocentric(allo, s["uv"], s["K"]), R, atol=1e-12)
    M = ray_rotation(s["uv"], s["K"])
    ray = s["centre"] / np.linalg.norm(s["centre"], axis=-1, keepdims=True)
    np.testing.assert_allclose(M[..., :, 2], ray, atol=1e-12)  # M takes the optical axis onto the centre's ray
    np.testing.assert_allclose(M @ np.swapaxes(M, -1, -2), np.broadcast_to(np.eye(3), M.shape), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(scenes())
def test_project_unproject_round_trip(s: dict) -> None:
    np.testing.assert_allclose(project_points(s["centre"], s["K"]), s["uv"], rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(unproject(s["uv"], s["z"], s["K"]), s["centre"], rtol=1e-12)
    # a batch of cameras broadcasts too
    Ks = np.broadcast_to(s["K"], (len(s["z"]), 3, 3))
    np.testing.assert_allclose(project_points(s["centre"], Ks), s["uv"], rtol=1e-9, atol=1e-7)


# ---------------------------------------------------------------------------------------------------------------
# 2D boxes, also for boxes that cross the camera plane.


def _sampled_2d(corners: np.ndarray, near: float, n: int = 200_001) -> np.ndarray:
    """Extent (x1, y1, x2, y2) of densely sampled box edges (where a box's projection extremes lie) with z >= near."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    a, b = corners[BOX_EDGES[:, 0]], corners[BOX_EDGES[:, 1]]
    pts = (a[:, None] + t[None] * (b - a)[:, None]).reshape(-1, 3)
    pts = pts[pts[:, 2] >= near]
    uv = project_points(pts, K)
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


def test_box_to_2d_in_front_is_projected_corner_extent() -> None:
    R = Rotation.from_euler("xyz", [0.3, -0.5, 0.8]).as_matrix()
    c = box_corners(np.array([0.5, 0.2, 8.0]), np.array([1.0, 1.5, 2.0]), R)
    proj, trunc = box_to_2d(c, K, np.array([640.0, 480.0]))
    uv = project_points(c, K)
    np.testing.assert_allclose(proj, np.concatenate([uv.min(0), uv.max(0)]), rtol=1e-12)
    np.testing.assert_allclose(trunc, np.clip(proj, -0.5, [639.5, 479.5, 639.5, 479.5]))


@pytest.mark.parametrize("seed", range(6))
def test_box_to_2d_crossing_camera_plane_matches_sampling(seed: int) -> None:
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=rng).as_matrix()
    centre = np.array([rng.uniform(-1, 1), rng.uniform(-0.5, 0.5), rng.uniform(0.2, 1.0)])
    c = box_corners(centre, rng.uniform(1.0, 3.0, 3), R)
    assert c[:, 2].min() < 0 < c[:, 2].max()  # really crosses the camera plane
    near = 0.05
    proj, trunc = box_to_2d(c, K, np.array([640.0, 480.0]), near=near)
    sampled = _sampled_2d(c, near)
    assert np.all(np.isfinite(proj))
    assert np.all(proj[:2] <= sampled[:2] + 1e-6) and np.all(proj[2:] >= sampled[2:] - 1e-6)
    # The sampled extent converges to the exact one (its error grows like 1/near at the clip plane).
    np.testing.assert_allclose(proj, sampled, rtol=0, atol=1e-3 * (sampled[2:] - sampled[:2]).max() + 0.5)
    # Projecting the corners behind the camera (the naive box) would give another, wrong box.
    naive = project_points(c, K)
    assert not np.allclose(proj, np.concatenate([naive.min(0), naive.max(0)]), atol=1.0)
    assert np.all(trunc >= -0.5) and np.all(trunc[[0, 2]] <= 639.5) and np.all(trunc[[1, 3]] <= 479.5)


def test_box_to_2d_behind_camera_is_nan_and_batches() -> None:
    front = box_corners(np.array([0.0, 0.0, 5.0]), np.array([1.0, 1.0, 1.0]), np.eye(3))
    behind = box_corners(np.array([0.0, 0.0, -5.0]), np.array([1.0, 1.0, 1.0]), np.eye(3))
    proj, trunc = box_to_2d(np.stack([front, behind]), K, np.array([640.0, 480.0]))
    assert proj.shape == trunc.shape == (2, 4)
    assert np.all(np.isfinite(proj[0])) and np.all(np.isnan(proj[1])) and np.all(np.isnan(trunc[1]))
    np.testing.assert_allclose(proj[0], box_to_2d(front, K, np.array([640.0, 480.0]))[0])
