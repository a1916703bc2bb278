"""`catfree3d predict`: 3D boxes for one image, or for many (files, folders, globs), as JSON.

Output (one JSON document per image): ``image`` (the path as given), ``image_size`` [W, H] pixels, ``K`` (3x3),
``K_source`` (``--K``, ``--intrinsics``, ``--fov``, ``boxes file`` or ``assumed``) and ``K_assumed``,
``samples`` / ``steps`` / ``seed``, ``checkpoint_sha256`` (the model's), ``variant`` (the bundle variant, null for
the default graphs), ``providers`` (the onnxruntime execution providers that actually ran), and ``boxes``: one
record per input box in input order (:meth:`catfree3d.detector.Box3D.to_dict`). Floats are rounded to a fixed
number of places, so the same inputs and seed give byte-identical output across runs and thread counts.
``--boxes-format`` reads the 2D boxes in the formats detectors write (:mod:`catfree3d.box_formats`); a video is
read frame by frame (:mod:`catfree3d.video`).

Every input is validated before the model loads: for many images, every image's header (size, pixel limit), boxes,
depths, depth-map header and intrinsics before the first image runs. Every output path is checked against every
input path (and the other outputs) and for writability first (:mod:`catfree3d.outputs`): an input is never
overwritten. Files are written atomically; an output folder is locked against a second process, and stale
temporary files of a killed run are removed. With many images the model is loaded once; an image that still fails
while decoding stops the run, the outputs of the images before it stay (each one complete; with ``--jsonl --out``
their lines are written), and ``--resume`` skips the images whose outputs exist and are complete.
"""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional

import typer

from catfree3d.atomic import remove_stale_temps
from catfree3d.errors import InputError

if TYPE_CHECKING:
    import numpy as np

    from catfree3d.box_formats import PromptSource
    from catfree3d.boxes import Boxes3D
    from catfree3d.detector import Detector3D
    from catfree3d.inputs import BoxPrompts, ImageHeader

#: Suffixes --viz may write.
VIZ_SUFFIXES = (".png", ".jpg", ".jpeg")
#: Depth map suffixes looked up per image (``<stem><suffix>``) when --depth-map is a folder.
DEPTH_MAP_SUFFIXES = (".png", ".npy")


def _is_batch(images: list[str]) -> bool:
    """Many images: several arguments, a folder, or a glob pattern (one existing file is a single image)."""
    path = Path(images[0])
    return len(images) > 1 or path.is_dir() or (not path.exists() and any(c in images[0] for c in "*?["))


