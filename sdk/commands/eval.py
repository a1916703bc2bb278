"""`catfree3d eval`: 3D box metrics on an Omni3D-format test set, prompted with GT 2D boxes and depths.

One run (``--method model|unprojection|gt``) writes metrics.json, report.md and PNG plots to ``--out``;
``--suite paper`` regenerates our counterparts of the paper's tables (docs/EVAL.md). The summary is printed as
JSON on stdout; the progress bar goes to stderr.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from catfree3d.commands.progress import progress_bar
from catfree3d.errors import InputError

SUITES = ("paper",)


def parse_box_noise(text: str) -> tuple[float, float]:
    """``"SCALE,TRANS"`` -> (sigma_scale, sigma_trans); InputError naming --box-noise when malformed."""
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 2 or not all(v >= 0 for v in values):
        raise InputError(f"--box-noise: expected two non-negative numbers SCALE,TRANS (e.g. 0.05,0), got {text!r}")
    return values  # type: ignore[return-value]


def eval_command(
    data: Path = typer.Option(..., "--data", help="Omni3D-format test JSON (e.g. a `catfree3d synth` split)."),
    bundle: Optional[Path] = typer.Option(None, "--bundle", help="Model bundle folder (default: the shipped one)."),
    variant: Optional[str] = typer.Option(None, "--variant", help="A variant of the bundle, e.g. int8 (its backbone)."),
    method: str = typer.Option("model", "--method", help="model | unprojection | cube (blind baseline) | gt."),
    seeds: int = typer.Option(10, "--seeds", help="Number of random seeds (0..N-1); results are averaged."),
    samples: Optional[int] = typer.Option(None, "--samples", help="Proposals per object (default: the bundle spec)."),
    steps: Optional[int] = typer.Option(None, "--steps", help="DDIM steps (default: the bundle spec)."),
    mirror: bool | None = typer.Option(
        None, "--mirror/--no-mirror", help="Also predict in the mirrored image and keep the more certain view's box "
        "(default: the bundle spec's sampling.mirror)."),
    refine: bool | None = typer.Option(
        None, "--refine/--no-refine", help="Move tight 2D boxes onto the object the first prediction saw and predict "
        "again (default: the bundle spec's sampling.refine)."),
    box_noise: str = typer.Option("0,0", "--box-noise", help="2D-box noise SIGMA_SCALE,SIGMA_TRANS (paper eq.)."),
    box_noise_relative: bool = typer.Option(
        False, "--box-noise-relative", help="Draw --box-noise in units of each box, as a detector errs (w' = w "
        "exp(N(0, SIGMA_SCALE^2)), x' = x + N(0, SIGMA_TRANS^2) w), not in image units as the paper's."),
    depth_source: str = typer.Option(
        "gt", "--depth-source",
        help="gt | noisy (GT depth x exp(N(0, s^2))) | map (visible-surface depth from the split's depth maps) | "
        "map-masked (the same read over each object's ideal mask: its pixels inside the GT 3D box, as a segmenting "
        "detector's mask gives them)."),
    prompt_boxes: str = typer.Option(
        "gt", "--prompt-boxes", help="gt (bbox2D_tight, else the projection) | projected (every object's 3D box "
        "projected and clipped, the only 2D box of data labelled in 3D alone, e.g. nuScenes)."),
    box_kind: str = typer.Option(
        "auto", "--box-kind", help="What the model is told the prompt boxes are: auto (projections as projected, "
        "tight boxes as tight) | tight | projected (e.g. KITTI in Omni3D, whose tight boxes are the projections) | "
        "exact (the GT tight boxes as exact: an annotator's or a mask's box)."),
    depth_noise: float = typer.Option(0.1, "--depth-noise", help="Relative depth noise s for --depth-source noisy."),
    depth_map_degrade: str | None = typer.Option(
        None, "--depth-map-degrade", help="With --depth-source map / map-masked: BLUR_PX,NOISE[,KEEP or lidarBEAMS] "
        "degrades each map as a real depth source's first: edges smeared by a Gaussian of BLUR_PX pixels, per-pixel "
        "noise exp(N(0, NOISE^2)), and only a random KEEP fraction of its pixels kept, or only the pixels a level "
        "BEAMS-beam LiDAR hits (a LiDAR's sparse returns), e.g. 1.5,0.02, 0,0.01,0.05 or 0,0,lidar64."),
    mask_erode: int = typer.Option(
        0, "--mask-erode", help="With --depth-source map-masked: erode each mask by this many pixels before reading "
        "the map (what a caller does when the map's edges are smeared or misaligned with the image)."),
    image_condition: str | None = typer.Option(
        None, "--image-condition", help="night | haze: every image seen at night (10x darker, the camera's gain and "
        "low-light sensor noise) or in a haze of 150 m visibility (over its depth map) first, to measure a bundle "
        "on the frames a fleet records after dark and in bad weather."),
    out: Path = typer.Option(Path("out/eval"), "--out", help="Output folder."),
    limit: Optional[int] = typer.Option(None, "--limit", help="Evaluate only the first N images."),
    image_root: Optional[Path] = typer.Option(None, "--image-root", help="Folder relative image paths resolve to."),
    threads: Optional[int] = typer.Option(None, "--threads", help="onnxruntime threads (default: its choice)."),
    input_pixels: Optional[int] = typer.Option(
        None, "--input-pixels", help="Input-size study: letterbox to about N backbone pixels (default: the bundle's)."),
    input_long_side: Optional[int] = typer.Option(
        None, "--input-long-side", help="Input-size study: the long side (a cap with --input-pixels; alone, a fixed "
        "long side as in format-1 bundles)."),
    suite: Optional[str] = typer.Option(None, "--suite", help="paper: regenerate the paper's tables."),
    regress_bundle: Optional[Path] = typer.Option(
        None, "--regress-bundle", help="--suite: a direct-regression bundle to compare as an extra row."
    ),
    scale_bundle: Optional[list[Path]] = typer.Option(
        None, "--scale-bundle", help="--suite: a bundle trained with another signal scale (Table 4a; repeatable)."
    ),
    ablation_seeds: int = typer.Option(3, "--ablation-seeds", help="--suite: seeds of the ablation tables."),
    predictions: Optional[Path] = typer.Option(
        None, "--predictions", help="Score an Omni3D / Cube R-CNN results file (e.g. Boxes3D.to_omni3d records) "
        "made elsewhere with the GT 2D boxes and depths as prompts, instead of running a model."
    ),
) -> None:
    """Evaluate 3D boxes against ground truth (IoU3D, NHD, GIoU3D, AP3D), or run the paper's table suite."""
    from catfree3d.evaluation.evaluate import EvalConfig, run_eval
    from catfree3d.box_noise import BoxNoise
    from catfree3d.depth_degrade import MapDegradation
    from catfree3d.extras import require_modules

    require_modules("scipy", "matplotlib")  # the metrics and plots: the eval extra

    sigma_scale, sigma_trans = parse_box_noise(box_noise)
    if samples is not None and samples < 1:
        raise InputError(f"--samples: must be >= 1, got {samples}")
    if steps is not None and steps < 1:
        raise InputError(f"--steps: must be >= 1, got {steps}")
    if suite is not None:
        if suite not in SUITES:
            raise InputError(f"--suite: expected one of {', '.join(SUITES)}, got {suite!r}")
        own = {"--method": method != "model", "--samples": samples is not None, "--steps": steps is not None,
               "--mirror / --no-mirror": mirror is not None, "--refine / --no-refine": refine is not None,
               "--box-noise": (sigma_scale, sigma_trans) != (0.0, 0.0), "--box-noise-relative": box_noise_relative,
               "--depth-source": depth_source != "gt", "--depth-map-degrade": depth_map_degrade is not None,
               "--mask-erode": mask_erode != 0, "--image-condition": image_condition is not None,
               "--prompt-boxes": prompt_boxes != "gt", "--box-kind": box_kind != "auto",
               "--variant": variant is not None,
               "--input-pixels": input_pixels is not None, "--input-long-side": input_long_side is not None,
               "--predictions": predictions is not None}
        if any(own.values()):
            raise InputError(f"--suite {suite} runs its own settings; drop {', '.join(k for k, v in own.items() if v)}")
        from catfree3d.evaluation.paper_tables import SuiteConfig, run_paper_suite

        with progress_bar("paper suite") as bar:
            result = run_paper_suite(
                SuiteConfig(data=data, out=out, bundle=bundle, regress_bundle=regress_bundle,
                            scale_bundles=tuple(scale_bundle or ()), seeds=seeds,
                            ablation_seeds=ablation_seeds, limit=limit, image_root=image_root, threads=threads),
                lambda done, total: bar.update(done=done, total=total),
            )
    else:
        config = EvalConfig(
            data=data, out=out, method=method, bundle=bundle, variant=variant, seeds=seeds, samples=samples, steps=steps,
            mirror=mirror, refine=refine, box_noise=BoxNoise(sigma_scale, sigma_trans, box_noise_relative), depth_source=depth_source, depth_noise=depth_noise,
            depth_map_degrade=None if depth_map_degrade is None else MapDegradation.parse(depth_map_degrade),
            mask_erode=mask_erode, image_condition=image_condition,
            prompt_boxes=prompt_boxes, box_kind=box_kind, limit=limit, image_root=image_root, threads=threads,
            input_pixels=input_pixels, input_long_side=input_long_side, predictions=predictions,
        )
        with progress_bar(f"eval {method}") as bar:
            full = run_eval(config, lambda done, total: bar.update(done=done, total=total))
        result = {k: full[k] for k in ("setting", "n_images", "n_objects", "average", "randomness", "ap3d")}
        result["seconds"] = full["meta"]["seconds"]
    result["out"] = str(out)
    typer.echo(json.dumps(result, indent=2))


def register(app: typer.Typer) -> None:
    """Add ``eval`` to the app."""
    app.command("eval")(eval_command)
