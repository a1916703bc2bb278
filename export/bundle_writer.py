"""Writing a runtime bundle: three ONNX graphs, the trained spec, a manifest of hashes and provenance, checked.

The checkpoint's sha256 is stamped into every graph's ``metadata_props``; the manifest hashes every file and
records versions, the git commit and the (path-free) training record. The export ends with the parity checks of
:mod:`catfree3d.export.parity`; the folder is assembled beside the target and swapped in only once they passed.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime as ort
import torch

import catfree3d
from catfree3d.atomic import replace_dir, staging_dir
from catfree3d.export.confidence_fit import Progress, fit_into_bundle, fit_record
from catfree3d.export.contract import filled_spec
from catfree3d.export.graphs import EXAMPLE_SIZES, OPSET, example_inputs, export_graph, graph_module, scene_inputs
from catfree3d.export.model import CatFree3D
from catfree3d.export.parity import check_graphs, check_pipeline
from catfree3d.export.quantize import quantize_backbone
from catfree3d.models_spec import Spec
from catfree3d.paths import display_path
from catfree3d.runtime.bundle import (
    BUNDLE_FORMAT_VERSION,
    MANIFEST_NAME,
    META_CHECKPOINT,
    META_GRAPH,
    SPEC_NAME,
    write_manifest,
)
from catfree3d.runtime.errors import InputError

def _say(progress: Progress | None, message: str) -> None:
    if progress is not None:
        progress(message)


def export_bundle(model: CatFree3D, out: str | Path, checkpoint: dict[str, Any], *,
                  calib_images: list[np.ndarray] | None = None, confidence_data: str | Path | None = None,
                  confidence_images: int = 200, progress: Progress | None = None) -> dict[str, Any]:
    """Export ``model`` to the bundle folder ``out`` (replaced as a whole only once every check passed).

    ``checkpoint`` holds ``sha256`` (of the checkpoint file), ``file`` (its name) and the checkpoint dict's
    ``step``, ``train_config``, ``config``, ``metrics``, ``contract`` and a weight average's ``soup`` when known
    (:func:`catfree3d.export.checkpoint.checkpoint_record`). ``calib_images`` (RGB uint8 images of the training
    domain) adds the static-QDQ int8 backbone variant. ``confidence_data`` (an Omni3D split with 3D ground truth,
    held out of training) fits the spec's ``confidence`` on up to ``confidence_images`` of its images
    (:mod:`catfree3d.export.confidence_fit`). Returns the export report (also in the manifest); its
    ``contract`` says where the spec's training-time values came from (``"checkpoint"`` or ``"template"``).
    """
    out = Path(out)
    if out.exists() and not (out.is_dir() and (not any(out.iterdir()) or (out / MANIFEST_NAME).is_file())):
        raise InputError(f"{out}: exists and is not a bundle folder; refusing to replace it")
    model = model.eval()
    spec, contract = filled_spec(model, checkpoint.get("contract"), checkpoint.get("training_ranges"))
    staging = staging_dir(out)
    try:
        with torch.no_grad():
            report = _write_bundle(model, spec, contract, staging, checkpoint, calib_images,
                                   None if confidence_data is None else Path(confidence_data), confidence_images,
                                   progress)
        replace_dir(staging, out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return report


def _write_bundle(model: CatFree3D, spec: Spec, contract: str, folder: Path, checkpoint: dict[str, Any],
                  calib_images: list[np.ndarray] | None, confidence_data: Path | None, confidence_images: int,
                  progress: Progress | None) -> dict[str, Any]:
    metadata = {META_CHECKPOINT: checkpoint["sha256"], "catfree3d.version": catfree3d.__version__,
                "catfree3d.spec_format_version": str(spec.data["format_version"])}
    scene = scene_inputs(spec, EXAMPLE_SIZES, seed=0)
    ir_versions = set()
    for name, graph in spec.graphs.items():
        _say(progress, f"exporting {graph.file}")
        proto = export_graph(graph_module(name, model, spec), spec, graph, example_inputs(graph, scene),
                             {**metadata, META_GRAPH: name})
        ir_versions.add(proto.ir_version)
        onnx.save_model(proto, folder / graph.file)
    (folder / SPEC_NAME).write_text(spec.to_json(), encoding="utf-8")

    variants = {}
    if calib_images:
        _say(progress, "quantising the backbone (static QDQ int8)")
        variants["int8"] = quantize_backbone(folder / spec.graphs["backbone"].file, folder, spec, calib_images,
                                             {**metadata, META_GRAPH: "backbone"})

    manifest = {
        "format_version": BUNDLE_FORMAT_VERSION,
        "catfree3d_version": catfree3d.__version__,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "checkpoint": {"sha256": checkpoint["sha256"], "file": checkpoint.get("file"),
                       "step": checkpoint.get("step")},
        "git": _git_commit(),
        "versions": {"torch": torch.__version__, "onnx": onnx.__version__, "onnxruntime": ort.__version__,
                     "python": platform.python_version(), "opset": OPSET, "ir_version": max(ir_versions)},
        "training": portable({"model_config": checkpoint.get("config"), "train_config": checkpoint.get("train_config"),
                              "metrics": checkpoint.get("metrics"),
                              **({"soup": checkpoint["soup"]} if checkpoint.get("soup") else {})}),
        "contract": contract,
        "variants": variants,
    }
    write_manifest(folder, manifest)
    if confidence_data is not None:
        spec = fit_into_bundle(folder, spec, confidence_data, confidence_images, progress)
        manifest["confidence_fit"] = fit_record(confidence_data, confidence_images)
        write_manifest(folder, manifest)

    _say(progress, "checking onnxruntime against torch")
    checks = {"graphs": check_graphs(model, folder, spec), "pipeline": check_pipeline(model, folder)}
    manifest["export_check"] = checks
    write_manifest(folder, manifest)
    return {"bundle_files": manifest["files"], "checkpoint_sha256": checkpoint["sha256"], "export_check": checks,
            "variants": variants, "contract": contract}


def _git_commit() -> dict[str, Any]:
    """HEAD commit of the checkout this file lives in, and whether the tree has changes (None outside git)."""
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        status = ["git", "--no-optional-locks", "status", "--porcelain", "--untracked-files=no"]
        dirty = subprocess.run(status, cwd=here, capture_output=True, text=True, timeout=10,
                               check=True).stdout.strip() != ""
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": dirty}


def portable(value: Any) -> Any:
    """JSON-safe copy of checkpoint records in which absolute paths are shown by :func:`catfree3d.paths.display_path`
    (a bundle is shipped: it must not carry the paths of the machine that trained it)."""
    if isinstance(value, dict):
        return {str(k): portable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [portable(v) for v in value]
    if isinstance(value, (str, Path)):
        text = str(value)
        return display_path(text) if os.path.isabs(text) else text
    if isinstance(value, (np.generic,)):
        return value.item()
    if isinstance(value, (int, float, bool)) or value is None:
        return value
    return repr(value)

