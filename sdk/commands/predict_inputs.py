"""`catfree3d predict`'s inputs, checked before the model loads: the options, the images of a batch, and per image
a :class:`Plan` (from headers and small files, nothing decoded) that :func:`prepare` turns into a :class:`Job`
(pixels decoded, every box's depth filled in). Frames and units as :mod:`catfree3d.inputs` documents."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from catfree3d.errors import InputError

if TYPE_CHECKING:
    import numpy as np

    from catfree3d.box_formats import PromptSource
    from catfree3d.inputs import BoxPrompts, ImageHeader
    from catfree3d.models_spec import DepthMapRule

#: Suffixes --viz may write.
VIZ_SUFFIXES = (".png", ".jpg", ".jpeg")
#: Depth map suffixes looked up per image (``<stem><suffix>``) when --depth-map is a folder.
DEPTH_MAP_SUFFIXES = (".png", ".npy")


def is_batch(images: list[str]) -> bool:
    """Many images: several arguments, a folder, or a glob pattern (one existing file is a single image)."""
    path = Path(images[0])
    return len(images) > 1 or path.is_dir() or (not path.exists() and any(c in images[0] for c in "*?["))


def check_options(
    depth: float | None,
    depth_map: Path | None,
    intrinsics: str | None,
    K_file: Path | None,
    fov: float | None,
    exif_orientation: str,
) -> tuple[np.ndarray, str, str] | None:
    """Check the options that need no image; returns (K, its source, the name its messages use) when
    --intrinsics or --K gives it."""
    from catfree3d.inputs import EXIF_MODES, check_depths, load_K, parse_intrinsics

    if depth is not None and depth_map is not None:
        raise InputError("give --depth or --depth-map, not both")
    if depth is not None:
        check_depths(depth, 1, "--depth")
    if exif_orientation not in EXIF_MODES:
        raise InputError(f"--exif-orientation: expected {' or '.join(EXIF_MODES)}, got {exif_orientation!r}")
    given = [name for name, v in (("--intrinsics", intrinsics), ("--K", K_file), ("--fov", fov)) if v is not None]
    if len(given) > 1:
        raise InputError(f"give only one of --intrinsics, --K, --fov (got {', '.join(given)})")
    if intrinsics is not None:
        return parse_intrinsics(intrinsics), "--intrinsics", "--intrinsics"
    if K_file is not None:
        return load_K(K_file), "--K", str(K_file)
    return None


def check_sampling_options(samples: int | None, steps: int | None, seed: int) -> tuple[int | None, int | None, int]:
    """--samples, --steps and --seed checked as given (messages name the options); None (not given) stays None
    until :func:`resolve_sampling` takes the bundle's default."""
    from catfree3d.inputs import check_sampling

    try:
        checked = check_sampling(1 if samples is None else samples, 1 if steps is None else steps, seed)
    except InputError as exc:
        raise InputError(f"--{exc}") from None
    return None if samples is None else checked[0], None if steps is None else checked[1], checked[2]


def batch_images(
    image: list[str], out: Path | None, viz: Path | None, depth_map: Path | None, jsonl: bool, resume: bool
) -> list[Path]:
    """The images of a batch, after checking the batch options."""
    from catfree3d.inputs import list_images

    images = list_images(image)
    stems = [p.stem for p in images]
    duplicates = sorted({s for s in stems if stems.count(s) > 1})
    if duplicates:
        raise InputError(f"several images share the stem '{duplicates[0]}' (outputs are named by stem)")
    if jsonl and out is not None and out.is_dir():
        raise InputError(f"--out: {out} is a folder; give the JSON-lines file name with --jsonl")
    if not jsonl and (out is None or out.suffix):
        raise InputError("--out: give an output folder for many images (one <stem>.json each), or use --jsonl")
    if viz is not None and viz.suffix:
        raise InputError("--viz: give a folder for many images (one <stem>.png each)")
    if depth_map is not None and not depth_map.is_dir():
        raise InputError("--depth-map: give a folder of <stem>.png / <stem>.npy maps for many images")
    if resume and jsonl:
        raise InputError("--resume: works with an --out folder of <stem>.json files, not with --jsonl")
    return images


def check_single_outputs(out: Path | None, viz: Path | None, resume: bool) -> None:
    if out is not None and out.is_dir():
        raise InputError(f"--out: {out} is a folder; give a file name for one image")
    if viz is not None and viz.suffix.lower() not in VIZ_SUFFIXES:
        raise InputError(f"--viz: {viz}: give a {' / '.join(VIZ_SUFFIXES)} file name for one image")
    if resume:
        raise InputError("--resume: only for many images with an --out folder")


