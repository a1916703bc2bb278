"""Named outdoor (street) categories built from primitive parts, their seen / novel split and where they stand.

Same frame as :mod:`catfree3d.synth.categories`: ground at y = 0, up = -y, the object's front facing +x (length l
on x, width w on z); the scene recentres every object on the tight box of its mesh. Sizes [w, h, l] follow real
street objects (a car 1.6-2.0 x 1.38-1.85 x 3.5-5.0 m, from hatchbacks to SUVs; a bus 2.9 x 3.4 x 11-12 m, a pedestrian 0.5-0.7 x 1.5-1.9 x
0.35-1.1 m, ...; docs/DATA.md has the table).

Category ids: the indoor categories and the random-object family keep their ids
(:data:`catfree3d.synth.categories.CATEGORY_NAMES`); the outdoor ones follow (:data:`ALL_NAMES`).
"""

from __future__ import annotations

import numpy as np

from catfree3d.synth.categories import (
    BY_NAME,
    CATEGORY_NAMES,
    RANDOM_OBJECT,
    Category,
    _box,
    _cyl,
    traffic_cone,
)
from catfree3d.synth.materials import color, shade_of
from catfree3d.synth.shapes import (
    BOX,
    FRUSTUM,
    SPHERE,
    STRIPES,
    WEDGE,
    Parts,
    rot_x,
    rot_y,
)

#: Outdoor placement kinds: a driving lane (along the road), the parking strip by the kerb (along the road), the
#: kerb line (just off the road edge), the pavement, and the road edge / works zone (road or kerb line).
LANE, PARKING, KERB, PAVEMENT, ROADSIDE = "lane", "parking", "kerb", "pavement", "roadside"

_PAINT = (  # car paint: (RGB, weight)
    ((0.92, 0.92, 0.92), 3), ((0.08, 0.08, 0.09), 3), ((0.55, 0.56, 0.58), 3), ((0.75, 0.76, 0.78), 2),
    ((0.6, 0.08, 0.07), 1.5), ((0.1, 0.2, 0.5), 1.5), ((0.15, 0.3, 0.18), 0.5), ((0.8, 0.6, 0.15), 0.4),
    ((0.35, 0.22, 0.12), 0.5),
)
_PAINT_W = np.array([w for _, w in _PAINT]) / sum(w for _, w in _PAINT)


def paint(rng: np.random.Generator) -> np.ndarray:
    """A vehicle paint colour (3,): mostly white, black, greys and silver, some red / blue / other."""
    c = np.array(_PAINT[int(rng.choice(len(_PAINT), p=_PAINT_W))][0])
    return np.clip(c * rng.uniform(0.85, 1.12) + rng.normal(0.0, 0.03, 3), 0.0, 1.0)


