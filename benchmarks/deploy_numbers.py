"""The numbers of docs/DEPLOY.md: resident memory of a loaded detector and of one prediction, fp32 vs int8 latency.

Usage (from the repository root)::

    python benchmarks/deploy_numbers.py [--bundle sdk/models/default] [--threads 2] [--repeats 30] [--json out.json]

Each variant (the bundle's fp32 graphs, then each manifest variant such as int8) is measured in a fresh process so
that its memory is its own: resident set size (VmRSS, MiB) after importing catfree3d.detector, numpy,
onnxruntime and OpenCV, after ``Detector3D(bundle, variant=..., threads=...)`` and after the first
prediction, and the process's peak (VmHWM); then the median and 90th percentile latency of ``repeats`` more
predictions. The input is the shipped example (``examples/scene.jpg``, its 6 boxes and depths, ``examples/K.json``),
10 proposals, 1 DDIM step. Prints a Markdown table (and writes JSON with ``--json``). Linux only (reads /proc).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _rss_mib(field: str = "VmRSS") -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no {field} in /proc/self/status")


def child(bundle: str, variant: str | None, threads: int, repeats: int) -> dict:
    """Measure one variant in this process (see the module docstring)."""
    base = _rss_mib()
    import cv2  # noqa: F401 - counted in "imported": the libraries every prediction needs
    import onnxruntime  # noqa: F401

    from catfree3d.detector import Detector3D

    imported = _rss_mib()
    detector = Detector3D(bundle, variant=variant, threads=threads)
    loaded = _rss_mib()
    objects = json.loads((REPO / "examples" / "boxes.json").read_text())
    K = json.loads((REPO / "examples" / "K.json").read_text())
    image = str(REPO / "examples" / "scene.jpg")
    args = (image, [o["bbox"] for o in objects], [o["depth"] for o in objects], K)
    start = time.perf_counter()
    detector.predict(*args)
    first = time.perf_counter() - start
    predicted = _rss_mib()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        detector.predict(*args)
        times.append(time.perf_counter() - start)
    times.sort()
    return {
        "variant": variant or "fp32", "objects": len(objects), "threads": threads, "repeats": repeats,
        "rss_mib": {"python": base, "imported": imported, "loaded": loaded, "after_prediction": predicted,
                    "peak": _rss_mib("VmHWM")},
        "first_prediction_ms": first * 1e3,
        "median_ms": statistics.median(times) * 1e3,
        "p90_ms": times[min(len(times) - 1, int(0.9 * len(times)))] * 1e3,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bundle", default=str(REPO / "sdk" / "models" / "default"))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        variant = None if args.child == "fp32" else args.child
        print(json.dumps(child(args.bundle, variant, args.threads, args.repeats)))
        return

    manifest = json.loads((Path(args.bundle) / "manifest.json").read_text())
    load_before = os.getloadavg()[0]
    results = []
    for variant in ["fp32", *sorted(manifest.get("variants") or {})]:
        out = subprocess.run([sys.executable, __file__, "--bundle", args.bundle, "--threads", str(args.threads),
                              "--repeats", str(args.repeats), "--child", variant],
                             capture_output=True, text=True, check=True).stdout
        results.append(json.loads(out.strip().splitlines()[-1]))
    report = {"bundle": Path(args.bundle).name, "checkpoint_sha256": manifest["checkpoint"]["sha256"],
              "machine": f"{platform.system()} {platform.machine()}, {platform.python_implementation()} "
                         f"{platform.python_version()}", "cpus": os.cpu_count(),
              "load_average_1min": {"before": load_before, "after": os.getloadavg()[0]}, "results": results}
    print(f"bundle `{report['bundle']}` (checkpoint {report['checkpoint_sha256'][:12]}), {report['machine']}, "
          f"{report['cpus']} CPUs (1-minute load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after), "
          f"{args.threads} threads, {results[0]['objects']} objects, median (p90) of {args.repeats} predictions\n")
    print("| variant | RSS after import | loaded detector | after one prediction | peak | first prediction "
          "| latency |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        m = r["rss_mib"]
        print(f"| {r['variant']} | {m['imported']:.0f} MiB | {m['loaded']:.0f} MiB (+{m['loaded'] - m['imported']:.0f})"
              f" | {m['after_prediction']:.0f} MiB (+{m['after_prediction'] - m['loaded']:.0f}) | {m['peak']:.0f} MiB "
              f"| {r['first_prediction_ms']:.0f} ms | {r['median_ms']:.1f} ms ({r['p90_ms']:.1f}) |")
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
