"""Random street scenes: a straight road with lanes, markings, kerbs and pavements, building and tree backdrops,
a ground plane to the horizon under a sky, a driving / walking / rooftop / drone camera, and annotated traffic,
people and street furniture placed on the road surfaces with realistic distances and orientations.

World frame as the indoor scenes (:mod:`catfree3d.synth.scene`): metres, Y down, the road surface at Y = 0, the
road running along +Z with its centre line at X = 0 (+X is to the right when looking along +Z; traffic drives on
the right, so lanes at X > 0 go towards +Z). Pavements are raised by the kerb height. An object's yaw ``a`` is the
rotation ``rot_y(a)``; its front (local +x) then points along world (cos a, 0, -sin a), so ``a = -pi / 2`` faces
+Z.

The street itself (layout, camera, road, backdrop, sky, footprints) is :mod:`catfree3d.synth.street`; this module
places the annotated objects on it.
"""

from __future__ import annotations

import numpy as np

from catfree3d.synth.categories import RANDOM_OBJECT
from catfree3d.synth.look import sample_look
from catfree3d.synth.outdoor_categories import (
    KERB,
    LANE,
    OUTDOOR_BY_NAME,
    PARKING,
    PAVEMENT,
    ROADSIDE,
)
from catfree3d.synth.randobj import flatten_some, random_object
from catfree3d.synth.shapes import BOX, Mesh, Parts, build_mesh, rot_y
from catfree3d.synth.street import (Footprints, Street, backdrop, footprint, road_mesh, sample_camera,
                                    sample_street, sky)
from catfree3d.synth.world import Camera, Scene, SceneObject, centred_mesh

#: Object distances (m): the nearest and farthest annotated object centre (camera z).
DEPTH_RANGE = (1.0, 80.0)
#: Annotated objects sampled per image (before hidden / tiny ones are dropped).
N_OBJECTS = (6, 24)
#: Share of random objects in train / val street scenes, of novel categories in test ones.
RANDOM_SHARE = 0.25
NOVEL_SHARE = 0.5
#: Relative frequency of the seen street categories (the rest of the names weigh 1).
WEIGHTS = {"car": 8.0, "pedestrian": 4.0, "van": 1.5, "truck": 1.2, "bus": 0.8, "cyclist": 1.5, "barrier": 1.2,
           "pole": 1.5, "bench": 0.8, "street_bin": 1.0, "motorcycle": 0.8, "trailer": 0.6}
#: Outdoor-scale random objects: largest extent log-uniform in this range (m).
RANDOM_SIZE = (0.3, 6.0)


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
        if name == "bicycle" and rng.random() < 0.4:  # parked along the kerb rather than in a rack
            face = along + float(rng.choice([0.0, np.pi]))
        return side * (lo + rng.uniform(0.25, 0.6)), -st.kerb_h, float(face + rng.normal(0, 0.1))
    # pavement (people crossing the road now and then)
    if name == "pedestrian" and abs(x) < st.half and rng.random() < 0.2:
        return x, 0.0, float(rng.uniform(0, 2 * np.pi))
    if name == "bench":
        return side * (hi - rng.uniform(0.4, 0.8)), -st.kerb_h, float((np.pi if side > 0 else 0.0) + rng.normal(0, .05))
    yaw = along + rng.choice([0.0, np.pi]) + rng.normal(0, 0.25) if rng.random() < 0.6 else rng.uniform(0, 2 * np.pi)
    return side * rng.uniform(lo + 0.3, hi - 0.3), -st.kerb_h, float(yaw)


def _place(rng: np.random.Generator, name: str, placement: str, mesh: Mesh, dims: np.ndarray, st: Street,
           cam: Camera, high: bool, near_far: tuple[float, float], footprints: Footprints) -> tuple | None:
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
        fp = footprint(x, z, l + 0.3, w + 0.3, yaw)
        if footprints.hits(fp):
            continue
        footprints.add(fp)
        return R, pos
    return None


