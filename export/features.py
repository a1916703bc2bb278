"""Backbone feature cache: the frozen backbone's three maps of every image, computed once, stored fp16 in memmaps.

Images are letterboxed exactly as the runtime does (:func:`catfree3d.runtime.preprocess.preprocess`) and run
through the backbone graph, which normalises them, exported to ONNX (onnxruntime is ~4x faster than eager torch on
one core; the features match torch to ~1e-4). With ``flip`` the horizontally mirrored ORIGINAL image is cached too (mirror
first, then letterbox, so the label transform :func:`catfree3d.export.batches.flip_labels` applies unchanged). With
``augment`` every copy first goes through :func:`catfree3d.export.photometric.augment` with its own generator
(seed, image index, copy): the cache holds differently augmented copies (augmentation before caching). With
``adverse`` > 0 a copy is first seen at night or in haze (:func:`catfree3d.conditions.draw_condition` and
:func:`catfree3d.conditions.apply_condition`, over the image's depth map where it has one) with that probability,
drawn by its own generator (CONDITION_SEED, image index, copy), so the daylight copies keep their augmentation.

Layout of a cache folder (one per annotation file content, image size and flip setting)::

    meta.json                      key, image count, buckets, rows
    bucket_<H>x<W>/feat8.f16 ...   (rows, C, H/s, W/s) float16 memmaps, one per scale
    done                           written last: a folder without it is incomplete and is rebuilt

Rows: entry ``(image index, flipped)`` -> ``(bucket, row)``. A file lock makes concurrent runs that share a cache
folder wait for the one building it instead of building it twice.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from catfree3d.atomic import replace_dir
from catfree3d.conditions import CONDITION_SEED, apply_condition, draw_condition
from catfree3d.data import Omni3DDataset
from catfree3d.errors import InputError
from catfree3d.export import photometric
from catfree3d.export.backbone import TAP_CHANNELS
from catfree3d.export.config import spec
from catfree3d.export.model import STRIDES, Backbone
from catfree3d.inputs import load_depth_map
from catfree3d.runtime.preprocess import LetterboxTransform, preprocess

_FORMAT = 1


def cache_key(dataset: Omni3DDataset, flip: bool, augment: int | None = None, adverse: float = 0.0) -> str:
    """Name of the cache folder of ``dataset``: annotation-file stem + hash of its bytes, the image spec, flip,
    the augmentation seed (None: no augmentation), the share of adverse copies (0: none, hashed only when
    set, so daylight caches keep their names) and the number of images used (a run may keep only the first N)."""
    h = hashlib.sha256(dataset.path.read_bytes())
    key = [_FORMAT, spec().data["image"], flip, len(dataset.images), augment] + ([adverse] if adverse else [])
    h.update(json.dumps(key, sort_keys=True).encode())
    return (f"{dataset.path.stem}-{h.hexdigest()[:12]}{'-flip' if flip else ''}{'-aug' if augment is not None else ''}"
            f"{f'-adverse{adverse:g}' if adverse else ''}")


def read_rgb(path: Path) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB; InputError naming the file when it cannot be read."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"{path}: cannot read image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _ort_runner(path: Path) -> Callable[[np.ndarray], list[np.ndarray]]:
    """backbone input (1, H, W, 3) uint8 -> [feat8, feat16, feat32] by onnxruntime on the process's shared thread pool
    (one thread in a cache worker process; whatever pool the process already has otherwise)."""
    from catfree3d.runtime.sessions import create_session

    try:
        session = create_session(path, ["CPUExecutionProvider"], threads=1)
    except InputError:  # the process already runs a pool of another size (a cache built in-process)
        session = create_session(path, ["CPUExecutionProvider"])
    name = spec().graphs["backbone"].input_names[0]
    return lambda image: session.run(None, {name: image})


def _torch_runner() -> Callable[[np.ndarray], list[np.ndarray]]:
    """The same function with the eager torch backbone (no export cost: for tiny sets)."""
    from catfree3d.export.graphs import BackboneGraph

    backbone = BackboneGraph(Backbone(), spec().image)

    def run(image: np.ndarray) -> list[np.ndarray]:
        with torch.inference_mode():
            return [f.numpy() for f in backbone(torch.from_numpy(image))]

    return run


def _fill(folder: str, buckets: dict, jobs: list[tuple[int, str, int, int, list, str | None, float | None]],
          onnx: str | None, shard: int, shards: int, augment: int | None, adverse: float = 0.0) -> int:
    """Compute and store the maps of ``jobs[shard::shards]`` (index, file, W, H, [(bucket, row) per flip], depth
    map file or None, its depth scale) into the memmaps of ``folder``, a share ``adverse`` of the copies seen at night
    or in haze, then photometrically augmented with seed ``augment`` unless None; returns the number of images
    done. Runs in a worker process or in-process."""
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    run = _ort_runner(Path(onnx)) if onnx else _torch_runner()
    maps = {
        name: [np.memmap(Path(folder) / f"bucket_{name}" / f"feat{s}.f16", dtype=np.float16, mode="r+",
                         shape=(info["rows"], c, info["H"] // s, info["W"] // s))
               for s, c in zip(STRIDES, TAP_CHANNELS)]
        for name, info in buckets.items()
    }
    done = 0
    for index, file, width, height, entries, depth_file, depth_scale in jobs[shard::shards]:
        rgb = read_rgb(Path(file))
        if rgb.shape[:2] != (height, width):
            raise InputError(f"{file}: image is {rgb.shape[1]}x{rgb.shape[0]}, annotation says {width}x{height}")
        depth = None
        for flipped, (name, row) in enumerate(entries):
            image = np.ascontiguousarray(rgb[:, ::-1]) if flipped else rgb
            rng = np.random.default_rng([CONDITION_SEED, index, flipped])
            if adverse and rng.random() < adverse:
                if depth is None and depth_file is not None:
                    depth = load_depth_map(depth_file, (width, height), scale=depth_scale)
                seen = None if depth is None else (depth[:, ::-1] if flipped else depth)
                image = apply_condition(image, draw_condition(rng, seen is not None), rng, seen)
            if augment is not None:
                image = photometric.augment(image, np.random.default_rng([augment, index, flipped]))
            x, _ = preprocess(image, spec())
            for m, f in zip(maps[name], run(x)):
                m[row] = f[0].astype(np.float16)
        done += 1
    for bucket_maps in maps.values():
        for m in bucket_maps:
            m.flush()
    return done


@dataclass
class FeatureCache:
    """Read side of a built cache: ``locate`` finds an image's (bucket, row), ``load`` batched float32 maps."""

    root: Path
    meta: dict

    @property
    def buckets(self) -> list[str]:
        """Bucket names ``<H>x<W>`` (letterboxed input size)."""
        return list(self.meta["buckets"])

    def locate(self, image_index: int, flipped: bool) -> tuple[str, int]:
        """(bucket, row) of an image (``flipped``: its mirrored copy)."""
        bucket, row = self.meta["rows"][str(image_index)][int(flipped)]
        return bucket, row

    def _maps(self, bucket: str) -> list[np.memmap]:
        maps = self.__dict__.setdefault("_open", {})
        if bucket not in maps:
            info = self.meta["buckets"][bucket]
            maps[bucket] = [
                np.memmap(self.root / f"bucket_{bucket}" / f"feat{s}.f16", dtype=np.float16, mode="r",
                          shape=(info["rows"], c, info["H"] // s, info["W"] // s))
                for s, c in zip(STRIDES, TAP_CHANNELS)
            ]
        return maps[bucket]

    def load(self, bucket: str, rows: list[int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """float32 maps (B, C, H/s, W/s) of ``rows`` of ``bucket``, s = 8, 16, 32."""
        maps = self._maps(bucket)
        f8, f16, f32 = (torch.from_numpy(np.asarray(m[rows], dtype=np.float32)) for m in maps)
        return f8, f16, f32


def open_cache(root: Path) -> FeatureCache:
    """The cache in ``root`` (built: it has ``done``)."""
    return FeatureCache(root, json.loads((root / "meta.json").read_text(encoding="utf-8")))


def build_cache(
    dataset: Omni3DDataset,
    cache_dir: Path,
    flip: bool,
    threads: int = 1,
    progress: Callable[[int, int], None] | None = None,
    engine: str = "onnx",
    augment: int | None = None,
    adverse: float = 0.0,
) -> FeatureCache:
    """The feature cache of ``dataset`` under ``cache_dir`` (built now unless a complete one exists).

    ``engine``: "onnx" (onnxruntime, ~4x faster on one core) or "torch" (eager, no export cost; same features to
    ~1e-4). ``threads``: worker processes (one thread each; processes share busy cores better than threads),
    started with "spawn": a calling script needs the usual ``if __name__ == "__main__":`` guard.
    ``progress(done, total)`` is called after each image. Concurrent callers wait on a lock file. ``augment``:
    the seed of the photometric augmentation of every cached copy (None: the images as they are); ``adverse``:
    the share of copies seen at night or in haze first (0: none).
    """
    root = cache_dir / cache_key(dataset, flip, augment, adverse)
    cache_dir.mkdir(parents=True, exist_ok=True)
    with open(cache_dir / f".{root.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (root / "done").exists():
            _build(dataset, root, flip, engine, max(1, threads), progress, augment, adverse)
    return open_cache(root)


def _build(dataset: Omni3DDataset, root: Path, flip: bool, engine: str, workers: int,
           progress: Callable[[int, int], None] | None, augment: int | None, adverse: float) -> None:
    image_spec = spec().image
    if root.exists():
        shutil.rmtree(root)
    tmp = Path(tempfile.mkdtemp(prefix=f".{root.name}.", dir=root.parent))
    try:
        rows: dict[str, list[tuple[str, int]]] = {}
        buckets: dict[str, dict] = {}
        jobs = []
        for i, rec in enumerate(dataset.images):
            tf = LetterboxTransform.for_spec(rec.width, rec.height, image_spec)
            name = f"{tf.input_size[1]}x{tf.input_size[0]}"
            info = buckets.setdefault(name, {"H": tf.input_size[1], "W": tf.input_size[0], "rows": 0})
            entries = []
            for _ in range(2 if flip else 1):
                entries.append((name, info["rows"]))
                info["rows"] += 1
            rows[str(i)] = entries
            jobs.append((i, str(rec.file_path), rec.width, rec.height, entries,
                         None if rec.depth_path is None else str(rec.depth_path), getattr(rec, "depth_scale", None)))
        for name, info in buckets.items():
            (tmp / f"bucket_{name}").mkdir()
            for s, c in zip(STRIDES, TAP_CHANNELS):
                np.memmap(tmp / f"bucket_{name}" / f"feat{s}.f16", dtype=np.float16, mode="w+",
                          shape=(info["rows"], c, info["H"] // s, info["W"] // s)).flush()
        onnx = None
        if engine == "onnx":
            onnx = str(tmp / spec().graphs["backbone"].file)
            _save_backbone_graph(Path(onnx))
        total = len(jobs)
        if workers == 1:
            _fill(str(tmp), buckets, jobs, onnx, 0, 1, augment, adverse)
        else:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor, as_completed

            chunks = [(k, workers * 8) for k in range(workers * 8)]  # small shards: progress and balance
            done = 0
            with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
                futures = [pool.submit(_fill, str(tmp), buckets, jobs, onnx, k, n, augment, adverse)
                           for k, n in chunks]
                for future in as_completed(futures):
                    done += future.result()
                    if progress is not None:
                        progress(done, total)
        if onnx:
            Path(onnx).unlink()
        if progress is not None:
            progress(total, total)
        meta = {"format": _FORMAT, "key": root.name, "images": total, "flip": flip, "buckets": buckets, "rows": rows}
        (tmp / "meta.json").write_text(json.dumps(meta), encoding="utf-8")
        (tmp / "done").write_text("", encoding="utf-8")
        replace_dir(tmp, root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _save_backbone_graph(path: Path) -> None:
    """Write the frozen backbone's graph (:func:`catfree3d.export.graphs.export_backbone`) to ``path``."""
    import onnx

    from catfree3d.export.graphs import export_backbone

    onnx.save_model(export_backbone(Backbone(), spec()), path)
