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
- an Omni3D-style file (``images`` + ``annotations``): the image's annotations in file order, each giving its
  2D box by the GT rule training and evaluation share (:mod:`catfree3d.gt_prompts`: ``bbox2D_tight``, else
  ``bbox2D_proj`` clipped to the image entry's ``width`` x ``height``, else the same computed from ``bbox3D_cam``
  and the image's ``K``; a box of all -1 is absent), ``depth`` (else ``center_cam[2]``) and ``category_name`` as
  the label; the image entry's ``K`` is used when no intrinsics are given;
- for many images: a JSON object mapping image file names (or stems) to one of the lists above, an Omni3D file
  covering them all (images matched by file name), or a folder with one such JSON per image (``<stem>.json``).

Depth maps (``load_depth_map``): a 16-bit PNG in millimetres (0 = no depth) or a ``.npy`` array in metres, of
the image's size. The depth of a box (``depths_from_map``) is **a percentile of the valid depths (finite, > 0)
over the pixels whose centres lie in a central region of the box after clipping it to the image** (over the whole
box where that region holds no valid depth, as a sparse LiDAR map leaves small boxes): the bundle's
depth-map rule (:class:`catfree3d.models_spec.DepthMapRule`; its spec's ``prompt.depth_map_percentile`` and
``prompt.depth_map_region``), the rule its surface prompts were trained with (the median of the central 50% x 50%
for a bundle without the fields). It is the depth of the visible surface, so it sits in front of the object's
centre. ``map_depths`` gives it with the spread of the whole box's depths around it (the
prompt's ``dq`` fields), which tells the model whether it is one surface, a thin object before a far background,
or an occluder.

Limits (the README's input table lists them): every one is checked before the allocation it bounds, so a small
hostile file cannot make the process allocate gigabytes: file bytes (``MAX_JSON_BYTES``, ``MAX_IMAGE_BYTES``,
``MAX_DEPTH_MAP_BYTES``; only regular files are read), JSON nesting (``MAX_JSON_DEPTH``), image pixels from the
header before decoding (``MAX_IMAGE_PIXELS``), ``.npy`` shapes and depth-map sizes from their headers, boxes per
image (``MAX_BOXES``) and how far they reach past it (``BOX_REACH``), proposals and DDIM steps (``MAX_SAMPLES``,
``MAX_STEPS``) and boxes x proposals (``MAX_PROPOSALS``).
Plausibility: depths lie in ``DEPTH_RANGE_M``, focal lengths in ``FOCAL_RANGE`` times the
image's long side, the principal point within ``PRINCIPAL_RANGE`` times the image's width / height; JSON booleans,
strings and complex numbers are never read as numbers.

EXIF orientation: images are used in their **stored pixel frame** by default (``exif_orientation="ignore"``), the
frame a detector that reads the raw pixels reports its boxes in; ``"apply"`` turns them upright first, as photo
viewers display them (then boxes and K must be in the upright frame).

Intrinsics: ``fx,fy,cx,cy`` text, a JSON file (3x3 list, ``{"K": 3x3}`` or ``{"fx":, "fy":, "cx":, "cy":}``), a
field of view, or none at all: then :func:`default_intrinsics` (horizontal field of view ``DEFAULT_FOV_DEG``,
square pixels, principal point at the image centre).
"""

from __future__ import annotations

import json
import math
import os
import stat
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from catfree3d.errors import InputError
from catfree3d.gt_prompts import prompt_box_2d
from catfree3d.models_spec import DepthMapRule
from catfree3d.runtime.prompts import SPREAD_WIDTH, box_depth_context

#: Horizontal field of view (degrees) assumed when no intrinsics are given (a common phone / webcam lens).
DEFAULT_FOV_DEG = 60.0
#: Image file suffixes picked up when predicting on a folder or glob of images.
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")

#: Largest accepted files, bytes: JSON (boxes, K), images, depth maps.
MAX_JSON_BYTES = 64 << 20
MAX_IMAGE_BYTES = 128 << 20
MAX_DEPTH_MAP_BYTES = 512 << 20
#: Deepest accepted JSON nesting (an Omni3D file needs 5 levels; labels may nest further).
MAX_JSON_DEPTH = 32
#: Largest accepted image, pixels (W x H), read from the file's header before decoding.
MAX_IMAGE_PIXELS = 50_000_000
#: Most boxes per image, proposals per box, DDIM steps, and boxes x proposals per image (about 1 GB at the limit).
MAX_BOXES = 1000
MAX_SAMPLES = 256
MAX_STEPS = 50
MAX_PROPOSALS = 20_000
#: How far a box may reach past the image, in image widths (x) and heights (y): a projected 3D box of a near object
#: can be several images wide, while a box thousands of images wide carries nothing a network can read and
#: overflows float32 in the backbone input's pixels.
BOX_REACH = 100
#: Accepted depths, metres (open interval).
DEPTH_RANGE_M = (1e-3, 1e4)
#: Accepted focal lengths fx, fy as multiples of the image's long side (about 179 deg down to 0.6 deg of view).
FOCAL_RANGE = (0.01, 100.0)
#: Accepted principal point: cx within these multiples of the width, cy of the height.
PRINCIPAL_RANGE = (-1.0, 2.0)
#: EXIF orientation modes: use the stored pixels, or turn them upright as viewers display them.
EXIF_MODES = ("ignore", "apply")

PathLike = str | os.PathLike[str]


@dataclass(frozen=True)
class BoxPrompts:
    """The 2D prompts of one image as read from a box file.

    boxes (N, 4) float64 xyxy pixels (not yet checked against the image); depths (N,) float64 metres, NaN where the
    file gives none; labels: N JSON values (None where absent); K (3, 3) float64 and image_size (W, H) from an
    Omni3D image entry, or None; source: the name used in messages (file, plus the image key for mappings);
    scores (N,) float64: a 2D detector's scores (NaN where absent), None when the file gives none; projected (N,)
    bool: the boxes that are projected 3D boxes (an Omni3D annotation without ``bbox2D_tight``, by the GT rule),
    None when the file's boxes are all its own 2D boxes.
    """

    boxes: np.ndarray
    depths: np.ndarray
    labels: tuple[Any, ...]
    K: np.ndarray | None
    source: str
    image_size: tuple[int, int] | None = None
    scores: np.ndarray | None = None
    projected: np.ndarray | None = None

    def check_image_size(self, image_size: tuple[int, int]) -> None:
        """InputError when the box file records another size (W, H) for this image than it has."""
        if self.image_size is not None and tuple(self.image_size) != tuple(image_size):
            w, h = self.image_size
            raise InputError(
                f"{self.source}: width x height {w}x{h} differs from the image's {image_size[0]}x{image_size[1]}"
            )


# ----------------------------------------------------------------------------------------------------- images


def _size_text(n: int) -> str:
    return f"{n / (1 << 20):.0f} MiB" if n >= 1 << 20 else f"{n} bytes"


def check_regular_file(path: PathLike, limit: int, what: str) -> int:
    """The size in bytes of the regular file ``path``, or InputError: missing, a folder, not a regular file (a
    device like /dev/zero, a pipe), or larger than ``limit`` bytes. ``what`` names the kind in messages."""
    p = Path(path)
    try:
        info = p.stat()
    except FileNotFoundError:
        raise InputError(f"{p}: no such {what} file") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    if stat.S_ISDIR(info.st_mode):
        raise InputError(f"{p}: is a folder, not {'an' if what[0] in 'aeiou' else 'a'} {what} file")
    if not stat.S_ISREG(info.st_mode):
        raise InputError(f"{p}: not a regular file (a device, pipe or socket), cannot be read as {what}")
    if info.st_size > limit:
        raise InputError(f"{p}: {_size_text(info.st_size)}, more than the {_size_text(limit)} limit for {what} files")
    return info.st_size


def read_file_bytes(path: PathLike, limit: int, what: str) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes (see :func:`check_regular_file`)."""
    p = Path(path)
    check_regular_file(p, limit, what)
    try:
        with p.open("rb") as handle:
            data = handle.read(limit + 1)
    except OSError as exc:
        raise InputError(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    if len(data) > limit:
        raise InputError(f"{p}: more than the {_size_text(limit)} limit for {what} files")
    return data


def check_pixels(width: int, height: int, source: str) -> None:
    """InputError when a ``width`` x ``height`` image exceeds ``MAX_IMAGE_PIXELS`` (or is empty)."""
    if width < 1 or height < 1:
        raise InputError(f"{source}: the image is {width}x{height} pixels (empty)")
    if width * height > MAX_IMAGE_PIXELS:
        raise InputError(f"{source}: {width}x{height} = {width * height:,} pixels, more than the "
                         f"{MAX_IMAGE_PIXELS:,}-pixel limit")


@dataclass(frozen=True)
class ImageHeader:
    """What an image file's header says: its stored size (W, H) pixels and its EXIF orientation (1 = none, 1..8)."""

    path: Path
    stored_size: tuple[int, int]
    orientation: int

    def size(self, exif_orientation: str = "ignore") -> tuple[int, int]:
        """(W, H) of the pixels as used: stored, or upright (W and H swapped for orientations 5..8) with "apply"."""
        w, h = self.stored_size
        return (h, w) if exif_orientation == "apply" and self.orientation >= 5 else (w, h)


def _check_exif_mode(mode: str) -> str:
    if mode not in EXIF_MODES:
        raise InputError(f"exif_orientation: expected one of {', '.join(EXIF_MODES)}, got {mode!r}")
    return mode


def pil_header(path: Path, what: str) -> tuple[tuple[int, int], int]:
    """(stored (W, H), EXIF orientation) from the file's header via Pillow, reading no pixel data."""
    from PIL import Image

    try:
        handle = path.open("rb")
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    with handle, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Pillow's DecompressionBombWarning: MAX_IMAGE_PIXELS is checked below
        try:
            with Image.open(handle) as im:
                size = (int(im.size[0]), int(im.size[1]))
                orientation = _exif_orientation(im)
        except Image.DecompressionBombError:
            raise InputError(f"{path}: more than the {MAX_IMAGE_PIXELS:,}-pixel limit (from its header)") from None
        except Exception:  # noqa: BLE001 - Pillow raises many types on hostile headers; all mean "unreadable"
            raise InputError(f"{path}: not a decodable {what} (corrupt or unsupported format)") from None
    check_pixels(*size, str(path))
    return size, orientation if isinstance(orientation, int) and 1 <= orientation <= 8 else 1


def _exif_orientation(im: Any) -> object:
    """The EXIF orientation tag of an opened Pillow image, from what its header holds: the EXIF block (JPEG, PNG,
    WebP) or the TIFF tags. (``Image.getexif`` would decode a PNG's pixels to look after them.)"""
    from PIL import Image

    raw = im.info.get("exif")
    if isinstance(raw, bytes):
        exif = Image.Exif()
        exif.load(raw)
        return exif.get(0x0112, 1)
    tags = getattr(im, "tag_v2", None)
    return tags.get(0x0112, 1) if tags is not None else 1


def read_image_header(image: PathLike) -> ImageHeader:
    """The header of an image file (size and EXIF orientation), checked against the file and pixel limits."""
    path = Path(image)
    check_regular_file(path, MAX_IMAGE_BYTES, "image")
    size, orientation = pil_header(path, "image")
    return ImageHeader(path, size, orientation)


def orient(rgb: np.ndarray, orientation: int) -> np.ndarray:
    """Stored pixels (H, W, C) turned upright for EXIF orientation 1..8 (as viewers show them; a view, no copy)."""
    turns = {
        1: lambda a: a,
        2: lambda a: a[:, ::-1],
        3: lambda a: a[::-1, ::-1],
        4: lambda a: a[::-1],
        5: lambda a: a.transpose(1, 0, 2),
        6: lambda a: np.rot90(a, -1),
        7: lambda a: np.rot90(a, 2).transpose(1, 0, 2),
        8: lambda a: np.rot90(a, 1),
    }
    return turns[orientation](rgb)


def load_image(
    image: PathLike | np.ndarray, source: str = "image", exif_orientation: str = "ignore"
) -> np.ndarray:
    """The (H, W, 3) uint8 RGB image at a path, or the given array checked to be one.

    Files: the header is checked first (``MAX_IMAGE_BYTES``, ``MAX_IMAGE_PIXELS``), then the pixels are decoded
    in their stored frame, turned upright only with ``exif_orientation="apply"`` (see the module docstring).
    """
    _check_exif_mode(exif_orientation)
    if isinstance(image, np.ndarray):
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or 0 in image.shape:
            raise InputError(f"{source}: expected an (H, W, 3) uint8 RGB array, got {image.dtype} {image.shape}")
        check_pixels(image.shape[1], image.shape[0], source)
        return image
    if not isinstance(image, (str, os.PathLike)):
        raise TypeError(f"{source}: expected a file path (str or os.PathLike) or an (H, W, 3) uint8 numpy array, "
                        f"got {type(image).__name__}")
    import cv2

    header = read_image_header(image)
    data = read_file_bytes(header.path, MAX_IMAGE_BYTES, "image")
    flags = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags) if data else None
    if bgr is None:
        raise InputError(f"{header.path}: not a decodable image (corrupt or unsupported format)")
    if (bgr.shape[1], bgr.shape[0]) != header.stored_size:
        raise InputError(f"{header.path}: decodes to {bgr.shape[1]}x{bgr.shape[0]} pixels, its header says "
                         f"{header.stored_size[0]}x{header.stored_size[1]}")
    rgb = bgr[:, :, ::-1]
    if exif_orientation == "apply":
        rgb = orient(rgb, header.orientation)
    return np.ascontiguousarray(rgb)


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


def real_number(value: object, where: str) -> float:
    """A Python or numpy real number as a float; InputError for booleans, strings, complex numbers, None and
    integers too large for a float."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        plain = isinstance(value, (str, bool, type(None), np.bool_))
        shown = json.dumps(value if not isinstance(value, np.bool_) else bool(value))[:40] if plain else \
            type(value).__name__
        raise InputError(f"{where}: expected a number, got {shown}")
    try:
        return float(value)
    except OverflowError:
        raise InputError(f"{where}: the number {str(value)[:20]}... is too large") from None


def real_array(value: object, where: str, max_ndim: int) -> np.ndarray:
    """Numbers nested at most ``max_ndim`` deep (lists, tuples, numpy arrays) as a float64 array; InputError for any
    boolean, string, complex, object or ragged entry (numpy would silently convert most of them)."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf":
            raise InputError(f"{where}: expected real numbers, got an array of dtype {value.dtype}")
        if value.ndim > max_ndim:
            raise InputError(f"{where}: expected at most {max_ndim} dimensions, got shape {value.shape}")
        return value.astype(np.float64)
    if isinstance(value, (list, tuple)):
        if max_ndim == 0:
            raise InputError(f"{where}: expected a number, got a list")
        items = [real_array(v, where, max_ndim - 1) for v in value]
        if len({item.shape for item in items}) > 1:
            raise InputError(f"{where}: rows of different lengths")
        return np.array(items, dtype=np.float64) if items else np.zeros(0)
    return np.float64(real_number(value, where))


def check_count(n: int, source: str) -> None:
    """InputError when an image has more than ``MAX_BOXES`` boxes."""
    if n > MAX_BOXES:
        raise InputError(f"{source}: {n} boxes, more than the limit of {MAX_BOXES} per image")


def check_sampling(samples: object, steps: object, seed: object = 0) -> tuple[int, int, int]:
    """(samples, steps, seed) as ints: 1 <= samples <= MAX_SAMPLES, 1 <= steps <= MAX_STEPS, seed >= 0."""
    out = []
    for name, value, top in (("samples", samples, MAX_SAMPLES), ("steps", steps, MAX_STEPS), ("seed", seed, None)):
        low = 0 if name == "seed" else 1
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise InputError(f"{name}: must be an integer, got {value!r}")
        if value < low or (top is not None and value > top):
            allowed = f">= {low}" if top is None else f"in {low}..{top}"
            raise InputError(f"{name}: must be {allowed}, got {value}")
        out.append(int(value))
    return out[0], out[1], out[2]


def check_proposals(n_boxes: int, samples: int, source: str) -> None:
    """InputError when boxes x proposals of one image exceed ``MAX_PROPOSALS`` (the sampler's memory)."""
    if n_boxes * samples > MAX_PROPOSALS:
        raise InputError(f"{source}: {n_boxes} boxes x {samples} samples = {n_boxes * samples} proposals, more than "
                         f"the limit of {MAX_PROPOSALS} per image (use fewer --samples or split the boxes)")


def box_array(boxes: object, source: str, layout: str = "") -> np.ndarray:
    """``boxes`` as an (N, 4) float64 array (at most ``MAX_BOXES`` rows of real numbers; an empty list gives
    (0, 4)); InputError naming ``source`` and the expected ``layout`` otherwise."""
    if isinstance(boxes, (np.ndarray, list, tuple)):
        check_count(len(boxes), source)
    arr = real_array(boxes, source, max_ndim=2)
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 4)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise InputError(f"{source}: boxes must be shaped (N, 4){' ' + layout if layout else ''}, got {arr.shape}")
    return arr


def check_boxes(boxes: object, image_size: tuple[int, int], source: str = "boxes") -> np.ndarray:
    """Validate 2D boxes against an image of ``image_size`` = (W, H) pixels; returns (N, 4) float64 xyxy.

    At most ``MAX_BOXES`` boxes; each must have 4 finite real numbers, x2 > x1, y2 > y1, overlap the image
    [-0.5, W-0.5] x [-0.5, H-0.5] and reach at most ``BOX_REACH`` image widths / heights past it.
    """
    arr = box_array(boxes, source, "as [x1, y1, x2, y2]")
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
        if min(x1 / width, y1 / height) < -BOX_REACH or max(x2 / width, y2 / height) > BOX_REACH + 1:
            raise InputError(f"{source}: box {i}: {arr[i].tolist()} reaches more than {BOX_REACH} image widths or "
                             f"heights past the {width}x{height} image")
    return arr


def depth_problem(z: float) -> str | None:
    """Why ``z`` metres is not an accepted depth (not finite, or outside ``DEPTH_RANGE_M``), or None."""
    low, high = DEPTH_RANGE_M
    if math.isfinite(z) and low < z < high:
        return None
    return f"depth must be finite and in ({low:g}, {high:g}) metres, got {z}"


def check_depths(depth: object, n: int, source: str = "depth") -> np.ndarray:
    """Validate depths (metres, camera z of each object's centre): a scalar or (N,) -> (N,) float64, each in
    ``DEPTH_RANGE_M``."""
    arr = real_array(depth, source, max_ndim=1)
    if arr.ndim == 0:
        problem = depth_problem(float(arr))
        if problem:
            raise InputError(f"{source}: {problem}")
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise InputError(f"{source}: expected one depth per box ({n}), got shape {arr.shape}")
    for i, z in enumerate(arr):
        problem = depth_problem(float(z))
        if problem:
            raise InputError(f"{source}: box {i}: {problem}")
    return arr


# -------------------------------------------------------------------------------------------------- intrinsics


def check_K(K: object, source: str = "K") -> np.ndarray:
    """Validate a pinhole matrix: (3, 3) finite real numbers, last row (0, 0, 1), fx > 0, fy > 0 (so invertible)."""
    arr = real_array(K, source, max_ndim=2)
    if arr.shape != (3, 3):
        raise InputError(f"{source}: intrinsics must be 3x3, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{source}: intrinsics have non-finite entries")
    if not np.array_equal(arr[2], [0.0, 0.0, 1.0]):
        raise InputError(f"{source}: the intrinsics' last row must be [0, 0, 1], got {arr[2].tolist()}")
    (a, b, _), (c, d, _), _ = arr.tolist()  # last row (0, 0, 1): det = ad - bc, in Python floats (no overflow warning)
    det = a * d - b * c
    if abs(det) < 1e-9:
        raise InputError(f"{source}: singular intrinsics matrix (det {det:g}; fx={arr[0, 0]:g}, fy={arr[1, 1]:g})")
    if arr[0, 0] <= 0 or arr[1, 1] <= 0:
        raise InputError(f"{source}: focal lengths must be > 0, got fx={arr[0, 0]:g}, fy={arr[1, 1]:g}")
    return arr


def check_K_for_image(K: np.ndarray, image_size: tuple[int, int], source: str = "K") -> np.ndarray:
    """A checked K (:func:`check_K`) that is plausible for an image of ``image_size`` = (W, H) pixels: fx and fy
    within ``FOCAL_RANGE`` x max(W, H), |skew| <= fx, cx and cy within ``PRINCIPAL_RANGE`` x W and x H."""
    width, height = image_size
    long_side = max(width, height)
    low, high = FOCAL_RANGE
    for name, f in (("fx", K[0, 0]), ("fy", K[1, 1])):
        if not low * long_side <= f <= high * long_side:
            raise InputError(f"{source}: {name}={f:g} px is implausible for a {width}x{height} image (accepted "
                             f"{low:g}..{high:g} x the long side: {low * long_side:g}..{high * long_side:g} px)")
    if abs(K[0, 1]) > K[0, 0]:
        raise InputError(f"{source}: skew K[0][1]={K[0, 1]:g} exceeds fx={K[0, 0]:g}")
    low, high = PRINCIPAL_RANGE
    for name, c, side in (("cx", K[0, 2], width), ("cy", K[1, 2], height)):
        if not low * side <= c <= high * side:
            raise InputError(f"{source}: {name}={c:g} px is implausible for a {width}x{height} image (accepted "
                             f"{low * side:g}..{high * side:g} px)")
    return K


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
            data = intrinsics_matrix(*(real_number(data[k], f"{source}: {k}") for k in ("fx", "fy", "cx", "cy")))
        else:
            raise InputError(f'{source}: expected a 3x3 list, {{"K": ...}} or {{"fx", "fy", "cx", "cy"}}')
    return check_K(data, source)


# -------------------------------------------------------------------------------------------------- box files


def json_depth(data: Any) -> int:
    """Nesting depth of parsed JSON (a scalar is 0, ``[1]`` is 1), without recursion."""
    deepest, stack = 0, [(data, 0)]
    while stack:
        value, depth = stack.pop()
        deepest = max(deepest, depth)
        if isinstance(value, dict):
            stack.extend((v, depth + 1) for v in value.values())
        elif isinstance(value, list):
            stack.extend((v, depth + 1) for v in value)
    return deepest


def parse_json_text(data: bytes, source: str) -> Any:
    """Parsed JSON of UTF-8 bytes, at most ``MAX_JSON_DEPTH`` levels deep (InputError otherwise, one line)."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{source}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    too_deep = f"{source}: JSON nested deeper than the limit of {MAX_JSON_DEPTH} levels"
    try:
        parsed = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{source}: malformed JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise InputError(too_deep) from None
    except ValueError as exc:  # e.g. an integer of more than sys.get_int_max_str_digits() digits
        raise InputError(f"{source}: malformed JSON: {str(exc).splitlines()[0]}") from None
    if json_depth(parsed) > MAX_JSON_DEPTH:
        raise InputError(too_deep)
    return parsed


def read_json(path: PathLike) -> Any:
    """The parsed content of a JSON file (InputError if missing, not a regular file, over ``MAX_JSON_BYTES``,
    unreadable, malformed or nested deeper than ``MAX_JSON_DEPTH``)."""
    p = Path(path)
    return parse_json_text(read_file_bytes(p, MAX_JSON_BYTES, "JSON"), str(p))


def _box_of(item: object, where: str) -> list[float]:
    if not isinstance(item, (list, tuple)) or len(item) != 4:
        raise InputError(f"{where}: expected [x1, y1, x2, y2], got {json.dumps(item)[:60]}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in item):
        raise InputError(f"{where}: box coordinates must be numbers, got {json.dumps(item)[:60]}")
    return [real_number(v, where) for v in item]


def _depth_of(value: object, where: str) -> float:
    if value is None:
        return math.nan
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise InputError(f"{where}: depth must be a number (metres), got {json.dumps(value)[:40]}")
    z = real_number(value, where)
    problem = depth_problem(z)
    if problem:
        raise InputError(f"{where}: {problem}")
    return z


def parse_box_list(data: object, source: str) -> BoxPrompts:
    """BoxPrompts from a list of [x1, y1, x2, y2] or of {"bbox": [...], "depth": z, "label": ...} objects."""
    if not isinstance(data, list):
        raise InputError(f"{source}: expected a list of boxes, got a JSON {type(data).__name__}")
    check_count(len(data), source)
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


def prompts_from_rows(rows: list[tuple[list[float], float, Any, float]], source: str, K: np.ndarray | None = None,
                      min_score: float | None = None) -> BoxPrompts:
    """BoxPrompts from (xyxy, depth or NaN, label, score or NaN) rows, dropping rows scored below ``min_score``."""
    check_count(len(rows), source)
    if min_score is not None:
        rows = [r for r in rows if not (r[3] < min_score)]  # NaN (no score) is kept
    scores = np.array([r[3] for r in rows], dtype=np.float64)
    return BoxPrompts(
        boxes=np.array([r[0] for r in rows], dtype=np.float64).reshape(-1, 4),
        depths=np.array([r[1] for r in rows], dtype=np.float64),
        labels=tuple(r[2] for r in rows),
        K=K,
        source=source,
        scores=scores if np.isfinite(scores).any() else None,
    )


def _score_of(value: object, where: str) -> float:
    """A 2D detector's score of one box (NaN when absent)."""
    if value is None:
        return math.nan
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise InputError(f"{where}: score must be a finite number, got {json.dumps(value)[:40]}")
    return float(value)


def _omni3d_xyxy(ann: dict, key: str, where: str) -> np.ndarray:
    """An annotation's 2D box ``key`` (4,) xyxy px; NaN where absent (missing, null or all -1)."""
    value = ann.get(key)
    if value is None or (isinstance(value, list) and all(v == -1 for v in value)):
        return np.full(4, np.nan)
    return np.array(_box_of(value, f"{where}: {key}"), dtype=np.float64)


def _omni3d_box(ann: dict, where: str, K: np.ndarray | None, size: tuple[int, int] | None
                ) -> tuple[list[float], bool]:
    """An annotation's 2D prompt box by the GT rule (:func:`catfree3d.gt_prompts.prompt_box_2d`), in an image of
    ``size`` (W, H) px (None: not recorded) with intrinsics K (3, 3) (None: not recorded), and whether it is the
    projection of its 3D box (no ``bbox2D_tight``)."""
    tight, proj = _omni3d_xyxy(ann, "bbox2D_tight", where), _omni3d_xyxy(ann, "bbox2D_proj", where)
    corners = ann.get("bbox3D_cam")
    if corners is not None:
        corners = real_array(corners, f"{where}: bbox3D_cam", max_ndim=2)
        if corners.shape != (8, 3) or not np.isfinite(corners).all():
            raise InputError(f"{where}: bbox3D_cam: expected 8 finite [x, y, z] corners, got shape {corners.shape}")
    box = prompt_box_2d(tight, proj, corners, K, size)
    if box is None:
        raise InputError(f"{where}: no 2D box: give bbox2D_tight, or bbox2D_proj with the image's width and height, "
                         "or bbox3D_cam with the image's width, height and K")
    return box[0].tolist(), box[1] != "tight"


def _omni3d_prompts(data: dict, source: str) -> dict[str, BoxPrompts]:
    """Per image ``file_path``: the prompts of an Omni3D-style file (annotations in file order)."""
    images, anns = data.get("images"), data.get("annotations")
    if not isinstance(images, list) or not isinstance(anns, list):
        raise InputError(f'{source}: an Omni3D file needs "images" and "annotations" lists')
    entries: list[tuple[dict, str, np.ndarray | None, tuple[int, int] | None]] = []
    for j, img in enumerate(images):
        if not isinstance(img, dict) or not isinstance(img.get("file_path"), str):
            raise InputError(f'{source}: image {j}: expected an object with a "file_path"')
        where = f"{source}: image {img.get('id', j)}"
        K = check_K(img["K"], f"{where}: K") if img.get("K") is not None else None
        size = (img.get("width"), img.get("height"))
        entries.append((img, where, K, size if all(isinstance(v, int) and not isinstance(v, bool) for v in size)
                        else None))
    frames = {img.get("id"): (K, size) for img, _, K, size in entries}
    names = {c.get("id"): c.get("name") for c in data.get("categories") or [] if isinstance(c, dict)}
    by_image: dict[object, list[tuple[tuple[list[float], bool], float, Any]]] = {}
    for j, ann in enumerate(anns):
        if not isinstance(ann, dict):
            raise InputError(f"{source}: annotation {j}: expected an object")
        where = f"{source}: annotation {ann.get('id', j)}"
        depth = ann.get("depth")
        if depth is None and isinstance(ann.get("center_cam"), list) and len(ann["center_cam"]) == 3:
            depth = ann["center_cam"][2]
        label = ann.get("category_name", names.get(ann.get("category_id")))
        K, size = frames.get(ann.get("image_id"), (None, None))
        by_image.setdefault(ann.get("image_id"), []).append((_omni3d_box(ann, where, K, size), _depth_of(depth, where),
                                                             label))
    out: dict[str, BoxPrompts] = {}
    for img, where, K, size in entries:
        items = by_image.get(img.get("id"), [])
        check_count(len(items), where)
        out[img["file_path"]] = BoxPrompts(
            boxes=np.array([b for (b, _), _, _ in items], dtype=np.float64).reshape(-1, 4),
            depths=np.array([z for _, z, _ in items], dtype=np.float64),
            labels=tuple(label for _, _, label in items),
            K=K,
            source=where,
            image_size=size,
            projected=np.array([proj for (_, proj), _, _ in items], dtype=bool),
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

    def file_for(self, image: PathLike) -> Path:
        """The JSON file that holds the boxes of the image at path ``image``."""
        return self.path / f"{Path(image).stem}.json" if self.path.is_dir() else self.path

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


def _check_depth_scale(scale: object) -> None:
    """InputError unless ``scale`` is None or a finite number > 0 (metres per depth-map unit)."""
    if scale is not None and not (isinstance(scale, (int, float)) and not isinstance(scale, bool)
                                  and math.isfinite(scale) and scale > 0):
        raise InputError(f"depth scale must be a finite number > 0 (metres per unit), got {scale!r}")


def npy_header(p: Path, what: str = "depth map", kinds: str = "iuf") -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) from a ``.npy`` file's header, checked against the file's length (nothing else is read);
    ``kinds``: the accepted numpy dtype kinds, ``what`` names the file in messages."""
    size = check_regular_file(p, MAX_DEPTH_MAP_BYTES, what)
    fmt = np.lib.format
    try:
        with p.open("rb") as handle:
            version = fmt.read_magic(handle)
            read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, _, dtype = read(handle)
            offset = handle.tell()
    except OSError as exc:
        raise InputError(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    except Exception as exc:  # noqa: BLE001 - numpy raises ValueError, SyntaxError, ... on hostile headers
        raise InputError(f"{p}: not a readable .npy array ({str(exc).splitlines()[0] if str(exc) else exc})") from None
    if dtype.kind not in kinds or dtype.hasobject:
        held = "numbers (metres)" if kinds == "iuf" else "bool or numbers"
        raise InputError(f"{p}: a {what} .npy must hold {held}, got dtype {dtype}")
    if offset + math.prod(shape) * dtype.itemsize != size:
        raise InputError(f"{p}: the file's length does not match its header's shape {shape} (truncated?)")
    return tuple(shape), dtype


def check_depth_map_header(path: PathLike, image_size: tuple[int, int]) -> None:
    """Check a depth map's file and header against the image size (W, H) without decoding it (see
    :func:`load_depth_map`): the suffix, the byte limit, the dtype of a ``.npy`` and the size."""

    def npy_size(p: Path, shape: tuple[int, ...]) -> tuple[int, int]:
        if len(shape) == 3 and shape[2] == 1:
            shape = shape[:2]
        if len(shape) != 2:
            raise InputError(f"{p}: a depth .npy must be an (H, W) array of metres, got shape {shape}")
        return shape[1], shape[0]

    check_sized_header(path, image_size, "depth map", "iuf", npy_size,
                       "depth maps must be .png (16-bit, mm) or .npy (metres)")


def check_sized_header(path: PathLike, image_size: tuple[int, int], what: str, kinds: str,
                       npy_size: Callable[[Path, tuple[int, ...]], tuple[int, int]], formats: str) -> None:
    """Check a per-pixel file of an image of ``image_size`` (W, H), a ``.png`` or a ``.npy``, from its header alone:
    the suffix (else ``formats`` says which), the byte limit, a ``.npy``'s dtype ``kinds`` and shape
    (``npy_size(path, shape)`` gives its (W, H) or raises) and the size; messages name ``what``."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".png":
        check_regular_file(p, MAX_DEPTH_MAP_BYTES, what)
        size, _ = pil_header(p, "PNG")
    elif suffix == ".npy":
        size = npy_size(p, npy_header(p, what, kinds=kinds)[0])
    elif not p.exists():
        raise InputError(f"{p}: no such {what} file")
    else:
        raise InputError(f"{p}: {formats}")
    width, height = image_size
    if tuple(size) != (width, height):
        raise InputError(f"{p}: {what} is {size[0]}x{size[1]}, the image is {width}x{height}")


