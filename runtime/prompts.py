"""The prompt vector of an object (numpy): one number per field the spec's ``prompt.fields`` names, in that order.

Every field is computed in the ORIGINAL image frame (not the letterboxed backbone input), so the prompt does not
change when the image is resized. With box centre (cx, cy), size (bw, bh) in pixels, prompt depth z in metres, the
intrinsics K (fx, fy, cx0, cy0) and the image size (W, H):

===========  ===================================================  =====================================
field        value                                                invariant to scaling the scene
===========  ===================================================  =====================================
u2d, v2d     2 cx / W - 1, 2 cy / H - 1                           yes
w2d, h2d     bw / W, bh / H                                       yes
ray_x/ray_y  (cx - cx0) / fx, (cy - cy0) / fy (the viewing ray)   yes
log_aw/ah    log(bw / fx), log(bh / fy) (angular size, radians)   yes
surface      1 when the depth is of the visible surface, else 0   yes
dq10..dq75   log(q_p / z) of the depth map over the whole box,    yes
             p = 10, 25, 50, 75, z the surface depth of its
             central region (0 without a map)
dn_<band>_c  log(q10 / z) of the depth map in the centre third of   yes
dn_<band>_s  the box's top / mid / bot third (_c), and in its two
             side thirds pooled (_s): where the near surface lies
             (0 without a map)
map          1 when the dq fields come from a depth map, else 0   yes
w3d, h3d     bw z / fx, bh z / fy (metres; format 1 only)         no
z            z (metres; format 1 only)                            no
===========  ===================================================  =====================================

Format-2 bundles use only scale-invariant fields: the network never sees metres, so scaling every depth by k
scales every box by k (the metric scale comes from the depth in :mod:`catfree3d.runtime.box_params`), and its
confidence does not change with depth.

The ``dq`` fields tell the network what one surface depth cannot: whether the whole box shows the surface that
its central region does (all near 0), a thin object in front of the far background that fills the centre (dq10
well below 0: a lamp post before a wall, a bench seen through), or an occluder in front of the centre (dq50 and
dq75 well above 0). They are ratios of depths of one map, so they are unchanged by a scale error of the whole
map (a metric depth network's usual error) and by scaling the scene. The ``dn`` fields add where in the box
the near surface lies (a post down one side, a bench's seat in the middle band, a car's near face), which the
quantiles of the whole box do not say; they are ratios of the same kind.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from catfree3d.runtime.errors import InputError

_Fields = dict[str, np.ndarray]

#: Percentiles of the depth map over the whole box that the ``dq<p>`` fields give, relative to the surface depth.
SPREAD_PERCENTILES = (10, 25, 50, 75)
#: The dq fields are clipped to +-SPREAD_CLIP (a depth ratio of e^3 = 20).
SPREAD_CLIP = 3.0
#: The near-depth cells of the ``dn_<cell>`` fields: the box cut into 3 x 3 (rows top / mid / bot, columns left /
#: centre / right), each row's centre cell (``_c``) and its two side cells pooled (``_s``), so that mirroring the
#: image leaves them as they are (the mirrored view and the mirrored training copies share one spread).
BAND_CELLS = ("top_c", "top_s", "mid_c", "mid_s", "bot_c", "bot_s")
#: The percentile of each cell's valid depths that its field gives: the cell's near end, the object where it
#: shows in the cell at all, whatever lies behind it.
BAND_PERCENTILE = 10
#: Columns of a box's depth-map spread: the dq fields, the dn fields, then the ``masked`` flag (1 where the surface
#: depth was read over the object's mask instead of by the depth-map rule).
SPREAD_WIDTH = len(SPREAD_PERCENTILES) + len(BAND_CELLS) + 1


def depth_spread(values: np.ndarray, surface: float) -> np.ndarray:
    """The dq fields (len(SPREAD_PERCENTILES),) of one box: log(q_p / surface) of the valid depths ``values`` (M,) m
    (M >= 1, finite, > 0) of the whole box, ``surface`` m its surface depth (the depth-map rule's percentile of its
    central region), clipped to +-SPREAD_CLIP."""
    q = np.percentile(np.asarray(values, dtype=np.float64), SPREAD_PERCENTILES)
    return np.clip(np.log(q / surface), -SPREAD_CLIP, SPREAD_CLIP)


def box_depth_context(patch: np.ndarray, surface: float, masked: bool = False) -> np.ndarray:
    """The depth-map spread (SPREAD_WIDTH,) of one box: its dq fields (:func:`depth_spread` of the valid depths of
    ``patch``) and its dn fields, log(q10 / surface) of each cell of :data:`BAND_CELLS`, clipped to +-SPREAD_CLIP
    (a cell without a valid depth takes the whole box's dq10), then 1.0 if ``masked`` (the surface depth was read
    over the object's mask) else 0.0. ``patch`` (h, w) m: the depth map over the whole box clipped to the image
    (NaN = no depth; at least one valid); ``surface`` m its surface depth."""
    patch = np.asarray(patch, dtype=np.float64)
    dq = depth_spread(patch[np.isfinite(patch)], surface)
    rows = np.array_split(np.arange(patch.shape[0]), 3)
    w = patch.shape[1]
    side = min(round(w / 3), (w - 1) // 2)  # the side thirds mirror each other; the centre keeps a column
    centre, sides = np.arange(side, w - side), np.r_[0:side, w - side:w]
    near = []
    for r in rows:
        for cols in (centre, sides):
            cell = patch[np.ix_(r, cols)]
            cell = cell[np.isfinite(cell)]
            near.append(np.log(np.percentile(cell, BAND_PERCENTILE) / surface) if cell.size else dq[0])
    return np.concatenate([dq, np.clip(near, -SPREAD_CLIP, SPREAD_CLIP), [float(masked)]])


#: Every known prompt field: name -> function of the basic quantities (cx, cy, bw, bh, W, H, fx, fy, cx0, cy0, z,
#: surface (N,), spread (N, SPREAD_WIDTH) with 0 where there is no map, map (N,)), float64.
FIELDS: dict[str, Callable[[_Fields], np.ndarray]] = {
    "u2d": lambda q: 2.0 * q["cx"] / q["W"] - 1.0,
    "v2d": lambda q: 2.0 * q["cy"] / q["H"] - 1.0,
    "w2d": lambda q: q["bw"] / q["W"],
    "h2d": lambda q: q["bh"] / q["H"],
    "w3d": lambda q: q["bw"] * q["z"] / q["fx"],
    "h3d": lambda q: q["bh"] * q["z"] / q["fy"],
    "z": lambda q: q["z"],
    "ray_x": lambda q: (q["cx"] - q["cx0"]) / q["fx"],
    "ray_y": lambda q: (q["cy"] - q["cy0"]) / q["fy"],
    "log_aw": lambda q: np.log(np.maximum(q["bw"], 1e-6) / q["fx"]),
    "log_ah": lambda q: np.log(np.maximum(q["bh"], 1e-6) / q["fy"]),
    "surface": lambda q: q["surface"],
    **{f"dq{p}": (lambda q, k=k: q["spread"][:, k]) for k, p in enumerate(SPREAD_PERCENTILES)},
    **{f"dn_{c}": (lambda q, k=k: q["spread"][:, len(SPREAD_PERCENTILES) + k]) for k, c in enumerate(BAND_CELLS)},
    "masked": lambda q: q["spread"][:, -1],
    "map": lambda q: q["map"],
}


def make_prompt(fields: Sequence[str], boxes_xyxy: np.ndarray, depth: np.ndarray, K: np.ndarray,
                image_size: tuple[float, float] | np.ndarray, surface: np.ndarray | None = None,
                map_spread: np.ndarray | None = None) -> np.ndarray:
    """Prompt vectors (N, len(fields)) float32.

    boxes (N, 4) xyxy px, depth (N,) m, K (3, 3) or (N, 3, 3), image_size (W, H) or (N, 2) px, surface (N,) bool
    (None: every depth is a centre depth), map_spread (N, SPREAD_WIDTH) the boxes' :func:`box_depth_context`
    with NaN rows for boxes whose depth map is not known (None: no box has one). Unknown field names raise
    ValueError (a spec from a newer version).
    """
    boxes = np.asarray(boxes_xyxy, dtype=np.float64)
    z = np.asarray(depth, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise InputError(f"boxes must have shape (N, 4), got {boxes.shape}")
    n = boxes.shape[0]
    if z.shape != (n,):
        raise InputError(f"depths must have shape ({n},), got {z.shape}")
    if K.shape not in ((3, 3), (n, 3, 3)):
        raise InputError(f"K must have shape (3, 3), got {K.shape}")
    unknown = [f for f in fields if f not in FIELDS]
    if unknown:
        raise ValueError(f"unknown prompt field(s) {unknown} (known: {', '.join(FIELDS)})")
    size = np.asarray(image_size, dtype=np.float64)
    spread = np.full((n, SPREAD_WIDTH), np.nan) if map_spread is None else np.asarray(map_spread, np.float64)
    if spread.shape != (n, SPREAD_WIDTH):
        raise InputError(f"map_spread must have shape ({n}, {SPREAD_WIDTH}), got {spread.shape}")
    known = np.isfinite(spread).all(axis=1)
    q = {
        "cx": (boxes[:, 0] + boxes[:, 2]) / 2.0, "cy": (boxes[:, 1] + boxes[:, 3]) / 2.0,
        "bw": boxes[:, 2] - boxes[:, 0], "bh": boxes[:, 3] - boxes[:, 1],
        "W": size[..., 0], "H": size[..., 1], "fx": K[..., 0, 0], "fy": K[..., 1, 1],
        "cx0": K[..., 0, 2], "cy0": K[..., 1, 2], "z": z,
        "surface": np.zeros(n) if surface is None else np.asarray(surface, dtype=np.float64).reshape(n),
        "spread": np.where(known[:, None], spread, 0.0), "map": known.astype(np.float64),
    }
    out = np.empty((n, len(fields)), dtype=np.float32)
    for j, f in enumerate(fields):
        out[:, j] = FIELDS[f](q)
    return out
