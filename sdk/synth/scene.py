"""Random indoor scenes: a room, a camera, annotated objects placed on the floor / on tops / on walls, and clutter.

World frame: metres, X and Z horizontal, Y pointing *down* (gravity), the floor at Y = 0; the room spans
[0, RW] x [-RH, 0] x [0, RD] and the camera stands near the Z = 0 wall looking roughly along +Z. An object's
pose (R_wo, t_wo) maps its own frame (centred on the tight box of its mesh, local y down for an upright object,
front +x) into the world. The records (camera, objects, scene) are :mod:`catfree3d.synth.world`'s.
"""

from __future__ import annotations

import numpy as np

from catfree3d.synth.categories import (
    AGAINST_WALL,
    BY_NAME,
    CATEGORY_NAMES,
    FLOOR,
    ON_TOP,
    RANDOM_OBJECT,
    WALL,
    group_of,
)
from catfree3d.synth.look import sample_look
from catfree3d.synth.materials import color
from catfree3d.synth.outdoor_categories import ALL_NAMES, OUTDOOR_NAMES, group_of_any
from catfree3d.synth.randobj import flatten_some, random_object
from catfree3d.synth.shapes import (
    BOX,
    CHECKER,
    PLAIN,
    STRIPES,
    TILES,
    Mesh,
    Parts,
    build_mesh,
    rot_x,
    rot_y,
    rot_z,
)
from catfree3d.synth.world import Camera, Scene, SceneObject, centred_mesh

#: Horizontal field of view range (degrees), like indoor datasets.
FOV_DEG = (45.0, 90.0)
#: Principal point jitter, as a fraction of the image size.
PP_JITTER = 0.03
#: Annotated objects sampled per image (before hidden / tiny ones are dropped) and unannotated clutter items.
N_OBJECTS = (2, 8)
N_CLUTTER = (2, 8)
#: Share of random objects among annotated objects in train / val scenes, and of novel ones in test scenes.
RANDOM_SHARE = 0.5
NOVEL_SHARE = 0.5
#: The dense indoor family (``--scene mixed``): more objects and clutter, drawn nearer the image centre, and
#: non-square images (width / height ratios).
DENSE_N_OBJECTS = (8, 16)
DENSE_N_CLUTTER = (5, 12)
DENSE_ASPECTS = (4 / 3, 4 / 3, 16 / 9, 1.0, 3 / 2)
#: Scene families of ``catfree3d synth --scene``.
SCENES = ("indoor", "outdoor", "mixed")


def _sample_camera(rng: np.random.Generator, img_w: int, img_h: int, room: np.ndarray) -> Camera:
    rw, rh, rd = room
    fov = np.deg2rad(rng.uniform(*FOV_DEG))
    f = img_w / 2.0 / np.tan(fov / 2.0)
    c = np.array([img_w - 1, img_h - 1]) / 2.0 + rng.uniform(-PP_JITTER, PP_JITTER, 2) * np.array([img_w, img_h])
    K = np.array([[f, 0.0, c[0]], [0.0, f, c[1]], [0.0, 0.0, 1.0]])
    height = rng.uniform(0.6, min(2.0, rh - 0.3))
    pos = np.array([rng.uniform(0.3, 0.7) * rw, -height, rng.uniform(0.15, 0.8)])
    yaw = np.deg2rad(rng.uniform(-30.0, 30.0))
    pitch = np.deg2rad(rng.uniform(-3.0, 35.0))  # positive: looking down
    roll = np.deg2rad(rng.normal(0.0, 3.0))
    R_wc = rot_y(yaw) @ rot_x(-pitch) @ rot_z(roll)
    return Camera(K=K, R_cw=R_wc.T, t_cw=-R_wc.T @ pos, width=img_w, height=img_h)