def load_depth_map(path: PathLike, image_size: tuple[int, int], scale: float | None = None) -> np.ndarray:
    """A metric depth map (H, W) float64 in metres, NaN where there is no depth.

    ``.png``: 16-bit single channel, ``scale`` metres per unit (default 0.001: millimetres), 0 = no depth.
    ``.npy``: (H, W) numbers times ``scale`` (default 1: metres; non-finite or <= 0 = no depth). It must have
    the image's size ``image_size`` = (W, H), checked from the header first
    (:func:`check_depth_map_header`), so a wrong or hostile file is refused before any large allocation.
    """
    _check_depth_scale(scale)
    p = Path(path)
    check_depth_map_header(p, image_size)
    if p.suffix.lower() == ".png":
        import cv2

        data = read_file_bytes(p, MAX_DEPTH_MAP_BYTES, "depth map")
        raw = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise InputError(f"{p}: not a decodable PNG")
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise InputError(
                f"{p}: a depth PNG must be 16-bit single-channel (millimetres), got {raw.dtype} {raw.shape}"
            )
        depth = raw * (0.001 if scale is None else float(scale))
    else:
        try:
            raw = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise InputError(f"{p}: not a readable .npy array ({exc})") from None
        depth = raw.reshape(raw.shape[:2]).astype(np.float64) * (1.0 if scale is None else float(scale))
    width, height = image_size
    if depth.shape != (height, width):
        raise InputError(f"{p}: depth map is {depth.shape[1]}x{depth.shape[0]}, the image is {width}x{height}")
    depth[~(np.isfinite(depth) & (depth > 0))] = np.nan
    return depth


