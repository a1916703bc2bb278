"""Omni3D-format annotation reader with validation and Omni3D's ignore rules (numpy only).

The format (Omni3D DATA.md, COCO-like): ``images`` (``id``, ``file_path``, ``width``, ``height``, ``K``),
``categories`` (``id``, ``name``; catfree3d adds ``group`` = ``"seen"`` | ``"novel"``) and ``annotations`` (one per
object: ``id``, ``image_id``, ``category_id``, ``bbox3D_cam`` (8, 3), ``center_cam`` (3,), ``dimensions``
[w, h, l], ``R_cam`` (3, 3), ``bbox2D_tight`` / ``bbox2D_proj`` / ``bbox2D_trunc`` xyxy pixels, ``valid3D``,
``behind_camera``, ``visibility``, ``truncation``, ``depth_error``, ...). Camera frame +x right, +y down, +z
forward, metres; corners in the vertex order of :mod:`catfree3d.runtime.geometry`.

Every problem found raises :class:`catfree3d.errors.InputError` with a one-line message naming the file, the
record (``image 12`` / ``annotation 7``) and the field.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from catfree3d.errors import InputError
from catfree3d.runtime.geometry import box_corners

#: Largest allowed |R R^T - I| entry and |det R - 1| for ``R_cam`` to count as a rotation.
ROTATION_TOL = 1e-3
#: Largest allowed distance (m) between ``bbox3D_cam`` and the corners rebuilt from centre / dimensions / R,
#: relative to the box's space diagonal (with a floor of 1 mm).
CORNER_TOL_REL = 1e-3
#: Omni3D marks an absent 2D box with -1 entries.
_ABSENT = -1.0

GROUPS = ("seen", "novel")


@dataclass(frozen=True)
class IgnoreRules:
    """Omni3D's rules for objects that are kept but ignored in training losses and evaluation.

    An object is ignored when it is not ``valid3D``, lies behind the camera, has a dimension <= 0, has a known
    visibility <= ``min_visibility``, a known truncation >= ``max_truncation``, a 2D height (of ``bbox2D_trunc``,
    else ``bbox2D_proj``, else ``bbox2D_tight``) below ``min_height_frac`` of the image height, a depth above
    ``max_depth`` metres, or (when ``categories`` is given) a category name outside that set. Unknown visibility
    or truncation (-1) never ignores an object. :meth:`test` gives Omni3D's evaluation-time variant.
    """

    min_visibility: float = 0.25
    max_truncation: float = 0.75
    min_height_frac: float = 0.05
    max_depth: float = math.inf
    categories: frozenset[str] | None = None

    @classmethod
    def test(cls, **overrides: object) -> "IgnoreRules":
        """Omni3D's test-time rules: truncation >= 0.33 is ignored (other fields as the defaults or ``overrides``)."""
        return cls(**{"max_truncation": 0.33, **overrides})  # type: ignore[arg-type]

    @classmethod
    def none(cls) -> "IgnoreRules":
        """Rules that ignore only objects without a usable 3D box (not valid3D, behind the camera, dims <= 0)."""
        return cls(min_visibility=-math.inf, max_truncation=math.inf, min_height_frac=-math.inf)

    def ignores(self, obj: "Object3D", image_height: int) -> bool:
        """Whether ``obj`` (in an image ``image_height`` pixels tall) is ignored under these rules."""
        if not obj.valid3D or obj.behind_camera or not np.all(obj.dimensions > 0):
            return True
        if obj.visibility >= 0 and obj.visibility <= self.min_visibility:
            return True
        if obj.truncation >= 0 and obj.truncation >= self.max_truncation:
            return True
        if obj.depth > self.max_depth:
            return True
        if self.categories is not None and obj.category not in self.categories:
            return True
        for box in (obj.bbox2D_trunc, obj.bbox2D_proj, obj.bbox2D_tight):
            if np.all(np.isfinite(box)):
                return bool(box[3] - box[1] < self.min_height_frac * image_height)
        return False


