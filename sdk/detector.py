"""The public Python API: :class:`Detector3D` turns an image, 2D boxes, depths and intrinsics into :class:`Box3D`.

Frames and units (Omni3D / Cube R-CNN): camera frame +x right, +y down, +z forward, metres; pixels with centres at
integer coordinates. ``dimensions`` = [w, h, l] metres with l along the object's local x, h along local y and w
along local z; ``R_cam`` maps object to camera coordinates (its columns are the object's axes);
``bbox3D_cam = R_cam @ local + center_cam`` in the vertex order of :mod:`catfree3d.runtime.geometry`.

Example::

    from catfree3d import Detector3D
    det = Detector3D()                      # the shipped default bundle
    boxes = det.predict("scene.jpg", [[120, 200, 260, 380]], depth=3.2, K=[[500, 0, 256], [0, 500, 256], [0, 0, 1]])
    boxes[0].center_cam, boxes[0].dimensions, boxes[0].confidence
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from catfree3d.errors import InputError
from catfree3d.inputs import check_boxes, check_depths, check_K, default_intrinsics, load_image
from catfree3d.runtime.geometry import box_to_2d

if TYPE_CHECKING:
    from catfree3d.boxes import Boxes3D
    from catfree3d.runtime.bundle import Bundle

#: Decimal places kept by ``to_dict`` (1 micrometre, 1e-6 pixel): float noise below it cannot change the JSON.
ROUND_DIGITS = 6


def _frozen(a: object, shape: tuple[int, ...]) -> np.ndarray:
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


def _box_from_corners(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """center (..., 3), dims (..., 3) [w, h, l] and R (..., 3, 3) of boxes given by their corners (..., 8, 3).

    Inverts ``geometry.box_corners``: v1 - v0, v3 - v0 and v4 - v0 are the local x (l), y (h), z (w) edges.
    """
    edges = np.stack([corners[..., 1, :], corners[..., 3, :], corners[..., 4, :]], axis=-1) - corners[..., 0, :, None]
    lengths = np.linalg.norm(edges, axis=-2)  # (..., 3) = l, h, w
    R = edges / np.maximum(lengths, 1e-12)[..., None, :]
    return corners.mean(axis=-2), lengths[..., ::-1], R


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
    confidence: float  #: exp(-mu) > 0; higher = more certain

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values (floats rounded to ROUND_DIGITS places)."""
        return _box_fields(self)


