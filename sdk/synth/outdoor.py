"""Random street scenes: a straight road with lanes, markings, kerbs and pavements, building and tree backdrops,
a ground plane to the horizon under a sky, a driving / walking / rooftop / drone camera, and annotated traffic,
people and street furniture placed on the road surfaces with realistic distances and orientations.

World frame as the indoor scenes (:mod:`catfree3d.synth.scene`): metres, Y down, the road surface at Y = 0, the
road running along +Z with its centre line at X = 0 (+X is to the right when looking along +Z; traffic drives on
the right, so lanes at X > 0 go towards +Z). Pavements are raised by the kerb height. An object's yaw ``a`` is the
rotation ``rot_y(a)``; its front (local +x) then points along world (cos a, 0, -sin a), so ``a = -pi / 2`` faces
+Z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from catfree3d.synth.categories import RANDOM_OBJECT
from catfree3d.synth.look import sample_look
from catfree3d.synth.materials import color, shade_of
from catfree3d.synth.outdoor_categories import (
    KERB,
    LANE,
    OUTDOOR_BY_NAME,
    PARKING,
    PAVEMENT,
    ROADSIDE,
)
from catfree3d.synth.randobj import random_object
from catfree3d.synth.scene import Camera, Scene, SceneObject, centred_mesh
from catfree3d.synth.shapes import (
    BOX,
    FRUSTUM,
    SPHERE,
    STRIPES,
    TILES,
    WINDOWS,
    Mesh,
    Parts,
    build_mesh,
    rot_x,
    rot_y,
    rot_z,
)

#: Image aspect ratios (width / height) of street images and their shares: 16:9, 4:3, KITTI (1242 x 375), 3:2.
ASPECTS = ((16 / 9, 0.32), (4 / 3, 0.28), (1242 / 375, 0.3), (3 / 2, 0.1))
#: Horizontal field of view range (degrees).
FOV_DEG = (40.0, 100.0)
#: Share of high views (rooftop 4-15 m, drone 15-40 m, pitched down 15-60 degrees).
HIGH_SHARE = 0.15
#: Object distances (m): the nearest and farthest annotated object centre (camera z).
DEPTH_RANGE = (1.0, 80.0)
#: Annotated objects sampled per image (before hidden / tiny ones are dropped).
N_OBJECTS = (6, 24)
#: Share of random objects in train / val street scenes, of novel categories in test ones.
RANDOM_SHARE = 0.25
NOVEL_SHARE = 0.5
#: Relative frequency of the seen street categories (the rest of the names weigh 1).
WEIGHTS = {"car": 8.0, "pedestrian": 4.0, "van": 1.5, "truck": 1.2, "bus": 0.8, "cyclist": 1.5, "barrier": 1.2,
           "pole": 1.5, "bench": 0.8, "street_bin": 1.0}
#: Outdoor-scale random objects: largest extent log-uniform in this range (m).
RANDOM_SIZE = (0.3, 6.0)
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


def _sample_street(rng: np.random.Generator) -> Street:
    lanes = int(rng.choice([2, 2, 2, 3, 4, 4]))
    park = bool(rng.random() < 0.6)
    cross = (float(rng.uniform(15.0, 70.0)), float(rng.uniform(6.0, 10.0))) if rng.random() < CROSS_SHARE else None
    return Street(lanes=lanes, lane_w=float(rng.uniform(3.0, 3.7)), parking=(park, park),
                  kerb_h=float(rng.uniform(0.1, 0.16)), kerb_w=float(rng.uniform(0.15, 0.25)),
                  pave_w=float(rng.uniform(2.0, 5.0)),
                  setback=(float(rng.uniform(0, 6) * (rng.random() < 0.5)),
                           float(rng.uniform(0, 6) * (rng.random() < 0.5))), cross=cross)


def _sample_camera(rng: np.random.Generator, size: int, street: Street) -> tuple[Camera, bool]:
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


def _road_mesh(rng: np.random.Generator, st: Street, z0: float, z1: float) -> tuple[Parts, np.ndarray]:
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


def _backdrop(rng: np.random.Generator, st: Street, cam: Camera, high: bool, z0: float, z1: float,
              footprints: _Footprints) -> Parts:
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
                    footprints.add(_footprint(x, zz, 2 * r + 0.3, 2 * r + 0.3, 0.0))
                zz += gap
    for _ in range(int(rng.integers(6, 14))):  # far skyline / hills
        a = rng.uniform(-np.pi, np.pi)
        d = rng.uniform(350.0, 900.0)
        w, h = rng.uniform(60.0, 300.0), rng.uniform(8.0, 60.0)
        c = color(rng, str(rng.choice(["green", "metal", "glass"]))) * rng.uniform(0.5, 0.9)
        p.add(BOX, [cpos[0] + d * np.sin(a), -h / 2 + 0.1, cpos[2] + d * np.cos(a)], [w, h, w * 0.3], c,
              rot=rot_y(a + np.pi / 2))
    return p


def _footprint(x: float, z: float, length: float, width: float, yaw: float) -> np.ndarray:
    """Footprint (4, 2) X-Z corners of a box of ``length`` along its front, ``width`` across, turned by ``yaw``."""
    f = np.array([np.cos(yaw), -np.sin(yaw)])  # the front direction in (X, Z)
    s = np.array([np.sin(yaw), np.cos(yaw)])  # local +z in (X, Z)
    hl, hw = length / 2, width / 2
    return np.array([x, z]) + np.array([f * hl + s * hw, f * hl - s * hw, -f * hl - s * hw, -f * hl + s * hw])


class _Footprints:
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


def _distance(rng: np.random.Generator, high: bool, near_far: tuple[float, float]) -> float:
    """A horizontal ground distance (m) to the camera: like driving data (most 5-40 m, a tail to 80 m) for level
    views, log-uniform over the visible ground for high ones."""
    lo, hi = near_far
    if high:
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    if rng.random() < 0.15:
        return float(rng.uniform(35.0, 80.0))
    return float(np.clip(np.exp(rng.normal(np.log(20.0), 0.6)), 1.5, 80.0))


def _visible_ground(cam: Camera) -> tuple[float, float]:
    """Horizontal distances (m) from the camera to the ground hit by the image's bottom and top centre rays, clipped
    to [2, 80]."""
    out = []
    Kinv = np.linalg.inv(cam.K)
    R_wc = cam.R_cw.T
    h = -cam.position[1]
    for v in (cam.height - 1, 0):
        d = R_wc @ (Kinv @ np.array([cam.K[0, 2], v, 1.0]))
        out.append(h * np.hypot(d[0], d[2]) / d[1] if d[1] > 1e-6 else np.inf)
    return float(np.clip(out[0], 2.0, 60.0)), float(np.clip(out[1], out[0] + 5.0, 80.0))


def _choose(rng: np.random.Generator, n: int, split: str, names: tuple[str, ...]) -> list[str]:
    seen = [c for c in names if c != RANDOM_OBJECT and OUTDOOR_BY_NAME[c].group == "seen"]
    novel = [c for c in names if c != RANDOM_OBJECT and OUTDOOR_BY_NAME[c].group == "novel"]
    ws = np.array([WEIGHTS.get(c, 1.0) for c in seen])
    out = []
    for _ in range(n):
        if split == "test" and novel and (not seen or rng.random() < NOVEL_SHARE):
            out.append(str(novel[int(rng.integers(0, len(novel)))]))
        elif split != "test" and RANDOM_OBJECT in names and (not seen or rng.random() < RANDOM_SHARE):
            out.append(RANDOM_OBJECT)
        elif seen:
            out.append(str(seen[int(rng.choice(len(seen), p=ws / ws.sum()))]))
    return out


def _lift(mesh: Mesh, R: np.ndarray) -> float:
    return float((mesh.tris.reshape(-1, 3) @ R[1]).max())


def _slot(rng: np.random.Generator, name: str, placement: str, x: float, st: Street) -> tuple[float, float, float]:
    """Snap a lateral position to the object's surface: returns (X, surface Y, yaw)."""
    side = 1.0 if x >= 0 else -1.0
    along = -np.pi / 2 if side > 0 else np.pi / 2  # right-hand traffic: +Z on the right
    lo, hi = st.pave(int(side))
    half_l = st.lanes * st.lane_w / 2
    if name == RANDOM_OBJECT:
        if abs(x) < st.half:
            return x, 0.0, rng.uniform(0, 2 * np.pi)
        return side * rng.uniform(lo + 0.3, hi), -st.kerb_h, rng.uniform(0, 2 * np.pi)
    if placement == LANE and name in ("car", "van", "truck", "bus") and rng.random() < 0.3:
        placement = PARKING
    if placement == PARKING and rng.random() < 0.3:
        placement = LANE
    if placement == ROADSIDE:
        placement = LANE if rng.random() < 0.5 else KERB
        if placement == LANE:  # works zone: along the lane edge or across a lane
            lanes = st.lane_centres()
            lx = float(lanes[np.argmin(np.abs(lanes - x))]) + side * rng.uniform(0.5, 1.5)
            yaw = rng.choice([0.0, np.pi]) + rng.normal(0, 0.08) if rng.random() < 0.7 else np.pi / 2
            return lx, 0.0, float(yaw if name == "barrier" else rng.uniform(0, 2 * np.pi))
    if placement == LANE:
        if name == "cyclist":
            return side * (half_l - rng.uniform(0.6, 1.0)), 0.0, along + rng.normal(0, 0.1)
        lanes = st.lane_centres()
        lx = float(lanes[np.argmin(np.abs(lanes - x))])
        d = -np.pi / 2 if lx > 0 else np.pi / 2
        yaw = d + rng.normal(0, 0.04) if rng.random() < 0.9 else rng.uniform(0, 2 * np.pi)
        return lx + rng.normal(0, 0.25), 0.0, float(yaw)
    if placement == PARKING:
        inner = half_l + (1.1 if st.parking[0] else -1.1)
        d = along if rng.random() < 0.8 else along + np.pi
        return side * inner + rng.normal(0, 0.1), 0.0, float(d + rng.normal(0, 0.05))
    if placement == KERB:
        face = np.pi if side > 0 else 0.0  # front towards the road
        return side * (lo + rng.uniform(0.25, 0.6)), -st.kerb_h, float(face + rng.normal(0, 0.1))
    # pavement (people crossing the road now and then)
    if name == "pedestrian" and abs(x) < st.half and rng.random() < 0.2:
        return x, 0.0, float(rng.uniform(0, 2 * np.pi))
    if name == "bench":
        return side * (hi - rng.uniform(0.4, 0.8)), -st.kerb_h, float((np.pi if side > 0 else 0.0) + rng.normal(0, .05))
    yaw = along + rng.choice([0.0, np.pi]) + rng.normal(0, 0.25) if rng.random() < 0.6 else rng.uniform(0, 2 * np.pi)
    return side * rng.uniform(lo + 0.3, hi - 0.3), -st.kerb_h, float(yaw)


