"""Per-image box files of 2D detectors, read as catfree3d prompts (``predict --boxes-format yolo | voc``): YOLO
txt and Pascal VOC XML, a file for one image or a folder of ``<stem>.txt`` / ``<stem>.xml``. The formats are
described in :mod:`catfree3d.box_formats`; every box comes out as (x1, y1, x2, y2) pixels of the original image.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from catfree3d.errors import InputError
from catfree3d.inputs import MAX_JSON_BYTES, BoxPrompts, prompts_from_rows, read_file_bytes

#: File suffix of the per-image files of a folder, per format.
FOLDER_SUFFIX = {"yolo": ".txt", "voc": ".xml"}


def image_size_of(image: Path) -> tuple[int, int]:
    """(W, H) pixels of an image file as stored, from its header (nothing is decoded)."""
    from catfree3d.inputs import read_image_header

    return read_image_header(image).stored_size


def parse_yolo(text: str, image_size: tuple[int, int], source: str,
               min_score: float | None = None) -> BoxPrompts:
    """YOLO txt lines ``class cx cy w h [conf]`` (normalised to [0, 1]) for an image of (W, H) pixels.

    Pixel boxes: x = cx * W - 0.5 etc. (normalised 0 and 1 are the image's outer edges, at -0.5 and W - 0.5 in
    catfree3d's pixel-centre convention).
    """
    width, height = image_size
    rows = []
    for n, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        where = f"{source}: line {n}"
        if len(parts) not in (5, 6):
            raise InputError(f"{where}: expected 'class cx cy w h [conf]', got {len(parts)} values")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise InputError(f"{where}: expected numbers, got {line.strip()[:60]!r}") from None
        cls, cx, cy, w, h = values[:5]
        if not all(math.isfinite(v) for v in values) or not all(0.0 <= v <= 1.0 for v in (cx, cy, w, h)):
            raise InputError(f"{where}: cx cy w h must be normalised to [0, 1] (YOLO txt), got {parts[1:5]}")
        label: Any = int(cls) if cls.is_integer() else cls
        box = [(cx - w / 2) * width - 0.5, (cy - h / 2) * height - 0.5,
               (cx + w / 2) * width - 0.5, (cy + h / 2) * height - 0.5]
        rows.append((box, math.nan, label, values[5] if len(values) == 6 else math.nan))
    return prompts_from_rows(rows, source, min_score=min_score)


class PerImageFiles:
    """A YOLO / VOC file for one image, or a folder of ``<stem><suffix>`` files."""

    def __init__(self, path: Path, fmt: str, min_score: float | None) -> None:
        self.path, self.fmt, self.min_score = path, fmt, min_score

    def file_for(self, image: str | Path) -> Path:
        image = Path(image)
        if not self.path.is_dir():
            return self.path
        file = self.path / f"{image.stem}{FOLDER_SUFFIX[self.fmt]}"
        if not file.is_file():
            raise InputError(f"{self.path}: no {file.name} for image '{image.name}'")
        return file

    def for_image(self, image: str | Path, image_size: tuple[int, int] | None = None) -> BoxPrompts:
        image = Path(image)
        file = self.file_for(image)
        text = read_box_text(file)
        if self.fmt == "yolo":
            return parse_yolo(text, image_size or image_size_of(image), str(file), self.min_score)
        return parse_voc(text, str(file), self.min_score)


def read_box_text(file: Path) -> str:
    """The UTF-8 text of a box file (at most ``MAX_JSON_BYTES``, a regular file; see :func:`read_file_bytes`)."""
    try:
        return read_file_bytes(file, MAX_JSON_BYTES, "box").decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{file}: not UTF-8 text ({exc.reason})") from None


def parse_voc(text: str, source: str, min_score: float | None = None) -> BoxPrompts:
    """Pascal VOC XML: one box per ``<object>`` from ``<bndbox>`` (1-based pixels, so 1 is subtracted), ``<name>``
    as the label, and ``<score>`` or ``<confidence>`` as the score where a detector wrote one."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise InputError(f"{source}: malformed XML ({exc})") from None
    if root.tag != "annotation":
        raise InputError(f"{source}: not a Pascal VOC file (root <{root.tag}>, expected <annotation>)")
    rows = []
    for i, obj in enumerate(root.iter("object")):
        where = f"{source}: object {i}"
        box = obj.find("bndbox")
        if box is None:
            raise InputError(f"{where}: no <bndbox>")
        try:
            x1, y1, x2, y2 = (float((box.findtext(k) or "").strip()) - 1.0 for k in ("xmin", "ymin", "xmax", "ymax"))
        except ValueError:
            raise InputError(f"{where}: <bndbox> needs numeric xmin, ymin, xmax, ymax") from None
        score_text = obj.findtext("score") or obj.findtext("confidence")
        try:
            score = float(score_text) if score_text is not None else math.nan
        except ValueError:
            raise InputError(f"{where}: <score> must be a number, got {score_text!r}") from None
        rows.append(([x1, y1, x2, y2], math.nan, (obj.findtext("name") or "").strip() or None, score))
    return prompts_from_rows(rows, source, min_score=min_score)
