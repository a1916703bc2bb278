"""Predictions made elsewhere, read from an Omni3D / Cube R-CNN results file (``catfree3d eval --predictions``).

The file is a JSON list of records (what :meth:`catfree3d.boxes.Boxes3D.to_omni3d` writes, and what Cube R-CNN's
evaluation writes): ``image_id``, ``bbox`` [x, y, w, h] px (the 2D box the 3D box was predicted for), ``score``
(the confidence AP3D ranks by), and the 3D box as ``center_cam`` (m) + ``dimensions`` [w, h, l] (m) + ``pose``
(or ``R_cam``; 3x3 object -> camera), else ``bbox3D`` (8 corners, camera frame, Omni3D order).

The evaluation prompts with the GT 2D boxes (:mod:`catfree3d.evaluation.context`), so each evaluated GT object is
paired with the record of its image whose ``bbox`` overlaps its GT prompt box most (2D IoU, one record per object,
greedy in decreasing IoU), and at least ``MIN_IOU_2D``. An evaluated object with no such record is an error: the
file then was not made with the evaluation's prompts. Boxes are rebuilt from centre, size and rotation (the rotation
made exactly orthonormal) rather than from rounded corners, as for the GT (see :func:`catfree3d.gt_prompts.gt_corners`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from catfree3d.errors import InputError
from catfree3d.evaluation.methods import MethodOutput
from catfree3d.evaluation.context import ImageContext
from catfree3d.inputs import read_json
from catfree3d.runtime.geometry import box_corners

#: The least 2D IoU between a record's ``bbox`` and a GT prompt box for the record to be that object's prediction.
MIN_IOU_2D = 0.5


def iou_2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU (N, M) of xyxy boxes a (N, 4) and b (M, 4)."""
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0.0, None), axis=-1)
    area = lambda x: np.prod(np.clip(x[:, 2:] - x[:, :2], 0.0, None), axis=-1)  # noqa: E731
    union = area(a)[:, None] + area(b)[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def _array(record: dict, key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        arr = np.asarray(record[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: {key}: expected numbers shaped {shape}") from None
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise InputError(f"{where}: {key}: expected finite numbers shaped {shape}, got {json.dumps(record[key])[:60]}")
    return arr


def _corners(record: dict, where: str) -> np.ndarray:
    """The record's 3D box as corners (8, 3) m."""
    rotation = "pose" if "pose" in record else "R_cam"
    if all(k in record for k in ("center_cam", "dimensions", rotation)):
        center = _array(record, "center_cam", (3,), where)
        dims = _array(record, "dimensions", (3,), where)
        U, _, Vt = np.linalg.svd(_array(record, rotation, (3, 3), where))
        if np.any(dims <= 0):
            raise InputError(f"{where}: dimensions must be > 0, got {dims.tolist()}")
        return box_corners(center, dims, U @ Vt * np.sign(np.linalg.det(U @ Vt)))
    if "bbox3D" in record:
        return _array(record, "bbox3D", (8, 3), where)
    raise InputError(f'{where}: needs "center_cam", "dimensions" and "pose" (or R_cam), or "bbox3D" corners')


class PredictionsMethod:
    """Scores the records of a results file (module docstring) as if they were a method's predictions."""

    name = "predictions"
    stochastic = False

    def __init__(self, path: Path) -> None:
        data = read_json(path)
        if not isinstance(data, list):
            raise InputError(f"{path}: a results file is a JSON list of records (Omni3D / Cube R-CNN results)")
        self.path = path
        self._by_image: dict[Any, list[tuple[np.ndarray, np.ndarray, float]]] = {}
        for j, rec in enumerate(data):
            where = f"{path}: record {j}"
            if not isinstance(rec, dict) or "image_id" not in rec or "bbox" not in rec:
                raise InputError(f'{where}: a results record needs "image_id" and "bbox" [x, y, w, h]')
            x, y, w, h = _array(rec, "bbox", (4,), where)
            score = float(_array(rec, "score", (), where)) if "score" in rec else 1.0
            self._by_image.setdefault(rec["image_id"], []).append(
                (np.array([x, y, x + w, y + h]), _corners(rec, where), score))

    def predict(self, ctx: ImageContext, boxes: np.ndarray, depths: np.ndarray, surface: np.ndarray,
                box_kinds: np.ndarray, seed: int) -> MethodOutput:
        """The records matched to the image's GT prompt boxes ``boxes`` (N, 4) (``depths``, ``surface``,
        ``box_kinds`` and ``seed`` unused)."""
        records = self._by_image.get(ctx.record.id, [])
        n = len(boxes)
        if n and not records:
            raise InputError(f"{self.path}: no records for image_id {ctx.record.id} ({n} evaluated objects)")
        iou = iou_2d(np.asarray(boxes, dtype=np.float64).reshape(-1, 4),
                     np.array([r[0] for r in records]).reshape(-1, 4))
        chosen = np.full(n, -1)
        for flat in np.argsort(-iou, axis=None, kind="stable"):
            i, j = divmod(int(flat), iou.shape[1])
            if iou[i, j] < MIN_IOU_2D:
                break
            if chosen[i] < 0 and j not in chosen:
                chosen[i] = j
        missing = np.flatnonzero(chosen < 0)
        if missing.size:
            i = int(missing[0])
            raise InputError(
                f"{self.path}: image_id {ctx.record.id}: no record whose bbox overlaps object "
                f"{ctx.objects[i].id}'s GT 2D box {np.round(boxes[i], 1).tolist()} with IoU >= {MIN_IOU_2D} "
                "(eval --predictions scores boxes predicted from the GT 2D boxes)")
        corners = np.array([records[j][1] for j in chosen]).reshape(n, 8, 3)
        return MethodOutput(corners, np.array([records[j][2] for j in chosen], dtype=np.float64))
