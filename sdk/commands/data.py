"""`catfree3d data check|show|merge`: validate an Omni3D-format annotation file, draw its ground-truth boxes, or
merge several into one."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Annotated

import typer

data_app = typer.Typer(help="Omni3D-format annotation files: validate, draw, merge.", no_args_is_help=True)


def _quantiles(values: list[float]) -> dict | None:
    """5 / 25 / 50 / 75 / 95th percentiles, rounded (None for no values)."""
    import numpy as np

    if not values:
        return None
    q = np.percentile(np.asarray(values, dtype=np.float64), [5, 25, 50, 75, 95])
    return {f"p{p}": round(float(v), 3) for p, v in zip((5, 25, 50, 75, 95), q)}


def _summary(ds) -> dict:  # noqa: ANN001 - an Omni3DDataset (imported lazily)
    """Counts per category / group and distributions (depth, box size, visibility, truncation) of a dataset."""
    import numpy as np

    objs = ds.objects()
    kept = [o for o in objs if not o.ignore]
    per_cat = Counter(o.category for o in objs)
    known = lambda xs: [x for x in xs if x >= 0]  # noqa: E731 - -1 marks unknown
    return {
        "file": str(ds.path),
        "images": len(ds.images),
        "objects": len(objs),
        "ignored": len(objs) - len(kept),
        "objects_per_image": round(len(objs) / max(len(ds.images), 1), 3),
        "categories": {name: per_cat[name] for name in sorted(per_cat)},
        "groups": dict(Counter(o.group or "none" for o in objs)),
        "not_ignored": {
            "depth_m": _quantiles([o.depth for o in kept]),
            "max_dimension_m": _quantiles([float(o.dimensions.max()) for o in kept]),
            "min_dimension_m": _quantiles([float(o.dimensions.min()) for o in kept]),
            "height_2d_frac": _quantiles([float((o.bbox2D_trunc[3] - o.bbox2D_trunc[1]) / rec.height)
                                          for rec in ds.images for o in rec.objects
                                          if not o.ignore and np.isfinite(o.bbox2D_trunc).all()]),
            "visibility": _quantiles(known([o.visibility for o in kept])),
            "truncation": _quantiles(known([o.truncation for o in kept])),
        },
    }


@data_app.command("check")
def check(
    files: list[Path] = typer.Argument(..., help="Annotation JSON file(s)."),
    image_root: Path = typer.Option(None, "--image-root", help="Folder relative file_paths resolve against "
                                    "(default: each JSON file's folder)."),
    test_rules: bool = typer.Option(False, "--test-rules", help="Count ignored objects with Omni3D's test-time "
                                    "rules (truncation >= 0.33)."),
) -> None:
    """Validate annotation files (fields, rotations, box consistency, intrinsics, images) and print a summary."""
    from catfree3d.data import IgnoreRules, load_omni3d

    rules = IgnoreRules.test() if test_rules else IgnoreRules()
    for path in files:
        ds = load_omni3d(path, image_root=image_root, rules=rules, check_images=True)
        typer.echo(json.dumps(_summary(ds)))


@data_app.command("show")
def show(
    file: Path = typer.Argument(..., help="Annotation JSON file."),
    out: Path = typer.Option(..., "--out", help="Folder for the PNG pictures."),
    limit: int = typer.Option(20, "--limit", help="Draw at most this many images (0: all)."),
    image_root: Path = typer.Option(None, "--image-root", help="Folder relative file_paths resolve against."),
) -> None:
    """Draw every image's ground-truth 3D boxes (front face marked, ignored objects grey) as PNGs in --out."""
    import cv2
    import numpy as np

    from catfree3d.atomic import write_image_atomic
    from catfree3d.data import load_omni3d
    from catfree3d.errors import InputError
    from catfree3d.viz import PALETTE, draw_boxes

    if limit < 0:
        raise InputError(f"--limit must be >= 0, got {limit}")
    ds = load_omni3d(file, image_root=image_root)
    images = ds.images[:limit] if limit else ds.images
    written = []
    for rec in images:
        bgr = cv2.imread(str(rec.file_path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(f"{ds.path}: image {rec.id}: cannot decode {rec.file_path}")
        objs = [o for o in rec.objects if o.valid3D]
        corners = np.array([o.bbox3D_cam for o in objs]).reshape(-1, 8, 3)
        colors = [(160, 160, 160) if o.ignore else PALETTE[o.category_id % len(PALETTE)] for o in objs]
        labels = [o.category + (" (ignored)" if o.ignore else "") for o in objs]
        drawn = draw_boxes(bgr[:, :, ::-1], corners, rec.K, labels, colors)
        dest = out / f"{rec.file_path.stem}_{rec.id}.png"
        write_image_atomic(dest, drawn)
        written.append(str(dest))
    typer.echo(json.dumps({"file": str(ds.path), "written": len(written), "out": str(out)}))


@data_app.command("merge")
def merge(
    files: Annotated[list[Path], typer.Argument(help="Annotation JSON files (two or more), in order.")],
    out: Annotated[Path, typer.Option("--out", help="The merged JSON file to write (not one of the inputs).")],
) -> None:
    """Merge annotation files into one: ids renumbered, categories united by name, image paths rewritten relative
    to --out's folder; prints a summary."""
    from catfree3d.merge import merge_omni3d

    typer.echo(json.dumps(merge_omni3d(files, out)))


def register(app: typer.Typer) -> None:
    """Add the ``data`` sub-app to the app."""
    app.add_typer(data_app, name="data")
