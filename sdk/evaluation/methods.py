"""The methods the evaluation compares: the model (runtime Pipeline), the paper's Unprojection baseline, a blind
camera-aligned cube, and GT.

A method maps the prompts of one image (2D boxes, depths, and whether each depth is of the visible surface) to 3D
boxes (corners (N, 8, 3), camera frame, metres) and a confidence per box (N,) in [0, 1], used by AP3D to rank
detections.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from catfree3d.evaluation.context import ImageContext
from catfree3d.runtime.geometry import box_corners, unproject

METHODS = ("model", "unprojection", "cube", "gt")


@dataclass
class MethodOutput:
    """Predicted corners (N, 8, 3) m, camera frame, and confidences (N,) in [0, 1]."""

    corners: np.ndarray
    confidence: np.ndarray


class Method(Protocol):
    """A 3D box estimator under evaluation."""

    name: str
    #: Whether predictions depend on the seed (stochastic sampling); deterministic methods run one seed.
    stochastic: bool

    def predict(self, ctx: ImageContext, boxes: np.ndarray, depths: np.ndarray, surface: np.ndarray,
                box_kinds: np.ndarray, seed: int) -> MethodOutput:
        """Boxes for the prompts ``boxes`` (N, 4) xyxy px and ``depths`` (N,) m of the image ``ctx``; ``surface``
        (N,) bool marks depths measured on the visible surface (a depth map) rather than at the box centre,
        ``box_kinds`` (N,) str what the boxes are (:data:`catfree3d.runtime.box_fit.BOX_KINDS`, ``--box-kind``)."""
        ...


class GroundTruthMethod:
    """Returns the GT boxes themselves (IoU 1, NHD 0): checks the evaluation's plumbing end to end."""

    name = "gt"
    stochastic = False

    def predict(self, ctx: ImageContext, boxes: np.ndarray, depths: np.ndarray, surface: np.ndarray,
                box_kinds: np.ndarray, seed: int) -> MethodOutput:
        """The GT corners of ``ctx``'s evaluated objects, confidence 1."""
        return MethodOutput(ctx.gt_corners.copy(), np.ones(len(ctx.gt_corners)))


class UnprojectionMethod:
    """The paper's Unprojection baseline (Sec. 5.2 and supplementary Fig. "Unprojection Baseline").

    The 2D box prompt is back-projected at the prompt depth z with the focal lengths: centre
    ``z K^-1 [u_c, v_c, 1]`` (u_c, v_c the 2D box centre), extent along camera x ``w2d z / fx`` and along camera
    y ``h2d z / fy``; the orientation is the camera's (R = I); the extent along camera z is the GT box's extent
    along z (max minus min of its corners' z). In our [w, h, l] convention with R = I: l = x-extent,
    h = y-extent, w = z-extent.
    """

    name = "unprojection"
    stochastic = False

    def predict(self, ctx: ImageContext, boxes: np.ndarray, depths: np.ndarray, surface: np.ndarray,
                box_kinds: np.ndarray, seed: int) -> MethodOutput:
        """Back-projected, camera-aligned boxes for the prompts; confidence 1."""
        z = ctx.gt_corners[..., 2]
        return _camera_aligned(ctx, boxes, depths, z.max(axis=-1) - z.min(axis=-1))


class BlindCubeMethod:
    """A blind baseline that knows only what the model knows: the 2D box back-projected at the prompt depth,
    camera-aligned (R = I), with an extent along camera z equal to its extent along x (its width).

    Unlike Unprojection it takes nothing from the GT box; a model that cannot beat it has learnt no 3D shape. The
    prompt depth is taken as the centre's whatever its kind (the cube does not know a surface from a centre)."""

    name = "cube"
    stochastic = False

    def predict(self, ctx: ImageContext, boxes: np.ndarray, depths: np.ndarray, surface: np.ndarray,
                box_kinds: np.ndarray, seed: int) -> MethodOutput:
        """Camera-aligned boxes as deep as they are wide; confidence 1."""
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        depths = np.asarray(depths, dtype=np.float64).reshape(-1)
        return _camera_aligned(ctx, boxes, depths, (boxes[:, 2] - boxes[:, 0]) * depths / ctx.record.K[0, 0])


def _camera_aligned(ctx: ImageContext, boxes: np.ndarray, depths: np.ndarray, z_extent: np.ndarray) -> MethodOutput:
    """The 2D boxes (N, 4) px back-projected at ``depths`` (N,) m: centre ``z K^-1 [u_c, v_c, 1]``, extents
    ``w2d z / fx`` (camera x) and ``h2d z / fy`` (camera y), ``z_extent`` (N,) m along camera z, R = I."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    depths = np.asarray(depths, dtype=np.float64).reshape(-1)
    K = ctx.record.K
    centre_px = np.stack([(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2], axis=1)
    centre = unproject(centre_px, depths, K)
    x_extent = (boxes[:, 2] - boxes[:, 0]) * depths / K[0, 0]
    y_extent = (boxes[:, 3] - boxes[:, 1]) * depths / K[1, 1]
    dims = np.stack([z_extent, y_extent, x_extent], axis=1)  # [w, h, l] with R = I: l on x, h on y, w on z
    R = np.broadcast_to(np.eye(3), (len(boxes), 3, 3))
    return MethodOutput(box_corners(centre, dims, R), np.ones(len(boxes)))
