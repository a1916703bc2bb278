"""Videos: frames in (OpenCV), per-frame 2D boxes in (JSON lines), per-frame 3D boxes out (JSON lines, an MP4).

``catfree3d predict clip.mp4 --boxes per-frame.jsonl --depth 3 --out boxes3d.jsonl --viz annotated.mp4``:

- ``--boxes``: a JSON-lines file with one line per frame, each line a catfree3d box list (``[[x1, y1, x2, y2],
  ...]`` or ``[{"bbox": [...], "depth": z, "label": ..., "score": ...}, ...]``) or an object ``{"frame": i,
  "boxes": [...]}`` (frames 0-based; frames without a line get no boxes). ``--boxes-format xywh`` reads ``bbox`` as
  x, y, w, h. A plain box file (any ``--boxes-format``) instead gives the same boxes for every frame.
- the output: one JSON line per frame (``frame``, ``time_s``, then the fields of an image's ``predict`` document),
  to ``--out`` (written whole, atomically, at the end) or stdout (streamed);
- ``--viz out.mp4``: the frames with the 3D boxes drawn, at the video's frame rate (``mp4v``), written to a
  temporary file and renamed when complete.

Frames are decoded by OpenCV (BGR) and converted to RGB before the model sees them. Every line of the boxes file is
checked against the video's frame size before the model loads.
"""

from __future__ import annotations

import math
import os
import secrets
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from catfree3d.errors import InputError

#: File suffixes read as videos by ``catfree3d predict``.
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")
#: Suffixes ``--viz`` may write for a video, with their OpenCV fourcc codes.
VIZ_CODECS = {".mp4": "mp4v", ".avi": "MJPG"}


def is_video(path: Path) -> bool:
    """Whether ``path`` names a video file (by suffix)."""
    return path.suffix.lower() in VIDEO_SUFFIXES


