"""Random surface colours by material family (RGB in [0, 1]) and the pattern each family is drawn with."""

from __future__ import annotations

import colorsys

import numpy as np

from catfree3d.synth.shapes import GRAIN, PLAIN

#: family -> (hue range, saturation range, value range, pattern)
FAMILIES = {
    "wood": ((0.05, 0.11), (0.35, 0.75), (0.25, 0.75), GRAIN),
    "fabric": ((0.0, 1.0), (0.1, 0.55), (0.25, 0.85), PLAIN),
    "metal": ((0.0, 1.0), (0.0, 0.08), (0.35, 0.85), PLAIN),
    "plastic": ((0.0, 1.0), (0.45, 0.95), (0.45, 0.95), PLAIN),
    "white": ((0.0, 1.0), (0.0, 0.06), (0.8, 0.97), PLAIN),
    "dark": ((0.0, 1.0), (0.0, 0.2), (0.05, 0.2), PLAIN),
    "glass": ((0.5, 0.65), (0.05, 0.25), (0.55, 0.9), PLAIN),
    "green": ((0.22, 0.4), (0.45, 0.85), (0.25, 0.6), PLAIN),
}


def color(rng: np.random.Generator, family: str) -> np.ndarray:
    """A random RGB colour (3,) of a material family."""
    (h0, h1), (s0, s1), (v0, v1), _ = FAMILIES[family]
    return np.array(colorsys.hsv_to_rgb(rng.uniform(h0, h1), rng.uniform(s0, s1), rng.uniform(v0, v1)))


def pattern(family: str) -> int:
    """The surface pattern a family is drawn with."""
    return FAMILIES[family][3]


def shade_of(c: np.ndarray, rng: np.random.Generator, spread: float = 0.15) -> np.ndarray:
    """A variation of colour ``c`` (brightness scaled by 1 +- ``spread``), for parts of one piece."""
    return np.clip(c * rng.uniform(1.0 - spread, 1.0 + spread), 0.0, 1.0)
