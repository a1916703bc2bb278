"""The numpy + onnxruntime inference pipeline: image -> features -> per-object conditions -> DDIM -> 3D boxes.

Stages (each public, so a benchmark can time them): :meth:`Pipeline.encode_image` (letterbox + backbone, once
per image), :meth:`Pipeline.encode_prompts` (prompt vectors + prompt encoder, all objects in one batch),
:meth:`Pipeline.sample` (DDIM over all objects x proposals at once, noise from ``numpy.random.default_rng(seed)``),
:meth:`Pipeline.decode` (selection of the min-mu proposal, camera-frame boxes via ``geometry.decode_box``).

A Pipeline holds only its immutable bundle, spec and onnxruntime sessions (whose ``run`` is thread-safe), so one
instance may serve several threads. Results depend only on the inputs and the seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from catfree3d.models_spec import Spec
from catfree3d.runtime import box_params
from catfree3d.runtime.bundle import Bundle
from catfree3d.runtime.ddim import ddim_step, draw_noise, time_pairs
from catfree3d.runtime.errors import InputError
from catfree3d.runtime.geometry import box_corners
from catfree3d.runtime.preprocess import LetterboxTransform, check_image, preprocess
from catfree3d.runtime.prompts import make_prompt


@dataclass(frozen=True)
class ImageFeatures:
    """Backbone outputs of one image (name -> (1, C, H_in/s, W_in/s) float32) and its letterbox transform."""

    feats: dict[str, np.ndarray]
    transform: LetterboxTransform


@dataclass(frozen=True)
class Conditions:
    """Per-object conditioning: ``cond`` (N, D) from the prompt encoder, the ``prompt`` vectors (N, F), and the
    prompts the box decoding needs: ``boxes`` (N, 4) xyxy px and ``depths`` (N,) m of the original image,
    ``surface`` (N,) bool (depth of the visible surface, not the centre), ``K`` (3, 3), ``image_size`` (W, H)."""

    cond: np.ndarray
    prompt: np.ndarray
    boxes: np.ndarray
    depths: np.ndarray
    surface: np.ndarray
    K: np.ndarray
    image_size: tuple[int, int]


@dataclass(frozen=True)
class Samples:
    """Sampled proposals: box parameters ``params`` (N, P, 11) float64 and uncertainties ``mu`` (N, P)."""

    params: np.ndarray
    mu: np.ndarray


@dataclass(frozen=True)
class Prediction:
    """Camera-frame boxes, one per object: center (N, 3) m, dims (N, 3) [w, h, l] m, R (N, 3, 3), corners
    (N, 8, 3) m, confidence = exp(-mu) (N,), mu (N,), params (N, F). ``proposals`` (when asked for) holds
    params (N, P, F), mu (N, P), confidence (N, P) and corners (N, P, 8, 3) of every proposal.
    ``out_of_range`` (N,) lists, per object, why the input or result lies outside what the bundle was trained on
    (empty: inside; see :func:`range_flags`)."""

    center: np.ndarray
    dims: np.ndarray
    R: np.ndarray
    corners: np.ndarray
    confidence: np.ndarray
    mu: np.ndarray
    params: np.ndarray
    proposals: dict[str, np.ndarray] | None = None
    out_of_range: tuple[tuple[str, ...], ...] = ()


class Pipeline:
    """Inference with a verified bundle on the given execution providers (CPU default) and thread count.

    ``threads`` sizes onnxruntime's process-wide thread pool (created once per process, shared by all sessions;
    None: ORT's default or the existing pool). See :func:`catfree3d.runtime.bundle.shared_thread_pool`.
    """

    def __init__(self, bundle: Bundle | str | Path, providers: Sequence[str] | str | None = None,
                 threads: int | None = None) -> None:
        self.bundle = bundle if isinstance(bundle, Bundle) else Bundle.load(bundle)
        self.spec = self.bundle.spec
        self._sessions = self.bundle.open_sessions(providers, threads)
        self.providers = tuple(self._sessions["backbone"].get_providers())
        self._alphas = np.asarray(self.spec.diffusion.alphas_cumprod, dtype=np.float64)

    def _run(self, graph: str, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        names = list(self.spec.graphs[graph].output_names)
        return self._sessions[graph].run(names, feeds)

    def encode_image(self, image_rgb: np.ndarray) -> ImageFeatures:
        """Letterbox, normalise and run the backbone on an (H, W, 3) uint8 RGB image."""
        tensor, transform = preprocess(image_rgb, self.spec.image)
        outputs = self._run("backbone", {self.spec.graphs["backbone"].input_names[0]: tensor})
        return ImageFeatures(dict(zip(self.spec.graphs["backbone"].output_names, outputs)), transform)

    def encode_prompts(self, features: ImageFeatures, boxes: np.ndarray, depths: np.ndarray,
                       K: np.ndarray, surface: np.ndarray | None = None) -> Conditions:
        """cond (N, D) for boxes (N, 4) xyxy original-image px, depths (N,) m and the original image's K (3, 3).

        ``surface`` (N,) bool: which depths are of the visible surface (None: all are centre depths). A bundle
        of spec format 1 has no surface prompt and refuses surface depths.
        """
        boxes, depths, K = check_objects(boxes, depths, K)
        surface = np.zeros(len(boxes), dtype=bool) if surface is None else np.asarray(surface, dtype=bool)
        if surface.shape != (len(boxes),):
            raise InputError(f"surface flags must have shape ({len(boxes)},), got {surface.shape}")
        if surface.any() and "surface" not in self.spec.prompt_fields:
            raise InputError("this bundle (spec format 1) takes centre depths only; surface depths need a "
                             "format-2 bundle")
        size = features.transform.original_size
        prompt = make_prompt(self.spec.prompt_fields, boxes, depths, K, size, surface)
        feeds = dict(features.feats)
        feeds["boxes"] = features.transform.boxes_to_input(boxes).astype(np.float32)
        feeds["prompt"] = prompt
        (cond,) = self._run("prompt_encoder", feeds)
        return Conditions(cond, prompt, boxes, depths, surface, K, size)

    def sample(self, conditions: Conditions, samples: int | None = None, steps: int | None = None,
               seed: int | np.random.Generator = 0, eta: float | None = None) -> Samples:
        """DDIM sampling of ``samples`` proposals per object (spec defaults where None).

        Noise: ``rng.standard_normal((N, P, 11))`` for x_T, then one (N, P, 11) array per step when eta > 0, with
        ``rng = numpy.random.default_rng(seed)`` (or the Generator given). A "regress" bundle makes one pass on
        x_t = 0 at t = regress_t and draws no noise.
        """
        sp, df = self.spec.sampling, self.spec.diffusion
        samples = _positive_int("samples", sp.samples if samples is None else samples)
        steps = _positive_int("steps", sp.steps if steps is None else steps)
        if steps > df.T:
            raise InputError(f"steps must be at most T={df.T}, got {steps}")
        eta = sp.eta if eta is None else float(eta)
        if not math.isfinite(eta) or eta < 0:
            raise InputError(f"eta must be a finite number >= 0, got {eta}")
        cond, prompt = conditions.cond, conditions.prompt
        n, size = cond.shape[0], len(self.spec.box_params.names)

        if df.objective == "regress":
            x = np.zeros((n, samples, size), dtype=np.float32)
            x0, mu = self._denoise(x, df.regress_t, cond, prompt)
            return Samples(x0.astype(np.float64), mu.astype(np.float64))

        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        x, step_noise = draw_noise(rng, n, samples, steps, eta, size)
        for i, (t_now, t_next) in enumerate(time_pairs(df.T, steps)):
            x0, mu = self._denoise(x, t_now, cond, prompt)
            x = ddim_step(x, x0, t_now, t_next, self._alphas, eta, None if step_noise is None else step_noise[i])
        return Samples(x.astype(np.float64), mu.astype(np.float64))

    def _denoise(self, x: np.ndarray, t: int, cond: np.ndarray, prompt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        feeds = {"x_t": np.ascontiguousarray(x, dtype=np.float32),
                 "t": np.full((cond.shape[0],), float(t), dtype=np.float32), "cond": cond, "prompt": prompt}
        x0, mu = self._run("denoise_step", feeds)
        return x0, mu

    def decode(self, samples: Samples, conditions: Conditions, return_proposals: bool = False) -> Prediction:
        """Pick each object's min-mu proposal and decode it to a camera-frame box (original image frame) with the
        prompts recorded in ``conditions``; flag results outside the bundle's training ranges."""
        bp, c = self.spec.box_params, conditions
        n = samples.params.shape[0]
        best = np.argmin(samples.mu, axis=1)
        params = samples.params[np.arange(n), best]
        mu = samples.mu[np.arange(n), best]
        frame = (c.boxes, c.depths, c.surface, c.K, np.asarray(c.image_size, dtype=np.float64))
        center, dims, R = box_params.decode(bp, params, *frame)
        proposals = None
        if return_proposals:
            pc, pd, pR = box_params.decode(bp, samples.params, *frame)
            proposals = {"params": samples.params, "mu": samples.mu, "confidence": np.exp(-samples.mu),
                         "corners": box_corners(pc, pd, pR)}
        flags = range_flags(self.spec, c, dims)
        return Prediction(center, dims, R, box_corners(center, dims, R), np.exp(-mu), mu, params, proposals, flags)

    def predict(self, image_rgb: np.ndarray, boxes: np.ndarray, depths: np.ndarray, K: np.ndarray,
                samples: int | None = None, steps: int | None = None, seed: int | np.random.Generator = 0,
                eta: float | None = None, return_proposals: bool = False,
                surface: np.ndarray | None = None) -> Prediction:
        """3D boxes (camera frame, m) of the objects in boxes (N, 4) xyxy px of the image (H, W, 3) uint8 RGB.

        ``depths`` (N,) m are the objects' depths: of the box centre, or of the visible surface where ``surface``
        (N,) bool says so; ``K`` (3, 3) the image's intrinsics. ``samples``, ``steps``, ``eta`` default to the
        spec's sampling section (10, 1, as trained).
        """
        image_rgb = check_image(image_rgb)
        boxes, depths, K = check_objects(boxes, depths, K)
        size = (image_rgb.shape[1], image_rgb.shape[0])
        if boxes.shape[0] == 0:
            p = _positive_int("samples", self.spec.sampling.samples if samples is None else samples)
            empty = Samples(np.zeros((0, p, len(self.spec.box_params.names))), np.zeros((0, p)))
            nothing = Conditions(np.zeros((0, 1), np.float32), np.zeros((0, len(self.spec.prompt_fields)), np.float32),
                                 boxes, depths, np.zeros(0, dtype=bool), K, size)
            return self.decode(empty, nothing, return_proposals)
        features = self.encode_image(image_rgb)
        conditions = self.encode_prompts(features, boxes, depths, K, surface)
        drawn = self.sample(conditions, samples=samples, steps=steps, seed=seed, eta=eta)
        return self.decode(drawn, conditions, return_proposals)


