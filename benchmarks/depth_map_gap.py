"""Where the depth-map gap comes from: how much of it the box centre's depth along its viewing ray accounts for.

``catfree3d eval --depth-source map`` prompts each object with the visible-surface depth that the ``--depth-map``
rule reads from the split's depth map, and the model then predicts how far behind that surface the box centre
lies (``dz``). For the first ``--limit`` images of a split, each evaluated object whose box has a surface depth is
predicted twice, as eval does (GT 2D boxes, seed 0): with the GT centre depth, and with the map's surface depth.
A third box is the second one slid along the viewing ray of its centre until the centre's camera z is the GT
one: the rotation, the dimensions and the centre's projection stay the model's. Its IoU3D against the first two
splits the gap in two: the part the centre's depth costs (what a better ``dz`` would win back), and the rest (the
other prompt changing the rotation and the dimensions). A fourth box tries a geometric fit in place of ``dz``: the
second one slid along its centre's ray until its own front face, read by the depth-map rule (a 12 x 12 grid of rays
over the box's central region, a ray that misses the box counting as farther than any hit), lies at the map's
depth. The last line gives, for the GT boxes, that rendered front face over the map's depth (median, 10th and 90th
percentiles): a box is a bounding volume, so its front face lies in front of the surface a sensor sees.
``--depth-map-degrade BLUR_PX,NOISE[,KEEP or lidarBEAMS]`` reads every map degraded as a real depth source's first,
as ``eval --depth-map-degrade`` does (catfree3d.depth_degrade).

Printed (Markdown): per category the objects, IoU3D (%) of the three boxes, and the median error of the
predicted centre depth, |z - z_GT| in metres and as a fraction of z_GT; then the averages over categories (the
paper's average, all and per group).

    python benchmarks/depth_map_gap.py --data data/outdoor/test.json --limit 150 [--depth-map-degrade 1.5,0.02]
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

from catfree3d.data import Omni3DDataset
from catfree3d.depth_degrade import MapDegradation
from catfree3d.evaluation.context import ImageContext
from catfree3d.evaluation.evaluate import load_eval_data
from catfree3d.evaluation.model_method import ModelMethod, load_pipeline
from catfree3d.evaluation.report import md_table
from catfree3d.metrics import iou_3d
from catfree3d.models_spec import DepthMapRule

#: The boxes of each object: centre-depth prompt, surface-depth prompt, that box at the GT centre depth, and at the
#: depth where its front face meets the map's.
BOXES = ("gt depth", "map depth", "map depth, centre at GT z", "map depth, front face fitted")
#: Rays per side of the grid over a box's central region that :func:`front_face` casts.
GRID = 12
HEADERS = ["category", "group", "objects", *(f"IoU3D (%), {b}" for b in BOXES), "median abs z error (m)",
           "median abs z error / z"]


def at_depth(corners: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Boxes (N, 8, 3) camera frame, m, slid along the viewing ray of their centre (the corners' mean) until its
    camera z is ``depth`` (N,) m: the same shape and rotation, the centre's projection unchanged."""
    centre = corners.mean(axis=1, keepdims=True)
    return corners - centre + centre * (depth / centre[:, 0, 2])[:, None, None]


def front_face(corners: np.ndarray, boxes: np.ndarray, K: np.ndarray, rule: DepthMapRule) -> np.ndarray:
    """The depth-map rule read off the boxes themselves: for corners (N, 8, 3) camera frame, m (the corner order of
    :func:`catfree3d.runtime.geometry.box_corners`) and their 2D boxes (N, 4) xyxy px, the rule's percentile of the
    depth (m) at which :data:`GRID` x :data:`GRID` rays through the box's central ``rule.region`` first meet the 3D
    box; a miss counts as farther than any hit (inf where the percentile falls on one)."""
    n = len(corners)
    center = corners.mean(axis=1)
    edges = np.stack([corners[:, 1] - corners[:, 0], corners[:, 3] - corners[:, 0], corners[:, 4] - corners[:, 0]], 1)
    half = np.linalg.norm(edges, axis=-1) / 2  # (N, 3) along the box's own x, y, z
    axes = edges / np.maximum(2 * half[..., None], 1e-12)  # (N, 3, 3) rows: unit axes
    g = (np.arange(GRID) + 0.5) / GRID - 0.5
    size = (boxes[:, 2:] - boxes[:, :2]) * rule.region
    mid = (boxes[:, :2] + boxes[:, 2:]) / 2
    u = mid[:, 0, None, None] + size[:, 0, None, None] * g[None, None, :]
    v = mid[:, 1, None, None] + size[:, 1, None, None] * g[None, :, None]
    pix = np.stack(np.broadcast_arrays(u, v, np.ones_like(u)), -1).reshape(n, -1, 3)
    rays = pix @ np.linalg.inv(K).T  # z = 1: a hit's ray parameter is its depth
    origin = np.einsum("nij,nj->ni", axes, -center)  # the camera in the box frame
    direction = np.einsum("nij,ngj->ngi", axes, rays)
    with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a ray in a face's plane: 0 / 0, a miss
        t1 = (-half[:, None] - origin[:, None]) / direction
        t2 = (half[:, None] - origin[:, None]) / direction
        near, far = np.nanmax(np.minimum(t1, t2), -1), np.nanmin(np.maximum(t1, t2), -1)
    depth = np.sort(np.where(far >= np.maximum(near, 0), near, np.inf), axis=-1)
    pos = rule.percentile / 100 * (depth.shape[1] - 1)
    lo, hi = depth[:, int(np.floor(pos))], depth[:, int(np.ceil(pos))]
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(hi), lo + (hi - lo) * (pos - np.floor(pos)), np.inf)


