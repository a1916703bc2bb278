"""Drawing 3D boxes over images (cv2): projected cuboid edges, the front face marked, a label per box."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from catfree3d.runtime.geometry import BOX_EDGES, FRONT_FACE

#: Near plane (m) at which edges and faces are clipped before projection.
NEAR = 0.05
#: Opacity of the filled front face.
FRONT_ALPHA = 0.3
#: Default colours (RGB), cycled over boxes.
PALETTE = (
    (230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
    (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128), (170, 110, 40),
)
_SHIFT = 4  # cv2 sub-pixel bits
_SCALE = 1 << _SHIFT


def _project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    p = points @ K.T
    return p[:, :2] / p[:, 2:3]


def _clip_polygon(poly: np.ndarray, near: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a 3D polygon (M, 3) to the half-space z >= near; returns (M', 3)."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out).reshape(-1, 3)


def _clip_segment(a: np.ndarray, b: np.ndarray, near: float) -> tuple[np.ndarray, np.ndarray] | None:
    if a[2] < near and b[2] < near:
        return None
    if a[2] < near or b[2] < near:
        t = (near - a[2]) / (b[2] - a[2])
        cut = a + t * (b - a)
        a, b = (cut, b) if a[2] < near else (a, cut)
    return a, b


def _fixed(uv: np.ndarray) -> np.ndarray:
    return np.round(np.clip(uv, -1e6, 1e6) * _SCALE).astype(np.int32)


def draw_boxes(
    image_rgb: np.ndarray,
    corners: np.ndarray,
    K: np.ndarray,
    labels: Sequence[str] | None = None,
    colors: Sequence[tuple[int, int, int]] | None = None,
    thickness: int = 2,
) -> np.ndarray:
    """A copy of ``image_rgb`` (H, W, 3) uint8 with the boxes ``corners`` (N, 8, 3) drawn over it.

    Corners are in the camera frame (m, Omni3D vertex order), ``K`` (3, 3) the intrinsics of the image. Edges and
    the front face (``geometry.FRONT_FACE``, the local +x face) are clipped at the plane z = ``NEAR`` before
    projection, so boxes crossing or behind the camera draw correctly (or not at all). The front face is filled
    translucently and crossed by its diagonals; ``labels[i]`` is written near the top of box i. ``colors`` are
    RGB triples (default: a palette cycled over boxes).
    """
    image = np.asarray(image_rgb)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image_rgb must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    corners = np.asarray(corners, dtype=np.float64).reshape(-1, 8, 3)
    K = np.asarray(K, dtype=np.float64)
    out = np.ascontiguousarray(image).copy()
    h, w = out.shape[:2]
    overlay = out.copy()
    for i, box in enumerate(corners):
        color = tuple(int(c) for c in (colors[i] if colors is not None else PALETTE[i % len(PALETTE)]))
        front = _clip_polygon(box[FRONT_FACE], NEAR)
        if len(front) >= 3:
            poly = _fixed(_project(front, K))
            cv2.fillPoly(overlay, [poly], color, lineType=cv2.LINE_AA, shift=_SHIFT)
    out = cv2.addWeighted(overlay, FRONT_ALPHA, out, 1.0 - FRONT_ALPHA, 0.0)
    for i, box in enumerate(corners):
        color = tuple(int(c) for c in (colors[i] if colors is not None else PALETTE[i % len(PALETTE)]))
        segments = [(box[a], box[b]) for a, b in BOX_EDGES]
        f = box[FRONT_FACE]
        segments += [(f[0], f[2]), (f[1], f[3])]  # the front face's diagonals
        top = None
        for a, b in segments:
            seg = _clip_segment(a, b, NEAR)
            if seg is None:
                continue
            uv = _project(np.stack(seg), K)
            p, q = _fixed(uv)
            cv2.line(out, tuple(int(v) for v in p), tuple(int(v) for v in q), color, thickness, cv2.LINE_AA, _SHIFT)
            lowest = uv[np.argmin(uv[:, 1])]
            if top is None or lowest[1] < top[1]:
                top = lowest
        if labels is not None and top is not None and labels[i]:
            _put_label(out, str(labels[i]), top, color, w, h)
    return out


def _put_label(image: np.ndarray, text: str, anchor: np.ndarray, color: tuple[int, int, int], w: int, h: int) -> None:
    font, scale, thick = cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    x = int(np.clip(anchor[0] - tw / 2, 0, max(w - tw - 2, 0)))
    y = int(np.clip(anchor[1] - 4, th + 2, h - base - 1))
    cv2.rectangle(image, (x - 1, y - th - 2), (x + tw + 1, y + base), color, -1)
    luminance = 0.299 * color[0] + 0.587 * color[1] + 0.114 * color[2]
    ink = (0, 0, 0) if luminance > 140 else (255, 255, 255)
    cv2.putText(image, text, (x, y), font, scale, ink, thick, cv2.LINE_AA)
