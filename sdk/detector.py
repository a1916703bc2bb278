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

import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from catfree3d.box3d import ROUND_DIGITS, Box3D, Proposal, frozen_array, json_ready, plain_json
from catfree3d.errors import InputError
from catfree3d.masks import check_erode_px, load_masks, masked_map_depths
from catfree3d.models_spec import DepthMapRule
from catfree3d.inputs import (
    check_boxes,
    check_depths,
    check_K,
    check_K_for_image,
    check_proposals,
    check_sampling,
    default_intrinsics,
    load_image,
    map_depths,
    map_in_metres,
    real_array,
)
from catfree3d.runtime.box_fit import BOX_KINDS
from catfree3d.runtime.geometry import box_to_2d
from catfree3d.runtime.prompts import SPREAD_WIDTH

if TYPE_CHECKING:
    from catfree3d.boxes import Boxes3D
    from catfree3d.runtime.bundle import Bundle

#: The public names; the records Box3D and Proposal and their JSON helpers live in :mod:`catfree3d.box3d`.
__all__ = ["BOX_KINDS", "DEPTH_KINDS", "IMAGE_FORMATS", "ROUND_DIGITS", "Box3D", "Detector3D", "Proposal", "image_to_rgb",
           "json_ready", "plain_json"]


#: What the caller's depth measures: the box centre's camera z, or the visible surface (a depth map, a LiDAR return).
DEPTH_KINDS = ("center", "surface")


