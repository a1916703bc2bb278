"""Which signals the fitted confidence should weigh: its rank correlation with IoU3D per test split, for fits with
and without the 2D box's height, and how mu and IoU3D go with the box's height.

The objects are collected as ``catfree3d fit-confidence`` collects them (:func:`catfree3d.export.confidence_fit.
collect`: the bundle predicts up to ``--fit-images`` images of ``--fit`` with the GT 2D boxes, the GT centre depths
and eval's seeds). Three confidences are compared: exp(-mu) (no fit), the fit on (mu, s) and the fit on
(mu, s, b), s = log(spread / box diagonal) and b = log(2D box height in backbone-input px); each fit is scored on
every ``--test`` split (up to ``--test-images`` images each), which must be held out of the fit. Printed (Markdown):
Spearman(confidence, IoU3D) across the objects of each split, then over its seen objects, its novel ones and
within each category, averaged (what a ranking across categories does not show); the fitted weights; per box
height in the backbone input (eval's bins, px) the test objects' count, mean IoU3D and mean mu; and what
thresholding the bundle's own confidence keeps at a few thresholds. ``--plot PNG`` draws the last per test split:
the mean IoU3D of the objects at or above a threshold and their share, against the threshold.

    python benchmarks/confidence_terms.py --fit data/mixed5/val.json --test data/mixedtest/test.json \\
        --test data/outdoor/test.json --test data/synth/test.json --plot docs/figures/confidence_threshold.png
"""

from __future__ import annotations

import argparse
from itertools import pairwise
from pathlib import Path

import numpy as np
from catfree3d.evaluation.model_method import load_pipeline
from catfree3d.evaluation.plots import new_figure, save_figure
from catfree3d.evaluation.report import md_table
from catfree3d.evaluation.scores import HEIGHT_BINS
from catfree3d.export.confidence_fit import collect, fit
from catfree3d.models_spec import parse_confidence
from catfree3d.runtime.confidence import fused_confidence
from scipy.stats import spearmanr

#: The fewest objects a subset or category needs for its rank correlation to be printed.
MIN_CATEGORY = 30
#: The plot's curves start where this many objects are kept (a mean over fewer is noise).
MIN_KEPT = 25
#: Thresholds of the printed table of what the bundle's confidence keeps.
THRESHOLDS = (0.01, 0.02, 0.03, 0.05)
#: The compared confidences: name, and whether the fit sees b (None: exp(-mu), no fit).
FITS = (("exp(-mu)", None), ("fit on mu, s", False), ("fit on mu, s, b", True))


def confidence_of(objects: dict[str, np.ndarray], section: dict | None) -> np.ndarray:
    """Confidences (M,) of collected ``objects`` under a fitted ``section`` (None: exp(-mu))."""
    if section is None:
        return np.exp(-objects["mu"])
    return fused_confidence(parse_confidence(section), objects["mu"][:, None], objects["s"], objects["b"])[:, 0]


def _spearman(objects: dict[str, np.ndarray], section: dict | None, keep: np.ndarray) -> str:
    """Spearman(confidence, IoU3D) of the ``keep`` (M,) bool objects, "-" under :data:`MIN_CATEGORY` of them."""
    if keep.sum() < MIN_CATEGORY:
        return "-"
    return f"{spearmanr(confidence_of(objects, section)[keep], objects['iou'][keep])[0]:.3f}"


def _within_categories(objects: dict[str, np.ndarray], section: dict | None) -> str:
    """The mean over categories (of :data:`MIN_CATEGORY` or more objects) of Spearman(confidence, IoU3D) within
    each, with how many categories."""
    conf = confidence_of(objects, section)
    rhos = [spearmanr(conf[keep], objects["iou"][keep])[0]
            for keep in (objects["category"] == c for c in np.unique(objects["category"])) if keep.sum() >= MIN_CATEGORY]
    return f"{np.mean(rhos):.3f} ({len(rhos)})" if rhos else "-"


