"""The graph contract: the shipped template loads, and invalid specs fail with the file and field named."""

from __future__ import annotations

import json

import pytest

from catfree3d.models_spec import (GRAPH_NAMES, DepthMapRule, SpecError, TensorSpec, load_spec, parse_spec,
                                   template_dict)


def _trained() -> dict:
    data = template_dict()
    T = data["diffusion"]["T"]
    data["diffusion"]["alphas_cumprod"] = [1.0 - (t + 1) / (T + 1) for t in range(T)]
    data["dims"].update(D=64, C8=40, C16=112, C32=320)
    return data


def test_template_loads_with_the_documented_contract():
    spec = load_spec()
    assert tuple(spec.graphs) == GRAPH_NAMES
    assert spec.graphs["denoise_step"].output_names == ("x0", "mu")
    assert spec.graphs["prompt_encoder"].input_names == ("feat8", "feat16", "feat32", "boxes", "prompt")
    assert len(spec.prompt_fields) == 14 and len(spec.box_params.names) == 12
    assert spec.format_version == 5 and spec.uint8_backbone and spec.image.resize == "linear" and spec.box_params.encoding == "relative" and spec.training_ranges is None
    assert spec.confidence is None  # the exporter fits it
    assert spec.sampling.samples == 10 and spec.sampling.steps == 1 and spec.sampling.selection == "min_mu"
    assert spec.sampling.time_pairs == "linspace_floor"
    assert spec.diffusion.alphas_cumprod is None and spec.dims == {"D": None, "C8": None, "C16": None, "C32": None}


def test_template_is_not_a_bundle_spec():
    with pytest.raises(SpecError, match=r"spec.json: diffusion.alphas_cumprod: missing"):
        load_spec(trained=True)


def test_trained_spec_round_trips_through_json(tmp_path):
    spec = parse_spec(_trained(), trained=True)
    path = tmp_path / "spec.json"
    path.write_text(spec.to_json())
    again = load_spec(path, trained=True)
    assert again.dims == {"D": 64, "C8": 40, "C16": 112, "C32": 320}
    assert again.diffusion.alphas_cumprod == spec.diffusion.alphas_cumprod


def test_shapes_resolve_symbols_and_strides():
    spec = parse_spec(_trained(), trained=True)
    sizes = spec.sizes(H=96, W=160, N=2, P=37)
    assert spec.graphs["backbone"].outputs[0].resolve(sizes) == (1, 40, 12, 20)
    assert spec.graphs["prompt_encoder"].outputs[0].resolve(sizes) == (2, 64)
    assert spec.graphs["denoise_step"].inputs[0].resolve(sizes) == (2, 37, 12)
    with pytest.raises(ValueError, match="not a multiple of 8"):
        TensorSpec("feat8", "float32", (1, 40, "H/8")).resolve({"H": 100})


def _set(data: dict, path: str, value) -> dict:
    *parents, last = path.split(".")
    node = data
    for key in parents:
        node = node[int(key)] if isinstance(node, list) else node[key]
    node[last] = value
    return data


#: A valid fitted ``confidence`` section (spec format 4).
_CONFIDENCE = {"mu_weight": 0.7, "spread_weight": 0.3, "bias": 2.3, "log_spread_range": [-6.0, -2.0],
               "log_spread_default": -4.5, "fit_objects": 1000, "residual_std": 0.57}


#: The optional box term of a fitted ``confidence`` section.
_BOX_TERM = {"box_height_weight": 0.2, "log_box_height_range": [1.5, 6.0]}


