"""The release's accuracy tables: every setting the real-world acceptance asks for, run with ``catfree3d eval``'s code.

Splits (each optional): ``--outdoor`` (``catfree3d synth --scene outdoor --split test``), ``--indoor`` (the indoor
test split), ``--mixed`` (``--scene mixed --split test``, for the confidence ranking) and ``--real`` (real photos,
split by source dataset as in ``benchmarks/real_photos.py``). Methods: the bundle, the direct-regression bundle
(``--regress-bundle``), the Unprojection baseline and the blind camera-aligned cube. Settings: GT centre depth,
surface depth from the split's depth maps (``--depth-source map``; ``map-masked`` reads it over each object's ideal
mask, as a segmenting detector's mask gives it, for a bundle with the prompt field ``masked``), the GT 2D boxes told exact (``--box-kind
exact``), the paper's 2D-box noise 0.05, 0.05, each of the first and the last also without the refinement of tight
boxes (``--no-refine``), a detector's noise 0.1, 0.1 in units of each box (``--box-noise-relative``), and on
streets the projected 3D boxes as 2D prompts (``--prompt-boxes projected``, what data labelled in 3D alone gives).
Writes ``results.json`` and ``RESULTS.md`` (Markdown tables) to ``--out``; every evaluation's own report stays in
its sub-folder. The tables are written at the end; ``--resume`` takes each synthetic row that an interrupted run
already wrote (its folder's ``metrics.json``) instead of running it again, so give it only for the same command
and bundle.

    python benchmarks/release_results.py --bundle sdk/models/default --regress-bundle runs/regress_bundle \\
        --outdoor data/outdoor/test.json --indoor data/synth/test.json --mixed data/mixed/test.json \\
        --real path/to/real_mini.json --seeds 3 --out docs/results
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from catfree3d.atomic import write_text_atomic
from catfree3d.evaluation.evaluate import EvalConfig, run_eval
from catfree3d.box_noise import BoxNoise
from catfree3d.evaluation.report import fmt, md_table

#: (row name, output folder, EvalConfig options) per split; the option "bundle": "regress" selects the
#: direct-regression bundle.
#: The rows of both synthetic splits.
_SYNTHETIC = [("model", "model", {}),
              ("model, no refinement of the 2D boxes", "model_norefine", {"refine": False}),
              ("model, GT 2D boxes told exact (an annotator's box)", "model_exact", {"box_kind": "exact"}),
              ("model, surface depth from the depth map", "model_map", {"depth_source": "map"}),
              ("model, surface depth from the depth map over each object's mask", "model_map_masked",
               {"depth_source": "map-masked"}),
              ("model, box noise 0.05, 0.05", "model_boxnoise", {"box_noise": BoxNoise(0.05, 0.05)}),
              ("model, box noise 0.05, 0.05, no refinement", "model_boxnoise_norefine",
               {"box_noise": BoxNoise(0.05, 0.05), "refine": False}),
              ("model, detector-like box noise 0.1, 0.1 (relative to each box)", "model_relnoise",
               {"box_noise": BoxNoise(0.1, 0.1, relative=True)}),
              ("regression, same data and budget", "regression", {"bundle": "regress"}),
              ("unprojection (GT depth extent)", "unprojection", {"method": "unprojection"}),
              ("blind cube", "blind", {"method": "cube"})]
SETTINGS = {
    "outdoor": [*_SYNTHETIC,
                ("model, projected 3D boxes as 2D prompts", "model_proj", {"prompt_boxes": "projected"}),
                ("model, projected 3D boxes as 2D prompts, told tight (no box fit)", "model_proj_tight",
                 {"prompt_boxes": "projected", "box_kind": "tight"}),
                ("unprojection, projected 3D boxes as 2D prompts", "unprojection_proj",
                 {"method": "unprojection", "prompt_boxes": "projected"}),
                ("blind cube, projected 3D boxes as 2D prompts", "blind_proj",
                 {"method": "cube", "prompt_boxes": "projected"})],
    "indoor": _SYNTHETIC,
    "mixed": [("model", "model", {}),
              ("model, surface depth from the depth map", "model_map", {"depth_source": "map"})],
}


def run(split: str, data: Path, args: argparse.Namespace, seeds: int) -> list[dict]:
    rows = []
    for name, slug, options in SETTINGS[split]:
        options = dict(options)
        which = options.pop("bundle", "bundle")
        if which == "regress" and args.regress_bundle is None:
            continue
        bundle = args.regress_bundle if which == "regress" else args.bundle
        start, out = time.perf_counter(), args.out / split / slug
        if args.resume and (out / "metrics.json").is_file():  # written by the interrupted run: its summary
            written = json.loads((out / "metrics.json").read_text())
            summary, seconds = written["results"][0], written["meta"]["seconds"]
        else:
            summary = run_eval(EvalConfig(data=data, out=out, bundle=bundle, seeds=seeds, limit=args.limit,
                                          threads=args.threads, **options))
            seconds = time.perf_counter() - start
        rows.append({"setting": name, "n_objects": summary["n_objects"], "average": summary["average"],
                     "by_height": summary["by_height"], "confidence_spearman": summary["confidence_spearman"],
                     "seconds": round(seconds, 1)})
        print(f"{split}: {name}: {fmt('iou3d', summary['average']['all']['iou3d'])}", flush=True)
    return rows


def split_table(rows: list[dict]) -> str:
    body = []
    for r in rows:
        a = r["average"]
        cells = [fmt(m, (a.get(g) or {}).get(m)) for g in ("seen", "novel", "all") for m in ("iou3d", "nhd")]
        rho = r["confidence_spearman"]
        body.append([r["setting"], r["n_objects"], *cells, "-" if rho is None else f"{rho:.2f}"])
    return md_table(["setting", "objects", "seen IoU3D", "seen NHD", "novel IoU3D", "novel NHD", "all IoU3D",
                     "all NHD", "Spearman(conf, IoU)"], body)


def height_table(rows: list[dict]) -> str:
    bins = rows[0]["by_height"]
    labels = [f"{b['low']:.0f}-{b['high']:.0f} px" if b["high"] else f">= {b['low']:.0f} px" for b in bins]
    body = [[r["setting"], *[fmt("iou3d", b["iou3d"]) for b in r["by_height"]]] for r in rows]
    body.append(["objects", *[b["n"] for b in bins]])
    return md_table(["IoU3D (%) by 2D box height"] + labels, body)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for split in ("outdoor", "indoor", "mixed", "real"):
        parser.add_argument(f"--{split}", type=Path, default=None)
    parser.add_argument("--bundle", type=Path, default=None)
    parser.add_argument("--regress-bundle", type=Path, default=None)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--resume", action="store_true",
                        help="take each synthetic row whose folder under --out already holds metrics.json from it "
                             "instead of running it again (after an interrupted run of the same command)")
    args = parser.parse_args()
    results: dict = {}
    lines = ["# Release results", "",
             "Prompts: GT 2D boxes and GT centre depths with the real K unless a row says otherwise; IoU3D in %, "
             "NHD as a fraction of the GT diagonal, category averages (the paper's), mean over seeds; "
             "Spearman: rank correlation of confidence and IoU3D across objects. The model refines tight 2D boxes "
             "(a detector's) before a second pass, as the bundle does by default; the `no refinement` rows run "
             "`--no-refine`.", "",
             f"Command: `python benchmarks/release_results.py` with `--seeds {args.seeds}`"
             + (f" `--limit {args.limit}`" if args.limit else "") + " (module docstring).", ""]
    for split in ("outdoor", "indoor", "mixed"):
        data = getattr(args, split)
        if data is None:
            continue
        rows = run(split, data, args, args.seeds)
        results[split] = rows
        lines += [f"## {split} test split (`{data.name}`)", "", split_table(rows), "", height_table(rows), ""]
    if args.real is not None:
        from real_photos import DIMS_HEADERS, HEADERS, dims_table, evaluate_sources, sources_of

        # the photos' own evaluation folders (galleries show the photos, whose licences forbid copying them) and the
        # per-source annotation files go to a temporary folder, not to --out
        scratch = Path(tempfile.mkdtemp(prefix="catfree3d-real-"))
        sources = sources_of(args.real, scratch)
        real_rows, results["real"] = evaluate_sources(sources, args.real.parent, scratch, args.bundle, 10,
                                                      projected=("kitti",))
        lines += ["## Real photos (10 seeds)", "",
                  "KITTI's 2D boxes in Omni3D are its 3D boxes' projections, so the `kitti, model, projected` row "
                  "tells the model so (`--box-kind projected`). The `model, exact` rows tell it that the GT 2D "
                  "boxes are exact (`--box-kind exact`), as an annotator's box is and a detector's is not.", "",
                  md_table(HEADERS, real_rows), "",
                  "Each object's height and footprint (longer x shorter side), seed 0:", "",
                  md_table(DIMS_HEADERS, dims_table(sources, args.real.parent, args.bundle, ("kitti",))), ""]
    write_text_atomic(args.out / "results.json", json.dumps(results, indent=2) + "\n")
    write_text_atomic(args.out / "RESULTS.md", "\n".join(lines))


if __name__ == "__main__":
    main()
