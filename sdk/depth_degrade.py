"""Depth maps the way real depth sources give them, made from the synthetic engine's exact ones.

A rendered depth map is exact to the pixel. A user's is not: an RGB-D sensor, a stereo pair or a metric depth
network smears depth across object edges (pixels there mix the object with what lies behind it) and adds noise
that is roughly proportional to the depth. A LiDAR projected into the camera gives depth at a few pixels only (a
64-beam scanner covers about 5% of a driving frame's pixels, a 32-beam one 1-2%). :func:`degrade_depth_map` does
all three to a metric map, so that training sees such maps (the training option ``map_degrade_prob``, smear and
noise) and ``catfree3d eval --depth-map-degrade`` measures a bundle on them. It is an imitation, not a sensor model:
Gaussian edge smear of ``blur_px`` pixels (a normalised convolution over the valid pixels, so that missing depth
does not pull the neighbours towards 0), per-pixel multiplicative noise exp(N(0, ``noise``^2)), then a uniform random
``keep`` fraction of the valid pixels kept (the rest read as missing), as depth-completion work samples sparse depth.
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
    """An edge smear of ``blur_px`` (Gaussian sigma, px, >= 0), multiplicative per-pixel noise
    exp(N(0, ``noise``^2)) (``noise`` >= 0, a fraction of the depth) and the fraction ``keep`` (0 < keep <= 1) of
    the valid pixels that keep their depth (1: a dense map)."""

    blur_px: float
    noise: float
    keep: float = 1.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.blur_px) and np.isfinite(self.noise) and self.blur_px >= 0 and self.noise >= 0):
            raise InputError(f"depth-map degradation: blur and noise must be finite and >= 0, got {self.blur_px} "
                             f"and {self.noise}")
        if not (np.isfinite(self.keep) and 0 < self.keep <= 1):
            raise InputError(f"depth-map degradation: the kept fraction must lie in (0, 1], got {self.keep}")

    @classmethod
    def parse(cls, text: str) -> MapDegradation:
        """From ``"BLUR_PX,NOISE"`` or ``"BLUR_PX,NOISE,KEEP"`` (e.g. ``"1.5,0.02"``, ``"0,0.01,0.05"``: the option
        ``--depth-map-degrade``); InputError otherwise."""
        try:
            values = [float(v) for v in text.split(",")]
            if len(values) not in (2, 3):
                raise ValueError
        except ValueError:
            raise InputError(f"--depth-map-degrade: expected BLUR_PX,NOISE[,KEEP] (e.g. 1.5,0.02 or 0,0.01,0.05), "
                             f"got {text!r}") from None
        return cls(*values)

    def describe(self) -> str:
        """The degradation in words, for reports."""
        words = f"edges smeared by a {self.blur_px:g} px Gaussian, {100 * self.noise:g}% per-pixel noise"
        return words if self.keep == 1 else f"{words}, {100 * self.keep:g}% of the pixels kept (sparse, as a LiDAR's)"


def degrade_depth_map(depth_map: np.ndarray, degradation: MapDegradation, rng: np.random.Generator) -> np.ndarray:
    """``depth_map`` (H, W) m (NaN = no depth) smeared, noised and thinned by ``degradation`` (module docstring), as
    a new (H, W) float64 map; a pixel keeps no depth where less than half of its smearing window had any."""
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
    if degradation.keep < 1:
        valid &= rng.random(out.shape) < degradation.keep
    return np.where(valid, out, np.nan)


def training_degradation(index: int, prob: float) -> tuple[MapDegradation, np.random.Generator] | None:
    """The degradation of training image ``index``'s map, drawn with probability ``prob`` and levels uniform up to
    MAX_BLUR_PX and MAX_NOISE, with the generator that noises it; None for a map kept exact. The same for a given
    (index, prob) in every run."""
    rng = np.random.default_rng([DEGRADE_SEED, index])
    if rng.random() >= prob:
        return None
    return MapDegradation(float(rng.uniform(0, MAX_BLUR_PX)), float(rng.uniform(0, MAX_NOISE))), rng
