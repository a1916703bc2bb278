"""The confidence of a result: the model's own error estimate mu, fused with how far its proposals disagree.

mu is trained to predict log(E / 0.05), E the corner Chamfer L1 error over the box diagonal, so exp(-mu) alone is
a confidence (and the only one of bundles without a ``confidence`` section, spec formats 1-3 included). A bundle
whose spec has one (:class:`catfree3d.models_spec.ConfidenceSpec`, fitted at export on held-out data) also uses
the proposals' spread: each proposal p of an object gets

    confidence_p = exp(-(mu_weight * mu_p + spread_weight * s + bias)),  s = log(spread_m / diagonal)

with ``spread_m`` the object's RMS corner distance of its proposals from the chosen box (m) and ``diagonal`` the
chosen box's diagonal (m). s is clipped to the fit's range, and an object with a single proposal (no spread to
measure) takes the fit's median s. Both terms are free of metres: scaling the depth scales the spread and the
diagonal alike, so the confidence is unchanged. The weights are positive, so the min-mu proposal stays the most
confident one of its object.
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


def confidences(calibration: ConfidenceSpec | None, mu: np.ndarray, spread_m: np.ndarray,
                dims: np.ndarray) -> np.ndarray:
    """Per-proposal confidences (N, P) in (0, inf) from mu (N, P), each object's spread (N,) m and chosen dims
    (N, 3) m; exp(-mu) when ``calibration`` is None. Higher = more certain."""
    mu = np.asarray(mu, dtype=np.float64)
    if calibration is None:
        return np.exp(-mu)
    c = calibration
    if mu.shape[-1] < 2:
        s = np.full(mu.shape[:-1], c.log_spread_default)
    else:
        s = np.clip(log_relative_spread(spread_m, dims), *c.log_spread_range)
    return np.exp(-(c.mu_weight * mu + c.spread_weight * s[..., None] + c.bias))
