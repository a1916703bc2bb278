"""Scores of a setting's predictions: IoU3D, GIoU3D, NHD per object and seed, their category averages, the
randomness table over seeds, and Omni3D-style AP3D.

Averages follow the paper: a metric is averaged over the objects of each category, then over categories (every
category weighs the same); ``seen`` / ``novel`` average over the categories of that group. Over seeds we report
the mean (the paper's headline numbers) and, for the randomness table (paper Table 5), the mean / max / min /
std (population, ddof 0) of the per-seed category averages. IoU and GIoU are fractions here; reports print %.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from catfree3d.evaluation.runner import Predictions

#: IoU thresholds of AP3D (Omni3D: 0.05 to 0.50 in steps of 0.05; AP3D is their mean).
AP_THRESHOLDS = tuple(round(0.05 * k, 2) for k in range(1, 11))
#: Recall points of COCO's interpolated precision.
_RECALL_POINTS = np.linspace(0.0, 1.0, 101)
METRICS = ("iou3d", "nhd", "giou3d")
GROUPS = ("all", "seen", "novel")
#: Bin edges (px) of the 2D prompt box height in the original image, for the per-height table.
HEIGHT_BINS = (0.0, 16.0, 32.0, 64.0, 128.0, float("inf"))


@dataclass
class Scores:
    """Per-object metrics (S, M) for the S seeds and M objects of a :class:`Predictions`; ``giou3d`` is None
    when not computed (it costs a convex hull per pair)."""

    iou3d: np.ndarray
    nhd: np.ndarray
    giou3d: np.ndarray | None = None

    def get(self, metric: str) -> np.ndarray | None:
        """The (S, M) array of ``metric`` (one of METRICS), None when not computed."""
        return getattr(self, metric)


def score(pred: Predictions, with_giou: bool = True) -> Scores:
    """IoU3D, NHD and (``with_giou``) GIoU3D of every predicted box against its GT box, per seed."""
    from catfree3d.metrics import giou_3d, iou_3d, nhd

    S, M = pred.confidence.shape
    a = pred.corners
    b = pred.gt_corners[None]
    return Scores(
        iou3d=np.asarray(iou_3d(a, b), dtype=np.float64).reshape(S, M),
        nhd=np.asarray(nhd(a, b), dtype=np.float64).reshape(S, M),
        giou3d=np.asarray(giou_3d(a, b), dtype=np.float64).reshape(S, M) if with_giou else None,
    )


def category_groups(pred: Predictions) -> dict[str, str | None]:
    """Each evaluated category's group (``seen`` / ``novel`` / None): seen first, then novel, then the rest,
    alphabetical within a group (the order of every per-category table and plot)."""
    out: dict[str, str | None] = {}
    for cat, group in zip(pred.categories, pred.groups):
        out.setdefault(cat, group)
    rank = {"seen": 0, "novel": 1}
    return dict(sorted(out.items(), key=lambda kv: (rank.get(kv[1], 2), kv[0])))


def _per_category(values: np.ndarray, categories: list[str]) -> dict[str, np.ndarray]:
    """Per-category means over objects, per seed: values (S, M) -> {category: (S,)}."""
    cats = np.array(categories)
    return {c: values[:, cats == c].mean(axis=1) for c in sorted(set(categories))}


def _group_average(per_cat: dict[str, np.ndarray], groups: dict[str, str | None], group: str) -> np.ndarray | None:
    chosen = [v for c, v in per_cat.items() if group == "all" or groups[c] == group]
    return np.mean(chosen, axis=0) if chosen else None


def _stats(x: np.ndarray) -> dict[str, float]:
    return {"mean": float(x.mean()), "max": float(x.max()), "min": float(x.min()), "std": float(x.std())}


def summarize(pred: Predictions, scores: Scores, with_ap: bool = True) -> dict:
    """A JSON-ready summary of one setting (fractions for IoU / GIoU, NHD as is; ``None`` where a group is empty).

    Keys: ``setting``, ``method``, ``seeds``, ``box_noise``, ``depth_noise``, ``n_objects``, ``n_images``,
    ``box_sources`` (count per source), ``seconds``, ``average`` {group: {metric: mean over seeds}},
    ``randomness`` {metric: {mean, max, min, std} of the all-category average over seeds},
    ``per_category`` {category: {group, n, metric: mean over seeds, ap3d}} and ``ap3d``
    {thresholds, per_threshold, mean} (category-averaged, mean over seeds) when ``with_ap``.
    """
    groups = category_groups(pred)
    setting = pred.setting
    out: dict = {
        "setting": setting.name,
        "method": setting.method.name,
        "seeds": list(pred.seeds),
        "box_noise": {"sigma_scale": setting.box_noise.sigma_scale, "sigma_trans": setting.box_noise.sigma_trans,
                      "relative": setting.box_noise.relative},
        "depth_noise": setting.depth_noise,
        "n_objects": int(len(pred.categories)),
        "n_images": int(len(np.unique(pred.image_ids))),
        "box_sources": {s: pred.box_source.count(s) for s in dict.fromkeys(pred.box_source)},
        "seconds": pred.seconds,
        "average": {},
        "randomness": {},
        "per_category": {
            c: {"group": g, "n": int(sum(1 for x in pred.categories if x == c))} for c, g in groups.items()
        },
    }
    if not pred.categories:
        return out
    for metric in METRICS:
        values = scores.get(metric)
        if values is None:
            continue
        per_cat = _per_category(values, pred.categories)
        for c, v in per_cat.items():
            out["per_category"][c][metric] = float(v.mean())
        for group in GROUPS:
            avg = _group_average(per_cat, groups, group)
            out["average"].setdefault(group, {})[metric] = None if avg is None else float(avg.mean())
            if group == "all":
                out["randomness"][metric] = _stats(avg)
    out["by_height"] = by_height(pred, scores)
    out["confidence_spearman"] = confidence_spearman(pred, scores)
    out["surface_prompts"] = float(pred.surface.mean()) if pred.surface.size else 0.0
    if with_ap:
        ap = ap3d(pred, scores_pairwise(pred, scores))
        out["ap3d"] = {
            "thresholds": list(AP_THRESHOLDS),
            "per_threshold": [float(np.mean([ap[c][k] for c in ap])) for k in range(len(AP_THRESHOLDS))],
            "mean": float(np.mean([ap[c].mean() for c in ap])),
        }
        for c in ap:
            out["per_category"][c]["ap3d"] = float(ap[c].mean())
    return out


def by_height(pred: Predictions, scores: Scores) -> list[dict]:
    """Object-averaged IoU3D and NHD (mean over seeds) per bin of the 2D prompt box height in the original image
    (``HEIGHT_BINS``, px): [{"low", "high", "n", "iou3d", "nhd"}], empty bins with None metrics."""
    heights = pred.prompt_boxes[:, 3] - pred.prompt_boxes[:, 1]
    rows = []
    for low, high in zip(HEIGHT_BINS[:-1], HEIGHT_BINS[1:]):
        sel = (heights >= low) & (heights < high)
        n = int(sel.sum())
        rows.append({"low": low, "high": None if high == float("inf") else high, "n": n,
                     "iou3d": float(scores.iou3d[:, sel].mean()) if n else None,
                     "nhd": float(np.nanmean(scores.nhd[:, sel])) if n else None})
    return rows


def confidence_spearman(pred: Predictions, scores: Scores) -> float | None:
    """Spearman's rank correlation of confidence and IoU3D across objects (mean over seeds): how well the
    confidence ranks a result's quality. None with fewer than 3 objects or a constant confidence."""
    from scipy.stats import spearmanr

    if pred.confidence.shape[1] < 3:
        return None
    values = [spearmanr(c, i).statistic for c, i in zip(pred.confidence, scores.iou3d) if np.ptp(c) > 0]
    values = [v for v in values if np.isfinite(v)]
    return float(np.mean(values)) if values else None


