"""`catfree3d predict`: 3D boxes for one image, or for many (files, folders, globs), as JSON.

Output (one JSON document per image): ``image`` (the path as given), ``image_size`` [W, H] pixels, ``K`` (3x3),
``K_source`` (``--K``, ``--intrinsics``, ``--fov``, ``boxes file`` or ``assumed``) and ``K_assumed``,
``samples`` / ``steps`` / ``seed``, ``checkpoint_sha256`` (the model's), ``variant`` (the bundle variant, null for
the default graphs), ``providers`` (the onnxruntime execution providers that actually ran), and ``boxes``: one
record per input box in input order (:meth:`catfree3d.detector.Box3D.to_dict`). Floats are rounded to a fixed
number of places, so the same inputs and seed give byte-identical output across runs and thread counts.

Every input is validated before the model loads (for many images: every image's boxes and depth map before the
first image runs); files are written atomically. With many images the model is loaded once; an image that fails
stops the run, and the outputs already written for earlier images stay (each one complete).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any, Optional

import typer

from catfree3d.errors import InputError

if TYPE_CHECKING:
    import numpy as np

    from catfree3d.box_formats import PromptSource
    from catfree3d.boxes import Boxes3D
    from catfree3d.detector import Detector3D

#: Suffixes --viz may write.
VIZ_SUFFIXES = (".png", ".jpg", ".jpeg")
#: Depth map suffixes looked up per image (``<stem><suffix>``) when --depth-map is a folder.
DEPTH_MAP_SUFFIXES = (".png", ".npy")


def _is_batch(images: list[str]) -> bool:
    """Many images: several arguments, a folder, or a glob pattern (one existing file is a single image)."""
    path = Path(images[0])
    return len(images) > 1 or path.is_dir() or (not path.exists() and any(c in images[0] for c in "*?["))


def _resolve_K(
    rgb: np.ndarray, file_K: np.ndarray | None, intrinsics: str | None, K_file: Path | None, fov: float | None
) -> tuple[np.ndarray, str]:
    """K (3, 3) for an image and where it came from (an explicit option, the boxes file, or the default)."""
    from catfree3d.inputs import DEFAULT_FOV_DEG, default_intrinsics, load_K, parse_intrinsics

    size = (rgb.shape[1], rgb.shape[0])
    if intrinsics is not None:
        return parse_intrinsics(intrinsics), "--intrinsics"
    if K_file is not None:
        return load_K(K_file), "--K"
    if fov is not None:
        return default_intrinsics(size, fov), "--fov"
    if file_K is not None:
        return file_K, "boxes file"
    return default_intrinsics(size, DEFAULT_FOV_DEG), "assumed"


def _resolve_depths(
    prompts_depths: np.ndarray,
    boxes: np.ndarray,
    source: str,
    depth: float | None,
    depth_map: Path | None,
    size: tuple[int, int],
) -> np.ndarray:
    """Per-box depth (N,) metres: the box file's own depth, else the depth map's, else --depth."""
    import numpy as np

    from catfree3d.inputs import check_depths, depths_from_map, load_depth_map

    z = prompts_depths.copy()
    missing = np.flatnonzero(np.isnan(z))
    if missing.size:
        if depth_map is not None:
            dmap = load_depth_map(depth_map, size)
            z[missing] = depths_from_map(dmap, boxes[missing], str(depth_map), indices=missing.tolist())
        elif depth is not None:
            z[missing] = depth
        else:
            raise InputError(f'{source}: box {missing[0]}: no depth (give the box a "depth", or --depth / --depth-map)')
    return check_depths(z, len(boxes), source)


@dataclass(frozen=True)
class _Job:
    """One image's validated inputs: RGB pixels, boxes (N, 4) px, depths (N,) m, K (3, 3) and its source."""

    path: Path
    rgb: np.ndarray
    boxes: np.ndarray
    depths: np.ndarray
    labels: tuple[Any, ...]
    K: np.ndarray
    K_source: str
    scores: np.ndarray | None = None  #: (N,) the 2D detector's scores (NaN where none), None when the file has none


def _prepare(
    image_path: Path,
    source: PromptSource,
    *,
    depth: float | None,
    depth_map: Path | None,
    intrinsics: str | None,
    K_file: Path | None,
    fov: float | None,
) -> _Job:
    """Load and validate everything one image needs, before any model runs."""
    from catfree3d.inputs import check_boxes, load_image

    rgb = load_image(image_path)
    size = (rgb.shape[1], rgb.shape[0])
    prompts = source.for_image(image_path)
    prompts.check_image_size(size)
    boxes = check_boxes(prompts.boxes, size, prompts.source)
    z = _resolve_depths(prompts.depths, boxes, prompts.source, depth, depth_map, size)
    K, K_source = _resolve_K(rgb, prompts.K, intrinsics, K_file, fov)
    return _Job(image_path, rgb, boxes, z, prompts.labels, K, K_source, prompts.scores)