def map_in_metres(depth_map: PathLike | np.ndarray, image_size: tuple[int, int],
                  scale: float | None = None) -> np.ndarray:
    """A depth map given as a file (:func:`load_depth_map`) or an (H, W) numeric array times ``scale`` (default 1:
    metres) as (H, W) float64 metres with NaN where there is no depth (0 or non-finite)."""
    if not isinstance(depth_map, np.ndarray):
        return load_depth_map(depth_map, image_size, scale)
    width, height = image_size
    if depth_map.ndim == 3 and depth_map.shape[2] == 1:
        depth_map = depth_map[:, :, 0]
    if depth_map.ndim != 2 or not (np.issubdtype(depth_map.dtype, np.floating)
                                   or np.issubdtype(depth_map.dtype, np.integer)):
        raise InputError(f"depth_map: expected an (H, W) numeric array, got {depth_map.dtype} {depth_map.shape}")
    if depth_map.shape != (height, width):
        raise InputError(f"depth_map: is {depth_map.shape[1]}x{depth_map.shape[0]}, the image is {width}x{height}")
    _check_depth_scale(scale)
    depth = depth_map.astype(np.float64) * (1.0 if scale is None else float(scale))
    depth[~(np.isfinite(depth) & (depth > 0))] = np.nan
    return depth


