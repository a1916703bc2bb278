"""2D detections from the Python objects of common detector libraries, duck-typed (neither is a dependency).

Both return a :class:`Detections2D` (xyxy pixel boxes, labels, scores, and a segmenting model's instance masks)
that unpacks into :meth:`catfree3d.Detector3D.predict`::

    det2d = from_ultralytics(yolo_model(frame)[0])        # or from_supervision(sv.Detections...)
    boxes = detector.predict(frame, det2d.xyxy, depth, K, labels=det2d.labels, scores=det2d.scores)
    boxes = detector.predict(frame, depth=depth, K=K, **det2d.as_kwargs())   # the same
    boxes = detector.predict(frame, depth_map=dmap, K=K, masks=det2d.masks, **det2d.as_kwargs())   # masked reads

The masks are not among ``as_kwargs()``: they select a depth map's pixels, so they go with ``depth_map=`` only.

- ``from_supervision(det)``: a ``supervision.Detections``: ``xyxy`` (N, 4), ``confidence`` (N,) or None,
  ``class_id`` (N,) or None, ``data["class_name"]`` when present (the label; else the class id) and ``mask``
  (N, H, W) bool or None.
- ``from_ultralytics(result)``: an ultralytics ``Results`` (one image): ``result.boxes.xyxy``, ``.conf``, ``.cls``
  (numpy arrays or torch tensors, on any device), ``result.names`` (class id -> name, the label) and, from a
  segmentation model, ``result.masks.xy`` (one polygon (k, 2) per box in the original image's pixels, filled at
  ``result.orig_shape`` (H, W); ``masks.data`` is at the network's letterboxed input size, not the image's).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from catfree3d.errors import InputError


@dataclass(frozen=True)
class Detections2D:
    """2D detections of one image: ``xyxy`` (N, 4) float64 pixels, ``labels`` (N values), ``scores`` (N,) or None,
    ``masks`` (N, H, W) bool at the image's size or None (a detector without masks)."""

    xyxy: np.ndarray
    labels: list[Any]
    scores: np.ndarray | None
    masks: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.xyxy)

    def as_kwargs(self) -> dict[str, Any]:
        """``boxes``, ``labels`` and ``scores`` as keyword arguments of :meth:`catfree3d.Detector3D.predict`."""
        return {"boxes": self.xyxy, "labels": self.labels, "scores": self.scores}


def _numpy(value: Any, what: str) -> np.ndarray:
    """A numpy copy of an array-like or a torch tensor (``.detach().cpu().numpy()``), without importing torch."""
    if hasattr(value, "detach") and hasattr(value, "cpu"):
        value = value.detach().cpu().numpy()
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{what}: expected numbers, got {type(value).__name__}") from None


def _xyxy(value: Any, what: str) -> np.ndarray:
    arr = _numpy(value, what)
    if arr.size == 0:
        return arr.reshape(0, 4)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise InputError(f"{what}: expected an (N, 4) xyxy array, got shape {arr.shape}")
    return arr


def from_supervision(detections: Any) -> Detections2D:
    """:class:`Detections2D` of a ``supervision.Detections`` (see the module docstring)."""
    if not hasattr(detections, "xyxy"):
        raise InputError(f"from_supervision: expected a supervision.Detections (with .xyxy), got "
                         f"{type(detections).__name__}")
    xyxy = _xyxy(detections.xyxy, "Detections.xyxy")
    n = len(xyxy)
    confidence = getattr(detections, "confidence", None)
    class_id = getattr(detections, "class_id", None)
    names = (getattr(detections, "data", None) or {}).get("class_name")
    if names is not None:
        labels = [v.item() if isinstance(v, np.generic) else v for v in list(names)]
    elif class_id is not None:
        labels = [int(v) for v in _numpy(class_id, "Detections.class_id")]
    else:
        labels = [None] * n
    scores = None if confidence is None else _numpy(confidence, "Detections.confidence").reshape(-1)
    if len(labels) != n or (scores is not None and len(scores) != n):
        raise InputError(f"from_supervision: {n} boxes but {len(labels)} labels / "
                         f"{'no' if scores is None else len(scores)} confidences")
    mask = getattr(detections, "mask", None)
    masks = None if mask is None else np.asarray(mask, dtype=bool)
    if masks is not None and (masks.ndim != 3 or len(masks) != n):
        raise InputError(f"from_supervision: {n} boxes but Detections.mask has shape {masks.shape}")
    return Detections2D(xyxy, labels, scores, masks)


def _filled_polygons(polygons: Any, n: int, shape: Any) -> np.ndarray:
    """Masks (n, H, W) bool of ``n`` polygons (k, 2) x, y pixels filled at ``shape`` (H, W) (``Results.masks.xy``)."""
    import cv2

    height, width = (int(v) for v in tuple(shape)[:2])
    polygons = list(polygons)
    if len(polygons) != n:
        raise InputError(f"from_ultralytics: {n} boxes but {len(polygons)} mask polygons")
    masks = np.zeros((n, height, width), dtype=np.uint8)
    for k, polygon in enumerate(polygons):
        points = _numpy(polygon, "Results.masks.xy").reshape(-1, 2)
        if len(points):
            cv2.fillPoly(masks[k], [np.round(points).astype(np.int32)], 1)
    return masks.astype(bool)


def from_ultralytics(result: Any) -> Detections2D:
    """:class:`Detections2D` of one ultralytics ``Results`` (see the module docstring)."""
    boxes = getattr(result, "boxes", None)
    if boxes is None or not hasattr(boxes, "xyxy"):
        if isinstance(result, (list, tuple)):
            raise InputError("from_ultralytics: give one Results (e.g. model(image)[0]), not the list")
        raise InputError(f"from_ultralytics: expected an ultralytics Results with .boxes, got {type(result).__name__}")
    xyxy = _xyxy(boxes.xyxy, "Results.boxes.xyxy")
    n = len(xyxy)
    cls = getattr(boxes, "cls", None)
    conf = getattr(boxes, "conf", None)
    names = getattr(result, "names", None) or {}
    ids = [int(v) for v in _numpy(cls, "Results.boxes.cls").reshape(-1)] if cls is not None else [None] * n
    labels = [names.get(i, i) if i is not None else None for i in ids]
    scores = None if conf is None else _numpy(conf, "Results.boxes.conf").reshape(-1)
    if len(labels) != n or (scores is not None and len(scores) != n):
        raise InputError(f"from_ultralytics: {n} boxes but {len(labels)} classes / "
                         f"{'no' if scores is None else len(scores)} confidences")
    result_masks = getattr(result, "masks", None)
    masks = None if result_masks is None else _filled_polygons(result_masks.xy, n, result.orig_shape)
    return Detections2D(xyxy, labels, scores, masks)
