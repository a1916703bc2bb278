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

from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional

import typer
from catfree3d.atomic import remove_stale_temps
from catfree3d.commands.predict_inputs import (
    Job,
    Plan,
    batch_images,
    check_options,
    check_sampling_options,
    check_single_outputs,
    depth_map_of,
    is_batch,
    plan_image,
    prepare,
    resolve_sampling,
)
from catfree3d.commands.predict_outputs import (
    Outputs,
    check_paths,
    dumps,
    emit,
    is_complete,
    locked,
    note_assumed,
    note_orientation,
    note_out_of_range,
    plan_outputs,
)
from catfree3d.commands.progress import progress_bar
from catfree3d.errors import InputError

if TYPE_CHECKING:
    import numpy as np
    from catfree3d.boxes import Boxes3D
    from catfree3d.detector import Detector3D


def run_image(detector: Detector3D, job: Job, samples: int, steps: int, seed: int, all_proposals: bool
              ) -> tuple[dict[str, Any], Boxes3D]:
    """The output document of one image and its boxes."""
    from catfree3d.box3d import json_ready

    result = detector.predict(
        job.rgb, job.boxes, K=job.K, **job.depth_arguments(), depth_kind=job.depth_kinds, box_kind=job.box_kinds,
        labels=job.labels, samples=samples, steps=steps, seed=seed, return_proposals=all_proposals, scores=job.scores,
    )
    doc = {
        "image": str(job.path),
        "image_size": [job.rgb.shape[1], job.rgb.shape[0]],
        "K": json_ready(job.K),
        "K_source": job.K_source,
        "K_assumed": job.K_source == "assumed",
        "samples": samples,
        "steps": steps,
        "mirror": detector.mirror,
        "refine": detector.refine,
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
        "<stem>.png/.npy for many images). Box depth = the bundle's depth-map rule: a percentile (its spec's "
        "prompt.depth_map_percentile; 50 = median) of the valid depths in the box's central region "
        "(prompt.depth_map_region of each side; 1 = the whole box)."
    ),
    masks: Path | None = typer.Option(
        None, "--masks", help="With --depth-map: the boxes' instance masks, read instead of the rule's region "
        "(each box's depth = the median of the map over its own pixels): .npy of (N, H, W) bool / 0-1, one per box "
        "in box order, or an (H, W) label image (.npy or .png, k + 1 = box k, 0 = none); a folder of <stem>.npy/"
        ".png for many images. Needs a bundle trained on masked reads."
    ),
    mask_erode: int = typer.Option(
        0, "--mask-erode", help="With --masks: erode each box's mask by this many pixels (0..50) before reading the "
        "map over it, where the map's edges are smeared (a depth network's, a stereo sensor's) or the masks spill "
        "past the object."
    ),
    depth_kind: str = typer.Option(
        "center", "--depth-kind", help="What --depth and the boxes' own depths measure: center (the box centre's "
        "camera z) | surface (the visible surface, e.g. a LiDAR or depth-sensor reading). --depth-map is surface."
    ),
    box_kind: str = typer.Option(
        "auto", "--box-kind", help="What the 2D boxes are: tight (around the visible object, as a 2D detector "
        "gives) | projected (a 3D box's projection clipped to the image, as nuScenes / KITTI labels in Omni3D "
        "are: each 3D box is then fitted to it) | exact (tight and exact, as an annotator's box or a mask's extent "
        "gives: each 3D box is grown where its projection falls short of it) | auto (projected for an Omni3D "
        "annotation without bbox2D_tight, else tight)."
    ),
    intrinsics: Optional[str] = typer.Option(None, "--intrinsics", help="fx,fy,cx,cy in pixels."),
    K_file: Optional[Path] = typer.Option(None, "--K", help='K.json: a 3x3 list, {"K": ...} or {fx, fy, cx, cy}.'),
    fov: Optional[float] = typer.Option(
        None, "--fov", help="Horizontal field of view (deg), principal point at the centre. Default without any "
        "intrinsics: 60 deg, and the output says K_assumed."
    ),
    samples: Optional[int] = typer.Option(
        None, "--samples", help="Proposals sampled per object (1..256; default: the bundle's spec)."
    ),
    steps: Optional[int] = typer.Option(None, "--steps", help="DDIM steps (1..50; default: the bundle's spec)."),
    mirror: bool | None = typer.Option(
        None, "--mirror/--no-mirror", help="Also predict in the mirrored image and keep the more certain view's box "
        "per object (default: the bundle's spec); --no-mirror runs the backbone once, for the lowest latency."
    ),
    refine: bool | None = typer.Option(
        None, "--refine/--no-refine", help="Move each tight box (a detector's) onto the object the first prediction "
        "saw and predict again where it moved (default: the bundle's spec)."
    ),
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
    from catfree3d.detector import BOX_KINDS, DEPTH_KINDS
    from catfree3d.masks import check_erode_px
    from catfree3d.video import is_video, predict_video

    samples, steps, seed = check_sampling_options(samples, steps, seed)
    if depth_kind not in DEPTH_KINDS:
        raise InputError(f"--depth-kind: expected one of {', '.join(DEPTH_KINDS)}, got {depth_kind!r}")
    if box_kind not in ("auto", *BOX_KINDS):
        raise InputError(f"--box-kind: expected one of auto, {', '.join(BOX_KINDS)}, got {box_kind!r}")
    given_K = check_options(depth, depth_map, intrinsics, K_file, fov, exif_orientation)
    if masks is not None and depth_map is None:
        raise InputError("--masks: give --depth-map too (a mask selects the depth-map pixels a box reads)")
    if masks is not None and min_score is not None:
        raise InputError("--masks: not with --min-score (masks match boxes by order: drop both yourself)")
    if check_erode_px(mask_erode, "--mask-erode") and masks is None:
        raise InputError("--mask-erode: give --masks too (it erodes each box's mask before the map is read)")
    run = dict(samples=samples, steps=steps, seed=seed, all_proposals=all_proposals)
    provider_list = [p.strip() for p in providers.split(",") if p.strip()] if providers is not None else None
    model = dict(providers=provider_list, threads=threads, variant=variant, mirror=mirror, refine=refine)
    if len(image) == 1 and is_video(Path(image[0])):
        if depth_map is not None:
            raise InputError("--depth-map: not supported for a video (give each box a depth, or --depth)")
        if resume:
            raise InputError("--resume: only for many images with an --out folder, not for a video")
        predict_video(Path(image[0]), boxes, boxes_format, min_score, bundle=bundle, model=model, run=run, out=out,
                      viz=viz, depth=depth, depth_kind=depth_kind, box_kind=box_kind, given_K=given_K, fov=fov, K_file=K_file)
        return
    batch = is_batch(image)
    images = batch_images(image, out, viz, depth_map, jsonl, resume) if batch else [Path(image[0])]
    if batch and masks is not None and not masks.is_dir():
        raise InputError("--masks: give a folder of <stem>.npy / <stem>.png masks for many images")
    if not batch:
        check_single_outputs(out, viz, resume)
    source = open_boxes(boxes, boxes_format, min_score)
    plans = []
    for path in images:  # every image is checked before the first one runs
        per_image_map = depth_map_of(depth_map, path) if batch and depth_map is not None else depth_map
        per_image_masks = depth_map_of(masks, path, "masks") if batch and masks is not None else masks
        plans.append(plan_image(path, source, depth=depth, depth_map=per_image_map, given_K=given_K, fov=fov,
                                samples=samples, exif_orientation=exif_orientation, depth_kind=depth_kind,
                                box_kind=box_kind, masks=per_image_masks, mask_erode_px=mask_erode))
    outputs = plan_outputs(plans, out, viz, jsonl, batch)
    check_paths(plans, outputs, source, K_file, bundle)
    todo = [plan for plan in plans if not (resume and is_complete(plan, outputs))]
    note_orientation(plans, exif_orientation)
    with locked(out if batch and not jsonl else None, viz if batch else None):
        for folder in {path.parent for _, path in outputs.labelled()}:
            remove_stale_temps(folder)
        if todo:
            run["samples"], run["steps"] = resolve_sampling(bundle, samples, steps,
                                                            [(len(p.boxes), p.prompts.source) for p in plans])
            _predict_all(todo, outputs, bundle, model, run, depth, exif_orientation, jsonl)


