"""Whether the model's boxes come out too low or too flat: predicted over GT height and footprint, per category.

For the first ``--limit`` images of an Omni3D file (a synthetic split or real photos), each evaluated object is
predicted as eval does with the GT 2D box rule (tight boxes told tight), the GT centre depth, seed 0. Printed
(Markdown), per category and over all objects: the median ratio of the model's height to the GT's, of its
footprint's longer side and of its shorter side (a box turned a quarter about its vertical axis is the same box
with w and l swapped), and the share of objects whose height is more than 10% low. A ratio near 1 on the
synthetic splits and well below 1 on photos of the same categories says the error comes with the photos'
appearance, not with the geometry of the views.

    python benchmarks/height_bias.py --data data/outdoor/test.json --limit 250
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from catfree3d.evaluation.context import ImageContext
from catfree3d.evaluation.evaluate import load_eval_data
from catfree3d.evaluation.model_method import load_pipeline
from catfree3d.evaluation.report import md_table

HEADERS = ["category", "objects", "height ratio", "long side ratio", "short side ratio", "height > 10% low"]


def _shape(dims: np.ndarray) -> np.ndarray:
    """(N, 3) [h, longer footprint side, shorter footprint side] of dimensions (N, 3) [w, h, l] m."""
    return np.stack([dims[:, 1], np.maximum(dims[:, 0], dims[:, 2]), np.minimum(dims[:, 0], dims[:, 2])], axis=1)


def ratios(data: Path, limit: int, image_root: Path | None, bundle: Path | None,
           threads: int | None) -> dict[str, list[np.ndarray]]:
    """Per category, one (3,) array per evaluated object: the model's height, longer and shorter footprint side
    over the GT's."""
    pipeline, _ = load_pipeline(bundle, threads)
    out: dict[str, list[np.ndarray]] = {}
    for record in load_eval_data(data, image_root).images[:limit]:
        ctx = ImageContext.from_record(record)
        if not ctx.objects:
            continue
        pred = pipeline.predict(ctx.image_rgb, ctx.boxes, ctx.depths, record.K, seed=0)
        gt = np.array([obj.dimensions for obj in ctx.objects])
        for obj, r in zip(ctx.objects, _shape(pred.dims) / _shape(gt)):
            out.setdefault(obj.category, []).append(r)
    return out


def _row(name: str, values: list[np.ndarray]) -> list[object]:
    v = np.array(values)
    return [name, len(v), *(f"{x:.2f}" for x in np.median(v, axis=0)), f"{100.0 * np.mean(v[:, 0] < 0.9):.0f}%"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--limit", type=int, default=250)
    parser.add_argument("--image-root", type=Path, default=None, help="folder relative image paths resolve to")
    parser.add_argument("--bundle", type=Path, default=None)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    per_cat = ratios(args.data, args.limit, args.image_root, args.bundle, args.threads)
    rows = [_row(cat, per_cat[cat]) for cat in sorted(per_cat)]
    rows.append(_row("all objects", [r for v in per_cat.values() for r in v]))
    print(md_table(HEADERS, rows))


if __name__ == "__main__":
    main()