@dataclass(frozen=True)
class CategoryInfo:
    """A category: its name and split group (``"seen"``, ``"novel"`` or None where the file does not say)."""

    name: str
    group: str | None = None


@dataclass
class Object3D:
    """One annotated object. Boxes are xyxy pixels (NaN where absent); 3D fields are in the camera frame, metres.

    ``dimensions`` = [w, h, l] (l on local x, h on local y, w on local z), ``R_cam`` maps object to camera
    coordinates, ``bbox3D_cam`` (8, 3) the corners, ``depth`` = ``center_cam[2]``. ``visibility`` /
    ``truncation`` are fractions in [0, 1], -1 where unknown. ``ignore`` is set by :class:`IgnoreRules`.
    """

    id: int
    image_id: int
    category_id: int
    category: str
    group: str | None
    bbox2D_tight: np.ndarray
    bbox2D_proj: np.ndarray
    bbox2D_trunc: np.ndarray
    center_cam: np.ndarray
    dimensions: np.ndarray
    R_cam: np.ndarray
    bbox3D_cam: np.ndarray
    depth: float
    visibility: float
    truncation: float
    valid3D: bool
    behind_camera: bool
    symmetric: bool
    ignore: bool = False


@dataclass
class ImageRecord:
    """One image: absolute ``file_path``, size in pixels, intrinsics ``K`` (3, 3) float64, its objects, and the
    metric depth map where the file names one (``depth_path``; synthetic sets): a 16-bit PNG whose values times
    ``depth_scale`` are camera z in metres (0 = unknown). ``depth_scale`` is the image record's field, 0.001
    (millimetres) where it has none."""

    id: int
    file_path: Path
    width: int
    height: int
    K: np.ndarray
    objects: list[Object3D] = field(default_factory=list)
    depth_path: Path | None = None
    depth_scale: float = 0.001


@dataclass
class Omni3DDataset:
    """A loaded annotation file: its images (in file order), categories by id, and the JSON path."""

    images: list[ImageRecord]
    categories: dict[int, CategoryInfo]
    path: Path

    def objects(self) -> list[Object3D]:
        """All objects of all images, in file order."""
        return [obj for image in self.images for obj in image.objects]


def load_omni3d(
    path: str | Path,
    image_root: str | Path | None = None,
    rules: IgnoreRules = IgnoreRules(),
    check_images: bool = True,
) -> Omni3DDataset:
    """Read and validate an Omni3D-format JSON file.

    Relative ``file_path`` / ``depth_path`` entries resolve against ``image_root`` (default: the JSON file's
    folder). With ``check_images`` every image (and depth map) must exist. Objects are validated (rotation,
    corners vs centre / dimensions / R, finite numbers) unless ``valid3D`` is false; ``ignore`` is set by
    ``rules``. Raises :class:`InputError` naming the file, record and field of the first problem.
    """
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as f:
            raw = json.load(f)
    except FileNotFoundError:
        raise InputError(f"{path}: no such annotation file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a readable JSON file ({exc})") from None
    if not isinstance(raw, dict):
        raise InputError(f"{path}: top level must be an object with images / categories / annotations")
    for key in ("images", "categories", "annotations"):
        if not isinstance(raw.get(key), list):
            raise InputError(f"{path}: missing or non-list field '{key}'")
    root = Path(image_root) if image_root is not None else path.parent
    categories = _read_categories(path, raw["categories"])
    images: dict[int, ImageRecord] = {}
    for rec in raw["images"]:
        image = _read_image(path, rec, root, check_images)
        if image.id in images:
            raise InputError(f"{path}: image {image.id}: duplicate id")
        images[image.id] = image
    seen_ids: set[int] = set()
    for rec in raw["annotations"]:
        obj = _read_object(path, rec, categories, images)
        if obj.id in seen_ids:
            raise InputError(f"{path}: annotation {obj.id}: duplicate id")
        seen_ids.add(obj.id)
        image = images[obj.image_id]
        obj.ignore = rules.ignores(obj, image.height)
        image.objects.append(obj)
    return Omni3DDataset(images=list(images.values()), categories=categories, path=path)


