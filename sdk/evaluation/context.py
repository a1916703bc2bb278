"""The evaluation's per-image context: the GT 2D box and depth of every evaluated object of an image, optionally
corrupted, and the image's shared work.

As in the paper's evaluation, each evaluated object (an object not ``ignore``d by the data's rules) is prompted
with its ground-truth 2D box (the one rule of :mod:`catfree3d.gt_prompts`, which training shares;
:attr:`ImageContext.box_source` records the source per object) and depth: the GT ``depth`` (camera z of the 3D
box centre, metres).

GT boxes are rebuilt from ``center_cam``, ``dimensions`` and ``R_cam`` (R projected onto the nearest rotation;
:func:`catfree3d.gt_prompts.gt_corners`) rather than read from ``bbox3D_cam``: files round their numbers
(``catfree3d synth`` writes 6 decimals), and the metrics reject corners that are not a box to 1e-6 of its
diagonal, which would score a small object's own GT box as invalid. The loader has already checked
``bbox3D_cam`` against the rebuilt corners (1e-3 of the diagonal).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from catfree3d.box_noise import BoxNoise, perturb_boxes, perturb_depths
from catfree3d.conditions import CONDITION_SEED, Condition, apply_condition
from catfree3d.data import ImageRecord, Object3D
from catfree3d.depth_degrade import DEGRADE_SEED, MapDegradation, degrade_depth_map
from catfree3d.depth_prompts import masked_surface_depths, record_depth_map, surface_depths
from catfree3d.errors import InputError
from catfree3d.gt_prompts import gt_box_2d, gt_corners, projected_box_2d
from catfree3d.models_spec import DepthMapRule

_MASK = (1 << 64) - 1  # SeedSequence takes non-negative integers


@dataclass
class ImageContext:
    """One image under evaluation: its record, the evaluated objects and their GT prompts.

    ``boxes`` (N, 4) xyxy pixels and ``depths`` (N,) metres are the clean GT prompts, ``boxes_proj`` (N, 4) px the
    projected 3D boxes clipped to the image (the 2D box of data labelled in 3D alone), ``gt_corners`` (N, 8, 3)
    the GT boxes (camera frame, m). ``cache`` holds per-image work that methods share across settings and seeds
    (the model's image features), so the image is encoded once however many settings run. ``masked_reads``: whether
    :meth:`map_depths` reads over each object's ideal mask (set by :meth:`prompts`: ``--depth-source map-masked``);
    ``map_degradation``: how :meth:`map_depths` degrades the image's map first, as a real depth source's (set by
    :meth:`prompts`: ``--depth-map-degrade``; None: the exact map); ``mask_erode_px``: how many pixels each ideal
    mask is eroded by first (set by :meth:`prompts`: ``--mask-erode``); ``condition``: the image is seen in it
    (night, haze: :func:`catfree3d.conditions.apply_condition`, one fixed draw of its noise per image; None: as it
    is), by every method and setting.
    """

    record: ImageRecord
    objects: list[Object3D]
    boxes: np.ndarray
    box_source: list[str]
    boxes_proj: np.ndarray
    depths: np.ndarray
    gt_corners: np.ndarray
    cache: dict = field(default_factory=dict)
    masked_reads: bool = False
    map_degradation: MapDegradation | None = None
    mask_erode_px: int = 0
    condition: Condition | None = None
    _image: np.ndarray | None = field(default=None, init=False, repr=False)

    @classmethod
    def from_record(cls, record: ImageRecord, condition: Condition | None = None) -> "ImageContext":
        """The context of ``record`` with its non-ignored objects (possibly none), seen in ``condition``."""
        objects = [obj for obj in record.objects if not obj.ignore]
        size = (record.width, record.height)
        pairs = [gt_box_2d(obj, record.K, size) for obj in objects]
        return cls(
            record=record,
            objects=objects,
            boxes=np.array([b for b, _ in pairs], dtype=np.float64).reshape(-1, 4),
            box_source=[s for _, s in pairs],
            boxes_proj=np.array([projected_box_2d(obj, record.K, size) for obj in objects],
                                dtype=np.float64).reshape(-1, 4),
            depths=np.array([obj.depth for obj in objects], dtype=np.float64),
            gt_corners=np.array([gt_corners(obj) for obj in objects], dtype=np.float64).reshape(-1, 8, 3),
            condition=condition,
        )

    @property
    def image_rgb(self) -> np.ndarray:
        """The image (H, W, 3) uint8 RGB, read on first use and seen in :attr:`condition`; InputError when
        unreadable or of the wrong size, or when a condition needs the image's depth map and it has none."""
        if self._image is None:
            self._image = seen_image(self.record, self.condition)
        return self._image

    def prompts(
        self, box_noise: BoxNoise, depth_noise: float, rng: np.random.Generator, depth_source: str = "gt",
        prompt_boxes: str = "gt", depth_map_rule: DepthMapRule | None = None,
        map_degradation: MapDegradation | None = None, mask_erode_px: int = 0,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Prompt boxes (N, 4) px, depths (N,) m and surface flags (N,) bool.

        Boxes (``prompt_boxes`` "gt": :attr:`boxes`, "projected": :attr:`boxes_proj`) are corrupted by
        ``box_noise``. ``depth_source`` "gt": the GT centre depth times
        exp(N(0, depth_noise^2)) (``surface`` False); "map": the visible-surface depth of each (noisy) box read from
        the image's depth map by the ``--depth-map`` rule ``depth_map_rule`` (the bundle's, required with "map";
        ``surface`` True; the whole box's where the rule's region holds no valid depth), or the GT centre depth where
        the box holds none;
        "map-masked": the same read over each object's ideal mask (:attr:`masked_reads`, which this sets for the
        method's own reads of the map); with ``map_degradation`` (:attr:`map_degradation`, set likewise) both read
        the map degraded as a real depth source's, the masks still from the exact map; ``mask_erode_px``
        (:attr:`mask_erode_px`, set likewise) erodes each mask by that many pixels first. The generator is always
        advanced by the same draws (box noise first, then depth), so two settings given generators in the same
        state see the same noise.
        """
        clean = self.boxes_proj if prompt_boxes == "projected" else self.boxes
        boxes = perturb_boxes(clean, (self.record.width, self.record.height), box_noise, rng)
        depths = perturb_depths(self.depths, depth_noise, rng)
        surface = np.zeros(len(depths), dtype=bool)
        self.masked_reads = depth_source == "map-masked"
        self.map_degradation = map_degradation
        self.mask_erode_px = mask_erode_px
        if depth_source in ("map", "map-masked"):
            if depth_map_rule is None:
                raise ValueError('depth_source "map" needs the depth-map rule of the bundle under test')
            measured = self.map_depths(boxes, depth_map_rule)[0]
            surface = np.isfinite(measured)
            depths = np.where(surface, measured, depths)
        return boxes, depths, surface

    def map_depths(self, boxes: np.ndarray, rule: DepthMapRule) -> tuple[np.ndarray, np.ndarray]:
        """Surface depths (N,) m and the spreads of the boxes' depths around them (N, 4) of boxes (N, 4) px by the
        depth-map ``rule`` (:func:`catfree3d.depth_prompts.surface_depths`, NaN where none; with :attr:`masked_reads`
        over each object's ideal mask where it shows, :func:`catfree3d.depth_prompts.masked_surface_depths`) on the
        image's depth map (read once; degraded by :attr:`map_degradation`, the same for every seed and setting);
        InputError when the image has none."""
        if "depth_map" not in self.cache:
            self.cache["depth_map"] = record_depth_map(self.record)
            if self.cache["depth_map"] is None:
                raise InputError(f"{self.record.file_path}: image {self.record.id}: --depth-source map needs "
                                 "a depth map (depth_path) for every image")
        exact, read = self.cache["depth_map"], self.cache["depth_map"]
        if self.map_degradation is not None:
            if ("depth_map", self.map_degradation) not in self.cache:
                rng = np.random.default_rng([DEGRADE_SEED, self.record.id & _MASK])
                self.cache["depth_map", self.map_degradation] = degrade_depth_map(
                    exact, self.map_degradation, rng, self.record.K, self.ground_down())
            read = self.cache["depth_map", self.map_degradation]
        key = ("map_depths", rule, self.masked_reads, self.map_degradation, self.mask_erode_px,
               np.ascontiguousarray(boxes, dtype=np.float64).tobytes())
        if key not in self.cache:
            self.cache[key] = (masked_surface_depths(read, boxes, rule, self.record.K, self.objects, exact,
                                                     self.mask_erode_px)
                               if self.masked_reads else surface_depths(read, boxes, rule))
        return self.cache[key]

    def ground_down(self) -> np.ndarray:
        """The ground's down direction (3,) in the camera frame, from the objects' GT rotations (an upright object's
        height axis, ``R_cam[:, 1]``, points down; their mean, each turned to point down the image); (0, 1, 0) for
        an image without objects. A LiDAR degradation casts its beams level with it."""
        axes = np.array([obj.R_cam[:, 1] for obj in self.objects]).reshape(-1, 3)
        if not len(axes):
            return np.array([0.0, 1.0, 0.0])
        mean = (axes * np.where(axes[:, 1:2] < 0, -1.0, 1.0)).mean(axis=0)
        return mean / np.linalg.norm(mean)

    def box_kinds(self, prompt_boxes: str = "gt", box_kind: str = "auto") -> np.ndarray:
        """What the method is told each prompt box is, (N,) str of :data:`catfree3d.runtime.box_fit.BOX_KINDS`:
        ``box_kind`` for all, or with "auto" "projected" for the boxes that are (every box with ``prompt_boxes``
        "projected", else the GT rule's boxes that come from the projection: no ``bbox2D_tight``) and "tight" for
        the others (told as a detector's box, not as exact: what a deployment has)."""
        n = len(self.objects)
        if box_kind != "auto":
            return np.full(n, box_kind)
        if prompt_boxes == "projected":
            return np.full(n, "projected")
        return np.array(["tight" if source == "tight" else "projected" for source in self.box_source],
                        dtype=str).reshape(n)


def read_image_rgb(record: ImageRecord) -> np.ndarray:
    """Read ``record.file_path`` as (H, W, 3) uint8 RGB; InputError naming the file when unreadable or mis-sized."""
    bgr = cv2.imread(str(record.file_path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"{record.file_path}: image {record.id}: cannot read the image file")
    if bgr.shape[:2] != (record.height, record.width):
        raise InputError(
            f"{record.file_path}: image {record.id}: size {bgr.shape[1]}x{bgr.shape[0]} differs from the "
            f"annotated {record.width}x{record.height}"
        )
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def seen_image(record: ImageRecord, condition: Condition | None) -> np.ndarray:
    """``record``'s image (H, W, 3) uint8 RGB (:func:`read_image_rgb`) seen in ``condition`` (None: as it is), with
    one fixed draw of its noise per image; InputError when the condition needs a depth map and the image has none."""
    rgb = read_image_rgb(record)
    if condition is None:
        return rgb
    depth = record_depth_map(record)
    if depth is None and condition.needs_depth:
        raise InputError(f"{record.file_path}: image {record.id}: --image-condition {condition.name} needs a depth "
                         "map (depth_path) for every image")
    return apply_condition(rgb, condition, np.random.default_rng([CONDITION_SEED, record.id & _MASK]), depth)


def image_rng(seed: int, image_id: int, stream: int) -> np.random.Generator:
    """An independent generator for (seed, image, stream): stream 0 corrupts prompts, 1 seeds the sampler."""
    return np.random.default_rng(np.random.SeedSequence([seed & _MASK, image_id & _MASK, stream]))


def sampler_seed(seed: int, image_id: int) -> int:
    """The integer seed handed to the sampler for (seed, image): distinct per image, reproducible."""
    return int(image_rng(seed, image_id, 1).integers(0, 2**31 - 1))
