"""Export a trained CatFree3D to a runtime bundle: three ONNX graphs, the trained spec and a manifest.

Each graph goes through a thin wrapper module whose forward takes exactly the spec's inputs, in order, and is
exported with ``torch.onnx.export(dynamo=True, opset 18)``; input names come from one ordered dict of example
inputs, dynamic axes only where the spec has dynamic symbols (H, W as multiples of the stride; N objects;
P proposals). The checkpoint's sha256 is stamped into every graph's ``metadata_props``. The graphs are saved
un-optimised by onnxruntime (its saved optimised graphs are specific to the machine that made them).

The export ends with checks against torch at shapes other than the export example (1 object, 1 and 37
proposals, a non-square image): every graph output within the spec's ``parity.graph_atol/graph_rtol``, and the
whole numpy runtime against the torch sampler on the same noise (corners within ``parity.corners_m``,
confidences within ``parity.confidence_abs``). A miss raises :class:`ParityError` and leaves no bundle behind.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import inspect
import json
import logging
import os
import pickle
import platform
import shutil
import subprocess
import sys
import tempfile
import warnings
from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import onnx
import onnxruntime as ort
import torch
from torch import nn
from torch.export import Dim

import catfree3d
from catfree3d.export.diffusion import sample as torch_sample
from catfree3d.export.model import CatFree3D
from catfree3d.models_spec import GraphSpec, Spec, parse_spec, template_dict
from catfree3d.runtime.bundle import (BUNDLE_FORMAT_VERSION, MANIFEST_NAME, META_CHECKPOINT, META_GRAPH, SPEC_NAME,
                                      Bundle, create_session, sha256_file)
from catfree3d.runtime.ddim import draw_noise
from catfree3d.runtime.errors import InputError
from catfree3d.runtime import box_params
from catfree3d.runtime.geometry import box_corners
from catfree3d.runtime.pipeline import Pipeline
from catfree3d.runtime.preprocess import preprocess
from catfree3d.runtime.prompts import make_prompt

#: ONNX opset of every graph (GridSample needs >= 16, the dynamo exporter >= 18).
OPSET = 18
#: Sizes of the export example; the checks run at other sizes.
EXAMPLE_SIZES = {"H": 128, "W": 128, "N": 3, "P": 5}
#: Graph checks: a non-square image with 1 and 5 objects; 1 proposal, 37 proposals.
GRAPH_CHECK_SIZES = ({"H": 96, "W": 160, "N": 1, "P": 1}, {"H": 96, "W": 160, "N": 5, "P": 37},
                     {"H": 160, "W": 96, "N": 1, "P": 37})
#: End-to-end checks (original image W x H, objects, proposals, steps, eta).
PIPELINE_CHECKS = ({"size": (150, 100), "N": 1, "P": 1, "steps": 1, "eta": 0.0},
                   {"size": (150, 100), "N": 3, "P": 37, "steps": 1, "eta": 0.0},
                   {"size": (100, 150), "N": 2, "P": 10, "steps": 3, "eta": 0.5})


class ParityError(RuntimeError):
    """onnxruntime and torch disagree beyond the spec's tolerances (the message names graph, output and error)."""


class BackboneGraph(nn.Module):
    """backbone graph: image (1, 3, H, W) -> feat8, feat16, feat32."""

    def __init__(self, model: CatFree3D) -> None:
        super().__init__()
        self.backbone = model.backbone

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.backbone(image)


class PromptEncoderGraph(nn.Module):
    """prompt_encoder graph: feat8, feat16, feat32 (one image), boxes (N, 4) input px, prompt (N, 9) -> cond (N, D)."""

    def __init__(self, model: CatFree3D) -> None:
        super().__init__()
        self.prompt_encoder = model.prompt_encoder

    def forward(self, feat8: torch.Tensor, feat16: torch.Tensor, feat32: torch.Tensor, boxes: torch.Tensor,
                prompt: torch.Tensor) -> torch.Tensor:
        return self.prompt_encoder(feat8, feat16, feat32, boxes, prompt)


