"""Diffusion schedule, forward noising and the torch DDIM sampler (paper Algorithm 2; parity reference).

The sampler follows the spec's ``sampling`` section: times = floor(linspace(-1, T-1, steps+1)) reversed, pairs
(t_now, t_next), x0 prediction, DDIM update with ``eta`` (t_next < 0 ends with x0), N proposals per object, the
final box is the proposal with the smallest mu. Noise is passed in (x_T and per-step noise), so the numpy runtime
fed the same arrays must give the same boxes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import torch

from catfree3d.export.torch_geometry import chamfer_l1
from catfree3d.runtime.ddim import time_pairs

if TYPE_CHECKING:
    from catfree3d.export.model import CatFree3D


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
    """x_t = sqrt(ab_t) x0 + sqrt(1 - ab_t) noise; x0, noise (N,P,11), t (N,) long, alphas_cumprod (T,) tensor."""
    ab = alphas_cumprod[t].to(x0.dtype)[:, None, None]
    return ab.sqrt() * x0 + (1.0 - ab).sqrt() * noise


def ddim_update(
    x_t: torch.Tensor, x0: torch.Tensor, t_now: int, t_next: int, alphas_cumprod: np.ndarray, eta: float,
    noise: torch.Tensor | None,
) -> torch.Tensor:
    """One DDIM step from x_t at t_now to t_next given the predicted x0; t_next < 0 returns x0."""
    if t_next < 0:
        return x0
    a_now, a_next = float(alphas_cumprod[t_now]), float(alphas_cumprod[t_next])
    eps = (x_t - math.sqrt(a_now) * x0) / math.sqrt(1.0 - a_now)
    sigma = eta * math.sqrt((1.0 - a_now / a_next) * (1.0 - a_next) / (1.0 - a_now))
    c = math.sqrt(max(1.0 - a_next - sigma**2, 0.0))
    out = math.sqrt(a_next) * x0 + c * eps
    if sigma > 0:
        if noise is None:
            raise ValueError("eta > 0 needs per-step noise")
        out = out + sigma * noise
    return out


@torch.no_grad()
def sample(
    model: "CatFree3D",
    cond: torch.Tensor,
    prompt: torch.Tensor,
    x_T: torch.Tensor,
    steps: int = 1,
    eta: float = 0.0,
    step_noise: list[torch.Tensor] | None = None,
) -> dict[str, torch.Tensor]:
    """DDIM sampling of N objects x P proposals from cond (N,D), prompt (N,9) and initial noise x_T (N,P,11).

    ``step_noise``: one (N,P,11) array per step (used only when eta > 0). For a "regress" model x_T is ignored and
    a single pass at t = regress_t on x_t = 0 is made. Returns params (N,11) of the min-mu proposal, mu (N,),
    and all proposals: proposal_params (N,P,11), proposal_mu (N,P).
    """
    cfg = model.config
    n = cond.shape[0]
    if cfg.objective == "regress":
        x = torch.zeros_like(x_T)
        x0, mu = model.denoiser(x, torch.full((n,), float(cfg.regress_t)), cond, prompt)
    else:
        x = x_T
        for i, (t_now, t_next) in enumerate(time_pairs(cfg.T, steps)):
            x0, mu = model.denoiser(x, torch.full((n,), float(t_now)), cond, prompt)
            noise = step_noise[i] if step_noise is not None else None
            x = ddim_update(x, x0, t_now, t_next, model.alphas_cumprod, eta, noise)
    best = mu.argmin(dim=1)
    idx = torch.arange(n)
    return {"params": x0[idx, best], "mu": mu[idx, best], "proposal_params": x0, "proposal_mu": mu}


def training_loss(
    outputs: list[torch.Tensor],
    mu: torch.Tensor,
    gt_corners: torch.Tensor,
    corners_of: Callable[[torch.Tensor], torch.Tensor],
    lambda_reg: float,
    normalize_weights: bool = True,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The paper's loss, averaged over the head's stages: mean_i eta_i chamfer_i / diag + lambda_reg mean_i mu_i.

    outputs: each stage's x0 (N,P,F); mu (N,P) (eta = exp(-mu), shared by the stages); gt_corners (N,8,3) m;
    ``corners_of(x0)`` the differentiable corners (N,P,8,3) m of parameters x0 under the objects' prompts.
    The Chamfer L1 of the 8 corners (paper supplementary) is divided by the GT box's space diagonal, so objects
    of every size weigh alike. With ``normalize_weights`` the box term uses the weights eta_i / mean(eta)
    (detached) and mu learns from eta_i * chamfer_i with the chamfer detached: mu has the paper's gradient (optimum
    log(chamfer / lambda_reg)), the boxes keep the paper's relative weighting, but their gradient scale no longer
    collapses by exp(-mu) ~ 1/100 once mu has grown (which stalls Adam for ~1/(1-beta2) steps).
    Returns the loss and floats for the log (last stage's mean chamfer/diag, mean mu).
    """
    diag = (gt_corners[:, 6] - gt_corners[:, 0]).norm(dim=-1)  # v0 -> v6 is a space diagonal
    eta = torch.exp(-mu)
    errs = [chamfer_l1(corners_of(x0), gt_corners[:, None]) / diag[:, None] for x0 in outputs]
    err = errs[-1]
    if normalize_weights:
        w = (eta / eta.mean()).detach()
        box_term = torch.stack([(w * e).mean() for e in errs]).mean()
        mu_term = (eta * torch.stack(errs).mean(dim=0).detach()).mean()
        loss = box_term + mu_term + lambda_reg * mu.mean()
    else:
        loss = torch.stack([(eta * e).mean() for e in errs]).mean() + lambda_reg * mu.mean()
    return loss, {"chamfer": float(err.detach().mean()), "mu": float(mu.detach().mean())}
