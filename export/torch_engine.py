"""The torch :class:`~catfree3d.runtime.sampler.Engine`: a CatFree3D's modules in eager mode, no autograd.

Used wherever the one sampler must run the torch model: training validation, the export's parity check against
onnxruntime and ``catfree3d bench --compare-torch``. Features and ``cond`` stay torch tensors on the model's
device; the DDIM state crosses as numpy float32 (the sampler's arithmetic is numpy, whatever the engine).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from catfree3d.export.graphs import BackboneGraph
from catfree3d.export.model import CatFree3D
from catfree3d.models_spec import Spec
from catfree3d.runtime.sampler import Sampler


class TorchEngine:
    """``model``'s backbone, prompt encoder and denoiser behind the sampler's engine protocol, for the backbone
    input of ``spec`` (the model's train/eval mode is the caller's: :func:`catfree3d.export.checkpoint.
    load_checkpoint` gives eval mode)."""

    def __init__(self, model: CatFree3D, spec: Spec) -> None:
        self.model = model
        self.device = next(model.parameters()).device
        self.backbone = BackboneGraph(model, spec.image) if spec.uint8_backbone else model.backbone

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32)).to(self.device)

    def encode_image(self, image: np.ndarray) -> tuple[torch.Tensor, ...]:
        with torch.inference_mode():
            return tuple(self.backbone(torch.from_numpy(np.ascontiguousarray(image)).to(self.device)))

    def encode_prompts(self, features: tuple[torch.Tensor, ...], boxes: np.ndarray,
                       prompt: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        prompt_t = self._tensor(prompt)
        with torch.inference_mode():
            return self.model.prompt_encoder(*features, self._tensor(boxes), prompt_t), prompt_t

    def denoise(self, x_t: np.ndarray, t: np.ndarray, cond: torch.Tensor,
                prompt: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        with torch.inference_mode():
            x0, mu = self.model.denoiser(self._tensor(x_t), self._tensor(t), cond, prompt)
        return x0.float().cpu().numpy(), mu.float().cpu().numpy()



def torch_sampler(model: CatFree3D, spec: Spec, **modes: Any) -> Sampler:
    """The one sampler over ``model``'s torch modules for the bundle contract ``spec`` (``modes``: the sampler's
    ``mirror`` and ``refine``)."""
    return Sampler(TorchEngine(model, spec), spec, **modes)
