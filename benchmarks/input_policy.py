"""Input-size policy study: accuracy per 2D box height against backbone latency, for each letterbox option.

Options (the same trained bundle, only the backbone input changes):
- ``long384``: the first release's rule, long side 384 px (a 3.3:1 frame keeps 116 rows);
- ``budget147k``: the default pixel budget, about 384 x 384 = 147,456 px whatever the aspect ratio;
- ``budget295k``: twice that budget.

For each option: ``catfree3d eval`` on ``--data`` (GT boxes, GT centre depth, 1 seed) gives IoU3D / NHD per bin of
the 2D box height in the original image; the backbone's median latency (onnxruntime, ``--threads``) is measured on
a blank image of each aspect ratio present in the data. Both use one view (``--no-mirror``): the study is of the
letterbox, and the mirrored view doubles every option's backbone work alike. Writes ``report.md``, ``input_policy.json`` and
``input_policy.png`` to ``--out``.

    python benchmarks/input_policy.py --data data/outdoor/test.json --out docs/input_policy --limit 300
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections import Counter
from pathlib import Path

import numpy as np

from catfree3d.atomic import write_bytes_atomic, write_text_atomic
from catfree3d.data import load_omni3d
from catfree3d.evaluation.evaluate import EvalConfig, letterbox_override, run_eval
from catfree3d.evaluation.model_method import load_pipeline
from catfree3d.evaluation.report import fmt, md_table
from catfree3d.paths import display_path

OPTIONS = {"long384": {"input_long_side": 384}, "budget147k": {}, "budget295k": {"input_pixels": 294912}}


def backbone_ms(pipeline, image_spec, size: tuple[int, int], repeats: int) -> float:
    """Median wall time (ms) of letterbox + backbone on a blank image of ``size`` (W, H)."""
    image = np.full((size[1], size[0], 3), 127, dtype=np.uint8)
    pipeline.encode_image(image, image_spec=image_spec)  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        pipeline.encode_image(image, image_spec=image_spec)
        times.append(1000.0 * (time.perf_counter() - start))
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--bundle", type=Path, default=None)
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()

    records = load_omni3d(args.data, check_images=False).images[: args.limit]
    sizes = Counter((r.width, r.height) for r in records)
    pipeline, _ = load_pipeline(args.bundle, args.threads, mirror=False)
    results = {}
    for name, override in OPTIONS.items():
        image_spec = letterbox_override(pipeline.spec.image, override.get("input_pixels"),
                                        override.get("input_long_side"))
        summary = run_eval(EvalConfig(data=args.data, out=args.out / name, bundle=args.bundle, seeds=1,
                                      limit=args.limit, threads=args.threads, mirror=False, **override))
        latency = {f"{w}x{h}": backbone_ms(pipeline, image_spec, (w, h), args.repeats) for (w, h) in sizes}
        mean_ms = sum(latency[f"{w}x{h}"] * n for (w, h), n in sizes.items()) / sum(sizes.values())
        results[name] = {"by_height": summary["by_height"], "average": summary["average"],
                         "backbone_ms": latency, "backbone_ms_mean": mean_ms}
        print(f"{name}: mean backbone {mean_ms:.1f} ms, IoU3D (all) {fmt('iou3d', summary['average']['all']['iou3d'])}")

    bins = [b for b in results["budget147k"]["by_height"]]
    labels = [f"{b['low']:.0f}-{b['high']:.0f}" if b["high"] else f">={b['low']:.0f}" for b in bins]
    rows = [[name, f"{r['backbone_ms_mean']:.1f}"] + [fmt("iou3d", b["iou3d"]) for b in r["by_height"]]
            + [fmt("iou3d", r["average"]["all"]["iou3d"])] for name, r in results.items()]
    counts = ["objects", ""] + [str(b["n"]) for b in bins] + [""]
    table = md_table(["option", "backbone ms"] + [f"IoU3D {lab} px" for lab in labels] + ["IoU3D (cat. avg)"],
                     rows + [counts])
    command = "python benchmarks/input_policy.py " + " ".join(
        f"--{k.replace('_', '-')} {display_path(v) if isinstance(v, Path) else v}"
        for k, v in vars(args).items() if v is not None and k not in ("out",))
    write_text_atomic(args.out / "report.md", f"# Input-size policy\n\n`{command} --out {display_path(args.out)}`\n\n"
                      f"{table}\n\n"
                      "![accuracy per 2D box height against latency](input_policy.png)\n")
    write_text_atomic(args.out / "input_policy.json", json.dumps(results, indent=2) + "\n")
    _plot(results, labels, args.out / "input_policy.png")


def _plot(results: dict, labels: list[str], path: Path) -> None:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for k, label in enumerate(labels):
        xs = [r["backbone_ms_mean"] for r in results.values()]
        ys = [100 * (r["by_height"][k]["iou3d"] or np.nan) for r in results.values()]
        ax.plot(xs, ys, "o-", label=f"{label} px")
    for name, r in results.items():
        ax.annotate(name, (r["backbone_ms_mean"], 100 * (r["average"]["all"]["iou3d"] or 0)), fontsize=8)
    ax.set_xlabel("backbone latency (ms, mean over the data's image sizes)")
    ax.set_ylabel("IoU3D (%)")
    ax.set_title("accuracy per 2D box height against latency")
    ax.grid(alpha=0.3)
    ax.legend(title="box height", fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())


if __name__ == "__main__":
    main()
