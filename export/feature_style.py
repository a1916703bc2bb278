"""Feature-statistics mixing for synthetic-to-real transfer (MixStyle: Zhou et al., "Domain Generalization with
MixStyle", ICLR 2021), applied to the cached backbone feature maps of a training step.

A CNN's channel-wise feature means and standard deviations over the image carry its style (textures, lighting,
colour), while the normalised maps keep its content. The head is trained on rendered images only; mixing each
image's statistics with another image's makes it see, at no extra caching cost, styles between those of its
training images, so it leans less on the rendered look and more on shape. Only training uses it: the exported
graphs and the runtime are unchanged.
"""

from __future__ import annotations

import numpy as np
import torch

#: Keeps the standard deviation of a constant channel (all-zero after ReLU6, say) away from zero.
EPS = 1e-6


def mix_styles(feats: tuple[torch.Tensor, ...], levels: tuple[int, ...], alpha: float,
               rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
    """The feature maps ``feats`` (each (B, C, H, W), one step's B images of one letterbox bucket) with the
    channel statistics of the maps at the indices ``levels`` mixed across images.

    Per image b and channel: mean m_b and standard deviation s_b over H x W; with lam_b ~ Beta(alpha, alpha) and a
    random permutation p of the batch, x_b -> (x_b - m_b) / s_b * (lam_b s_b + (1 - lam_b) s_p(b)) + lam_b m_b +
    (1 - lam_b) m_p(b). Every level of an image mixes with the same partner and weight. A batch of one image is
    returned as it is."""
    n = feats[0].shape[0]
    if n < 2 or not levels:
        return feats
    lam = torch.from_numpy(rng.beta(alpha, alpha, size=n)).float().view(n, 1, 1, 1)
    perm = torch.from_numpy(rng.permutation(n))
    out = list(feats)
    for level in levels:
        x = feats[level]
        mean = x.mean(dim=(2, 3), keepdim=True)
        std = (x.var(dim=(2, 3), keepdim=True) + EPS).sqrt()
        mixed_mean = lam * mean + (1 - lam) * mean[perm]
        mixed_std = lam * std + (1 - lam) * std[perm]
        out[level] = (x - mean) / std * mixed_std + mixed_mean
    return tuple(out)
