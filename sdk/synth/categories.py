"""Named object categories built from primitive parts, and the seen / novel split.

Each builder takes a numpy Generator and returns the object's :class:`Parts` in a frame with the floor at y = 0
and up = -y (camera convention: +y down), the object's front facing +x (length l on x, width w on z). The
scene recentres every object on the tight box of its mesh, so builders need not be centred.

``seen`` categories (and the procedural random objects) are used by the train / val splits; ``novel`` ones only
by test: thin or flat objects (mirror, picture frame, door) and shapes unlike any seen category (toilet, bathtub,
traffic cone, globe).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from catfree3d.synth.materials import color, pattern, shade_of
from catfree3d.synth.shapes import BOX, FRUSTUM, SPHERE, STRIPES, Parts, rot_x, rot_z

Builder = Callable[[np.random.Generator], Parts]

#: Placement kinds: on the floor, on a supporter's top (else the floor), hung on a wall, standing against a wall.
FLOOR, ON_TOP, WALL, AGAINST_WALL = "floor", "on_top", "wall", "against_wall"


@dataclass(frozen=True)
class Category:
    """A named category: split group, 180-degree-yaw symmetry, placement kind, supporter flag and builder."""

    name: str
    group: str
    symmetric: bool
    placement: str
    supports: bool
    build: Builder


def _box(p: Parts, cx: float, cz: float, l: float, w: float, hb: float, ht: float, c: np.ndarray,
         pat: int = 0, rot: np.ndarray | None = None) -> None:
    """A box spanning heights hb..ht above the floor, centred at (cx, cz), l along x, w along z."""
    p.add(BOX, [cx, -(hb + ht) / 2.0, cz], [l, ht - hb, w], c, rot=rot, pattern=pat)


def _cyl(p: Parts, cx: float, cz: float, r: float, hb: float, ht: float, c: np.ndarray,
         ratio: float = 1.0, pat: int = 0) -> None:
    """A vertical cylinder / frustum of bottom radius r spanning heights hb..ht (top radius r * ratio)."""
    p.add(FRUSTUM, [cx, -(hb + ht) / 2.0, cz], [2 * r, ht - hb, 2 * r], c, pattern=pat, ratio=ratio)


def _legs(p: Parts, rng: np.random.Generator, l: float, w: float, h: float, t: float, c: np.ndarray,
          round_legs: bool, inset: float = 0.0) -> None:
    for sx in (-1, 1):
        for sz in (-1, 1):
            x, z = sx * (l / 2 - t / 2 - inset), sz * (w / 2 - t / 2 - inset)
            if round_legs:
                _cyl(p, x, z, t / 2, 0.0, h, c)
            else:
                _box(p, x, z, t, t, 0.0, h, c)


def cabinet(rng: np.random.Generator) -> Parts:
    p = Parts()
    fam = rng.choice(["wood", "white", "plastic"])
    body = color(rng, fam)
    l, w, h = rng.uniform(0.35, 0.6), rng.uniform(0.5, 1.3), rng.uniform(0.7, 2.0)
    plinth = rng.uniform(0.03, 0.1)
    _box(p, 0, 0, l, w, plinth, h, body, pattern(fam))
    _box(p, 0, 0, l * 0.95, w * 0.95, 0, plinth, color(rng, "dark"))
    n = 2 if w > 0.7 else 1
    door = shade_of(body, rng)
    for i in range(n):
        zc = -w / 2 + (i + 0.5) * w / n
        _box(p, l / 2 + 0.01, zc, 0.02, w / n - 0.02, plinth + 0.02, h - 0.02, door, pattern(fam))
        hz = zc + (w / n / 2 - 0.06) * (1 if i == 0 and n == 2 else -1)
        _box(p, l / 2 + 0.03, hz, 0.02, 0.02, h * 0.45, h * 0.45 + 0.12, color(rng, "metal"))
    return p


def table(rng: np.random.Generator) -> Parts:
    p = Parts()
    fam = rng.choice(["wood", "white", "metal"])
    top = color(rng, fam)
    l, w, h = rng.uniform(0.7, 2.2), rng.uniform(0.5, 1.1), rng.uniform(0.45, 0.8)
    t = rng.uniform(0.025, 0.06)
    _box(p, 0, 0, l, w, h - t, h, top, pattern(fam))
    _legs(p, rng, l, w, h - t, rng.uniform(0.03, 0.07), shade_of(top, rng, 0.3), bool(rng.random() < 0.4), 0.03)
    return p


def chair(rng: np.random.Generator) -> Parts:
    p = Parts()
    fam = rng.choice(["wood", "plastic", "metal"])
    frame = color(rng, fam)
    seat_c = color(rng, "fabric") if rng.random() < 0.5 else shade_of(frame, rng)
    s, hs = rng.uniform(0.38, 0.52), rng.uniform(0.4, 0.5)
    hb = hs + rng.uniform(0.35, 0.55)
    t = rng.uniform(0.025, 0.045)
    _box(p, 0, 0, s, s, hs - 0.05, hs, seat_c)
    _legs(p, rng, s, s, hs - 0.05, t, frame, bool(rng.random() < 0.5))
    # backrest at the rear (-x): two posts and a panel
    for sz in (-1, 1):
        _box(p, -s / 2 + t / 2, sz * (s / 2 - t / 2), t, t, hs, hb, frame)
    _box(p, -s / 2 + t / 2, 0, t * 0.8, s - 2 * t, hs + (hb - hs) * 0.4, hb, shade_of(seat_c, rng))
    if rng.random() < 0.3:  # armrests
        for sz in (-1, 1):
            _box(p, 0, sz * (s / 2 - t / 2), s, t * 1.5, hs + 0.2, hs + 0.23, frame)
            _box(p, s / 2 - t / 2, sz * (s / 2 - t / 2), t, t, hs, hs + 0.2, frame)
    return p


def bed(rng: np.random.Generator) -> Parts:
    p = Parts()
    frame = color(rng, "wood")
    l, w = rng.uniform(1.9, 2.2), rng.uniform(0.9, 1.9)
    hf, hm = rng.uniform(0.2, 0.35), rng.uniform(0.15, 0.25)
    _box(p, 0, 0, l, w, 0.05, hf, frame, pattern("wood"))
    _legs(p, rng, l, w, 0.05, 0.06, shade_of(frame, rng), False)
    sheet = color(rng, "fabric")
    _box(p, 0.02, 0, l - 0.08, w - 0.06, hf, hf + hm, sheet)
    _box(p, -l / 2 + 0.03, 0, 0.06, w, 0.05, hf + hm + rng.uniform(0.4, 0.8), frame, pattern("wood"))
    pil = color(rng, "white")
    n = 2 if w > 1.2 else 1
    for i in range(n):
        zc = -w / 2 + (i + 0.5) * w / n
        _box(p, -l / 2 + 0.3, zc, 0.35, w / n - 0.15, hf + hm, hf + hm + 0.12, pil)
    _box(p, 0.35, 0, l * 0.55, w - 0.02, hf + hm, hf + hm + 0.04, shade_of(sheet, rng, 0.3))  # blanket
    if rng.random() < 0.5:
        _box(p, l / 2 - 0.03, 0, 0.05, w, 0.05, hf + hm + 0.15, frame, pattern("wood"))
    return p


def sofa(rng: np.random.Generator) -> Parts:
    p = Parts()
    fab = color(rng, "fabric")
    l, w = rng.uniform(0.75, 1.0), rng.uniform(1.2, 2.8)
    hs, hb, arm = rng.uniform(0.38, 0.48), rng.uniform(0.7, 0.95), rng.uniform(0.12, 0.25)
    _box(p, 0, 0, l, w, 0.08, hs - 0.12, fab)
    n = int(np.clip(round(w / 0.7), 1, 4))
    inner = w - 2 * arm
    for i in range(n):  # seat cushions
        zc = -inner / 2 + (i + 0.5) * inner / n
        _box(p, 0.05, zc, l - 0.25, inner / n - 0.02, hs - 0.12, hs, shade_of(fab, rng, 0.08))
    _box(p, -l / 2 + 0.12, 0, 0.24, w, hs - 0.12, hb, shade_of(fab, rng, 0.1))
    for sz in (-1, 1):
        _box(p, 0, sz * (w / 2 - arm / 2), l, arm, 0.08, hs + rng.uniform(0.1, 0.2), shade_of(fab, rng, 0.1))
    _legs(p, rng, l, w, 0.08, 0.05, color(rng, "dark"), False)
    return p


def bookshelf(rng: np.random.Generator) -> Parts:
    p = Parts()
    fam = rng.choice(["wood", "white"])
    c = color(rng, fam)
    l, w, h = rng.uniform(0.25, 0.4), rng.uniform(0.6, 1.6), rng.uniform(0.8, 2.2)
    t = 0.025
    for sz in (-1, 1):
        _box(p, 0, sz * (w / 2 - t / 2), l, t, 0, h, c, pattern(fam))
    _box(p, -l / 2 + 0.005, 0, 0.01, w, 0, h, shade_of(c, rng, 0.3))
    n = max(2, int(h / 0.35))
    for i in range(n + 1):
        y = i * (h - t) / n
        _box(p, 0, 0, l, w - 2 * t, y, y + t, c, pattern(fam))
    for i in range(n):  # books on shelves
        y0 = i * (h - t) / n + t
        gap = (h - t) / n - t
        z = -w / 2 + t + 0.01
        while z < w / 2 - t - 0.05 and rng.random() < 0.93:
            bw = rng.uniform(0.02, 0.06)
            bh = gap * rng.uniform(0.55, 0.9)
            _box(p, -0.01, z + bw / 2, l * rng.uniform(0.6, 0.9), bw, y0, y0 + bh, color(rng, "plastic") * 0.8)
            z += bw + 0.003
    return p


def desk(rng: np.random.Generator) -> Parts:
    p = Parts()
    fam = rng.choice(["wood", "white"])
    c = color(rng, fam)
    l, w, h = rng.uniform(0.55, 0.8), rng.uniform(1.0, 1.8), rng.uniform(0.7, 0.78)
    _box(p, 0, 0, l, w, h - 0.03, h, c, pattern(fam))
    side = rng.choice([-1, 1])
    cw = rng.uniform(0.35, 0.45)
    zc = side * (w / 2 - cw / 2)
    _box(p, 0, zc, l - 0.02, cw, 0, h - 0.03, shade_of(c, rng), pattern(fam))
    n = int(rng.integers(2, 4))
    for i in range(n):
        y0 = 0.05 + i * (h - 0.1) / n
        _box(p, l / 2, zc, 0.02, cw - 0.03, y0 + 0.01, y0 + (h - 0.1) / n - 0.01, shade_of(c, rng, 0.1))
        _box(p, l / 2 + 0.02, zc, 0.02, 0.1, y0 + (h - 0.1) / n - 0.06, y0 + (h - 0.1) / n - 0.04,
             color(rng, "metal"))
    _box(p, 0, -side * (w / 2 - 0.015), l - 0.02, 0.03, 0, h - 0.03, shade_of(c, rng))  # other side panel
    _box(p, -l / 2 + 0.03, 0, 0.02, w - 0.1, h * 0.4, h - 0.03, shade_of(c, rng, 0.25))  # modesty panel
    return p


def monitor(rng: np.random.Generator) -> Parts:
    p = Parts()
    case = color(rng, rng.choice(["dark", "metal", "white"]))
    w, hs = rng.uniform(0.35, 0.8), rng.uniform(0.22, 0.48)
    t = rng.uniform(0.015, 0.04)
    lift = rng.uniform(0.06, 0.15)
    _box(p, 0, 0, t, w, lift, lift + hs, case)
    _box(p, t / 2 + 0.002, 0, 0.004, w - 0.03, lift + 0.015, lift + hs - 0.03, color(rng, "dark") * 0.5)
    _box(p, -t / 2 - 0.015, 0, 0.03, 0.05, 0.01, lift + hs * 0.6, case)  # neck behind
    _box(p, -0.03, 0, rng.uniform(0.15, 0.22), rng.uniform(0.18, 0.3), 0, 0.012, case)
    return p


def lamp(rng: np.random.Generator) -> Parts:
    p = Parts()
    h = rng.uniform(0.35, 0.7) if rng.random() < 0.6 else rng.uniform(1.2, 1.8)
    base = color(rng, rng.choice(["metal", "dark", "plastic"]))
    rb = rng.uniform(0.06, 0.15) * (1.5 if h > 1 else 1)
    _cyl(p, 0, 0, rb, 0, 0.03, base)
    _cyl(p, 0, 0, 0.012, 0.03, h * 0.75, base)
    rs = rng.uniform(0.1, 0.25)
    _cyl(p, 0, 0, rs, h * 0.7, h, color(rng, rng.choice(["white", "fabric"])), ratio=rng.uniform(0.5, 0.8))
    return p


def bottle(rng: np.random.Generator) -> Parts:
    p = Parts()
    c = color(rng, rng.choice(["glass", "plastic", "green"]))
    r, h = rng.uniform(0.03, 0.055), rng.uniform(0.15, 0.32)
    _cyl(p, 0, 0, r, 0, h * 0.65, c)
    _cyl(p, 0, 0, r, h * 0.65, h * 0.8, c, ratio=0.35)
    _cyl(p, 0, 0, r * 0.35, h * 0.8, h * 0.95, c)
    _cyl(p, 0, 0, r * 0.4, h * 0.95, h, color(rng, "plastic"))
    if rng.random() < 0.6:
        _cyl(p, 0, 0, r * 1.02, h * 0.25, h * 0.5, color(rng, "white"))  # label
    return p


def box(rng: np.random.Generator) -> Parts:
    p = Parts()
    c = color(rng, rng.choice(["wood", "plastic", "white"])) if rng.random() < 0.3 else np.array(
        [0.62, 0.47, 0.3]) * rng.uniform(0.8, 1.15)
    l, w, h = rng.uniform(0.15, 0.8), rng.uniform(0.15, 0.7), rng.uniform(0.1, 0.6)
    _box(p, 0, 0, l, w, 0, h, c)
    _box(p, 0, 0, l + 0.004, 0.05, h - 0.002, h + 0.002, shade_of(c, rng, 0.35))  # tape along x
    return p


def bin_(rng: np.random.Generator) -> Parts:
    p = Parts()
    c = color(rng, rng.choice(["plastic", "metal", "dark"]))
    r, h = rng.uniform(0.1, 0.22), rng.uniform(0.25, 0.6)
    ratio = rng.uniform(1.05, 1.3)
    _cyl(p, 0, 0, r, 0, h, c, ratio=ratio)
    _cyl(p, 0, 0, r * ratio + 0.01, h - 0.03, h, shade_of(c, rng, 0.3))
    return p


def oven(rng: np.random.Generator) -> Parts:
    p = Parts()
    body = color(rng, rng.choice(["white", "metal", "dark"]))
    l, w, h = rng.uniform(0.55, 0.65), rng.uniform(0.5, 0.9), rng.uniform(0.82, 0.95)
    _box(p, 0, 0, l, w, 0, h, body)
    _box(p, l / 2 + 0.01, 0, 0.02, w - 0.06, 0.1, h * 0.7, shade_of(body, rng))
    _box(p, l / 2 + 0.022, 0, 0.004, w * 0.6, 0.2, h * 0.6, color(rng, "dark"))  # window
    _box(p, l / 2 + 0.04, 0, 0.025, w * 0.7, h * 0.7 - 0.06, h * 0.7 - 0.04, color(rng, "metal"))  # handle
    _box(p, l / 2 - 0.04, 0, 0.08, w, h * 0.78, h, shade_of(body, rng, 0.2))  # control panel
    for i in range(4):
        _box(p, l / 2 + 0.01, -w * 0.35 + i * w * 0.233, 0.03, 0.035, h * 0.86, h * 0.91, color(rng, "dark"))
    for sx in (-1, 1):
        for sz in (-1, 1):
            _cyl(p, sx * l * 0.2, sz * w * 0.22, rng.uniform(0.06, 0.1), h, h + 0.01, color(rng, "dark"))
    return p


def nightstand(rng: np.random.Generator) -> Parts:
    p = Parts()
    c = color(rng, rng.choice(["wood", "white"]))
    l, w, h = rng.uniform(0.35, 0.5), rng.uniform(0.38, 0.6), rng.uniform(0.45, 0.65)
    legs = rng.uniform(0.05, 0.12)
    _box(p, 0, 0, l, w, legs, h, c, pattern("wood"))
    _legs(p, rng, l, w, legs, 0.035, shade_of(c, rng), False)
    n = int(rng.integers(1, 3))
    for i in range(n):
        y0 = legs + 0.02 + i * (h - legs - 0.04) / n
        y1 = y0 + (h - legs - 0.04) / n - 0.02
        _box(p, l / 2 + 0.01, 0, 0.02, w - 0.04, y0, y1, shade_of(c, rng, 0.1), pattern("wood"))
        _box(p, l / 2 + 0.03, 0, 0.02, 0.03, (y0 + y1) / 2 - 0.01, (y0 + y1) / 2 + 0.01, color(rng, "metal"))
    return p


def stool(rng: np.random.Generator) -> Parts:
    p = Parts()
    c = color(rng, rng.choice(["wood", "metal", "plastic"]))
    r, h = rng.uniform(0.14, 0.22), rng.uniform(0.42, 0.78)
    _cyl(p, 0, 0, r, h - 0.04, h, color(rng, rng.choice(["wood", "fabric", "plastic"])))
    n = 4
    for i in range(n):
        a = 2 * np.pi * i / n + np.pi / 4
        _cyl(p, 0.75 * r * np.cos(a), 0.75 * r * np.sin(a), 0.015, 0, h - 0.04, c)
    _cyl(p, 0, 0, 0.78 * r, h * 0.3, h * 0.3 + 0.02, c)  # foot ring (a thin disc)
    return p


def refrigerator(rng: np.random.Generator) -> Parts:
    p = Parts()
    body = color(rng, rng.choice(["white", "metal"]))
    l, w, h = rng.uniform(0.6, 0.75), rng.uniform(0.55, 0.9), rng.uniform(1.4, 2.0)
    _box(p, 0, 0, l, w, 0.02, h, body)
    split = h * rng.uniform(0.6, 0.72)
    for y0, y1 in ((0.05, split - 0.01), (split + 0.01, h - 0.02)):
        _box(p, l / 2 + 0.015, 0, 0.03, w - 0.01, y0, y1, shade_of(body, rng, 0.06))
    hz = (w / 2 - 0.06) * rng.choice([-1, 1])
    _box(p, l / 2 + 0.05, hz, 0.03, 0.03, split - 0.45, split - 0.08, color(rng, "metal"))
    _box(p, l / 2 + 0.05, hz, 0.03, 0.03, split + 0.08, split + 0.3, color(rng, "metal"))
    return p


def laptop(rng: np.random.Generator) -> Parts:
    p = Parts()
    case = color(rng, rng.choice(["metal", "dark"]))
    l, w = rng.uniform(0.21, 0.27), rng.uniform(0.3, 0.38)
    t = 0.018
    _box(p, 0, 0, l, w, 0, t, case)
    _box(p, 0.04, 0, l * 0.45, w * 0.85, t, t + 0.002, color(rng, "dark"))  # keyboard
    tilt = rng.uniform(0.15, 0.4)  # screen leans back (towards -x) by this angle
    hs = l * 0.95
    R = rot_z(tilt)
    cx, cy = -l / 2 - np.sin(tilt) * hs / 2 + 0.005, -t - np.cos(tilt) * hs / 2
    p.add(BOX, [cx, cy, 0], [0.008, hs, w], case, rot=R)
    off = R @ np.array([0.006, 0, 0])
    p.add(BOX, [cx + off[0], cy + off[1], 0], [0.004, hs * 0.88, w * 0.9], color(rng, "glass") * 0.6, rot=R)
    return p


def mug(rng: np.random.Generator) -> Parts:
    p = Parts()
    c = color(rng, rng.choice(["plastic", "white"]))
    r, h = rng.uniform(0.035, 0.05), rng.uniform(0.08, 0.12)
    _cyl(p, 0, 0, r, 0, h, c)
    _cyl(p, 0, 0, r * 0.85, h, h + 0.001, color(rng, "dark"))
    _box(p, 0, r + 0.015, 0.012, 0.03, h * 0.2, h * 0.8, c)  # handle on +z
    _box(p, 0, r + 0.005, 0.012, 0.02, h * 0.7, h * 0.8, c)
    _box(p, 0, r + 0.005, 0.012, 0.02, h * 0.2, h * 0.3, c)
    return p


def plant_pot(rng: np.random.Generator) -> Parts:
    p = Parts()
    r, h = rng.uniform(0.07, 0.25), rng.uniform(0.1, 0.4)
    pot = color(rng, rng.choice(["plastic", "white", "wood"]))
    _cyl(p, 0, 0, r, 0, h, pot, ratio=rng.uniform(1.1, 1.35))
    _cyl(p, 0, 0, r * 1.1, h - 0.005, h, color(rng, "dark") * 0.8 + np.array([0.1, 0.05, 0.0]))
    leaf = color(rng, "green")
    fh = rng.uniform(0.6, 2.5) * h
    for _ in range(int(rng.integers(3, 7))):
        s = rng.uniform(0.5, 1.0) * r * 1.4
        p.add(SPHERE, [rng.uniform(-0.4, 0.4) * r, -h - rng.uniform(0.2, 0.8) * fh, rng.uniform(-0.4, 0.4) * r],
              [s, s * rng.uniform(0.8, 1.4), s], shade_of(leaf, rng, 0.25))
    return p


def mirror(rng: np.random.Generator) -> Parts:
    p = Parts()
    frame = color(rng, rng.choice(["wood", "metal", "white", "dark"]))
    t, w, h = rng.uniform(0.02, 0.04), rng.uniform(0.35, 1.0), rng.uniform(0.5, 1.8)
    f = rng.uniform(0.02, 0.06)
    _box(p, 0, 0, t, w, 0, h, frame)
    _box(p, t / 2 + 0.002, 0, 0.004, w - 2 * f, f, h - f, color(rng, "glass"), STRIPES)
    return p


def picture_frame(rng: np.random.Generator) -> Parts:
    p = Parts()
    frame = color(rng, rng.choice(["wood", "metal", "dark", "white"]))
    t, w, h = rng.uniform(0.015, 0.05), rng.uniform(0.25, 1.2), rng.uniform(0.2, 0.9)
    f = rng.uniform(0.02, 0.07)
    _box(p, 0, 0, t, w, 0, h, frame)
    _box(p, t / 2 + 0.002, 0, 0.004, w - 2 * f, f, h - f, color(rng, "plastic"), int(rng.integers(0, 5)))
    return p


def door(rng: np.random.Generator) -> Parts:
    p = Parts()
    c = color(rng, rng.choice(["wood", "white", "fabric"]))
    t, w, h = rng.uniform(0.035, 0.06), rng.uniform(0.7, 1.0), rng.uniform(1.95, 2.2)
    _box(p, 0, 0, t, w, 0, h, c, pattern("wood"))
    for y0, y1 in ((0.15, h * 0.45), (h * 0.52, h - 0.15)):
        for sx in (-1, 1):
            _box(p, sx * (t / 2 + 0.004), 0, 0.008, w - 0.2, y0, y1, shade_of(c, rng, 0.12))
    hz = (w / 2 - 0.08) * rng.choice([-1, 1])
    for sx in (-1, 1):
        _box(p, sx * (t / 2 + 0.03), hz, 0.02, 0.12, 0.98, 1.01, color(rng, "metal"))
    return p


def toilet(rng: np.random.Generator) -> Parts:
    p = Parts()
    c = color(rng, "white")
    r = rng.uniform(0.17, 0.21)
    hs = rng.uniform(0.38, 0.44)
    _cyl(p, 0.08, 0, r * 0.65, 0, hs - 0.05, c, ratio=1.45)
    _cyl(p, 0.08, 0, r, hs - 0.05, hs, shade_of(c, rng, 0.05))
    _box(p, -0.15, 0, 0.2, 0.4, 0, hs, c)
    ht = hs + rng.uniform(0.3, 0.42)
    _box(p, -0.25, 0, 0.18, rng.uniform(0.38, 0.5), hs, ht, c)  # tank at the back
    _cyl(p, -0.22, 0.08, 0.02, ht, ht + 0.012, color(rng, "metal"))  # flush button
    return p


def bathtub(rng: np.random.Generator) -> Parts:
    p = Parts()
    c = color(rng, "white")
    l, w, h = rng.uniform(1.4, 1.8), rng.uniform(0.65, 0.85), rng.uniform(0.45, 0.6)
    t = 0.07
    _box(p, 0, 0, l, w, 0, 0.08, c)
    for sz in (-1, 1):
        _box(p, 0, sz * (w / 2 - t / 2), l, t, 0.08, h, c)
    for sx in (-1, 1):
        _box(p, sx * (l / 2 - t / 2), 0, t, w - 2 * t, 0.08, h, c)
    _box(p, 0, 0, l - 2 * t, w - 2 * t, 0.08, 0.1, shade_of(c, rng, 0.2) * np.array([0.85, 0.92, 1.0]))
    _cyl(p, -l / 2 + 0.04, 0, 0.02, h, h + 0.2, color(rng, "metal"))
    p.add(FRUSTUM, [-l / 2 + 0.1, -h - 0.2, 0], [0.16, 0.03, 0.04], color(rng, "metal"), rot=rot_z(np.pi / 2))
    return p


def traffic_cone(rng: np.random.Generator) -> Parts:
    p = Parts()
    orange = color(rng, "plastic") * 0.3 + np.array([0.65, 0.25, 0.0])
    s, h = rng.uniform(0.25, 0.4), rng.uniform(0.3, 0.75)
    _box(p, 0, 0, s, s, 0, 0.03, color(rng, "dark"))
    r = s * 0.38
    _cyl(p, 0, 0, r, 0.03, h, orange, ratio=0.15)
    band = 0.03 + (h - 0.03) * np.array([0.45, 0.6])
    k = lambda y: 1 - 0.85 * (y - 0.03) / (h - 0.03)  # noqa: E731 - radius factor at height y
    _cyl(p, 0, 0, r * k(band[0]) + 0.003, band[0], band[1], color(rng, "white"), ratio=k(band[1]) / k(band[0]))
    return p


def globe(rng: np.random.Generator) -> Parts:
    p = Parts()
    stand = color(rng, rng.choice(["wood", "metal", "dark"]))
    r = rng.uniform(0.1, 0.22)
    hp = rng.uniform(0.08, 0.25)
    _cyl(p, 0, 0, r * 0.7, 0, 0.03, stand)
    _cyl(p, 0, 0, 0.012, 0.03, hp + r, stand)
    tilt = rot_x(np.deg2rad(23.0))
    p.add(SPHERE, [0, -(hp + r), 0], [2 * r, 2 * r, 2 * r], color(rng, "glass") * 0.7, rot=tilt, pattern=STRIPES)
    _box(p, 0, 0, 0.02, 0.02, hp + 2 * r - 0.01, hp + 2 * r + 0.03, stand)
    return p


CATEGORIES: tuple[Category, ...] = (
    Category("cabinet", "seen", False, FLOOR, True, cabinet),
    Category("table", "seen", True, FLOOR, True, table),
    Category("chair", "seen", False, FLOOR, False, chair),
    Category("bed", "seen", False, FLOOR, False, bed),
    Category("sofa", "seen", False, FLOOR, False, sofa),
    Category("bookshelf", "seen", False, FLOOR, False, bookshelf),
    Category("desk", "seen", False, FLOOR, True, desk),
    Category("monitor", "seen", False, ON_TOP, False, monitor),
    Category("lamp", "seen", True, ON_TOP, False, lamp),
    Category("bottle", "seen", True, ON_TOP, False, bottle),
    Category("box", "seen", True, ON_TOP, False, box),
    Category("bin", "seen", True, FLOOR, False, bin_),
    Category("oven", "seen", False, FLOOR, False, oven),
    Category("nightstand", "seen", False, FLOOR, True, nightstand),
    Category("stool", "seen", True, FLOOR, True, stool),
    Category("refrigerator", "seen", False, FLOOR, False, refrigerator),
    Category("laptop", "seen", False, ON_TOP, False, laptop),
    Category("mug", "seen", False, ON_TOP, False, mug),
    Category("plant_pot", "seen", True, ON_TOP, False, plant_pot),
    Category("mirror", "novel", False, WALL, False, mirror),
    Category("picture_frame", "novel", False, WALL, False, picture_frame),
    Category("door", "novel", False, AGAINST_WALL, False, door),
    Category("toilet", "novel", False, AGAINST_WALL, False, toilet),
    Category("bathtub", "novel", False, FLOOR, False, bathtub),
    Category("traffic_cone", "novel", True, FLOOR, False, traffic_cone),
    Category("globe", "novel", True, ON_TOP, False, globe),
)

#: The procedural family (see :mod:`catfree3d.synth.randobj`); it belongs to the training (seen) group.
RANDOM_OBJECT = "random_object"
#: Category names in id order (ids are stable across splits): the named categories, then the random family.
CATEGORY_NAMES: tuple[str, ...] = tuple(c.name for c in CATEGORIES) + (RANDOM_OBJECT,)
BY_NAME: dict[str, Category] = {c.name: c for c in CATEGORIES}


def group_of(name: str) -> str:
    """The split group (``"seen"`` / ``"novel"``) of a category name."""
    return "seen" if name == RANDOM_OBJECT else BY_NAME[name].group
