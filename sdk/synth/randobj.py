"""The procedural "random object" family: random assemblies of 2-8 primitives.

A base primitive of random kind and proportions gets further primitives attached to the faces of earlier ones
(on top, below, beside, in front, behind), with random relative sizes and overlaps; the assembly is then optionally
mirrored (across the x-y plane, or across both vertical planes, which makes it symmetric under a 180 degree yaw).
The largest extent is log-uniform in 0.12-2.6 m. Same frame as the named categories.

:func:`flatten` squashes such an assembly into a flat panel (a board, a sign, a framed picture, a screen), the
shape of the many real objects a few centimetres thick that the named training categories lack (``catfree3d synth
--flat-share``).
"""

from __future__ import annotations

import numpy as np

from catfree3d.synth.materials import FAMILIES, color, pattern, shade_of
from catfree3d.synth.shapes import BOX, FRUSTUM, SPHERE, WEDGE, Parts, build_mesh, rot_y

_KINDS = np.array([BOX, BOX, BOX, FRUSTUM, FRUSTUM, SPHERE, WEDGE])
_DIRS = np.array([[0, -1, 0], [0, -1, 0], [1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1], [0, 1, 0]], dtype=float)
_FAMILY_NAMES = tuple(FAMILIES)
#: Smallest part extent relative to the object's size (thinner parts vanish between pixel centres).
MIN_THICKNESS = 0.04
#: A flat panel's thickness (its extent along local x, the axis normal to a wall it hangs on) as a fraction of its
#: largest extent: uniform in this range (1.5-6 cm for a 75 cm panel).
FLAT_THICKNESS = (0.02, 0.08)


def random_object(rng: np.random.Generator) -> tuple[Parts, bool]:
    """A random assembly and whether it is symmetric under a 180 degree turn about the vertical (y) axis."""
    scale = float(np.exp(rng.uniform(np.log(0.12), np.log(2.6))))
    n = int(rng.integers(2, 9))
    one_family = rng.random() < 0.5
    fam = str(rng.choice(_FAMILY_NAMES))
    base_color = color(rng, fam)
    centers: list[np.ndarray] = []
    sizes: list[np.ndarray] = []
    out = Parts()

    def paint() -> tuple[np.ndarray, int]:
        if one_family:
            return shade_of(base_color, rng, 0.25), pattern(fam)
        f = str(rng.choice(_FAMILY_NAMES))
        return color(rng, f), pattern(f)

    size = scale * rng.uniform(0.15, 1.0, 3)
    size /= size.max() / scale
    for i in range(n):
        kind = int(rng.choice(_KINDS))
        if i == 0:
            center = np.zeros(3)
        else:
            j = int(rng.integers(0, i))
            d = _DIRS[rng.integers(0, len(_DIRS))]
            size = sizes[j] * rng.uniform(0.15, 1.1, 3)
            if rng.random() < 0.3:  # legs / posts: thin along the horizontal axes
                size[[0, 2]] *= rng.uniform(0.1, 0.4)
            size = np.maximum(size, MIN_THICKNESS * scale)
            overlap = rng.uniform(0.0, 0.4)
            center = centers[j] + d * (sizes[j] / 2 + size / 2 * (1 - 2 * overlap))
            slide = (1 - np.abs(d)) * rng.uniform(-0.5, 0.5, 3) * np.maximum(sizes[j] - size, 0.0)
            center = center + slide
        c, pat = paint()
        rot = rot_y(float(rng.choice([0.0, np.pi / 4, np.pi / 6]))) if rng.random() < 0.15 else None
        ratio = float(rng.uniform(0.2, 1.5)) if kind == FRUSTUM else 1.0
        out.add(kind, center, size, c, rot=rot, pattern=pat, ratio=ratio)
        centers.append(center)
        sizes.append(size)
    mode = rng.choice(["none", "mirror_z", "mirror_xz"], p=[0.35, 0.35, 0.3])
    if mode != "none":
        flips = [np.array([1.0, 1.0, -1.0])]
        if mode == "mirror_xz":
            flips += [np.array([-1.0, 1.0, 1.0]), np.array([-1.0, 1.0, -1.0])]
        base = Parts()
        base.extend(out)
        for f in flips:
            for k in range(len(base)):
                F = np.diag(f)
                R = F @ base.rot[k] @ F  # the mirrored part's orientation (a proper rotation)
                if base.kind[k] == WEDGE and f[0] < 0:  # the wedge is not symmetric in x: turn it around
                    R = R @ np.diag([-1.0, 1.0, -1.0])
                out.add(base.kind[k], base.center[k] * f, base.size[k], base.color[k], rot=R,
                        pattern=base.pattern[k], ratio=base.ratio[k])
    _rescale(out, scale)
    return out, bool(mode == "mirror_xz")


def flatten(parts: Parts, rng: np.random.Generator) -> None:
    """Squash an assembly of :func:`random_object` into a flat panel, in place: its parts lose their turns about
    the vertical, and its extent along local x becomes :data:`FLAT_THICKNESS` of its largest extent (an assembly
    already that thin is left as it is). Mirror symmetries survive the squash."""
    parts.rot = [np.eye(3) for _ in parts.rot]
    vertices = build_mesh(parts).tris.reshape(-1, 3)  # a frustum's wide end reaches past its part's box
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    extent = hi - lo
    k = min(1.0, rng.uniform(*FLAT_THICKNESS) * float(extent[1:].max()) / float(extent[0]))
    mid = (lo[0] + hi[0]) / 2
    for centre, size in zip(parts.center, parts.size):
        centre[0] = mid + (centre[0] - mid) * k
        size[0] *= k


def flatten_some(parts: Parts, rng: np.random.Generator, share: float) -> bool:
    """With probability ``share`` :func:`flatten` the assembly ``parts``; whether it did. A share of 0 draws
    nothing, so the generator's stream (and every file of a set made without flat panels) stays as it was."""
    if share > 0 and rng.random() < share:
        flatten(parts, rng)
        return True
    return False


def _rescale(parts: Parts, target: float) -> None:
    """Scale an assembly about the origin so that the largest extent of its parts' boxes is ``target`` m."""
    c, s = np.asarray(parts.center), np.asarray(parts.size)
    half = np.einsum("nij,nj->ni", np.abs(np.asarray(parts.rot)), s / 2.0)
    extent = float(((c + half).max(axis=0) - (c - half).min(axis=0)).max())
    k = target / extent
    parts.center = [x * k for x in parts.center]
    parts.size = [x * k for x in parts.size]