def _room_mesh(rng: np.random.Generator, room: np.ndarray) -> tuple[Mesh, np.ndarray, int]:
    """The room's floor, ceiling, walls, baseboards and wall panels; also the floor's colour and pattern."""
    rw, rh, rd = room
    p = Parts()
    floor_pat = int(rng.choice([TILES, CHECKER, STRIPES, PLAIN]))
    wall_pat = int(rng.choice([PLAIN, PLAIN, STRIPES, TILES]))
    wall_c = color(rng, str(rng.choice(["white", "fabric", "white"])))
    t = 0.05
    floor_c = color(rng, str(rng.choice(["wood", "fabric", "metal"])))
    p.add(BOX, [rw / 2, t / 2, rd / 2], [rw, t, rd], floor_c, pattern=floor_pat)
    p.add(BOX, [rw / 2, -rh - t / 2, rd / 2], [rw, t, rd], color(rng, "white"))
    for x in (-t / 2, rw + t / 2):
        p.add(BOX, [x, -rh / 2, rd / 2], [t, rh, rd], wall_c * rng.uniform(0.85, 1.0), pattern=wall_pat)
    for z in (-t / 2, rd + t / 2):
        p.add(BOX, [rw / 2, -rh / 2, z], [rw, rh, t], wall_c * rng.uniform(0.85, 1.0), pattern=wall_pat)
    base = color(rng, str(rng.choice(["white", "wood", "dark"])))
    bh = rng.uniform(0.05, 0.12)
    p.add(BOX, [rw / 2, -bh / 2, rd - 0.01], [rw, bh, 0.02], base)
    for x in (0.01, rw - 0.01):
        p.add(BOX, [x, -bh / 2, rd / 2], [0.02, bh, rd], base)
    for _ in range(int(rng.integers(0, 3))):  # windows / panels on the walls (unannotated)
        w, h = rng.uniform(0.6, 1.6), rng.uniform(0.6, 1.4)
        y = -rng.uniform(0.9, rh - 0.4) + h / 2
        c = color(rng, str(rng.choice(["glass", "white", "wood"])))
        if rng.random() < 0.5:
            p.add(BOX, [rng.uniform(w, rw - w), y, rd - 0.01], [w, h, 0.02], c, pattern=STRIPES)
        else:
            x = 0.01 if rng.random() < 0.5 else rw - 0.01
            p.add(BOX, [x, y, rng.uniform(1.0, rd - w)], [0.02, h, w], c, pattern=STRIPES)
    return build_mesh(p), floor_c, floor_pat


def _contact_shadow(dims: np.ndarray, R: np.ndarray, t: np.ndarray, floor_c: np.ndarray, floor_pat: int) -> Mesh:
    """A darker patch of floor under an upright floor-standing object (its footprint, 8% larger)."""
    p = Parts()
    p.add(BOX, [0.0, 0.0, 0.0], [dims[2] * 1.08, 0.001, dims[0] * 1.08], floor_c * 0.55, pattern=floor_pat)
    return build_mesh(p).transformed(R, np.array([t[0], -0.0015, t[2]]))


def _clutter_parts(rng: np.random.Generator) -> Parts:
    """A small unannotated primitive assembly (a random object of at most 3 parts, 0.05-0.5 m)."""
    parts, _ = random_object(rng)
    keep = min(len(parts), 3)
    out = Parts()
    for name in ("kind", "center", "size", "rot", "color", "pattern", "ratio"):
        getattr(out, name).extend(getattr(parts, name)[:keep])
    s = rng.uniform(0.05, 0.5) / max(float(np.max(out.size[0])), 1e-3)
    out.center = [c * s for c in out.center]
    out.size = [z * s for z in out.size]
    return out


