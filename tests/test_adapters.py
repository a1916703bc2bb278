"""from_supervision / from_ultralytics with stand-in objects shaped like those libraries' results."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from catfree3d.adapters import from_supervision, from_ultralytics
from catfree3d.errors import InputError

XYXY = np.array([[40.0, 50.0, 120.0, 170.0], [150.0, 80.0, 300.0, 200.0]], dtype=np.float32)


class FakeTensor:
    """The part of a torch.Tensor the adapter uses (``detach().cpu().numpy()``)."""

    def __init__(self, values: np.ndarray) -> None:
        self.values = values

    def detach(self) -> "FakeTensor":
        return self

    def cpu(self) -> "FakeTensor":
        return self

    def numpy(self) -> np.ndarray:
        return self.values


class FakeDetections:
    """supervision.Detections: xyxy, confidence, class_id, data."""

    def __init__(self, with_names: bool = True) -> None:
        self.xyxy = XYXY
        self.confidence = np.array([0.9, 0.35], dtype=np.float32)
        self.class_id = np.array([56, 60])
        self.data = {"class_name": np.array(["chair", "dining table"])} if with_names else {}


class FakeBoxes:
    def __init__(self) -> None:
        self.xyxy = FakeTensor(XYXY)
        self.conf = FakeTensor(np.array([0.9, 0.35], dtype=np.float32))
        self.cls = FakeTensor(np.array([56.0, 60.0], dtype=np.float32))


class FakeResults:
    """ultralytics.engine.results.Results: boxes and names."""

    def __init__(self) -> None:
        self.boxes = FakeBoxes()
        self.names = {56: "chair", 60: "dining table"}


def test_from_supervision() -> None:
    det = from_supervision(FakeDetections())
    np.testing.assert_array_equal(det.xyxy, XYXY)
    assert det.labels == ["chair", "dining table"] and isinstance(det.labels[0], str)
    np.testing.assert_allclose(det.scores, [0.9, 0.35], rtol=1e-6)
    assert from_supervision(FakeDetections(with_names=False)).labels == [56, 60]
    with pytest.raises(InputError, match="supervision.Detections"):
        from_supervision([[0, 0, 1, 1]])


def test_from_ultralytics() -> None:
    det = from_ultralytics(FakeResults())
    np.testing.assert_array_equal(det.xyxy, XYXY)
    assert det.labels == ["chair", "dining table"]
    np.testing.assert_allclose(det.scores, [0.9, 0.35], rtol=1e-6)
    with pytest.raises(InputError, match=r"model\(image\)\[0\]"):
        from_ultralytics([FakeResults()])


def test_adapter_output_feeds_the_detector(tiny_bundle: Path) -> None:
    from catfree3d import Detector3D

    image = np.zeros((240, 320, 3), np.uint8)
    boxes = Detector3D(tiny_bundle).predict(image, depth=3.0, **from_ultralytics(FakeResults()).as_kwargs())
    assert boxes.labels == ["chair", "dining table"]
    records = json.loads(boxes.to_json())
    assert [r["score"] for r in records] == pytest.approx([0.9, 0.35], rel=1e-6)


def test_passing_a_detections_object_as_boxes_names_the_adapter(tiny_bundle: Path) -> None:
    from catfree3d import Detector3D

    with pytest.raises(InputError, match=r"FakeDetections; convert .*from_supervision"):
        Detector3D(tiny_bundle).predict(np.zeros((240, 320, 3), np.uint8), FakeDetections(), 3.0)
