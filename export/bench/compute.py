"""How close a graph runs to the hardware: its multiply-accumulate count and a measured matmul peak.

:func:`graph_macs` counts the MACs of an ONNX graph's Conv, MatMul and Gemm nodes at a given input shape (ONNX
shape inference fixes every tensor's shape; the other ops, activations and additions, are memory-bound and not
counted). :func:`matmul_peak` measures float32 GEMM throughput with numpy (its BLAS) and onnxruntime (a
one-node MatMul graph on the shared thread pool); the achieved GFLOP/s of the backbone is ``2 * MACs / time``.
Both need the ``onnx`` package (the training extra); they are imported here, inside the functions.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Sequence

import numpy as np

#: Side of the square float32 matrices of the peak measurement (2 * 1024^3 = 2.1 GFLOP per product).
PEAK_SIZE = 1024


def graph_macs(path: str | Path, input_shape: Sequence[int]) -> dict[str, int]:
    """MACs of the Conv, MatMul and Gemm nodes of the ONNX graph at ``path`` with its first input fixed to
    ``input_shape``: {"Conv": ..., "MatMul": ..., "Gemm": ..., "total": ...}.

    Conv: output elements x (C_in / group) x kernel area; MatMul: output elements x the contracted size; Gemm:
    M x N x K. Raises ValueError if a counted node's shape stays unknown after shape inference.
    """
    import onnx
    from onnx import shape_inference

    model = onnx.load(str(path))
    dims = model.graph.input[0].type.tensor_type.shape.dim
    if len(dims) != len(input_shape):
        raise ValueError(f"{Path(path).name}: input has rank {len(dims)}, got shape {list(input_shape)}")
    for dim, value in zip(dims, input_shape):
        dim.ClearField("dim_param")
        dim.dim_value = int(value)
    model = shape_inference.infer_shapes(model, data_prop=True)
    shapes: dict[str, list[int | None]] = {i.name: list(i.dims) for i in model.graph.initializer}
    for info in (*model.graph.input, *model.graph.value_info, *model.graph.output):
        shapes[info.name] = [d.dim_value if d.HasField("dim_value") else None
                             for d in info.type.tensor_type.shape.dim]

    def shape(name: str, node: onnx.NodeProto) -> list[int]:
        found = shapes.get(name)
        if found is None or None in found:
            raise ValueError(f"{Path(path).name}: shape of {name!r} (input of {node.op_type} node {node.name!r}) "
                             "is unknown after shape inference")
        return [int(v) for v in found]

    counts = {"Conv": 0, "MatMul": 0, "Gemm": 0}
    for node in model.graph.node:
        if node.op_type == "Conv":
            counts["Conv"] += int(np.prod(shape(node.output[0], node))) * int(np.prod(shape(node.input[1], node)[1:]))
        elif node.op_type == "MatMul":
            counts["MatMul"] += int(np.prod(shape(node.output[0], node))) * shape(node.input[0], node)[-1]
        elif node.op_type == "Gemm":
            a = shape(node.input[0], node)
            trans_a = any(attr.name == "transA" and attr.i for attr in node.attribute)
            counts["Gemm"] += int(np.prod(shape(node.output[0], node))) * (a[0] if trans_a else a[1])
    counts["total"] = sum(counts.values())
    return counts


def _best_seconds(run, repeats: int) -> float:
    run()  # warm-up: thread pool start, packing buffers
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return best


def matmul_peak(providers: Sequence[str] | None = None, size: int = PEAK_SIZE, repeats: int = 10) -> dict[str, float]:
    """Best-of-``repeats`` float32 GEMM GFLOP/s of a ``size`` x ``size`` product: {"numpy": ..., "onnxruntime":
    ..., "size": size}. numpy's BLAS threads follow OMP/OPENBLAS_NUM_THREADS of the process; onnxruntime's run on
    the process's shared pool (create it first, with the benchmark's thread count)."""
    from onnx import TensorProto, helper, numpy_helper

    from catfree3d.runtime.sessions import create_session, resolve_providers

    rng = np.random.default_rng(0)
    a = rng.standard_normal((size, size)).astype(np.float32)
    b = rng.standard_normal((size, size)).astype(np.float32)
    flop = 2.0 * size**3
    numpy_s = _best_seconds(lambda: a @ b, repeats)

    graph = helper.make_graph(
        [helper.make_node("MatMul", ["a", "b"], ["c"])], "matmul_peak",
        [helper.make_tensor_value_info("a", TensorProto.FLOAT, [size, size])],
        [helper.make_tensor_value_info("c", TensorProto.FLOAT, [size, size])],
        initializer=[numpy_helper.from_array(b, "b")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 9
    session = create_session(model.SerializeToString(), resolve_providers(providers))
    ort_s = _best_seconds(lambda: session.run(["c"], {"a": a}), repeats)
    return {"numpy": flop / numpy_s / 1e9, "onnxruntime": flop / ort_s / 1e9, "size": size}
