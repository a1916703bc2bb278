"""The graph contract between the torch exporter and the numpy + onnxruntime runtime (stdlib only).

``spec.json`` beside this file is the template: every name, dtype, shape, frame, unit and default that both sides
read. A model bundle ships its own copy with the trained values filled in (``diffusion.alphas_cumprod``, the fixed
sizes in ``dims``, the box normalisation). :func:`load_spec` reads and validates either; :func:`parse_spec`
validates a dict (the exporter fills the template and parses it back with ``trained=True``).

Shapes are lists of ints and symbols. A symbol listed in ``dims`` (``D``, the conditioning width) is a fixed size
known once a model is trained; every other symbol (``N`` objects, ``P`` proposals, ``H``/``W`` the letterboxed
image size and expressions such as ``H/8``) is a dynamic axis of the exported graph.
"""

from __future__ import annotations

import copy
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from catfree3d.models_spec.fields import FieldReader, SpecError

__all__ = ["DTYPES", "GRAPH_NAMES", "READABLE_FORMAT_VERSIONS", "RESIZE_RULES", "SPEC_FORMAT_VERSION", "TEMPLATE_PATH",
           "TIME_PAIR_RULES", "BOX_ENCODINGS", "BoxParamSpec", "DiffusionSpec", "GraphSpec", "ImageSpec", "ParitySpec", "SamplingSpec",
           "Spec", "SpecError", "TensorSpec", "TrainingRanges", "load_spec", "parse_spec", "template_dict"]

