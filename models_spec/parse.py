"""Validating a spec dict (:func:`parse_spec`): every section and field checked, each problem one
``<source>: <field>: <problem>`` SpecError (standard library only)."""

from __future__ import annotations

import copy
from dataclasses import replace
from typing import Any, Mapping

from catfree3d.models_spec.fields import FieldReader
from catfree3d.models_spec.schema import (BACKBONE_INPUTS, BOX_ENCODINGS, DTYPES, GRAPH_NAMES, LEGACY_DEPTH_MAP_RULE,
                                          READABLE_FORMAT_VERSIONS, RESIZE_RULES, SYMBOL,
                                          TIME_PAIR_RULES, BoxParamSpec, ConfidenceSpec, DiffusionSpec, GraphSpec,
                                          ImageSpec, ParitySpec, RefineSpec, SamplingSpec, Spec, TensorSpec, TrainingRanges)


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

    prompt = r.section(data, "prompt")
    prompt_fields = r.names(prompt, "prompt.fields")
    rule = LEGACY_DEPTH_MAP_RULE
    if prompt.get("depth_map_percentile") is not None:
        percentile = r.number(prompt, "prompt.depth_map_percentile", positive=True)
        if percentile > 100:
            r.fail("prompt.depth_map_percentile", f"must be <= 100, got {percentile:g}")
        rule = replace(rule, percentile=percentile)
    if prompt.get("depth_map_region") is not None:
        region = r.number(prompt, "prompt.depth_map_region", positive=True)
        if region > 1:
            r.fail("prompt.depth_map_region", f"must be <= 1, got {region:g}")
        rule = replace(rule, region=region)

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
        mirror=r.boolean(sm, "sampling.mirror", default=False),
        refine=None if sm.get("refine") is None else _refine(r, r.section(sm, "sampling.refine")),
    )

    dims_raw = r.section(data, "dims")
    dims: dict[str, int | None] = {}
    for key, value in dims_raw.items():
        if not SYMBOL.match(key) or "/" in key:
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
    _check_graphs(r, graphs, dims, len(prompt_fields), len(names), version)

    pa = r.section(data, "parity")
    parity = ParitySpec(*(r.number(pa, f"parity.{k}", positive=True)
                          for k in ("corners_m", "confidence_abs", "graph_atol", "graph_rtol")))

    ranges = None
    if version >= 2 and data.get("training_ranges") is not None:
        tr = r.section(data, "training_ranges")
        ranges = TrainingRanges(*(_interval(r, tr, f"training_ranges.{k}") for k in ("depth_m", "box_px", "dims_m")))

    confidence = None
    if version >= 4 and data.get("confidence") is not None:
        confidence = _confidence(r, r.section(data, "confidence"))

    return Spec(data=copy.deepcopy(data), source=source, trained=trained, image=image, prompt_fields=prompt_fields,
                box_params=box_params, diffusion=diffusion, sampling=sampling, graphs=graphs, parity=parity,
                dims=dims, training_ranges=ranges, confidence=confidence, format_version=version,
                depth_map_rule=rule)


def parse_confidence(section: Any, source: str = "spec.json") -> ConfidenceSpec:
    """Validate a ``confidence`` section (as :func:`catfree3d.export.confidence_fit.fit` returns it) on its own."""
    r = FieldReader(source)
    if not isinstance(section, dict):
        r.fail("confidence", "expected an object")
    return _confidence(r, section)


def _confidence(r: FieldReader, cf: dict) -> ConfidenceSpec:
    """The ``confidence`` section: non-negative weights (a larger mu, spread or 2D box never raises the
    confidence); ``box_height_weight`` and ``log_box_height_range`` are optional, and come together."""
    low, high = _interval(r, cf, "confidence.log_spread_range", positive=False)
    default = r.number(cf, "confidence.log_spread_default")
    if not low <= default <= high:
        r.fail("confidence.log_spread_default", f"{default} lies outside log_spread_range [{low}, {high}]")
    height_weight, height_range = 0.0, None
    if cf.get("box_height_weight") is not None or cf.get("log_box_height_range") is not None:
        height_weight = r.number(cf, "confidence.box_height_weight", minimum=0.0)
        height_range = _interval(r, cf, "confidence.log_box_height_range", positive=False)
    return ConfidenceSpec(mu_weight=r.number(cf, "confidence.mu_weight", positive=True),
                          spread_weight=r.number(cf, "confidence.spread_weight", minimum=0.0),
                          bias=r.number(cf, "confidence.bias"), log_spread_range=(low, high),
                          log_spread_default=default,
                          fit_objects=r.integer(cf, "confidence.fit_objects", minimum=1),
                          box_height_weight=height_weight, log_box_height_range=height_range)


def _refine(r: FieldReader, rf: dict) -> RefineSpec:
    """The ``sampling.refine`` section: a weight in (0, 1], non-negative dead zones, ratios in (0, 1.5] and the
    number of refinement passes, 1-5 (optional; absent = 1, as every bundle before it refined)."""
    weight = r.number(rf, "sampling.refine.center_weight", positive=True)
    if weight > 1.0:
        r.fail("sampling.refine.center_weight", f"must be <= 1, got {weight}")
    ratios = r.get(rf, "sampling.refine.tight_over_projected")
    if not isinstance(ratios, list) or len(ratios) != 2:
        r.fail("sampling.refine.tight_over_projected", f"expected [w, h], got {ratios!r}")
    field = "sampling.refine.tight_over_projected"
    ratio = tuple(r.number({"tight_over_projected": v}, field, positive=True) for v in ratios)
    if max(ratio) > 1.5:
        r.fail(field, f"ratios must be <= 1.5, got {list(ratio)}")
    return RefineSpec(
        center_weight=weight,
        center_deadzone=r.number(rf, "sampling.refine.center_deadzone", minimum=0.0),
        center_deadzone_px=r.number(rf, "sampling.refine.center_deadzone_px", minimum=0.0),
        size_deadzone=r.number(rf, "sampling.refine.size_deadzone", minimum=0.0),
        tight_over_projected=(ratio[0], ratio[1]),
        passes=1 if rf.get("passes") is None else r.integer(rf, "sampling.refine.passes", minimum=1, maximum=5),
    )


def _interval(r: FieldReader, obj: dict, field: str, positive: bool = True) -> tuple[float, float]:
    value = r.get(obj, field, key=field.rsplit(".", 1)[1])
    if not isinstance(value, list) or len(value) != 2:
        r.fail(field, "expected [low, high]")
    low, high = (r.number({"v": v}, field, key="v", positive=positive) for v in value)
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
                    isinstance(d, str) and SYMBOL.match(d))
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
                  n_prompt: int, n_params: int, version: int) -> None:
    """Cross-field rules: distinct files, every fixed symbol declared, a tensor shared by two graphs agrees, the
    backbone's input is its format's (:data:`BACKBONE_INPUTS`)."""
    image = graphs["backbone"].inputs[0]
    dtype = "uint8" if version >= 5 else "float32"
    if (image.dtype, image.shape) != (dtype, BACKBONE_INPUTS[dtype]):
        r.fail("graphs.backbone", f"format {version}'s backbone input is {dtype} {list(BACKBONE_INPUTS[dtype])}, "
                                  f"got {image.dtype} {list(image.shape)}")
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
