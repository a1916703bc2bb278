"""The records a synthetic scene is made of, shared by the indoor (:mod:`catfree3d.synth.scene`) and street
(:mod:`catfree3d.synth.outdoor`) engines and read by the renderer: the camera, the annotated objects and the scene.
World frame: metres, Y pointing down (gravity), as each engine documents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from catfree3d.synth.look import Look
from catfree3d.synth.shapes import Mesh, Parts, build_mesh


@dataclass
class Camera:
    """Pinhole camera: ``K`` (3, 3), world-to-camera ``R_cw`` (3, 3) / ``t_cw`` (3,), image size in pixels."""

    K: np.ndarray
    R_cw: np.ndarray
    t_cw: np.ndarray
    width: int
    height: int

    @property
    def position(self) -> np.ndarray:
        """Camera centre (3,) in the world frame."""
        return -self.R_cw.T @ self.t_cw


@dataclass
class SceneObject:
    """An annotated object: category, symmetry flag, mesh in its own frame (centred on its tight box), dims
    [w, h, l] m, and its pose in the world."""

    category: str
    symmetric: bool
    mesh: Mesh
    dims: np.ndarray
    R_wo: np.ndarray
    t_wo: np.ndarray


@dataclass
class Scene:
    """Camera, annotated objects, unannotated scenery (room + clutter, world frame), lights (unit vectors towards
    the lights, world frame, with their strengths) and the ambient level; optionally a sky (horizon and zenith RGB
    in [0, 1], drawn where nothing is hit), a photo :class:`Look` applied to the image, and the family name
    (``"indoor"``, ``"indoor_dense"`` or ``"outdoor"``)."""

    camera: Camera
    objects: list[SceneObject]
    scenery: Mesh
    lights: list[tuple[np.ndarray, float]]
    ambient: float
    sky: tuple[np.ndarray, np.ndarray] | None = None
    look: Look | None = None
    kind: str = "indoor"


def centred_mesh(parts: Parts) -> tuple[Mesh, np.ndarray]:
    """The mesh of ``parts`` moved so its tight axis-aligned box is centred at 0, and dims [w, h, l] of that box."""
    mesh = build_mesh(parts)
    v = mesh.tris.reshape(-1, 3)
    lo, hi = v.min(axis=0), v.max(axis=0)
    mesh.tris = mesh.tris - (lo + hi) / 2.0
    ext = hi - lo
    return mesh, np.array([ext[2], ext[1], ext[0]])