@dataclass(frozen=True, eq=False)
class Box3D:
    """The 3D box of one object, with Omni3D field names (arrays are read-only; compare with ``to_dict()``)."""

    bbox2D: np.ndarray  #: (4,) the input 2D box, xyxy pixels
    depth: float  #: the input depth: camera z of the box centre, metres
    center_cam: np.ndarray  #: (3,) box centre in the camera frame, metres (center_cam[2] == depth)
    dimensions: np.ndarray  #: (3,) [w, h, l] metres
    R_cam: np.ndarray  #: (3, 3) object -> camera rotation, columns = the object's axes
    bbox3D_cam: np.ndarray  #: (8, 3) corners in the camera frame, metres, Omni3D vertex order
    bbox2D_proj: np.ndarray  #: (4,) xyxy pixels: extent of the projected corners (near-clipped, unclipped to image)
    confidence: float  #: exp(-mu) > 0 of the chosen proposal; higher = more certain (ranks objects)
    label: Any = None  #: passed through from the input untouched
    proposals: tuple[Proposal, ...] | None = None  #: every sampled hypothesis when asked for
    score: float | None = None  #: the 2D detector's score of the input box, passed through (None when not given)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values (floats rounded to ROUND_DIGITS places, numpy labels made plain; ``score`` and
        ``proposals`` only when present)."""
        out: dict[str, Any] = {
            "label": plain_json(self.label),
            **({"score": json_ready(self.score)} if self.score is not None else {}),
            "bbox2D": json_ready(self.bbox2D),
            "depth": json_ready(self.depth),
            **_box_fields(self),
        }
        if self.proposals is not None:
            out["proposals"] = [p.to_dict() for p in self.proposals]
        return out


def _int_at_least(value: object, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise InputError(f"{name}: must be an integer >= {minimum}, got {value!r}")
    return int(value)


class Detector3D:
    """Category-agnostic 3D boxes from 2D boxes, depths and intrinsics (CatFree3D), on onnxruntime.

    ``bundle``: a bundle folder (str / Path), a loaded :class:`catfree3d.runtime.bundle.Bundle`, or None for the
    shipped default bundle. ``providers``: onnxruntime execution providers in order of preference, full or short
    names (``"cuda"``); default CPU, and CPU is always the fallback.
    ``threads``: intra-op threads of the process-wide onnxruntime pool (default: onnxruntime's choice; the pool
    is sized once per process). The sessions are loaded once; one Detector may
    serve several threads at once, and each call gives the same result as the same call made alone.
    Raises BundleError for a missing or tampered bundle and InputError for an unknown provider.
    """

    def __init__(
        self,
        bundle: str | os.PathLike[str] | Bundle | None = None,
        providers: Sequence[str] | None = None,
        threads: int | None = None,
        variant: str | None = None,
    ) -> None:
        from catfree3d.runtime.bundle import Bundle, default_bundle_path
        from catfree3d.runtime.pipeline import Pipeline

        if not isinstance(bundle, Bundle):
            bundle = Bundle.load(default_bundle_path() if bundle is None else bundle, variant=variant)
        elif variant is not None and bundle.variant != variant:
            raise InputError(f"variant={variant!r}: the Bundle given was loaded as variant {bundle.variant!r}")
        self.bundle = bundle
        self._pipeline = Pipeline(bundle, providers=providers, threads=threads)
        self._image: tuple[Any, np.ndarray] | None = None  # set_image: (features, (W, H))

    @property
    def providers(self) -> list[str]:
        """The onnxruntime execution providers the sessions actually run on, in order (CPU last)."""
        return list(self._pipeline.providers)

    @property
    def variant(self) -> str | None:
        """The bundle variant in use (``"int8"``: the int8 backbone), None for the bundle's default graphs."""
        return self.bundle.variant

    def predict(
        self,
        image: str | os.PathLike[str] | np.ndarray | Any,
        boxes: Sequence[Sequence[float]] | np.ndarray,
        depth: float | Sequence[float] | np.ndarray,
        K: Sequence[Sequence[float]] | np.ndarray | None = None,
        *,
        labels: Sequence[Any] | None = None,
        samples: int = 10,
        steps: int = 1,
        seed: int = 0,
        return_proposals: bool = False,
        scores: Sequence[float] | np.ndarray | None = None,
        boxes_format: str = "xyxy",
        image_format: str = "RGB",
    ) -> Boxes3D:
        """One Box3D per input box, in input order, as a :class:`catfree3d.boxes.Boxes3D`.

        image: a path, an (H, W, 3) uint8 array in ``image_format`` order (``"BGR"`` for OpenCV frames, e.g.
        ``cv2.VideoCapture``; default ``"RGB"``) or a PIL image. boxes: (N, 4) pixels in ``boxes_format``:
        ``"xyxy"`` (x1, y1, x2, y2), ``"xywh"`` (top-left x, y, width, height: COCO) or ``"cxcywh"`` (centre and
        size). depth: metres, a scalar for all boxes or (N,). K: (3, 3) pinhole matrix; None assumes
        :func:`catfree3d.inputs.default_intrinsics` (60 deg horizontal field of view, principal point at the
        centre). labels / scores: N values passed through to ``Box3D.label`` / ``Box3D.score``. samples:
        proposals per object; steps: DDIM steps; seed: noise seed (same seed, same result); return_proposals:
        keep every proposal in ``Box3D.proposals``.
        """
        rgb = image_to_rgb(image, image_format)
        return self._predict(rgb, None, boxes, depth, K, labels=labels, scores=scores, samples=samples,
                             steps=steps, seed=seed, return_proposals=return_proposals, boxes_format=boxes_format)

    def set_image(self, image: str | os.PathLike[str] | np.ndarray | Any, image_format: str = "RGB") -> None:
        """Run the image backbone once on ``image`` (as in :meth:`predict`) and keep its features, so that
        :meth:`predict_boxes` can prompt it many times (as segment-anything's ``SamPredictor.set_image``)."""
        rgb = image_to_rgb(image, image_format)
        self._image = (self._pipeline.encode_image(rgb), rgb.shape[1::-1])

    def predict_boxes(
        self,
        boxes: Sequence[Sequence[float]] | np.ndarray,
        depth: float | Sequence[float] | np.ndarray,
        K: Sequence[Sequence[float]] | np.ndarray | None = None,
        **options: Any,
    ) -> Boxes3D:
        """:meth:`predict` on the image of the last :meth:`set_image` (same options but ``image_format``; same
        result as ``predict(image, boxes, ...)``). Each call runs only the prompt encoder and the sampler."""
        if self._image is None:
            raise InputError("predict_boxes: call set_image(image) first")
        features, (width, height) = self._image
        shape = (int(height), int(width))
        return self._predict(None, (features, shape), boxes, depth, K, **options)

    def _predict(
        self,
        rgb: np.ndarray | None,
        encoded: tuple[Any, tuple[int, int]] | None,
        boxes: Sequence[Sequence[float]] | np.ndarray,
        depth: float | Sequence[float] | np.ndarray,
        K: Sequence[Sequence[float]] | np.ndarray | None,
        *,
        labels: Sequence[Any] | None = None,
        scores: Sequence[float] | np.ndarray | None = None,
        samples: int = 10,
        steps: int = 1,
        seed: int = 0,
        return_proposals: bool = False,
        boxes_format: str = "xyxy",
    ) -> Boxes3D:
        """Shared by predict and predict_boxes: ``rgb`` (H, W, 3) or the (features, (H, W)) of set_image."""
        from catfree3d.box_formats import to_xyxy
        from catfree3d.boxes import Boxes3D

        height, width = rgb.shape[:2] if rgb is not None else encoded[1]  # type: ignore[index]
        xyxy = check_boxes(to_xyxy(boxes, boxes_format), (width, height))
        z = check_depths(depth, len(xyxy))
        K = default_intrinsics((width, height)) if K is None else check_K(K)
        labels = (None,) * len(xyxy) if labels is None else tuple(labels)
        if len(labels) != len(xyxy):
            raise InputError(f"labels: expected one label per box ({len(xyxy)}), got {len(labels)}")
        score_list = _scores_of(scores, len(xyxy))
        samples = _int_at_least(samples, "samples", 1)
        steps = _int_at_least(steps, "steps", 1)
        seed = _int_at_least(seed, "seed", 0)
        if len(xyxy) == 0:
            return Boxes3D([], K, (width, height))
        if rgb is not None:
            pred = self._pipeline.predict(
                rgb, xyxy, z, K, samples=samples, steps=steps, seed=seed, return_proposals=return_proposals
            )
        else:
            conditions = self._pipeline.encode_prompts(encoded[0], xyxy, z, K)  # type: ignore[index]
            drawn = self._pipeline.sample(conditions, samples=samples, steps=steps, seed=seed)
            pred = self._pipeline.decode(drawn, z, K, (width, height), return_proposals)
        size = np.array([width, height], dtype=np.float64)
        proj = box_to_2d(pred.corners, K, size)[0]
        proposals: list[tuple[Proposal, ...] | None] = [None] * len(xyxy)
        if return_proposals and pred.proposals is not None:
            corners = np.asarray(pred.proposals["corners"], dtype=np.float64)  # (N, P, 8, 3)
            center, dims, R = _box_from_corners(corners)
            p_proj = box_to_2d(corners, K, size)[0]
            conf = np.asarray(pred.proposals["confidence"], dtype=np.float64)
            proposals = [
                tuple(
                    Proposal(
                        center_cam=_frozen(center[i, j], (3,)),
                        dimensions=_frozen(dims[i, j], (3,)),
                        R_cam=_frozen(R[i, j], (3, 3)),
                        bbox3D_cam=_frozen(corners[i, j], (8, 3)),
                        bbox2D_proj=_frozen(p_proj[i, j], (4,)),
                        confidence=float(conf[i, j]),
                    )
                    for j in range(corners.shape[1])
                )
                for i in range(len(xyxy))
            ]
        return Boxes3D([
            Box3D(
                bbox2D=_frozen(xyxy[i], (4,)),
                depth=float(z[i]),
                center_cam=_frozen(pred.center[i], (3,)),
                dimensions=_frozen(pred.dims[i], (3,)),
                R_cam=_frozen(pred.R[i], (3, 3)),
                bbox3D_cam=_frozen(pred.corners[i], (8, 3)),
                bbox2D_proj=_frozen(proj[i], (4,)),
                confidence=float(pred.confidence[i]),
                label=labels[i],
                proposals=proposals[i],
                score=score_list[i],
            )
            for i in range(len(xyxy))
        ], K, (width, height))


