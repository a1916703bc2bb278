"""The three graphs as torch modules and their ONNX export: one wrapper per spec graph, example inputs, dynamic axes.

Each graph goes through a thin wrapper module whose forward takes exactly the spec's inputs, in order, and is
exported with ``torch.onnx.export(dynamo=True, opset 18)``; input names come from one ordered dict of example
inputs, dynamic axes only where the spec has dynamic symbols (H, W as multiples of the stride; N objects;
P proposals). The graphs are saved un-optimised by onnxruntime (its saved optimised graphs are specific to the
machine that made them).
"""

from __future__ import annotations

import contextlib
import inspect
import logging
import sys
import warnings
from collections import OrderedDict
from typing import Any, Iterator

import numpy as np
import onnx
import torch
from torch import nn
from torch.export import Dim

from catfree3d.export.model import Backbone, CatFree3D
from catfree3d.models_spec import GraphSpec, ImageSpec, Spec
from catfree3d.runtime.prompts import SPREAD_WIDTH, make_prompt

#: ONNX opset of every graph (GridSample needs >= 16, the dynamo exporter >= 18).
OPSET = 18
#: Sizes of the export example (the parity checks run at other sizes).
EXAMPLE_SIZES = {"H": 128, "W": 128, "N": 3, "P": 5}


class BackboneGraph(nn.Module):
    """backbone graph: image (1, H, W, 3) uint8 RGB, letterboxed -> the three feature taps (1, C_s, H/s, W/s),
    s = 8, 16, 32; the image is normalised inside, ``(rgb - normalize_mean) / normalize_std`` of ``image``.

    ``model``: a whole model, or a bare frozen :class:`Backbone` (the training feature cache runs one before any
    model is trained)."""

    def __init__(self, model: CatFree3D | Backbone, image: ImageSpec) -> None:
        super().__init__()
        self.backbone = model if isinstance(model, Backbone) else model.backbone
        self.mean, self.std = float(image.normalize_mean), float(image.normalize_std)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = (image.permute(0, 3, 1, 2).to(torch.float32) - self.mean) / self.std
        return self.backbone(x)


class PromptEncoderGraph(nn.Module):
    """prompt_encoder graph: feat8, feat16, feat32 (one image), boxes (N, 4) input px, prompt (N, F) -> cond (N, D)."""

    def __init__(self, model: CatFree3D) -> None:
        super().__init__()
        self.prompt_encoder = model.prompt_encoder

    def forward(self, feat8: torch.Tensor, feat16: torch.Tensor, feat32: torch.Tensor, boxes: torch.Tensor,
                prompt: torch.Tensor) -> torch.Tensor:
        return self.prompt_encoder(feat8, feat16, feat32, boxes, prompt)


class DenoiseStepGraph(nn.Module):
    """denoise_step graph: x_t (N, P, B), t (N,), cond (N, D), prompt (N, F) -> x0 (N, P, B), mu (N, P)."""

    def __init__(self, model: CatFree3D) -> None:
        super().__init__()
        self.denoiser = model.denoiser

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor,
                prompt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.denoiser(x_t, t, cond, prompt)


def graph_module(name: str, model: CatFree3D, spec: Spec) -> nn.Module:
    """The wrapper module of the spec graph ``name`` (one of ``models_spec.GRAPH_NAMES``) around ``model``."""
    if name == "backbone":
        return BackboneGraph(model, spec.image)
    return {"prompt_encoder": PromptEncoderGraph, "denoise_step": DenoiseStepGraph}[name](model)


def scene_inputs(spec: Spec, sizes: dict[str, int], seed: int) -> dict[str, torch.Tensor]:
    """Plausible values for every graph input at the given sizes (H, W input px, N objects, P proposals), keyed by
    the spec's names, shaped and typed by the spec's shapes and dtypes.

    The image is uniform random pixels; boxes lie inside the H x W input, prompts come from :func:`make_prompt` with a pinhole K and depths of 1-10 m
    (half of them surface depths, most of those with a depth-map spread), features are non-negative (ReLU6 maps),
    x_t is standard normal and t integer-valued in [0, T); any other input (a graph added to the spec) is standard
    normal.
    """
    rng = np.random.default_rng(seed)
    H, W, n = sizes["H"], sizes["W"], sizes["N"]
    shapes = {t.name: t.resolve(spec.sizes(**sizes)) for g in spec.graphs.values() for t in g.inputs + g.outputs}
    inputs = [t.name for g in spec.graphs.values() for t in g.inputs]
    graphs = spec.graphs
    xy = rng.uniform(0.0, 0.6, (n, 2)) * (W, H)
    wh = rng.uniform(0.1, 0.4, (n, 2)) * (W, H)
    boxes = np.concatenate([xy, xy + wh], axis=1)
    K = np.array([[1.1 * W, 0.0, W / 2], [0.0, 1.1 * W, H / 2], [0.0, 0.0, 1.0]])
    surface = rng.random(n) < 0.5
    spread = np.where((surface & (rng.random(n) < 0.7))[:, None], rng.normal(0.0, 0.5, (n, SPREAD_WIDTH)),
                      np.nan)  # most surface depths with a depth-map spread
    prompt = make_prompt(spec.prompt_fields, boxes, rng.uniform(1.0, 10.0, n), K, (W, H), surface, spread)
    image = graphs["backbone"].inputs[0]
    values = {image.name: rng.integers(0, 256, shapes[image.name])}
    values.update({name: rng.uniform(0.0, 6.0, shapes[name]) for name in graphs["backbone"].output_names})
    values.update(zip(graphs["prompt_encoder"].input_names[-2:], (boxes, prompt)))
    x_name, t_name, cond_name = graphs["denoise_step"].input_names[:3]
    values[x_name] = rng.standard_normal(shapes[x_name])
    values[t_name] = rng.integers(0, spec.diffusion.T, shapes[t_name]).astype(np.float64)
    values[cond_name] = rng.standard_normal(shapes[cond_name])
    for name in inputs:
        if name not in values:
            values[name] = rng.standard_normal(shapes[name])
    dtypes = {t.name: t.dtype for g in graphs.values() for t in g.inputs + g.outputs}
    return {k: torch.from_numpy(np.asarray(v, dtype=dtypes[k])) for k, v in values.items()}


