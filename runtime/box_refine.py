"""Move a detector's 2D box onto the object the model saw, for a second prompt pass (numpy only).

A tight 2D box from a detector is a hint with errors: a few per cent of its size off in position and more in
size. The network reads its image features through that box (RoIs of the box and of a context box twice its
size), so a box off the object shows it the object off-centre and at the wrong scale, and the 3D box follows. Its
first prediction, though, also looks at the context, and its 3D box's projection says where it saw the object. The
sampler (:meth:`catfree3d.runtime.sampler.Sampler.predict_objects`) therefore prompts once, moves each tight box
towards the box that prediction implies, and prompts again with the boxes that moved: one step of the
iterative box refinement of two-stage 2D detectors (Cascade R-CNN).

The implied box is the chosen 3D box's projection clipped to the image (``bbox2D_trunc``), its width and height
scaled by ``tight_over_projected``: the model's box projects a little larger than the tight box it was prompted
with (a silhouette lies inside its box's projection), by a median factor the spec records. Two dead zones keep a
good box as it is: the centre moves only by the part of its offset beyond ``center_deadzone`` box sizes (at least
``center_deadzone_px`` px), and by ``center_weight`` of that; the width and height are clamped to within a factor
``exp(size_deadzone)`` of the implied box's. Every quantity is in pixels of the original image or a ratio, so the
step commutes with a change of metric scale.
"""

from __future__ import annotations

import numpy as np
from catfree3d.models_spec import RefineSpec
from catfree3d.runtime.geometry import box_to_2d


def refine_boxes(boxes: np.ndarray, corners: np.ndarray, K: np.ndarray, image_size: tuple[float, float],
                 spec: RefineSpec) -> tuple[np.ndarray, np.ndarray]:
    """Refined 2D boxes (N, 4) xyxy px and whether each moved (N,) bool.

    ``boxes`` (N, 4) xyxy px are the given 2D boxes, ``corners`` (N, 8, 3) m the 3D boxes predicted for them
    (camera frame), ``K`` (3, 3) and ``image_size`` (W, H) px the image's. A box whose 3D box has no projection in
    the image (wholly behind the camera) stays as it is."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    trunc = box_to_2d(np.asarray(corners, dtype=np.float64), K, np.asarray(image_size, dtype=np.float64))[1]
    centre, size = (boxes[:, :2] + boxes[:, 2:]) / 2.0, boxes[:, 2:] - boxes[:, :2]
    implied_centre = (trunc[:, :2] + trunc[:, 2:]) / 2.0
    implied_size = (trunc[:, 2:] - trunc[:, :2]) * np.asarray(spec.tight_over_projected, dtype=np.float64)
    valid = np.all(np.isfinite(trunc), axis=1) & np.all(implied_size > 0.0, axis=1)
    implied_centre = np.where(valid[:, None], implied_centre, centre)
    implied_size = np.where(valid[:, None], implied_size, size)
    offset = implied_centre - centre
    dead = np.maximum(spec.center_deadzone * size, spec.center_deadzone_px)
    beyond = np.maximum(np.abs(offset) - dead, 0.0)
    factor = np.exp(spec.size_deadzone)
    new_size = np.clip(size, implied_size / factor, implied_size * factor)
    moved = valid & (np.any(beyond > 0.0, axis=1) | np.any(new_size != size, axis=1))
    new_centre = centre + spec.center_weight * np.sign(offset) * beyond
    refined = np.concatenate([new_centre - new_size / 2.0, new_centre + new_size / 2.0], axis=1)
    return np.where(moved[:, None], refined, boxes), moved
