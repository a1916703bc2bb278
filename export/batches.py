"""Training batches: the usable objects of a dataset as arrays, the per-step data order, and one step's tensors.

Prompts are what a user gives at inference: the GT 2D box (with the paper's box noise on some steps) and a depth
drawn per object from three sources, as :class:`PromptSources` says: the GT centre depth (``surface`` 0), the
visible-surface depth computed from the rendered depth map with the ``--depth-map`` rule (median of the valid
depths in the box's central 50% x 50%; ``surface`` 1; with the spread of the box's depths, the ``dq`` fields,
unless dropped), or that surface depth with a multiplicative error as a
metric monocular depth network gives (``surface`` 1). Objects with no valid surface depth (sky, beyond the map's
range) use the centre depth. Prompt vectors come from :func:`catfree3d.runtime.prompts.make_prompt` (numpy, the
runtime's own code), box-parameter targets from :func:`catfree3d.runtime.box_params.encode`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from catfree3d.data import Omni3DDataset
from catfree3d.depth_degrade import degrade_depth_map, training_degradation
from catfree3d.depth_prompts import masked_surface_depths, record_depth_map, surface_depths
from catfree3d.errors import InputError
from catfree3d.box_noise import BoxNoise, perturb_boxes
from catfree3d.gt_prompts import gt_box_2d, projected_box_2d
from catfree3d.export.config import TrainConfig, spec
from catfree3d.export.features import FeatureCache
from catfree3d.export.model import ModelConfig
from catfree3d.export.torch_geometry import decode_corners
from catfree3d.models_spec import DepthMapRule
from catfree3d.runtime import box_params
from catfree3d.runtime.geometry import box_corners
from catfree3d.runtime.mirror import mirror_K, mirror_boxes, mirror_poses
from catfree3d.runtime.preprocess import LetterboxTransform
from catfree3d.runtime.prompts import make_prompt


def flip_labels(
    boxes: np.ndarray, center: np.ndarray, R: np.ndarray, K: np.ndarray, width: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Labels of the horizontally mirrored image (pixel u -> W-1-u): boxes (N,4), center (N,3), R (N,3,3), K (3,3),
    by the runtime's mirror maps (:mod:`catfree3d.runtime.mirror`); the box's corner set is exactly the mirror image.
    """
    fc, fR = mirror_poses(center, R)
    return mirror_boxes(boxes, width), fc, fR, mirror_K(K, width)


