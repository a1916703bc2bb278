"""Depth maps the way real depth sources give them, made from the synthetic engine's exact ones.

A rendered depth map is exact to the pixel. A user's is not: an RGB-D sensor, a stereo pair or a metric depth
network smears depth across object edges (pixels there mix the object with what lies behind it) and adds noise that
is roughly proportional to the depth. A LiDAR projected into the camera gives depth at a few pixels only (the
scanner below covers 3.5% of a KITTI frame's pixels with 64 beams and 1.7% with 32: docs/REAL_WORLD.md section 36).
:func:`degrade_depth_map` does all three to a metric map, so that training sees such maps (the training option
``map_degrade_prob``, smear and noise) and ``catfree3d eval --depth-map-degrade`` measures a bundle on them. It is
an imitation, not a sensor model: Gaussian edge smear of ``blur_px`` pixels (a normalised convolution over the valid
pixels, so that missing depth does not pull the neighbours towards 0), per-pixel multiplicative noise exp(N(0,
``noise``^2)), then a uniform random ``keep`` fraction of the valid pixels kept (the rest read as missing), as
depth-completion work samples sparse depth, or only the pixels a scanning LiDAR's ``beams`` hit: rows of returns
evenly spaced in elevation over LIDAR_ELEVATION_DEG (degrees from the horizon, up positive), one return every
LIDAR_AZIMUTH_STEP_DEG along each, cast from the camera's centre by a scanner standing level on the ground, as a
car's does, whatever the camera's pitch (a real scanner sits a little apart from the camera, so its returns also see
past an object's edges).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from catfree3d.errors import InputError
from catfree3d.lidar import depth_map_from_points

#: Training's degradations are drawn uniformly up to these levels: an edge smear of 2.5 px (Gaussian sigma) and 3%
#: multiplicative per-pixel noise.
MAX_BLUR_PX = 2.5
MAX_NOISE = 0.03
#: The first word of every per-image generator of this module (with the image's index or id), so that a map's
#: degradation is the same in every run and cache.
DEGRADE_SEED = 5309
#: A scanning LiDAR's beams span these elevations (degrees, up positive) and return every LIDAR_AZIMUTH_STEP_DEG
#: degrees along each: a 64-beam driving scanner's field (about -25 to +2 deg) and a common azimuth resolution.
LIDAR_ELEVATION_DEG = (-25.0, 3.0)
LIDAR_AZIMUTH_STEP_DEG = 0.2
#: How far along each beam :func:`lidar_pixels` places its return (m): any distance projects to the same pixel.
_RAY_M = 1000.0


@dataclass(frozen=True)
class MapDegradation:
    """An edge smear of ``blur_px`` (Gaussian sigma, px, >= 0), multiplicative per-pixel noise
    exp(N(0, ``noise``^2)) (``noise`` >= 0, a fraction of the depth), the fraction ``keep`` (0 < keep <= 1) of
    the valid pixels that keep their depth (1: a dense map), and with ``beams`` (1..256; 0: none) only the pixels
    that many LiDAR beams hit (module docstring)."""

    blur_px: float
    noise: float
    keep: float = 1.0
    beams: int = 0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.blur_px) and np.isfinite(self.noise) and self.blur_px >= 0 and self.noise >= 0):
            raise InputError(f"depth-map degradation: blur and noise must be finite and >= 0, got {self.blur_px} "
                             f"and {self.noise}")
        if not (np.isfinite(self.keep) and 0 < self.keep <= 1):
            raise InputError(f"depth-map degradation: the kept fraction must lie in (0, 1], got {self.keep}")
        if not 0 <= self.beams <= 256:
            raise InputError(f"depth-map degradation: LiDAR beams must be 1..256, got {self.beams}")

    @classmethod
    def parse(cls, text: str) -> MapDegradation:
        """From ``"BLUR_PX,NOISE"``, ``"BLUR_PX,NOISE,KEEP"`` or ``"BLUR_PX,NOISE,lidarBEAMS"`` (e.g. ``"1.5,0.02"``,
        ``"0,0.01,0.05"``, ``"0,0,lidar64"``: the option ``--depth-map-degrade``); InputError otherwise."""
        words = text.split(",")
        try:
            if len(words) not in (2, 3):
                raise ValueError
            blur, noise = float(words[0]), float(words[1])
            kept = words[2].strip().lower() if len(words) == 3 else "1"
            if not kept.startswith("lidar"):
                return cls(blur, noise, float(kept))
            beams = int(kept[len("lidar"):])
            if beams < 1:
                raise ValueError
            return cls(blur, noise, beams=beams)
        except ValueError:
            raise InputError(f"--depth-map-degrade: expected BLUR_PX,NOISE[,KEEP or lidarBEAMS] (e.g. 1.5,0.02, "
                             f"0,0.01,0.05 or 0,0,lidar64), got {text!r}") from None

    def describe(self) -> str:
        """The degradation in words, for reports."""
        words = f"edges smeared by a {self.blur_px:g} px Gaussian, {100 * self.noise:g}% per-pixel noise"
        if self.beams:
            low, high = LIDAR_ELEVATION_DEG
            words += (f", only the returns of a {self.beams}-beam LiDAR ({low:g} to {high:g} deg elevation, one every "
                      f"{LIDAR_AZIMUTH_STEP_DEG:g} deg of azimuth)")
        return words if self.keep == 1 else f"{words}, {100 * self.keep:g}% of the pixels kept (sparse, as a LiDAR's)"


def lidar_pixels(size: tuple[int, int], K: np.ndarray, beams: int,
                 down: np.ndarray | tuple[float, float, float] = (0.0, 1.0, 0.0)) -> np.ndarray:
    """Which pixels (H, W) bool of an image of ``size`` (W, H) with intrinsics ``K`` (3, 3) a ``beams``-beam LiDAR
    at the camera's centre hits, standing level: ``down`` (3,) is the ground's down direction in the camera frame
    (x right, y down, z forward; (0, 1, 0) for a level camera). In the level frame (y down, z the camera's forward
    direction made horizontal) a beam of elevation e (evenly over LIDAR_ELEVATION_DEG) at azimuth a (every
    LIDAR_AZIMUTH_STEP_DEG) runs along (cos e sin a, -sin e, cos e cos a); where it points in front of the camera it
    meets the image at its pinhole projection."""
    width, height = size
    y = np.asarray(down, dtype=np.float64) / np.linalg.norm(down)
    z = np.array([0.0, 0.0, 1.0]) - y[2] * y  # the optical axis, made horizontal
    if np.linalg.norm(z) < 1e-6:  # looking straight down (or up): the image's up direction, made horizontal
        z = np.array([0.0, -1.0, 0.0]) + y[1] * y
    z /= np.linalg.norm(z)
    frame = np.stack([np.cross(y, z), y, z], axis=1)  # columns: the level frame's axes in the camera frame
    e = np.radians(np.linspace(*LIDAR_ELEVATION_DEG, beams))[:, None]
    a = np.radians(np.arange(-180.0, 180.0, LIDAR_AZIMUTH_STEP_DEG))[None, :]
    level = np.stack(np.broadcast_arrays(np.cos(e) * np.sin(a), -np.sin(e), np.cos(e) * np.cos(a)), axis=-1)
    returns = (level @ frame.T).reshape(-1, 3) * _RAY_M  # points along the rays, for the projection's z cut
    return np.isfinite(depth_map_from_points(returns, K, (width, height)))


def degrade_depth_map(depth_map: np.ndarray, degradation: MapDegradation, rng: np.random.Generator,
                      K: np.ndarray | None = None,
                      down: np.ndarray | tuple[float, float, float] = (0.0, 1.0, 0.0)) -> np.ndarray:
    """``depth_map`` (H, W) m (NaN = no depth) smeared, noised and thinned by ``degradation`` (module docstring), as
    a new (H, W) float64 map; a pixel keeps no depth where less than half of its smearing window had any. ``K``
    (3, 3): the map's intrinsics, which a degradation with LiDAR ``beams`` needs, and ``down`` (3,) the ground's down
    direction in the camera frame (:func:`lidar_pixels`)."""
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
    if degradation.beams:
        if K is None:
            raise ValueError("a degradation with LiDAR beams needs the map's intrinsics K")
        valid &= lidar_pixels((out.shape[1], out.shape[0]), K, degradation.beams, down)
    return np.where(valid, out, np.nan)


def training_degradation(index: int, prob: float) -> tuple[MapDegradation, np.random.Generator] | None:
    """The degradation of training image ``index``'s map, drawn with probability ``prob`` and levels uniform up to
    MAX_BLUR_PX and MAX_NOISE, with the generator that noises it; None for a map kept exact. The same for a given
    (index, prob) in every run."""
    rng = np.random.default_rng([DEGRADE_SEED, index])
    if rng.random() >= prob:
        return None
    return MapDegradation(float(rng.uniform(0, MAX_BLUR_PX)), float(rng.uniform(0, MAX_NOISE))), rng