def test_fitted_confidence_section_is_read():
    spec = parse_spec(_set(_trained(), "confidence", dict(_CONFIDENCE)), trained=True)
    assert spec.confidence is not None and spec.confidence.log_spread_range == (-6.0, -2.0)
    assert (spec.confidence.mu_weight, spec.confidence.spread_weight, spec.confidence.fit_objects) == (0.7, 0.3, 1000)
    assert spec.confidence.box_height_weight == 0.0 and spec.confidence.log_box_height_range is None
    boxed = parse_spec(_set(_trained(), "confidence", dict(_CONFIDENCE, **_BOX_TERM)), trained=True).confidence
    assert boxed is not None and boxed.box_height_weight == 0.2 and boxed.log_box_height_range == (1.5, 6.0)


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        ("format_version", 6, r"format_version: this catfree3d reads formats 1, 2, 3, 4, 5, the file has 6"),
        ("format_version", 4, r"graphs.backbone: format 4.s backbone input is float32 \[1, 3, .H., .W.\], got uint8"),
        ("confidence", dict(_CONFIDENCE, mu_weight=0.0), r"confidence.mu_weight: must be > 0"),
        ("confidence", dict(_CONFIDENCE, spread_weight=-0.1), r"confidence.spread_weight: must be >= 0"),
        ("confidence", dict(_CONFIDENCE, log_spread_default=0.0),
         r"confidence.log_spread_default: 0.0 lies outside log_spread_range \[-6.0, -2.0\]"),
        ("confidence", dict(_CONFIDENCE, log_spread_range=[-2.0, -6.0]),
         r"confidence.log_spread_range: expected low < high"),
        ("confidence", dict(_CONFIDENCE, box_height_weight=0.2), r"confidence.log_box_height_range: missing"),
        ("confidence", dict(_CONFIDENCE, **dict(_BOX_TERM, box_height_weight=-0.1)),
         r"confidence.box_height_weight: must be >= 0"),
        ("box_params.encoding", "polar", r"box_params.encoding: expected one of absolute, relative"),
        ("box_params.names", list("abcdefghijk"), r"box_params.names: the relative encoding has 12 names, got 11"),
        ("box_params.log_dims_range", 0, r"box_params.log_dims_range: must be > 0"),
        ("image.input_pixels", 10, r"image.input_pixels: must be >= 1024"),
        ("image.resize", "cubic", r"image.resize: expected one of area, linear"),
        ("training_ranges", {"depth_m": [1, 0.5], "box_px": [1, 2], "dims_m": [1, 2]},
         r"training_ranges.depth_m: expected low < high"),
        ("sampling.time_pairs", "linspace", r"sampling.time_pairs: expected one of linspace_floor, got 'linspace'"),
        ("dims.C8", None, r"dims.C8: missing"),
        ("image.stride", 0, r"image.stride: must be >= 1"),
        ("image.normalize_std", 0.0, r"image.normalize_std: must be > 0"),
        ("box_params.scale", "2", r"box_params.scale: expected a finite number"),
        ("diffusion.alphas_cumprod", [0.5, 0.4], r"diffusion.alphas_cumprod: expected a list of T=1000 numbers"),
        ("diffusion.prediction", "eps", r"diffusion.prediction: expected one of x0"),
        ("sampling.steps", 1001, r"sampling.steps: must be <= 1000"),
        ("sampling.eta", -0.1, r"sampling.eta: must be >= 0"),
        ("dims.D", None, r"dims.D: missing"),
        ("parity.corners_m", 0, r"parity.corners_m: must be > 0"),
        ("prompt.depth_map_percentile", 0, r"prompt.depth_map_percentile: must be > 0"),
        ("prompt.depth_map_percentile", 101, r"prompt.depth_map_percentile: must be <= 100, got 101"),
        ("prompt.depth_map_percentile", "25", r"prompt.depth_map_percentile: expected a finite number"),
        ("prompt.depth_map_region", 0, r"prompt.depth_map_region: must be > 0"),
        ("prompt.depth_map_region", 1.5, r"prompt.depth_map_region: must be <= 1, got 1.5"),
    ],
)
def test_invalid_fields_are_named(path, value, message):
    with pytest.raises(SpecError, match=r"^spec.json: " + message):
        parse_spec(_set(_trained(), path, value), trained=True)


