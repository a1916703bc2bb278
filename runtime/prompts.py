"""The 9-number prompt vector of an object (numpy), fields and frames as in the spec's ``prompt`` section.

All numbers are in the ORIGINAL image frame (not the letterboxed backbone input), so the prompt does not change
when the image is resized. With box centre (cx, cy), size (bw, bh) in pixels, depth z in metres and the
intrinsics K (fx, fy, cx0, cy0), the fields are

    u2d = 2 cx / W - 1,  v2d = 2 cy / H - 1,  w2d = bw / W,  h2d = bh / H,
    w3d = bw z / fx,  h3d = bh z / fy (metres, the paper's unprojected box size),  z,
    ray_x = (cx - cx0) / fx,  ray_y = (cy - cy0) / fy.

The torch twin used in training is ``catfree3d.export.torch_geometry.make_prompt``; a test keeps them equal.
"""

from __future__ import annotations

import numpy as np

from catfree3d.runtime.errors import InputError

#: Number of prompt fields (spec ``prompt.fields``).
PROMPT_SIZE = 9


def make_prompt(boxes_xyxy: np.ndarray, depth: np.ndarray, K: np.ndarray, image_size: tuple[float, float]) -> np.ndarray:
    """Prompt vectors (N, 9) float32 from boxes (N, 4) xyxy px, depths (N,) m, K (3, 3) and image_size (W, H) px."""
    boxes = np.asarray(boxes_xyxy, dtype=np.float64)
    z = np.asarray(depth, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise InputError(f"boxes must have shape (N, 4), got {boxes.shape}")
    if z.shape != (boxes.shape[0],):
        raise InputError(f"depths must have shape ({boxes.shape[0]},), got {z.shape}")
    if K.shape != (3, 3):
        raise InputError(f"K must have shape (3, 3), got {K.shape}")
    W, H = float(image_size[0]), float(image_size[1])
    fx, fy, cx0, cy0 = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    cx = (boxes[:, 0] + boxes[:, 2]) / 2.0
    cy = (boxes[:, 1] + boxes[:, 3]) / 2.0
    bw = boxes[:, 2] - boxes[:, 0]
    bh = boxes[:, 3] - boxes[:, 1]
    fields = [2.0 * cx / W - 1.0, 2.0 * cy / H - 1.0, bw / W, bh / H, bw * z / fx, bh * z / fy, z,
              (cx - cx0) / fx, (cy - cy0) / fy]
    return np.stack(fields, axis=-1).astype(np.float32)
