"""Synthetic data generation speed: images per second, one process (targets: indoor >= 25 images/s at 512 x 512,
outdoor >= 20 images/s at --size 384).

Runs ``catfree3d.synth.writer.generate`` (scene sampling, rasterising, ground truth, photo look, JPEG + depth PNG
encoding, atomic writes, JSON) into a temporary folder after a warm-up that loads the numba kernels, and times the
stages of single images on the side. Prints one JSON object with images per second of wall time and of the
process's CPU time (the latter varies less when other jobs share the machine). Usage:
``python benchmarks/synth_speed.py [--images 200] [--size 512] [--scene indoor|outdoor|mixed]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=200)
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument("--scene", default="indoor", choices=("indoor", "outdoor", "mixed"))
    args = parser.parse_args()

    import cv2
    import numpy as np

    from catfree3d.synth.render import render_scene
    from catfree3d.synth.scene import allowed_categories
    from catfree3d.synth.writer import generate, sample_any, scene_rng

    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        generate(tmp, 4, seed=args.seed + 1, size=args.size, scene=args.scene)  # warm-up: numba kernels
        t0, c0 = time.perf_counter(), time.process_time()
        _, n_obj = generate(tmp, args.images, seed=args.seed, size=args.size, scene=args.scene)
        total, cpu = time.perf_counter() - t0, time.process_time() - c0
    names = allowed_categories("train", scene=args.scene)
    t_scene, t_render = [], []
    for i in range(min(args.images, 50)):
        a = time.perf_counter()
        scene = sample_any(scene_rng(args.seed, "train", i), args.size, "train", names, args.scene)
        b = time.perf_counter()
        render_scene(scene)
        c = time.perf_counter()
        t_scene.append(b - a)
        t_render.append(c - b)
    print(json.dumps({
        "scene": args.scene, "images": args.images, "size": args.size, "objects_per_image": round(n_obj / args.images, 2),
        "images_per_s": round(args.images / total, 1),
        "images_per_cpu_s": round(args.images / cpu, 1),  # CPU time of this process: less noisy on a shared machine
        "median_ms": {"scene_sampling": round(1e3 * statistics.median(t_scene), 2),
                      "render_and_gt": round(1e3 * statistics.median(t_render), 2),
                      "whole_image_mean": round(1e3 * total / args.images, 2)},
        "cpu_count": os.cpu_count(), "numpy": np.__version__,
    }))


if __name__ == "__main__":
    main()
