"""The manual adjustments an annotator makes on top of the model's box, and the box they give.

Frames and units: camera frame +x right, +y down, +z forward, metres; dims [w, h, l] metres (l on the object's
local x, h on local y, w on local z); ``R`` object -> camera. The object's up axis is its local y (the height
axis): every turn and yaw nudge rotates about it, ``R' = R @ R_y(angle)``, so the box keeps its centre and its
bottom face stays parallel to itself.

An :class:`Adjustment` is what the annotator changed: ``turns`` quarter turns (the 90 deg ambiguity of a
box's heading), a yaw nudge in degrees, and per-dimension scale factors. Together with the model's box at the
chosen depth it gives the label (:func:`apply`). Step sizes of the page's keys are the constants below; the
nine-DoF comparison (``benchmarks/annotate_session.py``) uses the same steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from catfree3d.runtime.geometry import box_corners

#: One yaw nudge, degrees.
YAW_STEP_DEG = 5.0
#: One dimension nudge: multiply (or divide) the dimension by this factor.
DIM_STEP = 1.05
#: One fine depth step (arrow key): multiply (or divide) the depth by this factor; Shift gives DEPTH_COARSE_STEP.
DEPTH_STEP = 1.01
DEPTH_COARSE_STEP = 1.10
#: Range of the log-scale depth slider, metres, and its number of positions.
DEPTH_MIN_M = 0.1
DEPTH_MAX_M = 100.0
DEPTH_SLIDER_POSITIONS = 1000


@dataclass
class Adjustment:
    """The annotator's changes to a box: quarter turns and yaw (about the local up axis y) and dimension scales."""

    turns: int = 0  #: quarter turns, 0..3
    yaw_deg: float = 0.0  #: extra yaw, degrees
    scale: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0])  #: factors on [w, h, l]

    def to_dict(self) -> dict:
        return {"turns": self.turns, "yaw_deg": round(self.yaw_deg, 6), "scale": [round(s, 6) for s in self.scale]}

    @classmethod
    def from_dict(cls, d: dict) -> "Adjustment":
        scale = [float(s) for s in d.get("scale", [1.0, 1.0, 1.0])]
        if len(scale) != 3 or not all(math.isfinite(s) and s > 0 for s in scale):
            raise ValueError(f"scale must be three positive numbers, got {d.get('scale')}")
        return cls(turns=int(d.get("turns", 0)) % 4, yaw_deg=float(d.get("yaw_deg", 0.0)), scale=scale)


def rot_y(deg: float) -> np.ndarray:
    """R_y (3, 3): rotation by ``deg`` degrees about the y axis."""
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def apply(center: np.ndarray, dims: np.ndarray, R: np.ndarray, adj: Adjustment
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The adjusted box: center (3,) m, dims (3,) [w, h, l] m, R (3, 3) and corners (8, 3) m, camera frame."""
    R2 = np.asarray(R, dtype=np.float64) @ rot_y(90.0 * adj.turns + adj.yaw_deg)
    dims2 = np.asarray(dims, dtype=np.float64) * np.asarray(adj.scale, dtype=np.float64)
    center = np.asarray(center, dtype=np.float64)
    return center, dims2, R2, box_corners(center, dims2, R2)


def slider_position(depth: float) -> int:
    """The slider position (0..DEPTH_SLIDER_POSITIONS) of a depth in metres (log scale, clamped)."""
    lo, hi = math.log(DEPTH_MIN_M), math.log(DEPTH_MAX_M)
    t = (math.log(min(max(depth, DEPTH_MIN_M), DEPTH_MAX_M)) - lo) / (hi - lo)
    return round(t * DEPTH_SLIDER_POSITIONS)


def slider_depth(position: int) -> float:
    """The depth in metres of a slider position (inverse of :func:`slider_position`)."""
    lo, hi = math.log(DEPTH_MIN_M), math.log(DEPTH_MAX_M)
    return math.exp(lo + (hi - lo) * position / DEPTH_SLIDER_POSITIONS)
