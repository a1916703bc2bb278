"""The contract a checkpoint carries from training to its bundle: what the runtime needs to reproduce training's input.

At training time :func:`contract_record` stores, in every checkpoint (key ``"contract"``), the spec format, the
image section the feature cache was built with (letterbox ``input_long_side``, ``stride``, ``pad_value``;
normalisation ``normalize_mean``, ``normalize_std``), the named DDIM time-pair rule and the backbone's tap channels
(the spec symbols ``C8``, ``C16``, ``C32``) and the depth-map rule its surface prompts were read with
(``prompt.depth_map_percentile`` and ``prompt.depth_map_region``, from the training config). At export
:func:`filled_spec` writes the checkpoint's record, not the template of the day, into the bundle's ``spec.json``,
so editing ``models_spec/spec.json`` later never changes how an old checkpoint exports. A checkpoint from before
the record (no ``"contract"`` key) exports with the template's values, and the export report says so
(``contract: "template"``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from catfree3d.export.backbone import TAP_CHANNELS
from catfree3d.models_spec import (LEGACY_DEPTH_MAP_RULE, SPEC_FORMAT_VERSION, DepthMapRule, Spec, parse_spec,
                                   template_dict)
from catfree3d.runtime.errors import InputError

if TYPE_CHECKING:
    from catfree3d.export.model import CatFree3D

#: Where a bundle's contract came from (the export report's ``contract``).
FROM_CHECKPOINT, FROM_TEMPLATE = "checkpoint", "template"
_KEYS = ("format_version", "image", "time_pairs", "dims")
#: Checkpoint contract formats that export into today's spec format. Format 4 adds only the export-time
#: ``confidence`` section, so a format-3 checkpoint's training-time contract (image, time pairs, dims) is the same.
CONTRACT_FORMATS = (3, SPEC_FORMAT_VERSION)


def tap_symbols(data: dict) -> list[str]:
    """The channel symbols of the backbone's outputs in a spec dict, in output order (``["C8", "C16", "C32"]``)."""
    return [t["shape"][1] for t in data["graphs"]["backbone"]["outputs"] if isinstance(t["shape"][1], str)]


def contract_record(depth_map_rule: DepthMapRule) -> dict[str, Any]:
    """The checkpoint's ``"contract"``: spec format, image section, time-pair rule and tap channels by symbol,
    as training uses them now (the template spec and :data:`catfree3d.export.backbone.TAP_CHANNELS`), and the
    depth-map rule the run reads its surface prompts with (``TrainConfig.depth_map_percentile`` and
    ``depth_map_region``)."""
    data = template_dict()
    return {"format_version": SPEC_FORMAT_VERSION, "image": data["image"],
            "time_pairs": data["sampling"]["time_pairs"], "dims": dict(zip(tap_symbols(data), TAP_CHANNELS)),
            "depth_map_percentile": float(depth_map_rule.percentile),
            "depth_map_region": float(depth_map_rule.region)}


def spec_contract(spec: Spec) -> dict[str, Any]:
    """The contract a trained spec holds, as :func:`contract_record` writes it: the record its checkpoint carried
    (for a bundle, whose checkpoint is not shipped)."""
    data, rule = spec.data, spec.depth_map_rule
    return {"format_version": spec.format_version, "image": data["image"],
            "time_pairs": data["sampling"]["time_pairs"], "dims": {s: data["dims"][s] for s in tap_symbols(data)},
            "depth_map_percentile": float(rule.percentile), "depth_map_region": float(rule.region)}


def contract_depth_map_rule(contract: dict[str, Any] | None) -> DepthMapRule:
    """The depth-map rule a checkpoint's ``contract`` records; each field missing from a record from before it (or
    from a checkpoint without a record) is the legacy one (:data:`catfree3d.models_spec.LEGACY_DEPTH_MAP_RULE`)."""
    record = contract or {}
    return DepthMapRule(percentile=float(record.get("depth_map_percentile", LEGACY_DEPTH_MAP_RULE.percentile)),
                        region=float(record.get("depth_map_region", LEGACY_DEPTH_MAP_RULE.region)))


def filled_spec(model: "CatFree3D", contract: dict[str, Any] | None = None,
                ranges: dict[str, list[float]] | None = None) -> tuple[Spec, str]:
    """The bundle spec of ``model``: the template with the checkpoint's ``contract`` (or the template's own values
    when None), the model's trained values (schedule table, T, objective, box normalisation, D, prompt fields) and the
    ``training_ranges`` training recorded (None: none).

    Returns the validated spec and where its contract came from (:data:`FROM_CHECKPOINT` or
    :data:`FROM_TEMPLATE`). InputError naming the field for a malformed record.
    """
    cfg = model.config
    data = template_dict()
    if contract is None:
        source = FROM_TEMPLATE
        data["dims"].update(zip(tap_symbols(data), TAP_CHANNELS))
    else:
        source = FROM_CHECKPOINT
        missing = [k for k in _KEYS if k not in contract] if isinstance(contract, dict) else list(_KEYS)
        if missing:
            raise InputError(f"checkpoint: contract: missing {', '.join(missing)}")
        if contract["format_version"] not in CONTRACT_FORMATS:
            raise InputError(f"checkpoint: contract.format_version: this catfree3d writes spec format "
                             f"{SPEC_FORMAT_VERSION} from checkpoints of formats "
                             f"{', '.join(map(str, CONTRACT_FORMATS))}; the checkpoint recorded "
                             f"{contract['format_version']!r}")
        data["image"] = dict(contract["image"])
        data["sampling"]["time_pairs"] = contract["time_pairs"]
        data["dims"].update(contract["dims"])
    rule = contract_depth_map_rule(contract)
    data["prompt"].update(depth_map_percentile=rule.percentile, depth_map_region=rule.region)
    data["diffusion"].update(T=int(cfg.T), schedule=cfg.schedule, objective=cfg.objective,
                             regress_t=int(cfg.regress_t),
                             alphas_cumprod=[float(a) for a in np.asarray(model.alphas_cumprod, dtype=np.float64)])
    data["box_params"].update(log_dims_range=float(cfg.log_dims_range), scale=float(cfg.scale))
    data["prompt"]["fields"] = list(cfg.prompt_fields)  # a checkpoint trained on fewer fields keeps its own
    for graph in data["graphs"].values():
        for tensor in graph["inputs"]:
            if tensor["name"] == "prompt":
                tensor["shape"] = [tensor["shape"][0], len(cfg.prompt_fields)]
    data["dims"]["D"] = int(cfg.d_model)
    data["training_ranges"] = ranges
    return parse_spec(data, source="spec.json", trained=True), source
