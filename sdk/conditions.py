"""Photos the way bad weather and night give them, made from the synthetic engine's daylight renders.

Driving fleets record at night and in haze, fog and rain as well as in daylight (nuScenes, for one, holds night
and rain scenes), and a deployed detector sees those frames. The frozen backbone's features of
such a frame differ from a sunny one's, so a model trained on daylight only places their boxes worse. Two
conditions, each worked in linear light (sRGB decoded with gamma 2.2, re-encoded after):

- ``night``: the scene times ``gain`` (street lighting instead of the sun, 1.5-4.5 stops darker), its sky a
  further times ``sky`` where the depth map says there is no surface, a colour cast of sodium and LED
  street lights, then the camera's sensor at low light: shot noise (variance ``shot`` x signal) and read noise
  (``read``), amplified by the camera's auto gain ``boost`` that brings the frame back towards a visible level;
- ``haze``: fog or haze by Koschmieder's law over the depth map, I = J t + A (1 - t) with transmission
  t = exp(-3 d / ``visibility``) (d metres along the depth map; the sky, without depth, is all airlight) and an
  airlight A of grey level ``airlight``.

They imitate, they do not model a camera: no light sources, glare, rain streaks or wet-road reflections. Training
draws them into its cached image copies (the training option ``adverse_prob``, :func:`draw_condition`), and
``catfree3d eval --image-condition`` measures a bundle on them at one fixed, middling severity
(:data:`EVAL_CONDITIONS`), so that a number measures the severity it names, not a random draw.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from catfree3d.errors import InputError

#: The first word of every per-image generator of this module (with the image's index or id), so that an image's
#: condition is the same in every run and cache.
CONDITION_SEED = 7151
_GAMMA = 2.2


@dataclass(frozen=True)
class Condition:
    """One drawn condition. ``name`` "night": ``gain`` (0, 1] scene brightness, ``sky`` (0, 1] the sky's extra
    darkening, ``cast`` (3,) RGB gains, ``shot`` / ``read`` noise (linear-light variance per unit signal / std),
    ``boost`` >= 1 the camera's gain after the noise. ``name`` "haze": ``visibility`` m (transmission 5% at that
    depth), ``airlight`` the fog's linear grey level in (0, 1]."""

    name: str
    gain: float = 1.0
    sky: float = 1.0
    cast: tuple[float, ...] = (1.0, 1.0, 1.0)
    shot: float = 0.0
    read: float = 0.0
    boost: float = 1.0
    visibility: float = float("inf")
    airlight: float = 0.8

    def record(self) -> dict:
        """The fields the condition uses, JSON-ready (a report's ``meta``; :meth:`from_record` rebuilds it)."""
        used = ("gain", "sky", "cast", "shot", "read", "boost") if self.name == "night" else ("visibility", "airlight")
        return {"name": self.name, **{k: list(v) if isinstance(v, tuple) else v
                                      for k, v in asdict(self).items() if k in used}}

    @classmethod
    def from_record(cls, record: dict) -> Condition:
        """The condition of a :meth:`record` (JSON lists back to tuples)."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in record.items()})

    def describe(self) -> str:
        """One phrase for reports, e.g. "at night: the scene x0.1 in linear light, ..."."""
        if self.name == "night":
            return (f"at night: the scene x{self.gain:g} in linear light, its sky x{self.sky:g} more, low-light "
                    f"sensor noise, the camera's gain x{self.boost:g}")
        return f"in haze: {self.visibility:g} m visibility over the image's depth map, airlight {self.airlight:g}"

    @property
    def needs_depth(self) -> bool:
        """Whether the condition reads the image's depth map (haze does; night's sky darkening uses it if given)."""
        return self.name == "haze"


#: The fixed severities ``catfree3d eval --image-condition`` measures: a lit street at night (the scene 10 times
#: darker, the camera's gain bringing back 4 of that, visible sensor noise) and a haze of 150 m visibility.
EVAL_CONDITIONS = {
    "night": Condition("night", gain=0.1, sky=0.3, cast=(1.0, 0.9, 0.75), shot=0.002, read=0.002, boost=4.0),
    "haze": Condition("haze", visibility=150.0, airlight=0.8),
}
#: What ``--image-condition`` and the training draws know.
CONDITION_NAMES = tuple(EVAL_CONDITIONS)


def parse_condition(name: str) -> Condition:
    """The fixed eval severity of a condition name (:data:`EVAL_CONDITIONS`); InputError naming the known ones."""
    if name not in EVAL_CONDITIONS:
        raise InputError(f"--image-condition must be one of {', '.join(CONDITION_NAMES)}, got {name!r}")
    return EVAL_CONDITIONS[name]


def draw_condition(rng: np.random.Generator, has_depth: bool) -> Condition:
    """A random condition for a training copy: night or haze, half each (night only where the image has no depth
    map). Night: gain log-uniform in [0.045, 0.35] (1.5-4.5 stops), sky x U(0.1, 0.6), cast gains about (1, 0.9,
    0.75) (warm) or (0.85, 0.95, 1.05) (cool LED), shot U(0.0005, 0.004), read U(0.0005, 0.004), boost U(1, 0.5 /
    gain) at least 1. Haze: visibility log-uniform in [40, 600] m, airlight U(0.55, 0.95)."""
    if not has_depth or rng.random() < 0.5:
        gain = float(np.exp(rng.uniform(np.log(0.045), np.log(0.35))))
        warm = np.array([1.0, 0.9, 0.75]) if rng.random() < 0.6 else np.array([0.85, 0.95, 1.05])
        cast = warm * rng.uniform(0.93, 1.07, size=3)
        return Condition("night", gain=gain, sky=float(rng.uniform(0.1, 0.6)), cast=tuple(float(c) for c in cast),
                         shot=float(rng.uniform(0.0005, 0.004)), read=float(rng.uniform(0.0005, 0.004)),
                         boost=float(max(1.0, rng.uniform(1.0, 0.5 / gain))))
    return Condition("haze", visibility=float(np.exp(rng.uniform(np.log(40.0), np.log(600.0)))),
                     airlight=float(rng.uniform(0.55, 0.95)))


def apply_condition(rgb: np.ndarray, condition: Condition, rng: np.random.Generator,
                    depth_m: np.ndarray | None = None) -> np.ndarray:
    """``rgb`` (H, W, 3) uint8 RGB seen in ``condition``: a new (H, W, 3) uint8 array. ``depth_m`` (H, W) metres
    along the camera z with NaN or <= 0 for no surface (the sky): required for haze, optional for night (its sky
    darkening); ``rng`` draws the sensor noise."""
    if depth_m is None and condition.needs_depth:
        raise InputError(f"image condition {condition.name!r} needs the image's depth map")
    if depth_m is not None and depth_m.shape != rgb.shape[:2]:
        raise InputError(f"depth map shape {depth_m.shape} differs from the image's {rgb.shape[:2]}")
    lin = (rgb.astype(np.float32) / 255.0) ** _GAMMA
    sky = None if depth_m is None else ~(np.isfinite(depth_m) & (depth_m > 0))
    if condition.name == "night":
        lin = lin * (condition.gain * np.asarray(condition.cast, dtype=np.float32))
        if sky is not None:
            lin[sky] *= condition.sky
        std = np.sqrt(lin * condition.shot + condition.read ** 2)
        lin = (lin + std * rng.standard_normal(lin.shape, dtype=np.float32)) * condition.boost
    elif condition.name == "haze":
        d = np.where(sky, np.inf, depth_m).astype(np.float32)
        t = np.exp(-3.0 * d / condition.visibility)[..., None]
        lin = lin * t + condition.airlight * (1.0 - t)
    else:
        raise InputError(f"unknown image condition {condition.name!r} (known: {', '.join(CONDITION_NAMES)})")
    return (np.clip(lin, 0.0, 1.0) ** (1.0 / _GAMMA) * 255.0 + 0.5).astype(np.uint8)