def _contact_shadow(p: Parts, dims: np.ndarray, R: np.ndarray, t: np.ndarray, ground: float,
                    dark: np.ndarray) -> None:
    """A dark patch on the ground under an object's footprint (slightly larger), added to ``p``."""
    p.add(BOX, [t[0], ground - 0.006, t[2]], [dims[2] * 1.04, 0.002, dims[0] * 1.1], dark, rot=R)


def cast_shadow(mesh: Mesh, R: np.ndarray, t: np.ndarray, ground: float, sun: np.ndarray,
                dark: np.ndarray) -> Mesh:
    """The hard shadow that an object casts on the ground plane y = ``ground`` (world frame, y down) in sunlight:
    every triangle of its ``mesh`` (object frame, posed p -> R p + t) projected along the sun's rays onto the
    plane, 5 mm above it, in the colour ``dark``. ``sun``: unit vector towards the sun (sun[1] < 0)."""
    tris = mesh.transformed(R, t).tris
    s = (ground - 0.005 - tris[..., 1]) / -sun[1]  # along -sun down to the plane (negative for parts below it)
    flat = tris - s[..., None] * sun
    return Mesh(flat, np.zeros_like(mesh.uv), np.broadcast_to(dark, mesh.color.shape).copy(),
                np.zeros_like(mesh.pattern))


def _scaled_random_object(rng: np.random.Generator, flat_share: float) -> tuple[Mesh, np.ndarray, bool]:
    """A random assembly (:func:`random_object`; with probability ``flat_share`` squashed into a flat panel, a sign
    or a board: :func:`catfree3d.synth.randobj.flatten_some`) rescaled to an outdoor size (largest extent in
    RANDOM_SIZE): its centred mesh, dims [w, h, l] and symmetry flag."""
    parts, symmetric = random_object(rng)
    flatten_some(parts, rng, flat_share)
    mesh, dims = centred_mesh(parts)
    k = float(np.exp(rng.uniform(*np.log(RANDOM_SIZE)))) / float(dims.max())
    mesh.tris = mesh.tris * k
    mesh.uv = mesh.uv * k
    return mesh, dims * k, symmetric


def sample_street_scene(rng: np.random.Generator, size: int, split: str, names: tuple[str, ...],
                        flat_share: float = 0.0) -> Scene:
    """A random street scene (long image side ``size`` px) drawing annotated objects from ``names`` (outdoor
    names and / or ``random_object``); ``flat_share`` of the random objects are flat panels."""
    st = sample_street(rng)
    cam, high = sample_camera(rng, size, st)
    z0, z1 = cam.position[2] - 60.0, cam.position[2] + 400.0
    road, asphalt = road_mesh(rng, st, z0, z1)
    footprints = Footprints()
    scenery = [build_mesh(road), build_mesh(backdrop(rng, st, cam, high, z0, z1, footprints))]
    near_far = _visible_ground(cam) if high else (2.0, 80.0)
    (hor, zen), sun, ambient = sky(rng)
    az = rng.uniform(0, 2 * np.pi)
    el = rng.uniform(np.deg2rad(10), np.deg2rad(70))
    key = np.array([np.cos(el) * np.sin(az), -np.sin(el), np.cos(el) * np.cos(az)])
    fill = float(rng.uniform(0.05, 0.15))
    # Ground in an object's shadow gets the ambient and fill light only (the renderer still adds the sun's share).
    shade = (ambient + fill) / (ambient + fill + sun * np.sin(el))
    objects = []
    shadows = Parts()
    cast = []
    picks = _choose(rng, int(rng.integers(N_OBJECTS[0], N_OBJECTS[1] + 1)), split, names)
    for name in picks:
        if name == RANDOM_OBJECT:
            mesh, dims, symmetric = _scaled_random_object(rng, flat_share)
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
        cast.append(cast_shadow(mesh, pose[0], pose[1], ground, key, asphalt * shade))
    if len(shadows):
        scenery.append(build_mesh(shadows))
    scenery.extend(cast)
    lights = [(key, sun), (np.array([0.0, -1.0, 0.0]), fill)]
    return Scene(cam, objects, Mesh.concat(scenery), lights, ambient, sky=(hor, zen), look=sample_look(rng),
                 kind="outdoor")

