"""Run evaluation settings over a dataset: images outermost, so per-image work (image features) is shared.

A :class:`Setting` is one row of a table: a method, its seeds and its prompt corruption. :func:`run_settings`
visits each image once and runs every setting and seed on it; the prompts of seed k are corrupted by a generator
that depends only on (seed, image), so all settings and methods see the same noisy boxes for the same seed.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from catfree3d.conditions import Condition
from catfree3d.data import Omni3DDataset
from catfree3d.evaluation.methods import Method
from catfree3d.box_noise import BoxNoise
from catfree3d.evaluation.context import ImageContext, image_rng, sampler_seed
from catfree3d.depth_degrade import MapDegradation
from catfree3d.models_spec import DepthMapRule


@dataclass(frozen=True)
class Setting:
    """One evaluated configuration: ``method`` run with each of ``seeds`` on prompts corrupted by ``box_noise``
    and a relative depth noise ``depth_noise`` (0: GT depth), with depths from ``depth_source`` ("gt": GT centre
    depths, "map": surface depths from the data's depth maps, "map-masked": those read over each object's ideal
    mask, ImageContext.masked_reads) and 2D boxes from ``prompt_boxes`` ("gt": the GT
    rule, "projected": the projected 3D boxes; see ImageContext.prompts), told to the method as ``box_kind``
    ("auto": projections as projected, tight boxes as tight; or "tight" / "projected" / "exact" for all; see
    ImageContext.box_kinds). ``depth_map_rule``: the depth-map rule of "map" depths (the bundle's
    ``Spec.depth_map_rule``; required with "map"); ``map_degradation``: the maps degraded as a real depth source's
    first (catfree3d.depth_degrade; None: exact); ``mask_erode_px``: "map-masked" reads over each mask eroded by
    that many pixels."""

    name: str
    method: Method
    seeds: tuple[int, ...]
    box_noise: BoxNoise = BoxNoise()
    depth_noise: float = 0.0
    depth_source: str = "gt"
    prompt_boxes: str = "gt"
    box_kind: str = "auto"
    depth_map_rule: DepthMapRule | None = None
    map_degradation: MapDegradation | None = None
    mask_erode_px: int = 0

    @property
    def effective_seeds(self) -> tuple[int, ...]:
        """The seeds that can change the result: all of them, unless the method and the prompts are deterministic."""
        if self.method.stochastic or self.box_noise.active or self.depth_noise > 0:
            return self.seeds
        return self.seeds[:1]


@dataclass
class Predictions:
    """Everything a setting predicted, object-major (M evaluated objects over all images, S effective seeds).

    ``corners`` (S, M, 8, 3) and ``gt_corners`` (M, 8, 3) are camera-frame metres; ``confidence`` (S, M);
    ``image_ids`` / ``object_ids`` (M,) int; ``categories`` / ``groups`` / ``box_source`` per object;
    ``prompt_boxes`` (M, 4) the clean GT 2D prompt boxes (xyxy px); ``surface`` (S, M) whether each prompt depth
    was a surface depth; ``image_sizes`` (M, 2) (W, H) px;
    ``seconds``: wall time spent in the method's ``predict`` (the first setting of an image also pays for the
    image's shared work, e.g. the backbone).
    """

    setting: Setting
    seeds: tuple[int, ...]
    image_ids: np.ndarray
    object_ids: np.ndarray
    categories: list[str]
    groups: list[str | None]
    box_source: list[str]
    prompt_boxes: np.ndarray
    gt_corners: np.ndarray
    corners: np.ndarray
    confidence: np.ndarray
    seconds: float
    surface: np.ndarray
    image_sizes: np.ndarray


@dataclass
class _Accumulator:
    setting: Setting
    image_ids: list[int] = field(default_factory=list)
    object_ids: list[int] = field(default_factory=list)
    categories: list[str] = field(default_factory=list)
    groups: list[str | None] = field(default_factory=list)
    box_source: list[str] = field(default_factory=list)
    boxes: list[np.ndarray] = field(default_factory=list)
    gt: list[np.ndarray] = field(default_factory=list)
    corners: list[np.ndarray] = field(default_factory=list)  # per image: (S, N, 8, 3)
    confidence: list[np.ndarray] = field(default_factory=list)  # per image: (S, N)
    surface: list[np.ndarray] = field(default_factory=list)  # per image: (S, N)
    sizes: list[tuple[int, int]] = field(default_factory=list)  # per object
    seconds: float = 0.0

    def finish(self) -> Predictions:
        seeds = self.setting.effective_seeds
        S = len(seeds)
        return Predictions(
            setting=self.setting,
            seeds=seeds,
            image_ids=np.array(self.image_ids, dtype=np.int64),
            object_ids=np.array(self.object_ids, dtype=np.int64),
            categories=self.categories,
            groups=self.groups,
            box_source=self.box_source,
            prompt_boxes=np.concatenate(self.boxes, axis=0) if self.boxes else np.zeros((0, 4)),
            gt_corners=np.concatenate(self.gt, axis=0) if self.gt else np.zeros((0, 8, 3)),
            corners=np.concatenate(self.corners, axis=1) if self.corners else np.zeros((S, 0, 8, 3)),
            confidence=np.concatenate(self.confidence, axis=1) if self.confidence else np.zeros((S, 0)),
            seconds=self.seconds,
            surface=np.concatenate(self.surface, axis=1) if self.surface else np.zeros((S, 0), dtype=bool),
            image_sizes=np.array(self.sizes, dtype=np.float64).reshape(-1, 2),
        )


#: A progress callback: ``progress(done, total)`` images, called after each image.
Progress = Callable[[int, int], None]


def run_settings(
    dataset: Omni3DDataset, settings: Sequence[Setting], limit: int | None = None, progress: Progress | None = None,
    condition: Condition | None = None,
) -> dict[str, Predictions]:
    """Run every setting on the first ``limit`` images (all when None) of ``dataset``; results by setting name.
    ``condition``: every method sees each image in it (night, haze; ImageContext.condition; None: as it is).

    Images without evaluated objects are skipped. Each image's context (and so its cached features) lives
    only while that image is processed. ``progress(done, total)`` is told after each image.
    """
    names = [s.name for s in settings]
    if len(set(names)) != len(names):
        raise ValueError(f"setting names must be unique, got {names}")
    images = dataset.images if limit is None else dataset.images[:limit]
    acc = {s.name: _Accumulator(s) for s in settings}
    for done, record in enumerate(images, 1):
        ctx = ImageContext.from_record(record, condition)
        if ctx.objects:
            for setting in settings:
                _run_one(ctx, setting, acc[setting.name])
        if progress is not None:
            progress(done, len(images))
    return {name: a.finish() for name, a in acc.items()}


def _run_one(ctx: ImageContext, setting: Setting, acc: _Accumulator) -> None:
    seeds = setting.effective_seeds
    image_id = ctx.record.id
    corners, confidence, surfaces = [], [], []
    start = time.perf_counter()
    box_kinds = ctx.box_kinds(setting.prompt_boxes, setting.box_kind)
    for seed in seeds:
        boxes, depths, surface = ctx.prompts(setting.box_noise, setting.depth_noise, image_rng(seed, image_id, 0),
                                             setting.depth_source, setting.prompt_boxes, setting.depth_map_rule,
                                             setting.map_degradation, setting.mask_erode_px)
        out = setting.method.predict(ctx, boxes, depths, surface, box_kinds, sampler_seed(seed, image_id))
        corners.append(out.corners)
        confidence.append(out.confidence)
        surfaces.append(surface)
    acc.seconds += time.perf_counter() - start
    acc.corners.append(np.stack(corners))
    acc.confidence.append(np.stack(confidence))
    acc.surface.append(np.stack(surfaces))
    acc.sizes += [(ctx.record.width, ctx.record.height)] * len(ctx.objects)
    acc.gt.append(ctx.gt_corners)
    acc.boxes.append(ctx.boxes)
    acc.image_ids += [image_id] * len(ctx.objects)
    acc.object_ids += [obj.id for obj in ctx.objects]
    acc.categories += [obj.category for obj in ctx.objects]
    acc.groups += [obj.group for obj in ctx.objects]
    acc.box_source += ctx.box_source