def _place(rng: np.random.Generator, name: str, placement: str, mesh: Mesh, dims: np.ndarray, st: Street,
           cam: Camera, high: bool, near_far: tuple[float, float], footprints: _Footprints) -> tuple | None:
    cpos = cam.position
    f = cam.K[0, 0]
    fwd = cam.R_cw[2]
    heading = np.arctan2(fwd[0], fwd[2])
    w, _, l = dims
    for _ in range(20):
        d = _distance(rng, high, near_far)
        u = rng.uniform(-0.05, 1.05) * cam.width
        ang = heading + np.arctan((u - cam.K[0, 2]) / f)
        x, z = cpos[0] + d * np.sin(ang), cpos[2] + d * np.cos(ang)
        gap = st.gap()
        if gap is not None and placement in (LANE, PARKING) and rng.random() < 0.3:  # traffic on the cross street
            zx, wx = st.cross
            lane = 1.0 if rng.random() < 0.5 else -1.0
            z = zx + lane * wx / 4 + rng.normal(0, 0.15)
            ground, yaw = 0.0, (0.0 if lane < 0 else np.pi) + rng.normal(0, 0.04)
        else:
            x, ground, yaw = _slot(rng, name, placement, x, st)
            if ground != 0.0 and gap is not None and gap[0] - 0.5 < z < gap[1] + 0.5:
                continue  # no pavement there: the cross street
        R = rot_y(yaw)
        pos = np.array([x, ground - _lift(mesh, R), z])
        pc = cam.R_cw @ pos + cam.t_cw
        if not DEPTH_RANGE[0] <= pc[2] <= DEPTH_RANGE[1] or np.linalg.norm(pc) < 1.0 + max(l, w) / 2:
            continue
        uv = (cam.K @ pc)[:2] / pc[2]
        if not (-0.1 * cam.width <= uv[0] <= 1.1 * cam.width and -0.1 * cam.height <= uv[1] <= 1.1 * cam.height):
            continue
        fp = _footprint(x, z, l + 0.3, w + 0.3, yaw)
        if footprints.hits(fp):
            continue
        footprints.add(fp)
        return R, pos
    return None