@dataclass
class ObjectTable:
    """The usable objects of a dataset as arrays (objects not ``ignore``d), grouped by image.

    Per object: ``image`` index, GT 2D box (N,4) px (:func:`catfree3d.gt_prompts.gt_box_2d`), ``boxes_proj``
    (N,4) px its projected 3D box clipped to the image, ``tight`` (N,) bool whether the GT box is the annotation's
    ``bbox2D_tight`` (else the projection), center (N,3), dims (N,3), R (N,3,3), centre depth (N,) m,
    ``surface`` depth (N,) m by the depth-map rule in the GT 2D box and ``surface_proj`` (N,) m in the projected
    box (NaN where none), ``spread`` / ``spread_proj`` (N, SPREAD_WIDTH) the spread of those boxes' depths (the
    prompt's ``dq`` and ``dn`` fields; NaN where none), group. Per image: ``objects[i]`` (indices), K (I,3,3),
    size (I,2) (W, H) px. ``mask_reads``: the same four arrays read over each object's ideal mask (a training run
    that mixes mask reads in, ``mask_read_prob``; None otherwise).
    """

    image: np.ndarray
    boxes: np.ndarray
    boxes_proj: np.ndarray
    tight: np.ndarray
    center: np.ndarray
    dims: np.ndarray
    R: np.ndarray
    depth: np.ndarray
    surface: np.ndarray
    surface_proj: np.ndarray
    spread: np.ndarray
    spread_proj: np.ndarray
    group: list[str | None]
    objects: list[np.ndarray]
    K: np.ndarray
    size: np.ndarray
    mask_reads: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    @classmethod
    def from_dataset(cls, dataset: Omni3DDataset, rule: DepthMapRule,
                     surface_cache: Path | None = None, masked: bool = False, degrade: float = 0.0,
                     erode_px: int = 0) -> ObjectTable:
        """The table of ``dataset``; surface depths (the depth-map ``rule``: the contract's; with ``masked`` over
        each object's ideal mask where it has visible pixels, :func:`catfree3d.depth_prompts.masked_surface_depths`)
        and spreads read from its depth maps, or from ``surface_cache`` (.npy of (2, N, 1 + SPREAD_WIDTH): depth and
        spread in the GT and in the projected boxes) when that file exists (it is written after the first read:
        decoding thousands of maps takes a minute). With ``degrade`` > 0 each image's map is first degraded as a
        real depth source's with that probability (:func:`catfree3d.depth_degrade.training_degradation`); mask reads
        take each mask eroded by ``erode_px`` pixels."""
        rows: dict[str, list] = {k: [] for k in ("image", "boxes", "tight", "boxes_proj", "center", "dims", "R",
                                                 "depth", "group")}
        objects = []
        for i, rec in enumerate(dataset.images):
            start = len(rows["image"])
            for obj in rec.objects:
                if obj.ignore:
                    continue
                rows["image"].append(i)
                size = (rec.width, rec.height)
                box, source = gt_box_2d(obj, rec.K, size)
                rows["boxes"].append(box)
                rows["tight"].append(source == "tight")
                rows["boxes_proj"].append(projected_box_2d(obj, rec.K, size))
                rows["center"].append(obj.center_cam)
                rows["dims"].append(obj.dimensions)
                rows["R"].append(obj.R_cam)
                rows["depth"].append(obj.depth)
                rows["group"].append(obj.group)
            objects.append(np.arange(start, len(rows["image"])))
        if not rows["image"]:
            raise InputError(f"{dataset.path}: no usable objects (all ignored or none annotated)")
        arr = {k: np.asarray(v, dtype=np.float64) for k, v in rows.items() if k not in ("image", "group", "tight")}
        if surface_cache is not None and surface_cache.exists():
            surfaces = np.load(surface_cache)
        else:
            per_image = []
            for i, (rec, objs) in enumerate(zip(dataset.images, objects)):
                depth_map = exact = record_depth_map(rec)
                drawn = training_degradation(i, degrade) if depth_map is not None else None
                if drawn is not None:
                    depth_map = degrade_depth_map(depth_map, *drawn)
                kept = [obj for obj in rec.objects if not obj.ignore]  # the table's objects of this image
                reads = []
                for key in ("boxes", "boxes_proj"):
                    boxes = arr[key][objs]
                    reads.append(np.column_stack(
                        masked_surface_depths(depth_map, boxes, rule, rec.K, kept, exact, erode_px) if masked
                        else surface_depths(depth_map, boxes, rule)))
                per_image.append(reads)
            surfaces = np.stack([np.concatenate(column) for column in zip(*per_image)])
            if surface_cache is not None:
                surface_cache.parent.mkdir(parents=True, exist_ok=True)
                np.save(surface_cache, surfaces)
        return cls(image=np.asarray(rows["image"], dtype=np.int64), group=rows["group"], objects=objects,
                   tight=np.asarray(rows["tight"], dtype=bool),
                   K=np.stack([r.K for r in dataset.images]), surface=surfaces[0, :, 0],
                   surface_proj=surfaces[1, :, 0], spread=surfaces[0, :, 1:], spread_proj=surfaces[1, :, 1:],
                   size=np.array([[r.width, r.height] for r in dataset.images], dtype=np.float64), **arr)


@dataclass
class Batch:
    """One step's tensors (N objects grouped by image, B images of one bucket).

    ``boxes_in`` (N,4) prompt boxes in backbone-input px, ``boxes`` (N,4) the same in original px, ``prompt``
    (N,F), ``depth`` (N,) prompt depth m, ``surface`` (N,) 1.0 for surface depths, K (N,3,3), size (N,2) (W, H),
    ``x0`` (N,P) GT box parameters, ``corners`` (N,8,3) GT corners m, ``exact`` (N,) 1.0 where the prompt box is
    the clean GT tight box (no box noise, not the projected box, the annotation has ``bbox2D_tight``).
    """

    feats: tuple[torch.Tensor, torch.Tensor, torch.Tensor]
    image_index: torch.Tensor
    boxes_in: torch.Tensor
    boxes: torch.Tensor
    prompt: torch.Tensor
    depth: torch.Tensor
    surface: torch.Tensor
    K: torch.Tensor
    size: torch.Tensor
    x0: torch.Tensor
    corners: torch.Tensor
    group: list[str | None]
    exact: torch.Tensor


