"""Rendering a :class:`~catfree3d.synth.scene.Scene` and computing its exact Omni3D ground truth.

Per annotated object: the 3D box (tight box of its mesh in its own frame) in the camera frame, ``bbox2D_proj`` /
``bbox2D_trunc`` of the near-clipped box (:func:`catfree3d.runtime.geometry.box_to_2d`), ``bbox2D_tight`` from
the visible pixels, ``visibility`` = visible pixels / pixels of the object drawn alone (both inside the image),
``truncation`` = 1 - area(bbox2D_trunc) / area(bbox2D_proj). Objects with fewer than ``MIN_PIXELS`` visible
pixels or a visible box under ``MIN_SIDE`` pixels are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from catfree3d.runtime.geometry import box_corners, box_to_2d
from catfree3d.synth import raster
from catfree3d.synth.look import develop
from catfree3d.synth.world import Scene

#: Near clipping plane (m) of the rasteriser and of the projected boxes.
NEAR = 0.05
#: Objects with fewer visible pixels, or a visible box side shorter than MIN_SIDE pixels, are dropped.
MIN_PIXELS = 30
MIN_SIDE = 4.0
#: Pattern period (m) and contrast, indexed by pattern id: PLAIN, CHECKER, STRIPES, GRAIN, TILES, WINDOWS.
_PERIOD = np.array([1.0, 0.5, 0.12, 0.08, 0.45, 3.0])
_CONTRAST = np.array([0.0, 0.25, 0.12, 0.18, 0.35, 0.6])


@dataclass
class ObjectGT:
    """Exact ground truth of one annotated object (camera frame, metres, pixels)."""

    category: str
    symmetric: bool
    center: np.ndarray
    dims: np.ndarray
    R: np.ndarray
    corners: np.ndarray
    bbox2D_tight: np.ndarray
    bbox2D_proj: np.ndarray
    bbox2D_trunc: np.ndarray
    visibility: float
    truncation: float
    mesh_cam: np.ndarray  # (T, 3, 3) the object's triangles in the camera frame (not written to disk)


@dataclass
class Rendered:
    """An image (H, W, 3) uint8 RGB, its depth (H, W) float32 camera z in m, and the kept objects' ground truth."""

    image: np.ndarray
    depth: np.ndarray
    objects: list[ObjectGT]


def _lighting(tris_world: np.ndarray, scene: Scene) -> np.ndarray:
    """Flat Lambert factor per triangle; normals turned towards the camera (visible sides of closed meshes)."""
    n = np.cross(tris_world[:, 1] - tris_world[:, 0], tris_world[:, 2] - tris_world[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    to_cam = scene.camera.position - tris_world.mean(axis=1)
    n *= np.where(np.sum(n * to_cam, axis=1) < 0, -1.0, 1.0)[:, None]
    light = np.full(len(n), scene.ambient)
    for direction, strength in scene.lights:
        light += strength * np.clip(n @ direction, 0.0, None)
    return light


def _area(box: np.ndarray) -> float:
    return max(box[2] - box[0], 0.0) * max(box[3] - box[1], 0.0)


def _front_facing(tris_cam: np.ndarray) -> np.ndarray:
    """(T,) bool: triangles whose outward normal faces the camera (at the origin); closed meshes need no others."""
    n = np.cross(tris_cam[:, 1] - tris_cam[:, 0], tris_cam[:, 2] - tris_cam[:, 0])
    return np.sum(n * tris_cam[:, 0], axis=1) < 0


def _sky(scene: Scene, image: np.ndarray, empty: np.ndarray) -> None:
    """Paint the sky gradient (horizon colour to zenith colour by the elevation of each pixel's ray) into the
    ``empty`` (H, W) pixels of ``image`` (H, W, 3) uint8, in place."""
    cam = scene.camera
    ys, xs = np.nonzero(empty)
    rays = np.linalg.inv(cam.K) @ np.stack([xs, ys, np.ones_like(xs)]).astype(np.float64)
    d = cam.R_cw.T @ rays  # world directions (Y down)
    elev = np.clip(-d[1] / np.linalg.norm(d, axis=0), 0.0, 1.0) ** 0.6
    hor, zen = scene.sky
    rgb = hor[None] * (1.0 - elev[:, None]) + zen[None] * elev[:, None]
    image[ys, xs] = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)


def render_scene(scene: Scene) -> Rendered:
    """Rasterise the scene and compute every kept object's ground truth (with the scene's sky and photo look,
    where it has them)."""
    cam = scene.camera
    W, H = cam.width, cam.height
    world = [o.mesh.transformed(o.R_wo, o.t_wo) for o in scene.objects]
    counts = np.array([len(m.tris) for m in world], dtype=np.int64)
    tris_w = np.concatenate([m.tris for m in world] + [scene.scenery.tris])
    uv = np.concatenate([m.uv for m in world] + [scene.scenery.uv])
    col = np.concatenate([m.color for m in world] + [scene.scenery.color])
    pat = np.concatenate([m.pattern for m in world] + [scene.scenery.pattern])
    n_obj = len(world)
    tri_obj = np.concatenate([np.repeat(np.arange(n_obj, dtype=np.int32), counts),
                              np.full(len(scene.scenery.tris), -1, dtype=np.int32)])
    tris_c = tris_w @ cam.R_cw.T + cam.t_cw
    front = _front_facing(tris_c)
    zbuf, tri_id, bary = raster.render_depth(tris_c[front], cam.K, W, H, NEAR)
    keep = np.flatnonzero(front)
    tri_id = np.where(tri_id >= 0, keep[np.maximum(tri_id, 0)], -1).astype(np.int32)
    image = raster.shade(tri_id, bary, uv, col, pat, _PERIOD[pat], _CONTRAST[pat], _lighting(tris_w, scene),
                         np.zeros(3, dtype=np.uint8))
    if scene.sky is not None and np.any(tri_id < 0):
        _sky(scene, image, tri_id < 0)
    if scene.look is not None:
        image = develop(image, scene.look)
    n_obj_tris = int(counts.sum())
    vis_px, tight = raster.visible_stats(tri_id, tri_obj, n_obj)
    obj_front = front[:n_obj_tris]
    full_px = raster.coverage(tris_c[:n_obj_tris][obj_front], tri_obj[:n_obj_tris][obj_front], n_obj, cam.K, W, H,
                              NEAR)
    starts = np.concatenate([[0], np.cumsum(counts)])
    objects = []
    for i, o in enumerate(scene.objects):
        center = cam.R_cw @ o.t_wo + cam.t_cw
        R = cam.R_cw @ o.R_wo
        corners = box_corners(center, o.dims, R)
        proj, trunc = box_to_2d(corners, cam.K, np.array([W, H]), near=NEAR)
        box = tight[i]
        if vis_px[i] < MIN_PIXELS or center[2] <= NEAR or not np.all(np.isfinite(proj)):
            continue
        if box[2] - box[0] < MIN_SIDE or box[3] - box[1] < MIN_SIDE:
            continue
        truncation = float(np.clip(1.0 - _area(trunc) / max(_area(proj), 1e-9), 0.0, 1.0))
        objects.append(ObjectGT(
            category=o.category, symmetric=o.symmetric, center=center, dims=o.dims.copy(), R=R, corners=corners,
            bbox2D_tight=box.copy(), bbox2D_proj=proj, bbox2D_trunc=trunc,
            visibility=float(min(vis_px[i] / max(full_px[i], 1), 1.0)), truncation=truncation,
            mesh_cam=tris_c[starts[i]:starts[i + 1]],
        ))
    return Rendered(image=image, depth=zbuf, objects=objects)
