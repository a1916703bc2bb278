"""Markdown tables and the ``metrics.json`` / ``report.md`` files of ``catfree3d eval``.

Reports print IoU3D and GIoU3D in percent (as the paper does) and NHD as a fraction of the GT box diagonal;
``metrics.json`` keeps the raw fractions of :func:`catfree3d.evaluation.scores.summarize`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from catfree3d.atomic import write_text_atomic
from catfree3d.conditions import Condition
from catfree3d.depth_degrade import MapDegradation
from catfree3d.evaluation.scores import AP_THRESHOLDS
from catfree3d.models_spec import DepthMapRule

_ARROWS = {"iou3d": "IoU3D (%) ↑", "nhd": "NHD ↓", "giou3d": "GIoU3D (%) ↑", "ap3d": "AP3D (%) ↑"}


def fmt(metric: str, value: float | None) -> str:
    """A metric value as printed in tables: IoU / GIoU / AP in % with 1 decimal, NHD with 3; '-' for None/NaN."""
    if value is None or value != value:
        return "-"
    if metric == "nhd":
        return f"{value:.3f}"
    return f"{100.0 * value:.1f}"


def md_table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A GitHub Markdown table (first column left-aligned, the others right-aligned)."""
    align = [":--"] + ["--:"] * (len(headers) - 1)
    lines = ["| " + " | ".join(str(h) for h in headers) + " |", "| " + " | ".join(align) + " |"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def averages_table(summary: dict) -> str:
    """Category averages (mean over seeds) for all / seen / novel categories."""
    cats = summary["per_category"]
    rows = []
    for group, values in summary["average"].items():
        n = sum(1 for c in cats.values() if group == "all" or c["group"] == group)
        if n:
            rows.append([group, n] + [fmt(m, values.get(m)) for m in ("iou3d", "nhd", "giou3d")])
    return md_table(["categories", "count", _ARROWS["iou3d"], _ARROWS["nhd"], _ARROWS["giou3d"]], rows)


def randomness_table(summary: dict) -> str:
    """Paper Table 5: mean / max / min / std over seeds of the category-averaged IoU3D and NHD.

    As in the paper, mean / max / min of IoU are in % and its std is a fraction."""
    rows = []
    for metric in ("iou3d", "nhd"):
        st = summary["randomness"][metric]
        scale, digits = (100.0, 2) if metric == "iou3d" else (1.0, 4)
        vals = [f"{scale * st[k]:.{digits}f}" for k in ("mean", "max", "min")] + [f"{st['std']:.2g}"]
        rows.append([_ARROWS[metric]] + vals)
    return md_table(["", "mean", "max", "min", "std (fraction)"], rows)


def per_category_table(summary: dict) -> str:
    """One row per category: group, object count, IoU3D, NHD, GIoU3D and (when computed) AP3D."""
    with_ap = "ap3d" in summary
    headers = ["category", "group", "objects", _ARROWS["iou3d"], _ARROWS["nhd"], _ARROWS["giou3d"]]
    headers += [_ARROWS["ap3d"]] if with_ap else []
    rows = []
    for name, c in summary["per_category"].items():
        row = [name, c["group"] or "-", c["n"]] + [fmt(m, c.get(m)) for m in ("iou3d", "nhd", "giou3d")]
        rows.append(row + ([fmt("ap3d", c.get("ap3d"))] if with_ap else []))
    return md_table(headers, rows)


def height_table(summary: dict) -> str:
    """IoU3D / NHD per bin of the 2D prompt box height (original image px)."""
    rows = []
    for b in summary["by_height"]:
        label = f"{b['low']:.0f}-{b['high']:.0f} px" if b["high"] is not None else f">= {b['low']:.0f} px"
        rows.append([label, b["n"], fmt("iou3d", b["iou3d"]), fmt("nhd", b["nhd"])])
    return md_table(["2D box height", "objects", _ARROWS["iou3d"], _ARROWS["nhd"]], rows)


def ap_table(summary: dict) -> str:
    """AP3D (category average, mean over seeds) at each IoU threshold and their mean."""
    ap = summary["ap3d"]
    headers = [f"@{t:.2f}" for t in AP_THRESHOLDS] + ["AP3D"]
    return md_table(headers, [[fmt("ap3d", v) for v in ap["per_threshold"]] + [fmt("ap3d", ap["mean"])]])


def prompts_line(summary: dict, depth_source: str, prompt_boxes: str, box_kind: str = "auto",
                 depth_map_rule: dict | None = None, depth_map_degrade: dict | None = None,
                 mask_erode: int = 0) -> str:
    """Sentences saying which 2D boxes (``prompt_boxes`` "gt" or "projected") and depths prompted the method (with
    "map", the depth-map rule ``depth_map_rule``: the fields of a :class:`~catfree3d.models_spec.DepthMapRule`,
    and ``depth_map_degrade``, those of a :class:`~catfree3d.depth_degrade.MapDegradation` or None; with
    "map-masked", the masks' erosion ``mask_erode`` px), and what it was told the boxes are (``box_kind``)."""
    src = summary["box_sources"]
    names = {"tight": "bbox2D_tight", "proj_clipped": "bbox2D_proj clipped to the image",
             "computed": "the GT 3D box projected and clipped"}
    boxes = ("every object's GT 3D box projected and clipped to the image, as data labelled in 3D alone gives"
             if prompt_boxes == "projected" else ", ".join(f"{names[k]}: {v}" for k, v in src.items()))
    noise = summary["box_noise"]
    box_noise = (
        f"; box noise sigma_scale={noise['sigma_scale']:.2f}, sigma_trans={noise['sigma_trans']:.2f}"
        + (" (relative to each box)" if noise.get("relative") else " (image units)")
        if noise["sigma_scale"] > 0 or noise["sigma_trans"] > 0 else ""
    )
    rule_read = (f"{DepthMapRule(**(depth_map_rule or {})).describe()}; "
                 f"{100 * summary.get('surface_prompts', 0):.1f}% of prompts; "
                 "the whole box's where its central region has no valid depth, GT centre depth where the box has "
                 "none")
    depth = {"gt": "GT centre depth", "noisy": f"GT centre depth x exp(N(0, {summary['depth_noise']:.2f}^2))",
             "map": f"surface depth from the depth maps ({rule_read})",
             "map-masked": "surface depth from the depth maps (the median over each object's ideal mask where it "
                           f"shows a pixel, else {rule_read})"}[depth_source]
    if mask_erode:
        depth += f", each mask eroded by {mask_erode} px first"
    if depth_map_degrade is not None:
        depth += f", the maps degraded as a real depth source's ({MapDegradation(**depth_map_degrade).describe()})"
    kind = {"auto": "projections told as projected boxes, tight boxes as tight", "tight": "all told as tight",
            "projected": "all told as projected", "exact": "all told as exact tight boxes"}[box_kind]
    return f"Prompts: GT 2D boxes ({boxes}){box_noise}; {depth}. Box kind: {box_kind} ({kind})."


def condition_lines(condition: dict | None) -> list[str]:
    """The report's sentence on the image condition (a :meth:`~catfree3d.conditions.Condition.record`; None: the
    images as they are, no sentence), then a blank line."""
    if condition is None:
        return []
    seen = Condition.from_record(condition).describe()
    return [f"Images: every image seen {seen} (`--image-condition {condition['name']}`).", ""]


def eval_report(summary: dict, meta: dict, figures: dict[str, str]) -> str:
    """The Markdown report of one ``catfree3d eval`` run; ``figures`` maps captions to PNG file names."""
    lines = [
        f"# catfree3d eval: {summary['method']}",
        "",
        f"Data: `{meta['data']}`: {summary['n_images']} images, {summary['n_objects']} evaluated objects "
        f"({meta['n_ignored']} ignored by the data's rules). Method: {meta['method_line']}. "
        f"Seeds: {len(summary['seeds'])}.",
        "",
        prompts_line(summary, meta["depth_source"], meta["prompt_boxes"], meta["box_kind"],
                     meta.get("depth_map_rule"), meta.get("depth_map_degrade"), meta.get("mask_erode", 0)),
        "",
        *condition_lines(meta.get("image_condition")),
        f"Time: {meta['seconds']:.1f} s ({meta['seconds_inference']:.1f} s inference, the rest scoring), "
        f"{meta['seconds_per_100_images']:.1f} s per 100 images.",
        "",
        "IoU3D and GIoU3D in %, NHD as a fraction of the GT box diagonal; a metric is averaged over the objects of",
        "each category, then over categories (the paper's average), then over seeds.",
        "",
        "## Category averages",
        "",
        averages_table(summary),
        "",
    ]
    if len(summary["seeds"]) > 1:
        lines += ["## Randomness over seeds (paper Table 5)", "", randomness_table(summary), ""]
    lines += ["## Per category", "", per_category_table(summary), ""]
    lines += ["## Per 2D box height (objects averaged, not categories)", "", height_table(summary), ""]
    if summary.get("confidence_spearman") is not None:
        lines += [f"Spearman rank correlation of confidence and IoU3D across objects: "
                  f"{summary['confidence_spearman']:.3f}.", ""]
    if "ap3d" in summary:
        lines += [
            "## AP3D (extra, Omni3D-style matching per image and category)",
            "",
            ap_table(summary),
            "",
        ]
    if figures:
        lines += ["## Figures", ""]
        lines += [f"![{caption}]({name})" for caption, name in figures.items()]
        lines += [""]
    return "\n".join(lines)


def write_json(path: Path, payload: dict) -> None:
    """Write ``payload`` as indented JSON, atomically."""
    write_text_atomic(path, json.dumps(payload, indent=2, allow_nan=False) + "\n")
