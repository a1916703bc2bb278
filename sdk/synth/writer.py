"""Writing a synthetic set in Omni3D format: ``DIR/<split>.json``, ``DIR/images/<split>_NNNNNN.jpg`` and
``DIR/depth/<split>_NNNNNN.png`` (uint16 camera z in millimetres, 0 where unknown).

Image i of a split is drawn from ``numpy.random.default_rng(SeedSequence([seed, split code, i]))`` alone, so the
files do not depend on the number of worker processes. 3D values are rounded to 1e-6 m (R to 1e-6) and the corners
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
from catfree3d.synth.categories import CATEGORY_NAMES, group_of
from catfree3d.synth.render import Rendered, render_scene
from catfree3d.synth.scene import Scene, allowed_categories, sample_scene

SPLITS = ("train", "val", "test")
JPEG_QUALITY = 92
_CAT_ID = {name: i for i, name in enumerate(CATEGORY_NAMES)}


def scene_rng(seed: int, split: str, index: int) -> np.random.Generator:
    """The generator of image ``index`` of ``split`` for ``seed``."""
    return np.random.default_rng(np.random.SeedSequence([seed, SPLITS.index(split), index]))


def make_scene(seed: int, split: str, index: int, size: int,
               categories: tuple[str, ...] | None = None) -> tuple[Scene, Rendered]:
    """Sample and render image ``index`` of a split (in memory)."""
    scene = sample_scene(scene_rng(seed, split, index), size, split, allowed_categories(split, categories))
    return scene, render_scene(scene)


def _r(x: np.ndarray, nd: int) -> list:
    return np.round(np.asarray(x, dtype=np.float64), nd).tolist()


def _image_job(args: tuple[Path, int, str, int, int, tuple[str, ...] | None]) -> tuple[dict, list[dict]]:
    """Render image ``index`` and write its JPEG and depth PNG; return its image record and annotations."""
    out, seed, split, index, size, categories = args
    scene, rendered = make_scene(seed, split, index, size, categories)
    stem = f"{split}_{index:06d}"
    ok, jpg = cv2.imencode(".jpg", rendered.image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    depth_mm = np.where(np.isfinite(rendered.depth), np.round(rendered.depth * 1000.0), 0.0)
    ok2, png = cv2.imencode(".png", np.clip(depth_mm, 0, 65535).astype(np.uint16))
    if not (ok and ok2):
        raise RuntimeError(f"image encoding failed for {stem}")
    write_bytes_atomic(out / "images" / f"{stem}.jpg", jpg.tobytes(), fsync=False)  # bulk: the JSON is fsynced
    write_bytes_atomic(out / "depth" / f"{stem}.png", png.tobytes(), fsync=False)
    image = {
        "id": index, "dataset_id": 0, "dataset": "catfree3d-synth", "file_path": f"images/{stem}.jpg",
        "depth_path": f"depth/{stem}.png", "width": size, "height": size, "K": _r(scene.camera.K, 6),
        "src_90_rotate": 0, "src_flagged": False,
    }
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
) -> tuple[Path, int]:
    """Generate ``images`` images of ``split`` into folder ``out``; returns the JSON path (``out/<split>.json``)
    and the number of annotated objects written.

    ``categories`` restricts the named categories drawn (names as in ``CATEGORY_NAMES``); ``workers`` > 1 renders
    in a process pool (same output). ``progress`` wraps the result iterator (e.g. a progress bar).
    """
    if split not in SPLITS:
        raise InputError(f"--split must be one of {', '.join(SPLITS)}, got {split!r}")
    if images < 1:
        raise InputError(f"--images must be >= 1, got {images}")
    if not 32 <= size <= 4096:
        raise InputError(f"--size must lie in [32, 4096] pixels, got {size}")
    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if categories is not None:
        unknown = sorted(set(categories) - set(CATEGORY_NAMES))
        if unknown:
            raise InputError(f"--categories: unknown name(s) {', '.join(unknown)} (known: {', '.join(CATEGORY_NAMES)})")
        if not allowed_categories(split, categories):
            raise InputError(f"--categories: none of {', '.join(categories)} is drawn by the {split} split")
    out = Path(out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(parents=True, exist_ok=True)
    jobs = [(out, seed, split, i, size, categories) for i in range(images)]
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
    doc = {
        "info": {
            "name": "catfree3d synthetic indoor scenes", "generator": f"catfree3d {__version__}", "split": split,
            "seed": seed, "images": images, "size": size,
            "categories_drawn": list(allowed_categories(split, categories)),
            "convention": "camera x right, y down, z forward (m); dimensions [w, h, l] with l on local x, h on local "
                          "y (down), w on local z; R_cam object->camera; bbox3D_cam in Omni3D vertex order; depth "
                          "maps uint16 PNG in mm (0 = unknown)",
        },
        "images": image_recs,
        "categories": [{"id": i, "name": n, "supercategory": "", "group": group_of(n)}
                       for i, n in enumerate(CATEGORY_NAMES)],
        "annotations": annotations,
    }
    path = out / f"{split}.json"
    write_bytes_atomic(path, json.dumps(doc, separators=(",", ":")).encode())
    return path, len(annotations)
