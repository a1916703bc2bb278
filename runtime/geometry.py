"""Box geometry in the Omni3D / Cube R-CNN convention (numpy only).

Frames and units
----------------
- Camera frame: +x right, +y down, +z forward, metres. ``K`` is the 3x3 pinhole matrix; pixel centres sit at
  integer coordinates (OpenCV), so an image of width W spans [-0.5, W - 0.5].
- ``dims`` = [w, h, l] in metres, but in the object frame l lies on local x, h on local y and w on local z.
- ``R`` (3x3) maps object coordinates into the camera frame: its columns are the object's axes in camera
  coordinates, ``corners = R @ local + center``.
- 6D rotation = the first two *rows* of R (pytorch3d / Cube R-CNN convention).

Every function broadcasts over any leading batch shape ``...`` and keeps float64 when given float64.
"""

from __future__ import annotations

import numpy as np

#: Local corner signs (x, y, z) in Omni3D vertex order v0..v7; multiply by (l, h, w) / 2.
CORNER_SIGNS = np.array(
    [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]],
    dtype=np.float64,
)
#: The 12 edges of a box as pairs of corner indices.
BOX_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]
)
#: The 6 faces as corner-index quads, each ordered counter-clockwise seen from outside (outward normal).
BOX_FACES = np.array(
    [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [3, 7, 6, 2], [0, 4, 7, 3], [1, 2, 6, 5]]
)
#: The face drawn as the object's "front": the local +x (length) face.
FRONT_FACE = np.array([1, 2, 6, 5])

_EPS = 1e-12


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), _EPS)


def box_corners(center: np.ndarray, dims: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Corners (..., 8, 3) in the camera frame (m) from center (..., 3) m, dims (..., 3) [w, h, l] m, R (..., 3, 3)."""
    center = np.asarray(center, dtype=np.float64)
    dims = np.asarray(dims, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    half = np.stack([dims[..., 2], dims[..., 1], dims[..., 0]], axis=-1) / 2.0  # (l, h, w) / 2 on local x, y, z
    local = CORNER_SIGNS * half[..., None, :]  # (..., 8, 3)
    return np.einsum("...ij,...kj->...ki", R, local) + center[..., None, :]


def rotation_6d_to_matrix(d6: np.ndarray) -> np.ndarray:
    """Gram-Schmidt decode of the 6D rotation (..., 6) (first two rows of R) into R (..., 3, 3), rows b1, b2, b1 x b2.

    Degenerate input still gives a proper rotation: a1 = 0 takes b1 = x, and a2 parallel to a1 (within 1e-9 of
    its length) takes the unit axis least aligned with b1 in place of a2.
    """
    d6 = np.asarray(d6, dtype=np.float64)
    a1, a2 = d6[..., :3], d6[..., 3:6]
    n1 = np.linalg.norm(a1, axis=-1, keepdims=True)
    tiny = n1 <= 1e-150
    b1 = a1 / np.where(tiny, 1.0, n1)
    if tiny.any():
        b1 = np.where(tiny, np.array([1.0, 0.0, 0.0]), b1)
    u2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    degenerate = np.linalg.norm(u2, axis=-1, keepdims=True) <= 1e-9 * np.linalg.norm(a2, axis=-1, keepdims=True)
    if degenerate.any():
        spare = np.eye(3)[np.argmin(np.abs(b1), axis=-1)]
        u2 = np.where(degenerate, spare - np.sum(b1 * spare, axis=-1, keepdims=True) * b1, u2)
    b2 = _normalize(u2)
    out = np.empty(d6.shape[:-1] + (3, 3))
    out[..., 0, :], out[..., 1, :] = b1, b2
    out[..., 2, 0] = b1[..., 1] * b2[..., 2] - b1[..., 2] * b2[..., 1]  # b1 x b2
    out[..., 2, 1] = b1[..., 2] * b2[..., 0] - b1[..., 0] * b2[..., 2]
    out[..., 2, 2] = b1[..., 0] * b2[..., 1] - b1[..., 1] * b2[..., 0]
    return out


def matrix_to_rotation_6d(R: np.ndarray) -> np.ndarray:
    """The 6D representation (..., 6): the first two rows of R (..., 3, 3)."""
    R = np.asarray(R, dtype=np.float64)
    return R[..., :2, :].reshape(R.shape[:-2] + (6,))


def pixel_rays(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Unnormalised camera-frame rays K^-1 [u, v, 1] (..., 3) through pixels uv (..., 2)."""
    uv = np.asarray(uv, dtype=np.float64)
    Kinv = np.linalg.inv(np.asarray(K, dtype=np.float64))
    hom = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], axis=-1)
    return np.einsum("...ij,...j->...i", Kinv, hom)