def _box_depths(depth: float | Sequence[float] | np.ndarray | None,
                depth_map: str | os.PathLike[str] | np.ndarray | None, depth_scale: float | None,
                masks: str | os.PathLike[str] | np.ndarray | None, xyxy: np.ndarray, size: tuple[int, int],
                rule: DepthMapRule, mask_erode_px: int = 0) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Per-box depths (N,) m of boxes (N, 4) xyxy px of an image of ``size`` (W, H): ``depth``, with the NaN ones
    (all of them without ``depth``) read from ``depth_map`` by the bundle's depth-map ``rule``, or over the box's
    pixels of ``masks`` (:mod:`catfree3d.masks`; each eroded by ``mask_erode_px`` pixels first); the depth-map
    spreads (N, SPREAD_WIDTH) of those (NaN rows elsewhere; None without a map) and which ones they are (N,) bool."""
    if depth is None and depth_map is None:
        raise InputError("give depth (metres per box) or depth_map")
    if masks is not None and depth_map is None:
        raise InputError("masks: give depth_map too (a mask selects the pixels of the depth map a box reads)")
    if check_erode_px(mask_erode_px, "mask_erode_px") and masks is None:
        raise InputError("mask_erode_px: give masks too (it erodes each box's mask before the depth map is read)")
    if depth_map is None:
        return check_depths(depth, len(xyxy)), None, np.zeros(len(xyxy), dtype=bool)
    z = np.full(len(xyxy), np.nan)
    if depth is not None:
        given = real_array(depth, "depth", max_ndim=1)
        if given.ndim == 1 and given.shape != z.shape:
            raise InputError(f"depth: expected one depth per box ({len(z)}), got shape {given.shape}")
        z = np.broadcast_to(given, z.shape).copy()
    from_map = np.isnan(z)
    spread = np.full((len(xyxy), SPREAD_WIDTH), np.nan)
    dmap, indices = map_in_metres(depth_map, size, depth_scale), np.flatnonzero(from_map).tolist()
    if masks is None:
        z[from_map], spread[from_map] = map_depths(dmap, xyxy[from_map], "depth_map", indices, rule=rule)
    else:
        z[from_map], spread[from_map] = masked_map_depths(dmap, xyxy[from_map],
                                                          load_masks(masks, len(xyxy), size)[from_map],
                                                          "depth_map", indices, rule=rule, erode_px=mask_erode_px)
    return check_depths(z, len(xyxy), "depth"), spread, from_map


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
    ``mirror``: also predict in the mirrored image and keep, per object, the proposal with the smallest predicted
    error among both views' (None: the bundle's ``sampling.mirror``); it runs the backbone twice.
    ``refine``: move each tight 2D box (``box_kind="tight"``, a detector's) onto the object the first prediction
    saw and predict again where it moved (None: where the bundle's spec has ``sampling.refine``;
    :mod:`catfree3d.runtime.box_refine`); it runs the prompt encoder and the denoiser twice when a box moves.
    Raises BundleError for a missing or tampered bundle, InputError for an unknown provider or a bad thread count,
    TypeError for a ``bundle`` that is neither a path nor a Bundle.

    ``predict`` validates like the command line (the limits and ranges of :mod:`catfree3d.inputs`), raising
    InputError (a ValueError) naming the argument, the box and the problem, or TypeError for an image that is
    neither a path, an array nor a PIL image. Image files are used in their stored pixel frame (EXIF orientation ignored).
    """

    def __init__(
        self,
        bundle: str | os.PathLike[str] | Bundle | None = None,
        providers: Sequence[str] | None = None,
        threads: int | None = None,
        expected_sha256: str | None = None,
        variant: str | None = None,
        mirror: bool | None = None,
        refine: bool | None = None,
    ) -> None:
        from catfree3d.runtime.bundle import Bundle, default_bundle_path
        from catfree3d.runtime.errors import BundleError
        from catfree3d.runtime.pipeline import Pipeline

        if not isinstance(bundle, Bundle):
            bundle = Bundle.load(default_bundle_path() if bundle is None else bundle, variant=variant,
                                 expected_sha256=expected_sha256)
        else:
            if expected_sha256 is not None and bundle.sha256 != str(expected_sha256).lower():
                raise BundleError(f"manifest.json: sha256 {bundle.sha256[:12]}... is not the expected "
                                  f"{str(expected_sha256)[:12]}... (another or a modified bundle)")
            if variant is not None and bundle.variant != variant:
                raise InputError(f"variant={variant!r}: the Bundle given was loaded as variant {bundle.variant!r}")
        self.bundle = bundle
        for name, flag in (("mirror", mirror), ("refine", refine)):
            if flag is not None and not isinstance(flag, bool):
                raise TypeError(f"{name}: expected True, False or None, got {type(flag).__name__}")
        self._pipeline = Pipeline(bundle, providers=providers, threads=threads, mirror=mirror, refine=refine)
        self._image: tuple[Any, np.ndarray] | None = None  # set_image: (features, (W, H))

    @property
    def providers(self) -> list[str]:
        """The onnxruntime execution providers the sessions actually run on, in order (CPU last)."""
        return list(self._pipeline.providers)

    @property
    def mirror(self) -> bool:
        """Whether predictions also use the mirrored image (the ``mirror`` argument, else the bundle's default)."""
        return self._pipeline.mirror

    @property
    def refine(self) -> bool:
        """Whether tight 2D boxes are refined before a second pass (the ``refine`` argument, else the bundle's)."""
        return self._pipeline.refine

    @property
    def variant(self) -> str | None:
        """The bundle variant in use (``"int8"``: the int8 backbone), None for the bundle's default graphs."""
        return self.bundle.variant

    def predict(
        self,
        image: str | os.PathLike[str] | np.ndarray | Any,
        boxes: Sequence[Sequence[float]] | np.ndarray,
        depth: float | Sequence[float] | np.ndarray | None = None,
        K: Sequence[Sequence[float]] | np.ndarray | None = None,
        *,
        depth_map: str | os.PathLike[str] | np.ndarray | None = None,
        depth_scale: float | None = None,
        masks: str | os.PathLike[str] | np.ndarray | None = None,
        mask_erode_px: int = 0,
        depth_kind: str | Sequence[str] | None = None,
        box_kind: str | Sequence[str] = "tight",
        labels: Sequence[Any] | None = None,
        samples: int | None = None,
        steps: int | None = None,
        seed: int = 0,
        return_proposals: bool = False,
        scores: Sequence[float] | np.ndarray | None = None,
        boxes_format: str = "xyxy",
        image_format: str = "RGB",
    ) -> Boxes3D:
        """One Box3D per input box, in input order, as a :class:`catfree3d.boxes.Boxes3D`.

        image: a path, an (H, W, 3) uint8 array in ``image_format`` channel order (``"RGB"``, the default, or
        ``"BGR"`` for OpenCV frames, e.g. ``cv2.VideoCapture``) or a PIL image. boxes: (N, 4) pixels in
        ``boxes_format``: ``"xyxy"`` (x1, y1, x2, y2), ``"xywh"`` (top-left x, y, width, height: COCO) or
        ``"cxcywh"`` (centre and size). depth: metres, a scalar for all boxes or (N,); or ``depth_map``: an
        (H, W) array of metres or a depth file (16-bit PNG, .npy), read per box by the ``--depth-map`` rule (median
        of the valid depths in the box's central 50% x 50%; 0 and non-finite values are missing), times
        ``depth_scale`` (default: PNG millimetres, arrays and .npy metres); with both, the map gives the depths of
        the boxes whose ``depth`` is NaN. A box read from the map also gives the model the spread of the map's depths
        over the box (a thin object before a far background, an occluder in front). masks: a segmenting
        detector's masks of the boxes, (N, H, W) bool (or numbers in [0, 1]) or an (H, W) label image (k + 1 = box
        k), an array or a ``.npy`` / label ``.png`` file (:mod:`catfree3d.masks`): each box read from
        ``depth_map`` then takes the median over its own pixels instead of the rule's region (for bundles trained
        on such reads, whose prompt has the ``masked`` field). mask_erode_px: erode each box's mask by that many
        pixels first (0..50; :func:`catfree3d.masks.erode_mask`), where the map's edges are smeared or the masks
        spill past the object (a depth network's or a stereo sensor's map, a segmenter's coarse masks).
        depth_kind: "center" (the box centre's camera z; the default for ``depth``) or "surface" (the visible
        surface, as a depth sensor sees it; the default for depths read from ``depth_map``): the model then places
        the centre behind it; one string for all boxes or one per box.
        box_kind: "tight" (the default: a 2D detector's box, tight around the visible object, left as a hint),
        "projected" (the projection of the object's 3D box clipped to the image, as datasets labelled in 3D give,
        e.g. nuScenes and KITTI in Omni3D: the chosen box is moved so that its corners project onto the box) or
        "exact" (tight and exact: an annotator's box, a segmentation mask's extent, GT: the chosen box is grown
        where its projection falls short of the box), :mod:`catfree3d.runtime.box_fit`; one string for all boxes
        or one per box.
        K: (3, 3) pinhole matrix; None assumes :func:`catfree3d.inputs.default_intrinsics` (60 deg horizontal
        field of view, principal point at the centre). labels / scores: N values passed through to
        ``Box3D.label`` / ``Box3D.score`` (a 2D detector's scores; NaN: none). samples: proposals per object;
        steps: DDIM steps (None: the bundle's defaults); seed: noise seed (same seed, same result);
        return_proposals: keep every proposal in ``Box3D.proposals``.
        """
        sampling = self.bundle.spec.sampling  # checked before the image is decoded (and again in _predict)
        check_sampling(sampling.samples if samples is None else samples,
                       sampling.steps if steps is None else steps, seed)
        rgb = image_to_rgb(image, image_format)
        return self._predict(rgb, None, boxes, depth, K, depth_map=depth_map, depth_scale=depth_scale,
                             masks=masks, mask_erode_px=mask_erode_px, depth_kind=depth_kind, box_kind=box_kind,
                             labels=labels, scores=scores,
                             samples=samples, steps=steps, seed=seed, return_proposals=return_proposals,
                             boxes_format=boxes_format)

    def set_image(self, image: str | os.PathLike[str] | np.ndarray | Any, image_format: str = "RGB") -> None:
        """Run the image backbone once on ``image`` (as in :meth:`predict`) and keep its features, so that
        :meth:`predict_boxes` can prompt it many times (as segment-anything's ``SamPredictor.set_image``)."""
        rgb = image_to_rgb(image, image_format)
        self._image = (self._pipeline.encode_image(rgb), (rgb.shape[1], rgb.shape[0]))

    def predict_boxes(
        self,
        boxes: Sequence[Sequence[float]] | np.ndarray,
        depth: float | Sequence[float] | np.ndarray | None = None,
        K: Sequence[Sequence[float]] | np.ndarray | None = None,
        *,
        depth_map: str | os.PathLike[str] | np.ndarray | None = None,
        depth_scale: float | None = None,
        masks: str | os.PathLike[str] | np.ndarray | None = None,
        mask_erode_px: int = 0,
        depth_kind: str | Sequence[str] | None = None,
        box_kind: str | Sequence[str] = "tight",
        labels: Sequence[Any] | None = None,
        samples: int | None = None,
        steps: int | None = None,
        seed: int = 0,
        return_proposals: bool = False,
        scores: Sequence[float] | np.ndarray | None = None,
        boxes_format: str = "xyxy",
    ) -> Boxes3D:
        """:meth:`predict` on the image of the last :meth:`set_image` (the same options but ``image_format``, and
        the same result as ``predict(image, boxes, ...)``). Each call runs only the prompt encoder and the
        sampler; a ``depth_map`` must have that image's size."""
        if self._image is None:
            raise InputError("predict_boxes: call set_image(image) first")
        return self._predict(None, self._image, boxes, depth, K, depth_map=depth_map, depth_scale=depth_scale,
                             masks=masks, mask_erode_px=mask_erode_px, depth_kind=depth_kind, box_kind=box_kind,
                             labels=labels, scores=scores,
                             samples=samples, steps=steps, seed=seed, return_proposals=return_proposals,
                             boxes_format=boxes_format)

    def _predict(
        self,
        rgb: np.ndarray | None,
        encoded: tuple[Any, tuple[int, int]] | None,
        boxes: Sequence[Sequence[float]] | np.ndarray,
        depth: float | Sequence[float] | np.ndarray | None,
        K: Sequence[Sequence[float]] | np.ndarray | None,
        *,
        depth_map: str | os.PathLike[str] | np.ndarray | None,
        depth_scale: float | None,
        masks: str | os.PathLike[str] | np.ndarray | None,
        mask_erode_px: int,
        depth_kind: str | Sequence[str] | None,
        box_kind: str | Sequence[str],
        labels: Sequence[Any] | None,
        scores: Sequence[float] | np.ndarray | None,
        samples: int | None,
        steps: int | None,
        seed: int,
        return_proposals: bool,
        boxes_format: str,
    ) -> Boxes3D:
        """Shared by predict and predict_boxes: the image ``rgb`` (H, W, 3), or ``encoded`` = the (ImageFeatures,
        (W, H)) of set_image; validates every argument as :meth:`predict` documents."""
        from catfree3d.box_formats import to_xyxy
        from catfree3d.boxes import Boxes3D

        sampling = self.bundle.spec.sampling
        samples, steps, seed = check_sampling(sampling.samples if samples is None else samples,
                                              sampling.steps if steps is None else steps, seed)
        width, height = (rgb.shape[1], rgb.shape[0]) if rgb is not None else encoded[1]  # type: ignore[index]
        xyxy = check_boxes(to_xyxy(boxes, boxes_format), (width, height))
        check_proposals(len(xyxy), samples, "boxes")
        if masks is not None and "masked" not in self.bundle.spec.prompt_fields:
            raise InputError("masks: this bundle was not trained on masked depth reads (its prompt has no 'masked' "
                             "field): leave masks out, or use a bundle trained with mask_read_prob")
        z, spread, from_map = _box_depths(depth, depth_map, depth_scale, masks, xyxy, (width, height),
                                          self.bundle.spec.depth_map_rule, mask_erode_px)
        if depth_kind is None:
            depth_kind = ["surface" if m else "center" for m in from_map]
        kinds = per_box_kinds("depth_kind", depth_kind, DEPTH_KINDS, len(xyxy))
        box_kinds = per_box_kinds("box_kind", box_kind, BOX_KINDS, len(xyxy))
        K = default_intrinsics((width, height)) if K is None else check_K_for_image(check_K(K), (width, height))
        if labels is not None and (isinstance(labels, (str, bytes)) or not isinstance(labels, Sequence)):
            raise TypeError(f"labels: expected a sequence of one label per box, got {type(labels).__name__}")
        labels = (None,) * len(xyxy) if labels is None else tuple(labels)
        if len(labels) != len(xyxy):
            raise InputError(f"labels: expected one label per box ({len(xyxy)}), got {len(labels)}")
        score_list = _scores_of(scores, len(xyxy))
        if len(xyxy) == 0:
            return Boxes3D([], K, (width, height))
        surface = np.array([k == "surface" for k in kinds], dtype=bool)
        if rgb is not None:
            pred = self._pipeline.predict(rgb, xyxy, z, K, samples=samples, steps=steps, seed=seed,
                                          return_proposals=return_proposals, surface=surface, box_kinds=box_kinds,
                                          map_spread=spread)
        else:
            pred = self._pipeline.predict_objects(encoded[0], xyxy, z, K, surface,  # type: ignore[index]
                                                  box_kinds, spread, samples, steps, seed,
                                                  return_proposals=return_proposals)
        size = np.array([width, height], dtype=np.float64)
        proj = box_to_2d(pred.corners, K, size)[0]
        proposals: list[tuple[Proposal, ...] | None] = [None] * len(xyxy)
        if return_proposals and pred.proposals is not None:
            corners = np.asarray(pred.proposals["corners"], dtype=np.float64)  # (N, P, 8, 3)
            center, dims, R = pred.proposals["center"], pred.proposals["dims"], pred.proposals["R"]
            p_proj = box_to_2d(corners, K, size)[0]
            conf = np.asarray(pred.proposals["confidence"], dtype=np.float64)
            proposals = [
                tuple(
                    Proposal(
                        center_cam=frozen_array(center[i, j], (3,)),
                        dimensions=frozen_array(dims[i, j], (3,)),
                        R_cam=frozen_array(R[i, j], (3, 3)),
                        bbox3D_cam=frozen_array(corners[i, j], (8, 3)),
                        bbox2D_proj=frozen_array(p_proj[i, j], (4,)),
                        confidence=float(conf[i, j]),
                    )
                    for j in range(corners.shape[1])
                )
                for i in range(len(xyxy))
            ]
        return Boxes3D([
            Box3D(
                bbox2D=frozen_array(xyxy[i], (4,)),
                depth=float(z[i]),
                center_cam=frozen_array(pred.center[i], (3,)),
                dimensions=frozen_array(pred.dims[i], (3,)),
                R_cam=frozen_array(pred.R[i], (3, 3)),
                bbox3D_cam=frozen_array(pred.corners[i], (8, 3)),
                bbox2D_proj=frozen_array(proj[i], (4,)),
                confidence=float(pred.confidence[i]),
                label=labels[i],
                proposals=proposals[i],
                depth_kind=kinds[i],
                box_kind=box_kinds[i],
                out_of_range=pred.out_of_range[i],
                score=score_list[i],
                spread_m=float(pred.spread_m[i]),
                spread_deg=float(pred.spread_deg[i]),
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


def per_box_kinds(name: str, given: str | Sequence[str], allowed: tuple[str, ...], n: int) -> tuple[str, ...]:
    """One of ``allowed`` per box (n boxes) from the caller's ``given``: one string for all, or one per box;
    InputError naming ``name`` otherwise."""
    kinds = (given,) * n if isinstance(given, str) else tuple(given)
    if len(kinds) != n or any(k not in allowed for k in kinds):
        raise InputError(f"{name}: expected {' or '.join(allowed)}, or one of them per box ({n}), got {given!r}")
    return kinds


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
