"""Would folding the input normalisation into the backbone graph (a uint8 input) make a prediction faster?

Builds, in a temporary folder, the bundle's fp32 backbone with four nodes in front of it (uint8 (1, H, W, 3) RGB ->
Cast -> Transpose to (1, 3, H, W) -> Sub mean -> Div std, the spec's ``normalize_mean`` and ``normalize_std``), checks
that its three outputs equal the original graph's on the letterboxed image bit for bit, and times the two paths
interleaved on the same onnxruntime settings: numpy's ``normalize`` then the graph, against the folded graph alone.
Prints one JSON object (median and 90th percentile milliseconds of each path). The image is the 512 x 512 of
``catfree3d bench`` (random pixels, seed 0).

    python benchmarks/fold_normalisation.py [--bundle sdk/models/default] [--threads 2] [--repeats 200]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import onnx
from catfree3d.runtime.bundle import Bundle, default_bundle_path
from catfree3d.runtime.preprocess import letterbox, normalize
from catfree3d.runtime.sessions import create_session
from onnx import TensorProto, helper, numpy_helper


def folded(graph_file: Path, mean: float, std: float) -> onnx.ModelProto:
    """The backbone graph with a uint8 (1, H, W, 3) input ``image_u8`` normalised inside it."""
    model = onnx.load(str(graph_file))
    graph = model.graph
    name = graph.input[0].name
    graph.initializer.extend([numpy_helper.from_array(np.array(mean, np.float32), "fold_mean"),
                              numpy_helper.from_array(np.array(std, np.float32), "fold_std")])
    nodes = [helper.make_node("Cast", ["image_u8"], ["fold_f"], to=TensorProto.FLOAT),
             helper.make_node("Transpose", ["fold_f"], ["fold_t"], perm=[0, 3, 1, 2]),
             helper.make_node("Sub", ["fold_t", "fold_mean"], ["fold_s"]),
             helper.make_node("Div", ["fold_s", "fold_std"], [name])]
    del graph.input[0]
    graph.input.insert(0, helper.make_tensor_value_info("image_u8", TensorProto.UINT8, [1, "H", "W", 3]))
    for node in reversed(nodes):
        graph.node.insert(0, node)
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", type=Path, default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    bundle = Bundle.load(args.bundle or default_bundle_path())
    image_spec, graph = bundle.spec.image, bundle.spec.graphs["backbone"]
    name = graph.input_names[0]
    rng = np.random.default_rng(0)
    padded, _ = letterbox(rng.integers(0, 256, (512, 512, 3), dtype=np.uint8), image_spec)
    original = create_session(bundle.graph_files["backbone"], ["CPUExecutionProvider"], args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "backbone_u8.onnx"
        onnx.save(folded(bundle.graph_files["backbone"], image_spec.normalize_mean, image_spec.normalize_std), path)
        fold = create_session(path, ["CPUExecutionProvider"], args.threads)

    def run_float() -> list[np.ndarray]:
        return original.run(None, {name: normalize(padded, image_spec)})

    def run_folded() -> list[np.ndarray]:
        return fold.run(None, {"image_u8": np.ascontiguousarray(padded[None])})

    identical = all(np.array_equal(a, b) for a, b in zip(run_float(), run_folded()))
    times: dict[str, list[float]] = {"numpy normalise + graph": [], "folded graph": []}
    for _ in range(args.repeats):
        for key, fn in (("numpy normalise + graph", run_float), ("folded graph", run_folded)):
            start = time.perf_counter()
            fn()
            times[key].append((time.perf_counter() - start) * 1e3)
    print(json.dumps({"bundle": bundle.path.name, "threads": args.threads, "repeats": args.repeats,
                      "outputs_bit_identical": identical,
                      **{key: {"median_ms": round(float(np.median(v)), 2),
                               "p90_ms": round(float(np.percentile(v, 90)), 2)} for key, v in times.items()}},
                     indent=1))


if __name__ == "__main__":
    main()
