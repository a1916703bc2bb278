"""Warm start: the trained weights of a shipped bundle (or of a checkpoint) as the start of a new training run.

A bundle keeps the prompt encoder's and the denoiser's weights inside its fp32 ONNX graphs, but the exporter
renames some of them (a Linear weight becomes a transposed ``val_<n>`` initializer of a MatMul). The mapping is
recovered numerically, not from names: the same model, its parameters filled with distinct random values, is
exported with this torch's exporter, and each parameter is found as the initializer holding exactly its values
(as stored, transposed or reshaped); that initializer of the bundle then gives the trained values. The
exporter's initializer names are deterministic for one model config and one torch version, so the bundle must
come from the same torch version and model config (checked, InputError naming what differs), except that the
new model may append prompt fields: their input weights start at zero (:func:`_widen_prompt_inputs`), and may add
a gated adapter (model options ``masked_adapter``, ``surface_adapter``), which starts at its zero output.

:func:`bundle_checkpoint` rebuilds from a bundle folder what a model soup needs of the checkpoint it was exported
from (checkpoints are never shipped; the bundle is).
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch
from catfree3d.errors import InputError
from catfree3d.export.checkpoint import read_checkpoint
from catfree3d.export.contract import spec_contract
from catfree3d.export.graphs import (
    EXAMPLE_SIZES,
    example_inputs,
    export_graph,
    graph_module,
    scene_inputs,
)
from catfree3d.export.model import ADAPTERS, CatFree3D, ModelConfig
from catfree3d.models_spec import Spec
from catfree3d.runtime.bundle import Bundle, read_spec
from onnx import numpy_helper

#: The graphs that hold trained weights (the backbone is frozen and comes from its package).
TRAINED_GRAPHS = ("prompt_encoder", "denoise_step")


def initial_weights(source: str | Path, mcfg: ModelConfig) -> dict[str, torch.Tensor]:
    """{parameter name: tensor} of ``prompt_encoder.*`` and ``denoiser.*`` (names as in ``CatFree3D``) from a
    bundle folder or a ``.pt`` checkpoint trained with model config ``mcfg``."""
    path = Path(source)
    if path.is_file():
        return _from_checkpoint(path, mcfg)
    if path.is_dir():
        return _from_bundle(Bundle.load(path), mcfg)
    raise InputError(f"{path}: init_from: neither a bundle folder nor a checkpoint file")


def recorded_ranges(source: str | Path) -> dict[str, list[float]] | None:
    """The ``training_ranges`` (depth_m, box_px, dims_m: [low, high]) recorded by a bundle folder's spec or a
    checkpoint, None where it records none."""
    path = Path(source)
    if path.is_file():
        return read_checkpoint(path, ("model",), "init_from: not a catfree3d checkpoint").get("training_ranges")
    return _ranges_record(read_spec(path))  # the spec alone: the graphs are not needed


def _ranges_record(spec: Spec) -> dict[str, list[float]] | None:
    """A spec's ``training_ranges`` as a checkpoint records them ({key: [low, high]}), None where it has none."""
    ranges = spec.training_ranges
    return {k: [float(v) for v in span] for k, span in asdict(ranges).items()} if ranges else None


