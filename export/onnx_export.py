"""``catfree3d export``: a training checkpoint file -> a runtime bundle folder (three ONNX graphs, spec, manifest).

The pieces: :mod:`catfree3d.export.checkpoint` (read the checkpoint), :mod:`catfree3d.export.contract` (the bundle's
spec from the checkpoint's training-time contract), :mod:`catfree3d.export.graphs` (graph wrappers and ONNX
export), :mod:`catfree3d.export.quantize` (the int8 backbone), :mod:`catfree3d.export.parity` (onnxruntime against
torch) and :mod:`catfree3d.export.bundle_writer` (the folder, its manifest and the atomic swap).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterator

import numpy as np

from catfree3d.export.bundle_writer import Progress, export_bundle
from catfree3d.export.checkpoint import load_checkpoint
from catfree3d.runtime.errors import InputError


def iter_calibration_images(data_json: Path, limit: int) -> Iterator[np.ndarray]:
    """Up to ``limit`` RGB images of an Omni3D-format dataset (evenly spread over its images)."""
    import cv2

    from catfree3d.data import load_omni3d

    records = load_omni3d(data_json).images
    if not records:
        raise InputError(f"{data_json}: has no images to calibrate on")
    for i in np.linspace(0, len(records) - 1, min(limit, len(records))).round().astype(int):
        bgr = cv2.imread(str(records[i].file_path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(f"{records[i].file_path}: cannot read image")
        yield np.ascontiguousarray(bgr[:, :, ::-1])


def export_checkpoint(ckpt: str | Path, out: str | Path, calib: str | Path | None = None, calib_images: int = 64,
                      confidence_data: str | Path | None = None, confidence_images: int = 200,
                      progress: Progress | None = None) -> dict[str, Any]:
    """``catfree3d export``: checkpoint file -> bundle folder (see :func:`export_bundle`)."""
    if progress is not None:
        progress(f"loading {Path(ckpt).name}")
    model, record = load_checkpoint(ckpt)
    images = list(iter_calibration_images(Path(calib), calib_images)) if calib is not None else None
    return export_bundle(model, out, record, calib_images=images, confidence_data=confidence_data,
                         confidence_images=confidence_images, progress=progress)