class _Layout:
    """Footprints of things standing on the floor (circles in X-Z) and supporters' tops, for placement."""

    def __init__(self, room: np.ndarray, camera: Camera, dense: bool = False) -> None:
        self.room = room
        self.camera = camera
        self.dense = dense  # aim floor objects near the image columns of earlier ones (occlusion)
        self.columns: list[float] = []  # image columns (px) of the floor objects placed so far
        self.circles: list[tuple[float, float, float]] = []
        self.tops: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]] = []  # R_wo, t_wo, dims, top Y

    def free(self, x: float, z: float, r: float, inside: bool = True) -> bool:
        """Whether a footprint of radius r at (x, z) keeps clear of the camera and of earlier footprints (and,
        with ``inside``, of the walls)."""
        rw, _, rd = self.room
        if inside and not (r <= x <= rw - r and r <= z <= rd - r):
            return False
        cam = self.camera.position
        if np.hypot(x - cam[0], z - cam[2]) < r + 0.3:
            return False
        gap = 0.6 if self.dense else 0.85  # circles bound footprints loosely: dense rooms pack them closer
        return all(np.hypot(x - cx, z - cz) >= gap * (r + cr) for cx, cz, cr in self.circles)

    def in_view(self, point: np.ndarray, margin: float = 0.25) -> bool:
        cam = self.camera
        p = cam.R_cw @ point + cam.t_cw
        if p[2] < 0.4:
            return False
        u, v = (cam.K @ p)[:2] / p[2]
        return -margin * cam.width <= u <= (1 + margin) * cam.width and -margin * cam.height <= v <= (
            1 + margin) * cam.height


def _lift(mesh: Mesh, R: np.ndarray) -> float:
    """Largest world Y (lowest point) of the mesh rotated by R: the offset that puts it on a surface."""
    return float((mesh.tris.reshape(-1, 3) @ R[1]).max())


def _place(rng: np.random.Generator, obj_mesh: Mesh, dims: np.ndarray, placement: str, layout: _Layout,
           tilt: bool, supporter: bool) -> tuple[np.ndarray, np.ndarray] | None:
    """A world pose (R_wo, t_wo) for an object, or None when no free spot was found."""
    cam, (rw, rh, rd) = layout.camera, layout.room
    w, h, l = dims
    r = 0.5 * float(np.hypot(l, w))
    if placement == ON_TOP and layout.tops and rng.random() < 0.75:
        R_s, t_s, d_s, top_y = layout.tops[int(rng.integers(0, len(layout.tops)))]
        room_x, room_z = d_s[2] / 2 - r * 0.7, d_s[0] / 2 - r * 0.7
        if room_x > 0 and room_z > 0:
            local = np.array([rng.uniform(-room_x, room_x), 0.0, rng.uniform(-room_z, room_z)])
            R = rot_y(rng.uniform(0, 2 * np.pi))
            pos = t_s + R_s @ local
            pos[1] = top_y - _lift(obj_mesh, R)
            return R, pos
    if placement in (WALL, AGAINST_WALL):
        for _ in range(20):
            wall = int(rng.integers(0, 3))  # back (Z = rd), left (X = 0), right (X = rw)
            if wall == 0:
                pos, yaw = np.array([rng.uniform(w / 2, rw - w / 2), 0.0, rd - l / 2 - 0.005]), np.pi / 2
            else:
                x = l / 2 + 0.005 if wall == 1 else rw - l / 2 - 0.005
                pos, yaw = np.array([x, 0.0, rng.uniform(w / 2 + 0.5, rd - w / 2)]), (0.0 if wall == 1 else np.pi)
            R = rot_y(yaw)  # local +x (front) = the wall's inward normal
            pos[1] = -_lift(obj_mesh, R)
            if placement == WALL:
                pos[1] -= rng.uniform(0.7, max(0.8, rh - h - 0.2))
            if layout.in_view(pos, 0.1) and (placement == WALL or layout.free(pos[0], pos[2], r * 0.5, inside=False)):
                if placement == AGAINST_WALL:
                    layout.circles.append((pos[0], pos[2], r * 0.5))
                return R, pos
        return None
    f = cam.K[0, 0]
    cpos = cam.position
    fwd = cam.R_cw[2]
    heading = np.arctan2(fwd[0], fwd[2])
    for _ in range(25):
        frac = np.exp(rng.uniform(np.log(0.12), np.log(0.75)))  # apparent size as a fraction of the image
        dist = max(float(np.linalg.norm(dims)) * f / (frac * cam.width), r + 0.5)
        if layout.dense and layout.columns and rng.random() < 0.7:
            u = layout.columns[int(rng.integers(0, len(layout.columns)))] + rng.normal(0.0, 0.08) * cam.width
        else:
            u = rng.uniform(-0.1, 1.1) * cam.width
        ang = heading + np.arctan((u - cam.K[0, 2]) / f)
        x, z = cpos[0] + dist * np.sin(ang), cpos[2] + dist * np.cos(ang)
        if not layout.free(x, z, r):
            continue
        R = rot_y(rng.uniform(0, 2 * np.pi))
        if tilt:
            R = R @ rot_x(rng.normal(0, 0.25)) @ rot_z(rng.normal(0, 0.25))
        pos = np.array([x, -_lift(obj_mesh, R), z])
        if not layout.in_view(pos):
            continue
        layout.circles.append((x, z, r))
        if layout.dense:
            layout.columns.append(float(u))
        if supporter:
            layout.tops.append((R, pos, dims, pos[1] - h / 2))
        return R, pos
    return None


