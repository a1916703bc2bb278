"""One ``catfree3d eval`` run: load the data, build the method, run it over seeds, score, write the outputs.

Outputs in ``out``: ``metrics.json`` (the :func:`~catfree3d.evaluation.scores.summarize` dict under
``results[0]`` plus ``meta``), ``report.md`` and the PNG plots ``per_category.png``, ``histograms.png`` and
``gallery.png``. Objects ignored by Omni3D's test-time rules (:meth:`catfree3d.data.IgnoreRules.test`) are not
evaluated; the report counts them.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from catfree3d.atomic import write_text_atomic
from catfree3d.conditions import parse_condition
from catfree3d.data import IgnoreRules, Omni3DDataset, load_omni3d
from catfree3d.depth_degrade import MapDegradation
from catfree3d.masks import check_erode_px
from catfree3d.errors import InputError
from catfree3d.evaluation import plots
from catfree3d.evaluation.methods import METHODS, BlindCubeMethod, GroundTruthMethod, Method, UnprojectionMethod
from catfree3d.box_noise import BoxNoise
from catfree3d.evaluation.report import eval_report, write_json
from catfree3d.evaluation.runner import Progress, Setting, run_settings
from catfree3d.evaluation.scores import score, summarize
from catfree3d.models_spec import DepthMapRule, ImageSpec
from catfree3d.runtime.box_fit import BOX_KINDS

DEPTH_SOURCES = ("gt", "noisy", "map", "map-masked")
#: 2D prompt boxes: the GT rule (catfree3d.gt_prompts), or the projected 3D boxes clipped to the image.
PROMPT_BOXES = ("gt", "projected")
#: What the method is told the prompt boxes are (catfree3d.runtime.box_fit.BOX_KINDS), or "auto"
#: (ImageContext.box_kinds).
EVAL_BOX_KINDS = ("auto", *BOX_KINDS)


@dataclass(frozen=True)
class EvalConfig:
    """Options of ``catfree3d eval`` (see the command's help). ``samples`` / ``steps`` None: the bundle's
    sampling defaults; ``depth_noise`` is the relative std used when ``depth_source`` is ``noisy``;
    ``depth_map_degrade`` degrades the maps of ``map`` / ``map-masked`` as a real depth source's; ``mask_erode``
    erodes each mask of ``map-masked`` by that many pixels; ``image_condition`` ("night" / "haze", None: as they
    are) shows the model every image in that condition first (catfree3d.conditions.EVAL_CONDITIONS)."""

    data: Path
    out: Path
    method: str = "model"
    bundle: Path | None = None
    variant: str | None = None
    seeds: int = 10
    samples: int | None = None
    steps: int | None = None
    mirror: bool | None = None  #: the mirrored view (None: the bundle's ``sampling.mirror``)
    refine: bool | None = None  #: tight boxes refined before a second pass (None: the bundle's ``sampling.refine``)
    box_noise: BoxNoise = BoxNoise()
    depth_source: str = "gt"
    depth_noise: float = 0.1
    depth_map_degrade: MapDegradation | None = None
    mask_erode: int = 0
    image_condition: str | None = None
    prompt_boxes: str = "gt"
    box_kind: str = "auto"
    limit: int | None = None
    image_root: Path | None = None
    threads: int | None = None
    gallery: int = 5
    input_pixels: int | None = None
    input_long_side: int | None = None
    predictions: Path | None = None  #: an Omni3D results file to score instead of running ``method``

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"--method: expected one of {', '.join(METHODS)}, got {self.method!r}")
        if self.depth_source not in DEPTH_SOURCES:
            raise InputError(f"--depth-source: expected one of {', '.join(DEPTH_SOURCES)}, got {self.depth_source!r}")
        if self.prompt_boxes not in PROMPT_BOXES:
            raise InputError(f"--prompt-boxes: expected one of {', '.join(PROMPT_BOXES)}, got {self.prompt_boxes!r}")
        if self.box_kind not in EVAL_BOX_KINDS:
            raise InputError(f"--box-kind: expected one of {', '.join(EVAL_BOX_KINDS)}, got {self.box_kind!r}")
        if self.seeds < 1:
            raise InputError(f"--seeds: must be >= 1, got {self.seeds}")
        if self.limit is not None and self.limit < 1:
            raise InputError(f"--limit: must be >= 1, got {self.limit}")
        if self.depth_noise < 0:
            raise InputError(f"--depth-noise: must be >= 0, got {self.depth_noise}")
        if self.depth_map_degrade is not None and self.depth_source not in ("map", "map-masked"):
            raise InputError("--depth-map-degrade degrades depth maps: it needs --depth-source map or map-masked")
        if self.mask_erode and self.depth_source != "map-masked":
            raise InputError("--mask-erode erodes the masks of --depth-source map-masked: give that too")
        check_erode_px(self.mask_erode, "--mask-erode")
        if self.image_condition is not None:
            parse_condition(self.image_condition)
        if self.input_pixels is not None and not 1024 <= self.input_pixels <= 16_000_000:
            raise InputError(f"--input-pixels: must be between 1024 and 16000000, got {self.input_pixels}")
        if self.input_long_side is not None and not 32 <= self.input_long_side <= 8192:
            raise InputError(f"--input-long-side: must be between 32 and 8192, got {self.input_long_side}")
        if self.predictions is not None:
            own = {"--method": self.method != "model", "--box-noise": self.box_noise.active,
                   "--depth-source": self.depth_source != "gt", "--prompt-boxes": self.prompt_boxes != "gt",
                   "--box-kind": self.box_kind != "auto", "--variant": self.variant is not None,
                   "--bundle": self.bundle is not None, "--input-pixels": self.input_pixels is not None,
                   "--image-condition": self.image_condition is not None,
                   "--mirror / --no-mirror": self.mirror is not None,
                   "--refine / --no-refine": self.refine is not None,
                   "--input-long-side": self.input_long_side is not None}
            if any(own.values()):
                raise InputError("--predictions scores a results file made with the GT prompts; drop "
                                 + ", ".join(k for k, v in own.items() if v))


def display_path(path: Path) -> str:
    """``path`` as written into reports: as given when relative, else its file name only (no machine paths)."""
    return path.name if path.is_absolute() else str(path)


def load_eval_data(data: Path, image_root: Path | None) -> Omni3DDataset:
    """The test set under Omni3D's test-time ignore rules (images must exist: the gallery and the model read them)."""
    return load_omni3d(data, image_root=image_root, rules=IgnoreRules.test())


def build_method(config: EvalConfig) -> tuple[Method, str]:
    """The method named by ``config.method`` (or the ``--predictions`` file) and a one-line description of it."""
    if config.predictions is not None:
        from catfree3d.evaluation.external import PredictionsMethod

        return PredictionsMethod(config.predictions), f"predictions read from `{display_path(config.predictions)}`"
    if config.method == "gt":
        return GroundTruthMethod(), "ground truth as prediction (plumbing check)"
    if config.method == "unprojection":
        return UnprojectionMethod(), "Unprojection baseline (paper Sec. 5.2)"
    if config.method == "cube":
        return BlindCubeMethod(), "blind camera-aligned cube (2D box back-projected at the depth, as deep as wide)"
    from catfree3d.evaluation.model_method import ModelMethod, load_pipeline

    pipeline, bundle_name = load_pipeline(config.bundle, config.threads, config.variant, config.mirror, config.refine)
    image_spec = letterbox_override(pipeline.spec.image, config.input_pixels, config.input_long_side)
    method = ModelMethod(pipeline, samples=config.samples, steps=config.steps, image_spec=image_spec)
    letterbox = "" if image_spec is None else (
        f", backbone input {'about ' + str(image_spec.input_pixels) + ' px' if image_spec.input_pixels else ''}"
        f"{' long side at most ' if image_spec.input_pixels else ' long side '}{image_spec.input_long_side}")
    views = ", the original and the mirrored view" if pipeline.mirror else ""
    refine = ", tight boxes refined before a second pass" if pipeline.refine else ""
    return method, (f"model bundle `{bundle_name}`, {method.samples} proposals{views}, {method.steps} DDIM step(s)"
                    f"{refine}{letterbox}")


def depth_map_rule(method: Method, bundle: Path | None) -> DepthMapRule:
    """The depth-map rule of ``--depth-source map``: the model's bundle's (``Spec.depth_map_rule``); a
    baseline reads the maps as the bundle ``bundle`` (default: the shipped one) would, so the two compare on the
    same depths."""
    from catfree3d.evaluation.model_method import ModelMethod
    from catfree3d.runtime.bundle import default_bundle_path, read_spec

    if isinstance(method, ModelMethod):
        return method.pipeline.spec.depth_map_rule
    return read_spec(default_bundle_path() if bundle is None else bundle).depth_map_rule


def letterbox_override(image: ImageSpec, input_pixels: int | None, input_long_side: int | None) -> ImageSpec | None:
    """The bundle's letterbox with another input size (None when neither is given): ``input_pixels`` a pixel
    budget (its long-side cap scaled with it), or ``input_long_side`` alone a fixed long side (format 1's rule)."""
    if input_pixels is None and input_long_side is None:
        return None
    if input_pixels is None:
        return replace(image, input_pixels=None, input_long_side=int(input_long_side))
    base_pixels = image.input_pixels or image.input_long_side ** 2
    cap = input_long_side or int(round(image.input_long_side * (input_pixels / base_pixels) ** 0.5 / image.stride)
                                 * image.stride)
    return replace(image, input_pixels=int(input_pixels), input_long_side=max(cap, image.stride))


def run_eval(config: EvalConfig, progress: Progress | None = None) -> dict:
    """Run one evaluation and write its outputs; returns the JSON-ready summary (with ``meta``).
    ``progress(done, total)`` is told after each image."""
    dataset = load_eval_data(config.data, config.image_root)
    method, method_line = build_method(config)
    depth_noise = config.depth_noise if config.depth_source == "noisy" else 0.0
    from_map = config.depth_source in ("map", "map-masked")
    rule = depth_map_rule(method, config.bundle) if from_map else None
    setting = Setting(method.name, method, tuple(range(config.seeds)), config.box_noise, depth_noise,
                      config.depth_source if from_map else "gt", config.prompt_boxes, config.box_kind, rule,
                      config.depth_map_degrade, config.mask_erode)
    start = time.perf_counter()
    condition = None if config.image_condition is None else parse_condition(config.image_condition)
    pred = run_settings(dataset, [setting], config.limit, progress, condition)[setting.name]
    inference = time.perf_counter() - start
    if not pred.categories:
        raise InputError(f"{config.data}: no evaluated objects (all images empty or every object ignored)")
    scores = score(pred)
    summary = summarize(pred, scores)
    seconds = time.perf_counter() - start
    images = dataset.images if config.limit is None else dataset.images[: config.limit]
    n_images = len(images)
    meta = {
        "data": display_path(config.data),
        "method_line": method_line,
        "depth_source": config.depth_source,
        "prompt_boxes": config.prompt_boxes,
        "box_kind": config.box_kind,
        "depth_map_rule": None if rule is None else asdict(rule),
        "depth_map_degrade": None if config.depth_map_degrade is None else asdict(config.depth_map_degrade),
        "mask_erode": config.mask_erode,
        "image_condition": None if condition is None else condition.record(),
        "n_images_visited": n_images,
        "n_ignored": sum(1 for im in images for obj in im.objects if obj.ignore),
        "seconds_inference": inference,
        "seconds": seconds,
        "seconds_per_100_images": 100.0 * seconds / max(n_images, 1),
    }
    out = config.out
    out.mkdir(parents=True, exist_ok=True)
    figures = {
        "per-category IoU3D and NHD": "per_category.png",
        "IoU3D and NHD histograms": "histograms.png",
        "best and worst predictions": "gallery.png",
    }
    plots.per_category_bars(summary, out / figures["per-category IoU3D and NHD"])
    plots.histograms(pred, scores, out / figures["IoU3D and NHD histograms"])
    records = {im.id: im for im in images}
    plots.gallery(pred, scores, records, out / figures["best and worst predictions"], per_row=config.gallery,
                  condition=condition)
    write_json(out / "metrics.json", {"meta": meta, "results": [summary]})
    write_text_atomic(out / "report.md", eval_report(summary, meta, figures))
    return {"meta": meta, **summary}
