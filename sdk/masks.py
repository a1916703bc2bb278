"""Instance masks as depth-map selectors: a segmenting detector's mask says which of a box's pixels are the object's.

A box's depth-map read by the bundle's rule (:func:`catfree3d.inputs.depths_from_map`) takes the central region of
the box, where an open or thin object (a chair, a street lamp, a bicycle) shows the background. With the object's
mask the read takes the MASK_PERCENTILE of the valid depths (finite, > 0) of the box's pixels inside the mask, and
flags it (the prompt field ``masked``), so that a model trained on both reads knows which one it got; a box whose
mask holds no valid depth falls back to the rule's read, unflagged.

Masks come as an (N, H, W) array, one per box in box order (bool, or numbers in [0, 1] thresholded at 0.5, as
Mask R-CNN, YOLO-seg and SAM give them at the image's size), or as an (H, W) integer label image where label k + 1
marks box k and 0 marks no object (an instance PNG); as an array, a ``.npy`` file or a PNG (8- or 16-bit, single
channel). Pixels: the image's (W, H), the depth map's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from catfree3d.errors import InputError
from catfree3d.inputs import (
    MAX_DEPTH_MAP_BYTES,
    PathLike,
    check_sized_header,
    depth_region,
    map_depths,
    read_file_bytes,
)
from catfree3d.models_spec import DepthMapRule
from catfree3d.runtime.prompts import SPREAD_WIDTH, box_depth_context

#: The percentile of a mask's depths that a masked read takes: over the object's own pixels the median lies
#: closest to the centre (benchmarks/surface_rule.py).
MASK_PERCENTILE = 50.0
#: The most pixels a mask read may erode its masks by (``predict --mask-erode``, ``eval --mask-erode``, the training
#: option ``mask_erode_px``).
MAX_ERODE_PX = 50


def check_erode_px(erode_px: int, name: str) -> int:
    """``erode_px`` checked as a whole number of pixels in 0..MAX_ERODE_PX; InputError naming ``name`` otherwise."""
    if isinstance(erode_px, bool) or not isinstance(erode_px, (int, np.integer)) or \
            not 0 <= erode_px <= MAX_ERODE_PX:
        raise InputError(f"{name}: must be a whole number of pixels in 0..{MAX_ERODE_PX}, got {erode_px!r}")
    return int(erode_px)


def erode_mask(mask: np.ndarray, erode_px: int) -> np.ndarray:
    """A box's cut of a mask (h, w) bool eroded by ``erode_px`` pixels (a square of side 2 ``erode_px`` + 1;
    outside the cut counts as outside the mask), as a caller reading a smeared or misaligned depth map leaves out
    the mask's border pixels; a mask that erosion would empty is kept whole."""
    if erode_px <= 0 or not mask.any():
        return mask
    import cv2

    kernel = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
    core = cv2.erode(mask.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    return core if core.any() else mask


def check_masks_header(path: PathLike, image_size: tuple[int, int], n_boxes: int) -> None:
    """Check a mask file's suffix, byte limit and size against the image's (W, H) from its header alone, and for an
    (N, H, W) ``.npy`` one mask per box of ``n_boxes`` (a label image's labels are checked when it is read)."""

    def npy_size(p: Path, shape: tuple[int, ...]) -> tuple[int, int]:
        if len(shape) not in (2, 3):
            raise InputError(f"{p}: masks must be an (N, H, W) array or an (H, W) label image, got shape {shape}")
        if len(shape) == 3 and shape[0] != n_boxes:
            raise InputError(f"{p}: expected one mask per box ({n_boxes}), got {shape[0]}")
        return shape[-1], shape[-2]

    check_sized_header(path, image_size, "mask", "biuf", npy_size,
                       "masks must be .npy ((N, H, W) or an (H, W) label image) or a label .png")


def load_masks(masks: PathLike | np.ndarray, n_boxes: int, image_size: tuple[int, int],
               name: str = "masks") -> np.ndarray:
    """The masks (N, H, W) bool of ``n_boxes`` boxes of an image of ``image_size`` (W, H) from an array or a file
    (module docstring); InputError names ``name`` (or the file) and the problem."""
    if not isinstance(masks, np.ndarray):
        check_masks_header(masks, image_size, n_boxes)
        name = str(masks)
        masks = _read_mask_file(Path(masks))
    width, height = image_size
    if masks.shape[-2:] != (height, width) or masks.ndim not in (2, 3):
        raise InputError(f"{name}: expected ({n_boxes}, {height}, {width}) masks or a ({height}, {width}) label "
                         f"image, got shape {masks.shape}")
    if masks.ndim == 2:
        if not np.issubdtype(masks.dtype, np.integer):
            raise InputError(f"{name}: an (H, W) label image must be integers (k + 1 = box k), got {masks.dtype}")
        top = int(masks.max(initial=0))
        if int(masks.min(initial=0)) < 0 or top > n_boxes:
            raise InputError(f"{name}: labels must lie in 0..{n_boxes} (k + 1 = box k of {n_boxes}), got up to "
                             f"{top}")
        return masks[None] == np.arange(1, n_boxes + 1)[:, None, None]
    if len(masks) != n_boxes:
        raise InputError(f"{name}: expected one mask per box ({n_boxes}), got {len(masks)}")
    if masks.dtype == bool:
        return masks
    if not (np.issubdtype(masks.dtype, np.floating) or np.issubdtype(masks.dtype, np.integer)):
        raise InputError(f"{name}: masks must be bool or numbers in [0, 1], got {masks.dtype}")
    if masks.size and not (np.all(np.isfinite(masks)) and masks.min() >= 0 and masks.max() <= 1):
        raise InputError(f"{name}: mask values must lie in [0, 1] (bool, 0/1 or probabilities)")
    return masks > 0.5


def _read_mask_file(p: Path) -> np.ndarray:
    """The raw array of a mask file whose header :func:`check_masks_header` accepted."""
    if p.suffix.lower() == ".png":
        import cv2

        raw = cv2.imdecode(np.frombuffer(read_file_bytes(p, MAX_DEPTH_MAP_BYTES, "mask"), dtype=np.uint8),
                           cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise InputError(f"{p}: not a decodable PNG")
        if raw.ndim != 2:
            raise InputError(f"{p}: a label PNG must be single-channel (8- or 16-bit), got shape {raw.shape}")
        return raw
    try:
        return np.load(p, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise InputError(f"{p}: not a readable .npy array ({exc})") from None


def masked_read(patch: np.ndarray, selected: np.ndarray) -> tuple[float, np.ndarray] | None:
    """The masked read of one box: the MASK_PERCENTILE of the ``selected`` depths (n,) m (the object's pixels of the
    box) and the spread (SPREAD_WIDTH,) of the whole box ``patch`` (h, w) m around it, flagged masked; None when
    no depth is selected."""
    if selected.size == 0:
        return None
    z = float(np.percentile(selected, MASK_PERCENTILE))
    return z, box_depth_context(patch, z, masked=True)


def masked_reads(
    depth_map: np.ndarray, boxes: np.ndarray,
    select: Callable[[int, np.ndarray, tuple[int, int]], np.ndarray],
    fallback: Callable[[int], tuple[float, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray]:
    """Per-box surface depths (N,) m and spreads (N, SPREAD_WIDTH) of boxes (N, 4) xyxy px: :func:`masked_read` of
    ``select(k, patch, (c0, r0))``, the object's depths (n,) m in box k's ``patch`` (h, w) of ``depth_map`` (H, W) m
    whose top-left pixel is (c0, r0); ``fallback(k)`` where it selects none."""
    z, spread = np.empty(len(boxes)), np.empty((len(boxes), SPREAD_WIDTH))
    size = (depth_map.shape[1], depth_map.shape[0])
    for k, box in enumerate(boxes):
        c0, c1, r0, r1 = depth_region(box, size, 1.0)
        patch = depth_map[r0:r1, c0:c1]
        read = masked_read(patch, select(k, patch, (c0, r0)))
        z[k], spread[k] = fallback(k) if read is None else read
    return z, spread


def masked_map_depths(
    depth_map: np.ndarray, boxes: np.ndarray, masks: np.ndarray, source: str = "depth map",
    indices: Sequence[int] | None = None, *, rule: DepthMapRule, erode_px: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-box surface depths (N,) m and spreads (N, SPREAD_WIDTH) of boxes (N, 4) xyxy px: the masked read over
    the pixels of ``masks`` (N, H, W) bool inside each box (first eroded by ``erode_px`` pixels there,
    :func:`erode_mask`), or where a box's mask holds no valid depth the ``rule``'s read
    (:func:`catfree3d.inputs.map_depths`, whose errors name ``source`` and ``indices``). ``depth_map`` (H, W) m with
    NaN for no depth."""

    def select(k: int, patch: np.ndarray, origin: tuple[int, int]) -> np.ndarray:
        (c0, r0), (h, w) = origin, patch.shape
        return patch[erode_mask(masks[k, r0:r0 + h, c0:c0 + w], erode_px) & np.isfinite(patch)]

    def fallback(k: int) -> tuple[float, np.ndarray]:
        (z,), (spread,) = map_depths(depth_map, boxes[k][None], source, [k if indices is None else indices[k]],
                                     rule=rule)
        return z, spread

    return masked_reads(depth_map, boxes, select, fallback)
