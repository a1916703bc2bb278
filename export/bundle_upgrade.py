"""Upgrade a spec-format-4 bundle to format 5: its backbone graphs take the letterboxed uint8 image.

Format 5 moves the input normalisation ``(rgb - normalize_mean) / normalize_std`` from the runtime's numpy into
the backbone graph, so a prediction skips one float copy of each view (``catfree3d bench``'s numpy glue). An
older bundle gets four nodes in front of each backbone graph (fp32 and every variant's): uint8 image
(1, H, W, 3) RGB -> Cast to float32 -> Transpose to (1, 3, H, W) -> Sub mean -> Div std, feeding the old input.
The other graphs are copied byte for byte; the spec keeps every trained value and takes the template's backbone
input; the manifest keeps its provenance, hashes the new files and records the upgrade under ``upgraded``.

Nothing is written unless every backbone graph's outputs equal the old graph's bit for bit on random images of two
sizes (the normalisation is the same float32 arithmetic in numpy and in onnxruntime), and the result loads as a
bundle. Training-side exports (``catfree3d export``) write format 5 directly
(:class:`catfree3d.export.graphs.BackboneGraph`).
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Any

import catfree3d
import numpy as np
import onnx
from catfree3d.export.bundle_rewrite import rewritten_bundle
from catfree3d.export.parity import ParityError
from catfree3d.models_spec import (
    SPEC_FORMAT_VERSION,
    UPGRADABLE_FORMAT,
    ImageSpec,
    parse_spec,
    template_dict,
)
from catfree3d.runtime.bundle import SPEC_NAME, Bundle, write_manifest
from catfree3d.runtime.errors import InputError
from catfree3d.runtime.preprocess import normalize
from catfree3d.runtime.sessions import create_session
from onnx import TensorProto, helper, numpy_helper

#: Backbone input sizes (H, W) of the bit-identity check (multiples of the stride: a square and a wide frame).
CHECK_SIZES = ((96, 96), (64, 160))
#: The graph metadata key that records the spec format (stamped by the exporter).
META_FORMAT = "catfree3d.spec_format_version"


def fold_normalisation(proto: onnx.ModelProto, image: ImageSpec, name: str) -> onnx.ModelProto:
    """``proto`` (a backbone graph taking the normalised float32 (1, 3, H, W) image as its first input) with the
    uint8 (1, H, W, 3) input ``name`` normalised inside it by ``image``'s mean and std; a new ModelProto."""
    model = onnx.ModelProto()
    model.CopyFrom(proto)
    graph = model.graph
    old = graph.input[0].name
    taken = {n for node in graph.node for n in (*node.input, *node.output)} | {i.name for i in graph.initializer}
    fresh = [f"image_fold_{k}" for k in ("mean", "std", "float", "nchw", "centred", "normalised")]
    if (name in taken and name != old) or any(n in taken for n in fresh):
        raise InputError(f"backbone graph: already has a tensor named {name!r} or image_fold_*; is it folded?")
    mean, std, as_float, nchw, centred, normalised = fresh
    for node in graph.node:  # the old input's readers now read the normalised image
        for i, tensor in enumerate(node.input):
            if tensor == old:
                node.input[i] = normalised
    graph.initializer.extend([numpy_helper.from_array(np.array(image.normalize_mean, np.float32), mean),
                              numpy_helper.from_array(np.array(image.normalize_std, np.float32), std)])
    nodes = [helper.make_node("Cast", [name], [as_float], to=TensorProto.FLOAT),
             helper.make_node("Transpose", [as_float], [nchw], perm=[0, 3, 1, 2]),
             helper.make_node("Sub", [nchw, mean], [centred]),
             helper.make_node("Div", [centred, std], [normalised])]
    del graph.input[0]
    graph.input.insert(0, helper.make_tensor_value_info(name, TensorProto.UINT8, [1, "H", "W", 3]))
    for node in reversed(nodes):
        graph.node.insert(0, node)
    for entry in model.metadata_props:
        if entry.key == META_FORMAT:
            entry.value = str(SPEC_FORMAT_VERSION)
    onnx.checker.check_model(model)
    return model


def _check_identical(old: bytes, new: bytes, file: str, image: ImageSpec, names: tuple[str, str]) -> None:
    """ParityError unless the folded graph ``new`` gives exactly ``old``'s outputs (numpy's normalisation in
    front) on random images of :data:`CHECK_SIZES`."""
    before = create_session(old, ["CPUExecutionProvider"], label=file)
    after = create_session(new, ["CPUExecutionProvider"], label=file)
    rng = np.random.default_rng(0)
    for h, w in CHECK_SIZES:
        pixels = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        want = before.run(None, {names[0]: normalize(pixels, image)})
        got = after.run(None, {names[1]: pixels[None]})
        if not all(np.array_equal(a, b) for a, b in zip(want, got)):
            raise ParityError(f"{file}: the folded graph's features differ from the old graph's at {h}x{w}")


def upgrade_bundle(bundle: str | Path, out: str | Path) -> dict[str, Any]:
    """Write the spec-format-4 bundle folder ``bundle`` as format 5 to ``out`` (which may be ``bundle`` itself: it
    is replaced only once every check passed; otherwise a new or empty folder). Returns the manifest's
    ``upgraded`` record. InputError for a bundle of another format or an ``out`` that is something else."""
    source, out = Path(bundle), Path(out)
    loaded = Bundle.load(source)
    if loaded.spec.format_version != UPGRADABLE_FORMAT:
        raise InputError(f"{source}: spec format {loaded.spec.format_version}; this command upgrades format "
                         f"{UPGRADABLE_FORMAT} bundles to {SPEC_FORMAT_VERSION} (export older checkpoints anew)")
    template = template_dict()
    data = dict(loaded.spec.data, format_version=SPEC_FORMAT_VERSION)
    data["image"] = dict(data["image"], normalize=template["image"]["normalize"])
    graphs = {name: dict(graph) for name, graph in data["graphs"].items()}
    graphs["backbone"]["inputs"] = template["graphs"]["backbone"]["inputs"]
    data["graphs"] = graphs
    spec = parse_spec(data, source=SPEC_NAME, trained=True)
    names = (loaded.spec.graphs["backbone"].input_names[0], spec.graphs["backbone"].input_names[0])
    files = [loaded.spec.graphs["backbone"].file] + [v["graphs"]["backbone"]
                                                     for v in (loaded.manifest.get("variants") or {}).values()
                                                     if "backbone" in v.get("graphs", {})]
    with rewritten_bundle(source, out) as staging:
        for file in files:
            old = (source / file).read_bytes()
            new = fold_normalisation(onnx.load_from_string(old), spec.image, names[1]).SerializeToString()
            _check_identical(old, new, file, spec.image, names)
            (staging / file).write_bytes(new)
        (staging / SPEC_NAME).write_text(spec.to_json(), encoding="utf-8")
        record = {"from_spec_format": UPGRADABLE_FORMAT, "to_spec_format": SPEC_FORMAT_VERSION, "graphs": files,
                  "catfree3d_version": catfree3d.__version__,
                  "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                  "check": f"features bit-identical at {', '.join(f'{h}x{w}' for h, w in CHECK_SIZES)}"}
        write_manifest(staging, dict(loaded.manifest, upgraded=record))
    return record
