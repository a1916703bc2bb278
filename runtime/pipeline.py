"""The numpy + onnxruntime inference pipeline: the one :class:`~catfree3d.runtime.sampler.Sampler` over a bundle's
onnxruntime sessions.

Stages (each public, so a benchmark or an evaluation can run them apart): ``encode_image`` (letterbox + backbone,
once per image), ``encode_prompts`` (prompt vectors + prompt encoder, all objects in one batch), ``sample`` (DDIM
over all objects x proposals at once, noise from ``numpy.random.default_rng(seed)``), ``decode`` (min-mu
selection, camera-frame boxes via ``geometry.decode_box``); see :mod:`catfree3d.runtime.sampler`.

A Pipeline holds only its immutable bundle, spec and onnxruntime sessions (whose ``run`` is thread-safe), so one
instance may serve several threads. Results depend only on the inputs and the seed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from catfree3d.runtime.bundle import Bundle
from catfree3d.runtime.sampler import (
    Conditions,
    ImageFeatures,
    ObjectPrompts,
    Prediction,
    Sampler,
    Samples,
    check_objects,
    positive_int,
)

__all__ = ["Conditions", "ImageFeatures", "ObjectPrompts", "OrtEngine", "Pipeline", "Prediction", "Samples", "check_objects",
           "positive_int"]


#: The prompt encoder runs on at most this many boxes per call. Its working memory grows with the boxes of a call,
#: and onnxruntime's arena keeps a second planned block from the second call of a shape on (about 0.65 GB more for
#: 1,000 boxes), so without chunks the second view, or a second image, of a thousand-box prediction would need
#: twice the memory of the first. Objects are independent, so chunks give the same conditions.
PROMPT_CHUNK = 256


class OrtEngine:
    """The :class:`~catfree3d.runtime.sampler.Engine` of a bundle: its graphs as onnxruntime sessions on the
    shared thread pool (``Bundle.open_sessions``); feeds and fetches named by the spec, in the spec's order. The
    prompt encoder sees at most :data:`PROMPT_CHUNK` boxes per call."""

    def __init__(self, bundle: Bundle, providers: Sequence[str] | str | None = None,
                 threads: int | None = None) -> None:
        self.spec = bundle.spec
        self.sessions = bundle.open_sessions(providers, threads)
        self.providers = tuple(self.sessions["backbone"].get_providers())
        graphs = self.spec.graphs
        self._io = {name: (graph.input_names, list(graph.output_names)) for name, graph in graphs.items()}

    def _run(self, graph: str, *inputs: np.ndarray) -> list[np.ndarray]:
        names, outputs = self._io[graph]
        return self.sessions[graph].run(outputs, dict(zip(names, inputs, strict=True)))

    def encode_image(self, image: np.ndarray) -> tuple[np.ndarray, ...]:
        return tuple(self._run("backbone", image))

    def encode_prompts(self, features: tuple[np.ndarray, ...], boxes: np.ndarray,
                       prompt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        chunks = [self._run("prompt_encoder", *features, boxes[i:i + PROMPT_CHUNK], prompt[i:i + PROMPT_CHUNK])[0]
                  for i in range(0, max(len(boxes), 1), PROMPT_CHUNK)]
        return np.concatenate(chunks) if len(chunks) > 1 else chunks[0], prompt

    def denoise(self, x_t: np.ndarray, t: np.ndarray, cond: np.ndarray,
                prompt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x0, mu = self._run("denoise_step", x_t, t, cond, prompt)
        return x0, mu


class Pipeline(Sampler):
    """Inference with a verified bundle on the given execution providers (CPU default) and thread count.

    ``threads`` sizes onnxruntime's process-wide thread pool (created once per process, shared by all sessions;
    None: ORT's default or the existing pool). See :func:`catfree3d.runtime.bundle.shared_thread_pool`.
    ``mirror``: also predict in the mirrored image (None: the bundle's ``sampling.mirror``); ``refine``: refine
    tight 2D boxes before a second prompt pass (None: where the bundle's spec has ``sampling.refine``); see
    :class:`~catfree3d.runtime.sampler.Sampler`.
    """

    def __init__(self, bundle: Bundle | str | Path, providers: Sequence[str] | str | None = None,
                 threads: int | None = None, mirror: bool | None = None, refine: bool | None = None) -> None:
        self.bundle = bundle if isinstance(bundle, Bundle) else Bundle.load(bundle)
        engine = OrtEngine(self.bundle, providers, threads)
        super().__init__(engine, self.bundle.spec, mirror=mirror, refine=refine)
        self.providers = engine.providers
