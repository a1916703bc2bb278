"""How far the ``--depth-map`` rule's depth lies from the box centre, for the median and lower percentiles of the
box's central region and of the whole box.

For the first ``--limit`` images of a split with depth maps, each evaluated object's central region (the
``--depth-map`` rule's: the central 50% x 50% of its GT 2D box) and its whole GT 2D box give a depth per
percentile. Printed: the offset e = (centre depth - rule depth) / largest box dimension, its median, the share of
objects with |e| > 0.5 and > 1 (gross errors, e.g. background seen through a table), and its spread p90 - p10;
then the share of gross errors per category. The shipped bundle's prompt takes the central p25 as the depth and the
whole box's percentiles around it as the ``dq`` fields (:mod:`catfree3d.runtime.prompts`), so it can tell which
one to believe.

The ``mask`` rules read the same percentiles over the object's own visible pixels instead, as a segmenting
detector's mask (YOLO's or Mask R-CNN's segmentation head) would give them: the pixels of the GT 2D box whose
depth-map point (back-projected through K) lies inside the GT 3D box, grown a little
(:func:`catfree3d.depth_prompts.visible_depths`). An object without such a pixel
(hidden behind others) takes the central region's percentile instead, as a caller without a mask for it would
(for ``mask p25``, the shipped rule); the count is printed.

    python benchmarks/surface_rule.py --data data/outdoor/test.json --limit 250
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from catfree3d.data import load_omni3d
from catfree3d.depth_prompts import record_depth_map, visible_depths
from catfree3d.gt_prompts import gt_box_2d
from catfree3d.inputs import depth_region

#: (rule name, region: a fraction of the box or "mask" for the object's visible pixels, percentile).
RULES = (("median", 0.5, 50), ("p40", 0.5, 40), ("p25 (the shipped rule)", 0.5, 25), ("p10", 0.5, 10),
         ("whole box p25", 1.0, 25), ("whole box p10", 1.0, 10),
         ("mask p50", "mask", 50), ("mask p25", "mask", 25), ("mask p10", "mask", 10))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--limit", type=int, default=250)
    args = parser.parse_args()
    offsets: dict[str, list[float]] = {name: [] for name, _, _ in RULES}
    categories: list[str] = []
    no_mask = 0
    for rec in load_omni3d(args.data).images[: args.limit]:
        depth = record_depth_map(rec)
        if depth is None:
            continue
        for obj in rec.objects:
            if obj.ignore:
                continue
            box = gt_box_2d(obj, rec.K, (rec.width, rec.height))[0]
            regions = {}
            for fraction in (0.5, 1.0):
                c0, c1, r0, r1 = depth_region(box, (rec.width, rec.height), fraction)
                values = depth[r0:r1, c0:c1]
                regions[fraction] = values[np.isfinite(values)]
            if not regions[0.5].size:
                continue
            regions["mask"] = visible_depths(depth[r0:r1, c0:c1], (c0, r0), rec.K, obj)
            if not regions["mask"].size:
                no_mask += 1
                regions["mask"] = regions[0.5]
            categories.append(obj.category)
            for name, fraction, q in RULES:
                offsets[name].append((obj.depth - np.percentile(regions[fraction], q)) / max(obj.dimensions))
    print("| rule | objects | median offset | abs offset > 0.5 | abs offset > 1 | p90 - p10 |\n|---|---|---|---|---|---|")
    for name, e in offsets.items():
        e_arr = np.array(e)
        print(f"| {name} | {len(e_arr)} | {np.median(e_arr):+.3f} | {100 * np.mean(np.abs(e_arr) > 0.5):.1f}% | "
              f"{100 * np.mean(np.abs(e_arr) > 1):.1f}% | {np.percentile(e_arr, 90) - np.percentile(e_arr, 10):.3f} |")
    print(f"\nThe mask rules: {no_mask} of {len(categories)} objects have no visible pixel and take the central region's.")
    names = [name for name, _, _ in RULES]
    print("\n| category | objects | " + " | ".join(f"{n}: abs offset > 1" for n in names) + " |")
    print("|---|---|" + "---|" * len(names))
    cats = np.array(categories)
    for cat in sorted(set(categories)):
        pick = cats == cat
        shares = [100 * np.mean(np.abs(np.array(offsets[n])[pick]) > 1) for n in names]
        print(f"| {cat} | {int(pick.sum())} | " + " | ".join(f"{s:.0f}%" for s in shares) + " |")


if __name__ == "__main__":
    main()
