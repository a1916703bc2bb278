"""Results containers: :class:`Boxes3D` (what ``Detector3D.predict`` returns) and :class:`WorldBoxes3D`.

``Boxes3D`` holds the 3D boxes of one image in the camera frame (+x right, +y down, +z forward, metres) as stacked
arrays, and is still a sequence of :class:`catfree3d.detector.Box3D` records (``for box in boxes``, ``boxes[0]``).
Like ``supervision.Detections`` it filters with a boolean mask or an index array (``boxes[boxes.confidence >
0.5]``) and gives ``len``. It draws itself (:meth:`Boxes3D.plot`), writes Omni3D / Cube R-CNN results records
(:meth:`Boxes3D.to_omni3d`, the format ``catfree3d eval --predictions`` reads), moves to a world frame
(:meth:`Boxes3D.to_world`) and writes 12-triangle box meshes (:meth:`to_mesh`, :meth:`save_ply`).

Sizes: ``dimensions`` are [w, h, l] metres with l along the box's local x, h along local y, w along local z. Mesh
tools that build a box from extents along local x, y, z (``trimesh.creation.box(extents=...)``, Open3D's
``get_oriented_bounding_box().extent``) want the reverse, [l, h, w]: :attr:`extents_xyz` gives it, and
:meth:`to_mesh` uses the corners directly, so no order can be confused there.
"""

from __future__ import annotations

import json
import os
from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from catfree3d.box3d import Box3D, json_ready, plain_json
from catfree3d.errors import InputError

#: Triangles of a box over its 8 corners in Omni3D order, 2 per face, counter-clockwise seen from outside
#: (outward normals for a proper rotation): z-, z+, y-, y+, x-, x+ faces.
BOX_TRIANGLES = np.array([
    (0, 2, 1), (0, 3, 2), (4, 5, 6), (4, 6, 7), (0, 1, 5), (0, 5, 4),
    (3, 6, 2), (3, 7, 6), (0, 7, 3), (0, 4, 7), (1, 2, 6), (1, 6, 5),
], dtype=np.int64)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _selection(index: object, n: int) -> np.ndarray:
    """Integer positions (M,) picked by a slice, a boolean mask (n,) or an integer index array."""
    if isinstance(index, slice):
        return np.arange(n)[index]
    arr = np.asarray(index)
    if arr.dtype == bool:
        if arr.shape != (n,):
            raise IndexError(f"boolean mask of shape {arr.shape} for {n} boxes")
        return np.flatnonzero(arr)
    if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
        if arr.size == 0:
            return np.zeros(0, dtype=np.int64)
        raise IndexError("index boxes with an int, a slice, a boolean mask or an integer array")
    return arr.astype(np.int64)


