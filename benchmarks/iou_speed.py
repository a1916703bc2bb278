"""3D IoU speed: pairs per second of ``pairwise_iou_3d`` on 100 x 100 random rotated boxes (target >= 20,000/s).

Two sets of 100 + 100 boxes: ``scene`` (centres in a 4 m cube, sizes 0.3-2 m: some pairs are far apart and
skipped by the bounding-sphere test) and ``overlapping`` (every pair's bounding spheres meet, so every pair runs
the full intersection kernel). Reports the median of a few repeats (wall clock and process CPU time) and, on a
random sample of pairs, the largest deviation from the independent scipy reference of tests/test_metrics.py.
Prints one JSON object.
Usage: ``python benchmarks/iou_speed.py [--boxes 100] [--repeats 7] [--sample 300]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--boxes", type=int, default=100, help="boxes per side (pairs = boxes^2)")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--sample", type=int, default=300, help="pairs checked against the reference")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    import numpy as np
    from scipy.spatial.transform import Rotation

    from catfree3d.metrics import pairwise_iou_3d
    from catfree3d.runtime.geometry import box_corners

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_metrics import ref_iou_giou  # the independent scipy reference

    rng = np.random.default_rng(args.seed)
    n = args.boxes

    def boxes(spread: float) -> np.ndarray:
        centre = rng.uniform(-spread, spread, (n, 3)) + np.array([0.0, 0.0, 10.0])
        rot = Rotation.random(n, random_state=rng).as_matrix()
        return box_corners(centre, rng.uniform(0.3, 2.0, (n, 3)), rot)

    report: dict[str, object] = {"boxes": f"{n} x {n}", "repeats": args.repeats}
    for name, spread in (("scene", 2.0), ("overlapping", 0.15)):
        a, b = boxes(spread), boxes(spread)
        pairwise_iou_3d(a[:10], b[:10])  # warm-up
        times, cpu = [], []
        for _ in range(args.repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            iou = pairwise_iou_3d(a, b)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        i, j = rng.integers(0, n, args.sample), rng.integers(0, n, args.sample)
        ref = np.array([ref_iou_giou(a[p], b[q])[0] for p, q in zip(i, j)])
        report[name] = {
            "pairs_per_s": round(n * n / statistics.median(times)),
            "median_s": round(statistics.median(times), 4),
            "pairs_per_cpu_s": round(n * n / statistics.median(cpu)),  # less sensitive to a busy machine
            "overlapping_fraction": round(float((iou > 0).mean()), 3),
            "max_abs_diff_vs_reference": float(np.abs(iou[i, j] - ref).max()),
            "max_rel_diff_vs_reference": float((np.abs(iou[i, j] - ref) / np.maximum(ref, 1e-12))[ref > 0].max()),
        }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