def depth_region(box: np.ndarray, image_size: tuple[int, int], fraction: float) -> tuple[int, int, int, int]:
    """Pixel index ranges [c0, c1) x [r0, r1) of a box's central ``fraction`` x ``fraction`` (of each side; 1: the
    whole box), after clipping the box to the image; never empty."""
    width, height = image_size
    x1, y1 = max(box[0], -0.5), max(box[1], -0.5)
    x2, y2 = min(box[2], width - 0.5), min(box[3], height - 0.5)
    cx, cy = (x1 + x2) / 2.0, (y1 + y2) / 2.0
    hx, hy = (x2 - x1) * fraction / 2.0, (y2 - y1) * fraction / 2.0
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
    depth_map: np.ndarray, boxes: np.ndarray, source: str = "depth map", indices: Sequence[int] | None = None, *,
    rule: DepthMapRule,
) -> np.ndarray:
    """Per-box depth (N,) metres by the depth-map ``rule`` (the bundle's ``Spec.depth_map_rule``): its percentile
    of the valid depths in each box's central region, or in the whole box where that region holds none (a sparse
    map: a LiDAR's returns projected into the image miss small boxes' centres; a thin object's centre shows the sky).

    ``depth_map`` (H, W) metres with NaN for no depth (as :func:`load_depth_map` gives); ``boxes`` (N, 4) checked
    xyxy pixels; ``indices`` the boxes' numbers used in messages (default 0..N-1). A box that holds no valid depth
    at all raises InputError.
    """
    out = np.empty(len(boxes), dtype=np.float64)
    for k, box in enumerate(boxes):
        values = _valid_depths(depth_map, box, rule.region)
        if values.size == 0:
            values = _valid_depths(depth_map, box, 1.0)
        if values.size == 0:
            c0, c1, r0, r1 = depth_region(box, (depth_map.shape[1], depth_map.shape[0]), 1.0)
            raise InputError(
                f"{source}: box {k if indices is None else indices[k]}: no valid depth (finite, > 0) in its box "
                f"x {c0}..{c1 - 1}, y {r0}..{r1 - 1} (give that box its own depth)"
            )
        out[k] = float(np.percentile(values, rule.percentile))
    return out


