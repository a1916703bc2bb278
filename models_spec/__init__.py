"""The graph contract between the torch exporter and the numpy + onnxruntime runtime (stdlib only).

``spec.json`` beside this file is the template: every name, dtype, shape, frame, unit and default that both sides
read. A model bundle ships its own copy with the trained values filled in (``diffusion.alphas_cumprod``, the fixed
sizes in ``dims``, the box normalisation). :func:`load_spec` reads and validates either; :func:`parse_spec`
validates a dict (the exporter fills the template and parses it back with ``trained=True``).

Shapes are lists of ints and symbols. A symbol listed in ``dims`` (``D``, the conditioning width) is a fixed size
known once a model is trained; every other symbol (``N`` objects, ``P`` proposals, ``H``/``W`` the letterboxed
image size and expressions such as ``H/8``) is a dynamic axis of the exported graph.

Modules: :mod:`~catfree3d.models_spec.schema` (the constants, such as ``GRAPH_NAMES``, and the typed records),
:mod:`~catfree3d.models_spec.parse` (the validator), :mod:`~catfree3d.models_spec.fields` (its field reader);
everything public is re-exported here.
"""

from __future__ import annotations

import json
from pathlib import Path

from catfree3d.models_spec.fields import SpecError
from catfree3d.models_spec.parse import parse_confidence, parse_spec
from catfree3d.models_spec.schema import (
    BOX_ENCODINGS,
    DTYPES,
    GRAPH_NAMES,
    LEGACY_DEPTH_MAP_RULE,
    READABLE_FORMAT_VERSIONS,
    RESIZE_RULES,
    SPEC_FORMAT_VERSION,
    TEMPLATE_PATH,
    TIME_PAIR_RULES,
    UPGRADABLE_FORMAT,
    BoxParamSpec,
    ConfidenceSpec,
    DepthMapRule,
    DiffusionSpec,
    GraphSpec,
    ImageSpec,
    ParitySpec,
    RefineSpec,
    SamplingSpec,
    Spec,
    TensorSpec,
    TrainingRanges,
)

__all__ = ["DTYPES", "GRAPH_NAMES", "LEGACY_DEPTH_MAP_RULE", "READABLE_FORMAT_VERSIONS", "RESIZE_RULES",
           "SPEC_FORMAT_VERSION", "TEMPLATE_PATH", "UPGRADABLE_FORMAT",
           "TIME_PAIR_RULES", "BOX_ENCODINGS", "BoxParamSpec", "ConfidenceSpec", "DepthMapRule",
           "DiffusionSpec", "GraphSpec",
           "ImageSpec", "ParitySpec", "RefineSpec", "SamplingSpec", "Spec", "SpecError", "TensorSpec", "TrainingRanges", "load_spec",
           "parse_confidence", "parse_spec", "template_dict"]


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
