"""Configuration of the torch side: the graph contract (spec, loaded once) and the training options."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from functools import lru_cache
from typing import Any

from catfree3d.errors import InputError
from catfree3d.masks import check_erode_px
from catfree3d.models_spec import DepthMapRule, Spec, load_spec


@lru_cache(maxsize=1)
def spec() -> Spec:
    """The validated template spec shipped in ``catfree3d.models_spec`` (read once)."""
    return load_spec()


@dataclass
class TrainConfig:
    """Everything a training run depends on; written in full to ``<out>/config.json`` and into checkpoints.

    ``max_train_images`` keeps only the first N images of ``data`` (the feature cache costs one backbone pass per
    image and mirrored copy). Sizes: a step takes ``images_per_step`` images of one letterbox bucket and up to
    ``objects_per_image`` of each image's usable objects (the GT objects the data reader's ignore rules keep), each copied ``n_train``
    times with independent diffusion noise. Learning rate: linear warm-up over ``warmup_steps``, then x
    ``lr_gamma`` at each fraction of ``steps`` in ``lr_drops`` (the paper: x0.1 at 55% and 75%).
    Augmentation (per image / per step, drawn from the step's generator): mirror with probability 0.5 when
    ``flip``; with probability ``box_noise_prob`` the paper's 2D-box noise (catfree3d.box_noise) with
    sigma_scale, sigma_trans drawn uniformly up to ``box_noise_max``, on a share ``box_noise_relative`` of those
    steps in units of each box instead (a detector's errors, ``BoxNoise(relative=True)``); before that noise, each object's prompt box
    is with probability ``proj_box_prob`` its projected 3D box clipped to the image (Omni3D's ``bbox2D_trunc``,
    the only 2D box of datasets labelled in 3D alone, such as nuScenes) instead of its tight box. Depth prompts (catfree3d.export.batches):
    each object draws its source with probabilities ``depth_sources`` = (GT centre depth times
    exp(N(0, depth_noise^2)), visible-surface depth from the depth map, that surface depth times exp(N(0, s^2))
    with s ~ U(0, ``noisy_depth_max``)); a surface depth comes without its depth-map spread (the prompt's ``dq``
    fields, as from a single LiDAR return) with probability ``map_context_drop``. Surface depths are read from the
    maps by the depth-map rule: the ``depth_map_percentile`` (0-100) of the valid depths in the box's central
    ``depth_map_region`` x ``depth_map_region`` (a side fraction; 1: the whole box); the checkpoint's contract
    records it and the export writes it into the bundle's spec (``prompt.depth_map_percentile`` and
    ``prompt.depth_map_region``), so the runtime reads maps as training did. ``mask_read_prob``: read a surface
    depth over the object's ideal mask instead, where it has visible pixels, with this probability per object and
    step (1: always; catfree3d.depth_prompts.masked_surface_depths: the depth a segmenting detector's mask would
    give; the prompt field ``masked`` says which read it is; an experiment's option: evaluate such a run with
    ``eval --depth-source map-masked`` as well as ``map``). ``map_degrade_prob``: before those reads, each
    image's map is degraded as a real depth source's (edges smeared, per-pixel noise; catfree3d.depth_degrade)
    with this probability, one fixed draw per image (the surface-depth cache holds the degraded reads).
    ``mask_erode_px``: mask reads take each ideal mask eroded by that many pixels (as ``eval --mask-erode``).
    ``photometric``: cache
    photometrically augmented image copies (catfree3d.export.photometric) with this seed; None caches the images
    as they are. ``adverse_prob``: each cached copy is seen at night or in haze (catfree3d.conditions, drawn by
    ``draw_condition``, before the photometric augmentation) with this probability (0: daylight only).
    ``eta_weighting``: "paper" = mean_i eta_i chamfer_i + lambda_reg mean_i mu_i as written; "normalized" = the
    same mu gradient, but the box term weighted by eta_i / mean(eta) (detached), so the box gradient does not
    shrink ~100x as mu grows (see catfree3d.export.diffusion.training_loss).
    ``init_from``: start from the trained weights of a bundle folder or a checkpoint (catfree3d.export.warm_start)
    instead of a random initialisation (fine-tuning; the model config must be the same).
    ``train_only_fields``: train only the input weights of these prompt fields and the adapters they gate (model
    options ``masked_adapter``, ``surface_adapter``), every other weight frozen and no weight decay
    (catfree3d.export.freeze; needs ``init_from``): every prompt whose fields are 0 keeps the start's outputs exactly
    where the start's weights for them were zero (fields or adapters it lacks).
    Multiple-hypothesis options (diffusion): ``wta_weight`` adds that weight times the winner-takes-all term, the
    mean over objects of the smallest box error among the object's ``n_train`` noisy copies (which share one t), so
    the copies may spread over the modes; ``t_power`` draws t = floor(T u^t_power), u ~ U(0, 1): 1 is the paper's
    uniform t, above 1 weights the low-noise end, where a model must use x_t (multi-step DDIM then refines).
    ``dz_weight`` > 0 adds that weight times the surface-to-centre offset's own L1 error in reference sizes
    (catfree3d.export.diffusion.dz_l1), which the eta weighting of the box term does not discount.
    ``dims_weight`` > 0 adds that weight times the L1 error of the sorted log dimensions
    (catfree3d.export.diffusion.dims_l1), which a box a few centimetres thick feels and the corner term hardly does.
    ``contain_weight`` > 0 adds that weight times how far each predicted box's projection falls short of its clean
    tight 2D box (catfree3d.export.diffusion.containment): the silhouette lies inside the projection of the true box.
    ``style_mix_prob``: with this probability per step the channel statistics of the cached feature maps at the
    tap indices ``style_mix_levels`` (0, 1, 2 = stride 8, 16, 32) are mixed across the step's images with
    weights ~ Beta(``style_mix_alpha``, ``style_mix_alpha``) (MixStyle, catfree3d.export.feature_style).
    """

    data: str = ""
    val: str | None = None
    out: str = ""
    cache: str | None = None
    objective: str = "diffusion"
    max_train_images: int | None = None
    steps: int = 20000
    max_minutes: float | None = None
    seed: int = 0
    threads: int = 1
    cache_threads: int | None = None
    images_per_step: int = 16
    objects_per_image: int = 8
    n_train: int = 8
    lr: float = 3e-4
    weight_decay: float = 1e-4
    warmup_steps: int = 200
    lr_drops: tuple[float, ...] = (0.55, 0.75)
    lr_gamma: float = 0.1
    grad_clip: float = 1.0
    lambda_reg: float = 0.05
    eta_weighting: str = "normalized"
    flip: bool = True
    box_noise_prob: float = 0.5
    box_noise_max: float = 0.05
    box_noise_relative: float = 0.0
    proj_box_prob: float = 0.0
    depth_noise: float = 0.02
    depth_sources: tuple[float, ...] = (0.4, 0.35, 0.25)
    noisy_depth_max: float = 0.15
    map_context_drop: float = 0.3
    depth_map_percentile: float = 25.0
    depth_map_region: float = 0.5
    mask_read_prob: float = 0.0
    map_degrade_prob: float = 0.0
    mask_erode_px: int = 0
    photometric: int | None = 0
    adverse_prob: float = 0.0
    val_every: int = 1000
    val_images: int = 500
    val_samples: int = 10
    log_every: int = 20
    checkpoint_minutes: float = 3.0
    init_from: str | None = None
    wta_weight: float = 0.0
    t_power: float = 1.0
    dz_weight: float = 0.0
    dims_weight: float = 0.0
    contain_weight: float = 0.0
    style_mix_prob: float = 0.0
    style_mix_alpha: float = 0.1
    style_mix_levels: tuple[int, ...] = (0, 1)
    train_only_fields: tuple[str, ...] = ()
    model: dict[str, Any] = field(default_factory=dict)

    @property
    def depth_map_rule(self) -> DepthMapRule:
        """The depth-map rule of the run's surface prompts (``depth_map_percentile``, ``depth_map_region``)."""
        return DepthMapRule(percentile=float(self.depth_map_percentile), region=float(self.depth_map_region))

    def __post_init__(self) -> None:
        for name, allowed in (("objective", ("diffusion", "regress")), ("eta_weighting", ("normalized", "paper"))):
            if getattr(self, name) not in allowed:
                raise InputError(f"training option {name} must be one of {', '.join(allowed)}, "
                                 f"got {getattr(self, name)!r}")
        for name in ("proj_box_prob", "map_context_drop", "box_noise_relative", "mask_read_prob", "map_degrade_prob",
                     "adverse_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise InputError(f"training option {name} must be in [0, 1], got {getattr(self, name)}")
        if not 0.0 < self.depth_map_percentile <= 100.0:
            raise InputError(f"training option depth_map_percentile must be in (0, 100], got "
                             f"{self.depth_map_percentile}")
        if not 0.0 < self.depth_map_region <= 1.0:
            raise InputError(f"training option depth_map_region must be in (0, 1], got {self.depth_map_region}")
        if not (0.0 <= self.style_mix_prob <= 1.0 and self.style_mix_alpha > 0
                and set(self.style_mix_levels) <= {0, 1, 2}):
            raise InputError(f"training options: style_mix_prob must be in [0, 1], style_mix_alpha > 0 and "
                             f"style_mix_levels among 0, 1, 2, got {self.style_mix_prob}, {self.style_mix_alpha} "
                             f"and {list(self.style_mix_levels)}")
        check_erode_px(self.mask_erode_px, "training option mask_erode_px")
        if self.train_only_fields and not self.init_from:
            raise InputError("training option train_only_fields needs init_from: the rest of the network is frozen")
        if not (self.wta_weight >= 0 and self.t_power > 0 and self.dz_weight >= 0 and self.contain_weight >= 0
                and self.dims_weight >= 0):
            raise InputError(f"training options: wta_weight, dz_weight, dims_weight and contain_weight must be >= 0 "
                             f"and t_power > 0, got {self.wta_weight}, {self.dz_weight}, {self.dims_weight}, "
                             f"{self.contain_weight} and {self.t_power}")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict of every field."""
        out = asdict(self)
        out["lr_drops"] = list(self.lr_drops)
        out["depth_sources"] = list(self.depth_sources)
        out["style_mix_levels"] = list(self.style_mix_levels)
        out["train_only_fields"] = list(self.train_only_fields)
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any], source: str = "config") -> TrainConfig:
        """Build from a dict (a config file or a checkpoint); unknown keys raise InputError naming ``source``."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise InputError(f"{source}: unknown training option(s): {', '.join(unknown)}")
        values = dict(values)
        for key in ("lr_drops", "depth_sources"):
            if key in values:
                values[key] = tuple(float(v) for v in values[key])
        if "train_only_fields" in values:
            values["train_only_fields"] = tuple(str(v) for v in values["train_only_fields"])
        if "style_mix_levels" in values:
            values["style_mix_levels"] = tuple(int(v) for v in values["style_mix_levels"])
        return cls(**values)
