"""Real photos: the model against the Unprojection baseline and the blind camera-aligned cube, per source dataset.

Evaluates an Omni3D-format file of real photos (e.g. real-mini: KITTI and SUN RGB-D frames) with GT 2D boxes, GT
centre depths and the real K, split by the first folder of each image's ``file_path`` (``kitti``, ``sunrgbd``),
with ``catfree3d eval``'s own code; prints a Markdown table (IoU3D %, NHD) and writes JSON to ``--out``.

Every source also gets a row of the model told that its GT 2D boxes are exact (``catfree3d eval --box-kind
exact``: an annotator's box, not a detector's). ``--projected SOURCE`` (repeatable) adds a row of the model told
that SOURCE's 2D boxes are projected 3D boxes (``--box-kind projected``): KITTI's ``bbox2D_tight`` in Omni3D are the
projections of its 3D boxes. A second table gives each object's dimensions against its GT ones, told tight, exact
and, for those sources, projected: where a fit to the 2D box has to mend the network's box.

    python benchmarks/real_photos.py --data path/to/real-mini/real_mini.json --out out/real_photos --projected kitti
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from catfree3d.atomic import write_text_atomic
from catfree3d.errors import InputError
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


def sources_of(data: Path, out: Path) -> dict[str, Path]:
    """The files to evaluate: ``"all"`` (``data`` itself), then one per source (:func:`split_by_source`)."""
    return {"all": data, **split_by_source(data, out)}


def evaluate_sources(sources: dict[str, Path], image_root: Path, out: Path, bundle: Path | None, seeds: int,
                     depth_source: str = "gt", projected: tuple[str, ...] = ()) -> tuple[list[list], dict[str, dict]]:
    """Every method on each of ``sources`` (:func:`sources_of`; images under ``image_root``, evaluation folders
    under ``out``), plus the model told that the boxes of each source in ``projected`` are projected 3D boxes:
    the Markdown table rows and the results keyed ``<source>/<row>``."""
    rows, results = [], {}
    unknown = set(projected) - set(sources)
    if unknown:
        raise InputError(f"--projected: no source {min(unknown)!r} (sources: {', '.join(sources)})")
    for source, path in sources.items():
        runs = [(m, m, "auto") for m in METHODS] + [("model", "model_exact", "exact")] + (
            [("model", "model_projected", "projected")] if source in projected else [])
        for method, name, box_kind in runs:
            summary = run_eval(EvalConfig(data=path, out=out / source / name, method=method, bundle=bundle,
                                          seeds=seeds, image_root=image_root, depth_source=depth_source,
                                          box_kind=box_kind))
            avg = summary["average"]["all"]
            results[f"{source}/{name}"] = {"iou3d": avg["iou3d"], "nhd": avg["nhd"], "n": summary["n_objects"],
                                           "per_category": {c: {"iou3d": v.get("iou3d"), "nhd": v.get("nhd")}
                                                            for c, v in summary["per_category"].items()}}
            rows.append([source, name.replace("_", ", "), summary["n_objects"], fmt("iou3d", avg["iou3d"]),
                         fmt("nhd", avg["nhd"])])
    return rows, results


def tight_vs_projected(path: Path) -> str:
    """How far a file's ``bbox2D_tight`` lie from its clipped projected 3D boxes, over the box sides inside the
    image (px): one line, to tell whether its 2D boxes are silhouettes or projections."""
    from catfree3d.data import IgnoreRules, load_omni3d
    from catfree3d.gt_prompts import projected_box_2d
    from catfree3d.runtime.box_fit import sides_inside

    gaps = []
    for image in load_omni3d(path, rules=IgnoreRules.none(), check_images=False).images:
        for obj in image.objects:
            if np.all(np.isfinite(obj.bbox2D_tight)):
                proj = projected_box_2d(obj, image.K, (image.width, image.height))
                inside = sides_inside(proj, (image.width, image.height))
                gaps += np.abs(obj.bbox2D_tight - proj)[inside].tolist()
    if not gaps:
        return f"{path.stem}: no bbox2D_tight"
    return (f"{path.stem}: bbox2D_tight vs the clipped projection, {len(gaps)} sides inside the image: median "
            f"{np.median(gaps):.1f} px, 90th percentile {np.percentile(gaps, 90):.1f} px, max {max(gaps):.1f} px")


def _height_footprint(dims: np.ndarray) -> str:
    """``"h / long x short"`` of dimensions [w, h, l] (m)."""
    w, h, l = dims
    return f"{h:.2f} / {max(w, l):.2f} x {min(w, l):.2f}"


def dims_table(sources: dict[str, Path], image_root: Path, bundle: Path | None,
               projected: tuple[str, ...] = ()) -> list[list]:
    """Rows of each evaluated object of every source but ``"all"`` (Omni3D test ignore rules, GT 2D-box rule, GT
    centre depth, seed 0): source, category, depth (m), then the height and the footprint, longer x shorter side
    (m; a box turned a quarter about its vertical axis is the same box with w and l swapped), of the GT box, of the
    model's box told tight, told exact and (sources in ``projected``) told projected."""
    from catfree3d.detector import Detector3D
    from catfree3d.evaluation.evaluate import load_eval_data
    from catfree3d.gt_prompts import gt_box_2d

    detector = Detector3D(bundle)
    rows = []
    for source, path in sources.items():
        if source == "all":
            continue
        for image in load_eval_data(path, image_root).images:
            objects = [o for o in image.objects if not o.ignore]
            if not objects:
                continue
            boxes = [gt_box_2d(o, image.K, (image.width, image.height))[0] for o in objects]
            depths = [o.depth for o in objects]
            kinds = ("tight", "exact", "projected") if source in projected else ("tight", "exact")
            detector.set_image(image.file_path)  # the backbone once per image, for both kinds
            preds = [detector.predict_boxes(boxes, depths, image.K, box_kind=k) for k in kinds]
            for i, obj in enumerate(objects):
                sizes = [obj.dimensions] + [p[i].dimensions for p in preds]
                rows.append([source, obj.category, f"{obj.depth:.1f}"]
                            + [_height_footprint(d) for d in sizes] + [""] * (3 - len(preds)))
    return rows


#: Header of the table of :func:`dims_table`' rows.
DIMS_HEADERS = ["photos", "category", "depth (m)", "GT h / footprint (m)", "model, tight", "model, exact",
                "model, projected"]
#: Header of the table of :func:`evaluate_sources`' rows.
HEADERS = ["photos", "method", "objects", "IoU3D (%)", "NHD"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--bundle", type=Path, default=None)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--depth-source", default="gt", choices=("gt", "noisy"))
    parser.add_argument("--projected", action="append", default=[], metavar="SOURCE",
                        help="a source whose 2D boxes are projected 3D boxes: adds a 'model, projected' row")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    sources = sources_of(args.data, args.out)
    try:
        rows, results = evaluate_sources(sources, args.data.parent, args.out, args.bundle, args.seeds,
                                         args.depth_source, tuple(args.projected))
    except InputError as exc:
        parser.error(str(exc))
    write_text_atomic(args.out / "real_photos.json", json.dumps(results, indent=2) + "\n")
    print(md_table(HEADERS, rows))
    print()
    print(md_table(DIMS_HEADERS, dims_table(sources, args.data.parent, args.bundle, tuple(args.projected))))
    for source, path in sources.items():
        if source != "all":
            print(tight_vs_projected(path))


if __name__ == "__main__":
    main()