#: Channel orders :func:`image_to_rgb` accepts for arrays.
IMAGE_FORMATS = ("RGB", "BGR")


def image_to_rgb(image: Any, image_format: str = "RGB") -> np.ndarray:
    """An (H, W, 3) uint8 RGB array from a path (decoded by OpenCV), an (H, W, 3) uint8 array in
    ``image_format`` channel order (``"RGB"`` or ``"BGR"``) or a PIL image (converted to RGB; duck-typed, PIL is
    not a dependency). ``image_format`` applies to arrays only: files and PIL images know their channel order."""
    if image_format not in IMAGE_FORMATS:
        raise InputError(f"image_format: expected one of {', '.join(IMAGE_FORMATS)}, got {image_format!r}")
    if not isinstance(image, (np.ndarray, str, os.PathLike)) and callable(getattr(image, "convert", None)) \
            and hasattr(image, "mode"):
        image = np.asarray(image.convert("RGB"))
    elif isinstance(image, np.ndarray) and image_format == "BGR":
        return np.ascontiguousarray(load_image(image, "image (BGR)")[:, :, ::-1])
    return load_image(image)


def _scores_of(scores: Sequence[float] | np.ndarray | None, n: int) -> list[float | None]:
    """Per-box 2D scores (None where absent or NaN): ``scores`` must give one number per box."""
    if scores is None:
        return [None] * n
    try:
        arr = np.asarray(scores, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError("scores: must be numbers, one per box") from None
    if arr.shape != (n,):
        raise InputError(f"scores: expected one score per box ({n}), got {arr.size}")
    return [None if np.isnan(v) else float(v) for v in arr]