def _occluders(rng: np.random.Generator, objects: list[SceneObject], layout: _Layout) -> list[Mesh]:
    """3-8 unannotated assemblies (0.4-1.3 m) standing between the camera and annotated objects (dense rooms)."""
    out = []
    cpos = layout.camera.position
    for _ in range(int(rng.integers(3, 9))):
        if not objects:
            break
        target = objects[int(rng.integers(0, len(objects)))].t_wo
        parts, _ = random_object(rng)
        mesh, dims = centred_mesh(parts)
        k = rng.uniform(0.4, 1.3) / float(dims.max())
        mesh.tris = mesh.tris * k
        r = 0.5 * float(np.hypot(dims[0], dims[2])) * k
        for frac in rng.uniform(0.25, 0.85, 8):
            x, z = cpos[[0, 2]] + frac * (target[[0, 2]] - cpos[[0, 2]])
            if layout.free(float(x), float(z), r):
                break
        else:
            continue
        layout.circles.append((float(x), float(z), r))
        R = rot_y(rng.uniform(0, 2 * np.pi))
        out.append(mesh.transformed(R, np.array([x, -_lift(mesh, R), z])))
    return out


def _choose_categories(rng: np.random.Generator, n: int, split: str, names: tuple[str, ...]) -> list[str]:
    seen = [c for c in names if c != RANDOM_OBJECT and group_of(c) == "seen"]
    novel = [c for c in names if group_of(c) == "novel"]
    out = []
    for _ in range(n):
        if split == "test":
            pool = novel if (novel and (not seen or rng.random() < NOVEL_SHARE)) else seen
        else:
            use_random = RANDOM_OBJECT in names and (not seen or rng.random() < RANDOM_SHARE)
            pool = [RANDOM_OBJECT] if use_random else seen
        if pool:
            out.append(str(pool[int(rng.integers(0, len(pool)))]))
    return out


def allowed_categories(split: str, categories: tuple[str, ...] | None = None, scene: str = "indoor") -> tuple[str, ...]:
    """The category names a split draws from: train / val seen ones and random objects, test seen and novel
    named ones; of the indoor categories, the outdoor ones (``scene="outdoor"``) or both (``"mixed"``, in id
    order); restricted to ``categories`` when given."""
    outdoor = tuple(c for c in ALL_NAMES if c in OUTDOOR_NAMES or c == RANDOM_OBJECT)
    pool = {"indoor": CATEGORY_NAMES, "outdoor": outdoor, "mixed": ALL_NAMES}[scene]
    names = pool if split != "test" else tuple(c for c in pool if c != RANDOM_OBJECT)
    if split != "test":
        names = tuple(c for c in names if group_of_any(c) == "seen")
    if categories is not None:
        names = tuple(c for c in names if c in categories)
    return names