def plot_thresholds(tests: dict[Path, dict[str, np.ndarray]], section: dict | None, path: Path) -> None:
    """Per split: mean IoU3D (%) of the objects whose confidence (``section``, the bundle's) is at least a
    threshold, and the share of objects kept, against the threshold (log axis; from :data:`MIN_KEPT` objects
    kept)."""
    fig = new_figure(9.0, 3.6)
    iou_ax, kept_ax = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for path_, objects in tests.items():
        conf = confidence_of(objects, section)
        order = np.argsort(-conf)
        kept = np.arange(1, len(conf) + 1)
        start = min(MIN_KEPT, len(conf)) - 1
        label = path_.parent.name
        iou_ax.plot(conf[order][start:], (100 * np.cumsum(objects["iou"][order]) / kept)[start:], label=label)
        kept_ax.plot(conf[order][start:], (100 * kept / len(conf))[start:], label=label)
    for ax, ylabel in ((iou_ax, "mean IoU3D of the kept objects (%)"), (kept_ax, "objects kept (%)")):
        ax.set_xscale("log")
        ax.set_xlabel("confidence threshold (keep confidence >= it)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle("What a confidence threshold keeps (GT 2D boxes and centre depths)", fontsize=10)
    save_figure(fig, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fit", type=Path, required=True, help="held-out split the confidence is fitted on")
    parser.add_argument("--fit-images", type=int, default=200)
    parser.add_argument("--test", type=Path, action="append", required=True, help="test split (repeatable)")
    parser.add_argument("--test-images", type=int, default=600)
    parser.add_argument("--bundle", type=Path, default=None, help="bundle folder (default: the shipped one)")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--plot", type=Path, default=None, help="PNG of what thresholding the bundle's confidence keeps")
    args = parser.parse_args()

    pipeline, name = load_pipeline(args.bundle, args.threads)
    train = collect(pipeline, args.fit, args.fit_images)
    sections = {label: None if box is None else fit(train["mu"], train["s"], train["b"] if box else None,
                                                     train["err"])
                for label, box in FITS}
    tests = {path: collect(pipeline, path, args.test_images) for path in args.test}

    print(f"Bundle {name}; fitted on {len(train['mu'])} objects of {args.fit.name} ({args.fit_images} images).\n")
    rows = [[f"{path.parent.name}/{path.name} ({len(objects['mu'])} objects)",
             *(f"{spearmanr(confidence_of(objects, sections[label]), objects['iou'])[0]:.3f}" for label, _ in FITS)]
            for path, objects in tests.items()]
    print(md_table(["Spearman(confidence, IoU3D)", *(label for label, _ in FITS)], rows) + "\n")
    rows = []
    for path, objects in tests.items():
        for subset in ("seen", "novel"):
            keep = objects["group"] == subset
            rows.append([f"{path.parent.name}/{path.name}, {subset} ({int(keep.sum())} objects)",
                         *(_spearman(objects, sections[label], keep) for label, _ in FITS)])
        rows.append([f"{path.parent.name}/{path.name}, mean within a category (of {MIN_CATEGORY}+ objects)",
                     *(_within_categories(objects, sections[label]) for label, _ in FITS)])
    print(md_table(["Spearman(confidence, IoU3D), by subset", *(label for label, _ in FITS)], rows) + "\n")
    weights = [[label, *(f"{section.get(k, 0.0):.3f}" for k in ("mu_weight", "spread_weight", "box_height_weight",
                                                                 "bias", "residual_std"))]
               for label, section in sections.items() if section is not None]
    print(md_table(["fit", "mu", "s", "b", "bias", "residual std of log E"], weights) + "\n")

    every = {k: np.concatenate([objects[k] for objects in tests.values()]) for k in ("mu", "b", "iou")}
    height = np.exp(every["b"])
    rows = []
    for low, high in pairwise(HEIGHT_BINS):
        inside = (height >= low) & (height < high)
        label = f"{low:.0f}+ px" if np.isinf(high) else f"{low:.0f}-{high:.0f} px"
        rows.append([label, int(inside.sum()), *((f"{100 * every['iou'][inside].mean():.1f}",
                                                   f"{every['mu'][inside].mean():.2f}") if inside.any() else ("-", "-"))])
    print(md_table(["box height (backbone input)", "objects", "IoU3D %", "mean mu"], rows))
    own = pipeline.spec.data.get("confidence")
    rows = []
    for path, objects in tests.items():
        conf = confidence_of(objects, own)
        cells = []
        for threshold in THRESHOLDS:
            kept = conf >= threshold
            cells.append(f"{100 * kept.mean():.0f}% / {100 * objects['iou'][kept].mean():.1f}" if kept.any() else "0%")
        rows.append([f"{path.parent.name}/{path.name}", f"{100 * objects['iou'].mean():.1f}", *cells])
    print("\nThe bundle's own confidence, thresholded: objects kept / their mean IoU3D %\n")
    print(md_table(["split", "all objects, IoU3D %", *(f">= {t:g}" for t in THRESHOLDS)], rows))
    if args.plot is not None:
        plot_thresholds(tests, own, args.plot)


if __name__ == "__main__":
    main()