def fit_front_face(corners: np.ndarray, measured: np.ndarray, boxes: np.ndarray, K: np.ndarray,
                   rule: DepthMapRule, rounds: int = 3) -> np.ndarray:
    """Corners (N, 8, 3) slid along their centre's ray (by at most x2 or /2 a round) until :func:`front_face`
    equals the map's depth ``measured`` (N,) m; a box whose front face the rule cannot read stays."""
    out = corners.copy()
    for _ in range(rounds):
        face = front_face(out, boxes, K, rule)
        z = out.mean(axis=1)[:, 2]
        ok = np.isfinite(face)
        target = np.where(ok, np.clip(z + measured - np.where(ok, face, 0.0), 0.5 * z, 2.0 * z), z)
        out = at_depth(out, target)
    return out


def measure(data: Omni3DDataset, limit: int, bundle: Path | None, threads: int | None,
            degradation: MapDegradation | None = None) -> dict[str, dict[str, list]]:
    """Per category of the first ``limit`` images of ``data`` (loaded by eval's rules; maps degraded by
    ``degradation``): the IoU3D of each of :data:`BOXES` and the centre-depth error (m) of the surface-prompt box,
    one entry per evaluated object whose box holds a valid depth (the rule reads the whole box where its central
    region holds none)."""
    pipeline, _ = load_pipeline(bundle, threads)
    method = ModelMethod(pipeline)
    out: dict[str, dict[str, list]] = {}
    for record in data.images[:limit]:
        ctx = ImageContext.from_record(record)
        if not ctx.objects:
            continue
        ctx.map_degradation = degradation
        measured = ctx.map_depths(ctx.boxes, pipeline.spec.depth_map_rule)[0]
        keep = np.isfinite(measured)
        if not keep.any():
            continue
        none, tight = np.zeros(len(ctx.boxes), dtype=bool), np.full(len(ctx.boxes), "tight")
        centre = method.predict(ctx, ctx.boxes, ctx.depths, none, tight, seed=0).corners
        surface = method.predict(ctx, ctx.boxes, np.where(keep, measured, ctx.depths), keep, tight, seed=0).corners
        moved = at_depth(surface, ctx.depths)
        K, rule = np.asarray(ctx.record.K, dtype=np.float64), pipeline.spec.depth_map_rule
        fitted = fit_front_face(surface, measured, ctx.boxes, K, rule)
        gt_face = front_face(ctx.gt_corners, ctx.boxes, K, rule) / measured
        errors = np.abs(surface.mean(axis=1)[:, 2] - ctx.depths)
        for k in np.flatnonzero(keep):
            row = out.setdefault(ctx.objects[k].category, {"iou": [], "z_err": [], "z": [], "gt_face": []})
            row["iou"].append([float(iou_3d(b[k], ctx.gt_corners[k])) for b in (centre, surface, moved, fitted)])
            row["gt_face"].append(float(gt_face[k]))
            row["z_err"].append(float(errors[k]))
            row["z"].append(float(ctx.depths[k]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--limit", type=int, default=150)
    parser.add_argument("--bundle", type=Path, default=None)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--depth-map-degrade", type=MapDegradation.parse, default=None)
    args = parser.parse_args()
    data = load_eval_data(args.data, None)
    groups = {c.name: c.group or "-" for c in data.categories.values()}
    per_cat = measure(data, args.limit, args.bundle, args.threads, args.depth_map_degrade)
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
    faces = np.concatenate([r["gt_face"] for r in per_cat.values()])
    faces = faces[np.isfinite(faces)]
    print()
    print(f"GT boxes' front face (the rule read off the box) / the map's depth, {faces.size} objects: median "
          f"{np.median(faces):.3f}, 10th / 90th percentile {np.percentile(faces, 10):.3f} / "
          f"{np.percentile(faces, 90):.3f}")


if __name__ == "__main__":
    main()
