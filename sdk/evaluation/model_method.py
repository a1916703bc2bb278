"""The model under evaluation: the runtime :class:`~catfree3d.runtime.pipeline.Pipeline` of a bundle.

Per image the backbone runs once (features cached in the image's :class:`ImageContext` and reused by every
setting and seed); the prompt encoder runs once per distinct prompt set (clean prompts are shared by all seeds
and by every setting without prompt noise); per seed the pipeline's
:meth:`~catfree3d.runtime.sampler.Sampler.predict_encoded` samples all objects x proposals of the image in one batch
and, where it refines tight boxes, prompts and samples the moved ones again. The sampler's seed comes from the
evaluation (distinct per seed and image).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from catfree3d.evaluation.methods import MethodOutput
from catfree3d.evaluation.context import ImageContext
from catfree3d.models_spec import ImageSpec
from catfree3d.runtime.bundle import Bundle, default_bundle_path
from catfree3d.runtime.pipeline import Pipeline


def load_pipeline(bundle: Path | None, threads: int | None, variant: str | None = None,
                  mirror: bool | None = None, refine: bool | None = None) -> tuple[Pipeline, str]:
    """The pipeline of ``bundle`` (default: the shipped bundle; ``variant`` e.g. "int8" picks a manifest variant;
    ``mirror`` the mirrored view and ``refine`` the refinement of tight boxes, None: the bundle's) and the bundle's
    name for reports."""
    path = default_bundle_path() if bundle is None else Path(bundle)
    name = path.name if variant is None else f"{path.name} ({variant})"
    return Pipeline(Bundle.load(path, variant=variant), threads=threads, mirror=mirror, refine=refine), name


class ModelMethod:
    """Boxes from a bundle's pipeline with ``samples`` proposals and ``steps`` DDIM steps (None: spec defaults);
    ``image_spec`` replaces the bundle's letterbox (an input-size study; None: the bundle's)."""

    def __init__(self, pipeline: Pipeline, samples: int | None = None, steps: int | None = None,
                 name: str = "model", image_spec: ImageSpec | None = None) -> None:
        self.pipeline = pipeline
        self.image_spec = image_spec
        self.samples = pipeline.spec.sampling.samples if samples is None else samples
        self.steps = pipeline.spec.sampling.steps if steps is None else steps
        self.name = name
        #: A direct-regression bundle draws no noise: its predictions do not depend on the seed.
        self.stochastic = pipeline.spec.diffusion.objective != "regress"

    def predict(self, ctx: ImageContext, boxes: np.ndarray, depths: np.ndarray, surface: np.ndarray,
                box_kinds: np.ndarray, seed: int) -> MethodOutput:
        """The min-mu proposal per object (fitted to its box where ``box_kinds`` is "projected" or "exact"; a
        tight box refined first where the pipeline refines) and its confidence."""
        key_f = ("features", id(self.pipeline), self.image_spec)
        if key_f not in ctx.cache:
            ctx.cache[key_f] = self.pipeline.encode_image(ctx.image_rgb, image_spec=self.image_spec)
        boxes = np.ascontiguousarray(boxes, dtype=np.float64)
        depths = np.ascontiguousarray(depths, dtype=np.float64)
        surface = np.ascontiguousarray(surface, dtype=bool)
        box_kinds = np.asarray(box_kinds, dtype=str)
        # Surface depths come from the image's depth map (--depth-source map): the model also sees the spread of
        # each box's depths there, as Detector3D.predict(depth_map=...) gives it.
        spread = None
        if surface.any():
            spread = ctx.map_depths(boxes, self.pipeline.spec.depth_map_rule)[1]
            spread = np.where(surface[:, None], spread, np.nan)
        key_c = ("conditions", key_f, boxes.tobytes(), depths.tobytes(), surface.tobytes(), box_kinds.tobytes())
        if key_c not in ctx.cache:  # clean prompts: one prompt-encoder pass for every seed and setting
            ctx.cache[key_c] = self.pipeline.encode_prompts(ctx.cache[key_f], boxes, depths, ctx.record.K, surface,
                                                            box_kinds=box_kinds, map_spread=spread)
        pred = self.pipeline.predict_encoded(ctx.cache[key_f], ctx.cache[key_c], self.samples, self.steps, seed)
        return MethodOutput(pred.corners, pred.confidence)
