"""Bundles side by side over the shifts from the synthetic test splits to what users give a bundle.

A candidate that wins on the images as rendered can lose where users' inputs differ from them, and the real photos
at hand are too few to say so alone (real-mini: nine KITTI objects, two SUN RGB-D ones). So this runs each
``--bundle`` (the first is the reference) through ``catfree3d eval``'s own code on:

- each synthetic split (``--streets``, ``--rooms``; the first ``--limit`` images, ``--seeds`` seeds), the images as
  rendered and under every shift of :data:`SHIFTS` that the split supports: night and haze
  (``--image-condition``), surface depths read from the depth map by the box rule, over each object's mask, from
  a sensor-like map and from a 64-beam LiDAR's returns (``--depth-source map|map-masked``, ``--depth-map-degrade``),
  a monocular network's depth (``--depth-source noisy``), a detector's boxes and the paper's box noise
  (``--box-noise``), projected boxes (``--prompt-boxes projected``); a last row per split keeps the objects under
  32 px tall of the rendered images, the far objects of driving frames;
- each source of the real photos ``--real`` (``benchmarks/real_photos.py``), with GT prompts: told tight (as a
  detector's boxes), told exact (as an annotator's), and told projected for each ``--projected`` source.

It prints two Markdown tables: IoU3D % (category averages) per row, a column per bundle with its change against the
reference, and under them each bundle's mean change over the synthetic shift rows and how many of those it wins or
loses by ``MARGIN`` points or more; then each real object's IoU3D per bundle (seed 0) with its 2D box height,
since a few objects decide the real rows. Writes ``shifts.json`` to ``--out`` and each evaluation's folder under
``--out/<bundle>/``; ``--resume`` reuses the synthetic ones already there, so a stopped suite goes on where it
stopped and another bundle can join a finished one. Each evaluation says its row on stderr as it ends. About six
minutes a bundle on two cores at the defaults (17 minutes for three).

    python benchmarks/shift_suite.py --bundle sdk/models/default --bundle runs/bundle32_soup --out runs/shifts \
        --real path/to/real_mini.json --projected kitti
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from catfree3d.atomic import write_text_atomic
from catfree3d.box_noise import BoxNoise
from catfree3d.depth_degrade import MapDegradation
from catfree3d.evaluation.evaluate import (
    EvalConfig,
    display_path,
    load_eval_data,
    run_eval,
)
from catfree3d.evaluation.report import md_table
from catfree3d.runtime.sessions import shared_thread_pool
from real_photos import (  # benchmarks/real_photos.py, beside this script
    evaluate_sources,
    sources_of,
)

#: The splits a shift applies to: streets and rooms, or streets only (haze needs far depths to show; a LiDAR and
#: projected boxes are the driving case).
BOTH, STREETS = ("streets", "rooms"), ("streets",)
#: Points of IoU3D a row must move by to count as won or lost.
MARGIN = 0.5
#: Objects under this 2D box height (px, original image) make the small-objects row.
SMALL_PX = 32.0


@dataclass(frozen=True)
class Shift:
    """One row: ``catfree3d eval`` options (``EvalConfig`` fields) on the splits named in ``splits``."""

    name: str
    splits: tuple[str, ...]
    options: dict = field(default_factory=dict)


SHIFTS: tuple[Shift, ...] = (
    Shift("as rendered", BOTH),
    Shift("night", BOTH, {"image_condition": "night"}),
    Shift("haze", STREETS, {"image_condition": "haze"}),
    Shift("depth map, box rule", BOTH, {"depth_source": "map"}),
    Shift("depth map over masks", BOTH, {"depth_source": "map-masked"}),
    Shift("sensor depth map (edges smeared 1.5 px, 2% noise), box rule", BOTH,
          {"depth_source": "map", "depth_map_degrade": MapDegradation.parse("1.5,0.02")}),
    Shift("LiDAR, 64 beams, over masks", STREETS,
          {"depth_source": "map-masked", "depth_map_degrade": MapDegradation.parse("0,0,lidar64")}),
    Shift("monocular depth (10% noise)", BOTH, {"depth_source": "noisy"}),
    Shift("detector boxes (0.1, 0.1 of each box)", BOTH, {"box_noise": BoxNoise(0.1, 0.1, relative=True)}),
    Shift("paper box noise (0.05, 0.05)", BOTH, {"box_noise": BoxNoise(0.05, 0.05)}),
    Shift("projected boxes", STREETS, {"prompt_boxes": "projected"}),
)


def slug(text: str) -> str:
    """A folder name for a row."""
    return "".join(c if c.isalnum() else "_" for c in text).strip("_")[:60]


def small_objects(summary: dict) -> tuple[float, int]:
    """IoU3D (fraction) over the objects under :data:`SMALL_PX` tall (objects averaged, as eval's per-height
    table) and their count, from an eval summary."""
    bins = [b for b in summary["by_height"] if b["high"] is not None and b["high"] <= SMALL_PX and b["n"]]
    n = sum(b["n"] for b in bins)
    return (sum(b["iou3d"] * b["n"] for b in bins) / n if n else float("nan")), n


def summary_of(config: EvalConfig, resume: bool) -> dict:
    """``run_eval(config)``'s summary, or with ``resume`` the one its folder already holds from a run on the same
    data, image count and seeds (a suite stopped part way, or extended by a bundle, goes on from there)."""
    path = config.out / "metrics.json"
    if resume and path.is_file():
        saved = json.loads(path.read_text(encoding="utf-8"))
        meta, summary = saved["meta"], saved["results"][0]
        n_images = len(load_eval_data(config.data, config.image_root).images[: config.limit])
        if (meta["data"] == display_path(config.data) and meta["n_images_visited"] == n_images
                and summary["seeds"] == list(range(config.seeds))):
            return summary
    return run_eval(config)


def synthetic_rows(bundle: Path, splits: dict[str, Path], out: Path, limit: int, seeds: int, threads: int,
                   resume: bool = False) -> list[dict]:
    """Every shift on every split it applies to, then each split's small-objects row: dicts of split, row,
    objects, IoU3D (fraction), NHD and ``shift`` (False for the images as rendered and the small objects).
    ``resume``: see :func:`summary_of`."""
    rows, small = [], []
    for shift in SHIFTS:
        for split in shift.splits:
            if split not in splits:
                continue
            config = EvalConfig(data=splits[split], out=out / f"{split}_{slug(shift.name)}", bundle=bundle,
                                seeds=seeds, limit=limit, threads=threads, gallery=1, **shift.options)
            summary = summary_of(config, resume)
            avg = summary["average"]["all"]
            rows.append({"split": split, "row": shift.name, "objects": summary["n_objects"],
                         "iou3d": avg["iou3d"], "nhd": avg["nhd"], "shift": bool(shift.options)})
            print(f"{bundle.name}: {split}, {shift.name}: IoU3D {100 * avg['iou3d']:.1f}%", file=sys.stderr, flush=True)
            if not shift.options:
                iou, n = small_objects(summary)
                small.append({"split": split, "row": f"as rendered, objects under {SMALL_PX:.0f} px tall",
                              "objects": n, "iou3d": iou, "nhd": None, "shift": False})
    return rows + small


def real_rows(bundle: Path, sources: dict[str, Path], image_root: Path, out: Path, seeds: int,
              projected: tuple[str, ...]) -> list[dict]:
    """The model's rows of each real source of ``sources`` (``real_photos.sources_of``; images under
    ``image_root``): ``real_photos.evaluate_sources``' rows told tight, exact and projected."""
    _, results = evaluate_sources(sources, image_root, out, bundle, seeds, projected=projected)
    rows = []
    for key, r in results.items():
        source, name = key.split("/")
        if name.startswith("model") and source != "all":
            told = {"model": "told tight", "model_exact": "told exact", "model_projected": "told projected"}[name]
            rows.append({"split": f"real: {source}", "row": told, "objects": r["n"], "iou3d": r["iou3d"],
                         "nhd": r["nhd"], "shift": False})
    return rows


