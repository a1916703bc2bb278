"""3D box metrics of the paper (Sec. 4 and supplementary): IoU3D, GIoU3D, NHD and the corner Chamfer L1.

Every function takes box corners in the Omni3D vertex order (see :mod:`catfree3d.runtime.geometry`), in metres in
any common frame, shape (..., 8, 3), and works elementwise over the broadcast leading shape of its two arguments.

IoU and GIoU are exact for arbitrarily rotated boxes. The corners are first fitted by a true box (centre, an
orthonormal frame, half extents); corners that are not within ``1e-4`` of the box diagonal plus 1e-6 m (the rounding
of files written with 6 decimals) plus the input dtype's rounding of a box in Omni3D order, flat boxes and non-finite input are *invalid*: IoU 0 and GIoU -1, never an
error (a degenerate prediction counts as a miss, as in Omni3D's evaluation). Each pair is computed relative to the
first box's centre and in units of the pair's size, so boxes far from the origin lose no precision.

The intersection A ∩ B of two boxes is a convex polyhedron whose vertices lie among a fixed set of 48 candidates:
the ends of the 12 edges of each box clipped to the other box (Liang-Barsky; this covers the corners of one box
inside the other and every edge crossing a face). Its volume is the sum over the 12 face planes of
area(face polygon) * distance(interior point, plane) / 3, each face polygon made of the candidates on that plane,
ordered by angle around their centroid (shoelace area). A face plane of B that coincides with a face plane of A
with the same normal is dropped so the shared face is counted once. Vectorised over pairs, numpy only.
"""

from __future__ import annotations

import numpy as np

from catfree3d.errors import InputError
from catfree3d.runtime.geometry import BOX_EDGES, CORNER_SIGNS

#: Relative corner tolerance (of the box diagonal) within which corners count as a box.
BOX_TOLERANCE = 1e-4
#: Absolute corner tolerance in metres: annotation files round coordinates to 6 decimals.
BOX_TOLERANCE_ABS = 1e-6
#: Geometric tolerance of the intersection kernel, in units of the pair's largest half diagonal.
_TOL = 1e-12
#: Face planes of the two boxes closer than this (same units) are one plane (shared faces counted once).
_MERGE = 1e-8
#: Pairs per vectorised chunk (bounds the temporary memory to a few tens of MB).
_CHUNK = 2048

# Face planes in the order (axis, sign): (x,-) (x,+) (y,-) (y,+) (z,-) (z,+).
_FACE_AXIS = np.array([0, 0, 1, 1, 2, 2])
_FACE_SIGN = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0])


def _polygon_candidates() -> np.ndarray:
    """Index table (12, 32) into the 48 candidate vertices of a pair: those that can lie on each face plane.

    Candidates: [0, 24) the two ends (2 e, 2 e + 1) of edge e of A clipped to B, [24, 48) the same for B clipped
    to A. Planes 0-5 are A's, 6-11 B's. A vertex of the intersection on a face of A ends the clipped part of an
    edge of A in that face (8 candidates) or of an edge of B crossing it (24, kept where they lie on the plane).
    """
    table = []
    for own, other in ((0, 24), (24, 0)):
        for f in range(6):
            j, s = _FACE_AXIS[f], _FACE_SIGN[f]
            in_face = [e for e, (p, q) in enumerate(BOX_EDGES) if CORNER_SIGNS[p, j] == s and CORNER_SIGNS[q, j] == s]
            table.append([own + 2 * e + k for e in in_face for k in (0, 1)] + list(range(other, other + 24)))
    return np.array(table)


_POLY_IDX = _polygon_candidates()
#: The two in-plane coordinates of each face plane, as columns of the (P, 48, 6) frame coordinates.
_PLANE_COLS = np.array([[(a + 1) % 3 + 3 * box, (a + 2) % 3 + 3 * box] for box in (0, 1) for a in _FACE_AXIS])


