"""catfree3d: category-agnostic monocular 3D boxes (CatFree3D), numpy + onnxruntime at inference."""

__version__ = "0.1.0"