def check_objects(boxes: np.ndarray, depths: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated float64 boxes (N, 4) xyxy px, depths (N,) m > 0 and K (3, 3); InputError naming the problem."""
    try:
        boxes = np.asarray(boxes, dtype=np.float64)
        depths = np.asarray(depths, dtype=np.float64)
        K = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"boxes, depths and K must be numeric arrays ({exc})") from None
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise InputError(f"boxes must have shape (N, 4) xyxy, got {boxes.shape}")
    if depths.shape != (boxes.shape[0],):
        raise InputError(f"depths must have shape ({boxes.shape[0]},) (one per box), got {depths.shape}")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"K must be a finite (3, 3) intrinsics matrix with fx, fy > 0, got {K.tolist()}")
    bad = np.flatnonzero(~np.all(np.isfinite(boxes), axis=1) | (boxes[:, 2] <= boxes[:, 0]) |
                         (boxes[:, 3] <= boxes[:, 1]))
    if bad.size:
        raise InputError(f"boxes[{bad[0]}] = {boxes[bad[0]].tolist()}: need finite x1 < x2 and y1 < y2")
    bad = np.flatnonzero(~np.isfinite(depths) | (depths <= 0))
    if bad.size:
        raise InputError(f"depths[{bad[0]}] = {depths[bad[0]]}: need a finite depth > 0 m")
    return boxes, depths, K


def range_flags(spec: Spec, conditions: Conditions, dims: np.ndarray) -> tuple[tuple[str, ...], ...]:
    """Per object, the reasons its input or result lies outside the bundle's ``training_ranges`` (spec): "depth"
    (prompt depth, m), "box_size" (the shorter 2D box side in the backbone input, px), "dimensions" (a predicted
    dimension, m). Empty tuples for a bundle without recorded ranges."""
    ranges = spec.training_ranges
    n = len(conditions.depths)
    if ranges is None:
        return ((),) * n
    tf = LetterboxTransform.for_spec(*conditions.image_size, spec.image)
    sides = np.minimum(conditions.boxes[:, 2] - conditions.boxes[:, 0],
                       conditions.boxes[:, 3] - conditions.boxes[:, 1]) * float(tf.scale.min())
    tests = (("depth", conditions.depths, ranges.depth_m), ("box_size", sides, ranges.box_px),
             ("dimensions", dims, ranges.dims_m))
    outside = [(name, np.any((np.reshape(v, (n, -1)) < lo) | (np.reshape(v, (n, -1)) > hi), axis=1))
               for name, v, (lo, hi) in tests]
    return tuple(tuple(name for name, bad in outside if bad[i]) for i in range(n))


def _positive_int(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"{name} must be a positive integer, got {value!r}")
    return int(value)
