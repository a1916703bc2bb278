"""The confidence of a result: the model's own error estimate mu, fused with how far its proposals disagree and how
large the object looks.

mu is trained to predict log(E / 0.05), E the corner Chamfer L1 error over the box diagonal, so exp(-mu) alone is
a confidence (and the only one of bundles without a ``confidence`` section, spec formats 1-3 included). A bundle
whose spec has one (:class:`catfree3d.models_spec.ConfidenceSpec`, fitted at export on held-out data) also uses
the proposals' spread and the 2D box's height: each proposal p of an object gets

    confidence_p = exp(-(mu_weight * mu_p + spread_weight * s + box_height_weight * b + bias))
    s = log(spread_m / diagonal),  b = log(box height in backbone-input px)

with ``spread_m`` the object's RMS corner distance of its proposals from the chosen box (m) and ``diagonal`` the
chosen box's diagonal (m). s and b are clipped to the fit's ranges (an input beyond what the fit saw cannot push
the confidence further), and an object with a single proposal (no spread to measure) takes the fit's median s.
Every term is free of metres: scaling the depth scales the spread and the diagonal alike, so the confidence is
unchanged. b corrects mu's lean towards large boxes: mu falls steadily with the box's size while the error does
not (the tallest boxes are about as poor as the smallest). The weights are non-negative, so the
min-mu proposal stays the most confident one of its object.
"""

from __future__ import annotations

import numpy as np

from catfree3d.models_spec import ConfidenceSpec


def log_relative_spread(spread_m: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """s = log(spread_m / diagonal) (N,) of objects with spreads ``spread_m`` (N,) m and chosen boxes' ``dims``
    (N, 3) m; -inf where the spread is 0."""
    diagonal = np.linalg.norm(np.asarray(dims, dtype=np.float64), axis=-1)
    with np.errstate(divide="ignore"):
        return np.log(np.asarray(spread_m, dtype=np.float64) / diagonal)


def log_box_height(boxes_in: np.ndarray) -> np.ndarray:
    """b = log of the height (N,) of boxes (N, 4) xyxy in backbone-input px (at least 1 px)."""
    boxes_in = np.asarray(boxes_in, dtype=np.float64)
    return np.log(np.maximum(boxes_in[..., 3] - boxes_in[..., 1], 1.0))


def confidences(calibration: ConfidenceSpec | None, mu: np.ndarray, spread_m: np.ndarray,
                dims: np.ndarray, boxes_in: np.ndarray) -> np.ndarray:
    """Per-proposal confidences (N, P) in (0, inf) from mu (N, P), each object's spread (N,) m, chosen dims
    (N, 3) m and 2D box (N, 4) xyxy in backbone-input px; exp(-mu) when ``calibration`` is None. Higher = more
    certain."""
    mu = np.asarray(mu, dtype=np.float64)
    if calibration is None:
        return np.exp(-mu)
    if mu.shape[-1] < 2:
        s = np.full(mu.shape[:-1], calibration.log_spread_default)
    else:
        s = log_relative_spread(spread_m, dims)
    return fused_confidence(calibration, mu, s, log_box_height(boxes_in))


def fused_confidence(calibration: ConfidenceSpec, mu: np.ndarray, s: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The fitted formula (module docstring) on mu (N, P), s (N,) and b (N,), each clipped to the fit's range
    (b unused by a fit without the box term): confidences (N, P)."""
    c = calibration
    s = np.clip(np.asarray(s, dtype=np.float64), *c.log_spread_range)
    logit = c.mu_weight * np.asarray(mu, dtype=np.float64) + c.spread_weight * s[..., None] + c.bias
    if c.log_box_height_range is not None:
        b = np.clip(np.asarray(b, dtype=np.float64), *c.log_box_height_range)
        logit = logit + c.box_height_weight * b[..., None]
    return np.exp(-logit)