def map_depths(
    depth_map: np.ndarray, boxes: np.ndarray, source: str = "depth map", indices: Sequence[int] | None = None, *,
    rule: DepthMapRule,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`depths_from_map`'s depths (N,) m and the spread of each whole box's depths around them (N,
    SPREAD_WIDTH): the prompt's ``dq`` and ``dn`` fields (:func:`catfree3d.runtime.prompts.box_depth_context`)."""
    out = depths_from_map(depth_map, boxes, source, indices, rule=rule)
    spread = np.empty((len(boxes), SPREAD_WIDTH), dtype=np.float64)
    for k, box in enumerate(boxes):
        spread[k] = box_depth_context(_region_patch(depth_map, box, 1.0), out[k])  # the whole box holds its centre
    return out, spread


def _region_patch(depth_map: np.ndarray, box: np.ndarray, fraction: float) -> np.ndarray:
    """The (h, w) view of ``depth_map`` (H, W) m over the region of ``box`` (:func:`depth_region`)."""
    c0, c1, r0, r1 = depth_region(box, (depth_map.shape[1], depth_map.shape[0]), fraction)
    return depth_map[r0:r1, c0:c1]


def _valid_depths(depth_map: np.ndarray, box: np.ndarray, fraction: float) -> np.ndarray:
    """The valid depths (M,) m of ``depth_map`` (H, W) in the region of ``box`` (:func:`depth_region`)."""
    values = _region_patch(depth_map, box, fraction)
    return values[np.isfinite(values)]
