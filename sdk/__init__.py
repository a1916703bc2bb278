"""catfree3d: category-agnostic monocular 3D boxes (CatFree3D), numpy + onnxruntime at inference.

``from catfree3d import Detector3D, Box3D`` imports the detector lazily, so importing any ``catfree3d``
sub-package stays cheap.
"""

from typing import Any

__version__ = "0.1.0"
__all__ = ["Box3D", "Detector3D", "__version__"]


def __getattr__(name: str) -> Any:
    if name in ("Detector3D", "Box3D"):
        from catfree3d import detector

        return getattr(detector, name)
    raise AttributeError(f"module 'catfree3d' has no attribute '{name}'")
