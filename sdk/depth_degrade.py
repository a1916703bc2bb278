"""Depth maps the way real depth sources give them, made from the synthetic engine's exact ones.

A rendered depth map is exact to the pixel. A user's is not: an RGB-D sensor, a stereo pair or a metric depth
network smears depth across object edges (pixels there mix the object with what lies behind it) and adds noise
that is roughly proportional to the depth. :func:`degrade_depth_map` does both to a metric map, so that training
sees such maps (the training option ``map_degrade_prob``) and ``catfree3d eval --depth-map-degrade`` measures a
bundle on them. It is an imitation, not a sensor model: Gaussian edge smear of ``blur_px`` pixels (a normalised
convolution over the valid pixels, so that missing depth does not pull the neighbours towards 0) and per-pixel
multiplicative noise exp(N(0, ``noise``^2)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from catfree3d.errors import InputError

#: Training's degradations are drawn uniformly up to these levels: an edge smear of 2.5 px (Gaussian sigma) and 3%
#: multiplicative per-pixel noise.
MAX_BLUR_PX = 2.5
MAX_NOISE = 0.03
#: The first word of every per-image generator of this module (with the image's index or id), so that a map's
#: degradation is the same in every run and cache.
DEGRADE_SEED = 5309


@dataclass(frozen=True)
class MapDegradation:
    """An edge smear of ``blur_px`` (Gaussian sigma, px, >= 0) and multiplicative per-pixel noise
    exp(N(0, ``noise``^2)) (``noise`` >= 0, a fraction of the depth)."""

    blur_px: float
    noise: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.blur_px) and np.isfinite(self.noise) and self.blur_px >= 0 and self.noise >= 0):
            raise InputError(f"depth-map degradation: blur and noise must be finite and >= 0, got {self.blur_px} "
                             f"and {self.noise}")

    @classmethod
    def parse(cls, text: str) -> MapDegradation:
        """From ``"BLUR_PX,NOISE"`` (e.g. ``"1.5,0.02"``, the option ``--depth-map-degrade``); InputError
        otherwise."""
        try:
            blur, noise = (float(v) for v in text.split(","))
        except ValueError:
            raise InputError(f"--depth-map-degrade: expected BLUR_PX,NOISE (e.g. 1.5,0.02), got {text!r}") from None
        return cls(blur, noise)

    def describe(self) -> str:
        """The degradation in words, for reports."""
        return f"edges smeared by a {self.blur_px:g} px Gaussian, {100 * self.noise:g}% per-pixel noise"


def degrade_depth_map(depth_map: np.ndarray, degradation: MapDegradation, rng: np.random.Generator) -> np.ndarray:
    """``depth_map`` (H, W) m (NaN = no depth) smeared and noised by ``degradation`` (module docstring), as a new
    (H, W) float64 map; a pixel keeps no depth where less than half of its smearing window had any."""
    import cv2

    valid = np.isfinite(depth_map)
    out = np.where(valid, depth_map, 0.0)
    if degradation.blur_px > 0:
        weight = cv2.GaussianBlur(valid.astype(np.float64), (0, 0), degradation.blur_px)
        smeared = cv2.GaussianBlur(out, (0, 0), degradation.blur_px)
        valid = weight > 0.5
        out = smeared / np.maximum(weight, 1e-9)
    if degradation.noise > 0:
        out = out * np.exp(rng.normal(0.0, degradation.noise, out.shape))
    return np.where(valid, out, np.nan)


def training_degradation(index: int, prob: float) -> tuple[MapDegradation, np.random.Generator] | None:
    """The degradation of training image ``index``'s map, drawn with probability ``prob`` and levels uniform up to
    MAX_BLUR_PX and MAX_NOISE, with the generator that noises it; None for a map kept exact. The same for a given
    (index, prob) in every run."""
    rng = np.random.default_rng([DEGRADE_SEED, index])
    if rng.random() >= prob:
        return None
    return MapDegradation(float(rng.uniform(0, MAX_BLUR_PX)), float(rng.uniform(0, MAX_NOISE))), rng
