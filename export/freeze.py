"""Training only the input weights of chosen prompt fields, every other weight of the network frozen.

A model that appends a prompt field to a trained one (catfree3d.export.warm_start) starts with zero input
weights for it, so it computes exactly what the start did. Training only those input weights afterwards keeps
that: for every prompt whose new fields are 0, the outputs stay the start's to the last bit, and the new field
learns what it can say on its own (per object, a learned shift of the first hidden layer of the two MLPs that
read the prompt: the attention query and the prompt MLP of catfree3d.export.model.PromptEncoder), with the adapter
the field gates where the model has one: a residual MLP of the object's whole encoding, scaled by the field
(``masked``: a mask read; ``surface``: any surface read, whose prompts the start's training saw, so its adapter
moves only them and leaves every centre-depth prompt as it was).
"""

from __future__ import annotations

import torch
from catfree3d.export.model import CatFree3D
from torch import nn


def prompt_column_params(net: CatFree3D, fields: list[str]) -> list[nn.Parameter]:
    """Freeze every parameter of ``net`` but the prompt-input weights (D, F + ...) of its query and prompt MLPs,
    whose gradients are kept only in the columns of prompt ``fields``, and the adapters those fields gate where the
    model has them (model options ``masked_adapter``, ``surface_adapter``); returns those parameters.

    Give them to an optimiser without weight decay: a decoupled decay would shrink the frozen columns too (with
    gradients zero outside those columns, Adam's moments stay 0 there and so do its updates)."""
    for p in net.parameters():
        p.requires_grad_(False)
    enc = net.prompt_encoder
    weights = [enc.query[0].weight, enc.prompt_mlp[0].weight]
    columns = [net.config.field_index(f) for f in fields]
    for w in weights:
        keep = torch.zeros(w.shape[1], dtype=w.dtype)
        keep[columns] = 1.0
        w.requires_grad_(True)
        w.register_hook(lambda grad, keep=keep: grad * keep)
    adapter = [p for name, _ in enc.gates if name in fields for p in getattr(enc, f"{name}_adapter").parameters()]
    for p in adapter:
        p.requires_grad_(True)
    return weights + adapter
