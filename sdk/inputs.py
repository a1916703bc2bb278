"""Loading and validating what a user gives the detector: images, 2D boxes, depths, depth maps and intrinsics.

Frames and units: pixels with centres at integer coordinates (OpenCV), so an image of width W spans
[-0.5, W - 0.5]; boxes are (x1, y1, x2, y2) pixels of the original image; depths are the camera z (metres) of
each object's 3D centre; K is the 3x3 pinhole matrix of the original image.

Every problem raises :class:`catfree3d.errors.InputError` with one line naming the file (or argument), the item
(``box 3``: 0-based, in input order) and the field, e.g. ``boxes.json: box 3: x2 (10.0) <= x1 (12.0)``.

Box files (:class:`BoxSource`), one of:
- a list of boxes ``[[x1, y1, x2, y2], ...]``;
- a list of objects ``[{"bbox": [x1, y1, x2, y2], "depth": z, "label": ...}, ...]`` (``depth`` and ``label``
  optional; labels are passed through untouched, the model never reads them);
- an Omni3D-style file (``images`` + ``annotations``): the image's annotations in file order, each giving
  ``bbox2D_tight`` (else ``bbox2D_trunc``, else ``bbox2D_proj``: the first one present and not all -1),
  ``depth`` (else ``center_cam[2]``) and ``category_name`` as the label; the image entry's ``K`` is used when no
  intrinsics are given;
- for many images: a JSON object mapping image file names (or stems) to one of the lists above, an Omni3D file
  covering them all (images matched by file name), or a folder with one such JSON per image (``<stem>.json``).

Depth maps (``load_depth_map``): a 16-bit PNG in millimetres (0 = no depth) or a ``.npy`` array in metres, of
the image's size. The depth of a box (``depths_from_map``) is the **median of the valid depths (finite, > 0)
over the pixels whose centres lie in the central 50% x 50% of the box after clipping it to the image** (the box's
edges mostly show background). It is the depth of the visible surface, so it sits slightly in front of the
object's centre.

Intrinsics: ``fx,fy,cx,cy`` text, a JSON file (3x3 list, ``{"K": 3x3}`` or ``{"fx":, "fy":, "cx":, "cy":}``), a
field of view, or none at all: then :func:`default_intrinsics` (horizontal field of view ``DEFAULT_FOV_DEG``,
square pixels, principal point at the image centre).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from catfree3d.errors import InputError

#: Horizontal field of view (degrees) assumed when no intrinsics are given (a common phone / webcam lens).
DEFAULT_FOV_DEG = 60.0
#: Side fraction of the central region of a box whose depths are pooled (0.5: the middle half of each side).
DEPTH_REGION_FRACTION = 0.5
#: Image file suffixes picked up when predicting on a folder or glob of images.
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
#: Box fields of an Omni3D annotation, in the order they are tried.
OMNI3D_BOX_FIELDS = ("bbox2D_tight", "bbox2D_trunc", "bbox2D_proj")

PathLike = str | os.PathLike[str]


@dataclass(frozen=True)
class BoxPrompts:
    """The 2D prompts of one image as read from a box file.

    boxes (N, 4) float64 xyxy pixels (not yet checked against the image); depths (N,) float64 metres, NaN where the
    file gives none; labels: N JSON values (None where absent); K (3, 3) float64 and image_size (W, H) from an
    Omni3D image entry, or None; source: the name used in messages (file, plus the image key for mappings);
    scores (N,) float64: a 2D detector's scores (NaN where absent), None when the file gives none.
    """

    boxes: np.ndarray
    depths: np.ndarray
    labels: tuple[Any, ...]
    K: np.ndarray | None
    source: str
    image_size: tuple[int, int] | None = None
    scores: np.ndarray | None = None

    def check_image_size(self, image_size: tuple[int, int]) -> None:
        """InputError when the box file records another size (W, H) for this image than it has."""
        if self.image_size is not None and tuple(self.image_size) != tuple(image_size):
            w, h = self.image_size
            raise InputError(
                f"{self.source}: width x height {w}x{h} differs from the image's {image_size[0]}x{image_size[1]}"
            )


# ----------------------------------------------------------------------------------------------------- images


def load_image(image: PathLike | np.ndarray, source: str = "image") -> np.ndarray:
    """The (H, W, 3) uint8 RGB image at a path, or the given array checked to be one."""
    if isinstance(image, np.ndarray):
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or 0 in image.shape:
            raise InputError(f"{source}: expected an (H, W, 3) uint8 RGB array, got {image.dtype} {image.shape}")
        return image
    import cv2

    path = Path(image)
    if not path.exists():
        raise InputError(f"{path}: no such image file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not an image file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the image ({exc.strerror or exc})") from None
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR) if data else None
    if bgr is None:
        raise InputError(f"{path}: not a decodable image (corrupt or unsupported format)")
    return np.ascontiguousarray(bgr[:, :, ::-1])


def list_images(patterns: Sequence[PathLike]) -> list[Path]:
    """The image files named by paths, folders (their files with an image suffix) and glob patterns (``**``
    recursive), in argument order, each folder or glob sorted, without repeats."""
    import glob

    found: dict[Path, None] = {}
    for pattern in patterns:
        path = Path(pattern)
        if path.is_dir():
            hits = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
            if not hits:
                raise InputError(f"{path}: no image files in this folder")
        elif path.exists():
            hits = [path]
        elif any(c in str(pattern) for c in "*?["):
            hits = sorted(Path(p) for p in glob.glob(str(pattern), recursive=True) if Path(p).is_file())
            if not hits:
                raise InputError(f"{pattern}: no files match")
        else:
            raise InputError(f"{path}: no such image file")
        found.update(dict.fromkeys(hits))
    return list(found)


# ------------------------------------------------------------------------------------------------------- boxes


def check_boxes(boxes: object, image_size: tuple[int, int], source: str = "boxes") -> np.ndarray:
    """Validate 2D boxes against an image of ``image_size`` = (W, H) pixels; returns (N, 4) float64 xyxy.

    Each box must have 4 finite numbers, x2 > x1, y2 > y1 and overlap the image [-0.5, W-0.5] x [-0.5, H-0.5].
    """
    try:
        arr = np.asarray(boxes, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{source}: boxes must be numbers shaped (N, 4) as [x1, y1, x2, y2]") from None
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 4)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise InputError(f"{source}: boxes must be shaped (N, 4) as [x1, y1, x2, y2], got {arr.shape}")
    width, height = image_size
    for i, (x1, y1, x2, y2) in enumerate(arr):
        if not np.all(np.isfinite(arr[i])):
            raise InputError(f"{source}: box {i}: coordinates must be finite, got {arr[i].tolist()}")
        if x2 <= x1:
            raise InputError(f"{source}: box {i}: x2 ({x2}) <= x1 ({x1})")
        if y2 <= y1:
            raise InputError(f"{source}: box {i}: y2 ({y2}) <= y1 ({y1})")
        if x2 <= -0.5 or y2 <= -0.5 or x1 >= width - 0.5 or y1 >= height - 0.5:
            raise InputError(
                f"{source}: box {i}: {arr[i].tolist()} lies entirely outside the {width}x{height} image"
            )
    return arr


def check_depths(depth: object, n: int, source: str = "depth") -> np.ndarray:
    """Validate depths (metres, camera z of each object's centre): a scalar or (N,) -> (N,) float64, finite, > 0."""
    try:
        arr = np.asarray(depth, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{source}: depth must be a number or one number per box") from None
    if arr.ndim == 0:
        z = float(arr)
        if not math.isfinite(z) or z <= 0:
            raise InputError(f"{source}: depth must be finite and > 0 metres, got {z}")
        arr = np.full(n, z)
    if arr.shape != (n,):
        raise InputError(f"{source}: expected one depth per box ({n}), got shape {arr.shape}")
    for i, z in enumerate(arr):
        if not math.isfinite(z) or z <= 0:
            raise InputError(f"{source}: box {i}: depth must be finite and > 0 metres, got {z}")
    return arr


# -------------------------------------------------------------------------------------------------- intrinsics


def check_K(K: object, source: str = "K") -> np.ndarray:
    """Validate a pinhole matrix: (3, 3) finite, last row (0, 0, 1), fx > 0, fy > 0 (so invertible)."""
    try:
        arr = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{source}: intrinsics must be a 3x3 matrix of numbers") from None
    if arr.shape != (3, 3):
        raise InputError(f"{source}: intrinsics must be 3x3, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{source}: intrinsics have non-finite entries")
    if not np.array_equal(arr[2], [0.0, 0.0, 1.0]):
        raise InputError(f"{source}: the intrinsics' last row must be [0, 0, 1], got {arr[2].tolist()}")
    det = float(np.linalg.det(arr))
    if abs(det) < 1e-9:
        raise InputError(f"{source}: singular intrinsics matrix (det {det:g}; fx={arr[0, 0]:g}, fy={arr[1, 1]:g})")
    if arr[0, 0] <= 0 or arr[1, 1] <= 0:
        raise InputError(f"{source}: focal lengths must be > 0, got fx={arr[0, 0]:g}, fy={arr[1, 1]:g}")
    return arr


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """K (3, 3) float64 from focal lengths and principal point in pixels."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def default_intrinsics(image_size: tuple[int, int], fov_deg: float = DEFAULT_FOV_DEG) -> np.ndarray:
    """K for an image of (W, H) pixels with horizontal field of view ``fov_deg``: fx = fy = (W / 2) / tan(fov / 2),
    principal point at the image centre ((W - 1) / 2, (H - 1) / 2)."""
    if not 0.0 < fov_deg < 180.0:
        raise InputError(f"--fov: must be in (0, 180) degrees, got {fov_deg}")
    width, height = image_size
    f = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    return intrinsics_matrix(f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def parse_intrinsics(text: str, source: str = "--intrinsics") -> np.ndarray:
    """K from ``"fx,fy,cx,cy"`` (pixels)."""
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{source}: expected fx,fy,cx,cy (4 numbers), got '{text}'") from None
    if len(values) != 4:
        raise InputError(f"{source}: expected fx,fy,cx,cy (4 numbers), got {len(values)}")
    return check_K(intrinsics_matrix(*values), source)


def load_K(path: PathLike) -> np.ndarray:
    """K from a JSON file: a 3x3 list, ``{"K": 3x3}`` or ``{"fx": .., "fy": .., "cx": .., "cy": ..}``."""
    data = read_json(path)
    source = str(path)
    if isinstance(data, dict):
        if "K" in data:
            data = data["K"]
        elif all(k in data for k in ("fx", "fy", "cx", "cy")):
            try:
                data = intrinsics_matrix(*(float(data[k]) for k in ("fx", "fy", "cx", "cy")))
            except (TypeError, ValueError):
                raise InputError(f"{source}: fx, fy, cx, cy must be numbers") from None
        else:
            raise InputError(f'{source}: expected a 3x3 list, {{"K": ...}} or {{"fx", "fy", "cx", "cy"}}')
    return check_K(data, source)


# -------------------------------------------------------------------------------------------------- box files


def read_json(path: PathLike) -> Any:
    """The parsed content of a JSON file (InputError if missing, unreadable or malformed)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{p}: is a folder, not a JSON file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{p}: malformed JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None


def _box_of(item: object, where: str) -> list[float]:
    if not isinstance(item, (list, tuple)) or len(item) != 4:
        raise InputError(f"{where}: expected [x1, y1, x2, y2], got {json.dumps(item)[:60]}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in item):
        raise InputError(f"{where}: box coordinates must be numbers, got {json.dumps(item)[:60]}")
    return [float(v) for v in item]


def _depth_of(value: object, where: str) -> float:
    if value is None:
        return math.nan
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise InputError(f"{where}: depth must be a number (metres), got {json.dumps(value)[:40]}")
    z = float(value)
    if not math.isfinite(z) or z <= 0:
        raise InputError(f"{where}: depth must be finite and > 0 metres, got {z}")
    return z


def parse_box_list(data: object, source: str) -> BoxPrompts:
    """BoxPrompts from a list of [x1, y1, x2, y2] or of {"bbox": [...], "depth": z, "label": ...} objects."""
    if not isinstance(data, list):
        raise InputError(f"{source}: expected a list of boxes, got a JSON {type(data).__name__}")
    boxes, depths, labels, scores = [], [], [], []
    for i, item in enumerate(data):
        where = f"{source}: box {i}"
        if isinstance(item, dict):
            if "bbox" not in item:
                raise InputError(f'{where}: object without a "bbox" field')
            boxes.append(_box_of(item["bbox"], where))
            depths.append(_depth_of(item.get("depth"), where))
            labels.append(item.get("label"))
            scores.append(_score_of(item.get("score"), where))
        else:
            boxes.append(_box_of(item, where))
            depths.append(math.nan)
            labels.append(None)
            scores.append(math.nan)
    score_array = np.array(scores, dtype=np.float64)
    return BoxPrompts(
        boxes=np.array(boxes, dtype=np.float64).reshape(-1, 4),
        depths=np.array(depths, dtype=np.float64),
        labels=tuple(labels),
        K=None,
        source=source,
        scores=score_array if np.isfinite(score_array).any() else None,
    )


def _score_of(value: object, where: str) -> float:
    """A 2D detector's score of one box (NaN when absent)."""
    if value is None:
        return math.nan
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise InputError(f"{where}: score must be a finite number, got {json.dumps(value)[:40]}")
    return float(value)


def _omni3d_box(ann: dict, where: str) -> list[float]:
    for key in OMNI3D_BOX_FIELDS:
        value = ann.get(key)
        if value is not None and not (isinstance(value, list) and all(v == -1 for v in value)):
            return _box_of(value, f"{where}: {key}")
    raise InputError(f"{where}: none of {', '.join(OMNI3D_BOX_FIELDS)} is present")


def _omni3d_prompts(data: dict, source: str) -> dict[str, BoxPrompts]:
    """Per image ``file_path``: the prompts of an Omni3D-style file (annotations in file order)."""
    images, anns = data.get("images"), data.get("annotations")
    if not isinstance(images, list) or not isinstance(anns, list):
        raise InputError(f'{source}: an Omni3D file needs "images" and "annotations" lists')
    names = {c.get("id"): c.get("name") for c in data.get("categories") or [] if isinstance(c, dict)}
    by_image: dict[object, list[tuple[list[float], float, Any]]] = {}
    for j, ann in enumerate(anns):
        if not isinstance(ann, dict):
            raise InputError(f"{source}: annotation {j}: expected an object")
        where = f"{source}: annotation {ann.get('id', j)}"
        depth = ann.get("depth")
        if depth is None and isinstance(ann.get("center_cam"), list) and len(ann["center_cam"]) == 3:
            depth = ann["center_cam"][2]
        label = ann.get("category_name", names.get(ann.get("category_id")))
        by_image.setdefault(ann.get("image_id"), []).append((_omni3d_box(ann, where), _depth_of(depth, where), label))
    out: dict[str, BoxPrompts] = {}
    for j, img in enumerate(images):
        if not isinstance(img, dict) or not isinstance(img.get("file_path"), str):
            raise InputError(f'{source}: image {j}: expected an object with a "file_path"')
        where = f"{source}: image {img.get('id', j)}"
        items = by_image.get(img.get("id"), [])
        K = check_K(img["K"], f"{where}: K") if img.get("K") is not None else None
        size = (img.get("width"), img.get("height"))
        out[img["file_path"]] = BoxPrompts(
            boxes=np.array([b for b, _, _ in items], dtype=np.float64).reshape(-1, 4),
            depths=np.array([z for _, z, _ in items], dtype=np.float64),
            labels=tuple(label for _, _, label in items),
            K=K,
            source=where,
            image_size=size if all(isinstance(v, int) for v in size) else None,
        )
    return out


def _match(keys: Sequence[str], image: Path) -> str | None:
    """The key naming ``image``: same file name, else same stem (keys may hold folders: only the last part counts)."""
    for attr in ("name", "stem"):
        hits = [k for k in keys if getattr(Path(k), attr) == getattr(image, attr)]
        if len(hits) == 1:
            return hits[0]
    return None


class BoxSource:
    """Where the boxes of each image come from: one JSON file (list, mapping or Omni3D) or a folder of JSONs.

    ``for_image(path)`` gives the BoxPrompts of one image. A plain list applies to any image (single-image use);
    a mapping or an Omni3D file is searched by the image's file name, then its stem; a folder gives
    ``<folder>/<stem>.json``. The file is parsed once.
    """

    def __init__(self, path: PathLike) -> None:
        self.path = Path(path)
        self._by_key: dict[str, BoxPrompts] | None = None
        self._raw: dict[str, object] | None = None
        self._list: BoxPrompts | None = None
        if self.path.is_dir():
            return
        data = read_json(self.path)
        source = str(self.path)
        if isinstance(data, list):
            self._list = parse_box_list(data, source)
        elif isinstance(data, dict) and ("annotations" in data or "images" in data):
            self._by_key = _omni3d_prompts(data, source)
        elif isinstance(data, dict):
            self._raw = data
        else:
            raise InputError(f"{source}: expected a list of boxes, a mapping of image names or an Omni3D file")

    def for_image(self, image: PathLike) -> BoxPrompts:
        """The prompts of the image at path ``image``."""
        image = Path(image)
        if self.path.is_dir():
            return parse_box_list(read_json(self.path / f"{image.stem}.json"), str(self.path / f"{image.stem}.json"))
        if self._list is not None:
            return self._list
        keys = list(self._by_key if self._by_key is not None else self._raw or {})
        if self._by_key is not None and len(keys) == 1:
            return self._by_key[keys[0]]
        key = _match(keys, image)
        if key is None:
            kind = "images" if self._by_key is not None else "keys"
            raise InputError(f"{self.path}: no entry for image '{image.name}' among its {len(keys)} {kind} "
                             "(matched by file name, then stem)")
        if self._by_key is not None:
            return self._by_key[key]
        return parse_box_list((self._raw or {})[key], f"{self.path}: {key}")


# -------------------------------------------------------------------------------------------------- depth maps


def load_depth_map(path: PathLike, image_size: tuple[int, int]) -> np.ndarray:
    """A metric depth map (H, W) float64 in metres, NaN where there is no depth.

    ``.png``: 16-bit single channel, millimetres, 0 = no depth. ``.npy``: (H, W) numbers in metres (non-finite or
    <= 0 = no depth). It must have the image's size ``image_size`` = (W, H).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such depth map file")
    suffix = p.suffix.lower()
    if suffix == ".png":
        import cv2

        try:
            raw = cv2.imdecode(np.fromfile(p, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        except OSError as exc:
            raise InputError(f"{p}: cannot read the depth map ({exc.strerror or exc})") from None
        if raw is None:
            raise InputError(f"{p}: not a decodable PNG")
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise InputError(
                f"{p}: a depth PNG must be 16-bit single-channel (millimetres), got {raw.dtype} {raw.shape}"
            )
        depth = raw.astype(np.float64) / 1000.0
    elif suffix == ".npy":
        try:
            raw = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise InputError(f"{p}: not a readable .npy array ({exc})") from None
        if raw.ndim == 3 and raw.shape[2] == 1:
            raw = raw[:, :, 0]
        if raw.ndim != 2 or not (np.issubdtype(raw.dtype, np.floating) or np.issubdtype(raw.dtype, np.integer)):
            raise InputError(f"{p}: a depth .npy must be an (H, W) array of metres, got {raw.dtype} {raw.shape}")
        depth = raw.astype(np.float64)
    else:
        raise InputError(f"{p}: depth maps must be .png (16-bit, mm) or .npy (metres)")
    width, height = image_size
    if depth.shape != (height, width):
        raise InputError(f"{p}: depth map is {depth.shape[1]}x{depth.shape[0]}, the image is {width}x{height}")
    depth[~(np.isfinite(depth) & (depth > 0))] = np.nan
    return depth


def depth_region(box: np.ndarray, image_size: tuple[int, int]) -> tuple[int, int, int, int]:
    """Pixel index ranges [c0, c1) x [r0, r1) of a box's central region (see the module docstring); never empty."""
    width, height = image_size
    x1, y1 = max(box[0], -0.5), max(box[1], -0.5)
    x2, y2 = min(box[2], width - 0.5), min(box[3], height - 0.5)
    cx, cy = (x1 + x2) / 2.0, (y1 + y2) / 2.0
    hx, hy = (x2 - x1) * DEPTH_REGION_FRACTION / 2.0, (y2 - y1) * DEPTH_REGION_FRACTION / 2.0
    c0, c1 = math.ceil(cx - hx), math.floor(cx + hx) + 1
    r0, r1 = math.ceil(cy - hy), math.floor(cy + hy) + 1
    if c1 <= c0:  # thinner than one pixel centre: the column nearest the centre
        c0 = min(max(round(cx), 0), width - 1)
        c1 = c0 + 1
    if r1 <= r0:
        r0 = min(max(round(cy), 0), height - 1)
        r1 = r0 + 1
    return max(c0, 0), min(c1, width), max(r0, 0), min(r1, height)


def depths_from_map(
    depth_map: np.ndarray, boxes: np.ndarray, source: str = "depth map", indices: Sequence[int] | None = None
) -> np.ndarray:
    """Per-box depth (N,) metres: the median of the valid depths in each box's central region.

    ``depth_map`` (H, W) metres with NaN for no depth (as :func:`load_depth_map` gives); ``boxes`` (N, 4) checked
    xyxy pixels; ``indices`` the boxes' numbers used in messages (default 0..N-1). A box whose region holds no
    valid depth raises InputError.
    """
    height, width = depth_map.shape
    out = np.empty(len(boxes), dtype=np.float64)
    for k, box in enumerate(boxes):
        i = k if indices is None else indices[k]
        c0, c1, r0, r1 = depth_region(box, (width, height))
        values = depth_map[r0:r1, c0:c1]
        values = values[np.isfinite(values)]
        if values.size == 0:
            raise InputError(
                f"{source}: box {i}: no valid depth (finite, > 0) in its central region "
                f"x {c0}..{c1 - 1}, y {r0}..{r1 - 1}"
            )
        out[k] = float(np.median(values))
    return out
