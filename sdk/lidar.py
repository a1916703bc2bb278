"""A LiDAR's points as a depth map: what ``predict --depth-map`` / ``Detector3D.predict(depth_map=)`` read.

A driving rig's scanner gives 3D points, not a map. :func:`depth_map_from_points` projects them into the camera's
image (the camera frame: x right, y down, z forward, metres; ``T_cam_from_lidar`` moves the scanner's points there
first) and keeps, at each pixel, the nearest point's camera z: the metric depth map a sparse read takes (a few per
cent of the pixels; the rest NaN, no depth). A box whose central region holds no return then reads the returns of the
whole box, and a box with none needs its own depth (``catfree3d.inputs.depths_from_map``). Read over each object's
mask (``masks=``) the returns are the object's own, not the background's seen past its edges.
"""

from __future__ import annotations

import numpy as np
from catfree3d.errors import InputError
from catfree3d.inputs import check_K, real_array
from catfree3d.runtime.geometry import project_points

#: Points closer to the camera plane than this (metres) are dropped: behind the camera or at its centre.
MIN_Z_M = 0.05


def depth_map_from_points(points: np.ndarray, K: np.ndarray, size: tuple[int, int],
                          T_cam_from_lidar: np.ndarray | None = None) -> np.ndarray:
    """The depth map (H, W) float64 m of an image of ``size`` (W, H) px with intrinsics ``K`` (3, 3): at each pixel
    that a point of ``points`` (N, 3) m projects into (the pixel whose centre is nearest), the camera z of the
    nearest such point; NaN elsewhere. ``points`` are in the camera frame, or in the scanner's with
    ``T_cam_from_lidar`` (4, 4), the rigid transform from the scanner's frame to the camera's. Points with z below
    MIN_Z_M or outside the image are dropped. InputError for a wrong shape, a non-finite value or a bad size."""
    pts = real_array(points, "points", max_ndim=2)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"points: expected an (N, 3) array of x, y, z metres, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InputError("points: every coordinate must be finite")
    width, height = size
    if not (isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0):
        raise InputError(f"size: expected (width, height) in whole pixels > 0, got {size!r}")
    K = check_K(K)
    if T_cam_from_lidar is not None:
        T = real_array(T_cam_from_lidar, "T_cam_from_lidar", max_ndim=2)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)) or not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
            raise InputError(f"T_cam_from_lidar: expected a (4, 4) rigid transform with last row 0 0 0 1, got "
                             f"shape {T.shape}")
        pts = pts @ T[:3, :3].T + T[:3, 3]
    pts = pts[pts[:, 2] >= MIN_Z_M]
    u, v = np.rint(project_points(pts, K)).T
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    z, flat = pts[inside, 2], (v[inside] * width + u[inside]).astype(np.int64)
    nearest = np.full(width * height, np.inf)
    np.minimum.at(nearest, flat, z)
    return np.where(np.isfinite(nearest), nearest, np.nan).reshape(height, width)
