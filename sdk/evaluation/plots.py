"""PNG figures of an evaluation: per-category bars, IoU3D / NHD histograms, a gallery of best and worst boxes.

matplotlib is imported inside the functions (it is an optional dependency: ``pip install catfree3d[eval]``);
figures are drawn with the object-oriented API (no pyplot state) and written atomically.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from catfree3d.atomic import write_bytes_atomic
from catfree3d.data import ImageRecord
from catfree3d.conditions import Condition
from catfree3d.evaluation.context import seen_image
from catfree3d.evaluation.runner import Predictions
from catfree3d.evaluation.scores import Scores

#: Bar / line colours of the seen and novel groups (and of objects without a group).
GROUP_COLORS = {"seen": "#3b75af", "novel": "#ef8636", None: "#7f7f7f"}
#: Box colours (RGB) in the gallery: ground truth and prediction.
GT_RGB, PRED_RGB = (40, 220, 60), (235, 40, 40)
#: Context kept around an object in a gallery thumbnail, as a fraction of its 2D box size.
CROP_MARGIN = 0.6
#: Long side (pixels) of a gallery thumbnail; boxes are drawn at this resolution.
THUMB_PX = 320
DPI = 110


def new_figure(width_in: float, height_in: float):
    """A matplotlib Figure (object-oriented, Agg canvas) of the given size in inches."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path: Path) -> None:
    """Render ``fig`` as a 256-colour palette PNG (a third of the size; plots use few colours) written atomically."""
    from PIL import Image  # matplotlib's own dependency

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    buf.seek(0)
    small = io.BytesIO()
    Image.open(buf).convert("RGB").quantize(colors=256).save(small, format="PNG", optimize=True)
    write_bytes_atomic(path, small.getvalue())


def per_category_bars(summary: dict, path: Path) -> None:
    """Bars of IoU3D (%) and NHD per category, coloured by group, the category averages as dashed lines."""
    cats = summary["per_category"]
    names = list(cats)
    colors = [GROUP_COLORS.get(cats[c]["group"], GROUP_COLORS[None]) for c in names]
    fig = new_figure(max(6.0, 0.55 * len(names) + 2.0), 5.2)
    for row, (metric, label, scale) in enumerate((("iou3d", "IoU3D (%)", 100.0), ("nhd", "NHD", 1.0))):
        ax = fig.add_subplot(2, 1, row + 1)
        values = [scale * cats[c].get(metric, np.nan) for c in names]
        ax.bar(range(len(names)), values, color=colors)
        avg = summary["average"].get("all", {}).get(metric)
        if avg is not None:
            ax.axhline(scale * avg, color="k", linestyle="--", linewidth=1, label=f"category average {scale * avg:.3g}")
            ax.legend(loc="best", fontsize=8)
        ax.set_ylabel(label)
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels(names if row == 1 else [], rotation=40, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    groups = sorted({cats[c]["group"] for c in names if cats[c]["group"]})
    title = f"{summary['setting']}: per category" + (" (" + ", ".join(
        f"{g} = {'blue' if g == 'seen' else 'orange'}" for g in groups) + ")" if groups else "")
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


def histograms(pred: Predictions, scores: Scores, path: Path) -> None:
    """Histograms of per-object IoU3D and NHD (all seeds pooled), seen and novel objects overlaid."""
    fig = new_figure(9.0, 3.4)
    groups = np.array([g if g is not None else "" for g in pred.groups])
    present = [g for g in ("seen", "novel") if np.any(groups == g)] or [""]
    for col, (metric, label, bins) in enumerate(
        (("iou3d", "IoU3D", np.linspace(0, 1, 26)), ("nhd", "NHD", np.linspace(0, 1, 26)))
    ):
        ax = fig.add_subplot(1, 2, col + 1)
        values = scores.get(metric)
        for g in present:
            v = values[:, groups == g].ravel() if g else values.ravel()
            ax.hist(np.clip(v, bins[0], bins[-1]), bins=bins, alpha=0.6, color=GROUP_COLORS.get(g or None),
                    label=f"{g or 'all'} ({v.size})")
        ax.set_xlabel(label + (" (clipped at 1)" if metric == "nhd" else ""))
        ax.set_ylabel("objects x seeds")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{pred.setting.name}: per-object distributions", fontsize=10)
    save_figure(fig, path)


def _thumbnail(record: ImageRecord, gt: np.ndarray, box: np.ndarray, pred_corners: np.ndarray,
               condition: Condition | None = None) -> np.ndarray:
    """The image (seen in ``condition``, as the method saw it) cropped around ``box`` (xyxy px, CROP_MARGIN
    context), resized to THUMB_PX on its long side, with the GT and predicted boxes drawn at that resolution (the
    crop's intrinsics: shift, then scale)."""
    import cv2

    from catfree3d.viz import draw_boxes

    w, h = box[2] - box[0], box[3] - box[1]
    m = CROP_MARGIN * max(w, h, 16.0)
    x0, y0 = int(max(0, np.floor(box[0] - m))), int(max(0, np.floor(box[1] - m)))
    x1, y1 = int(min(record.width, np.ceil(box[2] + m))), int(min(record.height, np.ceil(box[3] + m)))
    f = THUMB_PX / max(x1 - x0, y1 - y0)
    size = (max(1, round((x1 - x0) * f)), max(1, round((y1 - y0) * f)))
    crop = cv2.resize(seen_image(record, condition)[y0:y1, x0:x1], size, interpolation=cv2.INTER_LINEAR)
    # Pixel centres at integers: x' = (x - x0 + 0.5) f - 0.5.
    A = np.array([[f, 0.0, (0.5 - x0) * f - 0.5], [0.0, f, (0.5 - y0) * f - 0.5], [0.0, 0.0, 1.0]])
    return draw_boxes(crop, np.stack([gt, pred_corners]), A @ record.K, colors=[GT_RGB, PRED_RGB])


def gallery(
    pred: Predictions,
    scores: Scores,
    records: dict[int, ImageRecord],
    path: Path,
    per_row: int = 5,
    condition: Condition | None = None,
) -> None:
    """The ``per_row`` best and worst objects by IoU3D (first seed) drawn over their images (seen in
    ``condition``, as the method saw them), cropped around them.

    Green: ground truth, red: prediction; each thumbnail is cropped around the object's 2D prompt box.
    """
    iou = scores.iou3d[0]
    order = np.argsort(-iou, kind="stable")
    k = max(1, min(per_row, len(order) // 2))  # best and worst rows never show the same object twice
    rows = [("best", order[:k]), ("worst", order[::-1][:k])]
    fig = new_figure(2.6 * k, 5.6)
    for r, (label, idx) in enumerate(rows):
        for c, i in enumerate(idx):
            ax = fig.add_subplot(2, k, r * k + c + 1)
            record = records[int(pred.image_ids[i])]
            thumb = _thumbnail(record, pred.gt_corners[i], pred.prompt_boxes[i], pred.corners[0, i], condition)
            ax.imshow(thumb)
            ax.set_title(
                f"{label}: {pred.categories[i]}\nIoU {100 * iou[i]:.1f}  NHD {scores.nhd[0, i]:.3f}", fontsize=8
            )
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(f"{pred.setting.name}: best and worst predictions (green GT, red prediction)", fontsize=10)
    save_figure(fig, path)
