"""Writing a synthetic set in Omni3D format: ``DIR/<split>.json``, ``DIR/images/<split>_NNNNNN.jpg`` and
``DIR/depth/<split>_NNNNNN.png`` (uint16 camera z, 0 where unknown: millimetres for rooms; for street images
1/256 m per unit, so depth stays valid to 255.99 m, with the image record's ``depth_scale`` saying metres per unit).

Image i of a split is drawn from ``numpy.random.default_rng(SeedSequence([seed, split code, i]))`` alone, so the
files do not depend on the number of worker processes. With ``--scene mixed`` the image's first draw picks its
family (street with probability ``OUTDOOR_SHARE``, else a dense room). 3D values are rounded to 1e-6 m (R to 1e-6) and the corners
are computed from the rounded centre / dimensions / R, so the stored box is self-consistent; pixel values are
rounded to 1e-4 px.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from catfree3d import __version__
from catfree3d.atomic import write_bytes_atomic
from catfree3d.errors import InputError
from catfree3d.runtime.geometry import box_corners
from catfree3d.synth.categories import CATEGORY_NAMES, RANDOM_OBJECT
from catfree3d.synth.outdoor import sample_street_scene
from catfree3d.synth.outdoor_categories import ALL_NAMES, OUTDOOR_NAMES, group_of_any
from catfree3d.synth.render import Rendered, render_scene
from catfree3d.synth.scene import SCENES, allowed_categories, sample_scene
from catfree3d.synth.world import Scene

SPLITS = ("train", "val", "test")
JPEG_QUALITY = 92
#: Depth map units (metres per uint16 step): rooms in millimetres, street images 1/256 m (to 255.99 m).
DEPTH_SCALE = {"indoor": 0.001, "indoor_dense": 0.001, "outdoor": 1.0 / 256.0}
#: Share of street images in ``--scene mixed`` (the rest: rooms).
OUTDOOR_SHARE = 0.55
#: Share of dense rooms among the rooms of ``--scene mixed`` (the rest: plain rooms, square images of ``size``).
DENSE_SHARE = 0.6
_CAT_ID = {name: i for i, name in enumerate(ALL_NAMES)}


def scene_rng(seed: int, split: str, index: int) -> np.random.Generator:
    """The generator of image ``index`` of ``split`` for ``seed``."""
    return np.random.default_rng(np.random.SeedSequence([seed, SPLITS.index(split), index]))


def sample_any(rng: np.random.Generator, size: int, split: str, names: tuple[str, ...], scene: str,
               flat_share: float = 0.0) -> Scene:
    """A scene of family ``scene`` (indoor | outdoor | mixed) drawing from ``names``; ``mixed`` picks a street (with
    probability OUTDOOR_SHARE) or a room with the generator's first draw (a family without allowed names is never
    picked), and a room is dense with probability DENSE_SHARE (the second draw), else plain. ``flat_share``: the
    share of random objects squashed into flat panels (:func:`catfree3d.synth.randobj.flatten`)."""
    if scene == "indoor":
        return sample_scene(rng, size, split, names, flat_share=flat_share)
    indoor = tuple(c for c in names if c in CATEGORY_NAMES)
    outdoor = tuple(c for c in names if c in OUTDOOR_NAMES or c == RANDOM_OBJECT)
    if scene == "outdoor":
        return sample_street_scene(rng, size, split, outdoor, flat_share)
    street = rng.random() < OUTDOOR_SHARE
    if street and outdoor or not indoor:
        return sample_street_scene(rng, size, split, outdoor, flat_share)
    return sample_scene(rng, size, split, indoor, dense=bool(rng.random() < DENSE_SHARE), flat_share=flat_share)


def make_scene(seed: int, split: str, index: int, size: int, categories: tuple[str, ...] | None = None,
               scene: str = "indoor", flat_share: float = 0.0) -> tuple[Scene, Rendered]:
    """Sample and render image ``index`` of a split (in memory)."""
    names = allowed_categories(split, categories, scene)
    sampled = sample_any(scene_rng(seed, split, index), size, split, names, scene, flat_share)
    return sampled, render_scene(sampled)


def _r(x: np.ndarray, nd: int) -> list:
    return np.round(np.asarray(x, dtype=np.float64), nd).tolist()


def encode_depth(depth: np.ndarray, scale: float) -> np.ndarray:
    """Depth (H, W) float camera z in m (inf where nothing) -> uint16 units of ``scale`` m; 0 where unknown. Room
    depths (mm) saturate at 65535; with a coarser scale, depths past the range are 0 (unknown), not clipped."""
    units = np.where(np.isfinite(depth), np.round(depth / scale), 0.0)
    if scale != DEPTH_SCALE["indoor"]:
        units = np.where(units > 65535, 0.0, units)
    return np.clip(units, 0, 65535).astype(np.uint16)


def _image_job(args: tuple[Path, int, str, int, int, tuple[str, ...] | None, str, float]) -> tuple[dict, list[dict]]:
    """Render image ``index`` and write its JPEG and depth PNG; return its image record and annotations."""
    out, seed, split, index, size, categories, family, flat_share = args
    scene, rendered = make_scene(seed, split, index, size, categories, family, flat_share)
    stem = f"{split}_{index:06d}"
    quality = JPEG_QUALITY if scene.look is None else scene.look.jpeg
    ok, jpg = cv2.imencode(".jpg", rendered.image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    if scene.kind == "indoor":
        depth_mm = np.where(np.isfinite(rendered.depth), np.round(rendered.depth * 1000.0), 0.0)
        depth = np.clip(depth_mm, 0, 65535).astype(np.uint16)
    else:
        depth = encode_depth(rendered.depth, DEPTH_SCALE[scene.kind])
    ok2, png = cv2.imencode(".png", depth)
    if not (ok and ok2):
        raise RuntimeError(f"image encoding failed for {stem}")
    write_bytes_atomic(out / "images" / f"{stem}.jpg", jpg.tobytes(), fsync=False)  # bulk: the JSON is fsynced
    write_bytes_atomic(out / "depth" / f"{stem}.png", png.tobytes(), fsync=False)
    image = {
        "id": index, "dataset_id": 0, "dataset": "catfree3d-synth", "file_path": f"images/{stem}.jpg",
        "depth_path": f"depth/{stem}.png", "width": scene.camera.width, "height": scene.camera.height,
        "K": _r(scene.camera.K, 6), "src_90_rotate": 0, "src_flagged": False,
    }
    if family != "indoor":
        image.update(depth_scale=DEPTH_SCALE[scene.kind], scene=scene.kind)
    anns = []
    for o in rendered.objects:
        center, dims, R = np.round(o.center, 6), np.round(o.dims, 6), np.round(o.R, 6)
        anns.append({
            "image_id": index, "category_id": _CAT_ID[o.category], "category_name": o.category,
            "valid3D": True, "behind_camera": False,
            "bbox2D_tight": _r(o.bbox2D_tight, 4), "bbox2D_proj": _r(o.bbox2D_proj, 4),
            "bbox2D_trunc": _r(o.bbox2D_trunc, 4),
            "bbox3D_cam": _r(box_corners(center, dims, R), 6), "center_cam": center.tolist(),
            "dimensions": dims.tolist(), "R_cam": R.tolist(), "depth": float(center[2]),
            "visibility": round(o.visibility, 4), "truncation": round(o.truncation, 4), "symmetric": o.symmetric,
        })
    return image, anns


def generate(
    out: str | Path,
    images: int,
    seed: int = 0,
    size: int = 384,
    split: str = "train",
    categories: tuple[str, ...] | None = None,
    workers: int = 1,
    progress: Callable[[Iterator], Iterator] | None = None,
    scene: str = "indoor",
    flat_share: float = 0.0,
) -> tuple[Path, int]:
    """Generate ``images`` images of ``split`` into folder ``out``; returns the JSON path (``out/<split>.json``)
    and the number of annotated objects written.

    ``categories`` restricts the named categories drawn (names as in ``ALL_NAMES``); ``workers`` > 1 renders
    in a process pool (same output). ``progress`` wraps the result iterator (e.g. a progress bar). ``scene``:
    ``indoor`` (rooms; square images of ``size``), ``outdoor`` (streets; long side ``size``) or ``mixed``.
    ``flat_share``: the share of random objects squashed into flat panels (0, the default, draws nothing more, so
    every other option gives the files it gave before the option).
    """
    if scene not in SCENES:
        raise InputError(f"--scene must be one of {', '.join(SCENES)}, got {scene!r}")
    if split not in SPLITS:
        raise InputError(f"--split must be one of {', '.join(SPLITS)}, got {split!r}")
    if images < 1:
        raise InputError(f"--images must be >= 1, got {images}")
    if not 32 <= size <= 4096:
        raise InputError(f"--size must lie in [32, 4096] pixels, got {size}")
    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if not 0.0 <= flat_share <= 1.0:
        raise InputError(f"--flat-share must lie in [0, 1], got {flat_share}")
    if categories is not None:
        known = allowed_categories("train", None, scene) + allowed_categories("test", None, scene)
        unknown = sorted(set(categories) - set(known))
        if unknown:
            raise InputError(f"--categories: unknown name(s) {', '.join(unknown)} for --scene {scene} "
                             f"(known: {', '.join(c for c in ALL_NAMES if c in known)})")
        if not allowed_categories(split, categories, scene):
            raise InputError(f"--categories: none of {', '.join(categories)} is drawn by the {split} split")
    out = Path(out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(parents=True, exist_ok=True)
    jobs = [(out, seed, split, i, size, categories, scene, flat_share) for i in range(images)]
    wrap = progress or (lambda it: it)
    if workers == 1:
        results = list(wrap(map(_image_job, jobs)))
    else:
        cv2.setNumThreads(1)
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(wrap(pool.map(_image_job, jobs, chunksize=8)))
    image_recs, annotations = [], []
    for image, anns in results:
        image_recs.append(image)
        for a in anns:
            annotations.append({"id": len(annotations), **a})
    depth_note = ("depth maps uint16 PNG in mm (0 = unknown)" if scene == "indoor" else
                  "depth maps uint16 PNG, depth (m) = value * the image's depth_scale (0 = unknown or sky)")
    info = {
        "name": f"catfree3d synthetic {scene} scenes", "generator": f"catfree3d {__version__}", "split": split,
        "seed": seed, "images": images, "size": size,
        "categories_drawn": list(allowed_categories(split, categories, scene)),
        "convention": "camera x right, y down, z forward (m); dimensions [w, h, l] with l on local x, h on local "
                      "y (down), w on local z; R_cam object->camera; bbox3D_cam in Omni3D vertex order; " + depth_note,
    }
    if scene != "indoor":
        info["scene"] = scene
    if flat_share > 0:
        info["flat_share"] = flat_share
    listed = CATEGORY_NAMES if scene == "indoor" else ALL_NAMES
    doc = {
        "info": info,
        "images": image_recs,
        "categories": [{"id": i, "name": n, "supercategory": "", "group": group_of_any(n)}
                       for i, n in enumerate(listed)],
        "annotations": annotations,
    }
    path = out / f"{split}.json"
    write_bytes_atomic(path, json.dumps(doc, separators=(",", ":")).encode())
    return path, len(annotations)
