"""Photo-like domain randomisation of a rendered image ("the look"): exposure, gamma, contrast, saturation,
colour cast, vignetting, blur, sensor noise and the JPEG quality.

Used by the street scenes and the dense indoor family (``--scene outdoor|mixed``); plain ``--scene indoor`` images
are not changed. The parameters are drawn from the image's generator when the scene is sampled
(:func:`sample_look`), so an image stays a function of its seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Look:
    """Image-level randomisation: ``exposure`` gain, ``gamma`` (output = input ** gamma), ``contrast`` about mid
    grey, ``saturation`` (0 = grey), ``cast`` (3,) RGB gains, ``vignette`` (corner darkening 0-1), ``blur`` Gaussian
    sigma in pixels (0: none), ``noise`` sensor noise std (fraction of full scale, signal-dependent), ``jpeg`` quality
    and ``noise_seed`` (the noise pattern)."""

    exposure: float
    gamma: float
    contrast: float
    saturation: float
    cast: tuple[float, float, float]
    vignette: float
    blur: float
    noise: float
    jpeg: int
    noise_seed: int


def sample_look(rng: np.random.Generator) -> Look:
    """Random photo parameters (ranges chosen so most images stay well exposed)."""
    blur = float(rng.uniform(0.3, 1.3)) if rng.random() < 0.45 else 0.0
    return Look(
        exposure=float(np.exp(rng.normal(0.0, 0.22))),
        gamma=float(rng.uniform(0.8, 1.2)),
        contrast=float(rng.uniform(0.8, 1.2)),
        saturation=float(rng.uniform(0.6, 1.3)),
        cast=tuple(float(x) for x in np.clip(1.0 + rng.normal(0.0, 0.05, 3), 0.85, 1.15)),
        vignette=float(rng.uniform(0.0, 0.35)),
        blur=blur,
        noise=float(rng.uniform(0.0, 0.025)),
        jpeg=int(rng.integers(60, 96)),
        noise_seed=int(rng.integers(0, 2**31)),
    )


def develop(image: np.ndarray, look: Look) -> np.ndarray:
    """Apply ``look`` to an (H, W, 3) uint8 RGB image; returns a new (H, W, 3) uint8 image."""
    h, w = image.shape[:2]
    x = image.astype(np.float32) / 255.0
    if look.blur > 0:
        x = cv2.GaussianBlur(x, (0, 0), look.blur)
    x = x * (look.exposure * np.asarray(look.cast, dtype=np.float32))
    grey = x.mean(axis=2, keepdims=True)
    x = grey + look.saturation * (x - grey)
    x = 0.5 + look.contrast * (x - 0.5)
    if look.vignette > 0:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - (w - 1) / 2) / (w / 2)) ** 2 + ((yy - (h - 1) / 2) / (h / 2)) ** 2
        x = x * (1.0 - look.vignette * np.clip(r2 / 2.0, 0.0, 1.0))[..., None]
    x = np.clip(x, 0.0, 1.0) ** look.gamma
    if look.noise > 0:
        noise = np.random.default_rng(look.noise_seed).standard_normal((h, w, 3), dtype=np.float32)
        x = x + noise * (look.noise * np.sqrt(0.2 + x))
    return np.clip(x * 255.0 + 0.5, 0.0, 255.0).astype(np.uint8)
