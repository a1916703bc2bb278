"""What training needs of the diffusion: the schedule table, forward noising and the paper's loss (with gradients).

Sampling (DDIM, proposals, min-mu selection) is not here: it is the one numpy sampler,
:class:`catfree3d.runtime.sampler.Sampler`, which runs the torch model through
:class:`catfree3d.export.torch_engine.TorchEngine`.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from catfree3d.export.torch_geometry import chamfer_l1
from catfree3d.runtime.box_fit import sides_inside


def make_alphas_cumprod(T: int, schedule: str) -> np.ndarray:
    """alpha-bar table (T,) float64. ``cosine``: Nichol & Dhariwal (offset 0.008, betas clipped at 0.999)."""
    if schedule != "cosine":
        raise ValueError(f"unknown diffusion schedule {schedule!r} (known: cosine)")
    s = 0.008
    x = np.linspace(0, T, T + 1, dtype=np.float64)
    f = np.cos(((x / T) + s) / (1 + s) * math.pi * 0.5) ** 2
    f = f / f[0]
    betas = np.clip(1.0 - f[1:] / f[:-1], 0.0, 0.999)
    return np.cumprod(1.0 - betas)


def q_sample(x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor, alphas_cumprod: torch.Tensor) -> torch.Tensor:
    """x_t = sqrt(ab_t) x0 + sqrt(1 - ab_t) noise; x0, noise (N,P,B), t (N,) long, alphas_cumprod (T,) tensor."""
    ab = alphas_cumprod[t].to(x0.dtype)[:, None, None]
    return ab.sqrt() * x0 + (1.0 - ab).sqrt() * noise


def training_loss(
    corners: list[torch.Tensor],
    mu: torch.Tensor,
    gt_corners: torch.Tensor,
    lambda_reg: float,
    normalize_weights: bool = True,
    wta_weight: float = 0.0,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The paper's loss, averaged over the head's stages: mean_i eta_i chamfer_i / diag + lambda_reg mean_i mu_i.

    corners: each stage's differentiable box corners (N,P,8,3) m (its x0 decoded under the objects' prompts);
    mu (N,P) (eta = exp(-mu), shared by the stages); gt_corners (N,8,3) m.
    The Chamfer L1 of the 8 corners (paper supplementary) is divided by the GT box's space diagonal, so objects
    of every size weigh alike. With ``normalize_weights`` the box term uses the weights eta_i / mean(eta)
    (detached) and mu learns from eta_i * chamfer_i with the chamfer detached: mu has the paper's gradient (optimum
    log(chamfer / lambda_reg)), the boxes keep the paper's relative weighting, but their gradient scale no longer
    collapses by exp(-mu) ~ 1/100 once mu has grown (which stalls Adam for ~1/(1-beta2) steps).
    ``wta_weight`` > 0 adds wta_weight * mean_n min_i chamfer_{n,i} (every stage): the best of an object's P
    copies is pulled to the GT alone, so the copies need not all sit at the conditional mean.
    Returns the loss and floats for the log (last stage's mean chamfer/diag, mean mu).
    """
    diag = (gt_corners[:, 6] - gt_corners[:, 0]).norm(dim=-1)  # v0 -> v6 is a space diagonal
    eta = torch.exp(-mu)
    errs = [chamfer_l1(c, gt_corners[:, None]) / diag[:, None] for c in corners]
    err = errs[-1]
    if normalize_weights:
        w = (eta / eta.mean()).detach()
        box_term = torch.stack([(w * e).mean() for e in errs]).mean()
        mu_term = (eta * torch.stack(errs).mean(dim=0).detach()).mean()
        loss = box_term + mu_term + lambda_reg * mu.mean()
    else:
        loss = torch.stack([(eta * e).mean() for e in errs]).mean() + lambda_reg * mu.mean()
    if wta_weight > 0:
        loss = loss + wta_weight * torch.stack([e.min(dim=1).values.mean() for e in errs]).mean()
    return loss, {"chamfer": float(err.detach().mean()), "mu": float(mu.detach().mean())}


