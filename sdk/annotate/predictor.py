"""The model as the annotator uses it: the runtime pipeline's stages, with each image's backbone features kept.

A slider move changes only an object's depth, so only the prompt encoder and the denoiser have to run again:
the backbone (about two thirds of a prediction) runs once per image. The stages are those of
:meth:`catfree3d.runtime.pipeline.Pipeline.predict`, so the boxes are the ones ``Detector3D.predict`` and
``catfree3d predict`` give for the same inputs and seed.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Images whose backbone features are kept in memory.
FEATURE_CACHE = 4


@dataclass(frozen=True)
class Candidate:
    """One box: centre (3,) m, dims (3,) [w, h, l] m, R (3, 3) object -> camera, corners (8, 3) m, camera frame."""

    center: np.ndarray
    dims: np.ndarray
    R: np.ndarray
    corners: np.ndarray
    confidence: float  #: the runtime's confidence (catfree3d.runtime.confidence)


class Predictor:
    """Predictions for the boxes of one image at a time, backbone features cached per image key.

    ``bundle``: a bundle folder or None for the shipped one; ``threads``: onnxruntime threads; ``samples``
    (None: the bundle's spec default) and ``seed`` as in ``catfree3d predict``. Thread-safe."""

    def __init__(self, bundle: str | Path | None = None, threads: int | None = None, samples: int | None = None,
                 seed: int = 0) -> None:
        from catfree3d.runtime.bundle import Bundle, default_bundle_path
        from catfree3d.runtime.pipeline import Pipeline

        self.pipeline = Pipeline(Bundle.load(default_bundle_path() if bundle is None else bundle), threads=threads)
        self.checkpoint_sha256 = self.pipeline.bundle.checkpoint_sha256
        #: The bundle's depth-map rule (``Spec.depth_map_rule``), for the depths read from a depth map.
        self.depth_map_rule = self.pipeline.spec.depth_map_rule
        self.samples = samples
        self.seed = seed
        self._features: OrderedDict[object, object] = OrderedDict()
        self._lock = threading.Lock()

    def predict(self, key: object, rgb: np.ndarray, boxes: np.ndarray, depths: np.ndarray, K: np.ndarray,
                surface: np.ndarray | None = None, map_spread: np.ndarray | None = None
                ) -> list[tuple[Candidate, list[Candidate]]]:
        """Per object of boxes (N, 4) xyxy px at depths (N,) m (of the visible surface where ``surface`` (N,) bool,
        with the depth map's ``map_spread`` (N, 4), as the runtime's ``encode_prompts`` takes them): the model's box and
        every proposal (most confident first). ``key`` names the image ``rgb`` (H, W, 3) uint8 for the feature
        cache."""
        p = self.pipeline
        with self._lock:
            features = self._features.get(key)
            if features is not None:
                self._features.move_to_end(key)
        if features is None:
            features = p.encode_image(rgb)
            with self._lock:
                self._features[key] = features
                while len(self._features) > FEATURE_CACHE:
                    self._features.popitem(last=False)
        boxes = np.asarray(boxes, dtype=np.float64)
        depths = np.asarray(depths, dtype=np.float64)
        pred = p.predict_objects(features, boxes, depths, K, surface, map_spread=map_spread, samples=self.samples,
                                 seed=self.seed, return_proposals=True)
        props = pred.proposals
        assert props is not None  # asked for
        pc, pd, pR, corners, confidence = (props[k] for k in ("center", "dims", "R", "corners", "confidence"))
        out = []
        for i in range(len(boxes)):
            best = Candidate(pred.center[i], pred.dims[i], pred.R[i], pred.corners[i], float(pred.confidence[i]))
            order = np.argsort(-confidence[i], kind="stable")
            out.append((best, [Candidate(pc[i, j], pd[i, j], pR[i, j], corners[i, j], float(confidence[i, j]))
                               for j in order]))
        return out
