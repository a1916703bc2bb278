"""The street of a street scene (:mod:`catfree3d.synth.outdoor`): its layout (:class:`Street`: lanes, parking,
kerbs, pavements, an optional crossing street), the camera above it, the road mesh with its markings, the building
and tree backdrop, the sky, and the footprints (X-Z) of everything standing on the road surfaces for collision
tests. World frame as :mod:`catfree3d.synth.outdoor` documents (metres, Y down, road surface at Y = 0, road along
+Z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from catfree3d.synth.materials import color, shade_of
from catfree3d.synth.world import Camera
from catfree3d.synth.shapes import BOX, FRUSTUM, SPHERE, STRIPES, TILES, WINDOWS, Parts, rot_x, rot_y, rot_z

#: Image aspect ratios (width / height) of street images and their shares: 16:9, 4:3, KITTI (1242 x 375), 3:2.
ASPECTS = ((16 / 9, 0.32), (4 / 3, 0.28), (1242 / 375, 0.3), (3 / 2, 0.1))
#: Horizontal field of view range (degrees).
FOV_DEG = (40.0, 100.0)
#: Share of high views (rooftop 4-15 m, drone 15-40 m, pitched down 15-60 degrees).
HIGH_SHARE = 0.15
#: Share of streets with a crossing street ahead (15-70 m from the camera), with traffic along it.
CROSS_SHARE = 0.35
_FAR = 3000.0  # half-size of the ground plane (m)


@dataclass
class Street:
    """Cross-section of the road (m): lanes, parking strips, kerb, pavements, building setbacks."""

    lanes: int
    lane_w: float
    parking: tuple[bool, bool]  # (left X < 0, right X > 0)
    kerb_h: float
    kerb_w: float
    pave_w: float
    setback: tuple[float, float]
    cross: tuple[float, float] | None = None  # a cross street: (Z of its centre line, its width)

    @property
    def half(self) -> float:
        """Half-width of the carriageway (lanes + parking) to the kerb face."""
        return self.lanes * self.lane_w / 2.0 + 2.2 * max(self.parking)

    def lane_centres(self) -> np.ndarray:
        """X of each lane's centre."""
        return (np.arange(self.lanes) + 0.5 - self.lanes / 2.0) * self.lane_w

    def pave(self, side: int) -> tuple[float, float]:
        """|X| range of the pavement on one side (-1 left, +1 right)."""
        x0 = self.half + self.kerb_w
        return x0, x0 + self.pave_w

    def gap(self) -> tuple[float, float] | None:
        """Z range the cross street and its pavements take out of the main road's kerbs, pavements and buildings."""
        if self.cross is None:
            return None
        zc, w = self.cross
        return zc - w / 2 - self.kerb_w - self.pave_w, zc + w / 2 + self.kerb_w + self.pave_w

    def spans(self, z0: float, z1: float, margin: float = 0.0) -> list[tuple[float, float]]:
        """[z0, z1] without the cross street (grown by ``margin``): the stretches of the main road's sides."""
        g = self.gap()
        if g is None:
            return [(z0, z1)]
        return [(a, b) for a, b in ((z0, g[0] - margin), (g[1] + margin, z1)) if b > a]


def footprint(x: float, z: float, length: float, width: float, yaw: float) -> np.ndarray:
    """Footprint (4, 2) X-Z corners of a box of ``length`` along its front, ``width`` across, turned by ``yaw``."""
    f = np.array([np.cos(yaw), -np.sin(yaw)])  # the front direction in (X, Z)
    s = np.array([np.sin(yaw), np.cos(yaw)])  # local +z in (X, Z)
    hl, hw = length / 2, width / 2
    return np.array([x, z]) + np.array([f * hl + s * hw, f * hl - s * hw, -f * hl - s * hw, -f * hl + s * hw])


