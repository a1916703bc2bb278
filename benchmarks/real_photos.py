"""Real photos: the model against the Unprojection baseline and the blind camera-aligned cube, per source dataset.

Evaluates an Omni3D-format file of real photos (e.g. real-mini: KITTI and SUN RGB-D frames) with GT 2D boxes, GT
centre depths and the real K, split by the first folder of each image's ``file_path`` (``kitti``, ``sunrgbd``),
with ``catfree3d eval``'s own code; prints a Markdown table (IoU3D %, NHD) and writes JSON to ``--out``.

    python benchmarks/real_photos.py --data path/to/real-mini/real_mini.json --out out/real_photos
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from catfree3d.atomic import write_text_atomic
from catfree3d.evaluation.evaluate import EvalConfig, run_eval
from catfree3d.evaluation.report import fmt, md_table

METHODS = ("model", "unprojection", "cube")


def split_by_source(data: Path, out: Path) -> dict[str, Path]:
    """One Omni3D file per source folder (first component of ``file_path``), written beside ``out``; paths stay
    valid through ``image_root``."""
    payload = json.loads(data.read_text(encoding="utf-8"))
    parts: dict[str, list[dict]] = {}
    for image in payload["images"]:
        parts.setdefault(Path(image["file_path"]).parts[0], []).append(image)
    files = {}
    for source, images in sorted(parts.items()):
        ids = {im["id"] for im in images}
        part = dict(payload, images=images, annotations=[a for a in payload["annotations"] if a["image_id"] in ids])
        path = out / f"{source}.json"
        write_text_atomic(path, json.dumps(part))
        files[source] = path
    return files


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--bundle", type=Path, default=None)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--depth-source", default="gt", choices=("gt", "noisy"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows, results = [], {}
    sources = {"all": args.data, **split_by_source(args.data, args.out)}
    for source, path in sources.items():
        for method in METHODS:
            summary = run_eval(EvalConfig(data=path, out=args.out / source / method, method=method,
                                          bundle=args.bundle, seeds=args.seeds, image_root=args.data.parent,
                                          depth_source=args.depth_source))
            avg = summary["average"]["all"]
            results[f"{source}/{method}"] = {"iou3d": avg["iou3d"], "nhd": avg["nhd"], "n": summary["n_objects"],
                                             "per_category": {c: {"iou3d": v.get("iou3d"), "nhd": v.get("nhd")}
                                                              for c, v in summary["per_category"].items()}}
            rows.append([source, method, summary["n_objects"], fmt("iou3d", avg["iou3d"]), fmt("nhd", avg["nhd"])])
    table = md_table(["photos", "method", "objects", "IoU3D (%)", "NHD"], rows)
    write_text_atomic(args.out / "real_photos.json", json.dumps(results, indent=2) + "\n")
    print(table)


if __name__ == "__main__":
    main()