def _rod(p: Parts, a: object, b: object, thick: float, c: np.ndarray, depth: float | None = None) -> None:
    """A box of cross-section ``thick`` x ``depth`` (x-z; depth defaults to thick) from point a to point b (m)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    d = b - a
    n = float(np.linalg.norm(d))
    d = d / n
    y = np.array([0.0, 1.0, 0.0])
    v = np.cross(y, d)
    s, cth = float(np.linalg.norm(v)), float(y @ d)
    if s < 1e-9:
        R = np.eye(3) if cth > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        k = v / s
        Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R = np.eye(3) + s * Kx + (1 - cth) * Kx @ Kx  # Rodrigues: R @ y = d
    p.add(BOX, (a + b) / 2.0, [thick, n, thick if depth is None else depth], c, rot=R)


def _wheel(p: Parts, x: float, z: float, r: float, width: float, rim: bool = True) -> None:
    """A wheel (axis along z) of radius r touching the ground, centred at (x, z)."""
    p.add(FRUSTUM, [x, -r, z], [2 * r, width, 2 * r], np.array([0.05, 0.05, 0.05]), rot=rot_x(np.pi / 2))
    if rim:
        side = 1.0 if z >= 0 else -1.0
        p.add(FRUSTUM, [x, -r, z + side * width * 0.3], [1.1 * r, width * 0.45, 1.1 * r],
              np.array([0.55, 0.55, 0.57]), rot=rot_x(np.pi / 2))


def _lights(p: Parts, rng: np.random.Generator, l: float, w: float, y0: float, y1: float) -> None:
    """Head lights at the front (+x) and red tail lights at the back (-x), between heights y0..y1."""
    head = np.array([0.95, 0.95, 0.85]) * rng.uniform(0.8, 1.0)
    tail = np.array([0.75, 0.05, 0.05]) * rng.uniform(0.8, 1.1)
    for sz in (-1, 1):
        _box(p, l / 2 - 0.015, sz * (w / 2 - 0.22), 0.03, 0.3, y0, y1, head)
        _box(p, -l / 2 + 0.015, sz * (w / 2 - 0.15), 0.03, 0.22, y0, y1, tail)


#: Car body types of a real fleet: (share, w, h, l ranges in m, top of the lower body in m, wheel radius in m).
#: Hatchbacks and small cars (KITTI's cars average 3.9 m long, 1.5 m tall), saloons and estates, and SUVs /
#: crossovers (nuScenes' cars average 4.6 m long and 1.7 m tall).
CAR_BODIES = (
    (0.35, (1.6, 1.8), (1.4, 1.55), (3.5, 4.2), (0.72, 0.82), (0.28, 0.32)),
    (0.35, (1.7, 1.9), (1.38, 1.52), (4.3, 5.0), (0.72, 0.85), (0.3, 0.34)),
    (0.3, (1.8, 2.0), (1.6, 1.85), (4.2, 4.9), (0.88, 1.02), (0.33, 0.38)),
)


def car(rng: np.random.Generator) -> Parts:
    p = Parts()
    share, *ranges = zip(*CAR_BODIES)
    kind = int(rng.choice(len(share), p=np.array(share)))
    (w, h, l, hb, r) = (rng.uniform(*rs[kind]) for rs in ranges)  # hb: top of the lower body
    body = paint(rng)
    glass = color(rng, "glass") * rng.uniform(0.2, 0.45)
    _box(p, 0, 0, l - 0.04, w, 0.2, hb, body)
    _box(p, 0, 0, l, w - 0.1, 0.22, 0.45, shade_of(body, rng, 0.3) * 0.6)  # bumpers
    lc = l * rng.uniform(0.42, 0.52)  # cabin length at the roof
    xc = -l * rng.uniform(0.02, 0.1)
    wc = w * rng.uniform(0.82, 0.88)
    ws, rs = rng.uniform(0.5, 0.8), rng.uniform(0.25, 0.6)  # windscreen / rear window run (m)
    _box(p, xc, 0, lc, wc, hb, h - 0.04, glass)
    _box(p, xc, 0, lc * 0.96, wc * 0.98, h - 0.05, h, body)  # roof
    p.add(WEDGE, [xc + lc / 2 + ws / 2, -(hb + h - 0.04) / 2, 0], [ws, h - 0.04 - hb, wc], glass)
    p.add(WEDGE, [xc - lc / 2 - rs / 2, -(hb + h - 0.04) / 2, 0], [rs, h - 0.04 - hb, wc], glass, rot=rot_y(np.pi))
    for x in (l / 2 - rng.uniform(0.75, 0.95), -l / 2 + rng.uniform(0.7, 0.9)):
        for sz in (-1, 1):
            _wheel(p, x, sz * (w / 2 - 0.13), r, 0.22)
    _lights(p, rng, l, w, hb - 0.18, hb - 0.06)
    return p


def van(rng: np.random.Generator) -> Parts:
    p = Parts()
    w, h, l = 2.0 * rng.uniform(0.96, 1.04), 2.1 * rng.uniform(0.96, 1.04), 5.0 * rng.uniform(0.96, 1.04)
    body = paint(rng) if rng.random() < 0.6 else color(rng, "white")
    glass = color(rng, "glass") * rng.uniform(0.2, 0.4)
    hood, hh = rng.uniform(0.6, 0.9), rng.uniform(0.95, 1.1)
    _box(p, -hood / 2, 0, l - hood - 0.04, w, 0.25, h, body)
    _box(p, l / 2 - hood / 2 - 0.02, 0, hood, w * 0.97, 0.25, hh, body)
    p.add(WEDGE, [l / 2 - hood - 0.3, -(hh + h - 0.1) / 2, 0], [0.6, h - 0.1 - hh, w * 0.9], glass)
    for sz in (-1, 1):  # side windows of the cab
        _box(p, l / 2 - hood - 0.6, sz * (w / 2 - 0.009), 0.8, 0.02, hh + 0.1, h - 0.15, glass)
    _box(p, 0, 0, l, w - 0.06, 0.25, 0.5, color(rng, "dark"))
    r = rng.uniform(0.32, 0.36)
    for x in (l / 2 - 0.85, -l / 2 + 0.9):
        for sz in (-1, 1):
            _wheel(p, x, sz * (w / 2 - 0.15), r, 0.24)
    _lights(p, rng, l, w, hh - 0.3, hh - 0.12)
    return p


def truck(rng: np.random.Generator) -> Parts:
    p = Parts()
    w, h, l = 2.5 * rng.uniform(0.97, 1.03), 3.0 * rng.uniform(0.95, 1.05), rng.uniform(7.0, 10.0)
    cab = paint(rng) if rng.random() < 0.5 else color(rng, "plastic")
    glass = color(rng, "glass") * 0.35
    lc = rng.uniform(1.9, 2.3)
    cargo = color(rng, str(rng.choice(["white", "metal", "plastic"])))
    _box(p, l / 2 - lc / 2, 0, lc, w * 0.96, 0.45, h * rng.uniform(0.85, 0.95), cab)
    _box(p, l / 2 + 0.005, 0, 0.02, w * 0.85, 1.6, h * 0.8, glass)  # windscreen
    _box(p, -lc / 2, 0, l - lc - 0.15, w, 0.9, h, cargo, int(rng.choice([0, STRIPES])))
    _box(p, 0, 0, l - 0.2, w * 0.8, 0.45, 0.9, color(rng, "dark"))  # chassis
    r = rng.uniform(0.46, 0.52)
    xs = [l / 2 - 1.2, -l / 2 + 1.5, -l / 2 + 2.6] if l > 8 else [l / 2 - 1.2, -l / 2 + 1.4]
    for x in xs:
        for sz in (-1, 1):
            _wheel(p, x, sz * (w / 2 - 0.2), r, 0.35)
    _lights(p, rng, l, w, 0.6, 0.8)
    return p


def bus(rng: np.random.Generator) -> Parts:
    p = Parts()
    w, h, l = 2.9 * rng.uniform(0.97, 1.0), 3.4 * rng.uniform(0.95, 1.0), rng.uniform(11.0, 12.0)
    body = color(rng, str(rng.choice(["plastic", "white", "plastic"])))
    glass = color(rng, "glass") * rng.uniform(0.25, 0.4)
    _box(p, 0, 0, l, w * 0.98, 0.35, h, body)
    _box(p, 0, 0, l * 0.92, w, 1.25, h * 0.8, glass)  # side window band
    _box(p, l / 2 + 0.005, 0, 0.02, w * 0.9, 0.9, h * 0.85, glass)  # windscreen
    _box(p, l / 2 - 1.5, w / 2 * 0.98 + 0.005, 1.1, 0.02, 0.35, h * 0.8, glass * 0.8)  # door (+z = kerb side)
    _box(p, 0, 0, l * 0.999, w * 0.99, 0.35, 0.9, shade_of(body, rng, 0.25))
    r = 0.5
    for x in (l / 2 - 2.5, -l / 2 + 2.8):
        for sz in (-1, 1):
            _wheel(p, x, sz * (w / 2 - 0.25), r, 0.35)
    _lights(p, rng, l, w, 0.5, 0.75)
    return p


def _skin(rng: np.random.Generator) -> np.ndarray:
    return np.array([0.85, 0.65, 0.5]) * rng.uniform(0.35, 1.05)


def _person(p: Parts, rng: np.random.Generator, height: float, stride: float, origin: np.ndarray,
            seated: bool = False, hands: np.ndarray | None = None, feet: np.ndarray | None = None) -> None:
    """A person: legs, torso, arms, neck, head (+ hair) standing at ``origin`` (feet at y = origin[1]) and facing
    +x, legs spread by ``stride`` rad each. ``seated`` riders bend at the hip; ``hands`` / ``feet`` (2, 3) put the
    hands / feet at those points (handlebar, pedals)."""
    shirt = color(rng, str(rng.choice(["fabric", "plastic", "dark", "white"])))
    pants = color(rng, str(rng.choice(["dark", "fabric", "glass"]))) * 0.7
    skin = _skin(rng)
    leg, torso, head = 0.5 * height, 0.33 * height, 0.13 * height
    hip = origin + np.array([0.0, -leg * np.cos(stride), 0.0])
    hw = rng.uniform(0.1, 0.13)  # half the hip width
    lt = rng.uniform(0.11, 0.15)
    for k, sz in enumerate((-1.0, 1.0)):
        h_pt = hip + [0.0, 0.0, sz * hw * 0.6]
        if feet is not None:
            foot = feet[k]
        else:
            sgn = 1.0 if k == 0 else -1.0
            foot = h_pt + [sgn * leg * np.sin(stride), leg * np.cos(stride), 0.0]
        _rod(p, h_pt, foot, lt, pants)
        _rod(p, foot + [0.0, -0.04, 0.0], foot + [0.12, -0.04, 0.0], 0.08, color(rng, "dark"), 0.1)  # shoe
    lean = np.array([np.sin(0.35), -np.cos(0.35), 0.0]) if seated else np.array([0.0, -1.0, 0.0])
    neck = hip + lean * torso
    sw = rng.uniform(0.17, 0.22)  # half the shoulder width
    tw = rng.uniform(0.18, 0.26)  # torso depth
    _rod(p, hip, neck, tw, shirt, 2 * sw)
    top = neck + lean * (head * 0.25)
    p.add(SPHERE, top + lean * head * 0.5, [head * 0.8, head, head * 0.75], skin)
    p.add(SPHERE, top + lean * head * 0.62 - [0.02, 0.0, 0.0], [head * 0.82, head * 0.7, head * 0.78],
          color(rng, "dark") * rng.uniform(0.5, 2.0))  # hair
    arm = 0.38 * height
    at = rng.uniform(0.075, 0.095)
    for k, sz in enumerate((-1.0, 1.0)):
        sh = neck + [0.0, 0.04, sz * (sw + at / 2)]
        if hands is not None:
            hand = hands[k]
        else:
            swing = -stride if k == 0 else stride
            hand = sh + [arm * np.sin(swing) * 0.8, arm * np.cos(swing), sz * 0.03]
        _rod(p, sh, hand, at, shirt if rng.random() < 0.6 else skin)


def pedestrian(rng: np.random.Generator) -> Parts:
    p = Parts()
    height = rng.uniform(1.5, 1.9)
    # Each foot 0.1-0.5 leg lengths ahead / behind the hip: standing still to a long walking stride (legs up to 30
    # degrees off vertical), so l runs ~0.35-1.05 m; pedestrians in driving datasets average ~0.75-0.85 m.
    stride = float(np.arcsin(rng.uniform(0.1, 0.5)))
    _person(p, rng, height, stride, np.zeros(3))
    if rng.random() < 0.2:  # a bag at the side
        _box(p, 0.0, 0.3, 0.3, 0.12, 0.55 * height, 0.8 * height, color(rng, "dark"))
    return p


def _bike_frame(p: Parts, rng: np.random.Generator, r: float, base: float, c: np.ndarray) -> dict:
    """Two wheels of radius r, ``base`` m apart (rear at x = -base / 2), frame, fork, seat and handlebar;
    returns the saddle, handlebar grips and pedals (points, m)."""
    for x in (-base / 2, base / 2):
        p.add(FRUSTUM, [x, -r, 0.0], [2 * r, 0.05, 2 * r], np.array([0.06, 0.06, 0.06]), rot=rot_x(np.pi / 2))
        p.add(FRUSTUM, [x, -r, 0.0], [0.25 * r, 0.1, 0.25 * r], np.array([0.6, 0.6, 0.6]), rot=rot_x(np.pi / 2))
    rear, front = np.array([-base / 2, -r, 0.0]), np.array([base / 2, -r, 0.0])
    crank = np.array([-0.02, -r * 0.9, 0.0])
    seat = np.array([-base * 0.18, -r - 0.55, 0.0])
    head = np.array([base * 0.32, -r - 0.5, 0.0])
    t = 0.04
    for a, b in ((rear, crank), (rear, seat), (crank, seat), (crank, head), (seat, head), (head, front)):
        _rod(p, a, b, t, c)
    _rod(p, seat, seat + [0.0, -0.08, 0.0], 0.03, c)
    _box(p, seat[0], 0.0, 0.25, 0.14, -seat[1] + 0.08, -seat[1] + 0.12, color(rng, "dark"))
    bar = head + [-0.06, -0.12, 0.0]
    _rod(p, head, bar, 0.035, c)
    p.add(BOX, bar, [0.04, 0.04, 0.6], color(rng, "dark"))  # handlebar (sets w = 0.6 m)
    grips = np.array([bar + [0.0, 0.0, -0.26], bar + [0.0, 0.0, 0.26]])
    pedals = np.array([crank + [0.14, 0.06, -0.15], crank + [-0.14, -0.06, 0.15]])
    return {"seat": seat + [0.0, -0.12, 0.0], "grips": grips, "pedals": pedals}


def cyclist(rng: np.random.Generator) -> Parts:
    p = Parts()
    r = rng.uniform(0.33, 0.35)
    base = rng.uniform(1.04, 1.1)  # wheel base: l = base + 2 r = 1.7-1.8 m
    pts = _bike_frame(p, rng, r, base, color(rng, str(rng.choice(["plastic", "metal", "dark"]))))
    height = rng.uniform(1.5, 1.75)
    leg = 0.5 * height
    hip = pts["seat"]
    origin = hip + np.array([0.0, leg, 0.0])  # feet level if standing straight under the saddle
    _person(p, rng, height, 0.0, origin, seated=True, hands=pts["grips"], feet=pts["pedals"])
    return p


def bicycle(rng: np.random.Generator) -> Parts:
    """A parked bicycle without a rider (nuScenes' bicycle class holds many): l = 1.6-1.8 m, h ~ 1 m, w = 0.6 m."""
    p = Parts()
    r = rng.uniform(0.3, 0.35)
    _bike_frame(p, rng, r, rng.uniform(1.0, 1.1), color(rng, str(rng.choice(["plastic", "metal", "dark"]))))
    return p


def barrier(rng: np.random.Generator) -> Parts:
    p = Parts()
    # Segment length 1.5-3 m: jersey barriers and plank barriers of driving data (nuScenes' average ~2.5 m).
    w, h, l = rng.uniform(1.5, 3.0), 1.0 * rng.uniform(0.92, 1.05), 0.5 * rng.uniform(0.9, 1.1)
    if rng.random() < 0.5:  # concrete jersey barrier
        c = color(rng, "white") * rng.uniform(0.6, 0.85)
        _box(p, 0, 0, l, w, 0, 0.25 * h, c)
        _box(p, 0, 0, l * 0.6, w, 0.25 * h, 0.6 * h, shade_of(c, rng, 0.05))
        _box(p, 0, 0, l * 0.35, w, 0.6 * h, h, shade_of(c, rng, 0.05))
    else:  # plank barrier on two feet, red / white stripes
        stripe = np.array([0.8, 0.1, 0.08]) if rng.random() < 0.7 else np.array([0.9, 0.55, 0.05])
        for sz in (-1, 1):
            _box(p, 0, sz * (w / 2 - 0.1), l, 0.12, 0, 0.08, color(rng, "dark"))
            _box(p, 0, sz * (w / 2 - 0.1), 0.06, 0.06, 0.08, h, color(rng, "white"))
        for y0 in (0.45 * h, 0.78 * h):
            p.add(BOX, [0, -(y0 + 0.11 * h), 0], [0.04, 0.22 * h, w], stripe, pattern=STRIPES)
    return p


def pole(rng: np.random.Generator) -> Parts:
    p = Parts()
    c = color(rng, str(rng.choice(["metal", "dark", "white"])))
    if rng.random() < 0.5:  # bollard
        h, r = rng.uniform(1.0, 1.3), rng.uniform(0.1, 0.2)
        _cyl(p, 0, 0, r, 0, h, c)
        _cyl(p, 0, 0, r * 1.02, h * 0.7, h * 0.8, np.array([0.9, 0.9, 0.9]) if rng.random() < 0.5 else
             np.array([0.85, 0.6, 0.1]))
        _cyl(p, 0, 0, r, h, h + 0.04, shade_of(c, rng), ratio=0.6)
    else:  # post / sign pole
        h, r = rng.uniform(2.0, 4.0), rng.uniform(0.05, 0.09)
        base = rng.uniform(0.2, 0.4) / 2
        _box(p, 0, 0, 2 * base, 2 * base, 0, 0.05, color(rng, "dark"))
        _cyl(p, 0, 0, r, 0.05, h, c)
        _cyl(p, 0, 0, r * 1.4, h - 0.06, h, shade_of(c, rng))
    return p


def bench(rng: np.random.Generator) -> Parts:
    p = Parts()
    w, l, hs = rng.uniform(1.5, 2.0), rng.uniform(0.5, 0.7), rng.uniform(0.42, 0.48)
    wood = color(rng, "wood")
    frame = color(rng, str(rng.choice(["dark", "metal"])))
    for i in range(4):  # seat slats
        x = -l / 2 + 0.06 + i * (l - 0.2) / 3
        _box(p, x, 0, 0.09, w, hs - 0.04, hs, wood, 3)
    hb = hs + rng.uniform(0.35, 0.45)
    for y0 in (hs + 0.12, hs + 0.25):  # backrest slats at the rear (-x)
        _box(p, -l / 2 + 0.03, 0, 0.04, w, y0, min(y0 + 0.1, hb), wood, 3)
    for sz in (-1, 1):
        z = sz * (w / 2 - 0.15)
        _box(p, l / 2 - 0.1, z, 0.06, 0.06, 0, hs, frame)
        _box(p, -l / 2 + 0.03, z, 0.06, 0.06, 0, hb, frame)
        _box(p, 0, z, l - 0.05, 0.06, hs - 0.1, hs - 0.04, frame)
    return p


def street_bin(rng: np.random.Generator) -> Parts:
    p = Parts()
    c = color(rng, str(rng.choice(["green", "dark", "metal", "plastic"])))
    h = rng.uniform(0.8, 1.1)
    if rng.random() < 0.5:
        r = rng.uniform(0.22, 0.32)
        _cyl(p, 0, 0, r, 0, h * 0.92, c)
        _cyl(p, 0, 0, r * 1.05, h * 0.92, h, shade_of(c, rng, 0.3), ratio=0.85)
    else:  # wheelie bin: box with a lid and two wheels at the back
        l, w = rng.uniform(0.55, 0.75), rng.uniform(0.5, 0.6)
        _box(p, 0, 0, l, w, 0.05, h - 0.05, c)
        _box(p, 0.02, 0, l + 0.04, w + 0.02, h - 0.05, h, shade_of(c, rng, 0.2))
        for sz in (-1, 1):
            p.add(FRUSTUM, [-l / 2 + 0.08, -0.1, sz * (w / 2 - 0.06)], [0.2, 0.06, 0.2], color(rng, "dark"),
                  rot=rot_x(np.pi / 2))
    return p


def motorcycle(rng: np.random.Generator) -> Parts:
    p = Parts()
    r = rng.uniform(0.3, 0.33)
    base = rng.uniform(1.35, 1.5)
    c = paint(rng) if rng.random() < 0.5 else color(rng, "plastic")
    for x in (-base / 2, base / 2):
        p.add(FRUSTUM, [x, -r, 0.0], [2 * r, 0.14, 2 * r], np.array([0.05, 0.05, 0.05]), rot=rot_x(np.pi / 2))
        p.add(FRUSTUM, [x, -r, 0.0], [r, 0.16, r], np.array([0.5, 0.5, 0.52]), rot=rot_x(np.pi / 2))
    _box(p, -0.05, 0, 0.6, 0.3, r * 0.8, r + 0.35, color(rng, "metal") * 0.6)  # engine
    _box(p, 0.15, 0, 0.5, 0.32, r + 0.35, r + 0.6, c)  # tank
    _box(p, -0.35, 0, 0.6, 0.28, r + 0.4, r + 0.52, color(rng, "dark"))  # seat
    _box(p, -base / 2 + 0.05, 0, 0.5, 0.22, r + 0.3, r + 0.45, c)  # rear fender
    _rod(p, [base / 2, -r, 0.0], [base / 2 - 0.25, -r - 0.75, 0.0], 0.06, color(rng, "metal"))  # fork
    p.add(BOX, [base / 2 - 0.28, -r - 0.8, 0.0], [0.05, 0.05, rng.uniform(0.7, 0.85)], color(rng, "dark"))
    _box(p, base / 2 - 0.18, 0, 0.12, 0.2, r + 0.55, r + 0.7, np.array([0.9, 0.9, 0.8]))  # head light
    return p


def fire_hydrant(rng: np.random.Generator) -> Parts:
    p = Parts()
    c = np.array([0.75, 0.08, 0.06]) if rng.random() < 0.6 else np.array([0.85, 0.7, 0.1])
    c = c * rng.uniform(0.8, 1.1)
    h, r = rng.uniform(0.6, 0.9), rng.uniform(0.1, 0.14)
    _cyl(p, 0, 0, r * 1.5, 0, 0.06, shade_of(c, rng, 0.2))
    _cyl(p, 0, 0, r, 0.06, h * 0.8, c)
    _cyl(p, 0, 0, r * 1.25, h * 0.72, h * 0.8, shade_of(c, rng, 0.2))
    p.add(SPHERE, [0, -h * 0.8, 0], [2 * r, 0.35 * h, 2 * r], c)
    _cyl(p, 0, 0, r * 0.3, h * 0.95, h, shade_of(c, rng, 0.3))
    for sz in (-1, 1):  # side nozzles and a front pumper
        p.add(FRUSTUM, [0, -h * 0.55, sz * r * 1.2], [0.09, 0.12, 0.09], shade_of(c, rng, 0.2),
              rot=rot_x(np.pi / 2))
    p.add(FRUSTUM, [r * 1.25, -h * 0.5, 0], [0.13, 0.14, 0.13], shade_of(c, rng, 0.2),
          rot=np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    return p


def trailer(rng: np.random.Generator) -> Parts:
    p = Parts()
    l, w = rng.uniform(2.5, 5.0), rng.uniform(1.5, 2.3)
    c = color(rng, str(rng.choice(["metal", "white", "plastic", "dark"])))
    r = rng.uniform(0.28, 0.35)
    bed = r + rng.uniform(0.15, 0.3)
    _box(p, 0, 0, l, w, bed - 0.1, bed, color(rng, "dark"))
    if rng.random() < 0.5:  # closed box trailer
        _box(p, 0, 0, l, w, bed, bed + rng.uniform(1.0, 2.0), c, int(rng.choice([0, STRIPES])))
    else:  # open trailer: low side walls
        hw = rng.uniform(0.3, 0.5)
        for sz in (-1, 1):
            _box(p, 0, sz * (w / 2 - 0.02), l, 0.04, bed, bed + hw, c)
        for sx in (-1, 1):
            _box(p, sx * (l / 2 - 0.02), 0, 0.04, w - 0.08, bed, bed + hw, c)
    for sz in (-1, 1):
        _wheel(p, -l * 0.05, sz * (w / 2 - 0.12), r, 0.2)
    hitch = rng.uniform(0.9, 1.4)  # A-frame drawbar at the front
    for sz in (-1, 1):
        _rod(p, [l / 2, -bed + 0.05, sz * w * 0.3], [l / 2 + hitch, -bed + 0.12, 0.0], 0.06, color(rng, "metal"))
    _box(p, l / 2 + hitch, 0, 0.12, 0.1, bed - 0.2, bed - 0.05, color(rng, "dark"))
    return p


def street_lamp(rng: np.random.Generator) -> Parts:
    p = Parts()
    h = rng.uniform(5.0, 9.0)
    c = color(rng, str(rng.choice(["metal", "dark", "green"])))
    r = rng.uniform(0.07, 0.12)
    _cyl(p, 0, 0, r * 2.0, 0, 0.4, shade_of(c, rng), ratio=0.6)
    _cyl(p, 0, 0, r, 0.4, h, c, ratio=0.7)
    arm = rng.uniform(1.0, 2.5)
    _rod(p, [0.0, -h + 0.1, 0.0], [arm, -h - 0.15, 0.0], 0.07, c)
    _box(p, arm, 0, 0.6, 0.25, h + 0.05, h + 0.22, shade_of(c, rng, 0.2))
    _box(p, arm, 0, 0.5, 0.2, h + 0.02, h + 0.05, np.array([0.95, 0.93, 0.8]))
    return p


def mailbox(rng: np.random.Generator) -> Parts:
    p = Parts()
    if rng.random() < 0.5:  # box on a post
        post = color(rng, str(rng.choice(["wood", "dark", "white"])))
        hp = rng.uniform(0.9, 1.05)
        _box(p, 0, 0, 0.1, 0.1, 0, hp, post)
        c = color(rng, str(rng.choice(["metal", "dark", "plastic"])))
        l, w = rng.uniform(0.45, 0.55), rng.uniform(0.18, 0.25)
        _box(p, 0, 0, l, w, hp, hp + 0.18, c)
        p.add(FRUSTUM, [0, -hp - 0.18, 0], [l, 0.1, w], c, rot=np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0],
                                                                          [0.0, 0.0, 1.0]]))
        _box(p, -0.1, w / 2 + 0.01, 0.04, 0.02, hp + 0.15, hp + 0.3, np.array([0.8, 0.1, 0.05]))  # flag
    else:  # collection box on legs, rounded top
        c = np.array([0.1, 0.2, 0.55]) if rng.random() < 0.5 else np.array([0.8, 0.7, 0.1])
        c = c * rng.uniform(0.8, 1.1)
        l, w, h = rng.uniform(0.45, 0.55), rng.uniform(0.45, 0.55), rng.uniform(1.1, 1.3)
        for sx in (-1, 1):
            for sz in (-1, 1):
                _box(p, sx * (l / 2 - 0.04), sz * (w / 2 - 0.04), 0.05, 0.05, 0, 0.12, color(rng, "dark"))
        _box(p, 0, 0, l, w, 0.12, h - w / 2, c)
        p.add(FRUSTUM, [0, -(h - w / 2), 0], [w, l, w], c, rot=np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0],
                                                                          [0.0, 0.0, 1.0]]) @ rot_x(np.pi / 2))
        _box(p, l / 2 + 0.005, 0, 0.01, w * 0.5, h * 0.7, h * 0.75, color(rng, "dark"))  # slot
    return p