def _resolve_K(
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


def _resolve_depths(
    prompts_depths: np.ndarray,
    boxes: np.ndarray,
    source: str,
    depth: float | None,
    depth_map: Path | None,
    size: tuple[int, int],
    depth_kind: str,
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Per-box depth (N,) metres and what each measures: the box file's own depth and --depth are of kind
    ``depth_kind`` (--depth-kind); depths read from --depth-map are of the visible surface."""
    import numpy as np

    from catfree3d.inputs import check_depths, depths_from_map, load_depth_map

    z = prompts_depths.copy()
    kinds = [depth_kind] * len(z)
    missing = np.flatnonzero(np.isnan(z))
    if missing.size:
        if depth_map is not None:
            dmap = load_depth_map(depth_map, size)
            z[missing] = depths_from_map(dmap, boxes[missing], str(depth_map), indices=missing.tolist())
            for i in missing:
                kinds[i] = "surface"
        elif depth is not None:
            z[missing] = depth
        else:
            raise InputError(f'{source}: box {missing[0]}: no depth (give the box a "depth", or --depth / --depth-map)')
    return check_depths(z, len(boxes), source), tuple(kinds)


@dataclass(frozen=True)
class _Plan:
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


@dataclass(frozen=True)
class _Job:
    """One image's validated inputs: RGB pixels, boxes (N, 4) px, depths (N,) m, K (3, 3) and its source."""

    path: Path
    rgb: np.ndarray
    boxes: np.ndarray
    depths: np.ndarray
    depth_kinds: tuple[str, ...]
    labels: tuple[Any, ...]
    K: np.ndarray
    K_source: str
    scores: np.ndarray | None = None  #: (N,) the 2D detector's scores (NaN where none), None when the file has none


def _plan(
    image_path: Path,
    source: PromptSource,
    *,
    depth: float | None,
    depth_map: Path | None,
    given_K: tuple[np.ndarray, str, str] | None,
    fov: float | None,
    samples: int,
    exif_orientation: str,
    depth_kind: str,
) -> _Plan:
    """Check everything one image needs from headers and small files (no decoding), before any model runs."""
    import numpy as np

    from catfree3d.inputs import check_boxes, check_depth_map_header, check_proposals, read_image_header

    header = read_image_header(image_path)
    size = header.size(exif_orientation)
    prompts = source.for_image(image_path, size)
    prompts.check_image_size(size)
    boxes = check_boxes(prompts.boxes, size, prompts.source)
    check_proposals(len(boxes), samples, prompts.source)
    missing = np.flatnonzero(np.isnan(prompts.depths))
    if missing.size and depth_map is None and depth is None:
        raise InputError(f'{prompts.source}: box {missing[0]}: no depth (give the box a "depth", or --depth / '
                         "--depth-map)")
    if missing.size and depth_map is not None:
        check_depth_map_header(depth_map, size)
    K, K_source, _ = _resolve_K(size, prompts.K, prompts.source, given_K, fov)
    return _Plan(image_path, header, size, prompts, boxes, depth_map if missing.size else None, K, K_source,
                 depth_kind)


def _prepare(plan: _Plan, depth: float | None, exif_orientation: str) -> _Job:
    """Decode the image (and depth map) of a plan and fill in every box's depth."""
    from catfree3d.inputs import load_image

    rgb = load_image(plan.path, exif_orientation=exif_orientation)
    z, kinds = _resolve_depths(plan.prompts.depths, plan.boxes, plan.prompts.source, depth, plan.depth_map,
                               plan.size, plan.depth_kind)
    return _Job(plan.path, rgb, plan.boxes, z, kinds, plan.prompts.labels, plan.K, plan.K_source,
                plan.prompts.scores)


def _run(detector: Detector3D, job: _Job, samples: int, steps: int, seed: int, all_proposals: bool
         ) -> tuple[dict[str, Any], Boxes3D]:
    """The output document of one image and its boxes."""
    from catfree3d.detector import json_ready

    result = detector.predict(
        job.rgb, job.boxes, job.depths, job.K, depth_kind=job.depth_kinds, labels=job.labels, samples=samples,
        steps=steps, seed=seed, return_proposals=all_proposals, scores=job.scores,
    )
    doc = {
        "image": str(job.path),
        "image_size": [job.rgb.shape[1], job.rgb.shape[0]],
        "K": json_ready(job.K),
        "K_source": job.K_source,
        "K_assumed": job.K_source == "assumed",
        "samples": samples,
        "steps": steps,
        "seed": seed,
        "checkpoint_sha256": detector.bundle.checkpoint_sha256,
        "variant": detector.variant,
        "providers": detector.providers,
        "boxes": [b.to_dict() for b in result],
    }
    return doc, result


def _viz(rgb: np.ndarray, boxes: Boxes3D, K: np.ndarray) -> np.ndarray:
    """The image with each box's projected cuboid, its front face and '<label> <confidence>' drawn."""
    return boxes.plot(rgb, K)


def _check_options(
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


def _pretty(value: Any, indent: str = "") -> str:
    """JSON with one key per line and every innermost list of numbers on one line (2-space indents)."""
    inner = indent + "  "
    if isinstance(value, dict) and value:
        items = [f"{inner}{json.dumps(k)}: {_pretty(v, inner)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + f"\n{indent}}}"
    if isinstance(value, list) and any(isinstance(v, (list, dict)) for v in value):
        return "[\n" + ",\n".join(inner + _pretty(v, inner) for v in value) + f"\n{indent}]"
    return json.dumps(value)


def _dumps(doc: dict[str, Any], compact: bool) -> str:
    """The output text of one image: one JSON line when ``compact``, else indented JSON."""
    if compact:
        return json.dumps(doc, separators=(",", ":")) + "\n"
    return _pretty(doc) + "\n"


def predict(
    image: list[str] = typer.Argument(
        ..., help="An image file; or several, folders, or glob patterns (quoted, ** recursive) for many images."
    ),
    boxes: Path = typer.Option(
        ..., "--boxes", help="boxes.json (list of x1,y1,x2,y2 boxes, list of {bbox, depth, label}, or Omni3D); "
        "for many images a folder of <stem>.json, a JSON mapping image names to box lists, or an Omni3D file."
    ),
    depth: Optional[float] = typer.Option(None, "--depth", help="Depth (m) of every box without its own depth."),
    depth_map: Optional[Path] = typer.Option(
        None, "--depth-map", help="Metric depth map: 16-bit PNG (mm) or .npy (m), the image's size (a folder of "
        "<stem>.png/.npy for many images). Box depth = median of valid depths in the box's central 50% x 50%."
    ),
    depth_kind: str = typer.Option(
        "center", "--depth-kind", help="What --depth and the boxes' own depths measure: center (the box centre's "
        "camera z) | surface (the visible surface, e.g. a LiDAR or depth-sensor reading). --depth-map is surface."
    ),
    intrinsics: Optional[str] = typer.Option(None, "--intrinsics", help="fx,fy,cx,cy in pixels."),
    K_file: Optional[Path] = typer.Option(None, "--K", help='K.json: a 3x3 list, {"K": ...} or {fx, fy, cx, cy}.'),
    fov: Optional[float] = typer.Option(
        None, "--fov", help="Horizontal field of view (deg), principal point at the centre. Default without any "
        "intrinsics: 60 deg, and the output says K_assumed."
    ),
    samples: int = typer.Option(10, "--samples", help="Proposals sampled per object (1..256)."),
    steps: int = typer.Option(1, "--steps", help="DDIM steps (1..50)."),
    seed: int = typer.Option(0, "--seed", help="Noise seed: same seed, same output."),
    bundle: Optional[Path] = typer.Option(None, "--bundle", help="Model bundle folder (default: the shipped one)."),
    providers: Optional[str] = typer.Option(
        None, "--providers", help="onnxruntime providers, comma-separated, in order of preference."
    ),
    threads: Optional[int] = typer.Option(None, "--threads", help="onnxruntime intra-op threads (at most the CPUs)."),
    out: Optional[Path] = typer.Option(
        None, "--out", help="Output JSON file (default stdout); for many images a folder of <stem>.json, or the "
        "JSON-lines file with --jsonl."
    ),
    viz: Optional[Path] = typer.Option(None, "--viz", help="Write a PNG/JPEG of the boxes (a folder for many images)."),
    all_proposals: bool = typer.Option(False, "--all-proposals", help="Include every sampled proposal per box."),
    jsonl: bool = typer.Option(False, "--jsonl", help="Many images: one JSON line per image (to --out or stdout)."),
    exif_orientation: str = typer.Option(
        "ignore", "--exif-orientation", help="ignore: use the pixels as stored (the frame raw-pixel detectors "
        "see; a note says when a file has an orientation tag); apply: turn them upright first, as viewers do."
    ),
    resume: bool = typer.Option(
        False, "--resume", help="Many images with an --out folder: skip images whose outputs exist and are complete."
    ),
    boxes_format: str = typer.Option(
        "auto", "--boxes-format", help="auto | xyxy | xywh | coco | yolo | voc | omni3d (auto refuses a file it "
        "cannot identify unambiguously)."
    ),
    min_score: Optional[float] = typer.Option(None, "--min-score", help="Drop input boxes scored below this."),
    variant: Optional[str] = typer.Option(None, "--variant", help="A bundle variant, e.g. int8 (its backbone)."),
) -> None:
    """Predict 3D boxes from an image (or a video), its 2D boxes, depths and intrinsics; JSON on stdout or --out."""
    from catfree3d.box_formats import open_boxes
    from catfree3d.detector import DEPTH_KINDS
    from catfree3d.inputs import check_sampling
    from catfree3d.video import is_video, predict_video

    samples, steps, seed = _with_option(check_sampling, samples, steps, seed)
    if depth_kind not in DEPTH_KINDS:
        raise InputError(f"--depth-kind: expected one of {', '.join(DEPTH_KINDS)}, got {depth_kind!r}")
    given_K = _check_options(depth, depth_map, intrinsics, K_file, fov, exif_orientation)
    run = dict(samples=samples, steps=steps, seed=seed, all_proposals=all_proposals)
    provider_list = [p.strip() for p in providers.split(",") if p.strip()] if providers is not None else None
    model = dict(providers=provider_list, threads=threads, variant=variant)
    if len(image) == 1 and is_video(Path(image[0])):
        if depth_map is not None:
            raise InputError("--depth-map: not supported for a video (give each box a depth, or --depth)")
        if resume:
            raise InputError("--resume: only for many images with an --out folder, not for a video")
        predict_video(Path(image[0]), boxes, boxes_format, min_score, bundle=bundle, model=model, run=run, out=out,
                      viz=viz, depth=depth, depth_kind=depth_kind, given_K=given_K, fov=fov, K_file=K_file)
        return
    batch = _is_batch(image)
    images = _batch_images(image, out, viz, depth_map, jsonl, resume) if batch else [Path(image[0])]
    if not batch:
        _check_single_outputs(out, viz, resume)
    source = open_boxes(boxes, boxes_format, min_score)
    plans = []
    for path in images:  # every image is checked before the first one runs
        per_image_map = _depth_map_of(depth_map, path) if batch and depth_map is not None else depth_map
        plans.append(_plan(path, source, depth=depth, depth_map=per_image_map, given_K=given_K, fov=fov,
                           samples=samples, exif_orientation=exif_orientation, depth_kind=depth_kind))
    outputs = _outputs(plans, out, viz, jsonl, batch)
    _check_paths(plans, outputs, source, K_file, bundle)
    todo = [plan for plan in plans if not (resume and _complete(plan, outputs))]
    _note_orientation(plans, exif_orientation)
    with _locked(out if batch and not jsonl else None, viz if batch else None):
        for folder in {path.parent for _, path in outputs.labelled()}:
            remove_stale_temps(folder)
        if todo:
            _predict_all(todo, outputs, bundle, model, run, depth, exif_orientation, jsonl)


def _with_option(check: Any, samples: int, steps: int, seed: int) -> tuple[int, int, int]:
    """check_sampling with its messages naming the command-line options."""
    try:
        return check(samples, steps, seed)
    except InputError as exc:
        raise InputError(f"--{exc}") from None


def _batch_images(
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


def _check_single_outputs(out: Path | None, viz: Path | None, resume: bool) -> None:
    if out is not None and out.is_dir():
        raise InputError(f"--out: {out} is a folder; give a file name for one image")
    if viz is not None and viz.suffix.lower() not in VIZ_SUFFIXES:
        raise InputError(f"--viz: {viz}: give a {' / '.join(VIZ_SUFFIXES)} file name for one image")
    if resume:
        raise InputError("--resume: only for many images with an --out folder")


@dataclass(frozen=True)
class _Outputs:
    """The files a run writes: per image its JSON document and its drawing, or one JSON-lines file."""

    json: dict[Path, Path]
    viz: dict[Path, Path]
    jsonl: Path | None

    def labelled(self) -> list[tuple[str, Path]]:
        """(option, path) of every output file."""
        files = [("--out", p) for p in self.json.values()] + [("--viz", p) for p in self.viz.values()]
        return files + ([("--out", self.jsonl)] if self.jsonl is not None else [])


def _outputs(plans: list[_Plan], out: Path | None, viz: Path | None, jsonl: bool, batch: bool) -> _Outputs:
    """Where each image's outputs go: the given files for one image, ``<stem>.json`` / ``<stem>.png`` in the
    folders for many."""
    json_files: dict[Path, Path] = {}
    viz_files: dict[Path, Path] = {}
    for plan in plans:
        if out is not None and not jsonl:
            json_files[plan.path] = out / f"{plan.path.stem}.json" if batch else out
        if viz is not None:
            viz_files[plan.path] = viz / f"{plan.path.stem}.png" if batch else viz
    return _Outputs(json_files, viz_files, out if jsonl else None)


def _check_paths(plans: list[_Plan], outputs: _Outputs, source: PromptSource, K_file: Path | None,
                 bundle: Path | None) -> None:
    """No output is an input (images, box files, K, depth maps, bundle files) or another output; all writable."""
    from catfree3d.outputs import check_outputs

    inputs: list[tuple[str, Path]] = [("image", p.path) for p in plans]
    inputs += [("--boxes", f) for f in dict.fromkeys(source.file_for(p.path) for p in plans)]
    inputs += [("--depth-map", p.depth_map) for p in plans if p.depth_map is not None]
    check_outputs(outputs.labelled(), inputs + _fixed_inputs(K_file, bundle))


def _fixed_inputs(K_file: Path | None, bundle: Path | None) -> list[tuple[str, Path]]:
    """The input files every image of a run shares: the --K file and the bundle's files."""
    from catfree3d.runtime.bundle import default_bundle_path

    inputs = [("--K", K_file)] if K_file is not None else []
    bundle_dir = default_bundle_path() if bundle is None else bundle
    if bundle_dir.is_dir():
        inputs += [("--bundle", f) for f in sorted(bundle_dir.iterdir())]
    return inputs


def _complete(plan: _Plan, outputs: _Outputs) -> bool:
    """Whether a batch image's outputs exist and are complete (its JSON parses and names this image; its
    drawing exists when one is asked for)."""
    from catfree3d.inputs import read_json

    json_path, viz_path = outputs.json[plan.path], outputs.viz.get(plan.path)
    if not json_path.is_file() or (viz_path is not None and not viz_path.is_file()):
        return False
    try:
        doc = read_json(json_path)
    except InputError:
        return False
    return isinstance(doc, dict) and doc.get("image") == str(plan.path) and isinstance(doc.get("boxes"), list)


@contextlib.contextmanager
def _locked(*folders: Path | None) -> Iterator[None]:
    """Hold the lock of each output folder (see :class:`catfree3d.outputs.FolderLock`) for the run."""
    from catfree3d.outputs import FolderLock

    with contextlib.ExitStack() as stack:
        seen = set()
        for folder, label in zip(folders, ("--out", "--viz")):
            if folder is not None and folder.resolve() not in seen:
                seen.add(folder.resolve())
                stack.enter_context(FolderLock(folder, label))
        yield


def _predict_all(
    todo: list[_Plan], outputs: _Outputs, bundle: Path | None, model: dict[str, Any], run: dict[str, Any],
    depth: float | None, exif_orientation: str, jsonl: bool,
) -> None:
    """Load the model once (``model``: Detector3D's providers, threads, variant) and write every planned image's
    outputs; a failure keeps the finished ones."""
    from catfree3d.atomic import write_image_atomic
    from catfree3d.detector import Detector3D

    detector = Detector3D(bundle, **model)
    lines: list[str] = []
    assumed = False
    outside: list[tuple[str | Path, int, tuple[str, ...]]] = []
    done = 0
    try:
        for plan in _progress(todo):
            job = _prepare(plan, depth, exif_orientation)
            doc, result = _run(detector, job, **run)
            assumed = assumed or doc["K_assumed"]
            outside += [(plan.path, i, b.out_of_range) for i, b in enumerate(result) if b.out_of_range]
            if plan.path in outputs.viz:
                write_image_atomic(outputs.viz[plan.path], _viz(job.rgb, result, job.K))
            if plan.path in outputs.json:
                _emit(_dumps(doc, False), outputs.json[plan.path])
            elif jsonl and outputs.jsonl is not None:
                lines.append(_dumps(doc, True))  # the JSON-lines file is written whole at the end
            else:
                _emit(_dumps(doc, jsonl), None)
            done += 1
    except InputError as exc:
        if len(todo) == 1:
            raise
        if lines:
            _emit("".join(lines), outputs.jsonl)
        kept = f"; the {done} finished results are written" if done and (outputs.json or lines) else ""
        rerun = " with --resume" if outputs.json else ""
        raise InputError(f"{exc} ({done} of {len(todo)} images done{kept}; fix it and rerun{rerun})") from None
    if outputs.jsonl is not None:
        _emit("".join(lines), outputs.jsonl)
    _note_assumed(assumed)
    _note_out_of_range(outside)


def _note_out_of_range(outside: list[tuple[str | Path, int, tuple[str, ...]]]) -> None:
    """Say on stderr (once per run) which boxes lie outside what the bundle was trained on."""
    if outside:
        path, i, reasons = outside[0]
        more = f" (and {len(outside) - 1} more boxes)" if len(outside) > 1 else ""
        print(f"note: {path}: box {i}{more}: outside the model's training range ({', '.join(reasons)}): an "
              "extrapolation its confidence does not vouch for (out_of_range in the output)", file=sys.stderr)


def _note_orientation(plans: list[_Plan], exif_orientation: str) -> None:
    """Say on stderr which images carry an EXIF orientation that is being ignored."""
    tagged = [p for p in plans if p.header.orientation != 1]
    if exif_orientation == "ignore" and tagged:
        first = tagged[0]
        more = f" (and {len(tagged) - 1} more images)" if len(tagged) > 1 else ""
        print(f"note: {first.path}{more}: EXIF orientation {first.header.orientation} ignored: boxes and K are in "
              f"the stored {first.size[0]}x{first.size[1]} pixel frame (--exif-orientation apply turns it upright)",
              file=sys.stderr)


def _depth_map_of(folder: Path, image: Path) -> Path:
    for suffix in DEPTH_MAP_SUFFIXES:
        candidate = folder / f"{image.stem}{suffix}"
        if candidate.is_file():
            return candidate
    raise InputError(f"{folder}: no depth map for image '{image.name}' ({image.stem}.png or {image.stem}.npy)")


def _note_assumed(assumed: bool) -> None:
    """Say on stderr (once per run) that the intrinsics were assumed."""
    if assumed:
        from catfree3d.inputs import DEFAULT_FOV_DEG

        print(
            f"note: no intrinsics given: assumed a {DEFAULT_FOV_DEG:g} deg horizontal field of view with the "
            "principal point at the image centre (K_assumed in the output)",
            file=sys.stderr,
        )


def _progress(images: list[Path]) -> Iterable[Path]:
    """The images, with a progress bar on stderr when stderr is a terminal."""
    from rich.console import Console
    from rich.progress import track

    return track(images, description="predict", console=Console(stderr=True), disable=not sys.stderr.isatty())


def _emit(text: str, out: Path | None) -> None:
    """Write output text to the file ``out`` atomically, or to stdout when None."""
    from catfree3d.atomic import write_text_atomic

    if out is None:
        sys.stdout.write(text)
        sys.stdout.flush()
    else:
        write_text_atomic(out, text)


def register(app: typer.Typer) -> None:
    """Add ``predict`` to the app."""
    app.command("predict")(predict)