def sample_scene(rng: np.random.Generator, size: int, split: str, names: tuple[str, ...],
                 dense: bool = False, flat_share: float = 0.0) -> Scene:
    """A random room for an image of ``size`` x ``size`` pixels drawing annotated objects from ``names`` (indoor
    names). ``dense``: the denser, more occluded family of ``--scene mixed`` (long image side ``size``, a photo
    look). ``flat_share``: the share of random objects squashed into flat panels
    (:func:`catfree3d.synth.randobj.flatten_some`), hung on a wall (60%) or standing against one."""
    room = np.array([rng.uniform(3.5, 9.0), rng.uniform(2.4, 3.2), rng.uniform(4.0, 10.0)])
    width = height = size
    if dense:
        height = max(round(size / float(rng.choice(DENSE_ASPECTS))), 16)
    camera = _sample_camera(rng, width, height, room)
    layout = _Layout(room, camera, dense)
    order = {FLOOR: 0, AGAINST_WALL: 1, WALL: 2, ON_TOP: 3}
    n_obj, n_clutter = (DENSE_N_OBJECTS, DENSE_N_CLUTTER) if dense else (N_OBJECTS, N_CLUTTER)
    picks = _choose_categories(rng, int(rng.integers(n_obj[0], n_obj[1] + 1)), split, names)
    picks.sort(key=lambda c: (order[BY_NAME[c].placement] if c in BY_NAME else 0))  # supporters first
    room_mesh, floor_c, floor_pat = _room_mesh(rng, room)
    clutter = [room_mesh]
    objects = []
    for name in picks:
        if name == RANDOM_OBJECT:
            parts, symmetric = random_object(rng)
            placement, supports, tilt = FLOOR, False, bool(rng.random() < 0.25)
            if flatten_some(parts, rng, flat_share):
                placement, tilt = (WALL if rng.random() < 0.6 else AGAINST_WALL), False
        else:
            cat = BY_NAME[name]
            parts, symmetric, placement, supports = cat.build(rng), cat.symmetric, cat.placement, cat.supports
            tilt = bool(placement == FLOOR and not supports and rng.random() < 0.12)
        mesh, dims = centred_mesh(parts)
        pose = _place(rng, mesh, dims, placement, layout, tilt, supports)
        if pose is not None:
            objects.append(SceneObject(name, symmetric, mesh, dims, pose[0], pose[1]))
            if not tilt and pose[1][1] > -dims[1] / 2 - 0.01:  # standing on the floor
                clutter.append(_contact_shadow(dims, pose[0], pose[1], floor_c, floor_pat))
    for _ in range(int(rng.integers(n_clutter[0], n_clutter[1] + 1))):
        if rng.random() < 0.25:  # a rug: flat, under everything
            p = Parts()
            c = color(rng, str(rng.choice(["fabric", "plastic"])))
            p.add(BOX, [0, 0, 0], [rng.uniform(0.8, 2.5), 0.008, rng.uniform(0.6, 2.0)], c,
                  pattern=int(rng.choice([PLAIN, STRIPES, CHECKER])))
            mesh = build_mesh(p)
            R = rot_y(rng.uniform(0, np.pi))
            pos = np.array([rng.uniform(0.5, room[0] - 0.5), -0.004, rng.uniform(1.0, room[2] - 0.5)])
        else:
            mesh, dims = centred_mesh(_clutter_parts(rng))
            pose = _place(rng, mesh, dims, ON_TOP if rng.random() < 0.5 else FLOOR, layout, False, False)
            if pose is None:
                continue
            R, pos = pose
        clutter.append(mesh.transformed(R, pos))
    if dense:
        clutter.extend(_occluders(rng, objects, layout))
    az = rng.uniform(0, 2 * np.pi)
    el = rng.uniform(np.deg2rad(25), np.deg2rad(80))
    key = np.array([np.cos(el) * np.sin(az), -np.sin(el), np.cos(el) * np.cos(az)])
    az2 = az + rng.uniform(2.0, 4.3)
    fill = np.array([np.cos(0.5) * np.sin(az2), -np.sin(0.5), np.cos(0.5) * np.cos(az2)])
    lights = [(key, float(rng.uniform(0.45, 0.75))), (fill, float(rng.uniform(0.1, 0.25)))]
    ambient = float(rng.uniform(0.3, 0.5))
    if dense:
        return Scene(camera, objects, Mesh.concat(clutter), lights, ambient, look=sample_look(rng), kind="indoor_dense")
    return Scene(camera, objects, Mesh.concat(clutter), lights, ambient)