def containment(corners: torch.Tensor, boxes: torch.Tensor, K: torch.Tensor, size: torch.Tensor,
                exact: torch.Tensor) -> torch.Tensor:
    """How far the projections of predicted boxes fall short of their exact tight 2D boxes: the mean over the
    objects where ``exact`` (N,) is 1.0, their copies and the box sides inside the image (the runtime fit's rule,
    :func:`catfree3d.runtime.box_fit.sides_inside`), of the
    shortfall (a side of the projection inside the 2D box) as a fraction of the 2D box's longer side.

    corners (N, P, 8, 3) m camera frame; boxes (N, 4) xyxy px; K (N, 3, 3); size (N, 2) (W, H) px. The silhouette,
    and so its tight box, lies inside the projection of the object's true 3D box; the GT box meets the bound,
    which the chamfer term alone does not enforce on a box that is wrong in another way. 0 without exact objects.
    """
    uvw = torch.einsum("npkj,nij->npki", corners, K)
    uv = uvw[..., :2] / uvw[..., 2:].clamp(min=1e-3)
    lo, hi = uv.min(dim=2).values, uv.max(dim=2).values  # (N, P, 2)
    longer = (boxes[:, 2:] - boxes[:, :2]).max(dim=1).values.clamp(min=1.0)[:, None, None]
    short = torch.cat([(lo - boxes[:, None, :2]).clamp(min=0), (boxes[:, None, 2:] - hi).clamp(min=0)], dim=2)
    inside = torch.from_numpy(sides_inside(boxes.detach().cpu().numpy(), size.detach().cpu().numpy())).to(corners)
    per_object = (short / longer * inside[:, None]).sum(dim=2).mean(dim=1)
    return (per_object * exact).sum() / exact.sum().clamp(min=1.0)


def dims_l1(outputs: list[torch.Tensor], x0: torch.Tensor, index: int, scale: float,
            log_dims_range: float) -> torch.Tensor:
    """The dimensions' own error: mean over the objects, their copies, the three dimensions and the head's stages of
    |log(d_hat / d)| between the predicted and the GT dimensions, each sorted (so a box that is right with its axes
    named otherwise costs nothing).

    outputs: each stage's x0 (N, P, B); x0 (N, B) the GT parameters, whose columns ``index`` .. ``index`` + 2 hold
    ``scale`` log(d / r) / ``log_dims_range`` (the relative encoding, catfree3d.runtime.box_params). Natural-log
    units: a panel predicted six times as thick as it is costs log 6 = 1.8 on that dimension, where the corner term
    sees a few centimetres of a box a metre across.
    """
    gt = torch.sort(x0[:, None, index:index + 3], dim=-1).values
    errs = [(torch.sort(x[..., index:index + 3], dim=-1).values - gt).abs().mean() for x in outputs]
    return torch.stack(errs).mean() * log_dims_range / scale


def dz_l1(outputs: list[torch.Tensor], x0: torch.Tensor, surface: torch.Tensor, index: int,
          scale: float) -> torch.Tensor:
    """The surface-to-centre offset's own error: mean over the surface-prompted objects, their copies and the
    head's stages of |dz_hat - dz| in reference sizes r (x0's ``index`` column divided by the signal ``scale``).

    outputs: each stage's x0 (N,P,B); x0 (N,B) the GT parameters; surface (N,) 1.0 for surface prompts (a centre
    prompt's dz is 0 on both sides). Unlike the box term it is not weighted by eta, so the objects whose offset
    is hardest to read (an open object before a far background, where mu is high) still pull ``dz`` to the GT.
    0 when no object has a surface prompt.
    """
    n = surface.sum().clamp(min=1.0)
    errs = [((x[..., index] - x0[:, None, index]).abs().mean(dim=1) * surface).sum() / n for x in outputs]
    return torch.stack(errs).mean() / scale
