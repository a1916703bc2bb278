"""Surface-depth prompts from depth maps, as a user with an RGB-D sensor or a metric depth network has them.

The rule is the one ``catfree3d predict --depth-map`` applies (:func:`catfree3d.inputs.depths_from_map`): the
bundle's :class:`~catfree3d.models_spec.DepthMapRule`, a percentile of the valid depths (finite, > 0) over the
pixels of a central region of the 2D box. It measures the visible surface, which lies in front of the box centre;
models of spec format 2 take it as a ``surface`` prompt.
"""

from __future__ import annotations

import numpy as np

from catfree3d.data import ImageRecord
from catfree3d.errors import InputError
from catfree3d.inputs import load_depth_map, map_depths
from catfree3d.models_spec import DepthMapRule
from catfree3d.runtime.prompts import SPREAD_WIDTH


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