def _predict_all(
    todo: list[Plan], outputs: Outputs, bundle: Path | None, model: dict[str, Any], run: dict[str, Any],
    depth: float | None, exif_orientation: str, jsonl: bool,
) -> None:
    """Load the model once (``model``: Detector3D's providers, threads, variant, mirror, refine) and write every planned image's
    outputs; a failure keeps the finished ones."""
    from catfree3d.atomic import write_image_atomic
    from catfree3d.detector import Detector3D

    detector = Detector3D(bundle, **model)
    lines: list[str] = []
    assumed = False
    outside: list[tuple[str | Path, int, tuple[str, ...]]] = []
    done = 0
    try:
        with progress_bar("predict", total=len(todo)) as bar:
            for plan in todo:
                job = prepare(plan, depth, exif_orientation, detector.bundle.spec.depth_map_rule)
                doc, result = run_image(detector, job, **run)
                assumed = assumed or doc["K_assumed"]
                outside += [(plan.path, i, b.out_of_range) for i, b in enumerate(result) if b.out_of_range]
                if plan.path in outputs.viz:
                    write_image_atomic(outputs.viz[plan.path], _viz(job.rgb, result, job.K))
                if plan.path in outputs.json:
                    emit(dumps(doc, False), outputs.json[plan.path])
                elif jsonl and outputs.jsonl is not None:
                    lines.append(dumps(doc, True))  # the JSON-lines file is written whole at the end
                else:
                    emit(dumps(doc, jsonl), None)
                done += 1
                bar.update(done=done)
    except InputError as exc:
        if len(todo) == 1:
            raise
        if lines:
            emit("".join(lines), outputs.jsonl)
        kept = f"; the {done} finished results are written" if done and (outputs.json or lines) else ""
        rerun = " with --resume" if outputs.json else ""
        raise InputError(f"{exc} ({done} of {len(todo)} images done{kept}; fix it and rerun{rerun})") from None
    if outputs.jsonl is not None:
        emit("".join(lines), outputs.jsonl)
    note_assumed(assumed)
    note_out_of_range(outside)


def register(app: typer.Typer) -> None:
    """Add ``predict`` to the app."""
    app.command("predict")(predict)
