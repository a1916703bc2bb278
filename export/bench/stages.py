"""What the benchmark times and on what: a per-stage clock, synthetic scenes, letterbox overrides.

A timed prediction is one call of the runtime's one sampler, :meth:`catfree3d.runtime.sampler.Sampler.predict`,
with a :class:`StageClock` as its ``clock``, over an onnxruntime engine (:class:`catfree3d.runtime.pipeline.
OrtEngine`, exactly what the Pipeline runs) or the torch engine (:class:`catfree3d.export.torch_engine.
TorchEngine`). Stage names (milliseconds in reports) are the sampler's: model stages ``backbone``,
``prompt_encoder``, ``denoise_1`` ... ``denoise_S``; numpy glue :data:`GLUE_STAGES`.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Iterator

import numpy as np

from catfree3d.models_spec import ImageSpec, Spec
from catfree3d.runtime.sampler import GLUE_STAGES

__all__ = ["GLUE_STAGES", "Scene", "StageClock", "letterbox_spec", "make_scene"]


class StageClock:
    """Wall-clock seconds per stage name for one run; a stage entered several times accumulates."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - start


@dataclass(frozen=True)
class Scene:
    """A synthetic benchmark input: image (H, W, 3) uint8 RGB, boxes (N, 4) xyxy px, depths (N,) m, K (3, 3)."""

    image: np.ndarray
    boxes: np.ndarray
    depths: np.ndarray
    K: np.ndarray


def make_scene(size: int, objects: int, seed: int = 0) -> Scene:
    """A ``size`` x ``size`` noise image with ``objects`` boxes of 5-40% of the side inside it, depths 1-10 m
    and a 60-degree pinhole camera (latency does not depend on the content, only on these sizes, but for the
    refinement of tight boxes, which predicts again the objects whose box it moves: on this noise image it moves
    every box, its most costly case)."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
    wh = rng.uniform(0.05, 0.4, (objects, 2)) * size
    xy = rng.uniform(0.0, 1.0, (objects, 2)) * (size - 1 - wh)
    f = size / (2.0 * np.tan(np.radians(30.0)))
    K = np.array([[f, 0.0, (size - 1) / 2.0], [0.0, f, (size - 1) / 2.0], [0.0, 0.0, 1.0]])
    return Scene(image, np.concatenate([xy, xy + wh], axis=1), rng.uniform(1.0, 10.0, objects), K)


def letterbox_spec(spec: Spec, long_side: int | None) -> ImageSpec:
    """The spec's image section, with a fixed letterbox long side (no pixel budget) when ``long_side`` is given."""
    return spec.image if long_side is None else replace(spec.image, input_long_side=int(long_side), input_pixels=None)
