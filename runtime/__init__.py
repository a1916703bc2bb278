"""catfree3d.runtime: inference with numpy, onnxruntime and cv2 only (never torch or onnx).

``from catfree3d.runtime import Bundle, Pipeline, default_bundle_path`` loads the heavy parts (onnxruntime, cv2)
on first use only, so that importing ``catfree3d.runtime.geometry`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Bundle": "catfree3d.runtime.bundle",
    "default_bundle_path": "catfree3d.runtime.bundle",
    "Pipeline": "catfree3d.runtime.pipeline",
    "Prediction": "catfree3d.runtime.pipeline",
    "BundleError": "catfree3d.runtime.errors",
    "InputError": "catfree3d.runtime.errors",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """Lazy re-exports (PEP 562)."""
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'catfree3d.runtime' has no attribute {name!r}")
