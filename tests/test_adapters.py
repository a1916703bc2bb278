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


class FakeMasks:
    """ultralytics Masks: ``xy``, one polygon (k, 2) per box in the original image's pixels."""

    def __init__(self, polygons: list[np.ndarray]) -> None:
        self.xy = polygons


def test_segmentation_masks_come_at_the_image_size() -> None:
    """A YOLO-seg result's polygons are filled at ``orig_shape`` (H, W), one mask per box; supervision's ``mask`` is
    taken as it is; a detector without masks gives None, and a polygon count unlike the box count is an error."""
    result = FakeResults()
    result.orig_shape = (240, 320)
    result.masks = FakeMasks([np.array([[40, 50], [120, 50], [120, 170], [40, 170]], np.float32),
                              np.zeros((0, 2), np.float32)])
    masks = from_ultralytics(result).masks
    assert masks.shape == (2, 240, 320) and masks.dtype == bool
    assert masks[0, 50:171, 40:121].all() and masks[0].sum() == 121 * 81 and not masks[1].any()
    assert from_ultralytics(FakeResults()).masks is None and from_supervision(FakeDetections()).masks is None
    detections = FakeDetections()
    detections.mask = masks
    np.testing.assert_array_equal(from_supervision(detections).masks, masks)
    result.masks = FakeMasks(result.masks.xy[:1])
    with pytest.raises(InputError, match="2 boxes but 1 mask polygons"):
        from_ultralytics(result)
    assert "masks" not in from_supervision(detections).as_kwargs()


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
