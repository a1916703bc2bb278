"""Torch twins of the runtime geometry the training loss needs (differentiable, batched).

Same conventions as :mod:`catfree3d.runtime.geometry` (camera +x right, +y down, +z forward, metres; dims
[w, h, l] with l on local x, h on local y, w on local z; 6D = first two rows of R; allocentric rotation about the
ray through the projected centre) and :mod:`catfree3d.runtime.prompts`. Tests keep each twin equal to numpy.
"""

from __future__ import annotations

import torch

from catfree3d.runtime.geometry import CORNER_SIGNS

_EPS = 1e-12


def make_prompt(boxes: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, image_size: torch.Tensor) -> torch.Tensor:
    """Prompt vectors (N, 9) from boxes (N, 4) xyxy px, depth (N,) m, K (N, 3, 3) and image_size (N, 2) = (W, H).

    Fields (original image frame): u2d, v2d, w2d, h2d, w3d, h3d, z, ray_x, ray_y (runtime.prompts.make_prompt).
    """
    W, H = image_size[:, 0], image_size[:, 1]
    fx, fy, cx0, cy0 = K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]
    cx = (boxes[:, 0] + boxes[:, 2]) / 2.0
    cy = (boxes[:, 1] + boxes[:, 3]) / 2.0
    bw = boxes[:, 2] - boxes[:, 0]
    bh = boxes[:, 3] - boxes[:, 1]
    fields = [2.0 * cx / W - 1.0, 2.0 * cy / H - 1.0, bw / W, bh / H, bw * depth / fx, bh * depth / fy, depth,
              (cx - cx0) / fx, (cy - cy0) / fy]
    return torch.stack(fields, dim=-1)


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


def decode_corners(
    x0: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, image_size: torch.Tensor, max_dims: torch.Tensor,
    scale: float, min_dim: float,
) -> torch.Tensor:
    """Corners (N, P, 8, 3) of paper-space params x0 (N, P, 11) at depth (N,) m with K (N, 3, 3), image_size (N, 2).

    Twin of runtime.geometry.decode_box + box_corners: centre = z K^-1 [u, v, 1], dims clamped at ``min_dim``.
    """
    x = x0 / scale
    wh = image_size[:, None, :]
    uv = (x[..., 0:2] + 1.0) / 2.0 * wh
    dims = ((x[..., 2:5] + 1.0) / 2.0 * max_dims).clamp(min=min_dim)
    Kb = K[:, None]
    R = ray_rotation(uv, Kb) @ rotation_6d_to_matrix(x[..., 5:11])
    z = depth[:, None]
    cx = (uv[..., 0] - Kb[..., 0, 2]) / Kb[..., 0, 0] * z
    cy = (uv[..., 1] - Kb[..., 1, 2]) / Kb[..., 1, 1] * z
    center = torch.stack([cx, cy, z.expand_as(cx)], dim=-1)
    return box_corners(center, dims, R)


def chamfer_l1(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Chamfer L1 (...) between corner sets a, b (..., 8, 3): sum of min L1 distances a->b plus b->a (paper supp.)."""
    d = (a[..., :, None, :] - b[..., None, :, :]).abs().sum(dim=-1)  # (..., 8, 8)
    return d.min(dim=-1).values.sum(dim=-1) + d.min(dim=-2).values.sum(dim=-1)