OUTDOOR_CATEGORIES: tuple[Category, ...] = (
    Category("car", "seen", False, LANE, False, car),
    Category("van", "seen", False, LANE, False, van),
    Category("truck", "seen", False, LANE, False, truck),
    Category("bus", "seen", False, LANE, False, bus),
    Category("pedestrian", "seen", False, PAVEMENT, False, pedestrian),
    Category("cyclist", "seen", False, LANE, False, cyclist),
    Category("barrier", "seen", True, ROADSIDE, False, barrier),
    Category("pole", "seen", True, KERB, False, pole),
    Category("bench", "seen", False, PAVEMENT, False, bench),
    Category("street_bin", "seen", True, KERB, False, street_bin),
    Category("motorcycle", "seen", False, PARKING, False, motorcycle),
    Category("fire_hydrant", "novel", False, KERB, False, fire_hydrant),
    Category("trailer", "seen", False, PARKING, False, trailer),
    Category("street_lamp", "novel", False, KERB, False, street_lamp),
    Category("mailbox", "novel", False, KERB, False, mailbox),
    Category("bicycle", "seen", False, KERB, False, bicycle),
)
#: Indoor categories that also appear in street scenes, with their outdoor placement.
SHARED = {"traffic_cone": Category("traffic_cone", "novel", True, ROADSIDE, False, traffic_cone)}
#: Outdoor category names (drawn by street scenes): the street categories and the shared indoor ones.
OUTDOOR_NAMES: tuple[str, ...] = tuple(c.name for c in OUTDOOR_CATEGORIES) + tuple(SHARED)
#: Every category name in id order: the indoor ids (:data:`CATEGORY_NAMES`, random objects included), then the
#: street categories.
ALL_NAMES: tuple[str, ...] = CATEGORY_NAMES + tuple(c.name for c in OUTDOOR_CATEGORIES)
#: Street-scene categories by name (shared indoor ones with their outdoor placement).
OUTDOOR_BY_NAME: dict[str, Category] = {**{c.name: c for c in OUTDOOR_CATEGORIES}, **SHARED}


def group_of_any(name: str) -> str:
    """The split group (``"seen"`` / ``"novel"``) of any category name (indoor, outdoor or random objects)."""
    if name == RANDOM_OBJECT:
        return "seen"
    return (BY_NAME.get(name) or OUTDOOR_BY_NAME[name]).group
