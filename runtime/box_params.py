"""Box parameters <-> camera-frame boxes, for each box-parameter encoding a spec may name (numpy).

A box is diffused as a vector ``x0`` whose layout the spec's ``box_params`` section gives. Two encodings exist:

``absolute`` (spec format 1, the paper's Sec. 3.1; 11 numbers)
    x0 = s [2u/W - 1, 2v/H - 1, 2w/m - 1, 2h/m - 1, 2l/m - 1, p6] with (u, v) the projected 3D centre in pixels,
    m = ``max_dims`` metres, p6 the allocentric 6D rotation. The centre is ``depth * K^-1 [u, v, 1]``.

``relative`` (spec format 2; 12 numbers, scale-equivariant)
    x0 = s [2u/W - 1, 2v/H - 1, log(w/r)/L, log(h/r)/L, log(l/r)/L, p6, dz] with the reference size
    ``r = z sqrt(bw bh / (fx fy))`` (the geometric mean of the 2D box back-projected at the prompt depth z, metres),
    ``L = log_dims_range`` and ``dz = (z_centre - z) / r``: the offset along the optical axis from the prompt
    depth to the box centre, in reference sizes. A *centre* prompt (the depth is the centre's) decodes with
    dz = 0 whatever the network says, so a centre depth is never shifted; a *surface* prompt (the visible
    surface, as a depth map measures it) decodes at ``z + dz r``. The centre is ``z_centre K^-1 [u, v, 1]``.
    Scaling the scene (every depth, hence r) by k scales centre and dims by k and leaves x0 unchanged.

Shapes: ``params`` (..., P) with leading shape (N,) or (N, S) (S proposals per object); the per-object prompt
arrays (boxes (N, 4) xyxy px of the original image, depth (N,) m, surface (N,) bool) broadcast along S.
``K`` (3, 3) or (N, 3, 3); ``image_size`` (W, H) or (N, 2) pixels.
"""

from __future__ import annotations

import numpy as np

from catfree3d.models_spec import BoxParamSpec
from catfree3d.runtime.geometry import (
    allocentric_to_egocentric,
    egocentric_to_allocentric,
    matrix_to_rotation_6d,
    project_points,
    rotation_6d_to_matrix,
    unproject,
)

#: Smallest reference size (m) and 2D box side (px) used inside logs and square roots.
_SIZE_FLOOR = 1e-6


def reference_size(boxes: np.ndarray, depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """r (N,) metres: z * sqrt(bw * bh / (fx * fy)) for boxes (N, 4) xyxy px, depth (N,) m, K (3, 3) or (N, 3, 3)."""
    boxes = np.asarray(boxes, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    bw = np.maximum(boxes[..., 2] - boxes[..., 0], _SIZE_FLOOR)
    bh = np.maximum(boxes[..., 3] - boxes[..., 1], _SIZE_FLOOR)
    return np.asarray(depth, dtype=np.float64) * np.sqrt(bw * bh / (K[..., 0, 0] * K[..., 1, 1]))


def _expand(values: np.ndarray, lead: tuple[int, ...]) -> np.ndarray:
    """Per-object values (N, ...) broadcast to the params' leading shape (N,) or (N, S)."""
    values = np.asarray(values)
    extra = len(lead) - 1
    return values.reshape(values.shape[:1] + (1,) * extra + values.shape[1:])


def encode(bp: BoxParamSpec, center: np.ndarray, dims: np.ndarray, R: np.ndarray, boxes: np.ndarray,
           depth: np.ndarray, surface: np.ndarray, K: np.ndarray, image_size: np.ndarray) -> np.ndarray:
    """x0 (N, P) of camera-frame boxes: center (N, 3) m, dims (N, 3) [w, h, l] m, R (N, 3, 3), with the prompts
    the model is given: boxes (N, 4) px, depth (N,) m, surface (N,) bool (depth measured on the visible surface)."""
    center = np.asarray(center, dtype=np.float64)
    wh = np.asarray(image_size, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    uv = project_points(center, K)
    uv_n = 2.0 * uv / wh - 1.0
    p6 = matrix_to_rotation_6d(egocentric_to_allocentric(R, uv, K))
    dims = np.asarray(dims, dtype=np.float64)
    if bp.encoding == "absolute":
        dims_n = 2.0 * dims / np.asarray(bp.max_dims, dtype=np.float64) - 1.0
        return bp.scale * np.concatenate([uv_n, dims_n, p6], axis=-1)
    r = reference_size(boxes, depth, K)
    dims_n = np.log(np.maximum(dims, bp.min_dim) / r[:, None]) / bp.log_dims_range
    dz = np.where(np.asarray(surface, dtype=bool), (center[:, 2] - np.asarray(depth, dtype=np.float64)) / r, 0.0)
    return bp.scale * np.concatenate([uv_n, dims_n, p6, dz[:, None]], axis=-1)


def decode(bp: BoxParamSpec, params: np.ndarray, boxes: np.ndarray, depth: np.ndarray, surface: np.ndarray,
           K: np.ndarray, image_size: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`encode`: params (N, [S,] P) -> center (..., 3) m, dims (..., 3) [w, h, l] m, R (..., 3, 3).

    Dims are clamped below at ``min_dim`` m; any 6 numbers decode to a proper rotation (Gram-Schmidt).
    """
    x = np.asarray(params, dtype=np.float64) / bp.scale
    lead = x.shape[:-1]
    K = np.asarray(K, dtype=np.float64)
    Kx = _expand(K, lead) if K.ndim == 3 else K
    wh = np.asarray(image_size, dtype=np.float64)
    wh = _expand(wh, lead) if wh.ndim == 2 else wh
    uv = (x[..., 0:2] + 1.0) / 2.0 * wh
    R = allocentric_to_egocentric(rotation_6d_to_matrix(x[..., 5:11]), uv, Kx)
    z = _expand(np.asarray(depth, dtype=np.float64), lead)
    if bp.encoding == "absolute":
        dims = np.maximum((x[..., 2:5] + 1.0) / 2.0 * np.asarray(bp.max_dims, dtype=np.float64), bp.min_dim)
        return unproject(uv, np.broadcast_to(z, lead), Kx), dims, R
    r = _expand(reference_size(boxes, depth, K), lead)
    dims = np.maximum(r[..., None] * np.exp(np.clip(x[..., 2:5] * bp.log_dims_range, -30.0, 30.0)), bp.min_dim)
    shift = np.where(_expand(np.asarray(surface, dtype=bool), lead), x[..., 11] * r, 0.0)
    z_centre = np.maximum(z + shift, 0.5 * z)  # a centre never lies closer than half the surface depth
    return unproject(uv, z_centre, Kx), dims, R
