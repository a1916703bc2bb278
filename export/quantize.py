"""The int8 variant of the backbone: static QDQ quantisation calibrated on training-domain images, checked vs fp32.

Static, not dynamic: dynamic quantisation computes activation scales at run time, on every call, while static QDQ
fixes them at export from the calibration images, which lets onnxruntime fuse the quantised convolutions. The check
compares the features of held-out images with fp32 (the shipped variant: mean cosine 0.96-0.97 per tap, its
manifest's ``variants.int8.feature_cosine_vs_fp32``; latency in docs/BENCH.md).
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import onnx

from catfree3d.export.graphs import stamp, strip_source_info
from catfree3d.export.parity import ParityError
from catfree3d.models_spec import Spec
from catfree3d.runtime.sessions import create_session
from catfree3d.runtime.errors import InputError
from catfree3d.runtime.preprocess import preprocess

#: Held-out images (of the calibration set) on which the int8 backbone's features are compared with fp32.
INT8_HOLDOUT = 8
#: Smallest acceptable mean cosine between int8 and fp32 features (the shipped int8 variant measures 0.96-0.97).
INT8_MIN_COSINE = 0.9
#: File name of the int8 backbone in a bundle.
INT8_BACKBONE = "backbone_int8.onnx"


def quantize_backbone(fp32_path: Path, folder: Path, spec: Spec, images: list[np.ndarray],
                      metadata: dict[str, str]) -> dict[str, Any]:
    """Static QDQ int8 backbone (per-channel int8 weights, uint8 activations, MinMax calibration on ``images``).

    The last :data:`INT8_HOLDOUT` images are held out to compare features with fp32 (mean cosine per output;
    ParityError below :data:`INT8_MIN_COSINE`). The calibration feeds the backbone input the runtime makes
    (:func:`catfree3d.runtime.preprocess.preprocess`: the letterboxed uint8 image for a format-5 spec), and the
    quantiser leaves the graph's normalisation nodes in float. Call it before the process opens its first catfree3d
    session (the export does): onnxruntime's quantiser makes sessions with threads of their own, which a process
    running the shared thread pool refuses. Writes :data:`INT8_BACKBONE` into ``folder``; returns the manifest's
    variant record.
    """
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    if len(images) < 2:
        raise InputError(f"int8 calibration needs at least 2 images, got {len(images)}")
    tensors = [preprocess(image, spec)[0] for image in images]
    holdout = min(INT8_HOLDOUT, len(tensors) // 2)
    calib, check = tensors[:-holdout], tensors[-holdout:]
    input_name = spec.graphs["backbone"].input_names[0]

    class _Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self._items = iter(calib)

        def get_next(self) -> dict[str, np.ndarray] | None:
            item = next(self._items, None)
            return None if item is None else {input_name: item}

    target = folder / INT8_BACKBONE
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        pre, quant = Path(tmp) / "pre.onnx", Path(tmp) / "quant.onnx"
        quant_pre_process(str(fp32_path), str(pre), skip_symbolic_shape=True)
        quantize_static(str(pre), str(quant), _Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        calibrate_method=CalibrationMethod.MinMax)
        proto = onnx.load(str(quant))
    del proto.metadata_props[:]
    strip_source_info(proto)
    stamp(proto, metadata)
    onnx.save_model(proto, target)

    fp32 = create_session(fp32_path, ["CPUExecutionProvider"])
    int8 = create_session(target, ["CPUExecutionProvider"])
    names = list(spec.graphs["backbone"].output_names)
    cosines: dict[str, list[float]] = {name: [] for name in names}
    for tensor in check:
        for name, a, b in zip(names, fp32.run(names, {input_name: tensor}), int8.run(names, {input_name: tensor})):
            a, b = a.ravel().astype(np.float64), b.ravel().astype(np.float64)
            cosines[name].append(float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12)))
    mean_cosine = {name: float(np.mean(v)) for name, v in cosines.items()}
    if min(mean_cosine.values()) < INT8_MIN_COSINE:
        raise ParityError(f"int8 backbone: feature cosine vs fp32 {mean_cosine} below {INT8_MIN_COSINE}")
    return {"graphs": {"backbone": target.name},
            "quantization": {"format": "QDQ", "weights": "int8 per-channel", "activations": "uint8",
                             "calibration": "MinMax", "calibration_images": len(calib)},
            "feature_cosine_vs_fp32": mean_cosine, "holdout_images": len(check)}