def _where(path: Path, kind: str, rec: object) -> str:
    rid = rec.get("id", "?") if isinstance(rec, dict) else "?"
    return f"{path}: {kind} {rid}"


def _get(where: str, rec: dict, key: str) -> object:
    if key not in rec:
        raise InputError(f"{where}: missing field '{key}'")
    return rec[key]


def _array(where: str, key: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: field '{key}' is not numeric") from None
    if arr.shape != shape:
        raise InputError(f"{where}: field '{key}' has shape {arr.shape}, expected {shape}")
    return arr


def _int(where: str, key: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
        raise InputError(f"{where}: field '{key}' must be an integer, got {value!r}")
    return int(value)


def _read_categories(path: Path, recs: list) -> dict[int, CategoryInfo]:
    out: dict[int, CategoryInfo] = {}
    for rec in recs:
        if not isinstance(rec, dict):
            raise InputError(f"{path}: categories: every entry must be an object")
        where = _where(path, "category", rec)
        cid = _int(where, "id", _get(where, rec, "id"))
        name = _get(where, rec, "name")
        if not isinstance(name, str) or not name:
            raise InputError(f"{where}: field 'name' must be a non-empty string")
        group = rec.get("group")
        if group is not None and group not in GROUPS:
            raise InputError(f"{where}: field 'group' must be one of {GROUPS}, got {group!r}")
        if cid in out:
            raise InputError(f"{where}: duplicate id")
        out[cid] = CategoryInfo(name=name, group=group)
    return out


def _read_image(path: Path, rec: object, root: Path, check_images: bool) -> ImageRecord:
    if not isinstance(rec, dict):
        raise InputError(f"{path}: images: every entry must be an object")
    where = _where(path, "image", rec)
    iid = _int(where, "id", _get(where, rec, "id"))
    width = _int(where, "width", _get(where, rec, "width"))
    height = _int(where, "height", _get(where, rec, "height"))
    if width <= 0 or height <= 0:
        raise InputError(f"{where}: fields 'width' / 'height' must be positive, got {width} x {height}")
    K = _array(where, "K", _get(where, rec, "K"), (3, 3))
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or abs(np.linalg.det(K)) < 1e-9:
        raise InputError(f"{where}: field 'K' is singular or not a pinhole matrix (fx, fy must be > 0)")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or abs(K[1, 0]) > 1e-6:
        raise InputError(f"{where}: field 'K' must have last row [0, 0, 1] and K[1][0] = 0")
    file_path = _resolve(where, "file_path", _get(where, rec, "file_path"), root, check_images)
    depth_path = None
    if rec.get("depth_path") is not None:
        depth_path = _resolve(where, "depth_path", rec["depth_path"], root, check_images)
    scale = rec.get("depth_scale", 0.001)
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 0.0 < scale < math.inf:
        raise InputError(f"{where}: field 'depth_scale' must be a positive number (metres per unit), got {scale!r}")
    return ImageRecord(id=iid, file_path=file_path, width=width, height=height, K=K, depth_path=depth_path,
                       depth_scale=float(scale))


def _resolve(where: str, key: str, value: object, root: Path, check: bool) -> Path:
    if not isinstance(value, str) or not value:
        raise InputError(f"{where}: field '{key}' must be a non-empty path string")
    p = Path(value)
    p = p if p.is_absolute() else (root / p)
    if check and not p.is_file():
        raise InputError(f"{where}: field '{key}': file not found: {p}")
    return p.absolute()


def _box2d(where: str, rec: dict, key: str) -> np.ndarray:
    value = rec.get(key)
    if value is None:
        return np.full(4, np.nan)
    box = _array(where, key, value, (4,))
    if np.all(box == _ABSENT):
        return np.full(4, np.nan)
    if not np.all(np.isfinite(box)) or box[2] < box[0] or box[3] < box[1]:
        raise InputError(f"{where}: field '{key}' must be finite xyxy with x2 >= x1 and y2 >= y1, got {box.tolist()}")
    return box


def _fraction(where: str, rec: dict, key: str) -> float:
    value = rec.get(key, -1.0)
    if value is None:
        return -1.0
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where}: field '{key}' must be a number, got {value!r}")
    value = float(value)
    if value != -1.0 and not 0.0 <= value <= 1.0:
        raise InputError(f"{where}: field '{key}' must lie in [0, 1] (or -1 for unknown), got {value}")
    return value


def _flag(where: str, rec: dict, key: str, default: bool) -> bool:
    value = rec.get(key, default)
    if not isinstance(value, bool):
        raise InputError(f"{where}: field '{key}' must be true or false, got {value!r}")
    return value


def _read_object(
    path: Path, rec: object, categories: dict[int, CategoryInfo], images: dict[int, ImageRecord]
) -> Object3D:
    if not isinstance(rec, dict):
        raise InputError(f"{path}: annotations: every entry must be an object")
    where = _where(path, "annotation", rec)
    aid = _int(where, "id", _get(where, rec, "id"))
    image_id = _int(where, "image_id", _get(where, rec, "image_id"))
    if image_id not in images:
        raise InputError(f"{where}: field 'image_id' = {image_id} names no image")
    category_id = _int(where, "category_id", _get(where, rec, "category_id"))
    if category_id not in categories:
        raise InputError(f"{where}: field 'category_id' = {category_id} names no category")
    cat = categories[category_id]
    valid3D = _flag(where, rec, "valid3D", True)
    center = _array(where, "center_cam", _get(where, rec, "center_cam"), (3,))
    dims = _array(where, "dimensions", _get(where, rec, "dimensions"), (3,))
    R = _array(where, "R_cam", _get(where, rec, "R_cam"), (3, 3))
    corners = _array(where, "bbox3D_cam", _get(where, rec, "bbox3D_cam"), (8, 3))
    if valid3D:
        _check_box(where, center, dims, R, corners)
    depth = float(rec.get("depth", center[2]))
    return Object3D(
        id=aid,
        image_id=image_id,
        category_id=category_id,
        category=cat.name,
        group=cat.group,
        bbox2D_tight=_box2d(where, rec, "bbox2D_tight"),
        bbox2D_proj=_box2d(where, rec, "bbox2D_proj"),
        bbox2D_trunc=_box2d(where, rec, "bbox2D_trunc"),
        center_cam=center,
        dimensions=dims,
        R_cam=R,
        bbox3D_cam=corners,
        depth=depth,
        visibility=_fraction(where, rec, "visibility"),
        truncation=_fraction(where, rec, "truncation"),
        valid3D=valid3D,
        behind_camera=_flag(where, rec, "behind_camera", False),
        symmetric=_flag(where, rec, "symmetric", False),
    )


def _check_box(where: str, center: np.ndarray, dims: np.ndarray, R: np.ndarray, corners: np.ndarray) -> None:
    for key, arr in (("center_cam", center), ("dimensions", dims), ("R_cam", R), ("bbox3D_cam", corners)):
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{where}: field '{key}' has non-finite values")
    if np.any(dims <= 0):
        raise InputError(f"{where}: field 'dimensions' must be positive, got {dims.tolist()}")
    ortho = np.abs(R @ R.T - np.eye(3)).max()
    det = np.linalg.det(R)
    if ortho > ROTATION_TOL or abs(det - 1.0) > ROTATION_TOL:
        raise InputError(f"{where}: field 'R_cam' is not a rotation (|R R^T - I| = {ortho:.3g}, det = {det:.4g})")
    err = np.linalg.norm(box_corners(center, dims, R) - corners, axis=-1).max()
    tol = max(1e-3, CORNER_TOL_REL * float(np.linalg.norm(dims)))
    if err > tol:
        raise InputError(
            f"{where}: field 'bbox3D_cam' is inconsistent with center_cam / dimensions / R_cam (off by {err:.3g} m)"
        )