def real_objects(bundle: Path, sources: dict[str, Path], image_root: Path) -> list[dict]:
    """Each evaluated object of each real source (Omni3D test ignore rules, GT 2D-box rule told tight, GT centre
    depth, seed 0): its source, category, depth (m), 2D box height (px) and IoU3D (fraction)."""
    from catfree3d.detector import Detector3D
    from catfree3d.gt_prompts import gt_box_2d
    from catfree3d.metrics import iou_3d

    detector = Detector3D(bundle)
    out = []
    for source, image in ((s, im) for s, path in sources.items() if s != "all"
                          for im in load_eval_data(path, image_root).images):
        objects = [o for o in image.objects if not o.ignore]
        if not objects:
            continue
        boxes = np.array([gt_box_2d(o, image.K, (image.width, image.height))[0] for o in objects])
        detector.set_image(image.file_path)
        pred = detector.predict_boxes(boxes, [o.depth for o in objects], image.K)
        ious = iou_3d(np.array([p.bbox3D_cam for p in pred]), np.array([o.bbox3D_cam for o in objects]))
        for obj, box, iou in zip(objects, boxes, np.atleast_1d(ious)):
            out.append({"source": source, "category": obj.category,
                        "depth_m": obj.depth, "box_height_px": float(box[3] - box[1]), "iou3d": float(iou)})
    return out


