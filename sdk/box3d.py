"""The records of one object's 3D box: :class:`Box3D` (what :class:`catfree3d.detector.Detector3D` returns per
input box) and :class:`Proposal` (one sampled hypothesis), and their JSON form (:func:`json_ready`, rounded to
``ROUND_DIGITS`` places, so the same inputs and seed give byte-identical JSON).

Frames and units (Omni3D / Cube R-CNN): camera frame +x right, +y down, +z forward, metres; pixels with centres
at integer coordinates; ``dimensions`` = [w, h, l] metres; ``R_cam`` maps object to camera coordinates (its
columns are the object's axes); corners in the vertex order of :mod:`catfree3d.runtime.geometry`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np


#: Decimal places kept by ``to_dict`` (1 micrometre, 1e-6 pixel): float noise below it cannot change the JSON.
ROUND_DIGITS = 6


def frozen_array(a: object, shape: tuple[int, ...]) -> np.ndarray:
    """A read-only float64 copy of ``a`` in ``shape``."""
    arr = np.array(a, dtype=np.float64).reshape(shape)
    arr.setflags(write=False)
    return arr


def _json_value(x: Any) -> Any:
    """Nested lists of floats rounded to ROUND_DIGITS (no negative zero), non-finite values as None."""
    if isinstance(x, list):
        return [_json_value(v) for v in x]
    if isinstance(x, float):
        return round(x, ROUND_DIGITS) + 0.0 if math.isfinite(x) else None
    return x


def plain_json(value: Any) -> Any:
    """``value`` with numpy scalars and arrays (also inside lists, tuples and dicts) made plain Python, so that
    ``json.dumps`` takes it (labels from detectors are often numpy integers or strings)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [plain_json(v) for v in value]
    if isinstance(value, dict):
        return {plain_json(k): plain_json(v) for k, v in value.items()}
    return value


def json_ready(a: np.ndarray | float) -> Any:
    """An array or number as nested lists of floats rounded to ROUND_DIGITS places (non-finite -> None)."""
    return _json_value(np.asarray(a, dtype=np.float64).tolist())


def _box_fields(box: "Proposal | Box3D") -> dict[str, Any]:
    """The JSON-ready geometry and confidence fields shared by :class:`Proposal` and :class:`Box3D`."""
    return {
        "center_cam": json_ready(box.center_cam),
        "dimensions": json_ready(box.dimensions),
        "R_cam": json_ready(box.R_cam),
        "bbox3D_cam": json_ready(box.bbox3D_cam),
        "bbox2D_proj": json_ready(box.bbox2D_proj),
        "confidence": json_ready(box.confidence),
    }


@dataclass(frozen=True, eq=False)
class Proposal:
    """One sampled hypothesis of an object's box (same frames and units as :class:`Box3D`)."""

    center_cam: np.ndarray  #: (3,) metres
    dimensions: np.ndarray  #: (3,) [w, h, l] metres
    R_cam: np.ndarray  #: (3, 3) object -> camera rotation
    bbox3D_cam: np.ndarray  #: (8, 3) corners, metres
    bbox2D_proj: np.ndarray  #: (4,) xyxy pixels: extent of the projected corners (near-clipped)
    confidence: float  #: > 0; higher = more certain (catfree3d.runtime.confidence)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values (floats rounded to ROUND_DIGITS places)."""
        return _box_fields(self)


@dataclass(frozen=True, eq=False)
class Box3D:
    """The 3D box of one object, with Omni3D field names (arrays are read-only; compare with ``to_dict()``)."""

    bbox2D: np.ndarray  #: (4,) the input 2D box, xyxy pixels
    depth: float  #: the input depth, metres: the box centre's camera z, or the visible surface's (``depth_kind``)
    center_cam: np.ndarray  #: (3,) box centre in the camera frame, metres (center_cam[2] == depth for "center")
    dimensions: np.ndarray  #: (3,) [w, h, l] metres
    R_cam: np.ndarray  #: (3, 3) object -> camera rotation, columns = the object's axes
    bbox3D_cam: np.ndarray  #: (8, 3) corners in the camera frame, metres, Omni3D vertex order
    bbox2D_proj: np.ndarray  #: (4,) xyxy pixels: extent of the projected corners (near-clipped, unclipped to image)
    confidence: float  #: > 0 of the chosen proposal; higher = more certain (ranks objects; runtime.confidence)
    label: Any = None  #: passed through from the input untouched
    proposals: tuple[Proposal, ...] | None = None  #: every sampled hypothesis when asked for
    depth_kind: str = "center"  #: what ``depth`` measures: "center" or "surface"
    box_kind: str = "tight"  #: what ``bbox2D`` is: "tight" or "projected" (the box is then fitted to it)
    #: why the input or result lies outside what the model was trained on ("depth", "box_size", "dimensions");
    #: empty when inside. Such a result is an extrapolation: its confidence does not vouch for it.
    out_of_range: tuple[str, ...] = ()
    score: float | None = None  #: the 2D detector's score of the input box, passed through (None when not given)
    #: how far the proposals scatter around this box (an uncertainty; 0 for one proposal): the RMS over proposals
    #: of their corner distance from it, metres, and of their rotation from it, degrees, both blind to the box's
    #: own symmetry (a half-turn about an axis is the same box). Larger = less certain (see docs/HYPOTHESES.md).
    spread_m: float = 0.0
    spread_deg: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values (floats rounded to ROUND_DIGITS places, numpy labels made plain; ``score`` and
        ``proposals`` only when present)."""
        out: dict[str, Any] = {
            "label": plain_json(self.label),
            **({"score": json_ready(self.score)} if self.score is not None else {}),
            "bbox2D": json_ready(self.bbox2D),
            "depth": json_ready(self.depth),
            "depth_kind": self.depth_kind,
            "box_kind": self.box_kind,
            **_box_fields(self),
            "spread_m": json_ready(self.spread_m),
            "spread_deg": json_ready(self.spread_deg),
            "out_of_range": bool(self.out_of_range),
            "out_of_range_reason": ", ".join(self.out_of_range) or None,
        }
        if self.proposals is not None:
            out["proposals"] = [p.to_dict() for p in self.proposals]
        return out