def ray_rotation(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """M (..., 3, 3): the rotation taking the optical axis onto the ray through pixel uv (..., 2).

    Rotation by acos(o_z) about normalize([-o_y, o_x, 0]) with o the unit ray; identity on the optical axis.
    """
    o = _normalize(pixel_rays(uv, K))
    ox, oy = o[..., 0], o[..., 1]
    s = np.sqrt(oy * oy + ox * ox)  # sin(angle)
    c1 = 1.0 - np.clip(o[..., 2], -1.0, 1.0)  # 1 - cos(angle)
    m = np.maximum(s, _EPS)
    a, b = -oy / m, ox / m  # the unit axis (a, b, 0); M = I + s [k]x + (1 - c) [k]x^2, written out
    M = np.empty(o.shape[:-1] + (3, 3))
    M[..., 0, 0] = 1.0 - c1 * (b * b)
    M[..., 0, 1] = c1 * (b * a)
    M[..., 0, 2] = s * b
    M[..., 1, 0] = c1 * (a * b)
    M[..., 1, 1] = 1.0 - c1 * (a * a)
    M[..., 1, 2] = -(s * a)
    M[..., 2, 0] = -(s * b)
    M[..., 2, 1] = s * a
    M[..., 2, 2] = 1.0 - c1 * (b * b + a * a)
    return M


def allocentric_to_egocentric(R_allo: np.ndarray, uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """R_ego = M(uv) @ R_allo, with uv (..., 2) the projected 3D centre in pixels."""
    return ray_rotation(uv, K) @ np.asarray(R_allo, dtype=np.float64)


def egocentric_to_allocentric(R_ego: np.ndarray, uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """R_allo = M(uv)^T @ R_ego, with uv (..., 2) the projected 3D centre in pixels."""
    return np.swapaxes(ray_rotation(uv, K), -1, -2) @ np.asarray(R_ego, dtype=np.float64)


def project_points(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates (..., 2) of camera-frame points (..., 3) in metres (z must be > 0)."""
    points = np.asarray(points, dtype=np.float64)
    p = np.einsum("...ij,...j->...i", np.asarray(K, dtype=np.float64), points)
    return p[..., :2] / p[..., 2:3]


def unproject(uv: np.ndarray, depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points (..., 3) at z = depth (...) metres through pixels uv (..., 2): depth * K^-1 [u, v, 1]."""
    rays = pixel_rays(uv, K)
    return rays / rays[..., 2:3] * np.asarray(depth, dtype=np.float64)[..., None]


def encode_box(
    center: np.ndarray,
    dims: np.ndarray,
    R: np.ndarray,
    K: np.ndarray,
    image_size: np.ndarray,
    max_dims: float | np.ndarray,
    scale: float,
) -> np.ndarray:
    """The 11 diffusion parameters x0 = s * [u', v', w', h', l', p6] (..., 11) of a camera-frame box.

    u' = 2 u / W - 1, v' = 2 v / H - 1 (uv: projected centre, pixels), [w', h', l'] = 2 dims / max_dims - 1,
    p6 = 6D of the allocentric rotation (left as is); everything then times the signal scale s.
    ``image_size`` is (..., 2) = (W, H) in pixels; ``max_dims`` a scalar or (3,) in metres.
    """
    center = np.asarray(center, dtype=np.float64)
    wh = np.asarray(image_size, dtype=np.float64)
    uv = project_points(center, K)
    uv_n = 2.0 * uv / wh - 1.0
    dims_n = 2.0 * np.asarray(dims, dtype=np.float64) / np.asarray(max_dims, dtype=np.float64) - 1.0
    p6 = matrix_to_rotation_6d(egocentric_to_allocentric(R, uv, K))
    lead = np.broadcast_shapes(uv_n.shape[:-1], dims_n.shape[:-1], p6.shape[:-1])
    parts = [np.broadcast_to(x, lead + x.shape[-1:]) for x in (uv_n, dims_n, p6)]
    return scale * np.concatenate(parts, axis=-1)


def decode_box(
    params: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    image_size: np.ndarray,
    max_dims: float | np.ndarray,
    scale: float,
    min_dim: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`encode_box`: params (..., 11) and depth (...) m -> center (..., 3), dims (..., 3), R (..., 3, 3).

    The centre is depth * K^-1 [u, v, 1]; dims are clamped below at ``min_dim`` metres (only invalid predictions
    are affected); the 6D part is Gram-Schmidt decoded, so any 6 numbers give a proper rotation.
    """
    x = np.asarray(params, dtype=np.float64) / scale
    wh = np.asarray(image_size, dtype=np.float64)
    uv = (x[..., 0:2] + 1.0) / 2.0 * wh
    dims = np.maximum((x[..., 2:5] + 1.0) / 2.0 * np.asarray(max_dims, dtype=np.float64), min_dim)
    R = allocentric_to_egocentric(rotation_6d_to_matrix(x[..., 5:11]), uv, K)
    return unproject(uv, depth, K), dims, R


def box_to_2d(
    corners: np.ndarray, K: np.ndarray, image_size: np.ndarray, near: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """Projected 2D box of a 3D box, correct for boxes crossing the camera plane.

    corners (..., 8, 3) camera frame, metres; the box is clipped at the plane z = ``near`` (m) first, so no point
    behind the camera is projected. Returns ``(proj, trunc)``, each (..., 4) = (x1, y1, x2, y2) pixels: ``proj`` is
    the unclipped extent of the projection (Omni3D ``bbox2D_proj``), ``trunc`` the same clipped to the image
    [-0.5, W - 0.5] x [-0.5, H - 0.5] (``bbox2D_trunc``). Boxes wholly behind the near plane give NaN.
    """
    corners = np.asarray(corners, dtype=np.float64)
    wh = np.asarray(image_size, dtype=np.float64)
    lim_hi = np.concatenate([wh, wh], axis=-1) - 0.5
    if np.all(corners[..., 2] >= near):  # no box crosses the near plane: its corners are all there is to project
        uv = project_points(corners, np.asarray(K, dtype=np.float64)[..., None, :, :])
        proj = np.concatenate([uv.min(axis=-2), uv.max(axis=-2)], axis=-1)
        return proj, np.clip(proj, -0.5, lim_hi)
    a, b = corners[..., BOX_EDGES[:, 0], :], corners[..., BOX_EDGES[:, 1], :]  # (..., 12, 3)
    za, zb = a[..., 2], b[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (near - za) / (zb - za)
    crosses = (za - near) * (zb - near) < 0
    cut = a + np.where(crosses, t, 0.0)[..., None] * (b - a)
    # a cut point lies on the near plane by construction; say so exactly, since for a far-off box (coordinates of
    # 1e19 m) the interpolation rounds its z to 0
    cut[..., 2] = np.where(crosses, near, cut[..., 2])
    pts = np.concatenate([corners, cut], axis=-2)  # (..., 20, 3)
    valid = np.concatenate([corners[..., 2] >= near, crosses], axis=-1)
    safe = np.where(valid[..., None], pts, np.array([0.0, 0.0, 1.0]))
    uv = project_points(safe, np.asarray(K, dtype=np.float64)[..., None, :, :])
    lo = np.where(valid[..., None], uv, np.inf).min(axis=-2)
    hi = np.where(valid[..., None], uv, -np.inf).max(axis=-2)
    proj = np.concatenate([lo, hi], axis=-1)
    proj = np.where(valid.any(axis=-1)[..., None], proj, np.nan)
    trunc = np.clip(proj, -0.5, lim_hi)
    return proj, trunc