def scores_pairwise(pred: Predictions, scores: Scores) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per image: (object indices (n,), IoU3D between its predictions and its GT boxes (S, n, n)).

    Entry [s, i, j] is the IoU of prediction i with GT box j under seed s, 0 across categories (AP matches within
    a category). The diagonal is ``scores.iou3d``; the off-diagonal same-category pairs of all images and seeds
    are computed in one vectorised call.
    """
    from catfree3d.metrics import iou_3d

    by_image: dict[int, list[int]] = defaultdict(list)
    for i, image_id in enumerate(pred.image_ids.tolist()):
        by_image[image_id].append(i)
    cats = np.array(pred.categories)
    S = len(pred.seeds)
    mats, pairs = [], []
    for idx in by_image.values():
        idx_a = np.array(idx)
        m = np.zeros((S, len(idx_a), len(idx_a)))
        m[:, np.arange(len(idx_a)), np.arange(len(idx_a))] = scores.iou3d[:, idx_a]
        same = cats[idx_a][:, None] == cats[idx_a][None, :]
        np.fill_diagonal(same, False)
        for r, c in zip(*np.nonzero(same)):
            pairs.append((len(mats), r, c, idx_a[r], idx_a[c]))
        mats.append((idx_a, m))
    if pairs:
        p = np.array(pairs)
        values = iou_3d(pred.corners[:, p[:, 3]], pred.gt_corners[p[:, 4]][None])  # (S, n_pairs)
        for k, (img, r, c, _, _) in enumerate(pairs):
            mats[img][1][:, r, c] = values[:, k]
    return mats


def average_precision(confidence: np.ndarray, is_tp: np.ndarray, n_gt: int) -> float:
    """COCO's 101-point interpolated average precision of detections (D,) with their TP flags, for n_gt GT boxes."""
    if n_gt == 0:
        return float("nan")
    order = np.argsort(-confidence, kind="stable")
    tp = np.cumsum(is_tp[order])
    fp = np.cumsum(~is_tp[order])
    recall = tp / n_gt
    precision = tp / np.maximum(tp + fp, 1)
    envelope = np.maximum.accumulate(precision[::-1])[::-1] if len(precision) else precision
    k = np.searchsorted(recall, _RECALL_POINTS, side="left")
    return float(np.where(k < len(envelope), envelope[np.minimum(k, len(envelope) - 1)], 0.0).mean())


