"""Where the depth-map gap comes from: how much of it the box centre's depth along its viewing ray accounts for.

``catfree3d eval --depth-source map`` prompts each object with the visible-surface depth that the ``--depth-map``
rule reads from the split's depth map, and the model then predicts how far behind that surface the box centre
lies (``dz``). For the first ``--limit`` images of a split, each evaluated object whose box has a surface depth is
predicted twice, as eval does (GT 2D boxes, seed 0): with the GT centre depth, and with the map's surface depth.
A third box is the second one slid along the viewing ray of its centre until the centre's camera z is the GT
one: the rotation, the dimensions and the centre's projection stay the model's. Its IoU3D against the first two
splits the gap in two: the part the centre's depth costs (what a better ``dz`` would win back), and the rest (the
other prompt changing the rotation and the dimensions).

Printed (Markdown): per category the objects, IoU3D (%) of the three boxes, and the median error of the
predicted centre depth, |z - z_GT| in metres and as a fraction of z_GT; then the averages over categories (the
paper's average, all and per group).

    python benchmarks/depth_map_gap.py --data data/outdoor/test.json --limit 150
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from catfree3d.data import Omni3DDataset
from catfree3d.evaluation.context import ImageContext
from catfree3d.evaluation.evaluate import load_eval_data
from catfree3d.evaluation.model_method import ModelMethod, load_pipeline
from catfree3d.evaluation.report import md_table
from catfree3d.metrics import iou_3d

#: The three boxes of each object: centre-depth prompt, surface-depth prompt, that box at the GT centre depth.
BOXES = ("gt depth", "map depth", "map depth, centre at GT z")
HEADERS = ["category", "group", "objects", *(f"IoU3D (%), {b}" for b in BOXES), "median abs z error (m)",
           "median abs z error / z"]


def at_depth(corners: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Boxes (N, 8, 3) camera frame, m, slid along the viewing ray of their centre (the corners' mean) until its
    camera z is ``depth`` (N,) m: the same shape and rotation, the centre's projection unchanged."""
    centre = corners.mean(axis=1, keepdims=True)
    return corners - centre + centre * (depth / centre[:, 0, 2])[:, None, None]


def measure(data: Omni3DDataset, limit: int, bundle: Path | None,
            threads: int | None) -> dict[str, dict[str, list]]:
    """Per category of the first ``limit`` images of ``data`` (loaded by eval's rules): the IoU3D of each of
    :data:`BOXES` and the centre-depth error (m) of the surface-prompt box, one entry per evaluated object whose
    central region holds a valid depth."""
    pipeline, _ = load_pipeline(bundle, threads)
    method = ModelMethod(pipeline)
    out: dict[str, dict[str, list]] = {}
    for record in data.images[:limit]:
        ctx = ImageContext.from_record(record)
        if not ctx.objects:
            continue
        measured = ctx.map_depths(ctx.boxes, pipeline.spec.depth_map_rule)[0]
        keep = np.isfinite(measured)
        if not keep.any():
            continue
        none = np.zeros(len(ctx.boxes), dtype=bool)
        centre = method.predict(ctx, ctx.boxes, ctx.depths, none, none, seed=0).corners
        surface = method.predict(ctx, ctx.boxes, np.where(keep, measured, ctx.depths), keep, none, seed=0).corners
        moved = at_depth(surface, ctx.depths)
        errors = np.abs(surface.mean(axis=1)[:, 2] - ctx.depths)
        for k in np.flatnonzero(keep):
            row = out.setdefault(ctx.objects[k].category, {"iou": [], "z_err": [], "z": []})
            row["iou"].append([float(iou_3d(b[k], ctx.gt_corners[k])) for b in (centre, surface, moved)])
            row["z_err"].append(float(errors[k]))
            row["z"].append(float(ctx.depths[k]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--limit", type=int, default=150)
    parser.add_argument("--bundle", type=Path, default=None)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    data = load_eval_data(args.data, None)
    groups = {c.name: c.group or "-" for c in data.categories.values()}
    per_cat = measure(data, args.limit, args.bundle, args.threads)
    rows, means = [], {}
    for cat in sorted(per_cat, key=lambda c: (groups.get(c, "-"), c)):
        r = per_cat[cat]
        iou = 100.0 * np.mean(r["iou"], axis=0)
        z_err, z = np.array(r["z_err"]), np.array(r["z"])
        rows.append([cat, groups.get(cat, "-"), len(z), *(f"{v:.1f}" for v in iou), f"{np.median(z_err):.2f}",
                     f"{np.median(z_err / z):.3f}"])
        for key in ("all", groups.get(cat, "-")):
            means.setdefault(key, []).append(iou)
    print(md_table(HEADERS, rows))
    print()
    print(md_table(["categories", "count", *(f"IoU3D (%), {b}" for b in BOXES)],
                   [[k, len(v), *(f"{x:.1f}" for x in np.mean(v, axis=0))] for k, v in means.items() if k != "-"]))


if __name__ == "__main__":
    main()
