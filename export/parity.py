"""The export's checks of onnxruntime against torch, at shapes other than the export example.

:func:`check_graphs`: every graph output at :data:`GRAPH_CHECK_SIZES` (1 object, 1 and 37 proposals, non-square
images) within the spec's ``parity.graph_atol/graph_rtol``. :func:`check_pipeline`: one call of the one sampler
with each engine (the bundle's onnxruntime sessions, the torch modules) on the same inputs and seed, every
proposal's corners within ``parity.corners_m`` and confidence within ``parity.confidence_abs``. A miss raises
:class:`ParityError` (the export then leaves no bundle behind).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from catfree3d.export.graphs import example_inputs, graph_module, scene_inputs
from catfree3d.export.model import CatFree3D
from catfree3d.export.torch_engine import torch_sampler
from catfree3d.models_spec import Spec
from catfree3d.runtime.bundle import Bundle
from catfree3d.runtime.sessions import create_session
from catfree3d.runtime.pipeline import Pipeline
from catfree3d.runtime.prompts import SPREAD_WIDTH
from catfree3d.runtime.sampler import Sampler

#: Graph checks: a non-square image with 1 and 5 objects; 1 proposal, 37 proposals.
GRAPH_CHECK_SIZES = ({"H": 96, "W": 160, "N": 1, "P": 1}, {"H": 96, "W": 160, "N": 5, "P": 37},
                     {"H": 160, "W": 96, "N": 1, "P": 37})
#: End-to-end checks (original image W x H, objects, proposals, steps, eta).
PIPELINE_CHECKS = ({"size": (150, 100), "N": 1, "P": 1, "steps": 1, "eta": 0.0},
                   {"size": (150, 100), "N": 3, "P": 37, "steps": 1, "eta": 0.0},
                   {"size": (100, 150), "N": 2, "P": 10, "steps": 3, "eta": 0.5})


class ParityError(RuntimeError):
    """onnxruntime and torch disagree beyond the spec's tolerances (the message names graph, output and error)."""


@torch.no_grad()
def check_graphs(model: CatFree3D, folder: Path, spec: Spec) -> dict[str, float]:
    """Every graph's outputs under onnxruntime against torch at :data:`GRAPH_CHECK_SIZES`; ParityError beyond
    ``graph_atol + graph_rtol * |torch|``. Returns the largest absolute error per graph output."""
    worst: dict[str, float] = {}
    for name, graph in spec.graphs.items():
        session = create_session(folder / graph.file, ["CPUExecutionProvider"])
        wrapper = graph_module(name, model, spec).eval()
        for i, sizes in enumerate(GRAPH_CHECK_SIZES):
            inputs = example_inputs(graph, scene_inputs(spec, sizes, seed=100 + i))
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
    """The sampler over the bundle's onnxruntime sessions against the sampler over the torch modules.

    For each of :data:`PIPELINE_CHECKS`: every proposal's corners within ``parity.corners_m`` and confidence within
    ``parity.confidence_abs``, else ParityError. Returns the largest corner (m) and confidence errors.
    """
    pipe = Pipeline(Bundle.load(folder))
    reference = torch_sampler(model, pipe.spec)
    tol = pipe.spec.parity
    worst = {"corners_m": 0.0, "confidence": 0.0}
    for i, case in enumerate(PIPELINE_CHECKS):
        errors = compare_samplers(reference, pipe, *_check_scene(case["size"], case["N"], seed=200 + i),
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


def compare_samplers(reference: Sampler, candidate: Sampler, image: np.ndarray, boxes: np.ndarray,
                     depths: np.ndarray, K: np.ndarray, samples: int, steps: int, eta: float,
                     seed: int) -> dict[str, float]:
    """Largest differences between two samplers' predictions of one image (same inputs, same noise of ``seed``):
    every proposal's corners (m) and confidence. Every other object's depth is a surface depth where the bundle
    takes them, with a depth-map spread."""
    surface = (np.arange(len(boxes)) % 2 == 1) & ("surface" in candidate.spec.prompt_fields)
    spread = np.where(surface[:, None], np.linspace(-0.8, 0.4, SPREAD_WIDTH), np.nan)
    a, b = (s.predict(image, boxes, depths, K, samples=samples, steps=steps, seed=seed, eta=eta,
                      return_proposals=True, surface=surface, map_spread=spread).proposals
            for s in (reference, candidate))
    assert a is not None and b is not None
    return {"corners_m": float(np.max(np.abs(a["corners"] - b["corners"]))),
            "confidence": float(np.max(np.abs(a["confidence"] - b["confidence"])))}
