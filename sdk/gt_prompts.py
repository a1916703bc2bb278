"""The one 2D-box rule for ground-truth prompts, shared by ``catfree3d predict`` (an Omni3D boxes file),
training and evaluation.

An annotated object is prompted with ``bbox2D_tight`` where the annotation has one; else ``bbox2D_proj`` clipped
to the image [-0.5, W - 0.5] x [-0.5, H - 0.5] (Omni3D's ``bbox2D_trunc`` definition); else the same computed
from the 3D corners ``bbox3D_cam`` and K. ``bbox2D_trunc`` itself is never read: it is derived data, and a file's
own copy may be stale. The source is named per object (:data:`BOX_SOURCES`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from catfree3d.runtime.geometry import box_corners, box_to_2d

if TYPE_CHECKING:
    from catfree3d.data import Object3D

#: Names of the 2D box sources, in order of preference.
BOX_SOURCES = ("tight", "proj_clipped", "computed")


def prompt_box_2d(
    tight: np.ndarray, proj: np.ndarray, corners: np.ndarray | None, K: np.ndarray | None,
    size: tuple[int, int] | None,
) -> tuple[np.ndarray, str] | None:
    """The GT 2D prompt box (4,) xyxy px and its source (one of :data:`BOX_SOURCES`) from an annotation's
    ``tight`` and ``proj`` boxes (4,) px (NaN where absent), its 3D corners (8, 3) m camera frame, K (3, 3) and
    the image ``size`` (W, H) px (each None where absent); None when nothing gives a box."""
    if np.all(np.isfinite(tight)):
        return np.array(tight, dtype=np.float64), "tight"
    if size is None:
        return None
    if np.all(np.isfinite(proj)):
        W, H = size
        hi = np.array([W, H, W, H], dtype=np.float64) - 0.5
        return np.clip(proj, -0.5, hi), "proj_clipped"
    if corners is None or K is None:
        return None
    _, trunc = box_to_2d(corners, K, np.array(size, dtype=np.float64))
    return trunc, "computed"


def gt_box_2d(obj: Object3D, K: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, str]:
    """The GT 2D prompt box (4,) xyxy px of a loaded object and its source (:func:`prompt_box_2d`)."""
    box = prompt_box_2d(obj.bbox2D_tight, obj.bbox2D_proj, obj.bbox3D_cam, K, size)
    assert box is not None  # a loaded object always has its 3D corners
    return box


def projected_box_2d(obj: Object3D, K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The object's projected 3D box clipped to the image (4,) xyxy px (:func:`prompt_box_2d` without the tight
    box): the 2D box of datasets labelled in 3D alone."""
    box = prompt_box_2d(np.full(4, np.nan), obj.bbox2D_proj, obj.bbox3D_cam, K, size)
    assert box is not None  # a loaded object always has its 3D corners
    return box[0]


def gt_corners(obj: Object3D) -> np.ndarray:
    """The GT corners (8, 3) m rebuilt from the object's centre, dims and R (made exactly orthonormal)."""
    U, _, Vt = np.linalg.svd(obj.R_cam)
    return box_corners(obj.center_cam, obj.dimensions, U @ Vt)