def example_inputs(graph: GraphSpec, scene: dict[str, torch.Tensor]) -> OrderedDict[str, torch.Tensor]:
    """The ordered example inputs of one graph (names and order from the spec)."""
    return OrderedDict((name, scene[name]) for name in graph.input_names)


def dynamic_shapes(spec: Spec, graph: GraphSpec) -> dict[str, dict[int, Any]]:
    """torch.export dynamic shapes for a graph: H and W as multiples of the stride (``H/8`` = stride/8 * base),
    every other non-fixed symbol a plain dynamic size; ints and fixed symbols (D, C8 ...) static."""
    stride = spec.image.stride
    bases: dict[str, Any] = {}
    out: dict[str, dict[int, Any]] = {}
    for tensor in graph.inputs:
        axes = {}
        for axis, dim in enumerate(tensor.shape):
            if isinstance(dim, int) or spec.dims.get(dim) is not None:
                continue
            name, _, div = dim.partition("/")
            if name in ("H", "W"):
                base = bases.setdefault(name, Dim(f"{name}_{stride}", min=1, max=4096 // stride))
                axes[axis] = (stride // int(div or 1)) * base
            else:
                axes[axis] = bases.setdefault(name, Dim(name, min=1, max=1 << 16))
        out[tensor.name] = axes
    return out


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """Silence the dynamo exporter's known, harmless chatter (torchvision ops it skips, a pytree deprecation, the
    shared-axis rename note); its progress prints go to stderr, since stdout carries the command's JSON report."""
    registration = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registration.level
    registration.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(sys.stderr):
            warnings.filterwarnings("ignore", message=r".*LeafSpec.*is deprecated", category=FutureWarning)
            warnings.filterwarnings("ignore", message=r"# The axis name: .* will not be used", category=UserWarning)
            yield
    finally:
        registration.setLevel(level)


def stamp(proto: onnx.ModelProto, metadata: dict[str, str]) -> None:
    """Add ``metadata`` to ``proto``'s ``metadata_props``."""
    for key, value in metadata.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value


def export_graph(wrapper: nn.Module, spec: Spec, graph: GraphSpec, example: OrderedDict[str, torch.Tensor],
                 metadata: dict[str, str]) -> onnx.ModelProto:
    """Export one wrapper with the dynamo exporter; return the ModelProto with ``metadata`` stamped in."""
    params = list(inspect.signature(wrapper.forward).parameters)
    if params != list(example):
        raise ValueError(f"{type(wrapper).__name__}.forward takes {params}, the spec's {graph.name} inputs are "
                         f"{list(example)}")
    with _quiet_exporter():
        program = torch.onnx.export(
            wrapper.eval(), tuple(example.values()), input_names=list(example),
            output_names=list(graph.output_names), opset_version=OPSET, dynamo=True,
            dynamic_shapes=dynamic_shapes(spec, graph), external_data=False, verbose=False)
    proto = program.model_proto
    strip_source_info(proto)
    stamp(proto, metadata)
    onnx.checker.check_model(proto)
    return proto


def export_backbone(backbone: Backbone, spec: Spec) -> onnx.ModelProto:
    """The backbone graph of a bare frozen backbone through :func:`export_graph` (the spec's names and dynamic
    axes, example image (1, EXAMPLE_SIZES H, W, 3) uint8), unstamped: the feature cache's, never shipped."""
    graph = spec.graphs["backbone"]
    image = torch.zeros(1, EXAMPLE_SIZES["H"], EXAMPLE_SIZES["W"], 3, dtype=torch.uint8)
    return export_graph(BackboneGraph(backbone, spec.image), spec, graph,
                        OrderedDict([(graph.input_names[0], image)]), {})


def strip_source_info(proto: onnx.ModelProto) -> None:
    """Drop what the exporter records of the exporting machine's source tree: per-node stack traces and source
    locations (``metadata_props``, ``doc_string``) of the graph and its functions. A bundle is shipped: it must not
    carry the paths of the machine that built it, and onnxruntime reads neither."""
    graphs = [proto.graph] + [f for f in proto.functions]
    for g in graphs:
        for node in g.node:
            node.doc_string = ""
            del node.metadata_props[:]
    proto.graph.doc_string = ""