def table(names: list[str], results: dict[str, list[dict]]) -> tuple[str, list[str]]:
    """The rows table (IoU3D %, each bundle's change against the first) and one line per bundle after the first:
    its mean change over the synthetic shift rows and the rows it wins and loses by :data:`MARGIN`."""
    ref = results[names[0]]
    lines, body = [], []
    for i, row in enumerate(ref):
        cells = [row["split"], row["row"], row["objects"], f"{100 * row['iou3d']:.1f}"]
        for name in names[1:]:
            v = results[name][i]["iou3d"]
            cells.append(f"{100 * v:.1f} ({100 * (v - row['iou3d']):+.1f})")
        body.append(cells)
    for name in names[1:]:
        deltas = [100 * (b["iou3d"] - a["iou3d"]) for a, b in zip(ref, results[name]) if a["shift"]]
        won, lost = sum(d >= MARGIN for d in deltas), sum(d <= -MARGIN for d in deltas)
        lines.append(f"{name}: mean change over the {len(deltas)} synthetic shift rows {np.mean(deltas):+.2f} points; "
                     f"{won} won and {lost} lost by {MARGIN} or more")
    return md_table(["data", "row", "objects", *names], body), lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, action="append", required=True,
                        help="a bundle folder (repeatable; the first is the reference)")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--streets", type=Path, default=Path("data/outdoor/test.json"))
    parser.add_argument("--rooms", type=Path, default=Path("data/synth/test.json"))
    parser.add_argument("--real", type=Path, default=None, help="real photos in Omni3D format (e.g. real-mini)")
    parser.add_argument("--projected", action="append", default=[], metavar="SOURCE",
                        help="a real source whose 2D boxes are projected 3D boxes (e.g. kitti)")
    parser.add_argument("--limit", type=int, default=300)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--real-seeds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--resume", action="store_true",
                        help="reuse each synthetic evaluation already under --out (same data, images and seeds)")
    args = parser.parse_args()
    names = [b.name for b in args.bundle]
    if len(set(names)) != len(names):
        parser.error(f"--bundle: the folders' names must differ (they head the columns), got {names}")
    splits = {name: path for name, path in (("streets", args.streets), ("rooms", args.rooms)) if path.is_file()}
    if not splits and args.real is None:
        parser.error("no synthetic split found (--streets, --rooms) and no --real: nothing to evaluate")
    shared_thread_pool(args.threads)  # the real photos' evaluations take the pool as it is, whichever runs first
    results, objects = {}, {}
    for bundle, name in zip(args.bundle, names):
        rows = synthetic_rows(bundle, splits, args.out / name, args.limit, args.seeds, args.threads, args.resume)
        if args.real is not None:
            sources = sources_of(args.real, args.out / name / "real")
            rows += real_rows(bundle, sources, args.real.parent, args.out / name / "real", args.real_seeds,
                              tuple(args.projected))
            objects[name] = real_objects(bundle, sources, args.real.parent)
            print(f"{name}: real photos done", file=sys.stderr, flush=True)
        results[name] = rows
    write_text_atomic(args.out / "shifts.json", json.dumps({"bundles": names, "rows": results,
                                                            "real_objects": objects}, indent=2) + "\n")
    text, lines = table(names, results)
    print(text)
    print()
    print("\n".join(lines))
    if objects:
        ref = objects[names[0]]
        body = [[o["source"], o["category"], f"{o['depth_m']:.1f}", f"{o['box_height_px']:.0f}"]
                + [f"{100 * objects[n][i]['iou3d']:.1f}" for n in names] for i, o in enumerate(ref)]
        print()
        print(md_table(["photos", "category", "depth (m)", "2D box height (px)", *names], body))


if __name__ == "__main__":
    main()
