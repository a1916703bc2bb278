"""Fitting a bundle's confidence (spec ``confidence``, :mod:`catfree3d.runtime.confidence`) on held-out data.

The exported bundle predicts every evaluated object of up to ``images`` images of a split with 3D ground truth
(GT 2D boxes and GT centre depths, the bundle's default sampling, ``catfree3d eval``'s seeds). Per object it
records the chosen proposal's mu, s = log(spread_m / diagonal) and the error E = corner Chamfer L1 / GT box
diagonal, the quantity mu is trained to predict as log(E / 0.05). A least-squares fit of log(E / 0.05) on
(mu, s, 1) gives the weights: the confidence exp(-fit) then means an expected E of about 0.05 / confidence on
data like the fit's, and ranks objects by both signals.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from catfree3d.data import IgnoreRules, load_omni3d
from catfree3d.evaluation.context import ImageContext, sampler_seed
from catfree3d.metrics import chamfer_l1
from catfree3d.runtime.confidence import log_relative_spread
from catfree3d.runtime.errors import InputError
from catfree3d.runtime.pipeline import Pipeline

#: The fewest objects a fit accepts.
MIN_OBJECTS = 50
#: Percentiles of the fit's s that bound it at run time (a spread beyond what the fit saw is clipped).
CLIP_PERCENTILES = (0.1, 99.9)


def collect(pipeline: Pipeline, data: Path, images: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """mu (M,), s (M,) and E (M,) of the evaluated objects of up to ``images`` images of ``data`` (evenly spread)."""
    records = [r for r in load_omni3d(data, rules=IgnoreRules.test()).images if any(not o.ignore for o in r.objects)]
    if not records:
        raise InputError(f"{data}: has no evaluated objects to fit the confidence on")
    picks = np.unique(np.linspace(0, len(records) - 1, min(images, len(records))).round().astype(int))
    mu, s, err = [], [], []
    for i in picks:
        record = records[i]
        ctx = ImageContext.from_record(record)
        out = pipeline.predict(ctx.image_rgb, ctx.boxes, ctx.depths, record.K, seed=sampler_seed(0, record.id))
        diagonal = np.linalg.norm(ctx.gt_corners[:, 6] - ctx.gt_corners[:, 0], axis=-1)
        mu.append(out.mu)
        s.append(log_relative_spread(out.spread_m, out.dims))
        err.append(chamfer_l1(out.corners, ctx.gt_corners) / diagonal)
    return np.concatenate(mu), np.concatenate(s), np.concatenate(err)


def fit(mu: np.ndarray, s: np.ndarray, err: np.ndarray) -> dict[str, Any]:
    """The spec's ``confidence`` section fitted to objects' mu (M,), s (M,) and error E (M,) (see the module
    docstring), with its residual standard deviation (of log E). A negative spread weight is refitted as 0 (the
    spread then adds nothing); InputError when too few objects have a finite s and E > 0, or mu does not predict E
    (a non-positive mu weight)."""
    mu, s, err = (np.asarray(a, dtype=np.float64) for a in (mu, s, err))
    keep = np.isfinite(mu) & np.isfinite(s) & np.isfinite(err) & (err > 0)
    if keep.sum() < MIN_OBJECTS:
        raise InputError(f"confidence fit: {int(keep.sum())} usable objects, at least {MIN_OBJECTS} needed")
    mu, s, err = mu[keep], s[keep], err[keep]
    low, high = (float(v) for v in np.percentile(s, CLIP_PERCENTILES))
    s = np.clip(s, low, high)
    y = np.log(err / 0.05)
    X = np.stack([mu, s, np.ones_like(mu)], axis=1)
    coef = np.linalg.lstsq(X, y, rcond=None)[0]
    if coef[1] < 0:
        coef = np.insert(np.linalg.lstsq(X[:, [0, 2]], y, rcond=None)[0], 1, 0.0)
    if coef[0] <= 0:
        raise InputError(f"confidence fit: mu does not predict the error (weight {coef[0]:.3g}); is the model trained?")
    return {"mu_weight": float(coef[0]), "spread_weight": float(coef[1]), "bias": float(coef[2]),
            "log_spread_range": [low, high], "log_spread_default": float(np.median(s)), "fit_objects": len(y),
            "residual_std": float(np.std(y - X @ coef))}
