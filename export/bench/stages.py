"""The inference pipeline cut into timed stages, run by onnxruntime or by the torch modules (same numpy glue).

:func:`staged_predict` replays :meth:`catfree3d.runtime.pipeline.Pipeline.predict` step by step with the
runtime's own public functions (letterbox, prompt vectors, noise, DDIM step, box decoding) and times every stage
with a :class:`StageClock`. The model stages go through an *engine*: :class:`OrtEngine` (the bundle's
onnxruntime sessions: exactly what the Pipeline runs) or :class:`TorchEngine` (the checkpoint's torch modules in
eager mode and the torch DDIM update). A test checks that the onnxruntime replay gives the Pipeline's boxes.

Stage names (milliseconds in reports): model stages ``backbone``, ``prompt_encoder``, ``denoise_1`` ...
``denoise_S`` (one per DDIM step); numpy glue ``preprocess`` (letterbox + normalise), ``prompt_vectors``
(prompt vectors + box mapping into the letterboxed frame), ``ddim`` (noise and the DDIM arithmetic of every
step), ``selection`` (min-mu proposal) and ``decode`` (camera-frame boxes and corners).
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any, Iterator, Protocol, Sequence

import numpy as np

from catfree3d.models_spec import ImageSpec, Spec
from catfree3d.runtime.bundle import Bundle
from catfree3d.runtime.ddim import ddim_step, draw_noise, time_pairs
from catfree3d.runtime.geometry import box_corners, decode_box
from catfree3d.runtime.preprocess import preprocess
from catfree3d.runtime.prompts import make_prompt

#: Stages that are numpy glue around the graphs (everything else is a model stage).
GLUE_STAGES = ("preprocess", "prompt_vectors", "ddim", "selection", "decode")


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
    and a 60-degree pinhole camera (latency does not depend on the content, only on these sizes)."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
    wh = rng.uniform(0.05, 0.4, (objects, 2)) * size
    xy = rng.uniform(0.0, 1.0, (objects, 2)) * (size - 1 - wh)
    f = size / (2.0 * np.tan(np.radians(30.0)))
    K = np.array([[f, 0.0, (size - 1) / 2.0], [0.0, f, (size - 1) / 2.0], [0.0, 0.0, 1.0]])
    return Scene(image, np.concatenate([xy, xy + wh], axis=1), rng.uniform(1.0, 10.0, objects), K)


class Engine(Protocol):
    """The model side of a staged run: three graph calls plus the DDIM update and the selection in its own arrays."""

    name: str

    def native(self, array: np.ndarray) -> Any: ...
    def state(self, array: np.ndarray) -> Any: ...
    def backbone(self, image: np.ndarray) -> Any: ...
    def prompt_encoder(self, feats: Any, boxes: Any, prompt: Any) -> Any: ...
    def denoise(self, x: Any, t: int, cond: Any, prompt: Any) -> tuple[Any, Any]: ...
    def ddim(self, x: Any, x0: Any, t_now: int, t_next: int, eta: float, noise: np.ndarray | None) -> Any: ...
    def select(self, x: Any, mu: Any) -> tuple[np.ndarray, np.ndarray]: ...


class OrtEngine:
    """The bundle's graphs as onnxruntime sessions on the shared thread pool (``Bundle.open_sessions``)."""

    def __init__(self, bundle: Bundle, providers: Sequence[str] | str | None = None, threads: int | None = None,
                 name: str = "onnxruntime") -> None:
        self.name = name
        self.spec = bundle.spec
        self.sessions = bundle.open_sessions(providers, threads)
        self.providers = tuple(self.sessions["backbone"].get_providers())
        self._alphas = np.asarray(self.spec.diffusion.alphas_cumprod, dtype=np.float64)

    def _run(self, graph: str, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        return self.sessions[graph].run(list(self.spec.graphs[graph].output_names), feeds)

    def native(self, array: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(array, dtype=np.float32)

    def state(self, array: np.ndarray) -> np.ndarray:
        return array  # the runtime keeps x_t in float64 between steps (cast to float32 for each graph run)

    def backbone(self, image: np.ndarray) -> dict[str, np.ndarray]:
        graph = self.spec.graphs["backbone"]
        return dict(zip(graph.output_names, self._run("backbone", {graph.input_names[0]: image})))

    def prompt_encoder(self, feats: dict[str, np.ndarray], boxes: np.ndarray, prompt: np.ndarray) -> np.ndarray:
        return self._run("prompt_encoder", {**feats, "boxes": boxes, "prompt": prompt})[0]

    def denoise(self, x: np.ndarray, t: int, cond: np.ndarray, prompt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        feeds = {"x_t": np.ascontiguousarray(x, dtype=np.float32),
                 "t": np.full((cond.shape[0],), float(t), dtype=np.float32), "cond": cond, "prompt": prompt}
        x0, mu = self._run("denoise_step", feeds)
        return x0, mu

    def ddim(self, x: np.ndarray, x0: np.ndarray, t_now: int, t_next: int, eta: float,
             noise: np.ndarray | None) -> np.ndarray:
        return ddim_step(x, x0, t_now, t_next, self._alphas, eta, noise)

    def select(self, x: np.ndarray, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        params, mu = np.asarray(x, dtype=np.float64), np.asarray(mu, dtype=np.float64)
        best, rows = np.argmin(mu, axis=1), np.arange(mu.shape[0])
        return params[rows, best], mu[rows, best]


class TorchEngine:
    """The checkpoint's torch modules (``catfree3d.export.model.CatFree3D``) in eager mode, no autograd."""

    def __init__(self, model: Any) -> None:
        import torch

        from catfree3d.export.diffusion import ddim_update

        self.name = "torch"
        self._torch, self._ddim_update, self.model = torch, ddim_update, model.eval()

    def native(self, array: np.ndarray) -> Any:
        return self._torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32))

    def state(self, array: np.ndarray) -> Any:
        return self.native(array)

    def backbone(self, image: np.ndarray) -> Any:
        with self._torch.inference_mode():
            return self.model.backbone(self._torch.from_numpy(image))

    def prompt_encoder(self, feats: Any, boxes: Any, prompt: Any) -> Any:
        with self._torch.inference_mode():
            return self.model.prompt_encoder(*feats, boxes, prompt)

    def denoise(self, x: Any, t: int, cond: Any, prompt: Any) -> tuple[Any, Any]:
        with self._torch.inference_mode():
            return self.model.denoiser(x, self._torch.full((cond.shape[0],), float(t)), cond, prompt)

    def ddim(self, x: Any, x0: Any, t_now: int, t_next: int, eta: float, noise: np.ndarray | None) -> Any:
        with self._torch.inference_mode():
            return self._ddim_update(x, x0, t_now, t_next, self.model.alphas_cumprod, eta,
                                     None if noise is None else self.native(noise))

    def select(self, x: Any, mu: Any) -> tuple[np.ndarray, np.ndarray]:
        rows = self._torch.arange(mu.shape[0])
        best = mu.argmin(dim=1)
        return x[rows, best].double().numpy(), mu[rows, best].double().numpy()


def letterbox_spec(spec: Spec, long_side: int | None) -> ImageSpec:
    """The spec's image section, with the letterbox long side replaced when ``long_side`` is given."""
    return spec.image if long_side is None else replace(spec.image, input_long_side=int(long_side))


def staged_predict(engine: Engine, spec: Spec, scene: Scene, samples: int, steps: int, clock: StageClock,
                   image_spec: ImageSpec | None = None, seed: int = 0) -> dict[str, np.ndarray]:
    """One prediction of ``scene`` as Pipeline.predict makes it (spec's eta, noise of ``seed``), every stage
    timed into ``clock``. Returns the chosen boxes: ``corners`` (N, 8, 3) m and ``mu`` (N,)."""
    df, bp = spec.diffusion, spec.box_params
    eta = spec.sampling.eta
    size = (scene.image.shape[1], scene.image.shape[0])
    with clock("preprocess"):
        tensor, transform = preprocess(scene.image, image_spec or spec.image)
    with clock("backbone"):
        feats = engine.backbone(tensor)
    with clock("prompt_vectors"):
        prompt_np = make_prompt(scene.boxes, scene.depths, scene.K, size)
        boxes = engine.native(transform.boxes_to_input(scene.boxes))
        prompt = engine.native(prompt_np)
    with clock("prompt_encoder"):
        cond = engine.prompt_encoder(feats, boxes, prompt)
    with clock("ddim"):
        n, width = len(scene.boxes), len(bp.names)
        if df.objective == "regress":
            pairs, step_noise = [(df.regress_t, -1)], None
            x = engine.state(np.zeros((n, samples, width)))
        else:
            pairs = time_pairs(df.T, steps)
            x_T, step_noise = draw_noise(np.random.default_rng(seed), n, samples, steps, eta, width)
            x = engine.state(x_T)
    for i, (t_now, t_next) in enumerate(pairs):
        with clock(f"denoise_{i + 1}"):
            x0, mu = engine.denoise(x, t_now, cond, prompt)
        with clock("ddim"):
            x = engine.ddim(x, x0, t_now, t_next, eta, None if step_noise is None else step_noise[i])
    with clock("selection"):
        params, best_mu = engine.select(x, mu)
    with clock("decode"):
        center, dims, R = decode_box(params, scene.depths, scene.K, size, bp.max_dims, bp.scale, bp.min_dim)
        corners = box_corners(center, dims, R)
    return {"corners": corners, "mu": best_mu}
