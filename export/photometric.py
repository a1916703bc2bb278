"""Photometric augmentation of training images, applied before the frozen backbone's features are cached.

The backbone is frozen and its maps are cached once per image copy (the original and its mirror), so
augmentation happens at caching time: each copy is drawn through :func:`augment` with its own generator
(``numpy.random.default_rng([seed, image index, copy])``), the cache then holds two differently augmented
versions of every training image. Geometry is untouched (labels stay valid): only colours, sharpness and noise
change, as they do between cameras. A copy is left clean with probability ``1 - p``.
"""

from __future__ import annotations

import cv2
import numpy as np


def augment(rgb: np.ndarray, rng: np.random.Generator, p: float = 0.8) -> np.ndarray:
    """A photometrically changed copy of an (H, W, 3) uint8 RGB image (same shape and dtype).

    With probability ``p``: brightness x U(0.6, 1.4), contrast x U(0.6, 1.4) about the mean, saturation
    x U(0.4, 1.5), a colour cast (per-channel gain U(0.88, 1.12)) and gamma U(0.7, 1.4); then, independently,
    Gaussian blur (sigma U(0.3, 1.5) px, probability 0.3), sensor noise (sigma U(2, 9) levels, 0.4) and a JPEG
    round trip (quality U(30, 90), 0.3).
    """
    if rng.random() >= p:
        return rgb
    x = rgb.astype(np.float32) / 255.0
    x = x * rng.uniform(0.6, 1.4)
    mean = x.mean()
    x = (x - mean) * rng.uniform(0.6, 1.4) + mean
    grey = x.mean(axis=2, keepdims=True)
    x = grey + (x - grey) * rng.uniform(0.4, 1.5)
    x = x * rng.uniform(0.88, 1.12, size=3).astype(np.float32)
    x = np.clip(x, 0.0, 1.0) ** rng.uniform(0.7, 1.4)
    out = np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if rng.random() < 0.3:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.3, 1.5))
    if rng.random() < 0.4:
        noise = rng.normal(0.0, rng.uniform(2.0, 9.0), size=out.shape)
        out = np.clip(out + noise, 0, 255).astype(np.uint8)
    if rng.random() < 0.3:
        ok, jpg = cv2.imencode(".jpg", out[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(30, 91))])
        if ok:
            out = np.ascontiguousarray(cv2.imdecode(jpg, cv2.IMREAD_COLOR)[:, :, ::-1])
    return out
