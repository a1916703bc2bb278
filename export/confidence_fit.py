"""Fitting a bundle's confidence (spec ``confidence``, :mod:`catfree3d.runtime.confidence`) on held-out data.

The exported bundle predicts every evaluated object of up to ``images`` images of a split with 3D ground truth
(GT 2D boxes and GT centre depths, the bundle's default sampling, ``catfree3d eval``'s seeds). Per object it
records the chosen proposal's mu, s = log(spread_m / diagonal), b = log(2D box height in backbone-input px) and
the error E = corner Chamfer L1 / GT box diagonal, the quantity mu is trained to predict as log(E / 0.05). A
least-squares fit of log(E / 0.05) on (mu, s, b, 1) gives the weights: the confidence exp(-fit) then means an
expected E of about 0.05 / confidence on data like the fit's, and ranks objects by all three signals.

The same predictions give the box refinement its ratio (spec ``sampling.refine``, :mod:`catfree3d.runtime.box_refine`):
``tight_over_projected``, the median over the objects of the prompt box's width and height over those of the
chosen box's projection clipped to the image. The predictions run without the refinement, as its first pass does.

The export fits both into the bundle it writes (``catfree3d export --confidence-data``); :func:`refit_bundle`
(``catfree3d fit-confidence``) fits a finished bundle's anew, e.g. on a val split of the user's own domain. Neither
needs torch.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from catfree3d.data import IgnoreRules, load_omni3d
from catfree3d.evaluation.context import ImageContext, sampler_seed
from catfree3d.export.bundle_rewrite import rewritten_bundle
from catfree3d.metrics import chamfer_l1, iou_3d
from catfree3d.models_spec import Spec, parse_spec, template_dict
from catfree3d.paths import display_path
from catfree3d.runtime.bundle import SPEC_NAME, Bundle, write_manifest
from catfree3d.runtime.confidence import log_box_height, log_relative_spread
from catfree3d.runtime.errors import InputError
from catfree3d.runtime.geometry import box_to_2d
from catfree3d.runtime.pipeline import Pipeline
from catfree3d.runtime.preprocess import LetterboxTransform

#: A progress callback: one message at a time.
Progress = Callable[[str], None]
#: The fewest objects a fit accepts.
MIN_OBJECTS = 50
#: Percentiles of the fit's s and b that bound them at run time (a spread or box beyond what the fit saw is clipped).
CLIP_PERCENTILES = (0.1, 99.9)


def collect(pipeline: Pipeline, data: Path, images: int,
            progress: Callable[[int, int], None] | None = None) -> dict[str, np.ndarray]:
    """``mu``, ``s``, ``b``, ``err`` (E) and, for reports, ``iou`` (IoU3D), ``category`` and ``group`` (str), each
    (M,), and ``ratio`` (M, 2) (the prompt box's width and height over its chosen box's projection's, NaN where
    that has none), of the evaluated objects of up to ``images`` images of ``data`` (evenly spread);
    ``progress(done, total)`` after each image."""
    records = [r for r in load_omni3d(data, rules=IgnoreRules.test()).images if any(not o.ignore for o in r.objects)]
    if not records:
        raise InputError(f"{data}: has no evaluated objects to fit the confidence on")
    picks = np.unique(np.linspace(0, len(records) - 1, min(images, len(records))).round().astype(int))
    rows: dict[str, list[np.ndarray]] = {k: [] for k in ("mu", "s", "b", "err", "iou", "category", "group", "ratio")}
    for done, i in enumerate(picks, 1):
        record = records[i]
        ctx = ImageContext.from_record(record)
        out = pipeline.predict(ctx.image_rgb, ctx.boxes, ctx.depths, record.K, seed=sampler_seed(0, record.id))
        diagonal = np.linalg.norm(ctx.gt_corners[:, 6] - ctx.gt_corners[:, 0], axis=-1)
        transform = LetterboxTransform.for_spec(record.width, record.height, pipeline.spec.image)
        rows["mu"].append(out.mu)
        rows["s"].append(log_relative_spread(out.spread_m, out.dims))
        rows["b"].append(log_box_height(transform.boxes_to_input(ctx.boxes)))
        rows["err"].append(chamfer_l1(out.corners, ctx.gt_corners) / diagonal)
        rows["iou"].append(iou_3d(out.corners, ctx.gt_corners))
        trunc = box_to_2d(out.corners, record.K, np.array([record.width, record.height], dtype=np.float64))[1]
        with np.errstate(divide="ignore", invalid="ignore"):
            rows["ratio"].append((ctx.boxes[:, 2:] - ctx.boxes[:, :2]) / (trunc[:, 2:] - trunc[:, :2]))
        rows["category"].append(np.array([obj.category for obj in ctx.objects], dtype=str))
        rows["group"].append(np.array([obj.group or "" for obj in ctx.objects], dtype=str))
        if progress is not None:
            progress(done, len(picks))
    return {k: np.concatenate(v) for k, v in rows.items()}


def fit(mu: np.ndarray, s: np.ndarray, b: np.ndarray | None, err: np.ndarray) -> dict[str, Any]:
    """The spec's ``confidence`` section fitted to objects' mu (M,), s (M,), b (M,) and error E (M,) (see the
    module docstring), with its residual standard deviation (of log E); ``b`` None fits without the box term (as
    the first format-4 bundles were). A negative spread or box weight is refitted as 0 (the term then adds
    nothing); InputError when too few objects have a finite s and E > 0, or mu does not predict E (a non-positive
    mu weight)."""
    mu, s, err = (np.asarray(a, dtype=np.float64) for a in (mu, s, err))
    b = np.zeros_like(mu) if b is None else np.asarray(b, dtype=np.float64)
    keep = np.isfinite(mu) & np.isfinite(s) & np.isfinite(b) & np.isfinite(err) & (err > 0)
    if keep.sum() < MIN_OBJECTS:
        raise InputError(f"confidence fit: {int(keep.sum())} usable objects, at least {MIN_OBJECTS} needed")
    mu, s, b, err = mu[keep], s[keep], b[keep], err[keep]
    s_range, b_range = (tuple(float(v) for v in np.percentile(x, CLIP_PERCENTILES)) for x in (s, b))
    s, b = np.clip(s, *s_range), np.clip(b, *b_range)
    y = np.log(err / 0.05)
    X = np.stack([mu, s, b, np.ones_like(mu)], axis=1)
    box_term = b_range[1] > b_range[0]  # a constant b (none given) is no term
    optional = [1, 2] if box_term else [1]
    coef = np.zeros(4)
    while True:  # least squares; the most negative optional weight dropped until none is
        columns = [0, *optional, 3]
        coef[:] = 0.0
        coef[columns] = np.linalg.lstsq(X[:, columns], y, rcond=None)[0]
        negative = [i for i in optional if coef[i] < 0]
        if not negative:
            break
        optional.remove(min(negative, key=lambda i: coef[i]))
    if coef[0] <= 0:
        raise InputError(f"confidence fit: mu does not predict the error (weight {coef[0]:.3g}); is the model trained?")
    section = {"mu_weight": float(coef[0]), "spread_weight": float(coef[1]), "bias": float(coef[3]),
               "log_spread_range": list(s_range), "log_spread_default": float(np.median(s)), "fit_objects": len(y),
               "residual_std": float(np.std(y - X @ coef))}
    if box_term:
        section.update(box_height_weight=float(coef[2]), log_box_height_range=list(b_range))
    return section


def fit_ratio(ratio: np.ndarray) -> list[float]:
    """The refinement's ``tight_over_projected`` [w, h]: the median of the objects' finite positive ratios (M, 2),
    rounded to 3 decimals; InputError with fewer than MIN_OBJECTS of them."""
    ratio = np.asarray(ratio, dtype=np.float64).reshape(-1, 2)
    keep = np.all(np.isfinite(ratio) & (ratio > 0), axis=1)
    if keep.sum() < MIN_OBJECTS:
        raise InputError(f"refinement fit: {int(keep.sum())} usable objects, at least {MIN_OBJECTS} needed")
    return [round(float(v), 3) for v in np.median(ratio[keep], axis=0)]


def refit_bundle(bundle: str | Path, out: str | Path, data: str | Path, images: int = 200,
                 progress: Progress | None = None) -> dict[str, Any]:
    """Fit the ``confidence`` (and the refinement's ratio) of the (verified) bundle folder ``bundle`` anew on ``data`` (an Omni3D split with 3D
    ground truth, held out of training; up to ``images`` of its images) and write the result to ``out`` (which may
    be ``bundle`` itself: it is replaced only once the fit succeeded). The graphs are unchanged; the manifest
    records the fit and hashes the new spec. Returns the fitted section."""
    source, out, data = Path(bundle), Path(out), Path(data)
    loaded = Bundle.load(source)
    with rewritten_bundle(source, out) as staging:
        spec = fit_into_bundle(staging, loaded.spec, data, images, progress)
        write_manifest(staging, dict(loaded.manifest, confidence_fit=fit_record(data, images)))
    return spec.data["confidence"]


def fit_into_bundle(folder: Path, spec: Spec, data: Path, images: int, progress: Progress | None = None) -> Spec:
    """The bundle's spec with the ``confidence`` and ``sampling.refine`` (the template's, with the fitted ratio)
    fitted on ``data`` by the fp32 bundle in ``folder`` (its spec.json rewritten, the template's docs with them; the
    manifest is the caller's)."""
    def images_done(done: int, total: int) -> None:
        if progress is not None:
            progress(f"fitting the confidence on {data.name}: {done}/{total} images")

    objects = collect(Pipeline(folder, refine=False), data, images, images_done)
    confidence = fit(objects["mu"], objects["s"], objects["b"], objects["err"])
    template = template_dict()
    sampling = dict(spec.data["sampling"], refine=dict(template["sampling"]["refine"],
                                                        tight_over_projected=fit_ratio(objects["ratio"])),
                    refine_doc=template["sampling"]["refine_doc"])
    data_dict = dict(spec.data, confidence=confidence, confidence_doc=template["confidence_doc"], sampling=sampling)
    fitted = parse_spec(data_dict, source=SPEC_NAME, trained=True)
    (folder / SPEC_NAME).write_text(fitted.to_json(), encoding="utf-8")
    return fitted


def fit_record(data: Path, images: int) -> dict[str, Any]:
    """The manifest's record of a confidence fit: the data (path-free), the images asked for, when."""
    return {"data": display_path(data), "images": images,
            "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
