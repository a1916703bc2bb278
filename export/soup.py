"""A model soup: the weights of several fine-tunes from one start, averaged into one checkpoint.

Fine-tunes that start from the same weights stay in one basin of the loss, and the mean of their weights often
scores as well as the best of them on held-out data of their own domain and better under a distribution shift
(Wortsman et al., "Model soups", ICML 2022; "Robust fine-tuning of zero-shot models", CVPR 2022). The soup has the
ingredients' architecture, so its bundle has the same graphs, size and latency as theirs.

The ingredients must share the model config (every shape and prompt field) and the contract (image section, time
pairs, tap channels and the depth-map rule their surface prompts were read with: a bundle reads depth maps by one
rule). An ingredient may be a bundle folder, which stands for the checkpoint it was exported from (its trained
weights are in its graphs), so a shipped bundle joins a soup without its checkpoint. The soup's
``training_ranges`` span every ingredient's, its ``soup`` key lists the ingredients (file as folder/name, the
checkpoint's sha256, step), it has no training config, step or metrics of its own, and it holds no optimiser state:
it is a start (``init_from``) or an export (``catfree3d export --ckpt``), not a run to resume.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from catfree3d.export.checkpoint import read_checkpoint, write_checkpoint
from catfree3d.export.contract import contract_depth_map_rule
from catfree3d.export.model import ModelConfig
from catfree3d.export.warm_start import bundle_checkpoint
from catfree3d.runtime.bundle import sha256_file
from catfree3d.runtime.errors import InputError

#: Checkpoint keys a soup keeps from its first ingredient (the rest it computes or leaves out).
_SHARED = ("config", "alphas_cumprod")


def _load(path: Path) -> dict[str, Any]:
    """The checkpoint file ``path`` with its ``sha256``, or the checkpoint a bundle folder was exported from
    (:func:`catfree3d.export.warm_start.bundle_checkpoint`: a shipped bundle joins a soup without its checkpoint)."""
    if path.is_dir():
        return bundle_checkpoint(path)
    checkpoint = read_checkpoint(path, ("model", *_SHARED), "not a catfree3d checkpoint (no model weights and config)")
    return {**checkpoint, "sha256": sha256_file(path)}


def _normal_contract(contract: dict[str, Any] | None) -> dict[str, Any] | None:
    """The contract with its depth-map rule written out (a record from before the region field has the legacy
    region), so records of one rule compare equal."""
    if contract is None:
        return None
    rule = contract_depth_map_rule(contract)
    return {**contract, "depth_map_percentile": rule.percentile, "depth_map_region": rule.region}


def span_ranges(ranges: list[dict[str, list[float]] | None]) -> dict[str, list[float]] | None:
    """Per key the lowest low and the highest high of the ingredients' ``training_ranges`` (None if any has none)."""
    if any(r is None for r in ranges):
        return None
    keys = set().union(*ranges)
    return {k: [min(r[k][0] for r in ranges if k in r), max(r[k][1] for r in ranges if k in r)] for k in sorted(keys)}


def _normal_config(config: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint's model config with every option it predates at its default (an option added later, such as
    ``surface_adapter``, is absent from older checkpoints and means the same as its default there)."""
    return ModelConfig.from_dict(config).to_dict()


def average_checkpoints(paths: Sequence[str | Path]) -> dict[str, Any]:
    """The soup of the checkpoints at ``paths`` (two or more checkpoint files or bundle folders): each
    floating-point tensor of ``model`` the mean of the ingredients' (summed in float64, stored in its own dtype);
    every other tensor must be equal in all.

    InputError naming the first ingredient that differs from the first one in model config, contract or tensor
    names and shapes.
    """
    paths = [Path(p) for p in paths]
    if len(paths) < 2:
        raise InputError("a soup needs two or more checkpoints")
    first, *rest = checkpoints = [_load(p) for p in paths]
    contract = _normal_contract(first.get("contract"))
    shapes = {k: tuple(v.shape) for k, v in first["model"].items()}
    for path, checkpoint in zip(paths[1:], rest):
        if _normal_config(checkpoint["config"]) != _normal_config(first["config"]):
            raise InputError(f"{path}: its model config differs from {paths[0]}'s (a soup averages one architecture)")
        if _normal_contract(checkpoint.get("contract")) != contract:
            raise InputError(f"{path}: its contract (image section, time pairs, tap channels or depth-map rule) "
                             f"differs from {paths[0]}'s")
        if {k: tuple(v.shape) for k, v in checkpoint["model"].items()} != shapes:
            raise InputError(f"{path}: its weights' names or shapes differ from {paths[0]}'s")
    model = {}
    for name, tensor in first["model"].items():
        if tensor.is_floating_point():
            total = sum(c["model"][name].double() for c in checkpoints)
            model[name] = (total / len(checkpoints)).to(tensor.dtype)
        elif all(torch.equal(c["model"][name], tensor) for c in rest):
            model[name] = tensor.clone()
        else:
            raise InputError(f"{paths[0]}: {name}: a tensor of integers differs between the ingredients")
    soup = [{"file": f"{p.parent.name}/{p.name}", "sha256": c["sha256"], "step": c.get("step")}
            for p, c in zip(paths, checkpoints)]
    return {"model": model, **{k: first[k] for k in _SHARED}, "contract": contract,
            "training_ranges": span_ranges([c.get("training_ranges") for c in checkpoints]),
            "train_config": None, "step": None, "metrics": None, "soup": soup}


def write_soup(paths: Sequence[str | Path], out: str | Path) -> dict[str, Any]:
    """Write :func:`average_checkpoints` of ``paths`` to the new file ``out`` (atomically; an existing file, an
    ingredient above all, is never replaced); returns what the soup records of its ingredients."""
    out = Path(out)
    if out.exists():
        raise InputError(f"{out}: exists; write the soup to a new file")
    soup = average_checkpoints(paths)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_checkpoint(out, soup)
    return {"out": str(out), "ingredients": soup["soup"]}