#: The spec format this code writes. Format 1 (the first bundles) is still read: its ``sampling.time_pairs`` was a
#: prose sentence describing the one rule there was, read as ``"linspace_floor"``.
SPEC_FORMAT_VERSION = 3
#: Every spec format this code reads. Format 1: the paper's absolute box parameters and a metric prompt; format 2
#: adds the named time-pair rule, the tap channels as fixed dims, the scale-equivariant ``relative`` box encoding,
#: the ``surface`` prompt, the pixel-budget letterbox (``image.input_pixels``) and the bundle's ``training_ranges``;
#: format 3 adds the named resize rule ``image.resize`` (formats 1 and 2 resize by the ``"area"`` rule).
READABLE_FORMAT_VERSIONS = (1, 2, 3)
#: Named letterbox resize rules (``image.resize``; catfree3d.runtime.preprocess implements them). ``area``:
#: cv2.INTER_AREA when shrinking, INTER_LINEAR when growing; ``linear``: INTER_LINEAR always (as YOLO-family
#: letterboxes do), 5-10x faster than INTER_AREA at non-integer shrink factors.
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
DTYPES = ("float32",)
_SYMBOL = re.compile(r"^(?P<name>[A-Z][A-Za-z0-9_]*)(?:/(?P<div>[1-9][0-9]*))?$")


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
            match = _SYMBOL.match(dim)
            assert match is not None  # validated at parse time
            size = sizes[match["name"]]
            div = int(match["div"] or 1)
            if size % div:
                raise ValueError(f"{self.name}: {match['name']}={size} is not a multiple of {div}")
            out.append(size // div)
        return tuple(out)

    def symbols(self) -> set[str]:
        """The symbol names this shape uses (``"H/8"`` counts as ``H``)."""
        return {_SYMBOL.match(d)["name"] for d in self.shape if isinstance(d, str)}  # type: ignore[index]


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
    multiples of ``stride``, then ``(rgb - normalize_mean) / normalize_std``.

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
class SamplingSpec:
    """Sampling defaults: proposals per object, DDIM steps, eta (0 = deterministic DDIM), the selection rule and
    the time-pair rule (one of :data:`TIME_PAIR_RULES`)."""

    samples: int
    steps: int
    eta: float
    selection: str
    time_pairs: str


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
    format_version: int = SPEC_FORMAT_VERSION

    def sizes(self, **dynamic: int) -> dict[str, int]:
        """Symbol sizes for :meth:`TensorSpec.resolve`: the fixed ``dims`` plus the given dynamic ones."""
        fixed = {k: v for k, v in self.dims.items() if v is not None}
        return {**fixed, **dynamic}

    def to_json(self) -> str:
        """The spec as JSON text (2-space indent, trailing newline)."""
        return json.dumps(self.data, indent=2) + "\n"


def template_dict() -> dict:
    """A fresh copy of the template's JSON dict, for the exporter to fill with trained values."""
    return json.loads(TEMPLATE_PATH.read_text(encoding="utf-8"))


def load_spec(path: str | Path | None = None, *, trained: bool = False) -> Spec:
    """Read and validate a spec file (default: the package template).

    ``trained=True`` also requires the trained values (``alphas_cumprod``, every ``dims`` size), as a bundle's
    copy must have. Raises :class:`SpecError` naming the file and field.
    """
    path = TEMPLATE_PATH if path is None else Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SpecError(f"{path.name}: file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SpecError(f"{path.name}: not readable JSON ({exc})") from None
    return parse_spec(data, source=path.name, trained=trained)


def parse_spec(data: Any, source: str = "spec.json", *, trained: bool = False) -> Spec:
    """Validate a spec dict and return it as a :class:`Spec` (``source`` names it in error messages)."""
    r = FieldReader(source)
    if not isinstance(data, dict):
        r.fail("", "expected a JSON object")
    version = r.integer(data, "format_version", minimum=1)
    if version not in READABLE_FORMAT_VERSIONS:
        readable = ", ".join(str(v) for v in READABLE_FORMAT_VERSIONS)
        r.fail("format_version", f"this catfree3d reads formats {readable}, the file has {version}")

    im = r.section(data, "image")
    image = ImageSpec(
        channel_order=r.choice(im, "image.channel_order", ("RGB",)),
        input_long_side=r.integer(im, "image.input_long_side", minimum=1),
        stride=r.integer(im, "image.stride", minimum=1),
        pad_value=r.integer(im, "image.pad_value", minimum=0, maximum=255),
        normalize_mean=r.number(im, "image.normalize_mean"),
        normalize_std=r.number(im, "image.normalize_std", positive=True),
        input_pixels=(r.integer(im, "image.input_pixels", minimum=1024)
                      if version >= 2 and im.get("input_pixels") is not None else None),
        resize=r.choice(im, "image.resize", RESIZE_RULES) if version >= 3 else "area",
    )
    if image.input_long_side % image.stride:
        r.fail("image.input_long_side", f"{image.input_long_side} is not a multiple of stride {image.stride}")

    prompt_fields = r.names(r.section(data, "prompt"), "prompt.fields")

    bp = r.section(data, "box_params")
    names = r.names(bp, "box_params.names")
    encoding = r.choice(bp, "box_params.encoding", tuple(BOX_ENCODINGS)) if version >= 2 else "absolute"
    if len(names) != BOX_ENCODINGS[encoding]:
        r.fail("box_params.names", f"the {encoding} encoding has {BOX_ENCODINGS[encoding]} names, got {len(names)}")
    max_dims_raw = r.get(bp, "box_params.max_dims", required=encoding == "absolute")
    if max_dims_raw is None:
        max_dims = None
    elif isinstance(max_dims_raw, list):
        if len(max_dims_raw) != 3:
            r.fail("box_params.max_dims", f"expected a number or 3 numbers [w, h, l], got {len(max_dims_raw)}")
        max_dims: float | tuple[float, float, float] = tuple(  # type: ignore[assignment]
            r.number({"v": v}, "box_params.max_dims", key="v", positive=True) for v in max_dims_raw
        )
    else:
        max_dims = r.number(bp, "box_params.max_dims", positive=True)
    box_params = BoxParamSpec(
        names=names,
        max_dims=max_dims,
        scale=r.number(bp, "box_params.scale", positive=True),
        min_dim=r.number(bp, "box_params.min_dim", positive=True),
        encoding=encoding,
        log_dims_range=(r.number(bp, "box_params.log_dims_range", positive=True) if encoding == "relative" else 1.0),
    )

    df = r.section(data, "diffusion")
    T = r.integer(df, "diffusion.T", minimum=1)
    table = r.get(df, "diffusion.alphas_cumprod", required=False)
    if table is None:
        if trained:
            r.fail("diffusion.alphas_cumprod", "missing: a bundle's spec must carry the trained schedule table")
        alphas = None
    else:
        alphas = _alphas_cumprod(r, table, T)
    diffusion = DiffusionSpec(
        T=T,
        schedule=r.string(df, "diffusion.schedule"),
        prediction=r.choice(df, "diffusion.prediction", ("x0",)),
        objective=r.choice(df, "diffusion.objective", ("diffusion", "regress")),
        regress_t=r.integer(df, "diffusion.regress_t", minimum=0, maximum=T - 1),
        alphas_cumprod=alphas,
    )

    sm = r.section(data, "sampling")
    sampling = SamplingSpec(
        samples=r.integer(sm, "sampling.samples", minimum=1),
        steps=r.integer(sm, "sampling.steps", minimum=1, maximum=T),
        eta=r.number(sm, "sampling.eta", minimum=0.0),
        selection=r.choice(sm, "sampling.selection", ("min_mu",)),
        time_pairs=(TIME_PAIR_RULES[0] if version == 1 else
                    r.choice(sm, "sampling.time_pairs", TIME_PAIR_RULES)),
    )

    dims_raw = r.section(data, "dims")
    dims: dict[str, int | None] = {}
    for key, value in dims_raw.items():
        if not _SYMBOL.match(key) or "/" in key:
            r.fail(f"dims.{key}", "not a symbol name")
        if value is None:
            if trained:
                r.fail(f"dims.{key}", "missing: a bundle's spec must give every fixed size")
            dims[key] = None
        else:
            dims[key] = r.integer(dims_raw, f"dims.{key}", key=key, minimum=1)

    gr = r.section(data, "graphs")
    if sorted(gr) != sorted(GRAPH_NAMES):
        r.fail("graphs", f"expected exactly {', '.join(GRAPH_NAMES)}, got {', '.join(sorted(gr)) or 'none'}")
    graphs = {name: _graph(r, gr[name], name) for name in GRAPH_NAMES}
    _check_graphs(r, graphs, dims, len(prompt_fields), len(names))

    pa = r.section(data, "parity")
    parity = ParitySpec(*(r.number(pa, f"parity.{k}", positive=True)
                          for k in ("corners_m", "confidence_abs", "graph_atol", "graph_rtol")))

    ranges = None
    if version >= 2 and data.get("training_ranges") is not None:
        tr = r.section(data, "training_ranges")
        ranges = TrainingRanges(*(_interval(r, tr, f"training_ranges.{k}") for k in ("depth_m", "box_px", "dims_m")))

    return Spec(data=copy.deepcopy(data), source=source, trained=trained, image=image, prompt_fields=prompt_fields,
                box_params=box_params, diffusion=diffusion, sampling=sampling, graphs=graphs, parity=parity,
                dims=dims, training_ranges=ranges, format_version=version)


def _interval(r: FieldReader, obj: dict, field: str) -> tuple[float, float]:
    value = r.get(obj, field, key=field.rsplit(".", 1)[1])
    if not isinstance(value, list) or len(value) != 2:
        r.fail(field, "expected [low, high]")
    low, high = (r.number({"v": v}, field, key="v", positive=True) for v in value)
    if not low < high:
        r.fail(field, f"expected low < high, got [{low}, {high}]")
    return low, high


def _alphas_cumprod(r: FieldReader, table: Any, T: int) -> tuple[float, ...]:
    field = "diffusion.alphas_cumprod"
    if not isinstance(table, list) or len(table) != T:
        got = len(table) if isinstance(table, list) else type(table).__name__
        r.fail(field, f"expected a list of T={T} numbers, got {got}")
    values = tuple(r.number({"v": v}, field, key="v") for v in table)
    if not all(0.0 < v <= 1.0 for v in values):
        r.fail(field, "every value must lie in (0, 1]")
    if any(b > a for a, b in zip(values, values[1:])):
        r.fail(field, "values must not increase with t")
    return values


def _graph(r: FieldReader, raw: Any, name: str) -> GraphSpec:
    where = f"graphs.{name}"
    if not isinstance(raw, dict):
        r.fail(where, "expected an object")
    file = r.string(raw, f"{where}.file")
    if "/" in file or "\\" in file or not file.endswith(".onnx"):
        r.fail(f"{where}.file", f"expected a plain file name ending in .onnx, got {file!r}")
    tensors = {}
    for kind in ("inputs", "outputs"):
        items = r.get(raw, f"{where}.{kind}")
        if not isinstance(items, list) or not items:
            r.fail(f"{where}.{kind}", "expected a non-empty list")
        parsed = []
        for i, item in enumerate(items):
            field = f"{where}.{kind}[{i}]"
            if not isinstance(item, dict):
                r.fail(field, "expected an object")
            shape = r.get(item, f"{field}.shape")
            if not isinstance(shape, list):
                r.fail(f"{field}.shape", "expected a list")
            for d in shape:
                ok = (isinstance(d, int) and not isinstance(d, bool) and d > 0) or (
                    isinstance(d, str) and _SYMBOL.match(d))
                if not ok:
                    r.fail(f"{field}.shape", f"{d!r} is neither a positive int nor a symbol like N or H/8")
            parsed.append(TensorSpec(r.string(item, f"{field}.name"), r.choice(item, f"{field}.dtype", DTYPES),
                                     tuple(shape)))
        seen = [t.name for t in parsed]
        if len(set(seen)) != len(seen):
            r.fail(f"{where}.{kind}", f"duplicate names in {seen}")
        tensors[kind] = tuple(parsed)
    return GraphSpec(name=name, file=file, inputs=tensors["inputs"], outputs=tensors["outputs"])


def _check_graphs(r: FieldReader, graphs: dict[str, GraphSpec], dims: Mapping[str, int | None],
                  n_prompt: int, n_params: int) -> None:
    """Cross-field rules: distinct files, every fixed symbol declared, a tensor shared by two graphs agrees."""
    files = [g.file for g in graphs.values()]
    if len(set(files)) != len(files):
        r.fail("graphs", f"two graphs share a file: {files}")
    by_name: dict[str, tuple[str, TensorSpec]] = {}
    for g in graphs.values():
        for t in g.inputs + g.outputs:
            if t.name in by_name and by_name[t.name][1] != t:
                r.fail(f"graphs.{g.name}", f"tensor {t.name!r} differs from its twin in graphs.{by_name[t.name][0]}")
            by_name.setdefault(t.name, (g.name, t))
    prompt = by_name.get("prompt")
    if prompt is not None and prompt[1].shape[-1] != n_prompt:
        r.fail(f"graphs.{prompt[0]}", f"prompt's last axis {prompt[1].shape[-1]} != len(prompt.fields) {n_prompt}")
    x_t = graphs["denoise_step"].inputs[0]
    if x_t.shape[-1] != n_params:
        r.fail("graphs.denoise_step", f"{x_t.name}'s last axis {x_t.shape[-1]} != len(box_params.names) {n_params}")
    if "D" not in dims:
        r.fail("dims", "must declare D (the conditioning width)")
