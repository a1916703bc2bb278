"""Scale check: the same scene with every depth scaled by k must give every box scaled by k.

Runs the bundle on the images of ``--data`` (GT 2D boxes, GT centre depths, then the same depths as surface depths)
at depth scales 0.2, 1 and 5, and prints the largest relative deviation of the scaled boxes' dimensions and centres
from k times the unscaled ones, and of their confidences.

    python benchmarks/scale_check.py --data data/outdoor/test.json --limit 100
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from catfree3d.data import IgnoreRules, load_omni3d
from catfree3d.evaluation.model_method import load_pipeline
from catfree3d.evaluation.context import ImageContext

SCALES = (0.2, 5.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--bundle", type=Path, default=None)
    parser.add_argument("--limit", type=int, default=100)
    args = parser.parse_args()
    pipeline, name = load_pipeline(args.bundle, None)
    worst = {"dims": 0.0, "center": 0.0, "confidence": 0.0}
    n = 0
    for record in load_omni3d(args.data, rules=IgnoreRules.test()).images[: args.limit]:
        ctx = ImageContext.from_record(record)
        if not ctx.objects:
            continue
        for surface in (False, True):
            flags = np.full(len(ctx.boxes), surface)
            base = pipeline.predict(ctx.image_rgb, ctx.boxes, ctx.depths, record.K, surface=flags)
            for k in SCALES:
                got = pipeline.predict(ctx.image_rgb, ctx.boxes, k * ctx.depths, record.K, surface=flags)
                worst["dims"] = max(worst["dims"], float(np.max(np.abs(got.dims / (k * base.dims) - 1))))
                worst["center"] = max(worst["center"], float(np.max(
                    np.linalg.norm(got.center - k * base.center, axis=-1) / np.linalg.norm(k * base.center, axis=-1))))
                worst["confidence"] = max(worst["confidence"], float(np.max(np.abs(got.confidence - base.confidence))))
        n += len(ctx.objects)
    print(json.dumps({"bundle": name, "objects": n, "scales": SCALES, "max_relative_dims_deviation": worst["dims"],
                      "max_relative_centre_deviation": worst["center"],
                      "max_confidence_change": worst["confidence"]}, indent=2))


if __name__ == "__main__":
    main()
