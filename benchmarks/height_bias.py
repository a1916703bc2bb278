"""Whether the model's boxes come out too low or too flat: predicted over GT height and footprint, per category.

For the first ``--limit`` images of an Omni3D file (a synthetic split or real photos), each evaluated object is
predicted as eval does with the GT 2D box rule (tight boxes told tight), the GT centre depth, seed 0. Printed
(Markdown), per category and over all objects: the median ratio of the model's height to the GT's, of its
footprint's longer side and of its shorter side (a box turned a quarter about its vertical axis is the same box
with w and l swapped), and the share of objects whose height is more than 10% low; then the same over all
objects by the image's shape (width / height) and by whether the image border cuts the object. A ratio near 1 on
the synthetic splits, for every image shape and cut or not, and well below 1 on photos of the same categories
says the error comes with the photos' appearance, not with the geometry of the views. ``--category`` keeps one
category.

    python benchmarks/height_bias.py --data data/outdoor/test.json --limit 250 --category car
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from catfree3d.evaluation.context import ImageContext
from catfree3d.evaluation.evaluate import load_eval_data
from catfree3d.evaluation.model_method import load_pipeline
from catfree3d.evaluation.report import md_table

HEADERS = ["objects", "count", "height ratio", "long side ratio", "short side ratio", "height > 10% low"]


def _shape(dims: np.ndarray) -> np.ndarray:
    """(N, 3) [h, longer footprint side, shorter footprint side] of dimensions (N, 3) [w, h, l] m."""
    return np.stack([dims[:, 1], np.maximum(dims[:, 0], dims[:, 2]), np.minimum(dims[:, 0], dims[:, 2])], axis=1)


#: Image shapes (width / height) of the second table: (name, lower bound); a shape takes the last bound below it.
SHAPES = (("image aspect under 1.5", 0.0), ("image aspect 1.5-2.5", 1.5), ("image aspect 2.5 and over", 2.5))
#: An object is cut by the image border when its truncation exceeds this.
CUT = 0.05


def ratios(data: Path, limit: int, image_root: Path | None, bundle: Path | None, threads: int | None,
           category: str | None = None) -> list[tuple[str, str, bool, np.ndarray]]:
    """One entry per evaluated object (of ``category`` only, when given): its category, its image's shape
    (:data:`SHAPES`), whether the image border cuts it, and the model's height, longer and shorter footprint side
    over the GT's (3,)."""
    pipeline, _ = load_pipeline(bundle, threads)
    out = []
    for record in load_eval_data(data, image_root).images[:limit]:
        ctx = ImageContext.from_record(record)
        keep = [k for k, obj in enumerate(ctx.objects) if category in (None, obj.category)]
        if not keep:
            continue
        pred = pipeline.predict(ctx.image_rgb, ctx.boxes[keep], ctx.depths[keep], record.K, seed=0)
        gt = np.array([ctx.objects[k].dimensions for k in keep])
        shape = [name for name, lo in SHAPES if record.width / record.height >= lo][-1]
        for k, r in zip(keep, _shape(pred.dims) / _shape(gt)):
            obj = ctx.objects[k]
            out.append((obj.category, shape, obj.truncation > CUT, r))
    return out


def _row(name: str, values: list[np.ndarray]) -> list[object]:
    """A table row: ``name``, the objects, the medians of the three ratios, the share more than 10% low."""
    v = np.array(values)
    return [name, len(v), *(f"{x:.2f}" for x in np.median(v, axis=0)), f"{100.0 * np.mean(v[:, 0] < 0.9):.0f}%"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--limit", type=int, default=250)
    parser.add_argument("--image-root", type=Path, default=None, help="folder relative image paths resolve to")
    parser.add_argument("--bundle", type=Path, default=None)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--category", default=None, help="only this category's objects")
    args = parser.parse_args()
    got = ratios(args.data, args.limit, args.image_root, args.bundle, args.threads, args.category)
    categories = sorted({cat for cat, _, _, _ in got})
    rows = [_row(cat, [r for c, _, _, r in got if c == cat]) for cat in categories]
    rows.append(_row("all of them", [r for _, _, _, r in got]))
    print(md_table(HEADERS, rows))
    print()
    groups = [(name, [r for _, shape, _, r in got if shape == name]) for name, _ in SHAPES]
    groups += [("cut by the border", [r for _, _, cut, r in got if cut]),
               ("whole", [r for _, _, cut, r in got if not cut])]
    print(md_table(HEADERS, [_row(name, values) for name, values in groups if values]))


if __name__ == "__main__":
    main()