def depth_map_of(folder: Path, image: Path, what: str = "depth map") -> Path:
    """The ``<stem>.png`` or ``<stem>.npy`` of ``image`` in ``folder`` (a folder of depth maps or of masks)."""
    for suffix in DEPTH_MAP_SUFFIXES:
        candidate = folder / f"{image.stem}{suffix}"
        if candidate.is_file():
            return candidate
    raise InputError(f"{folder}: no {what} for image '{image.name}' ({image.stem}.png or {image.stem}.npy)")


def resolve_K(
    size: tuple[int, int], file_K: np.ndarray | None, file_K_source: str, given: tuple[np.ndarray, str, str] | None,
    fov: float | None,
) -> tuple[np.ndarray, str, str]:
    """K (3, 3) for an image of ``size`` (W, H), where it came from (an explicit option, the boxes file, or the
    default) and the name its messages use; checked to be plausible for the image. ``given``: (K, source, name)
    from --intrinsics or --K."""
    from catfree3d.inputs import DEFAULT_FOV_DEG, check_K_for_image, default_intrinsics

    if given is not None:
        K, K_source, name = given
    elif fov is not None:
        K, K_source, name = default_intrinsics(size, fov), "--fov", "--fov"
    elif file_K is not None:
        K, K_source, name = file_K, "boxes file", f"{file_K_source}: K"
    else:
        K, K_source, name = default_intrinsics(size, DEFAULT_FOV_DEG), "assumed", "assumed K"
    return check_K_for_image(K, size, name), K_source, name


def resolve_depths(
    prompts_depths: np.ndarray,
    boxes: np.ndarray,
    source: str,
    depth: float | None,
    depth_map: Path | None,
    size: tuple[int, int],
    depth_kind: str,
    rule: DepthMapRule | None = None,
) -> tuple[np.ndarray, tuple[str, ...], np.ndarray | None]:
    """Per-box depth (N,) metres, what each measures and the depth map (H, W) m the depths of kind "surface"
    without a depth of their own were read from (None when none was). The box file's own depth and --depth are of
    kind ``depth_kind`` (--depth-kind); depths read from --depth-map are of the visible surface, by the depth-map
    ``rule``, the bundle's (required with ``depth_map``)."""
    import numpy as np

    from catfree3d.inputs import check_depths, depths_from_map, load_depth_map

    z = prompts_depths.copy()
    kinds = [depth_kind] * len(z)
    missing = np.flatnonzero(np.isnan(z))
    dmap = None
    if missing.size:
        if depth_map is not None:
            assert rule is not None, "a depth map needs the bundle's depth-map rule"
            dmap = load_depth_map(depth_map, size)
            z[missing] = depths_from_map(dmap, boxes[missing], str(depth_map), indices=missing.tolist(),
                                         rule=rule)
            for i in missing:
                kinds[i] = "surface"
        elif depth is not None:
            z[missing] = depth
        else:
            raise InputError(f'{source}: box {missing[0]}: no depth (give the box a "depth", or --depth / --depth-map)')
    return check_depths(z, len(boxes), source), tuple(kinds), dmap


def resolve_box_kinds(prompts: BoxPrompts, box_kind: str) -> tuple[str, ...]:
    """What each box is (catfree3d.detector.BOX_KINDS): ``box_kind`` (--box-kind) for every box, or with "auto"
    "projected" for the boxes the file gives as projected 3D boxes (:attr:`BoxPrompts.projected`), else "tight"."""
    n = len(prompts.boxes)
    if box_kind != "auto":
        return (box_kind,) * n
    projected = prompts.projected if prompts.projected is not None else [False] * n
    return tuple("projected" if p else "tight" for p in projected)


@dataclass(frozen=True)
class Plan:
    """One image's inputs checked from its header and files before any pixel is decoded: the image's size (W, H)
    as used, its boxes (N, 4) px, the depth map to read (None when every box has a depth) and K (3, 3)."""

    path: Path
    header: ImageHeader
    size: tuple[int, int]
    prompts: BoxPrompts
    boxes: np.ndarray
    depth_map: Path | None
    K: np.ndarray
    K_source: str
    depth_kind: str
    box_kind: str
    masks: Path | None = None  #: the boxes' masks file (catfree3d.masks), with ``depth_map`` only
    mask_erode_px: int = 0  #: pixels each mask is eroded by before the map is read over it (with ``masks``)


