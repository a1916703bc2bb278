"""The training-time contract: recorded in the checkpoint, written from there into the bundle's spec."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from catfree3d.errors import InputError
from catfree3d.export.backbone import TAP_CHANNELS
from catfree3d.export.contract import FROM_CHECKPOINT, FROM_TEMPLATE, contract_record, filled_spec
from catfree3d.export.model import CatFree3D, ModelConfig
from catfree3d.models_spec import SPEC_FORMAT_VERSION, DepthMapRule, load_spec
from conftest import TINY


@pytest.fixture(scope="module")
def model() -> CatFree3D:
    torch.manual_seed(0)
    return CatFree3D(ModelConfig(**TINY))


def test_the_record_holds_letterbox_normalisation_time_pairs_and_taps():
    record = contract_record(DepthMapRule())
    template = load_spec()
    assert record["format_version"] == SPEC_FORMAT_VERSION
    assert record["image"]["input_long_side"] == template.image.input_long_side
    assert record["image"]["normalize_std"] == template.image.normalize_std
    assert record["time_pairs"] == template.sampling.time_pairs == "linspace_floor"
    assert record["dims"] == {"C8": TAP_CHANNELS[0], "C16": TAP_CHANNELS[1], "C32": TAP_CHANNELS[2]}
    record = contract_record(DepthMapRule(percentile=25, region=1.0))
    assert record["depth_map_percentile"] == 25 and record["depth_map_region"] == 1.0


def test_the_bundle_keeps_the_depth_map_rule_its_checkpoint_was_trained_with(model):
    """A bundle's maps are read by the rule its surface prompts were trained on: the record's percentile and
    region; a checkpoint from before a field (and one without a record) was trained on its legacy value, the
    median of the central 50% x 50%."""
    record = contract_record(DepthMapRule(percentile=30, region=1.0))
    spec = filled_spec(model, record)[0]
    assert spec.depth_map_rule == DepthMapRule(percentile=30, region=1.0)
    assert spec.data["prompt"]["depth_map_region"] == 1.0  # written into the bundle's spec.json
    record.pop("depth_map_region")
    assert filled_spec(model, record)[0].depth_map_rule == DepthMapRule(percentile=30, region=0.5)
    record.pop("depth_map_percentile")
    assert filled_spec(model, record)[0].depth_map_rule == DepthMapRule(percentile=50, region=0.5)
    assert filled_spec(model, None)[0].depth_map_rule == DepthMapRule(percentile=50, region=0.5)


def test_the_bundle_spec_takes_the_checkpoints_record_not_todays_template(model):
    record = contract_record(DepthMapRule())
    record["image"] = {**record["image"], "input_long_side": 320, "normalize_mean": 120.0}
    spec, source = filled_spec(model, record)
    assert source == FROM_CHECKPOINT
    assert spec.image.input_long_side == 320 and spec.image.normalize_mean == 120.0
    assert [t.resolve(spec.sizes(H=64, W=64))[1] for t in spec.graphs["backbone"].outputs] == list(TAP_CHANNELS)
    assert spec.dims["D"] == TINY["d_model"]


def test_a_checkpoint_without_a_record_exports_with_the_template(model):
    spec, source = filled_spec(model, None)
    assert source == FROM_TEMPLATE
    assert spec.image == load_spec().image and spec.dims["C32"] == TAP_CHANNELS[2]


@pytest.mark.parametrize(("change", "message"), [
    (lambda r: r.pop("time_pairs"), r"^checkpoint: contract: missing time_pairs$"),
    (lambda r: r.update(format_version=99), r"^checkpoint: contract.format_version: .* recorded 99$"),
])
def test_a_malformed_record_is_named(model, change, message):
    record = contract_record(DepthMapRule())
    change(record)
    with pytest.raises(InputError, match=message):
        filled_spec(model, record)