def training_ranges(table: ObjectTable) -> dict[str, list[float]]:
    """What the model is trained on, for the bundle's ``training_ranges`` (spec): the 0.1st and 99.9th percentiles
    of the prompt depths (centre, and surface read in the GT and in the projected box, m), of the shorter side of
    either prompt box in the backbone input (px) and of every box dimension (m)."""
    image_spec = spec().image
    scale = np.array([LetterboxTransform.for_spec(int(w), int(h), image_spec).scale.min() for w, h in table.size])
    boxes = np.concatenate([table.boxes, table.boxes_proj])
    sides = np.minimum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]) * np.tile(scale[table.image], 2)
    surfaces = np.concatenate([table.surface, table.surface_proj])
    depths = np.concatenate([table.depth, surfaces[np.isfinite(surfaces)]])

    def span(values: np.ndarray) -> list[float]:
        return [float(v) for v in np.percentile(values, [0.1, 99.9])]

    return {"depth_m": span(depths), "box_px": span(sides), "dims_m": span(table.dims.ravel())}


def batch_corners(batch: Batch, x0: torch.Tensor, mcfg: ModelConfig) -> torch.Tensor:
    """Differentiable corners (N, P, 8, 3) m of box parameters x0 (N, P, 12) under the batch's prompts."""
    return decode_corners(x0, batch.boxes, batch.depth, batch.surface, batch.K, batch.size, mcfg.log_dims_range,
                          mcfg.scale, spec().box_params.min_dim)