def ap3d(pred: Predictions, pairwise: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, np.ndarray]:
    """AP3D per category at each threshold of AP_THRESHOLDS, mean over seeds: {category: (len(AP_THRESHOLDS),)}.

    Omni3D / COCO matching per image and category: detections in decreasing confidence each take the unmatched
    GT box of highest IoU when that IoU reaches the threshold (one prediction per prompted object here).
    """
    cats = np.array(pred.categories)
    S = len(pred.seeds)
    result = {c: np.zeros(len(AP_THRESHOLDS)) for c in dict.fromkeys(pred.categories)}
    for s in range(S):
        tp = np.zeros((len(AP_THRESHOLDS), len(cats)), dtype=bool)
        for idx, ious in pairwise:
            order = np.argsort(-pred.confidence[s, idx], kind="stable")
            for k, thr in enumerate(AP_THRESHOLDS):
                free = np.ones(len(idx), dtype=bool)
                for d in order:
                    cand = np.where(free, ious[s, d], -1.0)
                    g = int(np.argmax(cand))
                    if cand[g] >= thr:
                        free[g] = False
                        tp[k, idx[d]] = True
        for c in result:
            mask = cats == c
            for k in range(len(AP_THRESHOLDS)):
                result[c][k] += average_precision(pred.confidence[s, mask], tp[k, mask], int(mask.sum())) / S
    return result
