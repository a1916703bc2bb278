"""Primitive parts (box, frustum/cylinder, sphere, wedge) and their vectorised triangle meshes.

Object frame (the Omni3D convention): metres, local x = length (the object's front is +x), local y = height with
+y pointing *down* (gravity), local z = width. Templates live in the unit cube [-0.5, 0.5]^3; a part scales a
template by ``size`` (x, y, z extents in m), rotates it by ``rot`` and moves it to ``center``. Cylinders and
frusta stand along y; a frustum's top ring (y = -0.5, up) is scaled by ``ratio``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BOX, FRUSTUM, SPHERE, WEDGE = 0, 1, 2, 3
#: Surface patterns understood by the rasteriser's shader (see raster.shade).
PLAIN, CHECKER, STRIPES, GRAIN, TILES, WINDOWS = 0, 1, 2, 3, 4, 5

_SEGMENTS = 12


def _box_template() -> np.ndarray:
    s = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]])
    quads = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [3, 7, 6, 2], [0, 4, 7, 3], [1, 2, 6, 5]]
    tris = [[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads]
    return s[np.array(tris)] * 0.5


def _frustum_template() -> np.ndarray:
    a = np.linspace(0.0, 2.0 * np.pi, _SEGMENTS, endpoint=False)
    ring = np.stack([0.5 * np.cos(a), np.zeros_like(a), 0.5 * np.sin(a)], axis=1)
    top, bot = ring + [0.0, -0.5, 0.0], ring + [0.0, 0.5, 0.0]
    nxt = np.roll(np.arange(_SEGMENTS), -1)
    i = np.arange(_SEGMENTS)
    side1 = np.stack([top[i], bot[i], bot[nxt]], axis=1)
    side2 = np.stack([top[i], bot[nxt], top[nxt]], axis=1)
    cap_t = np.stack([np.broadcast_to([0.0, -0.5, 0.0], (_SEGMENTS, 3)), top[nxt], top[i]], axis=1)
    cap_b = np.stack([np.broadcast_to([0.0, 0.5, 0.0], (_SEGMENTS, 3)), bot[i], bot[nxt]], axis=1)
    return np.concatenate([side1, side2, cap_t, cap_b])


def _sphere_template(n_lat: int = 6, n_lon: int = 10) -> np.ndarray:
    lat = np.linspace(0.0, np.pi, n_lat + 1)
    lon = np.linspace(0.0, 2.0 * np.pi, n_lon + 1)
    p = 0.5 * np.stack(
        [np.sin(lat)[:, None] * np.cos(lon)[None], -np.cos(lat)[:, None] * np.ones_like(lon)[None],
         np.sin(lat)[:, None] * np.sin(lon)[None]], axis=-1,
    )
    tris = []
    for i in range(n_lat):
        for j in range(n_lon):
            a, b, c, d = p[i, j], p[i + 1, j], p[i + 1, j + 1], p[i, j + 1]
            if i > 0:
                tris.append([a, b, d])
            if i < n_lat - 1:
                tris.append([b, c, d])
    return np.array(tris)


def _wedge_template() -> np.ndarray:
    # A triangular prism: full depth at the bottom (y = +0.5), a sharp ridge at the top along x = -0.5.
    v = np.array([[-0.5, 0.5, -0.5], [0.5, 0.5, -0.5], [-0.5, -0.5, -0.5],
                  [-0.5, 0.5, 0.5], [0.5, 0.5, 0.5], [-0.5, -0.5, 0.5]])
    tris = [[0, 2, 1], [3, 4, 5], [0, 1, 4], [0, 4, 3], [0, 3, 5], [0, 5, 2], [1, 2, 5], [1, 5, 4]]
    return v[np.array(tris)]


def _outward(tris: np.ndarray) -> np.ndarray:
    """Reorder each triangle of a convex template so that its normal (b - a) x (c - a) points outwards."""
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    inside = np.sum(n * (tris.mean(axis=1) - tris.reshape(-1, 3).mean(axis=0)), axis=1) < 0
    out = tris.copy()
    out[inside] = tris[inside][:, [0, 2, 1]]
    return out


#: Triangle soups (F, 3, 3) per primitive kind, in the unit cube, wound counter-clockwise seen from outside
#: (normal (b - a) x (c - a) outwards; kept by positive scaling and proper rotations, so back faces can be culled).
TEMPLATES = {k: _outward(t) for k, t in ((BOX, _box_template()), (FRUSTUM, _frustum_template()),
                                         (SPHERE, _sphere_template()), (WEDGE, _wedge_template()))}


def _uv_axes(tris: np.ndarray) -> np.ndarray:
    """Per template triangle, the two local axes used as texture coordinates (planar by dominant normal)."""
    n = np.abs(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]))
    dom = np.argmax(n, axis=1)
    table = np.array([[2, 1], [0, 2], [0, 1]])  # normal x -> (z, y); y -> (x, z); z -> (x, y)
    return table[dom]


_UV_AXES = {k: _uv_axes(t) for k, t in TEMPLATES.items()}
_EYE = np.eye(3)
_EYE.flags.writeable = False
_TOP = {k: t[..., 1] < -0.25 for k, t in TEMPLATES.items()}


@dataclass
class Parts:
    """A growing list of parts of one object (or of scenery); see the module docstring for frames."""

    kind: list[int] = field(default_factory=list)
    center: list[np.ndarray] = field(default_factory=list)
    size: list[np.ndarray] = field(default_factory=list)
    rot: list[np.ndarray] = field(default_factory=list)
    color: list[np.ndarray] = field(default_factory=list)
    pattern: list[int] = field(default_factory=list)
    ratio: list[float] = field(default_factory=list)

    def add(
        self,
        kind: int,
        center: object,
        size: object,
        color: object,
        rot: np.ndarray | None = None,
        pattern: int = PLAIN,
        ratio: float = 1.0,
    ) -> None:
        """Append a part: ``center`` (3,) m, ``size`` (3,) x/y/z extents m, ``color`` (3,) RGB in [0, 1]."""
        self.kind.append(kind)
        self.center.append(np.asarray(center, dtype=np.float64))
        self.size.append(np.maximum(np.asarray(size, dtype=np.float64), 1e-3))
        self.rot.append(_EYE if rot is None else np.asarray(rot, dtype=np.float64))
        self.color.append(np.minimum(np.maximum(np.asarray(color, dtype=np.float64), 0.0), 1.0))
        self.pattern.append(pattern)
        self.ratio.append(ratio)

    def extend(self, other: Parts) -> None:
        """Append all parts of ``other``."""
        for name in ("kind", "center", "size", "rot", "color", "pattern", "ratio"):
            getattr(self, name).extend(getattr(other, name))

    def __len__(self) -> int:
        return len(self.kind)


@dataclass
class Mesh:
    """A triangle soup: ``tris`` (T, 3, 3) m, ``uv`` (T, 3, 2) texture coordinates in m, ``color`` (T, 3) in [0, 1],
    ``pattern`` (T,) int8."""

    tris: np.ndarray
    uv: np.ndarray
    color: np.ndarray
    pattern: np.ndarray

    @staticmethod
    def concat(meshes: list[Mesh]) -> Mesh:
        """One mesh holding all triangles of ``meshes`` in order."""
        return Mesh(*(np.concatenate([getattr(m, k) for m in meshes]) for k in ("tris", "uv", "color", "pattern")))

    def transformed(self, R: np.ndarray, t: np.ndarray) -> Mesh:
        """The mesh with vertices mapped p -> R p + t."""
        return Mesh(self.tris @ R.T + t, self.uv, self.color, self.pattern)


def build_mesh(parts: Parts) -> Mesh:
    """Triangles of all parts, grouped by primitive kind (vectorised per kind)."""
    kinds = np.asarray(parts.kind)
    center, size = np.asarray(parts.center), np.asarray(parts.size)
    rot, color = np.asarray(parts.rot), np.asarray(parts.color)
    pattern, ratio = np.asarray(parts.pattern), np.asarray(parts.ratio)
    meshes = []
    for kind, tmpl in TEMPLATES.items():
        sel = np.flatnonzero(kinds == kind)
        if sel.size == 0:
            continue
        local = np.broadcast_to(tmpl, (sel.size,) + tmpl.shape).copy()  # (n, F, 3, 3)
        if kind == FRUSTUM:
            top = _TOP[kind][None]
            r = ratio[sel][:, None, None]
            local[..., 0] = np.where(top, local[..., 0] * r, local[..., 0])
            local[..., 2] = np.where(top, local[..., 2] * r, local[..., 2])
        local *= size[sel][:, None, None, :]
        axes = _UV_AXES[kind]  # (F, 2)
        f = tmpl.shape[0]
        uv = local[:, np.arange(f)[:, None, None], np.arange(3)[None, :, None], axes[:, None, :]]  # (n, F, 3, 2)
        world = np.einsum("nij,nfkj->nfki", rot[sel], local) + center[sel][:, None, None, :]
        meshes.append(
            Mesh(
                tris=world.reshape(-1, 3, 3),
                uv=uv.reshape(-1, 3, 2),
                color=np.repeat(color[sel], f, axis=0),
                pattern=np.repeat(pattern[sel], f).astype(np.int8),
            )
        )
    return Mesh.concat(meshes)


def rot_x(a: float) -> np.ndarray:
    """Rotation by angle ``a`` (rad) about the x axis."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation by angle ``a`` (rad) about the y axis (yaw: y is the vertical)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation by angle ``a`` (rad) about the z axis."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