class DenoiseStepGraph(nn.Module):
    """denoise_step graph: x_t (N, P, 11), t (N,), cond (N, D), prompt (N, 9) -> x0 (N, P, 11), mu (N, P)."""

    def __init__(self, model: CatFree3D) -> None:
        super().__init__()
        self.denoiser = model.denoiser

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor,
                prompt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.denoiser(x_t, t, cond, prompt)


WRAPPERS: dict[str, type[nn.Module]] = {
    "backbone": BackboneGraph, "prompt_encoder": PromptEncoderGraph, "denoise_step": DenoiseStepGraph}


def scene_inputs(spec: Spec, sizes: dict[str, int], seed: int, T: int) -> dict[str, torch.Tensor]:
    """Plausible values for every graph input name at the given sizes (H, W input px, N objects, P proposals).

    Boxes lie inside the H x W input, prompts come from :func:`make_prompt` with a pinhole K and depths of 1-10 m,
    features are non-negative (ReLU6 maps), x_t is standard normal and t integer-valued in [0, T).
    """
    rng = np.random.default_rng(seed)
    H, W, n, p = sizes["H"], sizes["W"], sizes["N"], sizes["P"]
    xy = rng.uniform(0.0, 0.6, (n, 2)) * (W, H)
    wh = rng.uniform(0.1, 0.4, (n, 2)) * (W, H)
    boxes = np.concatenate([xy, xy + wh], axis=1)
    K = np.array([[1.1 * W, 0.0, W / 2], [0.0, 1.1 * W, H / 2], [0.0, 0.0, 1.0]])
    prompt = make_prompt(spec.prompt_fields, boxes, rng.uniform(1.0, 10.0, n), K, (W, H), rng.random(n) < 0.5)
    D = spec.dims["D"] or 1
    values = {
        "image": rng.uniform(-1.0, 1.0, (1, 3, H, W)),
        "feat8": rng.uniform(0.0, 6.0, (1, 40, H // 8, W // 8)),
        "feat16": rng.uniform(0.0, 6.0, (1, 112, H // 16, W // 16)),
        "feat32": rng.uniform(0.0, 6.0, (1, 320, H // 32, W // 32)),
        "boxes": boxes,
        "prompt": prompt,
        "x_t": rng.standard_normal((n, p, len(spec.box_params.names))),
        "t": rng.integers(0, T, n).astype(np.float64),
        "cond": rng.standard_normal((n, D)),
    }
    return {k: torch.from_numpy(np.asarray(v, dtype=np.float32)) for k, v in values.items()}


def example_inputs(graph: GraphSpec, scene: dict[str, torch.Tensor]) -> OrderedDict[str, torch.Tensor]:
    """The ordered example inputs of one graph (names and order from the spec)."""
    return OrderedDict((name, scene[name]) for name in graph.input_names)


def dynamic_shapes(spec: Spec, graph: GraphSpec) -> dict[str, dict[int, Any]]:
    """torch.export dynamic shapes for a graph: H and W as multiples of the stride (``H/8`` = stride/8 * base),
    every other non-fixed symbol a plain dynamic size; ints and fixed symbols (D) static."""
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
    for key, value in metadata.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(proto)
    return proto


def filled_spec(model: CatFree3D, ranges: dict[str, list[float]] | None = None) -> Spec:
    """The template spec with the model's trained values: schedule table, T, objective, box normalisation, D, and
    the ``training_ranges`` recorded by training (None: none recorded)."""
    cfg = model.config
    data = template_dict()
    data["diffusion"].update(T=int(cfg.T), schedule=cfg.schedule, objective=cfg.objective,
                             regress_t=int(cfg.regress_t),
                             alphas_cumprod=[float(a) for a in np.asarray(model.alphas_cumprod, dtype=np.float64)])
    data["box_params"].update(log_dims_range=float(cfg.log_dims_range), scale=float(cfg.scale))
    data["dims"]["D"] = int(cfg.d_model)
    data["training_ranges"] = ranges
    return parse_spec(data, source=SPEC_NAME, trained=True)


def _git_commit() -> dict[str, Any]:
    """HEAD commit of the checkout this file lives in, and whether the tree has changes (None outside git)."""
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        status = ["git", "--no-optional-locks", "status", "--porcelain", "--untracked-files=no"]
        dirty = subprocess.run(status, cwd=here, capture_output=True, text=True, timeout=10,
                               check=True).stdout.strip() != ""
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": dirty}


def _portable(value: Any) -> Any:
    """JSON-safe copy of checkpoint records in which absolute paths are reduced to their file name (a bundle is
    shipped: it must not carry the paths of the machine that trained it)."""
    if isinstance(value, dict):
        return {str(k): _portable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_portable(v) for v in value]
    if isinstance(value, (str, Path)):
        text = str(value)
        return Path(text).name if os.path.isabs(text) else text
    if isinstance(value, (np.generic,)):
        return value.item()
    if isinstance(value, (int, float, bool)) or value is None:
        return value
    return repr(value)


def _progress(callback: Callable[[str], None] | None, message: str) -> None:
    if callback is not None:
        callback(message)


def export_bundle(model: CatFree3D, out: str | Path, checkpoint: dict[str, Any], *,
                  calib_images: list[np.ndarray] | None = None,
                  progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Export ``model`` to the bundle folder ``out`` (replaced as a whole only once every check passed).

    ``checkpoint`` holds ``sha256`` (of the checkpoint file), ``file`` (its name) and the checkpoint dict's
    ``step``, ``train_config``, ``config`` and ``metrics`` when known. ``calib_images`` (RGB uint8 images of the
    training domain) adds the static-QDQ int8 backbone variant. Returns the export report (also in the manifest).
    """
    out = Path(out)
    if out.exists() and not (out.is_dir() and (not any(out.iterdir()) or (out / MANIFEST_NAME).is_file())):
        raise InputError(f"{out}: exists and is not a bundle folder; refusing to replace it")
    model = model.eval()
    spec = filled_spec(model, checkpoint.get("training_ranges"))
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    staging.chmod(0o777 & ~_umask())  # mkdtemp makes it private; a bundle folder gets the usual permissions
    try:
        with torch.no_grad():
            report = _write_bundle(model, spec, staging, checkpoint, calib_images, progress)
        _replace_dir(staging, out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return report


def _write_bundle(model: CatFree3D, spec: Spec, folder: Path, checkpoint: dict[str, Any],
                  calib_images: list[np.ndarray] | None, progress: Callable[[str], None] | None) -> dict[str, Any]:
    metadata = {META_CHECKPOINT: checkpoint["sha256"], "catfree3d.version": catfree3d.__version__,
                "catfree3d.spec_format_version": str(spec.data["format_version"])}
    scene = scene_inputs(spec, EXAMPLE_SIZES, seed=0, T=spec.diffusion.T)
    ir_versions = set()
    for name, graph in spec.graphs.items():
        _progress(progress, f"exporting {graph.file}")
        proto = export_graph(WRAPPERS[name](model), spec, graph, example_inputs(graph, scene),
                             {**metadata, META_GRAPH: name})
        ir_versions.add(proto.ir_version)
        onnx.save_model(proto, folder / graph.file)
    (folder / SPEC_NAME).write_text(spec.to_json(), encoding="utf-8")

    variants = {}
    if calib_images:
        _progress(progress, "quantising the backbone (static QDQ int8)")
        variants["int8"] = quantize_backbone(folder / spec.graphs["backbone"].file, folder, spec, calib_images,
                                             {**metadata, META_GRAPH: "backbone"})

    manifest = {
        "format_version": BUNDLE_FORMAT_VERSION,
        "catfree3d_version": catfree3d.__version__,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "checkpoint": {"sha256": checkpoint["sha256"], "file": checkpoint.get("file"),
                       "step": checkpoint.get("step")},
        "git": _git_commit(),
        "versions": {"torch": torch.__version__, "onnx": onnx.__version__, "onnxruntime": ort.__version__,
                     "python": platform.python_version(), "opset": OPSET, "ir_version": max(ir_versions)},
        "training": _portable({"model_config": checkpoint.get("config"), "train_config": checkpoint.get("train_config"),
                               "metrics": checkpoint.get("metrics")}),
        "variants": variants,
    }
    _write_manifest(folder, manifest)

    _progress(progress, "checking onnxruntime against torch")
    checks = {"graphs": check_graphs(model, folder, spec), "pipeline": check_pipeline(model, folder)}
    manifest["export_check"] = checks
    _write_manifest(folder, manifest)
    return {"bundle_files": manifest["files"], "checkpoint_sha256": checkpoint["sha256"], "export_check": checks,
            "variants": variants}


def _write_manifest(folder: Path, manifest: dict[str, Any]) -> None:
    """Hash every file of the folder (but the manifest) into ``manifest["files"]`` and write the manifest."""
    manifest["files"] = {p.name: {"sha256": sha256_file(p), "size": p.stat().st_size}
                         for p in sorted(folder.iterdir()) if p.is_file() and p.name != MANIFEST_NAME}
    (folder / MANIFEST_NAME).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _replace_dir(staging: Path, out: Path) -> None:
    """Move the finished bundle into place: the old folder is renamed aside first and removed last."""
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
        os.replace(out, old / out.name)
    os.replace(staging, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


#: Held-out images (of the calibration set) on which the int8 backbone's features are compared with fp32.
INT8_HOLDOUT = 8
#: Smallest acceptable mean cosine between int8 and fp32 features (DESIGN.md section 5 measured 0.98).
INT8_MIN_COSINE = 0.9


def quantize_backbone(fp32_path: Path, folder: Path, spec: Spec, images: list[np.ndarray],
                      metadata: dict[str, str]) -> dict[str, Any]:
    """Static QDQ int8 backbone (per-channel int8 weights, uint8 activations, MinMax calibration on ``images``).

    Never dynamic quantisation (5-16x slower here, DESIGN.md section 5). The last :data:`INT8_HOLDOUT` images are
    held out to compare features with fp32 (mean cosine per output; ParityError below :data:`INT8_MIN_COSINE`).
    Writes ``backbone_int8.onnx`` into ``folder``; returns the manifest's variant record.
    """
    from onnxruntime.quantization import (CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType,
                                          quantize_static)
    from onnxruntime.quantization.shape_inference import quant_pre_process

    if len(images) < 2:
        raise InputError(f"int8 calibration needs at least 2 images, got {len(images)}")
    tensors = [preprocess(image, spec.image)[0] for image in images]
    holdout = min(INT8_HOLDOUT, len(tensors) // 2)
    calib, check = tensors[:-holdout], tensors[-holdout:]
    input_name = spec.graphs["backbone"].input_names[0]

    class _Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self._items = iter(calib)

        def get_next(self) -> dict[str, np.ndarray] | None:
            item = next(self._items, None)
            return None if item is None else {input_name: item}

    target = folder / "backbone_int8.onnx"
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        pre, quant = Path(tmp) / "pre.onnx", Path(tmp) / "quant.onnx"
        quant_pre_process(str(fp32_path), str(pre), skip_symbolic_shape=True)
        quantize_static(str(pre), str(quant), _Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        calibrate_method=CalibrationMethod.MinMax)
        proto = onnx.load(str(quant))
    del proto.metadata_props[:]
    for key, value in metadata.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save_model(proto, target)

    fp32 = create_session(fp32_path, ["CPUExecutionProvider"])
    int8 = create_session(target, ["CPUExecutionProvider"])
    names = list(spec.graphs["backbone"].output_names)
    cosines = {name: [] for name in names}
    for tensor in check:
        for name, a, b in zip(names, fp32.run(names, {input_name: tensor}), int8.run(names, {input_name: tensor})):
            a, b = a.ravel().astype(np.float64), b.ravel().astype(np.float64)
            cosines[name].append(float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12)))
    mean_cosine = {name: float(np.mean(v)) for name, v in cosines.items()}
    if min(mean_cosine.values()) < INT8_MIN_COSINE:
        raise ParityError(f"int8 backbone: feature cosine vs fp32 {mean_cosine} below {INT8_MIN_COSINE}")
    return {"graphs": {"backbone": target.name},
            "quantization": {"format": "QDQ", "weights": "int8 per-channel", "activations": "uint8",
                             "calibration": "MinMax", "calibration_images": len(calib)},
            "feature_cosine_vs_fp32": mean_cosine, "holdout_images": len(check)}


@torch.no_grad()
def check_graphs(model: CatFree3D, folder: Path, spec: Spec) -> dict[str, float]:
    """Every graph's outputs under onnxruntime against torch at :data:`GRAPH_CHECK_SIZES`; ParityError beyond
    ``graph_atol + graph_rtol * |torch|``. Returns the largest absolute error per graph output."""
    worst: dict[str, float] = {}
    for name, graph in spec.graphs.items():
        session = create_session(folder / graph.file, ["CPUExecutionProvider"])
        wrapper = WRAPPERS[name](model).eval()
        for i, sizes in enumerate(GRAPH_CHECK_SIZES):
            inputs = example_inputs(graph, scene_inputs(spec, sizes, seed=100 + i, T=spec.diffusion.T))
            expected = wrapper(*inputs.values())
            expected = expected if isinstance(expected, tuple) else (expected,)
            got = session.run(list(graph.output_names), {k: v.numpy() for k, v in inputs.items()})
            for out_name, e, g in zip(graph.output_names, expected, got):
                key = f"{name}.{out_name}"
                _compare(key, sizes, e.numpy(), g, spec.parity.graph_atol, spec.parity.graph_rtol)
                worst[key] = max(worst.get(key, 0.0), float(np.max(np.abs(e.numpy() - g), initial=0.0)))
    return worst


def _compare(what: str, sizes: dict[str, int], expected: np.ndarray, got: np.ndarray, atol: float,
             rtol: float) -> None:
    if expected.shape != got.shape:
        raise ParityError(f"{what} at {sizes}: onnxruntime shape {got.shape}, torch {expected.shape}")
    excess = np.abs(got - expected) - (atol + rtol * np.abs(expected))
    if not np.all(np.isfinite(got)) or np.any(excess > 0):
        worst = float(np.nanmax(np.abs(got - expected)))
        raise ParityError(f"{what} at {sizes}: onnxruntime differs from torch by up to {worst:.3g} "
                          f"(tolerance {atol} + {rtol} * |torch|)")


def check_pipeline(model: CatFree3D, folder: Path) -> dict[str, float]:
    """The numpy runtime on the bundle against the torch modules + torch DDIM sampler on the same noise.

    For each of :data:`PIPELINE_CHECKS`: every proposal's corners within ``parity.corners_m`` and confidence within
    ``parity.confidence_abs``, else ParityError. Returns the largest corner (m) and confidence errors.
    """
    pipe = Pipeline(Bundle.load(folder))
    tol = pipe.spec.parity
    worst = {"corners_m": 0.0, "confidence": 0.0}
    for i, case in enumerate(PIPELINE_CHECKS):
        errors = compare_with_torch(model, pipe, *_check_scene(case["size"], case["N"], seed=200 + i),
                                    samples=case["P"], steps=case["steps"], eta=case["eta"], seed=i)
        if errors["corners_m"] > tol.corners_m or errors["confidence"] > tol.confidence_abs:
            raise ParityError(f"runtime vs torch sampler at {case}: corners differ by {errors['corners_m']:.3g} m "
                              f"(tolerance {tol.corners_m}), confidences by {errors['confidence']:.3g} "
                              f"(tolerance {tol.confidence_abs})")
        worst = {k: max(worst[k], errors[k]) for k in worst}
    return worst


def _check_scene(size: tuple[int, int], n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A random RGB image of ``size`` (W, H), n boxes inside it, depths 1-10 m and a pinhole K."""
    rng = np.random.default_rng(seed)
    W, H = size
    image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    xy = rng.uniform(0.0, 0.6, (n, 2)) * (W, H)
    boxes = np.concatenate([xy, xy + rng.uniform(0.1, 0.4, (n, 2)) * (W, H)], axis=1)
    K = np.array([[1.2 * W, 0.0, W / 2 - 3], [0.0, 1.2 * W, H / 2 + 2], [0.0, 0.0, 1.0]])
    return image, boxes, rng.uniform(1.0, 10.0, n), K


@torch.no_grad()
def compare_with_torch(model: CatFree3D, pipe: Pipeline, image: np.ndarray, boxes: np.ndarray, depths: np.ndarray,
                       K: np.ndarray, samples: int, steps: int, eta: float, seed: int) -> dict[str, float]:
    """Largest differences between the runtime and torch on one image: every proposal's corners (m) and
    confidence, the torch side fed the runtime's preprocessing, prompts and noise (draw_noise of ``seed``)."""
    spec = pipe.spec
    surface = np.arange(len(boxes)) % 2 == 1
    conditions = pipe.encode_prompts(pipe.encode_image(image), boxes, depths, K, surface)
    got = pipe.sample(conditions, samples=samples, steps=steps, seed=seed, eta=eta)
    tensor, transform = preprocess(image, spec.image)
    feats = model.backbone(torch.from_numpy(tensor))
    boxes_in = torch.from_numpy(transform.boxes_to_input(boxes).astype(np.float32))
    prompt = torch.from_numpy(conditions.prompt)
    cond = model.prompt_encoder(*feats, boxes_in, prompt)
    x_T, step_noise = draw_noise(np.random.default_rng(seed), len(boxes), samples, steps, eta,
                                 len(spec.box_params.names))
    as_t = lambda a: torch.from_numpy(np.asarray(a, dtype=np.float32))  # noqa: E731
    ref = torch_sample(model, cond, prompt, as_t(x_T), steps=steps, eta=eta,
                       step_noise=None if step_noise is None else [as_t(a) for a in step_noise])
    frame = (boxes, depths, surface, K, np.asarray(transform.original_size, dtype=np.float64))

    def corners(params: np.ndarray) -> np.ndarray:
        return box_corners(*box_params.decode(spec.box_params, params, *frame))

    ref_params = ref["proposal_params"].numpy().astype(np.float64)
    ref_mu = ref["proposal_mu"].numpy().astype(np.float64)
    return {"corners_m": float(np.max(np.abs(corners(got.params) - corners(ref_params)))),
            "confidence": float(np.max(np.abs(np.exp(-got.mu) - np.exp(-ref_mu))))}


def checkpoint_record(path: Path, checkpoint: dict[str, Any]) -> dict[str, Any]:
    """What the manifest records of a checkpoint file: sha256, name, step, configs and metrics."""
    return {"sha256": sha256_file(path), "file": path.name, "step": checkpoint.get("step"),
            "config": checkpoint.get("config"), "train_config": checkpoint.get("train_config"),
            "metrics": checkpoint.get("metrics"), "training_ranges": checkpoint.get("training_ranges")}


def load_checkpoint(path: str | Path) -> tuple[CatFree3D, dict[str, Any]]:
    """The model (eval mode) of a checkpoint file and its manifest record; InputError for a missing/bad file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: checkpoint not found")
    try:
        # weights_only=False: a catfree3d checkpoint also stores optimiser and RNG state (numpy arrays); only
        # load checkpoints you trained or trust.
        checkpoint = torch.load(path, map_location="cpu", weights_only=False)
        model = CatFree3D.from_checkpoint(checkpoint)
    except (OSError, RuntimeError, KeyError, TypeError, ValueError, EOFError, pickle.UnpicklingError) as exc:
        raise InputError(f"{path}: not a catfree3d checkpoint ({type(exc).__name__}: {exc})") from None
    return model, checkpoint_record(path, checkpoint)


def iter_calibration_images(data_json: Path, limit: int) -> Iterator[np.ndarray]:
    """Up to ``limit`` RGB images of an Omni3D-format dataset (evenly spread over its images)."""
    import cv2

    from catfree3d.data import load_omni3d

    records = load_omni3d(data_json).images
    if not records:
        raise InputError(f"{data_json}: has no images to calibrate on")
    for i in np.linspace(0, len(records) - 1, min(limit, len(records))).round().astype(int):
        bgr = cv2.imread(str(records[i].file_path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(f"{records[i].file_path}: cannot read image")
        yield np.ascontiguousarray(bgr[:, :, ::-1])


def export_checkpoint(ckpt: str | Path, out: str | Path, calib: str | Path | None = None, calib_images: int = 64,
                      progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """``catfree3d export``: checkpoint file -> bundle folder (see :func:`export_bundle`)."""
    _progress(progress, f"loading {Path(ckpt).name}")
    model, record = load_checkpoint(ckpt)
    images = list(iter_calibration_images(Path(calib), calib_images)) if calib is not None else None
    return export_bundle(model, out, record, calib_images=images, progress=progress)

