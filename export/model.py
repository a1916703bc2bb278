"""The CatFree3D network as three torch modules that mirror the three ONNX graphs one to one.

- :class:`Backbone` (once per image): frozen EfficientNet-Lite0, image (1,3,H,W) -> feat8, feat16, feat32.
- :class:`PromptEncoder` (once per object): RoI features of the 2D box (and of a context-enlarged box) sampled
  with ``grid_sample`` from the three scales, a box query cross-attending those RoI tokens and the global
  stride-32 tokens (the paper's F_attn), and an MLP of the prompt vector -> ``cond`` (N, D).
- :class:`Denoiser` (per DDIM step, per proposal): an iterative head of ``stages`` residual stages, each fed the
  current box estimate (stage 0: x_t), modulated (FiLM) by the sinusoidal time embedding plus ``cond``, each
  predicting a refined x0; proposals never interact. A confidence branch gives mu (confidence = exp(-mu)).

The head predicts in a well-conditioned space anchored on the prompt and converts to x0 (the spec's ``relative``
box encoding, catfree3d.runtime.box_params) inside the graph: u, v = 2D box centre + offset * box size (normalised
image coordinates), log(dims / r) as is, 6D as is, and the surface-to-centre offset dz, kept only for surface
prompts. The prompt holds no metres (runtime/prompts.py), so the network is scale-equivariant by construction.

Boxes given to the prompt encoder are (x1, y1, x2, y2) pixels of the letterboxed backbone input, pixel centres at
integers, so a pixel coordinate px sits at grid_sample coordinate 2 (px + 0.5) / W_in - 1 (align_corners=False).
No Python control flow depends on tensor values, so every module exports with torch.onnx.export(dynamo=True).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from catfree3d.errors import InputError
from catfree3d.export.backbone import TAP_CHANNELS, pretrained_lite0
from catfree3d.export.config import spec
from torch import nn

#: Feature strides of feat8, feat16, feat32.
STRIDES = (8, 16, 32)
#: Bound of the log-size offset the head may predict (exp(6) = 400x the reference size).
_LOG_DIM_BOUND = 6.0
#: The gated adapters of the prompt encoding: {prompt field that scales it: the model option of its hidden width}.
ADAPTERS = {"masked": "masked_adapter", "surface": "surface_adapter"}
#: Initial surface-to-centre offset dz (in reference sizes) of the head's output bias.
_DZ_INIT = 0.3


@dataclass
class ModelConfig:
    """Hyper-parameters of the network; saved in every checkpoint (``asdict``) and restored with ``from_dict``.

    ``prompt_fields``, ``param_names``, ``log_dims_range``, ``scale``, ``T`` and ``schedule`` default to the spec's
    values (prompt, box_params, diffusion). ``objective`` is "diffusion" (the paper) or "regress" (the same network
    fed x_t = 0 at t = ``regress_t``). ``masked_adapter`` > 0 adds to the prompt encoding a residual MLP of that
    hidden width, scaled by the prompt field ``masked`` (which it needs), whose output layer starts at zero: what
    a mask read changes, learnt without touching any prompt without one (catfree3d.export.freeze).
    ``surface_adapter`` is the same scaled by the field ``surface`` (every depth-map or sensor surface read, a mask
    read included): what a surface read changes, learnt without touching any prompt with a centre depth.
    """

    d_model: int = 256
    roi_size: int = 7
    roi_channels: int = 32
    context_scale: float = 2.0
    attn_dim: int = 64
    attn_heads: int = 4
    fourier_bands: int = 8
    stages: int = 4
    ffn_mult: int = 2
    objective: str = "diffusion"
    regress_t: int = 0
    masked_adapter: int = 0
    surface_adapter: int = 0
    prompt_fields: list[str] = field(default_factory=lambda: list(spec().prompt_fields))
    param_names: list[str] = field(default_factory=lambda: list(spec().box_params.names))
    log_dims_range: float = field(default_factory=lambda: float(spec().box_params.log_dims_range))
    scale: float = field(default_factory=lambda: float(spec().box_params.scale))
    T: int = field(default_factory=lambda: int(spec().diffusion.T))
    schedule: str = field(default_factory=lambda: str(spec().diffusion.schedule))

    def __post_init__(self) -> None:
        for name, width in ADAPTERS.items():
            if getattr(self, width) > 0 and name not in self.prompt_fields:
                raise InputError(f"model option {width} needs the prompt field {name} in prompt_fields")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-serialisable) of every field."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ModelConfig:
        """Rebuild from :meth:`to_dict` output; unknown keys are an error (a config from another version)."""
        return cls(**values)

    @property
    def n_params(self) -> int:
        """Box parameters per proposal (12: u, v, w, h, l, 6D, dz)."""
        return len(self.param_names)

    @property
    def n_prompt(self) -> int:
        """Prompt fields per object."""
        return len(self.prompt_fields)

    def field_index(self, name: str) -> int:
        """Index of prompt field ``name``."""
        return self.prompt_fields.index(name)

    @property
    def roi_groups(self) -> int:
        """RoI groups: the box at each of the three scales, plus the context box at each scale when enabled."""
        return 6 if self.context_scale > 0 else 3


class Backbone(nn.Module):
    """Frozen ImageNet EfficientNet-Lite0 trunk; always in eval mode (BatchNorm statistics never change)."""

    def __init__(self) -> None:
        super().__init__()
        self.net = pretrained_lite0(include_head=False)
        self.train(False)

    def train(self, mode: bool = True) -> Backbone:
        """Ignore train(): the backbone stays in eval mode."""
        return super().train(False)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """image (B,3,H,W) letterboxed, (x-127)/128 RGB, H, W multiples of 32 -> feat8, feat16, feat32."""
        return self.net.features(image)


def _mlp(cin: int, hidden: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(cin, hidden), nn.GELU(), nn.Linear(hidden, cout))


def _fourier(x: torch.Tensor, bands: int) -> torch.Tensor:
    """Fourier features (..., 2 * bands * C) of coordinates x (..., C) in about [-1, 1]: sin/cos(pi 2^k x)."""
    freqs = math.pi * 2.0 ** torch.arange(bands, dtype=x.dtype, device=x.device)
    angles = (x[..., None] * freqs).flatten(-2)
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)


def roi_grid(boxes: torch.Tensor, size: int, in_w: torch.Tensor | int, in_h: torch.Tensor | int) -> torch.Tensor:
    """grid_sample grid (N, size, size, 2) of size x size bin centres inside boxes (N, 4) xyxy input pixels.

    Pixel centres are integers, so pixel px lies at normalised 2 (px + 0.5) / in_w - 1 (align_corners=False);
    bin j of a box spans its (j, j+1) / size fraction and is sampled at its centre (RoIAlign, aligned=True).
    """
    t = (torch.arange(size, dtype=boxes.dtype, device=boxes.device) + 0.5) / size
    xs = boxes[:, 0:1] + t * (boxes[:, 2:3] - boxes[:, 0:1])  # (N, S)
    ys = boxes[:, 1:2] + t * (boxes[:, 3:4] - boxes[:, 1:2])
    gx = 2.0 * (xs + 0.5) / in_w - 1.0
    gy = 2.0 * (ys + 0.5) / in_h - 1.0
    n = boxes.shape[0]
    return torch.stack([gx[:, None, :].expand(n, size, size), gy[:, :, None].expand(n, size, size)], dim=-1)


def sample_rois(feat: torch.Tensor, grid: torch.Tensor, image_index: torch.Tensor | None) -> torch.Tensor:
    """Bilinear samples (N, S*S, C) of feat (B, C, h, w) at grid (N, S, S, 2).

    ``image_index`` (N,) long, non-decreasing (objects grouped by image), picks each object's image; None means
    one image (B = 1) shared by all objects (the graph path). Either way one grid_sample call serves all objects:
    the training path lays the grids out as (B, M*S, S) slots, M = the most objects of one image.
    """
    n, s = grid.shape[0], grid.shape[1]
    c = feat.shape[1]
    if image_index is None:
        out = F.grid_sample(feat, grid.reshape(1, n * s, s, 2), mode="bilinear", padding_mode="zeros",
                            align_corners=False)  # (1, C, N*S, S)
        return out.reshape(c, n, s * s).permute(1, 2, 0)
    b = feat.shape[0]
    counts = torch.bincount(image_index, minlength=b)
    slot = torch.arange(n, device=grid.device) - (torch.cumsum(counts, 0) - counts)[image_index]
    slots = int(counts.max())
    full = grid.new_zeros(b, slots, s, s, 2)
    full[image_index, slot] = grid
    out = F.grid_sample(feat, full.reshape(b, slots * s, s, 2), mode="bilinear", padding_mode="zeros",
                        align_corners=False)  # (B, C, M*S, S)
    return out.reshape(b, c, slots, s * s)[image_index, :, slot].transpose(1, 2)  # (N, S*S, C)


class PromptEncoder(nn.Module):
    """cond = g(feat8, feat16, feat32, boxes, prompt): (N, D), computed once per object."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d, r, a, s2 = cfg.d_model, cfg.roi_channels, cfg.attn_dim, cfg.roi_size * cfg.roi_size
        groups = cfg.roi_groups
        channels = [TAP_CHANNELS[g % 3] for g in range(groups)]
        self.reduce = nn.ModuleList(nn.Linear(c, r) for c in channels)
        self.roi_fc = nn.Sequential(nn.Linear(groups * s2 * r, d), nn.GELU(), nn.LayerNorm(d))
        self.roi_kv = nn.Linear(r, 2 * a)
        self.roi_pos = nn.Parameter(torch.randn(groups * s2, 2 * a) * 0.02)
        self.global_kv = nn.Linear(TAP_CHANNELS[2], 2 * a)
        fourier = 4 * cfg.fourier_bands
        self.global_pos = nn.Linear(fourier, 2 * a)
        self.query = _mlp(cfg.n_prompt + fourier, d, a)
        self.attn_out = nn.Sequential(nn.Linear(a, d), nn.GELU(), nn.LayerNorm(d))
        self.prompt_mlp = _mlp(cfg.n_prompt, d, d)
        self.fuse = nn.Sequential(_mlp(3 * d, d, d), nn.LayerNorm(d))
        #: (prompt field, its index) of each gated adapter, whose module is ``<field>_adapter``
        self.gates = [(f, cfg.field_index(f)) for f, width in ADAPTERS.items() if getattr(cfg, width) > 0]
        for name, _ in self.gates:
            adapter = _mlp(3 * d, getattr(cfg, ADAPTERS[name]), d)
            nn.init.zeros_(adapter[2].weight)
            nn.init.zeros_(adapter[2].bias)
            self.add_module(f"{name}_adapter", adapter)

    def forward(
        self,
        feat8: torch.Tensor,
        feat16: torch.Tensor,
        feat32: torch.Tensor,
        boxes: torch.Tensor,
        prompt: torch.Tensor,
        image_index: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """feats (B,C,H/s,W/s), boxes (N,4) xyxy letterboxed-input px, prompt (N,F) -> cond (N, D).

        B = 1 in the graph; training passes cached maps of several images and ``image_index`` (N,) long,
        non-decreasing (objects grouped by image).
        """
        cfg = self.cfg
        feats = (feat8, feat16, feat32)
        in_h, in_w = feat8.shape[2] * STRIDES[0], feat8.shape[3] * STRIDES[0]
        grids = [roi_grid(boxes, cfg.roi_size, in_w, in_h)]
        if cfg.context_scale > 0:
            centre = (boxes[:, 0:2] + boxes[:, 2:4]) * 0.5
            half = (boxes[:, 2:4] - boxes[:, 0:2]) * (0.5 * cfg.context_scale)
            grids.append(roi_grid(torch.cat([centre - half, centre + half], dim=-1), cfg.roi_size, in_w, in_h))
        tokens = [
            self.reduce[len(feats) * gi + si](sample_rois(feats[si], grid, image_index))
            for gi, grid in enumerate(grids)
            for si in range(len(feats))
        ]
        tokens = torch.cat(tokens, dim=1)  # (N, G*S*S, r)
        roi_vec = self.roi_fc(tokens.flatten(1))

        # Cross-attention of a box query over the RoI tokens and the global stride-32 tokens (F_attn).
        n = boxes.shape[0]
        roi_kv = self.roi_kv(tokens) + self.roi_pos  # (N, G*S*S, 2A)
        b, c32, h32, w32 = feat32.shape
        gy = (torch.arange(h32, dtype=feat32.dtype, device=feat32.device) + 0.5) / h32 * 2.0 - 1.0
        gx = (torch.arange(w32, dtype=feat32.dtype, device=feat32.device) + 0.5) / w32 * 2.0 - 1.0
        pos = torch.stack([gx[None, :].expand(h32, w32), gy[:, None].expand(h32, w32)], dim=-1).reshape(-1, 2)
        glob_kv = self.global_kv(feat32.flatten(2).transpose(1, 2)) + self.global_pos(
            _fourier(pos, cfg.fourier_bands))  # (B, h*w, 2A)
        glob_kv = glob_kv[image_index] if image_index is not None else glob_kv.expand(n, -1, -1)
        kv = torch.cat([roi_kv, glob_kv], dim=1)
        k, v = kv.chunk(2, dim=-1)
        centre = (boxes[:, 0:2] + boxes[:, 2:4]) * 0.5 + 0.5
        centre_n = torch.stack([centre[:, 0] / in_w, centre[:, 1] / in_h], dim=-1) * 2.0 - 1.0
        q = self.query(torch.cat([prompt, _fourier(centre_n, cfg.fourier_bands)], dim=-1))  # (N, A)
        heads, dh = cfg.attn_heads, cfg.attn_dim // cfg.attn_heads
        qh = q.reshape(n, heads, 1, dh)
        kh = k.reshape(n, -1, heads, dh).transpose(1, 2)  # (N, H, L, dh)
        vh = v.reshape(n, -1, heads, dh).transpose(1, 2)
        weights = torch.softmax(qh @ kh.transpose(-1, -2) * (1.0 / math.sqrt(dh)), dim=-1)
        attn_vec = self.attn_out((weights @ vh).reshape(n, cfg.attn_dim))

        parts = torch.cat([roi_vec, attn_vec, self.prompt_mlp(prompt)], dim=-1)
        cond = self.fuse(parts)
        for name, i in self.gates:  # (N, D) each: zero for every prompt whose gate field is 0
            cond = cond + prompt[:, i:i + 1] * getattr(self, f"{name}_adapter")(parts)
        return cond


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding (N, dim) of float timesteps t (N,) (transformer frequencies, base 10000)."""
    half = dim // 2
    freqs = torch.exp(torch.arange(half, dtype=torch.float32, device=t.device) * (-math.log(10000.0) / half))
    angles = t.to(torch.float32)[:, None] * freqs
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)


class _Stage(nn.Module):
    """One refinement stage: embed the current box, FiLM-modulated residual MLP, predict raw box offsets."""

    def __init__(self, d: int, ffn: int, n_params: int) -> None:
        super().__init__()
        self.box_embed = nn.Linear(n_params, d)
        self.film = nn.Linear(d, 2 * d)
        self.norm = nn.LayerNorm(d, elementwise_affine=False)
        self.ffn = _mlp(d, ffn, d)
        self.out_norm = nn.LayerNorm(d)
        self.out = nn.Linear(d, n_params)
        nn.init.normal_(self.out.weight, std=0.01)
        with torch.no_grad():
            self.out.bias.zero_()
            self.out.bias[5:11] = torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])  # start at the identity rotation
            self.out.bias[11] = _DZ_INIT

    def forward(self, h: torch.Tensor, box: torch.Tensor, ctx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """h (N,P|1,D) state, box (N,P,12) current x / scale, ctx (N,D) -> new state (N,P,D), raw (N,P,12)."""
        h = h + self.box_embed(box)
        scale, shift = self.film(F.silu(ctx))[:, None, :].chunk(2, dim=-1)
        h = h + self.ffn(self.norm(h) * (1.0 + scale) + shift)
        return h, self.out(self.out_norm(h))


class Denoiser(nn.Module):
    """(x0, mu) = f(x_t, t, cond, prompt): the iterative head plus the confidence branch (per step, per proposal)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.time_mlp = _mlp(d, d, d)
        self.init_state = nn.Linear(d, d)
        self.stages = nn.ModuleList(_Stage(d, cfg.ffn_mult * d, cfg.n_params) for _ in range(cfg.stages))
        self.mu_head = nn.Sequential(nn.Linear(d + 2 * cfg.n_params, d), nn.GELU(), nn.Linear(d, 1))
        self._fields = [cfg.field_index(f) for f in ("u2d", "v2d", "w2d", "h2d", "surface")]

    def to_x0(self, raw: torch.Tensor, prompt: torch.Tensor) -> torch.Tensor:
        """x0 (N,P,12) in the relative encoding from raw head outputs (N,P,12) anchored on the prompt (N,F)."""
        cfg = self.cfg
        p = prompt[:, None, :]
        u2d, v2d, w2d, h2d, surface = (p[..., i] for i in self._fields)
        u = u2d + w2d * raw[..., 0]
        v = v2d + h2d * raw[..., 1]
        dims_n = raw[..., 2:5].clamp(-_LOG_DIM_BOUND, _LOG_DIM_BOUND) / cfg.log_dims_range
        dz = raw[..., 11] * surface
        return cfg.scale * torch.cat([u[..., None], v[..., None], dims_n, raw[..., 5:11], dz[..., None]], dim=-1)

    def forward_stages(
        self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, prompt: torch.Tensor
    ) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Every stage's x0 (list of ``stages`` tensors (N,P,12)) and mu (N,P) of the last stage (training)."""
        ctx = cond + self.time_mlp(timestep_embedding(t, self.cfg.d_model))
        h = self.init_state(cond)[:, None, :]
        box = x_t / self.cfg.scale
        outputs = []
        for stage in self.stages:
            h, raw = stage(h, box, ctx)
            x0 = self.to_x0(raw, prompt)
            outputs.append(x0)
            box = x0.detach() / self.cfg.scale
        mu_in = torch.cat([F.layer_norm(h, h.shape[-1:]), x_t / self.cfg.scale, box], dim=-1)
        mu = F.softplus(self.mu_head(mu_in)[..., 0])
        return outputs, mu

    def forward(
        self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, prompt: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """x_t (N,P,12), t (N,) float in [0,T), cond (N,D), prompt (N,F) -> x0 (N,P,12), mu (N,P)."""
        outputs, mu = self.forward_stages(x_t, t, cond, prompt)
        return outputs[-1], mu


class CatFree3D(nn.Module):
    """The whole model: backbone, prompt encoder, denoiser, their config and the diffusion schedule.

    ``alphas_cumprod`` is the float64 numpy table (T,) of the forward process (recorded in checkpoints).
    """

    def __init__(self, cfg: ModelConfig | None = None, alphas_cumprod: np.ndarray | None = None) -> None:
        super().__init__()
        from catfree3d.export.diffusion import make_alphas_cumprod

        self.config = cfg or ModelConfig()
        self.backbone = Backbone()
        self.prompt_encoder = PromptEncoder(self.config)
        self.denoiser = Denoiser(self.config)
        self.alphas_cumprod = (
            np.asarray(alphas_cumprod, dtype=np.float64)
            if alphas_cumprod is not None
            else make_alphas_cumprod(self.config.T, self.config.schedule)
        )

    @classmethod
    def from_checkpoint(cls, checkpoint: dict[str, Any]) -> CatFree3D:
        """Rebuild a model (eval mode) from a checkpoint dict (``torch.load`` of runs/NAME/last.pt)."""
        model = cls(ModelConfig.from_dict(checkpoint["config"]), np.asarray(checkpoint["alphas_cumprod"]))
        model.load_state_dict(checkpoint["model"])
        return model.eval()
