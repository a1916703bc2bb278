"""Fit a 3D box to the 2D box the user gave, where that box is a constraint (numpy only).

A 2D box is *tight* (the object's visible silhouette, as a 2D detector gives it: never exact), *projected* (the
extent of the eight projected corners of the object's 3D box, clipped to the image: the only 2D box of nuScenes in
Omni3D, and what KITTI's 2D boxes in Omni3D match to within a few pixels) or *exact* (tight and exact: an
annotator's box, a segmentation mask's extent, a dataset's GT box). The network does not know which kind it was
given, so the runtime moves the chosen box to meet the constraint:

- a projected box is an equality: the true box's corners project onto it, so every side is fitted both ways;
- an exact box is a lower bound: the silhouette lies inside the projection of the object's 3D box, so the
  projection must cover it, and a side is fitted only where the projection falls short of it (pushed outwards,
  never pulled in). On real photos the network's boxes are often too low for their 2D box (their projection falls
  short of the silhouette, mostly at the top and bottom); an exact box mends that. A detector's box is left alone: one
  too large by chance would make the 3D box grow.

The fit keeps the box's rotation, its footprint's aspect ratio w / l and its depth z, and solves for four numbers
per object: a scale of the footprint (w and l), ``exp(a)``, a scale of the height h, ``exp(b)``, and a shift of the
centre parallel to the image plane, ``(bx, by)`` box widths / heights (the 2D box back-projected at z). Four numbers
for the four sides of a box: the left and right sides mostly set the footprint, the top and bottom the height. Where
the network's height is off relative to its footprint (real cars it sees as too low), one scale of all three
dimensions could mend the one only by spoiling the other. The fit minimises, by damped Gauss-Newton, the gaps
between the projected corners' extent and the given box on each side that is not cut by the image border (sides
within ``BORDER_PX`` of the border say nothing about the object), each as a fraction of the box's longer side, plus
``PRIOR`` x (a, b, bx, by) so that a box with few free sides stays where the network put it. Every quantity is a
ratio, so the fit commutes with a change of metric scale. A step is taken only where it lowers the cost; a box with
a corner near or behind the camera plane is left as it is.
"""

from __future__ import annotations

import numpy as np
from catfree3d.runtime.geometry import box_corners

#: What a 2D box is: tight around the object's visible silhouette (a 2D detector's box, not fitted), the projection
#: of its 3D box clipped to the image (the 2D boxes of data labelled in 3D: nuScenes and KITTI in Omni3D), or tight
#: and exact (an annotator's box, a mask's extent, GT: the projection is made to cover it).
BOX_KINDS = ("tight", "projected", "exact")
#: A box side within this many pixels of the image border is cut by it, and not fitted.
BORDER_PX = 1.0
#: Weight of the pull towards the network's box, per unit of log-scale and of shift (in box sizes).
PRIOR = 0.05
#: Bounds of the fitted log-scale and shifts.
MAX_LOG_SCALE, MAX_SHIFT = 0.7, 0.5
#: Gauss-Newton iterations; finite-difference step of the Jacobian.
ITERATIONS, STEP = 12, 1e-5
#: Corners must stay this fraction of the centre's depth in front of the camera.
MIN_Z = 0.05


def sides_inside(boxes: np.ndarray, image_size: tuple[float, float] | np.ndarray) -> np.ndarray:
    """Which sides (..., 4) bool (x1, y1, x2, y2) of the boxes (..., 4) xyxy px lie inside the image of
    ``image_size`` (W, H) px, more than ``BORDER_PX`` from its border [-0.5, W - 0.5] x [-0.5, H - 0.5]."""
    boxes = np.asarray(boxes, dtype=np.float64)
    hi = np.asarray(image_size, dtype=np.float64) - 0.5 - BORDER_PX
    return np.concatenate([boxes[..., :2] > -0.5 + BORDER_PX, boxes[..., 2:] < hi], axis=-1)


def fit_to_2d_boxes(center: np.ndarray, dims: np.ndarray, R: np.ndarray, boxes: np.ndarray, K: np.ndarray,
                    image_size: tuple[float, float] | np.ndarray,
                    exact: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The centres (N, 3) m and dimensions (N, 3) [w, h, l] m of the boxes (camera frame, R (N, 3, 3) unchanged)
    moved so that their projected corners meet the 2D boxes (N, 4) xyxy px of the image of ``image_size`` (W, H)
    px with intrinsics K (3, 3): projected boxes, or where ``exact`` (N,) bool (None: none) exact tight boxes,
    which the projection must cover (only the sides it falls short of count). The centre keeps its depth z."""
    center = np.asarray(center, dtype=np.float64)
    dims = np.asarray(dims, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    boxes = np.asarray(boxes, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    n = len(center)
    if n == 0:
        return center.copy(), dims.copy()
    free = sides_inside(boxes, image_size)  # (N, 4): the sides the fit uses
    exact = np.zeros(n, dtype=bool) if exact is None else np.asarray(exact, dtype=bool)
    size = np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
    # one box width / height back-projected at the centre's depth, m: the unit of the shifts
    unit = center[:, 2:3] * np.stack([(boxes[:, 2] - boxes[:, 0]) / K[0, 0], (boxes[:, 3] - boxes[:, 1]) / K[1, 1]],
                                     axis=1)

    def moved(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        shift = np.concatenate([x[:, 2:] * unit, np.zeros((n, 1))], axis=1)
        return center + shift, dims * np.exp(x[:, [0, 1, 0]])

    def residuals(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, d = moved(x)
        corners = box_corners(c, d, R)  # (N, 8, 3)
        z = corners[..., 2]
        ok = np.all(z > MIN_Z * center[:, 2:3], axis=1)
        uv = corners @ K.T
        uv = uv[..., :2] / np.where(ok[:, None], z, 1.0)[..., None]
        extent = np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)  # (N, 4) xyxy
        gaps = (extent - boxes) / size[:, None]  # > 0: the projection starts (x1, y1) or ends (x2, y2) late
        short = np.concatenate([np.maximum(gaps[:, :2], 0.0), np.minimum(gaps[:, 2:], 0.0)], axis=1)
        gaps = np.where(free, np.where(exact[:, None], short, gaps), 0.0)
        return np.concatenate([gaps, PRIOR * x], axis=1), ok

    x = np.zeros((n, 4))
    damping = np.full(n, 1e-3)
    r, ok = residuals(x)
    usable = ok & free.any(axis=1)
    lim = np.array([MAX_LOG_SCALE, MAX_LOG_SCALE, MAX_SHIFT, MAX_SHIFT])
    for _ in range(ITERATIONS):
        J = np.stack([(residuals(x + STEP * np.eye(4)[k])[0] - r) / STEP for k in range(4)], axis=2)  # (N, 8, 4)
        JtJ = np.einsum("nri,nrj->nij", J, J) + damping[:, None, None] * np.eye(4)
        step = -np.linalg.solve(JtJ, np.einsum("nri,nr->ni", J, r)[..., None])[..., 0]
        trial = np.clip(x + step, -lim, lim)
        r_new, ok_new = residuals(trial)
        better = usable & ok_new & (np.sum(r_new ** 2, axis=1) < np.sum(r ** 2, axis=1))
        x = np.where(better[:, None], trial, x)
        r = np.where(better[:, None], r_new, r)
        damping = np.where(better, damping * 0.3, damping * 10.0)
    return moved(x)