class VideoReader:
    """Frames of a video file as (H, W, 3) uint8 RGB arrays with their time stamps (cv2.VideoCapture)."""

    def __init__(self, path: Path) -> None:
        import cv2

        if not path.is_file():
            raise InputError(f"{path}: no such video file")
        self.path = path
        self._capture = cv2.VideoCapture(str(path))
        if not self._capture.isOpened():
            raise InputError(f"{path}: OpenCV cannot open this video (corrupt or unsupported codec)")
        self.size = (int(self._capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
                     int(self._capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        fps = float(self._capture.get(cv2.CAP_PROP_FPS))
        self.fps = fps if math.isfinite(fps) and fps > 0 else 30.0
        if min(self.size) <= 0:
            raise InputError(f"{path}: the video reports no frame size")

    def frames(self) -> Iterator[tuple[int, float, np.ndarray]]:
        """(frame index, time in seconds, RGB frame) for every frame, in order."""
        import cv2

        index = 0
        try:
            while True:
                ok, bgr = self._capture.read()
                if not ok:
                    break
                yield index, index / self.fps, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                index += 1
        finally:
            self._capture.release()
        if index == 0:
            raise InputError(f"{self.path}: no decodable frames")


class VideoWriterAtomic:
    """An annotated video written to a temporary file beside ``path`` and renamed over it by :meth:`close`
    (removed by :meth:`discard`): a failed run never leaves a half-written video."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int]) -> None:
        import cv2

        codec = VIZ_CODECS.get(path.suffix.lower())
        if codec is None:
            raise InputError(f"--viz: {path}: give a {' / '.join(VIZ_CODECS)} file name for a video")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._tmp = path.with_name(f".{path.stem}.{secrets.token_hex(6)}.tmp{path.suffix}")
        self._writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*codec), fps, size)
        if not self._writer.isOpened():
            self._tmp.unlink(missing_ok=True)
            raise InputError(f"--viz: {path}: OpenCV cannot write {codec} video here")

    def write(self, rgb: np.ndarray) -> None:
        """Append one (H, W, 3) uint8 RGB frame."""
        self._writer.write(np.ascontiguousarray(rgb[:, :, ::-1]))

    def close(self) -> None:
        """Finish the file and move it into place."""
        self._writer.release()
        os.replace(self._tmp, self.path)

    def discard(self) -> None:
        """Drop the unfinished file."""
        self._writer.release()
        self._tmp.unlink(missing_ok=True)


def read_frame_boxes(path: Path, boxes_format: str) -> dict[int, Any]:
    """The per-frame box lists of a JSON-lines file: frame index -> BoxPrompts (see the module docstring)."""
    from catfree3d.box_formats import to_xyxy
    from catfree3d.inputs import MAX_JSON_BYTES, parse_box_list, parse_json_text, read_file_bytes

    if boxes_format not in ("auto", "xyxy", "xywh"):
        raise InputError(f"{path}: a JSON-lines box file holds catfree3d box lists: --boxes-format xyxy or xywh")
    data = read_file_bytes(path, MAX_JSON_BYTES, "box")
    out: dict[int, Any] = {}
    for n, line in enumerate(data.splitlines()):
        if not line.strip():
            continue
        where = f"{path}: line {n + 1}"
        item = parse_json_text(line, where)
        if isinstance(item, dict):
            frame, boxes = item.get("frame"), item.get("boxes")
            if isinstance(frame, bool) or not isinstance(frame, int) or frame < 0 or not isinstance(boxes, list):
                raise InputError(f'{where}: expected {{"frame": <int >= 0>, "boxes": [...]}} or a box list')
        else:
            frame, boxes = n, item
        if frame in out:
            raise InputError(f"{where}: frame {frame} given twice")
        if isinstance(boxes, list) and any(isinstance(b, dict) and "image_id" in b for b in boxes):
            raise InputError(f"{where}: COCO records (image_id) in a per-frame file; give catfree3d box lists")
        prompts = parse_box_list(boxes, f"{where} (frame {frame})")
        if boxes_format == "xywh":
            from dataclasses import replace

            prompts = replace(prompts, boxes=to_xyxy(prompts.boxes, "xywh", prompts.source))
        out[frame] = prompts
    return out


def predict_video(
    video: Path,
    boxes: Path,
    boxes_format: str,
    min_score: float | None,
    *,
    bundle: Path | None,
    model: dict[str, Any],
    run: dict[str, Any],
    out: Path | None,
    viz: Path | None,
    depth: float | None,
    depth_kind: str,
    box_kind: str,
    given_K: tuple[np.ndarray, str, str] | None,
    fov: float | None,
    K_file: Path | None,
) -> None:
    """``catfree3d predict`` on a video: validate every frame's boxes, depths and K and the output paths, then run
    the model frame by frame. ``model``: Detector3D's providers, threads, variant, mirror and refine; ``run``: samples, steps,
    seed, all_proposals (samples / steps None: the bundle's defaults); ``given_K``: (K, source, name) from
    --intrinsics / --K (see the predict command)."""
    from catfree3d.box_formats import open_boxes, with_min_score
    from catfree3d.commands.predict import run_image
    from catfree3d.commands.predict_inputs import Job, resolve_box_kinds, resolve_depths, resolve_K, resolve_sampling
    from catfree3d.commands.predict_outputs import dumps, emit, fixed_inputs, note_assumed, note_out_of_range
    from catfree3d.detector import Detector3D
    from catfree3d.inputs import BoxPrompts, check_boxes, check_pixels, check_proposals
    from catfree3d.outputs import check_outputs

    if out is not None and out.is_dir():
        raise InputError(f"--out: {out} is a folder; give the JSON-lines file name for a video")
    if viz is not None and viz.suffix.lower() not in VIZ_CODECS:
        raise InputError(f"--viz: {viz}: give a {' / '.join(VIZ_CODECS)} file name for a video")
    reader = VideoReader(video)
    size = reader.size
    check_pixels(size[0], size[1], str(video))
    if boxes.suffix.lower() == ".jsonl":
        per_frame = {i: with_min_score(p, min_score) for i, p in read_frame_boxes(boxes, boxes_format).items()}
        every = None
    else:
        per_frame, every = {}, open_boxes(boxes, boxes_format, min_score).for_image(video, size)
    empty = BoxPrompts(np.zeros((0, 4)), np.zeros(0), (), None, str(boxes))
    checked: dict[int, tuple[BoxPrompts, np.ndarray, np.ndarray, tuple[str, ...]]] = {}
    for frame, prompts in ([(-1, every)] if every is not None else per_frame.items()):
        xyxy = check_boxes(prompts.boxes, size, prompts.source)
        if run["samples"] is not None:  # a default number is checked by resolve_sampling
            check_proposals(len(xyxy), run["samples"], prompts.source)
        z, kinds, _ = resolve_depths(prompts.depths, xyxy, prompts.source, depth, None, size, depth_kind)
        checked[frame] = (prompts, xyxy, z, kinds)
    K, K_source, _ = resolve_K(size, None, str(boxes), given_K, fov)
    outputs = [(label, path) for label, path in (("--out", out), ("--viz", viz)) if path is not None]
    check_outputs(outputs, [("video", video), ("--boxes", boxes), *fixed_inputs(K_file, bundle)])
    samples, steps = resolve_sampling(bundle, run["samples"], run["steps"],
                                      [(len(xyxy), prompts.source) for prompts, xyxy, _, _ in checked.values()])
    run = {**run, "samples": samples, "steps": steps}
    detector = Detector3D(bundle, **model)
    writer = VideoWriterAtomic(viz, reader.fps, size) if viz is not None else None
    lines: list[str] = []
    outside: list[tuple[str, int, tuple[str, ...]]] = []
    index = -1
    try:
        for index, seconds, rgb in reader.frames():
            prompts, xyxy, z, kinds = checked.get(-1 if every is not None else index,
                                                  (empty, np.zeros((0, 4)), np.zeros(0), ()))
            job = Job(video, rgb, xyxy, z, kinds, resolve_box_kinds(prompts, box_kind), prompts.labels, K, K_source,
                      prompts.scores)
            doc, result = run_image(detector, job, **run)
            outside += [(f"{video}: frame {index}", i, b.out_of_range) for i, b in enumerate(result) if b.out_of_range]
            text = dumps({"frame": index, "time_s": round(seconds, 6), **doc}, True)
            if out is None:
                sys.stdout.write(text)
                sys.stdout.flush()
            else:
                lines.append(text)
            if writer is not None:
                writer.write(result.plot(rgb))
        unused = sorted(f for f in per_frame if f > index)
        if unused:
            raise InputError(f"{boxes}: boxes for frame {unused[0]}, but {video} has {index + 1} frames")
    except BaseException:
        if writer is not None:
            writer.discard()
        raise
    if writer is not None:
        writer.close()
    if out is not None:
        emit("".join(lines), out)
    note_assumed(K_source == "assumed")
    note_out_of_range(outside)
