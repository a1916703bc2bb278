"""Surface-depth prompts from depth maps, as a user with an RGB-D sensor or a metric depth network has them.

The rule is the one ``catfree3d predict --depth-map`` applies (:func:`catfree3d.inputs.depths_from_map`): the
bundle's :class:`~catfree3d.models_spec.DepthMapRule`, a percentile of the valid depths (finite, > 0) over the
pixels of a central region of the 2D box. It measures the visible surface, which lies in front of the box centre;
models of spec format 2 take it as a ``surface`` prompt.

An object's own visible pixels say more than its box does: an open or thin object (a chair, a street lamp) shows
the background through its box's central region. For synthetic data, where the GT 3D box is known,
:func:`masked_surface_depths` reads the depth over an ideal segmentation mask instead (what a segmenting
detector's mask gives a user): the box's pixels whose depth-map point lies inside the GT 3D box.
"""

from __future__ import annotations

import numpy as np

from catfree3d.data import ImageRecord, Object3D
from catfree3d.errors import InputError
from catfree3d.inputs import load_depth_map, map_depths
from catfree3d.masks import erode_mask, masked_reads
from catfree3d.models_spec import DepthMapRule
from catfree3d.runtime.geometry import unproject
from catfree3d.runtime.prompts import SPREAD_WIDTH

#: The GT 3D box grows by this fraction of each side, and by MASK_SLACK metres (the map's quantisation, the render's
#: edges), to hold the object's visible pixels.
MASK_MARGIN = 0.05
MASK_SLACK = 0.02


def record_depth_map(record: ImageRecord) -> np.ndarray | None:
    """The metric depth map (H, W) m of a dataset image (NaN = no depth), or None when it has none."""
    if record.depth_path is None:
        return None
    return load_depth_map(record.depth_path, (record.width, record.height),
                          scale=getattr(record, "depth_scale", None))


def surface_depths(depth_map: np.ndarray | None, boxes: np.ndarray,
                   rule: DepthMapRule) -> tuple[np.ndarray, np.ndarray]:
    """Per-box surface depth (N,) m by the depth-map ``rule`` and the spread of the box's depths around it (N,
    SPREAD_WIDTH) (the prompt's ``dq`` and ``dn`` fields); NaN where the rule's region of the box holds no valid
    depth (or there is no map). ``boxes`` (N, 4) xyxy px of the map's image."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    out, spread = np.full(len(boxes), np.nan), np.full((len(boxes), SPREAD_WIDTH), np.nan)
    if depth_map is None:
        return out, spread
    for k, box in enumerate(boxes):
        try:
            z, s = map_depths(depth_map, box[None], rule=rule)
            out[k], spread[k] = z[0], s[0]
        except InputError:
            pass
    return out, spread


def visible_pixels(depth_box: np.ndarray, origin: tuple[int, int], K: np.ndarray, obj: Object3D) -> np.ndarray:
    """Which pixels (h, w) bool of ``depth_box`` have a back-projected point inside ``obj``'s GT 3D box grown by
    MASK_MARGIN and MASK_SLACK: the object's own visible pixels there (its ideal mask). ``depth_box`` (h, w) m is
    a cut of a depth map (NaN = no depth) whose pixel (0, 0) is the image's column, row ``origin``; ``K`` (3, 3)."""
    inside = np.zeros(depth_box.shape, dtype=bool)
    rows, cols = np.nonzero(np.isfinite(depth_box))
    z = depth_box[rows, cols]
    uv = np.stack([cols + origin[0], rows + origin[1]], axis=1).astype(np.float64)
    local = (unproject(uv, z, K) - obj.center_cam) @ obj.R_cam  # object frame: l on x, h on y, w on z
    w, h, l = obj.dimensions
    half = np.array([l, h, w]) * (1.0 + MASK_MARGIN) / 2.0 + MASK_SLACK
    inside[rows, cols] = np.all(np.abs(local) <= half, axis=1)
    return inside


def visible_depths(depth_box: np.ndarray, origin: tuple[int, int], K: np.ndarray, obj: Object3D) -> np.ndarray:
    """The depths (n,) m of :func:`visible_pixels` of ``depth_box``."""
    return depth_box[visible_pixels(depth_box, origin, K, obj)]


def masked_surface_depths(depth_map: np.ndarray | None, boxes: np.ndarray, rule: DepthMapRule, K: np.ndarray,
                          objects: list[Object3D], exact_map: np.ndarray | None = None,
                          erode_px: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """:func:`surface_depths`, but read over each object's ideal mask: where box k (N, 4) xyxy px holds a visible
    pixel of ``objects[k]`` (:func:`visible_pixels`), :func:`catfree3d.masks.masked_read` of those pixels' depths
    (as ``predict`` reads a caller's mask); elsewhere the ``rule``'s read, as for a caller without that mask.
    ``exact_map`` (H, W) m: the exact map of which ``depth_map`` is a degraded copy
    (:mod:`catfree3d.depth_degrade`); the masks come from it, as a segmenter's come from the image, not from the
    depth (default: ``depth_map`` itself). ``erode_px``: each mask is first eroded by that many pixels (a square
    of side 2 ``erode_px`` + 1; outside the box counts as outside the mask), as a caller reading a smeared or
    misaligned map erodes a segmenter's masks (:func:`catfree3d.masks.erode_mask`, as ``predict --mask-erode``); a mask
    that erosion would empty is kept whole."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if depth_map is None:
        return surface_depths(None, boxes, rule)
    exact = depth_map if exact_map is None else exact_map

    def fallback(k: int) -> tuple[float, np.ndarray]:  # no visible pixel: the rule's read, as without a mask
        (z,), (spread,) = surface_depths(depth_map, boxes[k][None], rule)
        return z, spread

    def select(k: int, patch: np.ndarray, origin: tuple[int, int]) -> np.ndarray:
        (c0, r0), (h, w) = origin, patch.shape
        mask = erode_mask(visible_pixels(exact[r0:r0 + h, c0:c0 + w], origin, K, objects[k]), erode_px)
        return patch[mask & np.isfinite(patch)]

    return masked_reads(depth_map, boxes, select, fallback)