def _contact_shadow(p: Parts, dims: np.ndarray, R: np.ndarray, t: np.ndarray, ground: float,
                    dark: np.ndarray) -> None:
    """A dark patch on the ground under an object's footprint (slightly larger), added to ``p``."""
    p.add(BOX, [t[0], ground - 0.006, t[2]], [dims[2] * 1.04, 0.002, dims[0] * 1.1], dark, rot=R)


def _scaled_random_object(rng: np.random.Generator) -> tuple[Mesh, np.ndarray, bool]:
    """A random assembly (:func:`random_object`) rescaled to an outdoor size (largest extent in RANDOM_SIZE): its
    centred mesh, dims [w, h, l] and symmetry flag."""
    parts, symmetric = random_object(rng)
    mesh, dims = centred_mesh(parts)
    k = float(np.exp(rng.uniform(*np.log(RANDOM_SIZE)))) / float(dims.max())
    mesh.tris = mesh.tris * k
    mesh.uv = mesh.uv * k
    return mesh, dims * k, symmetric


def _sky(rng: np.random.Generator) -> tuple[tuple[np.ndarray, np.ndarray], float, float]:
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


def sample_street_scene(rng: np.random.Generator, size: int, split: str, names: tuple[str, ...]) -> Scene:
    """A random street scene (long image side ``size`` px) drawing annotated objects from ``names`` (outdoor
    names and / or ``random_object``)."""
    st = _sample_street(rng)
    cam, high = _sample_camera(rng, size, st)
    z0, z1 = cam.position[2] - 60.0, cam.position[2] + 400.0
    road, asphalt = _road_mesh(rng, st, z0, z1)
    footprints = _Footprints()
    scenery = [build_mesh(road), build_mesh(_backdrop(rng, st, cam, high, z0, z1, footprints))]
    near_far = _visible_ground(cam) if high else (2.0, 80.0)
    objects = []
    shadows = Parts()
    picks = _choose(rng, int(rng.integers(N_OBJECTS[0], N_OBJECTS[1] + 1)), split, names)
    for name in picks:
        if name == RANDOM_OBJECT:
            mesh, dims, symmetric = _scaled_random_object(rng)
            placement = PAVEMENT
        else:
            cat = OUTDOOR_BY_NAME[name]
            symmetric, placement = cat.symmetric, cat.placement
            mesh, dims = centred_mesh(cat.build(rng))
        pose = _place(rng, name, placement, mesh, dims, st, cam, high, near_far, footprints)
        if pose is None:
            continue
        objects.append(SceneObject(name, symmetric, mesh, dims, pose[0], pose[1]))
        ground = pose[1][1] + dims[1] / 2
        if dims[0] * dims[2] > 0.3:
            _contact_shadow(shadows, dims, pose[0], pose[1], ground, asphalt * 0.35)
    if len(shadows):
        scenery.append(build_mesh(shadows))
    (hor, zen), sun, ambient = _sky(rng)
    az = rng.uniform(0, 2 * np.pi)
    el = rng.uniform(np.deg2rad(10), np.deg2rad(70))
    key = np.array([np.cos(el) * np.sin(az), -np.sin(el), np.cos(el) * np.cos(az)])
    fill = np.array([0.0, -1.0, 0.0])
    lights = [(key, sun), (fill, float(rng.uniform(0.05, 0.15)))]
    return Scene(cam, objects, Mesh.concat(scenery), lights, ambient, sky=(hor, zen), look=sample_look(rng),
                 kind="outdoor")

