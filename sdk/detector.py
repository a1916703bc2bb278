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
from catfree3d.inputs import (
    check_boxes,
    check_depths,
    check_K,
    check_K_for_image,
    check_proposals,
    check_sampling,
    default_intrinsics,
    depths_from_map,
    load_image,
    map_in_metres,
)
from catfree3d.runtime.geometry import box_to_2d

if TYPE_CHECKING:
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


#: What the caller's depth measures: the box centre's camera z, or the visible surface (a depth map, a LiDAR return).
DEPTH_KINDS = ("center", "surface")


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
    depth: float  #: the input depth, metres: the box centre's camera z, or the visible surface's (``depth_kind``)
    center_cam: np.ndarray  #: (3,) box centre in the camera frame, metres (center_cam[2] == depth for "center")
    dimensions: np.ndarray  #: (3,) [w, h, l] metres
    R_cam: np.ndarray  #: (3, 3) object -> camera rotation, columns = the object's axes
    bbox3D_cam: np.ndarray  #: (8, 3) corners in the camera frame, metres, Omni3D vertex order
    bbox2D_proj: np.ndarray  #: (4,) xyxy pixels: extent of the projected corners (near-clipped, unclipped to image)
    confidence: float  #: exp(-mu) > 0 of the chosen proposal; higher = more certain (ranks objects)
    label: Any = None  #: passed through from the input untouched
    proposals: tuple[Proposal, ...] | None = None  #: every sampled hypothesis when asked for
    depth_kind: str = "center"  #: what ``depth`` measures: "center" or "surface"
    #: why the input or result lies outside what the model was trained on ("depth", "box_size", "dimensions");
    #: empty when inside. Such a result is an extrapolation: its confidence does not vouch for it.
    out_of_range: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values (floats rounded to ROUND_DIGITS places; ``proposals`` only when present)."""
        out: dict[str, Any] = {
            "label": self.label,
            "bbox2D": json_ready(self.bbox2D),
            "depth": json_ready(self.depth),
            "depth_kind": self.depth_kind,
            **_box_fields(self),
            "out_of_range": bool(self.out_of_range),
            "out_of_range_reason": ", ".join(self.out_of_range) or None,
        }
        if self.proposals is not None:
            out["proposals"] = [p.to_dict() for p in self.proposals]
        return out


class Detector3D:
    """Category-agnostic 3D boxes from 2D boxes, depths and intrinsics (CatFree3D), on onnxruntime.

    ``bundle``: a bundle folder (str / Path), a loaded :class:`catfree3d.runtime.bundle.Bundle`, or None for the
    shipped default bundle. ``providers``: onnxruntime execution providers in order of preference, full or short
    names (``"cuda"``); default CPU, and CPU is always the fallback.
    ``threads``: intra-op threads of the process-wide onnxruntime pool (default: onnxruntime's choice; the pool
    is sized once per process). The sessions are loaded once; one Detector may
    serve several threads at once, and each call gives the same result as the same call made alone.
    ``expected_sha256``: pin the bundle: the sha256 of its ``manifest.json`` (``Detector3D().bundle.sha256``), which
    covers every file of the bundle; any other bundle raises BundleError.
    Raises BundleError for a missing or tampered bundle, InputError for an unknown provider or a bad thread count,
    TypeError for a ``bundle`` that is neither a path nor a Bundle.

    ``predict`` validates like the command line (the limits and ranges of :mod:`catfree3d.inputs`), raising
    InputError (a ValueError) naming the argument, the box and the problem, or TypeError for an image that is
    neither a path nor an array. Image files are used in their stored pixel frame (EXIF orientation ignored).
    """

    def __init__(
        self,
        bundle: str | os.PathLike[str] | Bundle | None = None,
        providers: Sequence[str] | None = None,
        threads: int | None = None,
        expected_sha256: str | None = None,
    ) -> None:
        from catfree3d.runtime.bundle import Bundle, default_bundle_path
        from catfree3d.runtime.errors import BundleError
        from catfree3d.runtime.pipeline import Pipeline

        if not isinstance(bundle, Bundle):
            bundle = Bundle.load(default_bundle_path() if bundle is None else bundle, expected_sha256=expected_sha256)
        elif expected_sha256 is not None and bundle.sha256 != str(expected_sha256).lower():
            raise BundleError(f"manifest.json: sha256 {bundle.sha256[:12]}... is not the expected "
                              f"{str(expected_sha256)[:12]}... (another or a modified bundle)")
        self.bundle = bundle
        self._pipeline = Pipeline(bundle, providers=providers, threads=threads)

    def predict(
        self,
        image: str | os.PathLike[str] | np.ndarray,
        boxes: Sequence[Sequence[float]] | np.ndarray,
        depth: float | Sequence[float] | np.ndarray | None = None,
        K: Sequence[Sequence[float]] | np.ndarray | None = None,
        *,
        depth_map: str | os.PathLike[str] | np.ndarray | None = None,
        depth_scale: float | None = None,
        depth_kind: str | Sequence[str] | None = None,
        labels: Sequence[Any] | None = None,
        samples: int | None = None,
        steps: int | None = None,
        seed: int = 0,
        return_proposals: bool = False,
    ) -> list[Box3D]:
        """One Box3D per input box, in input order.

        image: a path or an (H, W, 3) uint8 RGB array. boxes: (N, 4) xyxy pixels. depth: metres, a scalar for all
        boxes or (N,); or instead ``depth_map``: an (H, W) array of metres or a depth file (16-bit PNG, .npy),
        read per box by the ``--depth-map`` rule (median of the valid depths in the box's central 50% x 50%;
        0 and non-finite values are missing), times ``depth_scale`` (default: PNG millimetres, arrays and .npy
        metres). depth_kind: "center" (the box centre's camera z; the default for ``depth``) or "surface" (the
        visible surface, as a depth sensor sees it; implied by ``depth_map``): the model then places the centre
        behind it. K: (3, 3) pinhole matrix; None assumes :func:`catfree3d.inputs.default_intrinsics` (60 deg
        horizontal field of view, principal point at the centre). labels: N values passed through to
        ``Box3D.label``. samples: proposals per object; steps: DDIM steps (None: the bundle's defaults); seed:
        noise seed (same seed, same result); return_proposals: keep every proposal in ``Box3D.proposals``.
        """
        sampling = self.bundle.spec.sampling
        samples, steps, seed = check_sampling(sampling.samples if samples is None else samples,
                                              sampling.steps if steps is None else steps, seed)
        rgb = load_image(image)
        height, width = rgb.shape[:2]
        xyxy = check_boxes(boxes, (width, height))
        check_proposals(len(xyxy), samples, "boxes")
        if (depth is None) == (depth_map is None):
            raise InputError("give exactly one of depth (metres per box) and depth_map")
        if depth_kind is None:
            depth_kind = "surface" if depth_map is not None else "center"
        kinds = (depth_kind,) * len(xyxy) if isinstance(depth_kind, str) else tuple(depth_kind)
        if len(kinds) != len(xyxy) or any(k not in DEPTH_KINDS for k in kinds):
            raise InputError(f"depth_kind: expected {' or '.join(DEPTH_KINDS)}, or one of them per box "
                             f"({len(xyxy)}), got {depth_kind!r}")
        if depth_map is not None:
            z = check_depths(depths_from_map(map_in_metres(depth_map, (width, height), depth_scale), xyxy),
                             len(xyxy), "depth_map")
        else:
            z = check_depths(depth, len(xyxy))
        K = default_intrinsics((width, height)) if K is None else check_K_for_image(check_K(K), (width, height))
        if labels is not None and (isinstance(labels, (str, bytes)) or not isinstance(labels, Sequence)):
            raise TypeError(f"labels: expected a sequence of one label per box, got {type(labels).__name__}")
        labels = (None,) * len(xyxy) if labels is None else tuple(labels)
        if len(labels) != len(xyxy):
            raise InputError(f"labels: expected one label per box ({len(xyxy)}), got {len(labels)}")
        if len(xyxy) == 0:
            return []
        pred = self._pipeline.predict(
            rgb, xyxy, z, K, samples=samples, steps=steps, seed=seed, return_proposals=return_proposals,
            surface=np.array([k == "surface" for k in kinds], dtype=bool),
        )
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
        return [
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
                depth_kind=kinds[i],
                out_of_range=pred.out_of_range[i],
            )
            for i in range(len(xyxy))
        ]
