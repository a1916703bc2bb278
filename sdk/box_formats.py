"""2D detection files in the formats real detectors write, read as catfree3d prompts (``predict --boxes-format``).

Formats (``FORMATS``); every box comes out as (x1, y1, x2, y2) pixels of the original image:

- ``xyxy``: catfree3d's own files (:class:`catfree3d.inputs.BoxSource`): a list of ``[x1, y1, x2, y2]``, a list of
  ``{"bbox": [x1, y1, x2, y2], "depth", "label", "score"}``, a mapping of image names to such lists, or a folder of
  ``<stem>.json``.
- ``xywh``: the same files with ``bbox`` = ``[x, y, w, h]`` (top-left corner and size, pixels).
- ``coco``: a COCO detection-results file ``[{"image_id", "category_id", "bbox": [x, y, w, h], "score"}, ...]``
  (images matched by ``image_id``, see below), or a COCO annotation file (``images`` + ``annotations`` with
  ``bbox``). ``category_id`` becomes the label (its category ``name`` when the
  file has ``categories``) and ``score`` the score.
- ``yolo``: YOLO txt, one object per line ``class cx cy w h [conf]``, coordinates normalised to [0, 1] by the
  image's width and height (read from the image); a file for one image or a folder of ``<stem>.txt``. ``class``
  is the label, ``conf`` the score.
- ``voc``: Pascal VOC XML (``<object><name>`` and ``<bndbox>`` xmin, ymin, xmax, ymax, 1-based pixels as VOC
  writes them, so 1 is subtracted); a file or a folder of ``<stem>.xml``. ``name`` is the label. YOLO and VOC
  are read by :mod:`catfree3d.yolo_voc`.
- ``omni3d``: an Omni3D file (``images`` + ``annotations`` with ``bbox2D_*``), see :mod:`catfree3d.inputs`.
- ``auto`` (the default) picks one of those from the file itself and refuses, naming the formats it could be, any
  file it cannot identify unambiguously. In particular a COCO results file (records with ``image_id``) is read as
  ``coco``, and a list of records carrying ``score`` or ``category_id`` but no ``image_id`` is refused: it could
  be COCO's x, y, w, h or catfree3d's x1, y1, x2, y2.

COCO results match an image by ``image_id``: the image entry whose ``file_name`` is the image's (COCO annotation
files), else an ``image_id`` equal to the image's file stem read as an integer (``000123.jpg`` is image 123), else
an ``image_id`` that is the file name or stem as a string, else the only image id of the file. ``min_score`` drops the boxes scored below it (boxes without a score are kept).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any, Protocol

from catfree3d.errors import InputError
from catfree3d.inputs import BoxPrompts, BoxSource, box_array, parse_json_text, prompts_from_rows, read_json
from catfree3d.yolo_voc import PerImageFiles, read_box_text

#: The values of ``--boxes-format`` (``auto`` detects one of the others).
FORMATS = ("auto", "xyxy", "xywh", "coco", "yolo", "voc", "omni3d")
#: Box layouts of in-memory arrays (``Detector3D.predict(boxes_format=...)``): corner pairs, top-left + size, or
#: centre + size, all in pixels.
ARRAY_FORMATS = ("xyxy", "xywh", "cxcywh")


class PromptSource(Protocol):
    """Where the prompts of each image come from (what :func:`open_boxes` returns)."""

    def for_image(self, image: str | Path, image_size: tuple[int, int] | None = None) -> BoxPrompts:
        """The prompts of the image at path ``image``; ``image_size`` (W, H) px of the image as used (YOLO's
        normalised coordinates need it; None: the stored size from the image file's header)."""
        ...

    def file_for(self, image: str | Path) -> Path:
        """The file that holds the boxes of the image at path ``image`` (an input never to be overwritten)."""
        ...


def to_xyxy(boxes: object, boxes_format: str, source: str = "boxes") -> object:
    """(N, 4) boxes in ``boxes_format`` (one of ARRAY_FORMATS) as (N, 4) float64 xyxy pixels (not yet checked
    against the image: :func:`catfree3d.inputs.check_boxes` does that); ``xyxy`` boxes are returned as given."""
    if boxes_format not in ARRAY_FORMATS:
        raise InputError(f"{source}: boxes_format must be one of {', '.join(ARRAY_FORMATS)}, got {boxes_format!r}")
    if hasattr(boxes, "xyxy") or hasattr(boxes, "boxes"):
        raise InputError(f"{source}: got a {type(boxes).__name__}; convert detector results with "
                         "catfree3d.adapters.from_supervision(...) or from_ultralytics(...) and pass "
                         "**detections.as_kwargs()")
    if boxes_format == "xyxy":
        return boxes
    arr = box_array(boxes, source)
    if boxes_format == "xywh":
        arr[:, 2:] += arr[:, :2]
    elif boxes_format == "cxcywh":
        centre, half = arr[:, :2].copy(), arr[:, 2:] / 2.0
        arr[:, :2], arr[:, 2:] = centre - half, centre + half
    return arr


def _number(value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where}: expected a finite number, got {json.dumps(value)[:40]}")
    return float(value)


def with_min_score(prompts: BoxPrompts, min_score: float | None) -> BoxPrompts:
    """``prompts`` without the boxes scored below ``min_score`` (boxes without a score, NaN, are kept)."""
    if min_score is None or prompts.scores is None:
        return prompts
    keep = ~(prompts.scores < min_score)
    return replace(prompts, boxes=prompts.boxes[keep], depths=prompts.depths[keep],
                   labels=tuple(label for label, k in zip(prompts.labels, keep) if k), scores=prompts.scores[keep],
                   projected=None if prompts.projected is None else prompts.projected[keep])


# ------------------------------------------------------------------------------------------ catfree3d lists


class _NativeSource:
    """catfree3d's own reader (:class:`BoxSource`: list, mapping, folder or Omni3D), its boxes read as ``layout``
    (xyxy, or xywh converted to xyxy), with ``min_score`` applied."""

    def __init__(self, path: Path, layout: str, min_score: float | None) -> None:
        self._source, self.layout, self.min_score = BoxSource(path), layout, min_score

    def file_for(self, image: str | Path) -> Path:
        return self._source.file_for(image)

    def for_image(self, image: str | Path, image_size: tuple[int, int] | None = None) -> BoxPrompts:
        prompts = self._source.for_image(image)
        if self.layout != "xyxy":
            prompts = replace(prompts, boxes=to_xyxy(prompts.boxes, self.layout, prompts.source))
        return with_min_score(prompts, self.min_score)


# ---------------------------------------------------------------------------------------------------- COCO


class CocoSource:
    """A COCO results list or annotation file: boxes ``[x, y, w, h]``, ``category_id`` -> label, ``score``."""

    def __init__(self, path: Path, min_score: float | None = None) -> None:
        self.path, self.min_score = path, min_score
        data = read_json(path)
        source = str(path)
        if isinstance(data, dict) and isinstance(data.get("annotations"), list):
            records, images = data["annotations"], data.get("images") or []
            names = {c.get("id"): c.get("name") for c in data.get("categories") or [] if isinstance(c, dict)}
        elif isinstance(data, list):
            records, images, names = data, [], {}
        else:
            raise InputError(f"{source}: a COCO file is a results list or an object with \"annotations\"")
        self._file_ids = {str(Path(im["file_name"]).name): im.get("id") for im in images
                          if isinstance(im, dict) and isinstance(im.get("file_name"), str)}
        self._rows: dict[object, list[tuple[list[float], float, Any, float]]] = {}
        for j, rec in enumerate(records):
            where = f"{source}: record {j}"
            if not isinstance(rec, dict) or "bbox" not in rec or "image_id" not in rec:
                raise InputError(f'{where}: a COCO record needs "image_id" and "bbox" [x, y, w, h]')
            bbox = rec["bbox"]
            if not isinstance(bbox, list) or len(bbox) != 4:
                raise InputError(f"{where}: bbox: expected [x, y, w, h], got {json.dumps(bbox)[:60]}")
            x, y, w, h = (_number(v, f"{where}: bbox") for v in bbox)
            score = _number(rec["score"], f"{where}: score") if "score" in rec else math.nan
            label = names.get(rec.get("category_id"), rec.get("category_id"))
            depth = _number(rec["depth"], f"{where}: depth") if rec.get("depth") is not None else math.nan
            self._rows.setdefault(rec["image_id"], []).append(([x, y, x + w, y + h], depth, label, score))

    def image_id(self, image: Path) -> object:
        """The COCO image id of the image file ``image`` (see the module docstring); InputError when none."""
        if image.name in self._file_ids:
            return self._file_ids[image.name]
        if image.stem.isdigit() and int(image.stem) in self._rows:
            return int(image.stem)
        for key in (image.name, image.stem):  # string ids naming the file
            if key in self._rows:
                return key
        if len(self._rows) == 1 and not self._file_ids:
            return next(iter(self._rows))
        raise InputError(f"{self.path}: no image_id for image '{image.name}' (COCO ids are matched by the image "
                         f"entries' file_name, else by the file stem as an integer; the file has "
                         f"{len(self._rows)} image ids)")

    def file_for(self, image: str | Path) -> Path:
        return self.path

    def for_image(self, image: str | Path, image_size: tuple[int, int] | None = None) -> BoxPrompts:
        image_id = self.image_id(Path(image))
        return prompts_from_rows(self._rows.get(image_id, []), f"{self.path}: image_id {image_id}",
                                 min_score=self.min_score)


# ---------------------------------------------------------------------------------------------------- auto


def _json_format(data: object, source: str) -> str:
    """The format of a parsed JSON box file: xyxy, coco or omni3d; InputError when it cannot be told."""
    if isinstance(data, dict) and isinstance(data.get("annotations"), list):
        anns = [a for a in data["annotations"] if isinstance(a, dict)]
        omni = any(any(k in a for k in ("bbox2D_tight", "bbox2D_trunc", "bbox2D_proj", "bbox3D_cam")) for a in anns)
        coco = any("bbox" in a for a in anns)
        if omni and not coco:
            return "omni3d"
        if coco and not omni:
            return "coco"
        if not anns:
            return "omni3d"
        raise InputError(f"{source}: cannot tell Omni3D (bbox2D_*) from COCO (bbox = x, y, w, h) annotations: "
                         "give --boxes-format omni3d or coco")
    if isinstance(data, dict) and "images" in data:
        return "omni3d"
    lists = [data] if isinstance(data, list) else list(data.values()) if isinstance(data, dict) else []
    records = [r for lst in lists if isinstance(lst, list) for r in lst if isinstance(r, dict)]
    if any("image_id" in r for r in records):
        if isinstance(data, list):
            return "coco"
        raise InputError(f"{source}: records with image_id inside a mapping of image names: give --boxes-format")
    marked = [k for k in ("score", "category_id") if any(k in r for r in records)]
    if marked:
        raise InputError(
            f"{source}: records with {' and '.join(repr(k) for k in marked)} but no 'image_id': this could be a "
            "COCO-style file (bbox = x, y, w, h) or catfree3d's (bbox = x1, y1, x2, y2); give --boxes-format "
            "xywh or xyxy (or coco, with image_id)")
    return "xyxy"


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def detect_format(path: Path) -> str:
    """The format of the box file or folder ``path`` (one of FORMATS but ``auto``); InputError naming the
    candidates when it is not unambiguous."""
    if path.is_dir():
        kinds = {p.suffix.lower() for p in path.iterdir() if p.is_file()} & {".json", ".txt", ".xml"}
        if len(kinds) != 1:
            found = ", ".join(sorted(kinds)) or "none"
            raise InputError(f"{path}: a box folder must hold one kind of file (.json, .txt YOLO or .xml VOC); "
                             f"found {found}: give --boxes-format")
        kind = kinds.pop()
        if kind == ".json":
            for file in sorted(path.glob("*.json")):
                return _json_format(read_json(file), str(file))
        return {".txt": "yolo", ".xml": "voc"}[kind]
    suffix = path.suffix.lower()
    if suffix == ".xml":
        return "voc"
    if suffix == ".txt":
        return "yolo"
    text = read_box_text(path)  # a regular file of at most MAX_JSON_BYTES, else InputError naming the problem
    if text.lstrip().startswith("<"):
        return "voc"
    try:
        data = parse_json_text(text.encode("utf-8"), str(path))  # nesting and number limits as for any JSON
    except InputError:
        first = text.strip().splitlines()[0].split() if text.strip() else []
        if len(first) in (5, 6) and all(_is_number(v) for v in first):
            raise InputError(f"{path}: looks like YOLO txt ('class cx cy w h'), not JSON: give --boxes-format yolo "
                             "or name the file .txt") from None
        raise
    return _json_format(data, str(path))


def open_boxes(path: str | Path, boxes_format: str = "auto", min_score: float | None = None) -> PromptSource:
    """A prompt source for the box file or folder ``path`` in ``boxes_format`` (``auto``: :func:`detect_format`)."""
    path = Path(path)
    if boxes_format not in FORMATS:
        raise InputError(f"--boxes-format: expected one of {', '.join(FORMATS)}, got {boxes_format!r}")
    if min_score is not None and not math.isfinite(min_score):
        raise InputError(f"--min-score: must be a finite number, got {min_score}")
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    fmt = detect_format(path) if boxes_format == "auto" else boxes_format
    if fmt == "xywh" and path.is_file() and isinstance(data := read_json(path), dict) and "annotations" in data:
        raise InputError(f"{path}: an Omni3D file has its own box fields; drop --boxes-format xywh")
    if fmt in ("xyxy", "xywh", "omni3d"):
        return _NativeSource(path, "xywh" if fmt == "xywh" else "xyxy", min_score)
    if fmt == "coco":
        if path.is_dir():
            raise InputError(f"{path}: --boxes-format coco reads one results file, not a folder")
        return CocoSource(path, min_score)
    return PerImageFiles(path, fmt, min_score)