@dataclass(frozen=True)
class Job:
    """One image's validated inputs: RGB pixels, boxes (N, 4) px, depths (N,) m, K (3, 3) and its source."""

    path: Path
    rgb: np.ndarray
    boxes: np.ndarray
    depths: np.ndarray
    depth_kinds: tuple[str, ...]
    box_kinds: tuple[str, ...]
    labels: tuple[Any, ...]
    K: np.ndarray
    K_source: str
    scores: np.ndarray | None = None  #: (N,) the 2D detector's scores (NaN where none), None when the file has none
    #: (H, W) m: the --depth-map the boxes without a depth of their own (NaN in ``given``) were read from
    depth_map: np.ndarray | None = None
    given: np.ndarray | None = None  #: (N,) the boxes file's depths, NaN where read from the map (with ``depth_map``)
    masks: Path | None = None  #: the --masks file the map's reads take each box's pixels from (with ``depth_map``)
    mask_erode_px: int = 0  #: --mask-erode: pixels each mask is eroded by first (with ``masks``)

    def depth_arguments(self) -> dict[str, Any]:
        """Detector3D.predict's depth arguments: the depths, or with a depth map the given ones, the map (which
        fills the rest and gives the model each box's depth spread there) and the masks the map is read over."""
        if self.depth_map is None:
            return {"depth": self.depths}
        if self.masks is None:
            return {"depth": self.given, "depth_map": self.depth_map}
        return {"depth": self.given, "depth_map": self.depth_map, "masks": self.masks,
                "mask_erode_px": self.mask_erode_px}


def plan_image(
    image_path: Path,
    source: PromptSource,
    *,
    depth: float | None,
    depth_map: Path | None,
    given_K: tuple[np.ndarray, str, str] | None,
    fov: float | None,
    samples: int | None,
    exif_orientation: str,
    depth_kind: str,
    box_kind: str,
    masks: Path | None = None,
    mask_erode_px: int = 0,
) -> Plan:
    """Check everything one image needs from headers and small files (no decoding), before any model runs."""
    import numpy as np

    from catfree3d.inputs import check_boxes, check_depth_map_header, check_proposals, read_image_header
    from catfree3d.masks import check_masks_header

    header = read_image_header(image_path)
    size = header.size(exif_orientation)
    prompts = source.for_image(image_path, size)
    prompts.check_image_size(size)
    boxes = check_boxes(prompts.boxes, size, prompts.source)
    if samples is not None:  # a default number is checked by resolve_sampling
        check_proposals(len(boxes), samples, prompts.source)
    missing = np.flatnonzero(np.isnan(prompts.depths))
    if missing.size and depth_map is None and depth is None:
        raise InputError(f'{prompts.source}: box {missing[0]}: no depth (give the box a "depth", or --depth / '
                         "--depth-map)")
    if missing.size and depth_map is not None:
        check_depth_map_header(depth_map, size)
        if masks is not None:
            check_masks_header(masks, size, len(boxes))
    K, K_source, _ = resolve_K(size, prompts.K, prompts.source, given_K, fov)
    reads = missing.size and depth_map is not None
    return Plan(image_path, header, size, prompts, boxes, depth_map if reads else None, K, K_source,
                depth_kind, box_kind, masks if reads else None, mask_erode_px)


def prepare(plan: Plan, depth: float | None, exif_orientation: str, rule: DepthMapRule) -> Job:
    """Decode the image (and depth map) of a plan and fill in every box's depth (``rule``: the bundle's depth-map
    rule)."""
    from catfree3d.inputs import load_image

    rgb = load_image(plan.path, exif_orientation=exif_orientation)
    z, kinds, dmap = resolve_depths(plan.prompts.depths, plan.boxes, plan.prompts.source, depth, plan.depth_map,
                                    plan.size, plan.depth_kind, rule)
    return Job(plan.path, rgb, plan.boxes, z, kinds, resolve_box_kinds(plan.prompts, plan.box_kind),
               plan.prompts.labels, plan.K, plan.K_source, plan.prompts.scores, dmap, plan.prompts.depths,
               plan.masks, plan.mask_erode_px)


def resolve_sampling(bundle: Path | None, samples: int | None, steps: int | None,
                     images: Iterable[tuple[int, str]]) -> tuple[int, int]:
    """(samples, steps): each one not given (None) is the spec default of the bundle folder ``bundle`` (None: the
    shipped one), read only once every other input has been checked; with a default number of samples, boxes x
    samples is checked for each of ``images`` ((number of boxes, source) per image), as :func:`plan_image` does
    for a given one. Called before the model loads."""
    if samples is not None and steps is not None:
        return samples, steps
    from catfree3d.inputs import check_proposals, check_sampling
    from catfree3d.runtime.bundle import default_bundle_path, read_spec

    sampling = read_spec(default_bundle_path() if bundle is None else bundle).sampling
    try:
        checked = check_sampling(sampling.samples if samples is None else samples,
                                 sampling.steps if steps is None else steps)
    except InputError as exc:
        raise InputError(f"the bundle's default {exc} (give --samples / --steps)") from None
    if samples is None:
        for n_boxes, source in images:
            check_proposals(n_boxes, checked[0], source)
    return checked[0], checked[1]