def prompt_depths(table: ObjectTable, pick: np.ndarray, proj: np.ndarray, rng: np.random.Generator | None,
                  tcfg: TrainConfig | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(depth (n,) m, surface (n,) bool, spread (n, SPREAD_WIDTH)) prompts of objects ``pick``: GT centre depths without
    ``rng``; else each object draws its source with probabilities ``tcfg.depth_sources`` = (centre, surface, noisy
    surface), the surface depth and its spread read in the box it is prompted with (the projected one where
    ``proj`` (n,) bool), over the object's mask instead with probability ``tcfg.mask_read_prob`` where the table
    holds ``mask_reads``. A surface depth comes without its spread (NaN, as a single LiDAR or sensor reading) with
    probability ``tcfg.map_context_drop``; the noisy source scales the whole map, which leaves the spread as it is."""
    z, surf = table.depth[pick].copy(), np.zeros(len(pick), dtype=bool)
    spread = np.full((len(pick), table.spread.shape[1]), np.nan)
    if rng is None or tcfg is None:
        return z, surf, spread
    source = rng.choice(3, size=len(pick), p=np.asarray(tcfg.depth_sources) / np.sum(tcfg.depth_sources))
    reads = tuple(r[pick] for r in (table.surface, table.surface_proj, table.spread, table.spread_proj))
    if table.mask_reads is not None:  # each object's read: over its mask with probability tcfg.mask_read_prob
        masked = rng.random(len(pick)) < tcfg.mask_read_prob
        reads = tuple(np.where(masked.reshape(-1, *[1] * (r.ndim - 1)), m[pick], r)
                      for m, r in zip(table.mask_reads, reads))
    surface, surface_proj, spread_box, spread_proj = reads
    measured = np.where(proj, surface_proj, surface)
    noise = rng.standard_normal(len(pick))
    sigma = rng.uniform(0.0, tcfg.noisy_depth_max, size=len(pick))
    surf = (source > 0) & np.isfinite(measured)
    z = np.where(surf, measured, z * np.exp(tcfg.depth_noise * noise))
    z = np.where(surf & (source == 2), z * np.exp(sigma * noise), z)
    with_map = surf & (rng.random(len(pick)) >= tcfg.map_context_drop)
    spread[with_map] = np.where(proj[:, None], spread_proj, spread_box)[with_map]
    return z, surf, spread


def make_batch(
    table: ObjectTable,
    cache: FeatureCache,
    images: list[int],
    flips: list[bool],
    picks: list[np.ndarray],
    mcfg: ModelConfig,
    rng: np.random.Generator | None = None,
    tcfg: TrainConfig | None = None,
) -> Batch:
    """Tensors for ``images`` (one bucket) with their objects ``picks`` (indices into the table), mirrored where
    ``flips``; with ``rng`` and ``tcfg`` the prompts get the configured box noise and depth sources (training),
    without them GT boxes and GT centre depths (validation)."""
    sp = spec()
    rows, idx, boxes_in, boxes_o, depth, surf, spreads, Ks, sizes, x0s, corners, groups, exact = (
        [] for _ in range(13))
    noise = None
    if rng is not None and tcfg is not None and tcfg.box_noise_max > 0 and rng.random() < tcfg.box_noise_prob:
        sigmas = rng.uniform(0.0, tcfg.box_noise_max, size=2)
        # the share is tested only when set, so configs without it keep their random draws
        noise = BoxNoise(*sigmas, relative=tcfg.box_noise_relative > 0 and rng.random() < tcfg.box_noise_relative)
    bucket = None
    for b, (i, flipped, pick) in enumerate(zip(images, flips, picks)):
        bucket, row = cache.locate(i, flipped)
        rows.append(row)
        W, H = table.size[i]
        box, center, R, K = table.boxes[pick], table.center[pick], table.R[pick], table.K[i]
        proj = np.zeros(len(pick), dtype=bool)
        if rng is not None and tcfg is not None and tcfg.proj_box_prob > 0:
            proj = rng.random(len(pick)) < tcfg.proj_box_prob
            box = np.where(proj[:, None], table.boxes_proj[pick], box)
        if flipped:
            box, center, R, K = flip_labels(box, center, R, K, W)
        if noise is not None:
            box = perturb_boxes(box, (int(W), int(H)), noise, rng)
        z, s, spread = prompt_depths(table, pick, proj, rng, tcfg)
        tf = LetterboxTransform.for_spec(int(W), int(H), sp.image)
        n = len(pick)
        idx.append(np.full(n, b))
        boxes_in.append(tf.boxes_to_input(box))
        boxes_o.append(box)
        depth.append(z)
        surf.append(s)
        spreads.append(spread)
        Ks.append(np.broadcast_to(K, (n, 3, 3)))
        sizes.append(np.broadcast_to([W, H], (n, 2)))
        x0s.append(box_params.encode(sp.box_params, center, table.dims[pick], R, box, z, s, K, np.array([W, H])))
        corners.append(box_corners(center, table.dims[pick], R))
        groups.extend(table.group[j] for j in pick)
        exact.append(~proj & table.tight[pick] & (noise is None))
    feats = cache.load(bucket, rows)
    boxes_np, depth_np, surf_np = np.concatenate(boxes_o), np.concatenate(depth), np.concatenate(surf)
    K_np, size_np = np.concatenate(Ks), np.concatenate(sizes)
    prompt = make_prompt(mcfg.prompt_fields, boxes_np, depth_np, K_np, size_np, surf_np, np.concatenate(spreads))

    def t(a: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a)).to(dtype)

    return Batch(feats=feats, image_index=t(np.concatenate(idx), torch.long), boxes_in=t(np.concatenate(boxes_in)),
                 boxes=t(boxes_np), prompt=t(prompt), depth=t(depth_np), surface=t(surf_np), K=t(K_np),
                 size=t(size_np), x0=t(np.concatenate(x0s)), corners=t(np.concatenate(corners)), group=groups,
                 exact=t(np.concatenate(exact)))


class Sampler:
    """The data order: which images (of which bucket), flips and objects step ``k`` of rank ``r`` uses."""

    def __init__(self, table: ObjectTable, cache: FeatureCache, tcfg: TrainConfig) -> None:
        self.table, self.cache, self.tcfg = table, cache, tcfg
        by_bucket: dict[str, list[int]] = {}
        for i, objs in enumerate(table.objects):
            if len(objs):
                by_bucket.setdefault(cache.locate(i, False)[0], []).append(i)
        self.buckets = sorted(by_bucket)
        self.images = [np.asarray(by_bucket[b]) for b in self.buckets]
        counts = np.array([len(v) for v in self.images], dtype=np.float64)
        self.weights = counts / counts.sum()

    def draw(self, rng: np.random.Generator) -> tuple[list[int], list[bool], list[np.ndarray]]:
        """(images, flips, object picks) for one step."""
        pool = self.images[int(rng.choice(len(self.buckets), p=self.weights))]
        chosen = rng.choice(pool, size=min(self.tcfg.images_per_step, len(pool)), replace=False)
        images = sorted(int(i) for i in chosen)
        flips = [bool(self.tcfg.flip and rng.random() < 0.5) for _ in images]
        picks = []
        for i in images:
            objs = self.table.objects[i]
            if len(objs) > self.tcfg.objects_per_image:
                objs = np.sort(rng.choice(objs, size=self.tcfg.objects_per_image, replace=False))
            picks.append(objs)
        return images, flips, picks
