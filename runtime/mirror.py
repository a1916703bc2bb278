"""The horizontal mirror of an image and of everything given or predicted in it (numpy).

Mirroring maps pixel u to W - 1 - u (pixel centres at integers), the camera x axis to -x and the principal point
cx to W - 1 - cx. A box's corner set maps to its mirror image when R -> diag(-1, 1, 1) R diag(1, 1, -1) (Omni3D's
rule: one object axis flips too, so R stays a proper rotation); the dimensions [w, h, l] stay as they are. Every
map here is its own inverse. Training mirrors its images with these maps (``catfree3d.export.batches``), and the
sampler's mirrored view (:mod:`catfree3d.runtime.sampler`, ``sampling.mirror`` in the spec) predicts in the
mirrored image and maps the boxes back. The mirrored image's letterboxed input is the letterboxed image's content
mirrored in place (:func:`mirror_input`): resizing and mirroring commute under the pixel-centre convention, and no
full-size copy of the image is made.
"""

from __future__ import annotations

import cv2
import numpy as np

_FLIP_CAMERA = np.diag([-1.0, 1.0, 1.0])
_FLIP_OBJECT = np.diag([1.0, 1.0, -1.0])


def mirror_input(padded: np.ndarray, resized_size: tuple[int, int]) -> np.ndarray:
    """The letterboxed image (H_in, W_in, C) of the mirrored image from that of the image, whose content fills the
    top-left ``resized_size`` (w, h) px (padding below and to the right): the content mirrored in place, the
    padding kept; a new C-contiguous array of the same dtype."""
    w, h = resized_size
    out = np.empty_like(padded, order="C")
    out[:h, :w] = cv2.flip(padded[:h, :w], 1)  # far faster than numpy's reversed slice of (h, w, 3) uint8
    out[:h, w:] = padded[:h, w:]
    out[h:] = padded[h:]
    return out


def mirror_boxes(boxes: np.ndarray, width: float) -> np.ndarray:
    """Boxes (..., 4) xyxy px of an image ``width`` px wide, in the mirrored image."""
    boxes = np.asarray(boxes, dtype=np.float64)
    return np.stack([width - 1 - boxes[..., 2], boxes[..., 1], width - 1 - boxes[..., 0], boxes[..., 3]], axis=-1)


def mirror_K(K: np.ndarray, width: float) -> np.ndarray:
    """The intrinsics (3, 3) of the mirrored image: cx -> W - 1 - cx and the skew negated."""
    out = np.array(K, dtype=np.float64)
    out[0, 2] = width - 1 - out[0, 2]
    out[0, 1] = -out[0, 1]
    return out


def mirror_poses(center: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame box centres (..., 3) m and rotations (..., 3, 3) in the mirrored camera."""
    return np.asarray(center, dtype=np.float64) * np.array([-1.0, 1.0, 1.0]), _FLIP_CAMERA @ R @ _FLIP_OBJECT
