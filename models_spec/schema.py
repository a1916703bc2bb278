"""The spec's constants and its typed, validated records (:class:`Spec` and its sections), as
:func:`catfree3d.models_spec.parse_spec` builds them (standard library only)."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

#: The spec format this code writes. Format 1 (the first bundles) is still read: its ``sampling.time_pairs`` was a
#: prose sentence describing the one rule there was, read as ``"linspace_floor"``.
SPEC_FORMAT_VERSION = 5
#: Every spec format this code reads. Format 1: the paper's absolute box parameters and a metric prompt; format 2
#: adds the named time-pair rule, the tap channels as fixed dims, the scale-equivariant ``relative`` box encoding,
#: the ``surface`` prompt, the pixel-budget letterbox (``image.input_pixels``) and the bundle's ``training_ranges``;
#: format 3 adds the named resize rule ``image.resize`` (formats 1 and 2 resize by the ``"area"`` rule); format 4
#: adds the optional fitted ``confidence`` calibration (without it, and in older formats, confidence = exp(-mu));
#: format 5 moves the normalisation into the backbone graph, whose input becomes the letterboxed uint8 image
#: (:data:`BACKBONE_INPUTS`; ``catfree3d upgrade-bundle`` rewrites an older bundle so).
READABLE_FORMAT_VERSIONS = (1, 2, 3, 4, 5)
#: The spec format ``catfree3d upgrade-bundle`` rewrites as :data:`SPEC_FORMAT_VERSION` (older ones export anew).
UPGRADABLE_FORMAT = 4
#: Named letterbox resize rules (``image.resize``; catfree3d.runtime.preprocess implements them). ``area``:
#: cv2.INTER_AREA when shrinking, INTER_LINEAR when growing; ``linear``: INTER_LINEAR always (as YOLO-family
#: letterboxes do), much faster than INTER_AREA at non-integer shrink factors.
RESIZE_RULES = ("area", "linear")
#: Box-parameter encodings (see catfree3d.runtime.box_params) and the number of parameters each has.
BOX_ENCODINGS = {"absolute": 11, "relative": 12}
#: Named DDIM time-pair rules (``sampling.time_pairs``); :func:`catfree3d.runtime.ddim.time_pairs` implements them.
#: ``linspace_floor``: times = floor(linspace(-1, T-1, steps+1)) reversed, pairs (t_now, t_next), the last t_next
#: is -1 (ends with x0).
TIME_PAIR_RULES = ("linspace_floor",)
#: The template shipped with the package.
TEMPLATE_PATH = Path(__file__).with_name("spec.json")
#: The three graphs of a bundle, in pipeline order.
GRAPH_NAMES = ("backbone", "prompt_encoder", "denoise_step")
#: Element types a graph tensor may have (numpy names).
DTYPES = ("float32", "uint8")
#: The backbone graph's input (dtype, shape) by spec format: from format 5 the letterboxed RGB image as it is
#: (uint8, NHWC), normalised inside the graph; before, ``(rgb - normalize_mean) / normalize_std`` (float32, NCHW).
BACKBONE_INPUTS = {"uint8": (1, "H", "W", 3), "float32": (1, 3, "H", "W")}
#: A shape symbol: a name, optionally divided by a positive integer (``H/8``).
SYMBOL = re.compile(r"^(?P<name>[A-Z][A-Za-z0-9_]*)(?:/(?P<div>[1-9][0-9]*))?$")


@dataclass(frozen=True)
class DepthMapRule:
    """How a box's depth is read from a depth map (``prompt.depth_map_percentile`` and ``prompt.depth_map_region``):
    the ``percentile`` (0-100] of the valid depths (finite, > 0) over the pixels whose centres lie in the box's
    central ``region`` x ``region`` (a fraction of each side in (0, 1]; 1: the whole box), after clipping the box
    to the image; over the whole box where that region holds no valid depth (a sparse map). The defaults are the
    rule of a bundle whose spec has neither field (every bundle before them):
    the median of the central 50% x 50%."""

    percentile: float = 50.0
    region: float = 0.5

    def describe(self) -> str:
        """The rule in words, for reports and messages."""
        where = "the whole box" if self.region == 1.0 else \
            f"the box's central {100 * self.region:g}% x {100 * self.region:g}%"
        return f"percentile {self.percentile:g} of the valid depths in {where}"


#: The depth-map rule of a bundle whose spec has neither ``prompt.depth_map_percentile`` nor
#: ``prompt.depth_map_region``.
LEGACY_DEPTH_MAP_RULE = DepthMapRule()


@dataclass(frozen=True)
class TensorSpec:
    """One graph input or output: name, numpy dtype and shape (ints and symbols such as ``"N"`` or ``"H/8"``)."""

    name: str
    dtype: str
    shape: tuple[int | str, ...]

    def resolve(self, sizes: Mapping[str, int]) -> tuple[int, ...]:
        """The concrete shape given a size per symbol (``{"N": 3, "H": 256, ...}``); ``H/8`` divides exactly."""
        out = []
        for dim in self.shape:
            if isinstance(dim, int):
                out.append(dim)
                continue
            match = SYMBOL.match(dim)
            assert match is not None  # validated at parse time
            size = sizes[match["name"]]
            div = int(match["div"] or 1)
            if size % div:
                raise ValueError(f"{self.name}: {match['name']}={size} is not a multiple of {div}")
            out.append(size // div)
        return tuple(out)

    def symbols(self) -> set[str]:
        """The symbol names this shape uses (``"H/8"`` counts as ``H``)."""
        return {SYMBOL.match(d)["name"] for d in self.shape if isinstance(d, str)}  # type: ignore[index]


@dataclass(frozen=True)
class GraphSpec:
    """One ONNX graph of a bundle: its file name and its ordered inputs and outputs."""

    name: str
    file: str
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.inputs)

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.outputs)


@dataclass(frozen=True)
class ImageSpec:
    """Backbone input preprocessing: resize keeping the aspect ratio, pad bottom/right with ``pad_value`` to
    multiples of ``stride``, then ``(rgb - normalize_mean) / normalize_std``: inside the backbone graph from spec
    format 5 (its input is the padded uint8 image), by the runtime before it in older formats.

    Resize: with ``input_pixels`` None the long side becomes ``input_long_side`` px (format 1); otherwise the
    image gets about ``input_pixels`` pixels (a pixel budget: a 3.3:1 frame keeps 1.8x more rows than with a fixed
    long side, at the same cost) with its long side at most ``input_long_side`` px. ``resize``: the named
    interpolation rule (:data:`RESIZE_RULES`).
    """

    channel_order: str
    input_long_side: int
    stride: int
    pad_value: int
    normalize_mean: float
    normalize_std: float
    input_pixels: int | None = None
    resize: str = "area"


@dataclass(frozen=True)
class BoxParamSpec:
    """Box-parameter normalisation (catfree3d.runtime.box_params).

    ``absolute``: ``x0 = scale * [2u/W-1, 2v/H-1, 2 dims/max_dims - 1, 6D]``, ``max_dims`` in metres (a scalar or
    one per [w, h, l]). ``relative``: ``x0 = scale * [2u/W-1, 2v/H-1, log(dims / r) / log_dims_range, 6D, dz]``.
    Decoded dims are clamped below at ``min_dim`` m.
    """

    names: tuple[str, ...]
    max_dims: float | tuple[float, float, float] | None
    scale: float
    min_dim: float
    encoding: str = "absolute"
    log_dims_range: float = 1.0


@dataclass(frozen=True)
class TrainingRanges:
    """What a bundle was trained on (the central 99.8% of its training prompts and labels); a result outside is
    flagged ``out_of_range``. ``depth_m`` prompt depth, ``box_px`` the shorter side of the 2D box in the backbone
    input, ``dims_m`` every box dimension; each (low, high)."""

    depth_m: tuple[float, float]
    box_px: tuple[float, float]
    dims_m: tuple[float, float]


@dataclass(frozen=True)
class ConfidenceSpec:
    """The fitted confidence (catfree3d.runtime.confidence): ``confidence = exp(-(mu_weight mu + spread_weight s
    + box_height_weight b + bias))`` with ``s = log(spread_m / box diagonal)`` clipped to ``log_spread_range``
    (``log_spread_default`` in place of s when an object has a single proposal) and ``b`` the log of the 2D box's
    height in backbone-input px, clipped to ``log_box_height_range`` (a confidence without the box term, as the
    first fits wrote it, has weight 0 and no range). Fitted at export by least squares of log(E / 0.05) on
    (mu, s, b, 1), E the corner Chamfer L1 error over the GT box diagonal (the quantity mu is trained to predict),
    on ``fit_objects`` objects of a held-out split."""

    mu_weight: float
    spread_weight: float
    bias: float
    log_spread_range: tuple[float, float]
    log_spread_default: float
    fit_objects: int
    box_height_weight: float = 0.0
    log_box_height_range: tuple[float, float] | None = None


@dataclass(frozen=True)
class DiffusionSpec:
    """The diffusion schedule: ``T`` timesteps, the trained ``alphas_cumprod`` table (None in the template).

    ``objective`` "diffusion" samples with DDIM; "regress" is one pass on x_t = 0 at t = ``regress_t``.
    """

    T: int
    schedule: str
    prediction: str
    objective: str
    regress_t: int
    alphas_cumprod: tuple[float, ...] | None


@dataclass(frozen=True)
class RefineSpec:
    """How the sampler moves a tight 2D box (a detector's, with its errors) onto the object its first prediction
    saw, before a second prompt pass (:mod:`catfree3d.runtime.box_refine`).

    The first prediction's 3D box is projected (clipped to the image) and its extent scaled by
    ``tight_over_projected`` (w, h): the median ratio of a clean tight prompt box to the projection of the box the
    model predicts for it, so the product is the tight box the model's box implies. The given box's centre then
    moves by ``center_weight`` of its offset from that box's centre beyond a dead zone of ``center_deadzone`` box
    widths / heights (at least ``center_deadzone_px`` px), and its width and height are clamped to within a factor
    ``exp(size_deadzone)`` of that box's. A box inside both dead zones is left as it is. ``passes``: how many times
    the step runs, each from the box the pass before left and the prediction made at it, for the boxes that moved
    (the stages of Cascade R-CNN); the refinement stops early once no box moves."""

    center_weight: float
    center_deadzone: float
    center_deadzone_px: float
    size_deadzone: float
    tight_over_projected: tuple[float, float]
    passes: int = 1


@dataclass(frozen=True)
class SamplingSpec:
    """Sampling defaults: proposals per object, DDIM steps, eta (0 = deterministic DDIM), the selection rule, the
    time-pair rule (one of :data:`TIME_PAIR_RULES`), ``mirror``: whether the sampler also predicts in the
    mirrored image and selects among both views' proposals (optional in the file; absent = false), and
    ``refine``: how it refines tight 2D boxes before a second prompt pass (optional; absent = None, no
    refinement)."""

    samples: int
    steps: int
    eta: float
    selection: str
    time_pairs: str
    mirror: bool = False
    refine: RefineSpec | None = None


@dataclass(frozen=True)
class ParitySpec:
    """Tolerances of ORT against torch: final corners (m), confidences (abs) and raw graph outputs (atol, rtol)."""

    corners_m: float
    confidence_abs: float
    graph_atol: float
    graph_rtol: float


@dataclass(frozen=True)
class Spec:
    """A validated spec. ``data`` is the JSON dict it was parsed from (write it back with :meth:`to_json`)."""

    data: dict
    source: str
    trained: bool
    image: ImageSpec
    prompt_fields: tuple[str, ...]
    box_params: BoxParamSpec
    diffusion: DiffusionSpec
    sampling: SamplingSpec
    graphs: dict[str, GraphSpec]
    parity: ParitySpec
    dims: dict[str, int | None]
    training_ranges: TrainingRanges | None = None
    confidence: ConfidenceSpec | None = None
    format_version: int = SPEC_FORMAT_VERSION
    depth_map_rule: DepthMapRule = LEGACY_DEPTH_MAP_RULE

    @property
    def uint8_backbone(self) -> bool:
        """True when the backbone graph takes the letterboxed uint8 image (1, H, W, 3) and normalises it itself
        (spec format 5); False for the normalised float32 (1, 3, H, W) of older formats."""
        return self.graphs["backbone"].inputs[0].dtype == "uint8"

    def sizes(self, **dynamic: int) -> dict[str, int]:
        """Symbol sizes for :meth:`TensorSpec.resolve`: the fixed ``dims`` plus the given dynamic ones."""
        fixed = {k: v for k, v in self.dims.items() if v is not None}
        return {**fixed, **dynamic}

    def to_json(self) -> str:
        """The spec as JSON text (2-space indent, trailing newline)."""
        return json.dumps(self.data, indent=2) + "\n"
