"""Prompt corruption shared by training and evaluation: the paper's 2D-box noise model and a relative depth noise.

The box noise is the supplementary material's equations (Sec. "Noise on 2D Box"), implemented literally::

    w' = w + N(0, sigma_scale^2)          h' = h + N(0, sigma_scale^2)
    x' = x + N(0, sigma_trans^2 * w)      y' = y + N(0, sigma_trans^2 * h)

with (x, y) the box centre and (w, h) its width and height. The paper does not state the units; read in pixels
the noise would be invisible (sigma 0.05 px), so we read every quantity in *normalised image units*: x and w
divided by the image width W, y and h by the image height H (the units of the prompt fields ``w2d`` / ``h2d``).
Scale noise is then an absolute std of ``sigma_scale`` image widths / heights, whatever the box size, and the
translation std is ``sigma_trans * sqrt(w / W)`` image widths (variance proportional to the box size). A noisy
width or height is clamped below at ``MIN_BOX_PX`` pixels (the equations allow negative sizes).

A detector's errors grow with the box instead (its box overlaps the object by about the same IoU whatever the
object's size), so ``BoxNoise(relative=True)`` draws them in units of each box::

    w' = w exp(N(0, sigma_scale^2))       h' = h exp(N(0, sigma_scale^2))
    x' = x + N(0, sigma_trans^2) w        y' = y + N(0, sigma_trans^2) h

a change of image resolution then leaves the noisy boxes where they were relative to the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Smallest width / height (pixels) a noisy 2D box keeps: the additive scale noise can make sizes negative.
MIN_BOX_PX = 1.0


@dataclass(frozen=True)
class BoxNoise:
    """Standard deviations of the paper's 2D-box noise (normalised image units), or with ``relative`` of the
    detector-like noise in units of each box (see the module docstring)."""

    sigma_scale: float = 0.0
    sigma_trans: float = 0.0
    relative: bool = False

    def __post_init__(self) -> None:
        if not (self.sigma_scale >= 0.0 and self.sigma_trans >= 0.0):
            raise ValueError(f"box noise sigmas must be >= 0, got {self.sigma_scale}, {self.sigma_trans}")

    @property
    def active(self) -> bool:
        """Whether this noise changes any box."""
        return self.sigma_scale > 0.0 or self.sigma_trans > 0.0

    def label(self) -> str:
        """Short text ``scale=0.05,trans=0.00`` for tables and file names."""
        return f"scale={self.sigma_scale:.2f},trans={self.sigma_trans:.2f}" + (",relative" if self.relative else "")


def perturb_boxes(
    boxes: np.ndarray, image_size: tuple[int, int], noise: BoxNoise, rng: np.random.Generator
) -> np.ndarray:
    """Noisy copies (N, 4) of xyxy pixel boxes (N, 4) in an image of ``image_size`` = (W, H) pixels.

    Draws, in this order, ``rng.standard_normal((N, 4))`` columns = (scale w, scale h, trans x, trans y), so the
    same generator state gives the same noise whatever the sigmas (settings compare on the same draws).
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    W, H = float(image_size[0]), float(image_size[1])
    z = rng.standard_normal((len(boxes), 4))
    if not noise.active:
        return boxes.copy()
    if noise.relative:
        centre, size = (boxes[:, :2] + boxes[:, 2:]) / 2.0, boxes[:, 2:] - boxes[:, :2]
        new_size = np.maximum(size * np.exp(noise.sigma_scale * z[:, :2]), MIN_BOX_PX)
        new_centre = centre + noise.sigma_trans * size * z[:, 2:]
        return np.concatenate([new_centre - new_size / 2.0, new_centre + new_size / 2.0], axis=1)
    x = (boxes[:, 0] + boxes[:, 2]) / 2.0 / W
    y = (boxes[:, 1] + boxes[:, 3]) / 2.0 / H
    w = (boxes[:, 2] - boxes[:, 0]) / W
    h = (boxes[:, 3] - boxes[:, 1]) / H
    w_new = np.maximum(w + noise.sigma_scale * z[:, 0], MIN_BOX_PX / W)
    h_new = np.maximum(h + noise.sigma_scale * z[:, 1], MIN_BOX_PX / H)
    x_new = x + noise.sigma_trans * np.sqrt(w) * z[:, 2]
    y_new = y + noise.sigma_trans * np.sqrt(h) * z[:, 3]
    return np.stack(
        [(x_new - w_new / 2) * W, (y_new - h_new / 2) * H, (x_new + w_new / 2) * W, (y_new + h_new / 2) * H],
        axis=1,
    )


def perturb_depths(depths: np.ndarray, rel_sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Noisy depths (N,) metres: ``z * exp(N(0, rel_sigma^2))`` (relative error, always positive).

    A stand-in for an imperfect depth source (``--depth-source noisy``); ``rel_sigma`` 0.1 is about 10 % error.
    """
    depths = np.asarray(depths, dtype=np.float64).reshape(-1)
    return depths * np.exp(rel_sigma * rng.standard_normal(depths.shape))
