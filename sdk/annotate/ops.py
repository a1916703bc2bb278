"""The edits an annotator makes to one object (``catfree3d annotate``): :data:`EDIT_OPS` maps each op name to a
function that checks the value, applies it to the :class:`~catfree3d.annotate.session.Obj` and returns the value
its edit log records. :meth:`catfree3d.annotate.session.Session.edit` runs them under the session's lock.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

from catfree3d.annotate.edits import DEPTH_MAX_M, DEPTH_MIN_M, DIM_STEP, YAW_STEP_DEG, Adjustment
from catfree3d.errors import InputError
from catfree3d.inputs import check_boxes

if TYPE_CHECKING:
    from catfree3d.annotate.session import ImageEntry, Obj, Session

#: Statuses an object may have.
STATUSES = ("pending", "accepted", "rejected")


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{what}: expected a finite number, got {value!r}")
    return float(value)


def _steps(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or abs(value) > 100:
        raise InputError(f"{what}: expected a whole number of steps (-100..100), got {value!r}")
    return value


def _op_depth(s: Session, e: ImageEntry, o: Obj, value: Any) -> Any:
    z = _number(value, "depth")
    if not DEPTH_MIN_M <= z <= DEPTH_MAX_M:
        raise InputError(f"depth: must lie in [{DEPTH_MIN_M:g}, {DEPTH_MAX_M:g}] metres, got {z:g}")
    o.depth = z
    return round(z, 6)


def _op_bbox(s: Session, e: ImageEntry, o: Obj, value: Any) -> Any:
    o.bbox2D = check_boxes([value], e.size, "bbox2D")[0].tolist()
    return o.bbox2D


def _op_label(s: Session, e: ImageEntry, o: Obj, value: Any) -> Any:
    if value is not None and (not isinstance(value, str) or len(value) > 200):
        raise InputError(f"label: expected a string of at most 200 characters or null, got {str(value)[:40]!r}")
    o.label = value.strip() or None if isinstance(value, str) else None
    return o.label


def _op_turn(s: Session, e: ImageEntry, o: Obj, value: Any) -> Any:
    o.adj.turns = (o.adj.turns + _steps(value, "turn")) % 4
    return value


def _op_yaw(s: Session, e: ImageEntry, o: Obj, value: Any) -> Any:
    o.adj.yaw_deg = round(o.adj.yaw_deg + YAW_STEP_DEG * _steps(value, "yaw"), 6)
    return value


def _op_dim(s: Session, e: ImageEntry, o: Obj, value: Any) -> Any:
    if not isinstance(value, dict) or value.get("axis") not in ("w", "h", "l"):
        raise InputError(f'dim: expected {{"axis": "w" | "h" | "l", "steps": n}}, got {str(value)[:60]}')
    k = "whl".index(value["axis"])
    o.adj.scale[k] = o.adj.scale[k] * DIM_STEP ** _steps(value.get("steps"), "dim: steps")
    return {"axis": value["axis"], "steps": value["steps"]}


def _op_alt(s: Session, e: ImageEntry, o: Obj, value: Any) -> Any:
    n = len(s.alternatives(s.images.index(e), o.bbox2D, o.depth, o.surface))
    o.alt = (min(o.alt, n - 1) + _steps(value, "alt")) % n
    return o.alt


def _op_status(s: Session, e: ImageEntry, o: Obj, value: Any) -> Any:
    if value not in STATUSES:
        raise InputError(f"status: expected one of {', '.join(STATUSES)}, got {str(value)[:40]!r}")
    o.status = value
    return value


def _op_reset(s: Session, e: ImageEntry, o: Obj, value: Any) -> Any:
    o.adj = Adjustment()
    o.alt = 0
    return None


def _op_delete(s: Session, e: ImageEntry, o: Obj, value: Any) -> Any:
    return None


#: op name -> function(session, image, object, value) applying it and returning the value to log.
EDIT_OPS = {
    "depth": _op_depth,  # value: metres
    "bbox": _op_bbox,  # value: [x1, y1, x2, y2] pixels
    "label": _op_label,  # value: string or null
    "turn": _op_turn,  # value: quarter turns about the up axis (+1 / -1)
    "yaw": _op_yaw,  # value: yaw steps of YAW_STEP_DEG
    "dim": _op_dim,  # value: {"axis": "w" | "h" | "l", "steps": n}, n steps of DIM_STEP
    "alt": _op_alt,  # value: +1 / -1: cycle through the alternatives
    "status": _op_status,  # value: "pending" | "accepted" | "rejected"
    "reset": _op_reset,  # value: ignored; back to the model's box at the current depth
    "delete": _op_delete,  # value: ignored
}


def log_entry(op: str, value: Any) -> dict:
    """One entry of an object's edit log: the op, the value it logged and the UTC time."""
    return {"op": op, "value": value, "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