def _fit_boxes(corners: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fit boxes to corners (P, 8, 3): centre (P, 3), orthonormal axes U (P, 3, 3) (columns), half extents h (P, 3).

    Returns also ``valid`` (P,): finite corners within tolerance of a non-flat box in Omni3D corner order.
    ``eps`` is the rounding unit of the input dtype.
    """
    finite = np.isfinite(corners).all(axis=(-1, -2))
    pts = np.where(finite[:, None, None], corners, 0.0)
    center = pts.mean(axis=1)
    local = pts - center[:, None, :]
    M = np.einsum("pki,kj->pij", local, CORNER_SIGNS) / 8.0  # columns: axis_j * h_j
    W, _, Vt = np.linalg.svd(M)
    U = W @ Vt  # nearest orthogonal matrix (polar factor)
    half = np.einsum("pij,pij->pj", U, M)
    refit = np.einsum("pij,pkj->pki", U, CORNER_SIGNS * half[:, None, :])
    diag = 2.0 * np.linalg.norm(half, axis=-1)
    tol = BOX_TOLERANCE * diag + BOX_TOLERANCE_ABS + 16.0 * eps * np.abs(pts).max(axis=(-1, -2))
    residual = np.abs(refit - local).max(axis=(-1, -2))
    flat = half.min(axis=-1) <= 1e-9 * np.abs(half).max(axis=-1)
    valid = finite & (residual <= tol) & ~flat
    return center, U, np.abs(half), valid


def _planes(center: np.ndarray, U: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward face planes n . x <= d of boxes: normals (P, 6, 3) and offsets (P, 6), face order (axis, sign)."""
    normals = np.swapaxes(U, -1, -2)[:, _FACE_AXIS] * _FACE_SIGN[:, None]
    offsets = (normals @ center[:, :, None])[..., 0] + half[:, _FACE_AXIS]
    return normals, offsets


def _clip_edges(corners: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clip the 12 edges of boxes (corners (P, 8, 3)) to other boxes (planes (P, 6, 3), (P, 6)) grown by the tolerance.

    Liang-Barsky: returns the ends of the clipped segments (P, 24, 3) (ends 2 e, 2 e + 1 of edge e) and whether
    each edge meets the other box (P, 24).
    """
    dist = corners @ np.swapaxes(normals, 1, 2) - (offsets + _TOL)[:, None, :]  # (P, 8, 6)
    d0, d1 = dist[:, BOX_EDGES[:, 0]], dist[:, BOX_EDGES[:, 1]]  # (P, 12, 6)
    slope = d1 - d0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -d0 / slope
    t_in = np.maximum(np.where(slope < 0, t, -np.inf).max(axis=-1), 0.0)
    t_out = np.minimum(np.where(slope > 0, t, np.inf).min(axis=-1), 1.0)
    hit = (t_in <= t_out) & ~((slope == 0) & (d0 > 0)).any(axis=-1)
    p0, p1 = corners[:, BOX_EDGES[:, 0]], corners[:, BOX_EDGES[:, 1]]
    ends = p0[:, :, None, :] + np.stack([t_in, t_out], axis=-1)[..., None] * (p1 - p0)[:, :, None, :]
    n = len(corners)
    return ends.reshape(n, 24, 3), np.repeat(hit, 2, axis=1)


def _intersection_volume(
    ca: np.ndarray, Ua: np.ndarray, ha: np.ndarray, cb: np.ndarray, Ub: np.ndarray, hb: np.ndarray
) -> np.ndarray:
    """Exact volume (P,) of the intersection of box pairs given as (centre, axes, half extents), same units."""
    corners_a = ca[:, None, :] + (CORNER_SIGNS * ha[:, None, :]) @ np.swapaxes(Ua, 1, 2)
    corners_b = cb[:, None, :] + (CORNER_SIGNS * hb[:, None, :]) @ np.swapaxes(Ub, 1, 2)
    na, da = _planes(ca, Ua, ha)
    nb, db = _planes(cb, Ub, hb)
    # A face plane of B that coincides with one of A (same normal, within _MERGE) would count the shared face
    # twice: B's plane is dropped, and A's edges are clipped by A's own plane in its place.
    same = (np.abs(na[:, :, None, :] - nb[:, None, :, :]).max(axis=-1) <= _MERGE) & (
        np.abs(da[:, :, None] - db[:, None, :]) <= _MERGE
    )  # (P, f of A, g of B)
    merged_b = same.any(axis=1)
    partner = same.argmax(axis=1)  # (P, 6): the plane of A that plane g of B merges into
    nb_clip = np.where(merged_b[..., None], np.take_along_axis(na, partner[..., None], axis=1), nb)
    db_clip = np.where(merged_b, np.take_along_axis(da, partner, axis=1), db)
    ends_a, hit_a = _clip_edges(corners_a, nb_clip, db_clip)
    ends_b, hit_b = _clip_edges(corners_b, na, da)
    points = np.concatenate([ends_a, ends_b], axis=1)  # (P, 48, 3)
    valid = np.concatenate([hit_a, hit_b], axis=1)

    # Which candidates of the other box lie on each plane (those of the plane's own box do by construction).
    d_ba = np.abs(na @ np.swapaxes(ends_b, 1, 2) - da[:, :, None])  # (P, 6, 24): ends of B's edges, A's planes
    d_ab = np.abs(nb @ np.swapaxes(ends_a, 1, 2) - db[:, :, None])
    tol_a = np.where(same.any(axis=2), 4.0 * _MERGE, 2.0 * _TOL)  # a merged plane also takes its twin's points
    mask = valid[:, _POLY_IDX]  # (P, 12, 32)
    mask[:, :6, 8:] &= d_ba <= tol_a[..., None]
    mask[:, 6:, 8:] &= (d_ab <= 2.0 * _TOL) & ~merged_b[..., None]
    mask[:, 6:, :8] &= ~merged_b[..., None]
    normals = np.concatenate([na, nb], axis=1)  # (P, 12, 3)
    offsets = np.concatenate([da, db], axis=1)

    # Face polygons: only (pair, plane) rows with 3 or more candidates have an area.
    count = mask.sum(axis=-1)  # (P, 12)
    pi, fi = np.nonzero(count >= 3)
    m = mask[pi, fi]  # (R, 32)
    # In-plane coordinates: two coordinates in the frame of the plane's box.
    frame = np.concatenate([(points - ca[:, None, :]) @ Ua, (points - cb[:, None, :]) @ Ub], axis=-1)  # (P, 48, 6)
    cand = _POLY_IDX[fi]
    z = frame[pi[:, None], cand, _PLANE_COLS[fi, :1]] + 1j * frame[pi[:, None], cand, _PLANE_COLS[fi, 1:]]
    z -= (z * m).sum(axis=-1, keepdims=True) / count[pi, fi][:, None]  # (R, 32), from the candidates' centroid
    # Pseudo-angle, monotonic in the argument of z, in (-2, 2]; invalid points sort last.
    x, y = z.real, z.imag
    l1 = np.abs(x) + np.abs(y)
    with np.errstate(divide="ignore", invalid="ignore"):
        angle = np.where(m, np.copysign(1.0 - np.where(l1 > 0, x / l1, 1.0), y), 9.0)
    order = np.argsort(angle, axis=-1)
    z, m = np.take_along_axis(z, order, axis=1), np.take_along_axis(m, order, axis=1)
    z = np.where(m, z, z[:, :1])  # pad with the first vertex: closes the polygon
    twice = (np.conj(z) * np.roll(z, -1, axis=1)).imag.sum(axis=-1)  # shoelace: sum of cross products
    area = np.zeros(count.shape)
    area[pi, fi] = 0.5 * np.abs(twice)

    n_valid = valid.sum(axis=1)
    interior = (points * valid[..., None]).sum(axis=1) / np.maximum(n_valid, 1)[:, None]
    height = offsets - (normals @ interior[:, :, None])[..., 0]
    volume = (area * height).sum(axis=1) / 3.0
    return np.where(n_valid >= 4, np.maximum(volume, 0.0), 0.0)


def _eps(x: np.ndarray) -> float:
    return float(np.finfo(x.dtype).eps) if np.issubdtype(x.dtype, np.floating) else float(np.finfo(np.float64).eps)


def _pair_iou(fit_a: tuple, fit_b: tuple, ia: np.ndarray, ib: np.ndarray) -> np.ndarray:
    """IoU (P,) of the box pairs (fit_a[ia], fit_b[ib]) of fitted boxes (centre, U, half, valid); invalid gives 0."""
    ca, Ua, ha, va = fit_a
    cb, Ub, hb, vb = fit_b
    iou = np.zeros(len(ia))
    # Only pairs whose bounding spheres overlap can intersect.
    reach = np.linalg.norm(ha[ia], axis=-1) + np.linalg.norm(hb[ib], axis=-1)
    todo = np.flatnonzero(va[ia] & vb[ib] & (np.linalg.norm(cb[ib] - ca[ia], axis=-1) < reach))
    for start in range(0, len(todo), _CHUNK):
        k = todo[start : start + _CHUNK]
        i, j = ia[k], ib[k]
        scale = np.maximum(np.linalg.norm(ha[i], axis=-1), np.linalg.norm(hb[j], axis=-1))[:, None]
        inter = _intersection_volume(
            np.zeros((len(k), 3)), Ua[i], ha[i] / scale, (cb[j] - ca[i]) / scale, Ub[j], hb[j] / scale
        ) * scale[:, 0] ** 3
        union = 8.0 * ha[i].prod(axis=-1) + 8.0 * hb[j].prod(axis=-1) - inter
        iou[k] = np.clip(inter / union, 0.0, 1.0)
    return iou


def _as_pairs(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[int, ...], float]:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape[-2:] != (8, 3) or b.shape[-2:] != (8, 3):
        raise InputError(f"box corners must have shape (..., 8, 3), got {a.shape} and {b.shape}")
    eps = max(_eps(a), _eps(b))
    lead = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    a = np.broadcast_to(a, lead + (8, 3)).reshape(-1, 8, 3).astype(np.float64)
    b = np.broadcast_to(b, lead + (8, 3)).reshape(-1, 8, 3).astype(np.float64)
    return a, b, lead, eps


def iou_3d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact 3D IoU (...) of boxes with corners a, b (..., 8, 3) in metres; 0 where either box is invalid."""
    a, b, lead, eps = _as_pairs(a, b)
    every = np.arange(len(a))
    return _pair_iou(_fit_boxes(a, eps), _fit_boxes(b, eps), every, every).reshape(lead)


def pairwise_iou_3d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix (N, M) between boxes a (N, 8, 3) and b (M, 8, 3) (corners in metres); each box is fitted once."""
    a, b = np.asarray(a), np.asarray(b)
    if a.ndim != 3 or b.ndim != 3 or a.shape[1:] != (8, 3) or b.shape[1:] != (8, 3):
        raise InputError(f"pairwise_iou_3d takes (N, 8, 3) and (M, 8, 3) corners, got {a.shape} and {b.shape}")
    eps = max(_eps(a), _eps(b))
    fa = _fit_boxes(a.astype(np.float64), eps)
    fb = _fit_boxes(b.astype(np.float64), eps)
    iou = np.zeros((len(a), len(b)))
    reach = np.linalg.norm(fa[2], axis=-1)[:, None] + np.linalg.norm(fb[2], axis=-1)[None, :]
    near = np.linalg.norm(fa[0][:, None, :] - fb[0][None, :, :], axis=-1) < reach  # bounding spheres meet
    ia, ib = np.nonzero(near & fa[3][:, None] & fb[3][None, :])
    iou[ia, ib] = _pair_iou(fa, fb, ia, ib)
    return iou


def giou_3d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Generalised 3D IoU (...) in [-1, 1]: IoU - (V_hull - V_union) / V_hull, V_hull = hull of the 16 corners.

    a, b: corners (..., 8, 3) in metres; -1 where either box is invalid (see the module docstring).
    """
    from scipy.spatial import ConvexHull  # noqa: PLC0415 - scipy only for GIoU (eval extra)

    a, b, lead, eps = _as_pairs(a, b)
    fa, fb = _fit_boxes(a, eps), _fit_boxes(b, eps)
    iou = _pair_iou(fa, fb, np.arange(len(a)), np.arange(len(b)))
    (ca, Ua, ha, va), (cb, Ub, hb, vb) = fa, fb
    giou = np.full(len(a), -1.0)
    for i in np.flatnonzero(va & vb):
        scale = max(np.linalg.norm(ha[i]), np.linalg.norm(hb[i]))
        ka = np.einsum("ij,kj->ki", Ua[i], CORNER_SIGNS * ha[i]) / scale
        kb = (cb[i] - ca[i]) / scale + np.einsum("ij,kj->ki", Ub[i], CORNER_SIGNS * hb[i]) / scale
        hull = ConvexHull(np.concatenate([ka, kb])).volume * scale**3
        vol_a, vol_b = 8.0 * ha[i].prod(), 8.0 * hb[i].prod()
        union = (vol_a + vol_b) / (1.0 + iou[i])  # V_union = V_a + V_b - I and I = IoU * V_union
        giou[i] = iou[i] - (hull - union) / hull
    return giou.reshape(lead)


def nhd(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Normalised Hungarian Distance (...): mean corner distance under the optimal one-to-one matching / d_gt.

    pred, gt: corners (..., 8, 3) in metres (any corner order); d_gt is the GT box's space diagonal (its largest
    corner-to-corner distance). The mean over the 8 matched corners, not their sum (so a [1, 2, 3] m box
    shifted 0.1 m scores 0.1 / sqrt(14)). NaN where an input is not finite or the GT box has zero size.
    """
    from scipy.optimize import linear_sum_assignment  # noqa: PLC0415 - scipy only for NHD (eval extra)

    pred, gt, lead, _ = _as_pairs(pred, gt)
    cost = np.linalg.norm(pred[:, :, None, :] - gt[:, None, :, :], axis=-1)  # (P, 8, 8)
    diag = np.linalg.norm(gt[:, :, None, :] - gt[:, None, :, :], axis=-1).max(axis=(-1, -2))
    out = np.full(len(pred), np.nan)
    for i in np.flatnonzero(np.isfinite(cost).all(axis=(-1, -2)) & (diag > 0)):
        rows, cols = linear_sum_assignment(cost[i])
        out[i] = cost[i, rows, cols].mean() / diag[i]
    return out.reshape(lead)


def chamfer_l1(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Corner Chamfer distance (...) with L1 norms (paper supplementary): sum_a min_b |a-b|_1 + sum_b min_a |b-a|_1.

    a (..., K, 3), b (..., L, 3) points in metres (box corners: K = L = 8); result in metres.
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    d = np.abs(a[..., :, None, :] - b[..., None, :, :]).sum(axis=-1)  # (..., K, L)
    return d.min(axis=-1).sum(axis=-1) + d.min(axis=-2).sum(axis=-1)
