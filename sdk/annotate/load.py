"""Build an annotation :class:`~catfree3d.annotate.session.Session` from what ``catfree3d annotate`` is given.

Images, boxes, depths and intrinsics are read exactly as ``catfree3d predict`` reads them (:mod:`catfree3d.inputs`):
boxes in any of its box-file formats (or none: every box is then drawn in the page), a box's depth from the box
file, else the depth map (``--depth-map``: a file for one image, a folder of ``<stem>.png`` / ``<stem>.npy`` for
many), else ``--depth``, else the median of the image's other depths, else
:data:`~catfree3d.annotate.session.DEFAULT_DEPTH_M`. An existing labels file (``--out``) takes precedence for the
images it holds: the session resumes where it stopped.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from catfree3d.annotate.labels import read_labels
from catfree3d.annotate.session import DEFAULT_DEPTH_M, ImageEntry, Obj
from catfree3d.errors import InputError
from catfree3d.models_spec import DepthMapRule

#: Depth map suffixes looked up per image (``<stem><suffix>``) when --depth-map is a folder.
DEPTH_MAP_SUFFIXES = (".png", ".npy")


@dataclass(frozen=True)
class Inputs:
    """The command line's inputs: image arguments, optional box file / depth / depth map / intrinsics."""

    images: list[str]
    boxes: Path | None = None
    depth: float | None = None
    depth_map: Path | None = None
    intrinsics: str | None = None
    K_file: Path | None = None
    fov: float | None = None


def image_root(paths: list[Path]) -> Path:
    """The folder every image lies in (their deepest common folder): the page may read files only below it."""
    return Path(os.path.commonpath([str(p.resolve().parent) for p in paths]))


def load_entries(inputs: Inputs, out: Path, rule: DepthMapRule) -> tuple[list[ImageEntry], Path, dict]:
    """The session's images with their objects, the image root, and what the labels file holds for other images.
    Boxes without a depth read it from the depth map by ``rule`` (the bundle's depth-map rule).

    Every input is validated first (InputError with the file and item); nothing is predicted here."""
    from catfree3d.inputs import (
        DEFAULT_FOV_DEG,
        BoxSource,
        check_boxes,
        check_depths,
        check_K,
        default_intrinsics,
        depths_from_map,
        list_images,
        load_depth_map,
        load_image,
        load_K,
        parse_intrinsics,
    )

    given = [n for n, v in (("--intrinsics", inputs.intrinsics), ("--K", inputs.K_file), ("--fov", inputs.fov))
             if v is not None]
    if len(given) > 1:
        raise InputError(f"give only one of --intrinsics, --K, --fov (got {', '.join(given)})")
    if inputs.depth is not None:
        check_depths(inputs.depth, 1, "--depth")
    paths = list_images(inputs.images)
    source = BoxSource(inputs.boxes) if inputs.boxes is not None else None
    resumed, kept = read_labels(out, paths) if out.exists() else ({}, {"images": [], "annotations": []})
    next_id = 1 + max([int(a.get("id", 0)) for a in kept["annotations"] if isinstance(a.get("id"), int)]
                      + [o.id for _, objs in resumed.values() for o in objs] + [0])
    root = image_root(paths)
    entries = []
    for index, path in enumerate(paths):
        rgb = load_image(path)
        size = (rgb.shape[1], rgb.shape[0])
        prompts = source.for_image(path) if source is not None else None
        if prompts is not None:
            prompts.check_image_size(size)
        if inputs.intrinsics is not None:
            K, K_source = parse_intrinsics(inputs.intrinsics), "--intrinsics"
        elif inputs.K_file is not None:
            K, K_source = load_K(inputs.K_file), "--K"
        elif inputs.fov is not None:
            K, K_source = default_intrinsics(size, inputs.fov), "--fov"
        elif prompts is not None and prompts.K is not None:
            K, K_source = prompts.K, "boxes file"
        elif index in resumed:
            K, K_source = check_K(resumed[index][0], f"{out}: image {path.name}: K"), "labels file"
        else:
            K, K_source = default_intrinsics(size, DEFAULT_FOV_DEG), "assumed"
        dmap_path = _depth_map_of(inputs.depth_map, path, len(paths)) if inputs.depth_map is not None else None
        dmap = load_depth_map(dmap_path, size) if dmap_path is not None else None  # validated now, read again later
        entry = ImageEntry(path=path, name=path.resolve().relative_to(root).as_posix(), size=size, K=K,
                           K_source=K_source, default_depth=inputs.depth, depth_map=dmap_path, objects=[])
        if index in resumed:
            entry.objects = resumed[index][1]
            entry.visited = True
        elif prompts is not None:
            boxes = check_boxes(prompts.boxes, size, prompts.source)
            z = prompts.depths.copy()
            sources = ["boxes file" if np.isfinite(v) else "" for v in z]
            missing = np.flatnonzero(np.isnan(z))
            if missing.size and dmap is not None:
                z[missing] = depths_from_map(dmap, boxes[missing], str(inputs.depth_map), indices=missing.tolist(),
                                             rule=rule)
                for k in missing:
                    sources[k] = "depth map"
            elif missing.size:
                fallback = inputs.depth if inputs.depth is not None else DEFAULT_DEPTH_M
                z[missing] = fallback
                for k in missing:
                    sources[k] = "--depth" if inputs.depth is not None else "default"
            for k, box in enumerate(boxes):
                entry.objects.append(Obj(id=next_id, bbox2D=box.tolist(), label=prompts.labels[k], depth=float(z[k]),
                                         depth_source=sources[k]))
                next_id += 1
        entries.append(entry)
    return entries, root, kept


def _depth_map_of(depth_map: Path, image: Path, n_images: int) -> Path:
    """The depth map file of an image: --depth-map itself for one image, ``<folder>/<stem>.png|.npy`` for a folder."""
    if not depth_map.is_dir():
        if n_images > 1:
            raise InputError("--depth-map: give a folder of <stem>.png / <stem>.npy maps for many images")
        return depth_map
    for suffix in DEPTH_MAP_SUFFIXES:
        candidate = depth_map / f"{image.stem}{suffix}"
        if candidate.is_file():
            return candidate
    raise InputError(f"{depth_map}: no depth map for image '{image.name}' ({image.stem}.png or {image.stem}.npy)")
