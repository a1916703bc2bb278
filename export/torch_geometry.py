"""Torch twins of the runtime geometry the training loss needs (differentiable, batched).

Same conventions as :mod:`catfree3d.runtime.geometry` (camera +x right, +y down, +z forward, metres; dims
[w, h, l] with l on local x, h on local y, w on local z; 6D = first two rows of R; allocentric rotation about the
ray through the projected centre) and :mod:`catfree3d.runtime.box_params` (the ``relative`` encoding). Tests keep
each twin equal to numpy. Prompts need no twin: training computes them with :mod:`catfree3d.runtime.prompts`.
"""

from __future__ import annotations

import torch

from catfree3d.runtime.geometry import CORNER_SIGNS

_EPS = 1e-12


def _normalize(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp(min=_EPS)


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """Gram-Schmidt decode (..., 6) -> (..., 3, 3) with rows b1, b2, b1 x b2 (first two rows of R)."""
    b1 = _normalize(d6[..., :3])
    a2 = d6[..., 3:6]
    b2 = _normalize(a2 - (b1 * a2).sum(dim=-1, keepdim=True) * b1)
    return torch.stack([b1, b2, torch.linalg.cross(b1, b2)], dim=-2)


def ray_rotation(uv: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """M (..., 3, 3) taking the optical axis onto the ray through pixels uv (..., 2); K broadcasts as (..., 3, 3).

    Rodrigues rotation by acos(o_z) about normalize([-o_y, o_x, 0]), o the unit ray; identity on the axis.
    """
    x = (uv[..., 0] - K[..., 0, 2]) / K[..., 0, 0]
    y = (uv[..., 1] - K[..., 1, 2]) / K[..., 1, 1]
    o = _normalize(torch.stack([x, y, torch.ones_like(x)], dim=-1))
    s = torch.sqrt((o[..., 0] ** 2 + o[..., 1] ** 2).clamp(min=_EPS * _EPS))  # sin(angle)
    c = o[..., 2]
    kx, ky = -o[..., 1] / s, o[..., 0] / s  # unit axis (kx, ky, 0)
    zero = torch.zeros_like(kx)
    skew = torch.stack([torch.stack([zero, zero, ky], -1), torch.stack([zero, zero, -kx], -1),
                        torch.stack([-ky, kx, zero], -1)], dim=-2)
    eye = torch.eye(3, dtype=uv.dtype, device=uv.device)
    return eye + s[..., None, None] * skew + (1.0 - c)[..., None, None] * (skew @ skew)


def box_corners(center: torch.Tensor, dims: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """Corners (..., 8, 3) from center (..., 3), dims (..., 3) [w, h, l] and R (..., 3, 3), Omni3D vertex order."""
    signs = torch.as_tensor(CORNER_SIGNS, dtype=center.dtype, device=center.device)
    half = torch.stack([dims[..., 2], dims[..., 1], dims[..., 0]], dim=-1) / 2.0
    local = signs * half[..., None, :]
    return local @ R.transpose(-1, -2) + center[..., None, :]


def reference_size(boxes: torch.Tensor, depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """r (N,) m = z sqrt(bw bh / (fx fy)) of boxes (N, 4) px at depth (N,) m with K (N, 3, 3) (box_params twin)."""
    bw = (boxes[:, 2] - boxes[:, 0]).clamp(min=1e-6)
    bh = (boxes[:, 3] - boxes[:, 1]).clamp(min=1e-6)
    return depth * torch.sqrt(bw * bh / (K[:, 0, 0] * K[:, 1, 1]))


def decode_corners(
    x0: torch.Tensor, boxes: torch.Tensor, depth: torch.Tensor, surface: torch.Tensor, K: torch.Tensor,
    image_size: torch.Tensor, log_dims_range: float, scale: float, min_dim: float,
) -> torch.Tensor:
    """Corners (N, P, 8, 3) of relative-encoded params x0 (N, P, 12) (runtime.box_params.decode + box_corners).

    boxes (N, 4) xyxy px and depth (N,) m are the prompts, surface (N,) 1.0 for surface depths (0.0: centre),
    K (N, 3, 3), image_size (N, 2) (W, H). Centre = z_c K^-1 [u, v, 1] with z_c = max(z + surface dz r, z / 2).
    """
    x = x0 / scale
    wh = image_size[:, None, :]
    uv = (x[..., 0:2] + 1.0) / 2.0 * wh
    r = reference_size(boxes, depth, K)[:, None]
    dims = (r[..., None] * torch.exp((x[..., 2:5] * log_dims_range).clamp(-30.0, 30.0))).clamp(min=min_dim)
    Kb = K[:, None]
    R = ray_rotation(uv, Kb) @ rotation_6d_to_matrix(x[..., 5:11])
    z = depth[:, None]
    z = torch.maximum(z + surface[:, None] * x[..., 11] * r, 0.5 * z)
    cx = (uv[..., 0] - Kb[..., 0, 2]) / Kb[..., 0, 0] * z
    cy = (uv[..., 1] - Kb[..., 1, 2]) / Kb[..., 1, 1] * z
    center = torch.stack([cx, cy, z], dim=-1)
    return box_corners(center, dims, R)


def chamfer_l1(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Chamfer L1 (...) between corner sets a, b (..., 8, 3): sum of min L1 distances a->b plus b->a (paper supp.)."""
    d = (a[..., :, None, :] - b[..., None, :, :]).abs().sum(dim=-1)  # (..., 8, 8)
    return d.min(dim=-1).values.sum(dim=-1) + d.min(dim=-2).values.sum(dim=-1)