class Footprints:
    """Footprints (4, 2) X-Z of everything standing on the road surfaces, for collision tests."""

    def __init__(self) -> None:
        self.polys: list[np.ndarray] = []
        self.centres = np.zeros((0, 2))
        self.radii = np.zeros(0)

    def add(self, poly: np.ndarray) -> None:
        c = poly.mean(axis=0)
        self.polys.append(poly)
        self.centres = np.vstack([self.centres, c])
        self.radii = np.append(self.radii, np.linalg.norm(poly - c, axis=1).max())

    def hits(self, poly: np.ndarray) -> bool:
        """Whether ``poly`` intersects any footprint (bounding circles first, then the exact test)."""
        c = poly.mean(axis=0)
        r = np.linalg.norm(poly - c, axis=1).max()
        near = np.flatnonzero(np.linalg.norm(self.centres - c, axis=1) < self.radii + r)
        return any(_overlap(poly, self.polys[i]) for i in near)


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two convex footprints (4, 2) intersect (separating axis test)."""
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            n = np.array([-e[1], e[0]])
            pa, pb = a @ n, b @ n
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def sample_street(rng: np.random.Generator) -> Street:
    lanes = int(rng.choice([2, 2, 2, 3, 4, 4]))
    park = bool(rng.random() < 0.6)
    cross = (float(rng.uniform(15.0, 70.0)), float(rng.uniform(6.0, 10.0))) if rng.random() < CROSS_SHARE else None
    return Street(lanes=lanes, lane_w=float(rng.uniform(3.0, 3.7)), parking=(park, park),
                  kerb_h=float(rng.uniform(0.1, 0.16)), kerb_w=float(rng.uniform(0.15, 0.25)),
                  pave_w=float(rng.uniform(2.0, 5.0)),
                  setback=(float(rng.uniform(0, 6) * (rng.random() < 0.5)),
                           float(rng.uniform(0, 6) * (rng.random() < 0.5))), cross=cross)


def sample_camera(rng: np.random.Generator, size: int, street: Street) -> tuple[Camera, bool]:
    """A camera (long image side = ``size``) and whether it is a high (rooftop / drone) view."""
    ratios = np.array([a for a, _ in ASPECTS])
    aspect = float(ratios[rng.choice(len(ASPECTS), p=np.array([w for _, w in ASPECTS]))])
    width, height = size, max(round(size / aspect), 16)
    fov = np.deg2rad(rng.uniform(*FOV_DEG))
    f = width / 2.0 / np.tan(fov / 2.0)
    c = np.array([width - 1, height - 1]) / 2.0 + rng.uniform(-0.02, 0.02, 2) * np.array([width, height])
    K = np.array([[f, 0.0, c[0]], [0.0, f, c[1]], [0.0, 0.0, 1.0]])
    high = bool(rng.random() < HIGH_SHARE)
    side = 1.0 if rng.random() < 0.5 else -1.0
    if not high:
        if rng.random() < 0.75:  # driving: in a lane going towards +Z (or the camera car drives on the left)
            lanes = street.lane_centres()
            right = lanes[lanes > 0] if rng.random() < 0.85 else lanes[lanes < 0]
            x, ground = float(rng.choice(right)) + rng.normal(0, 0.25), 0.0
            yaw = rng.normal(0.0, 2.5) if rng.random() < 0.85 else rng.uniform(8, 35) * rng.choice([-1, 1])
        else:  # walking on a pavement
            lo, hi = street.pave(int(side))
            x, ground = side * rng.uniform(lo + 0.3, hi - 0.3), -street.kerb_h
            yaw = -side * rng.uniform(0, 40)
        h = rng.uniform(1.2, 2.2)
        pitch = rng.uniform(-5.0, 10.0)
        roll = float(np.clip(rng.normal(0.0, 1.0), -3.0, 3.0))
    else:
        if rng.random() < 0.5:  # rooftop / balcony above the pavement edge
            lo, hi = street.pave(int(side))
            x, h = side * (hi + rng.uniform(0.0, 2.0)), rng.uniform(4.0, 15.0)
            yaw = -side * rng.uniform(0, 60)
        else:  # drone
            x, h = rng.uniform(-street.half - 8, street.half + 8), rng.uniform(15.0, 40.0)
            yaw = rng.uniform(-60, 60)
        ground = -street.kerb_h
        pitch = rng.uniform(15.0, 60.0)
        roll = float(rng.normal(0.0, 1.5))
    pos = np.array([x, ground - h, 0.0])
    R_wc = rot_y(np.deg2rad(yaw)) @ rot_x(-np.deg2rad(pitch)) @ rot_z(np.deg2rad(roll))
    return Camera(K=K, R_cw=R_wc.T, t_cw=-R_wc.T @ pos, width=width, height=height), high


def road_mesh(rng: np.random.Generator, st: Street, z0: float, z1: float) -> tuple[Parts, np.ndarray]:
    """Ground plane, asphalt, markings, kerbs and pavements between Z = z0 and z1; also the asphalt colour."""
    p = Parts()
    grass = color(rng, "green") * rng.uniform(0.6, 1.0) if rng.random() < 0.6 else color(rng, "wood") * 0.8
    p.add(BOX, [0, 0.3, (z0 + z1) / 2], [2 * _FAR, 0.4, 2 * _FAR], grass * 0.8)  # top at Y = 0.1
    asphalt = np.full(3, rng.uniform(0.2, 0.42)) * (1 + rng.normal(0, 0.03, 3))
    zc, zl = (z0 + z1) / 2, z1 - z0
    p.add(BOX, [0, 0.05, zc], [2 * st.half, 0.1, zl], asphalt)
    paint_w = np.array([0.85, 0.85, 0.82]) * rng.uniform(0.75, 1.0)
    yellow = np.array([0.85, 0.65, 0.1]) * rng.uniform(0.75, 1.0)
    t = 0.004
    half_l = st.lanes * st.lane_w / 2
    spans = st.spans(z0, z1)
    gap = st.gap() or (np.inf, -np.inf)
    for sx in (-1, 1):  # edge lines
        for a, b in spans:
            p.add(BOX, [sx * (half_l - 0.1), -t / 2, (a + b) / 2], [0.12, t, b - a], paint_w)
    dash, space = rng.uniform(2.5, 4.0), rng.uniform(5.0, 9.0)
    for i in range(1, st.lanes):
        x = (i - st.lanes / 2) * st.lane_w
        centre = i == st.lanes // 2 and st.lanes % 2 == 0
        if centre and rng.random() < 0.5:  # solid (double) centre line
            c = yellow if rng.random() < 0.5 else paint_w
            for dx in (-0.1, 0.1):
                for a, b in spans:
                    p.add(BOX, [x + dx, -t / 2, (a + b) / 2], [0.1, t, b - a], c)
            continue
        z = z0 + rng.uniform(0, space)
        while z < min(z1, 200.0):
            if not gap[0] < z + dash / 2 < gap[1]:
                p.add(BOX, [x, -t / 2, z + dash / 2], [0.12, t, dash], paint_w)
            z += dash + space
    if rng.random() < 0.3:  # zebra crossing ahead
        zz = rng.uniform(8.0, 40.0)
        for k in range(int(2 * half_l / 1.0)):
            p.add(BOX, [-half_l + 0.5 + k * 1.0, -t / 2, zz], [0.5, t, 3.0], paint_w)
    kerb_c = np.full(3, rng.uniform(0.55, 0.8))
    pave_c = color(rng, "white") * rng.uniform(0.55, 0.85)
    y, hk = 0.05 - st.kerb_h / 2, 0.1 + st.kerb_h  # centre and height of kerb / pavement boxes
    for sx in (-1, 1):
        lo, hi = st.pave(sx)
        sb = st.setback[0 if sx < 0 else 1]
        for a, b in spans:
            zm, zs = (a + b) / 2, b - a
            p.add(BOX, [sx * (st.half + st.kerb_w / 2), y, zm], [st.kerb_w, hk, zs], kerb_c)
            p.add(BOX, [sx * (lo + hi) / 2, y, zm], [hi - lo, hk, zs], pave_c, pattern=TILES)
            if sb > 0:  # front yards / verge, slightly below the pavement
                p.add(BOX, [sx * (hi + sb / 2), y + 0.02, zm], [sb, hk, zs], grass * 0.9)
    if st.cross is not None:  # the cross street: asphalt, centre dashes, kerbs and pavements along X
        zx, wx = st.cross
        p.add(BOX, [0, 0.05, zx], [2 * 400.0, 0.1, wx], asphalt)
        for sx in (-1, 1):
            xa, xb = st.half, 400.0
            xm, xs = sx * (xa + xb) / 2, xb - xa
            for sz in (-1, 1):
                p.add(BOX, [xm, y, zx + sz * (wx / 2 + st.kerb_w / 2)], [xs, hk, st.kerb_w], kerb_c)
                p.add(BOX, [xm, y, zx + sz * (wx / 2 + st.kerb_w + st.pave_w / 2)], [xs, hk, st.pave_w], pave_c,
                      pattern=TILES)
            x = st.half + 2.0
            while x < 150.0:
                p.add(BOX, [sx * (x + dash / 2), -t / 2, zx], [dash, t, 0.12], paint_w)
                x += dash + space
    return p, asphalt


#: Facade colours (RGB): render, beige, brick, brown, grey, concrete, pale blue / green.
_FACADES = np.array([[0.85, 0.82, 0.75], [0.8, 0.7, 0.55], [0.6, 0.3, 0.22], [0.45, 0.32, 0.25], [0.55, 0.55, 0.56],
                     [0.7, 0.7, 0.68], [0.62, 0.7, 0.75], [0.7, 0.75, 0.62]])


def _facade(rng: np.random.Generator) -> np.ndarray:
    """A building facade colour (3,)."""
    c = _FACADES[int(rng.integers(0, len(_FACADES)))]
    return np.clip(c * rng.uniform(0.7, 1.1) + rng.normal(0.0, 0.03, 3), 0.0, 1.0)


def _tree(p: Parts, rng: np.random.Generator, x: float, y: float, z: float) -> float:
    """A tree (trunk + 1-3 canopy spheres) standing at (x, y, z); returns its trunk radius (m)."""
    h = rng.uniform(3.0, 9.0)
    r = rng.uniform(0.1, 0.25)
    p.add(FRUSTUM, [x, y - h * 0.3, z], [2 * r, h * 0.6, 2 * r], color(rng, "wood") * 0.6, ratio=0.7)
    leaf = color(rng, "green") * rng.uniform(0.5, 1.0)
    for _ in range(int(rng.integers(1, 3))):
        s = h * rng.uniform(0.4, 0.65)
        p.add(SPHERE, [x + rng.normal(0, 0.4), y - h * rng.uniform(0.6, 0.85), z + rng.normal(0, 0.4)],
              [s, s * rng.uniform(0.8, 1.2), s], shade_of(leaf, rng, 0.2))
    return r


def backdrop(rng: np.random.Generator, st: Street, cam: Camera, high: bool, z0: float, z1: float,
              footprints: Footprints) -> Parts:
    """Buildings (facades with windows), trees and hedges on both sides, and a far skyline / tree line."""
    p = Parts()
    cpos = cam.position
    for sx in (-1, 1):
        _, hi = st.pave(sx)
        x_front = hi + st.setback[0 if sx < 0 else 1]
        urban = rng.random() < 0.75
        g = st.gap() or (np.inf, np.inf)
        z = z0 + rng.uniform(-5, 5)
        while z < z1 and urban:
            bl = rng.uniform(8.0, 30.0)
            if z + bl > g[0] - 1.0 and z < g[1] + 1.0:  # leave the cross street open
                bl = g[0] - 1.0 - z
                if bl < 4.0:
                    z = g[1] + 1.0
                    continue
            depth = rng.uniform(8.0, 20.0)
            bh = rng.uniform(4.0, 25.0) if rng.random() < 0.8 else rng.uniform(25.0, 45.0)
            x_mid = sx * (x_front + depth / 2)
            if high and z < cpos[2] + 80.0 and z + bl > cpos[2] - 10.0 and (sx * cpos[0] > 0 or cpos[1] < -14.0):
                bh = min(bh, -cpos[1] - rng.uniform(1.0, 3.0))  # the camera stands on (or above) these roofs
            c = _facade(rng)
            p.add(BOX, [x_mid, -bh / 2 + 0.1, z + bl / 2], [depth, bh + 0.2, bl], c, pattern=WINDOWS)
            if rng.random() < 0.4:  # ground-floor shop front / awning band
                p.add(BOX, [sx * (x_front - 0.3), -rng.uniform(2.6, 3.2), z + bl / 2], [0.6, 0.5, bl * 0.9],
                      color(rng, "plastic"), pattern=STRIPES)
            z += bl + (rng.uniform(0.5, 8.0) if rng.random() < 0.4 else 0.0)
        if not urban:  # tree line / hedges / forest edge (sparser with distance)
            zz = z0 + 40.0
            while zz < cpos[2] + 160.0:
                if not g[0] - 2.0 < zz < g[1] + 2.0:
                    _tree(p, rng, sx * (x_front + rng.uniform(1.0, 8.0)), 0.1 - st.kerb_h, zz)
                zz += rng.uniform(4.0, 10.0) * max(1.0, (zz - cpos[2]) / 30.0)
            if rng.random() < 0.5:
                hedge = color(rng, "green") * 0.6
                for a, b in st.spans(z0, z1, 1.0):
                    p.add(BOX, [sx * (x_front + 0.5), -0.6, (a + b) / 2], [0.8, 1.4, b - a], hedge)
        if rng.random() < 0.6:  # street trees on the pavement
            zz = cpos[2] - 20.0 + rng.uniform(0, 10)
            gap = rng.uniform(8.0, 20.0)
            while zz < cpos[2] + 100.0:
                x = sx * (hi - 0.7)
                if np.hypot(x - cpos[0], zz - cpos[2]) > 2.0 and not g[0] - 1.0 < zz < g[1] + 1.0:
                    r = _tree(p, rng, x, -st.kerb_h, zz)
                    footprints.add(footprint(x, zz, 2 * r + 0.3, 2 * r + 0.3, 0.0))
                zz += gap
    for _ in range(int(rng.integers(6, 14))):  # far skyline / hills
        a = rng.uniform(-np.pi, np.pi)
        d = rng.uniform(350.0, 900.0)
        w, h = rng.uniform(60.0, 300.0), rng.uniform(8.0, 60.0)
        c = color(rng, str(rng.choice(["green", "metal", "glass"]))) * rng.uniform(0.5, 0.9)
        p.add(BOX, [cpos[0] + d * np.sin(a), -h / 2 + 0.1, cpos[2] + d * np.cos(a)], [w, h, w * 0.3], c,
              rot=rot_y(a + np.pi / 2))
    return p


def sky(rng: np.random.Generator) -> tuple[tuple[np.ndarray, np.ndarray], float, float]:
    """Sky colours (horizon, zenith) RGB in [0, 1], sun strength and ambient level for clear / overcast / dusk."""
    kind = rng.choice(["clear", "overcast", "dusk"], p=[0.6, 0.3, 0.1])
    if kind == "clear":
        zen = np.array([0.2, 0.4, 0.8]) * rng.uniform(0.8, 1.15)
        hor = np.array([0.75, 0.83, 0.92]) * rng.uniform(0.85, 1.05)
        return (hor, zen), float(rng.uniform(0.55, 0.85)), float(rng.uniform(0.3, 0.45))
    if kind == "overcast":
        g = rng.uniform(0.55, 0.85)
        return (np.full(3, g) * 1.05, np.full(3, g * 0.85)), float(rng.uniform(0.1, 0.25)), float(rng.uniform(0.55, .75))
    hor = np.array([0.95, 0.6, 0.35]) * rng.uniform(0.8, 1.0)
    zen = np.array([0.25, 0.3, 0.55]) * rng.uniform(0.6, 1.0)
    return (hor, zen), float(rng.uniform(0.4, 0.7)), float(rng.uniform(0.25, 0.4))
