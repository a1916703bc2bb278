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
        exposure=float(np.exp(rng.normal(0.15, 0.22))),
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


_TILE = 1024
_NOISE: list[np.ndarray] = []  # one fixed standard-normal tile (_TILE, _TILE, 3) float32 per process


def _noise(h: int, w: int, seed: int) -> np.ndarray:
    """Standard-normal noise (h, w, 3) float32: a crop of a fixed tile at an offset given by ``seed``."""
    if not _NOISE:
        _NOISE.append(np.random.default_rng(20261215).standard_normal((_TILE, _TILE, 3), dtype=np.float32))
    oy, ox = seed % _TILE, (seed // _TILE) % _TILE
    rows, cols = (oy + np.arange(h)) % _TILE, (ox + np.arange(w)) % _TILE
    if oy + h <= _TILE and ox + w <= _TILE:
        return _NOISE[0][oy:oy + h, ox:ox + w]
    return _NOISE[0][rows[:, None], cols[None, :]]


def develop(image: np.ndarray, look: Look) -> np.ndarray:
    """Apply ``look`` to an (H, W, 3) uint8 RGB image; returns a new (H, W, 3) uint8 image.

    Order: blur, saturation, then a per-channel tone curve (exposure x cast, contrast about mid grey, gamma) as a
    lookup table, then vignetting and signal-dependent noise."""
    h, w = image.shape[:2]
    x = cv2.GaussianBlur(image, (0, 0), look.blur) if look.blur > 0 else np.ascontiguousarray(image)
    if look.saturation != 1.0:
        grey = cv2.cvtColor(cv2.cvtColor(x, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
        x = cv2.addWeighted(x, look.saturation, grey, 1.0 - look.saturation, 0.0)
    v = np.arange(256, dtype=np.float64)[:, None] / 255.0 * (look.exposure * np.asarray(look.cast))[None]
    curve = np.clip(0.5 + look.contrast * (v - 0.5), 0.0, 1.0) ** look.gamma  # (256, 3)
    x = cv2.LUT(x, np.round(curve * 255.0).astype(np.uint8)[:, None, :])
    if look.vignette <= 0 and look.noise <= 0:
        return x
    f = x.astype(np.float32)
    if look.vignette > 0:
        yy, xx = np.ogrid[0:h, 0:w]
        r2 = ((xx - (w - 1) / 2) / (w / 2)) ** 2 + ((yy - (h - 1) / 2) / (h / 2)) ** 2
        f *= (1.0 - look.vignette * np.clip(r2 / 2.0, 0.0, 1.0)).astype(np.float32)[..., None]
    if look.noise > 0:
        f += _noise(h, w, look.noise_seed) * (np.float32(look.noise * 255.0) * (np.float32(0.5) + f / np.float32(510.0)))
    return np.clip(f + 0.5, 0.0, 255.0).astype(np.uint8)