class _BoxArrays(ABC):
    """Shared by both containers: N boxes as ``centers`` (N, 3) m, ``dimensions`` (N, 3) [w, h, l] m, ``R`` (N, 3,
    3) object -> frame, ``corners`` (N, 8, 3) m, ``confidence`` (N,), ``labels`` (N values) and ``scores`` (N,)
    (the 2D detector's, NaN where none was given)."""

    centers: np.ndarray
    dimensions: np.ndarray
    R: np.ndarray
    corners: np.ndarray
    confidence: np.ndarray
    labels: list[Any]
    scores: np.ndarray

    def __len__(self) -> int:
        return len(self.confidence)

    @property
    def extents_xyz(self) -> np.ndarray:
        """(N, 3) [l, h, w] metres: the box's size along its local x, y, z (mesh tools' ``extents`` order)."""
        return self.dimensions[:, ::-1].copy()

    def to_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """Every box as a closed 12-triangle mesh: vertices (8N, 3) float64 metres (the corners, in this
        container's frame) and faces (12N, 3) int64 vertex indices, outward-facing (counter-clockwise seen from
        outside). ``trimesh.Trimesh(*boxes.to_mesh())`` or Open3D's TriangleMesh take them as they are."""
        n = len(self)
        vertices = self.corners.reshape(n * 8, 3).astype(np.float64)
        faces = (BOX_TRIANGLES[None] + 8 * np.arange(n)[:, None, None]).reshape(n * 12, 3)
        return vertices, faces

    def save_ply(self, path: str | os.PathLike[str]) -> None:
        """Write :meth:`to_mesh` as an ASCII PLY file (vertex colours per box from the drawing palette), atomically."""
        from catfree3d.atomic import write_text_atomic
        from catfree3d.viz import PALETTE

        vertices, faces = self.to_mesh()
        lines = ["ply", "format ascii 1.0", "comment catfree3d 3D boxes, metres",
                 f"element vertex {len(vertices)}", "property float x", "property float y", "property float z",
                 "property uchar red", "property uchar green", "property uchar blue",
                 f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
        for k, v in enumerate(vertices):
            r, g, b = PALETTE[(k // 8) % len(PALETTE)]
            lines.append(f"{v[0]:.6f} {v[1]:.6f} {v[2]:.6f} {r} {g} {b}")
        lines += [f"3 {a} {b} {c}" for a, b, c in faces]
        write_text_atomic(path, "\n".join(lines) + "\n")

    @abstractmethod
    def to_dicts(self) -> list[dict[str, Any]]:
        """One JSON-ready record per box (numpy scalars converted, floats rounded)."""

    def to_json(self, **dumps_kwargs: Any) -> str:
        """The records of :meth:`to_dicts` as a JSON array (``json.dumps`` keyword arguments pass through)."""
        return json.dumps(self.to_dicts(), **dumps_kwargs)


class Boxes3D(_BoxArrays):
    """The 3D boxes of one image (camera frame), in input order: stacked arrays and :class:`Box3D` records.

    Arrays (read-only): ``centers`` (N, 3) m, ``dimensions`` (N, 3) [w, h, l] m, ``R`` (N, 3, 3) object ->
    camera, ``corners`` (N, 8, 3) m (Omni3D order), ``confidence`` (N,), ``spread_m`` (N,) m and
    ``spread_deg`` (N,) degrees (the proposals' scatter, :attr:`Box3D.spread_m`), ``bbox2D`` (N, 4) the input
    xyxy px, ``depth`` (N,) m, ``bbox2D_proj`` (N, 4) px; ``labels`` (list) and ``scores`` (N,) from the input
    (NaN where none); ``depth_kinds`` (list of "center" / "surface": what each depth measures) and ``out_of_range``
    (N,) bool (the box lies outside the model's training ranges; the reasons are on ``boxes[i].out_of_range``).
    ``K`` (3, 3) and ``image_size`` (W, H) of the image they belong to.
    ``boxes[i]`` is a Box3D; ``boxes[mask]``, ``boxes[[0, 2]]`` and ``boxes[1:]`` are Boxes3D.
    """

    def __init__(self, boxes: Sequence[Box3D] = (), K: object = None,
                 image_size: tuple[int, int] | None = None) -> None:
        self._boxes = tuple(boxes)
        self.K = None if K is None else _readonly(np.asarray(K, dtype=np.float64).reshape(3, 3))
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        n = len(self._boxes)

        def stack(name: str, shape: tuple[int, ...]) -> np.ndarray:
            return _readonly(np.array([getattr(b, name) for b in self._boxes], dtype=np.float64).reshape(n, *shape))

        self.centers = stack("center_cam", (3,))
        self.dimensions = stack("dimensions", (3,))
        self.R = stack("R_cam", (3, 3))
        self.corners = stack("bbox3D_cam", (8, 3))
        self.confidence = stack("confidence", ())
        self.spread_m = stack("spread_m", ())
        self.spread_deg = stack("spread_deg", ())
        self.bbox2D = stack("bbox2D", (4,))
        self.depth = stack("depth", ())
        self.bbox2D_proj = stack("bbox2D_proj", (4,))
        self.labels = [b.label for b in self._boxes]
        self.depth_kinds = [b.depth_kind for b in self._boxes]
        self.out_of_range = _readonly(np.array([bool(b.out_of_range) for b in self._boxes], dtype=bool).reshape(n))
        self.scores = _readonly(np.array([np.nan if b.score is None else b.score for b in self._boxes],
                                         dtype=np.float64).reshape(n))

    def __iter__(self) -> Iterator[Box3D]:
        return iter(self._boxes)

    def __getitem__(self, index: Any) -> Any:
        if isinstance(index, (int, np.integer)):
            return self._boxes[index]
        picked = _selection(index, len(self))
        return Boxes3D([self._boxes[i] for i in picked], self.K, self.image_size)

    def __repr__(self) -> str:
        return f"Boxes3D({len(self)} boxes)"

    def to_dicts(self) -> list[dict[str, Any]]:
        """``[box.to_dict() for box in self]``: the records ``catfree3d predict`` writes."""
        return [b.to_dict() for b in self._boxes]

    def plot(self, image: object, K: object = None, labels: bool = True) -> np.ndarray:
        """The image (a path or (H, W, 3) uint8 RGB array; not modified) with every box drawn: its projected edges,
        the front face (local +x) filled and ``<label> <confidence>``; returns a new (H, W, 3) uint8 RGB array.
        ``K`` defaults to the intrinsics the boxes were predicted with."""
        from catfree3d.inputs import check_K, load_image
        from catfree3d.viz import draw_boxes

        rgb = load_image(image)
        K = self.K if K is None else check_K(K)
        if K is None:
            raise InputError("plot: these boxes carry no intrinsics; pass K")
        texts = [f"{b.label} {b.confidence:.2g}" if b.label is not None else f"{b.confidence:.2g}"
                 for b in self._boxes] if labels else None
        return draw_boxes(rgb, self.corners, K, labels=texts)

    def to_omni3d(self, image_id: int, category_ids: Mapping[Any, int] | Sequence[int] | None = None
                  ) -> list[dict[str, Any]]:
        """Omni3D / Cube R-CNN results records, one per box (``json.dump`` a list of them for a results file).

        Fields: ``image_id``; ``category_id`` (``category_ids[label]`` for a mapping, ``category_ids[i]`` for a
        sequence, else the label itself when it is an integer); ``bbox`` the input 2D box [x, y, w, h] px;
        ``score`` the 3D confidence; ``score_2d`` the input score (when given); ``depth``; ``bbox3D`` the 8 corners
        (camera frame, m, Omni3D order); ``center_cam``; ``center_2D`` (px); ``dimensions`` [w, h, l]; ``pose`` =
        R_cam. ``catfree3d eval --predictions`` reads these records back.
        """
        if isinstance(image_id, bool) or not isinstance(image_id, (int, np.integer)):
            raise InputError(f"to_omni3d: image_id must be an integer, got {image_id!r}")
        if isinstance(category_ids, Sequence) and len(category_ids) != len(self):
            raise InputError(f"to_omni3d: {len(category_ids)} category_ids for {len(self)} boxes")
        records = []
        for i, box in enumerate(self._boxes):
            records.append({
                "image_id": int(image_id),
                "category_id": self._category_id(i, box, category_ids),
                "bbox": json_ready([box.bbox2D[0], box.bbox2D[1], box.bbox2D[2] - box.bbox2D[0],
                                    box.bbox2D[3] - box.bbox2D[1]]),
                "score": json_ready(box.confidence),
                **({"score_2d": json_ready(box.score)} if box.score is not None else {}),
                "depth": json_ready(box.depth),
                "bbox3D": json_ready(box.bbox3D_cam),
                "center_cam": json_ready(box.center_cam),
                "center_2D": json_ready(self._center_2d(box)),
                "dimensions": json_ready(box.dimensions),
                "pose": json_ready(box.R_cam),
            })
        return records

    def _center_2d(self, box: Box3D) -> list[float] | None:
        if self.K is None:
            return None
        p = self.K @ box.center_cam
        return [float(p[0] / p[2]), float(p[1] / p[2])]

    @staticmethod
    def _category_id(i: int, box: Box3D, category_ids: Mapping[Any, int] | Sequence[int] | None) -> int:
        label = plain_json(box.label)
        if isinstance(category_ids, Mapping):
            if label not in category_ids:
                raise InputError(f"to_omni3d: box {i}: label {label!r} is not in category_ids")
            return int(category_ids[label])
        if category_ids is not None:
            return int(category_ids[i])
        if isinstance(label, int) and not isinstance(label, bool):
            return label
        raise InputError(f"to_omni3d: box {i}: label {label!r} is not an integer category id; pass "
                         "category_ids={label: id} or one id per box")

    def to_world(self, T_world_cam: object) -> WorldBoxes3D:
        """The boxes in a world frame: ``T_world_cam`` (4, 4) (or (3, 4)) rigid transform taking camera
        coordinates to world coordinates (x_w = R x_c + t), e.g. a SLAM or ARKit camera pose. Sizes are kept."""
        T = np.asarray(T_world_cam, dtype=np.float64)
        if T.shape not in ((4, 4), (3, 4)) or not np.all(np.isfinite(T)):
            raise InputError(f"T_world_cam: expected a finite 4x4 (or 3x4) matrix, got shape {T.shape}")
        if T.shape == (4, 4) and not np.allclose(T[3], [0, 0, 0, 1]):
            raise InputError(f"T_world_cam: the last row must be [0, 0, 0, 1], got {T[3].tolist()}")
        Rw, t = T[:3, :3], T[:3, 3]
        if not np.allclose(Rw @ Rw.T, np.eye(3), atol=1e-6) or np.linalg.det(Rw) < 0:
            raise InputError("T_world_cam: its 3x3 part must be a rotation (orthonormal, det +1); no scale or shear")
        return WorldBoxes3D(
            centers=self.centers @ Rw.T + t, dimensions=self.dimensions, R=Rw @ self.R,
            corners=self.corners @ Rw.T + t, confidence=self.confidence, labels=self.labels, scores=self.scores)


class WorldBoxes3D(_BoxArrays):
    """Boxes in a world frame (from :meth:`Boxes3D.to_world`): ``centers`` (N, 3), ``R`` (N, 3, 3) object ->
    world, ``corners`` (N, 8, 3) in world metres; ``dimensions``, ``confidence``, ``labels``, ``scores`` as
    before. Filtering, ``len``, :meth:`to_mesh`, :meth:`save_ply` and :meth:`to_json` work as on Boxes3D."""

    def __init__(self, centers: np.ndarray, dimensions: np.ndarray, R: np.ndarray, corners: np.ndarray,
                 confidence: np.ndarray, labels: Sequence[Any], scores: np.ndarray) -> None:
        self.centers, self.dimensions = _readonly(np.asarray(centers)), _readonly(np.asarray(dimensions))
        self.R, self.corners = _readonly(np.asarray(R)), _readonly(np.asarray(corners))
        self.confidence, self.scores = _readonly(np.asarray(confidence)), _readonly(np.asarray(scores))
        self.labels = list(labels)

    def __getitem__(self, index: Any) -> WorldBoxes3D:
        picked = np.array([index]) if isinstance(index, (int, np.integer)) else _selection(index, len(self))
        return WorldBoxes3D(self.centers[picked], self.dimensions[picked], self.R[picked], self.corners[picked],
                            self.confidence[picked], [self.labels[i] for i in picked], self.scores[picked])

    def __repr__(self) -> str:
        return f"WorldBoxes3D({len(self)} boxes)"

    def to_dicts(self) -> list[dict[str, Any]]:
        """Records ``label``, ``score`` (when given), ``center_world``, ``dimensions`` [w, h, l], ``R_world`` and
        ``bbox3D_world`` (corners, Omni3D order), ``confidence``."""
        out = []
        for i in range(len(self)):
            record: dict[str, Any] = {"label": plain_json(self.labels[i])}
            if np.isfinite(self.scores[i]):
                record["score"] = json_ready(self.scores[i])
            record.update(center_world=json_ready(self.centers[i]), dimensions=json_ready(self.dimensions[i]),
                          R_world=json_ready(self.R[i]), bbox3D_world=json_ready(self.corners[i]),
                          confidence=json_ready(self.confidence[i]))
            out.append(record)
        return out