def _run(detector: Detector3D, job: _Job, samples: int, steps: int, seed: int, all_proposals: bool
         ) -> tuple[dict[str, Any], Boxes3D]:
    """The output document of one image and its boxes."""
    from catfree3d.detector import json_ready

    result = detector.predict(
        job.rgb, job.boxes, job.depths, job.K, labels=job.labels, samples=samples, steps=steps, seed=seed,
        return_proposals=all_proposals, scores=job.scores,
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
) -> None:
    from catfree3d.inputs import check_depths

    if depth is not None and depth_map is not None:
        raise InputError("give --depth or --depth-map, not both")
    if depth is not None:
        check_depths(depth, 1, "--depth")
    given = [name for name, v in (("--intrinsics", intrinsics), ("--K", K_file), ("--fov", fov)) if v is not None]
    if len(given) > 1:
        raise InputError(f"give only one of --intrinsics, --K, --fov (got {', '.join(given)})")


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
    intrinsics: Optional[str] = typer.Option(None, "--intrinsics", help="fx,fy,cx,cy in pixels."),
    K_file: Optional[Path] = typer.Option(None, "--K", help='K.json: a 3x3 list, {"K": ...} or {fx, fy, cx, cy}.'),
    fov: Optional[float] = typer.Option(
        None, "--fov", help="Horizontal field of view (deg), principal point at the centre. Default without any "
        "intrinsics: 60 deg, and the output says K_assumed."
    ),
    samples: int = typer.Option(10, "--samples", help="Proposals sampled per object."),
    steps: int = typer.Option(1, "--steps", help="DDIM steps."),
    seed: int = typer.Option(0, "--seed", help="Noise seed: same seed, same output."),
    bundle: Optional[Path] = typer.Option(None, "--bundle", help="Model bundle folder (default: the shipped one)."),
    providers: Optional[str] = typer.Option(
        None, "--providers", help="onnxruntime providers, comma-separated, in order of preference."
    ),
    threads: Optional[int] = typer.Option(None, "--threads", help="onnxruntime intra-op threads."),
    out: Optional[Path] = typer.Option(
        None, "--out", help="Output JSON file (default stdout); for many images a folder of <stem>.json, or the "
        "JSON-lines file with --jsonl."
    ),
    viz: Optional[Path] = typer.Option(None, "--viz", help="Write a PNG/JPEG of the boxes (a folder for many images)."),
    all_proposals: bool = typer.Option(False, "--all-proposals", help="Include every sampled proposal per box."),
    jsonl: bool = typer.Option(False, "--jsonl", help="Many images: one JSON line per image (to --out or stdout)."),
    boxes_format: str = typer.Option(
        "auto", "--boxes-format", help="auto | xyxy | xywh | coco | yolo | voc | omni3d (auto refuses a file it "
        "cannot identify unambiguously)."
    ),
    min_score: Optional[float] = typer.Option(None, "--min-score", help="Drop input boxes scored below this."),
    variant: Optional[str] = typer.Option(None, "--variant", help="A bundle variant, e.g. int8 (its backbone)."),
) -> None:
    """Predict 3D boxes from an image, its 2D boxes, depths and intrinsics; JSON on stdout or --out."""
    from catfree3d.atomic import write_image_atomic
    from catfree3d.box_formats import open_boxes
    from catfree3d.detector import Detector3D
    from catfree3d.inputs import list_images
    from catfree3d.video import is_video, predict_video

    _check_options(depth, depth_map, intrinsics, K_file, fov)
    inputs = dict(depth=depth, depth_map=depth_map, intrinsics=intrinsics, K_file=K_file, fov=fov)
    run = dict(samples=samples, steps=steps, seed=seed, all_proposals=all_proposals)
    provider_list = [p.strip() for p in providers.split(",") if p.strip()] if providers is not None else None
    model = dict(providers=provider_list, threads=threads, variant=variant)

    if len(image) == 1 and is_video(Path(image[0])):
        if depth_map is not None:
            raise InputError("--depth-map: not supported for a video (give each box a depth, or --depth)")
        predict_video(Path(image[0]), boxes, boxes_format, min_score, bundle=bundle, model=model, run=run, out=out,
                      viz=viz, depth=depth, intrinsics=intrinsics, K_file=K_file, fov=fov)
        return

    if not _is_batch(image):
        if out is not None and out.is_dir():
            raise InputError(f"--out: {out} is a folder; give a file name for one image")
        if viz is not None and viz.suffix.lower() not in VIZ_SUFFIXES:
            raise InputError(f"--viz: {viz}: give a {' / '.join(VIZ_SUFFIXES)} file name for one image")
        job = _prepare(Path(image[0]), open_boxes(boxes, boxes_format, min_score), **inputs)
        detector = Detector3D(bundle, **model)
        doc, result = _run(detector, job, **run)
        _note_assumed(doc["K_assumed"])
        if viz is not None:
            write_image_atomic(viz, _viz(job.rgb, result, job.K))
        _emit(_dumps(doc, jsonl), out)
        return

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
    source = open_boxes(boxes, boxes_format, min_score)
    for path in images:  # every image must have its boxes (and depth map) before the first one runs
        source.for_image(path)
        if depth_map is not None:
            _depth_map_of(depth_map, path)
    detector = Detector3D(bundle, **model)
    docs: list[dict[str, Any]] = []
    assumed = False
    for path in _progress(images):
        per_image = dict(inputs, depth_map=_depth_map_of(depth_map, path) if depth_map is not None else None)
        job = _prepare(path, source, **per_image)
        doc, result = _run(detector, job, **run)
        assumed = assumed or doc["K_assumed"]
        if viz is not None:
            write_image_atomic(viz / f"{path.stem}.png", _viz(job.rgb, result, job.K))
        if not jsonl:
            _emit(_dumps(doc, False), out / f"{path.stem}.json")
        elif out is None:
            _emit(_dumps(doc, True), None)
        else:
            docs.append(doc)  # the JSON-lines file is written whole at the end
    if jsonl and out is not None:
        _emit("".join(_dumps(d, True) for d in docs), out)
    _note_assumed(assumed)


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