def test_format1_bundle_spec_still_loads():
    from pathlib import Path

    old = json.loads((Path(__file__).parent / "fixtures" / "spec_format1.json").read_text())  # the first release
    spec = parse_spec(old, trained=True)
    assert spec.format_version == 1 and spec.box_params.encoding == "absolute" and spec.image.input_pixels is None
    assert spec.image.resize == "area"  # formats 1 and 2 were trained on INTER_AREA shrinking
    assert spec.sampling.time_pairs == "linspace_floor"  # the prose sentence of format 1 names the one rule
    assert spec.graphs["backbone"].outputs[2].resolve(spec.sizes(H=64, W=96)) == (1, 320, 2, 3)
    old["box_params"]["max_dims"] = [1.0, 2.0]
    with pytest.raises(SpecError, match=r"box_params.max_dims: expected a number or 3 numbers"):
        parse_spec(old, trained=True)


def test_a_bundle_without_the_depth_map_rule_reads_maps_by_the_median():
    """Bundles from before ``prompt.depth_map_percentile`` were trained on the median of the box's central region,
    and those from before ``prompt.depth_map_region`` on the central 50% x 50%."""
    data = _trained()
    data["prompt"].update(depth_map_percentile=25, depth_map_region=1.0)
    assert parse_spec(data, trained=True).depth_map_rule == DepthMapRule(percentile=25, region=1.0)
    del data["prompt"]["depth_map_region"]
    assert parse_spec(data, trained=True).depth_map_rule == DepthMapRule(percentile=25, region=0.5)
    del data["prompt"]["depth_map_percentile"]
    assert parse_spec(data, trained=True).depth_map_rule == DepthMapRule(percentile=50, region=0.5)


def test_the_shipped_bundle_spec_is_read():
    from pathlib import Path

    spec = load_spec(Path(__file__).resolve().parents[1] / "sdk" / "models" / "default" / "spec.json", trained=True)
    assert spec.sampling.time_pairs == "linspace_floor" and spec.image.input_long_side > 0


def test_schedule_table_must_not_increase():
    data = _trained()
    data["diffusion"]["alphas_cumprod"][10] = 0.9999
    with pytest.raises(SpecError, match="diffusion.alphas_cumprod: values must not increase"):
        parse_spec(data, trained=True)


def test_graph_structure_errors():
    data = _trained()
    del data["graphs"]["denoise_step"]
    with pytest.raises(SpecError, match=r"graphs: expected exactly backbone, prompt_encoder, denoise_step"):
        parse_spec(data)
    data = _trained()
    data["graphs"]["denoise_step"]["inputs"][3]["shape"] = ["N", 8]
    with pytest.raises(SpecError, match=r"tensor 'prompt' differs from its twin"):
        parse_spec(data)
    data = _trained()
    data["graphs"]["backbone"]["inputs"][0]["shape"] = [1, 3, "h", "W"]
    with pytest.raises(SpecError, match=r"graphs.backbone.inputs\[0\].shape: 'h' is neither"):
        parse_spec(data)
    data = _trained()
    data["graphs"]["backbone"]["outputs"][0]["dtype"] = "float16"
    with pytest.raises(SpecError, match=r"graphs.backbone.outputs\[0\].dtype: expected one of float32"):
        parse_spec(data)


def test_unreadable_file_is_named(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text("{not json")
    with pytest.raises(SpecError, match=r"^broken.json: not readable JSON"):
        load_spec(path)
    with pytest.raises(SpecError, match=r"^missing.json: file not found"):
        load_spec(tmp_path / "missing.json")
    path.write_text(json.dumps([1, 2]))
    with pytest.raises(SpecError, match=r"^broken.json: \(top level\): expected a JSON object"):
        load_spec(path)


def test_loader_needs_only_the_standard_library():
    import subprocess
    import sys

    code = ("import sys, catfree3d.models_spec as m; m.load_spec(); "
            "heavy = {'numpy', 'onnxruntime', 'torch', 'cv2'} & set(sys.modules); assert not heavy, heavy")
    subprocess.run([sys.executable, "-c", code], check=True)