def bundle_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint the bundle folder ``path`` was exported from, as far as its weights and contract go: ``model``
    (the state dict of :class:`CatFree3D`: the bundle's trained weights, the packaged frozen backbone), ``config``,
    ``alphas_cumprod`` (float64 (T,)), ``contract`` (the training-time record its spec holds: format, image
    section, time pairs, tap channels, depth-map rule), ``training_ranges`` and ``step``; ``sha256`` is the
    checkpoint's, as the bundle's manifest records it. No optimiser, training config or metrics.

    InputError (BundleError) for a folder that is no bundle of this torch version's exporter.
    """
    bundle = Bundle.load(path)
    saved = bundle.manifest.get("training", {}).get("model_config")
    if not isinstance(saved, dict):
        raise InputError(f"{path}: its manifest records no model config")
    mcfg = ModelConfig.from_dict(saved)
    model = CatFree3D(mcfg, np.asarray(bundle.spec.diffusion.alphas_cumprod, dtype=np.float64))
    state = {**model.state_dict(), **_from_bundle(bundle, mcfg)}
    return {"model": state, "config": saved, "alphas_cumprod": model.alphas_cumprod.tolist(),
            "contract": spec_contract(bundle.spec), "training_ranges": _ranges_record(bundle.spec),
            "step": bundle.manifest["checkpoint"].get("step"), "sha256": bundle.checkpoint_sha256}


def _check_config(where: str, saved: dict | None, mcfg: ModelConfig, new_fields_ok: bool = False) -> None:
    """InputError unless ``saved`` is ``mcfg`` (but for the objective; with ``new_fields_ok``, ``mcfg`` may also
    append prompt fields to the saved ones and add a gated adapter to a model without it)."""
    if not isinstance(saved, dict):
        raise InputError(f"{where}: records no model config to check against")
    ours = mcfg.to_dict()
    saved = {**saved, **{w: saved.get(w, 0) for w in ADAPTERS.values()}}  # configs from before the options
    differ = sorted(k for k in ours if k != "objective" and saved.get(k) != ours[k])
    old = saved.get("prompt_fields")
    if new_fields_ok and isinstance(old, list) and ours["prompt_fields"][:len(old)] == old:
        differ = [k for k in differ if k != "prompt_fields"]
    if new_fields_ok:
        differ = [k for k in differ if not (k in ADAPTERS.values() and saved[k] == 0)]
    if differ:
        raise InputError(f"{where}: init_from: its model config differs in {', '.join(differ)}")


def _widen_prompt_inputs(weights: dict[str, torch.Tensor], n_old: int, mcfg: ModelConfig) -> dict[str, torch.Tensor]:
    """Weights of a model with ``n_old`` prompt fields for ``mcfg``'s, which appends fields: every weight whose
    input axis is the prompt (first) followed by anything else gets zero columns for the new fields, so the
    widened model computes exactly what the old one did until training moves them."""
    fresh = CatFree3D(mcfg).state_dict()
    extra = mcfg.n_prompt - n_old
    out = dict(weights)
    for name, w in weights.items():
        want = fresh[name].shape
        if w.shape == want:
            continue
        if w.ndim != 2 or want != (w.shape[0], w.shape[1] + extra):
            raise InputError(f"init_from: weight {name} is {tuple(w.shape)}, this model's is {tuple(want)}")
        out[name] = torch.cat([w[:, :n_old], w.new_zeros(w.shape[0], extra), w[:, n_old:]], dim=1)
    return out


def _trained(name: str) -> bool:
    return name.startswith(("prompt_encoder.", "denoiser."))


def _from_checkpoint(path: Path, mcfg: ModelConfig) -> dict[str, torch.Tensor]:
    checkpoint = read_checkpoint(path, ("model",), "init_from: not a catfree3d checkpoint (no model weights)")
    saved = checkpoint.get("config")
    _check_config(str(path), saved, mcfg, new_fields_ok=True)
    weights = {k: v for k, v in checkpoint["model"].items() if _trained(k)}
    return _widen_prompt_inputs(weights, len(saved["prompt_fields"]), mcfg)


def _from_bundle(bundle: Bundle, mcfg: ModelConfig) -> dict[str, torch.Tensor]:
    path = bundle.path
    saved = bundle.manifest.get("training", {}).get("model_config")
    _check_config(str(path), saved, mcfg, new_fields_ok=True)
    made_with = bundle.manifest.get("versions", {}).get("torch")
    if made_with != torch.__version__:
        raise InputError(f"{path}: init_from: exported with torch {made_with}, this is torch {torch.__version__} "
                         "(the weight names of the graphs depend on the exporter)")
    probe = CatFree3D(ModelConfig.from_dict({**saved, "objective": mcfg.objective})).eval()
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for name, p in probe.named_parameters():
            if _trained(name):
                p.copy_(torch.randn(p.shape, generator=gen))
    sp = bundle.spec
    scene = scene_inputs(sp, EXAMPLE_SIZES, seed=0)
    out: dict[str, torch.Tensor] = {}
    for graph_name in TRAINED_GRAPHS:
        graph = sp.graphs[graph_name]
        fresh = _initializers(export_graph(graph_module(graph_name, probe, sp), sp, graph, example_inputs(graph, scene), {}))
        shipped = _initializers(onnx.load_from_string(bundle.graph_bytes[graph_name]))
        prefix = "prompt_encoder." if graph_name == "prompt_encoder" else "denoiser."
        for name, p in probe.named_parameters():
            if name.startswith(prefix):
                out[name] = _find(name, p.detach().numpy(), fresh, shipped, str(path))
    return _widen_prompt_inputs(out, len(saved["prompt_fields"]), mcfg)


def _initializers(proto: onnx.ModelProto) -> dict[str, np.ndarray]:
    return {i.name: numpy_helper.to_array(i) for i in proto.graph.initializer}


def _find(name: str, value: np.ndarray, fresh: dict[str, np.ndarray], shipped: dict[str, np.ndarray],
          where: str) -> torch.Tensor:
    """The shipped values of parameter ``name``, located by ``value`` among the probe graph's initializers."""
    for key, arr in fresh.items():
        if arr.size != value.size or key not in shipped or shipped[key].shape != arr.shape:
            continue
        if np.array_equal(arr.reshape(value.shape), value):
            return torch.from_numpy(shipped[key].reshape(value.shape).copy())
        if arr.ndim == 2 and value.ndim == 2 and np.array_equal(arr.T, value):
            return torch.from_numpy(shipped[key].T.copy())
    raise InputError(f"{where}: init_from: weight {name} not found in the graphs (another exporter?)")
