"""A numba z-buffer triangle rasteriser with near-plane clipping, deferred shading and per-object pixel stats.

Triangles are in the camera frame (metres, +x right, +y down, +z forward); a pixel (x, y) is covered when its
centre (integer coordinates, OpenCV convention) lies inside the projected triangle. Depth and texture
coordinates are interpolated perspective-correctly; the depth buffer holds camera z (m). Triangles are clipped at
the plane z = near before projection, so nothing behind the camera is ever projected.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from catfree3d.synth.shapes import CHECKER, GRAIN, STRIPES, TILES, WINDOWS

_MODE_DEPTH, _MODE_COVER = 0, 1


@nb.njit(cache=True, inline="always")
def _edge(ax: float, ay: float, bx: float, by: float, px: float, py: float) -> float:
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


@nb.njit(cache=True)
def _raster(tris, K, width, height, near, mode, zbuf, tri_id, bary, owner, stamp, counts):
    """Shared loop: mode 0 = z-buffer (zbuf, tri_id, bary); mode 1 = per-owner coverage counts (stamp, counts)."""
    fx, sk, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    poly = np.empty((4, 3))
    pb = np.empty((4, 3))
    sx = np.empty(4)
    sy = np.empty(4)
    for t in range(tris.shape[0]):
        n = 0
        for i in range(3):  # Sutherland-Hodgman against z >= near, carrying barycentrics of the original triangle
            j = (i + 1) % 3
            za, zb = tris[t, i, 2], tris[t, j, 2]
            if za >= near:
                for k in range(3):
                    poly[n, k] = tris[t, i, k]
                    pb[n, k] = 1.0 if k == i else 0.0
                n += 1
            if (za >= near) != (zb >= near):
                s = (near - za) / (zb - za)
                for k in range(3):
                    poly[n, k] = tris[t, i, k] + s * (tris[t, j, k] - tris[t, i, k])
                    pb[n, k] = (1.0 - s if k == i else 0.0) + (s if k == j else 0.0)
                n += 1
        if n < 3:
            continue
        for i in range(n):
            iz = 1.0 / poly[i, 2]
            sx[i] = (fx * poly[i, 0] + sk * poly[i, 1]) * iz + cx
            sy[i] = fy * poly[i, 1] * iz + cy
        for f in range(1, n - 1):  # fan triangulation of the clipped polygon
            a, b, c = 0, f, f + 1
            area = _edge(sx[a], sy[a], sx[b], sy[b], sx[c], sy[c])
            if abs(area) < 1e-12:
                continue
            x0 = max(0, int(np.ceil(min(sx[a], sx[b], sx[c]))))
            x1 = min(width - 1, int(np.floor(max(sx[a], sx[b], sx[c]))))
            y0 = max(0, int(np.ceil(min(sy[a], sy[b], sy[c]))))
            y1 = min(height - 1, int(np.floor(max(sy[a], sy[b], sy[c]))))
            inv = 1.0 / area
            iza, izb, izc = 1.0 / poly[a, 2], 1.0 / poly[b, 2], 1.0 / poly[c, 2]
            # normalised edge functions w = A * px + B * py + C (w_a, w_b; w_c = 1 - w_a - w_b)
            aa, ba = -(sy[c] - sy[b]) * inv, (sx[c] - sx[b]) * inv
            ca = -(aa * sx[b] + ba * sy[b])
            ab, bb = -(sy[a] - sy[c]) * inv, (sx[a] - sx[c]) * inv
            cb = -(ab * sx[c] + bb * sy[c])
            for py in range(y0, y1 + 1):
                # the span of px where w_a, w_b, w_c >= 0 on this row, solved per edge
                lo, hi = float(x0), float(x1)
                ra, rb = ba * py + ca, bb * py + cb
                empty = False
                for slope, off in ((aa, ra), (ab, rb), (-aa - ab, 1.0 - ra - rb)):
                    if slope > 1e-15:
                        lo = max(lo, -off / slope)
                    elif slope < -1e-15:
                        hi = min(hi, -off / slope)
                    elif off < 0.0:
                        empty = True
                if empty or lo > hi:
                    continue
                for px in range(int(np.ceil(lo)), int(np.floor(hi)) + 1):
                    wa = aa * px + ra
                    wb = ab * px + rb
                    wc = 1.0 - wa - wb
                    if wa < -1e-9 or wb < -1e-9 or wc < -1e-9:
                        continue
                    if mode == _MODE_COVER:
                        o = owner[t]
                        if stamp[py, px] != o:
                            stamp[py, px] = o
                            counts[o] += 1
                        continue
                    iz = wa * iza + wb * izb + wc * izc
                    z = 1.0 / iz
                    if z < zbuf[py, px]:
                        zbuf[py, px] = z
                        tri_id[py, px] = t
                        ka, kb, kc = wa * iza * z, wb * izb * z, wc * izc * z
                        bary[py, px, 0] = ka * pb[a, 0] + kb * pb[b, 0] + kc * pb[c, 0]
                        bary[py, px, 1] = ka * pb[a, 1] + kb * pb[b, 1] + kc * pb[c, 1]


def render_depth(tris: np.ndarray, K: np.ndarray, width: int, height: int, near: float):
    """Z-buffer pass. Returns ``zbuf`` (H, W) float32 camera z in m (inf where empty), ``tri_id`` (H, W) int32
    (index of the visible triangle, -1 where empty) and ``bary`` (H, W, 2) float32 barycentrics of vertices 0, 1."""
    zbuf = np.full((height, width), np.inf, dtype=np.float32)
    tri_id = np.full((height, width), -1, dtype=np.int32)
    bary = np.zeros((height, width, 2), dtype=np.float32)
    dummy_i = np.zeros(1, dtype=np.int32)
    _raster(np.ascontiguousarray(tris, dtype=np.float64), np.asarray(K, dtype=np.float64), width, height, near,
            _MODE_DEPTH, zbuf, tri_id, bary, dummy_i, np.zeros((1, 1), dtype=np.int32), np.zeros(1, dtype=np.int64))
    return zbuf, tri_id, bary


def coverage(tris: np.ndarray, owner: np.ndarray, n_owners: int, K: np.ndarray, width: int, height: int,
             near: float) -> np.ndarray:
    """In-image pixel count (n_owners,) of each owner's silhouette drawn alone (occlusion ignored).

    ``owner`` (T,) int32 in [0, n_owners) must be grouped (all triangles of an owner consecutive)."""
    stamp = np.full((height, width), -1, dtype=np.int32)
    counts = np.zeros(n_owners, dtype=np.int64)
    _raster(np.ascontiguousarray(tris, dtype=np.float64), np.asarray(K, dtype=np.float64), width, height, near,
            _MODE_COVER, np.zeros((1, 1), dtype=np.float32), np.zeros((1, 1), dtype=np.int32),
            np.zeros((1, 1, 2), dtype=np.float32), np.ascontiguousarray(owner, dtype=np.int32), stamp, counts)
    return counts


@nb.njit(cache=True)
def _pattern(kind, u, v, s):
    """Mix weight in [0, 1] towards the darker second colour for a surface pattern at texture coords (u, v) m."""
    if kind == CHECKER:
        return 1.0 if (np.floor(u / s) + np.floor(v / s)) % 2.0 == 0.0 else 0.0
    if kind == STRIPES:
        return 1.0 if np.floor(u / s) % 2.0 == 0.0 else 0.0
    if kind == GRAIN:
        return 0.5 + 0.5 * np.sin(6.2832 * v / s + 2.5 * np.sin(u * 9.0 / s))
    if kind == TILES:
        fu, fv = u / s - np.floor(u / s), v / s - np.floor(v / s)
        return 1.0 if fu < 0.04 or fv < 0.04 else 0.0
    if kind == WINDOWS:  # a grid of window panes (u across, v up the facade)
        fu, fv = u / s - np.floor(u / s), v / s - np.floor(v / s)
        return 1.0 if 0.22 < fu < 0.78 and 0.3 < fv < 0.78 else 0.0
    return 0.0


@nb.njit(cache=True)
def shade(tri_id, bary, uv, color, pattern, pscale, contrast, light, background):
    """Deferred shading into an (H, W, 3) uint8 RGB image.

    Per triangle: ``uv`` (T, 3, 2) m, ``color`` (T, 3) in [0, 1], ``pattern`` (T,) int8, ``pscale`` (T,) pattern
    period in m, ``contrast`` (T,) mix strength of the pattern, ``light`` (T,) flat lighting factor.
    """
    h, w = tri_id.shape
    out = np.empty((h, w, 3), dtype=np.uint8)
    for y in range(h):
        for x in range(w):
            t = tri_id[y, x]
            if t < 0:
                for k in range(3):
                    out[y, x, k] = background[k]
                continue
            b0, b1 = bary[y, x, 0], bary[y, x, 1]
            b2 = 1.0 - b0 - b1
            u = b0 * uv[t, 0, 0] + b1 * uv[t, 1, 0] + b2 * uv[t, 2, 0]
            v = b0 * uv[t, 0, 1] + b1 * uv[t, 1, 1] + b2 * uv[t, 2, 1]
            m = 1.0 - contrast[t] * _pattern(pattern[t], u, v, pscale[t])
            f = light[t] * m * 255.0
            for k in range(3):
                c = color[t, k] * f
                out[y, x, k] = 255 if c >= 255.0 else (0 if c <= 0.0 else np.uint8(c + 0.5))
    return out


@nb.njit(cache=True)
def visible_stats(tri_id, tri_obj, n_obj):
    """Visible pixel count (n,) and pixel-extent box (n, 4) xyxy (pixel edges, i.e. centre -/+ 0.5) per object.

    ``tri_obj`` (T,) maps triangles to objects (-1: not an annotated object). Boxes of unseen objects are NaN."""
    counts = np.zeros(n_obj, dtype=np.int64)
    box = np.empty((n_obj, 4))
    for i in range(n_obj):
        box[i, 0], box[i, 1], box[i, 2], box[i, 3] = np.inf, np.inf, -np.inf, -np.inf
    h, w = tri_id.shape
    for y in range(h):
        for x in range(w):
            t = tri_id[y, x]
            if t < 0:
                continue
            o = tri_obj[t]
            if o < 0:
                continue
            counts[o] += 1
            box[o, 0] = min(box[o, 0], x - 0.5)
            box[o, 1] = min(box[o, 1], y - 0.5)
            box[o, 2] = max(box[o, 2], x + 0.5)
            box[o, 3] = max(box[o, 3], y + 0.5)
    for i in range(n_obj):
        if counts[i] == 0:
            box[i, 0], box[i, 1], box[i, 2], box[i, 3] = np.nan, np.nan, np.nan, np.nan
    return counts, box
