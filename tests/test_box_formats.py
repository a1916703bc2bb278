"""Detector output formats read as prompts: one test per format, and `auto` never misreading a COCO file as xyxy."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from catfree3d.box_formats import detect_format, open_boxes, to_xyxy
from catfree3d.errors import InputError

W, H = 320, 240
#: Two objects as xyxy pixels, and the same as COCO x, y, w, h. The second would pass as xyxy too (w > x, h > y).
XYXY = [[40.0, 50.0, 120.0, 170.0], [20.0, 10.0, 200.0, 150.0]]
XYWH = [[40.0, 50.0, 80.0, 120.0], [20.0, 10.0, 180.0, 140.0]]


@pytest.fixture
def image(tmp_path: Path) -> Path:
    path = tmp_path / "000042.png"
    cv2.imwrite(str(path), np.zeros((H, W, 3), np.uint8))
    return path


def _write(path: Path, data: object) -> Path:
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def test_xyxy_list_is_read_by_auto(tmp_path: Path, image: Path) -> None:
    path = _write(tmp_path / "b.json", [{"bbox": b, "depth": 2.0, "label": "a"} for b in XYXY])
    assert detect_format(path) == "xyxy"
    p = open_boxes(path).for_image(image)
    np.testing.assert_array_equal(p.boxes, XYXY)
    assert p.labels == ("a", "a") and p.scores is None


def test_xywh_list(tmp_path: Path, image: Path) -> None:
    path = _write(tmp_path / "b.json", [{"bbox": b, "score": 0.9} for b in XYWH])
    p = open_boxes(path, "xywh").for_image(image)
    np.testing.assert_array_equal(p.boxes, XYXY)
    np.testing.assert_array_equal(p.scores, [0.9, 0.9])


def test_coco_results_file_is_read_as_coco_never_as_xyxy(tmp_path: Path, image: Path) -> None:
    """Each bbox [x, y, w, h] here has w > x and h > y, so it would also be a valid xyxy box: auto must see COCO."""
    records = [{"image_id": 42, "category_id": 3, "bbox": b, "score": s} for b, s in zip(XYWH, (0.9, 0.2))]
    records.append({"image_id": 7, "category_id": 1, "bbox": [0, 0, 5, 5], "score": 0.99})  # another image
    path = _write(tmp_path / "results.json", records)
    assert detect_format(path) == "coco"
    p = open_boxes(path).for_image(image)  # image 000042.png is image_id 42
    np.testing.assert_array_equal(p.boxes, XYXY)
    assert p.labels == (3, 3)
    np.testing.assert_array_equal(p.scores, [0.9, 0.2])
    kept = open_boxes(path, min_score=0.5).for_image(image)
    np.testing.assert_array_equal(kept.boxes, XYXY[:1])


def test_coco_annotation_file_matches_images_by_file_name(tmp_path: Path, image: Path) -> None:
    data = {"images": [{"id": 5, "file_name": "sub/000042.png"}], "categories": [{"id": 3, "name": "chair"}],
            "annotations": [{"id": 1, "image_id": 5, "category_id": 3, "bbox": XYWH[0]}]}
    path = _write(tmp_path / "coco.json", data)
    assert detect_format(path) == "coco"
    p = open_boxes(path).for_image(image)
    np.testing.assert_array_equal(p.boxes, XYXY[:1])
    assert p.labels == ("chair",)


def test_ambiguous_records_are_refused_naming_the_formats(tmp_path: Path) -> None:
    path = _write(tmp_path / "b.json", [{"bbox": b, "score": 0.5, "category_id": 1} for b in XYWH])
    with pytest.raises(InputError, match="xywh or xyxy"):
        open_boxes(path)
    assert open_boxes(path, "xywh") is not None  # naming the format reads it


def test_yolo_txt_uses_the_image_size(tmp_path: Path, image: Path) -> None:
    lines = []
    for (x1, y1, x2, y2), conf in zip(XYXY, (0.8, 0.3)):
        cx, cy = (x1 + x2 + 1) / 2 / W, (y1 + y2 + 1) / 2 / H  # pixel x1 is normalised (x1 + 0.5) / W
        lines.append(f"2 {cx} {cy} {(x2 - x1) / W} {(y2 - y1) / H} {conf}")
    path = _write(tmp_path / "000042.txt", "\n".join(lines) + "\n")
    assert detect_format(path) == "yolo"
    p = open_boxes(path).for_image(image)
    # normalised 0 and 1 are the image's outer edges (-0.5 and W - 0.5): pixel box = normalised * W - 0.5
    np.testing.assert_allclose(p.boxes, np.array(XYXY), atol=1e-9)
    assert p.labels == (2, 2)
    np.testing.assert_array_equal(open_boxes(tmp_path / "000042.txt", min_score=0.5).for_image(image).scores, [0.8])
    folder = tmp_path / "labels"
    folder.mkdir()
    (folder / "000042.txt").write_text(path.read_text())
    np.testing.assert_allclose(open_boxes(folder).for_image(image).boxes, XYXY, atol=1e-9)


def test_yolo_rejects_pixel_coordinates(tmp_path: Path, image: Path) -> None:
    path = _write(tmp_path / "a.txt", "0 100 120 40 60\n")
    with pytest.raises(InputError, match=r"a.txt: line 1: .*normalised"):
        open_boxes(path).for_image(image)


def test_voc_xml_gives_name_as_label(tmp_path: Path, image: Path) -> None:
    objs = "".join(
        f"<object><name>{n}</name><bndbox><xmin>{x1 + 1}</xmin><ymin>{y1 + 1}</ymin><xmax>{x2 + 1}</xmax>"
        f"<ymax>{y2 + 1}</ymax></bndbox></object>" for n, (x1, y1, x2, y2) in zip(("dog", "cat"), XYXY))
    path = _write(tmp_path / "000042.xml", f"<annotation><filename>000042.png</filename>{objs}</annotation>")
    assert detect_format(path) == "voc"
    p = open_boxes(path).for_image(image)
    np.testing.assert_array_equal(p.boxes, XYXY)  # VOC is 1-based
    assert p.labels == ("dog", "cat")


def test_omni3d_file(tmp_path: Path, image: Path) -> None:
    data = {"images": [{"id": 1, "file_path": "000042.png", "width": W, "height": H,
                        "K": [[300, 0, 160], [0, 300, 120], [0, 0, 1]]}],
            "annotations": [{"id": 9, "image_id": 1, "bbox2D_tight": XYXY[0], "depth": 3.0, "category_name": "x"}]}
    path = _write(tmp_path / "omni.json", data)
    assert detect_format(path) == "omni3d"
    p = open_boxes(path).for_image(image)
    np.testing.assert_array_equal(p.boxes, XYXY[:1])
    assert p.labels == ("x",) and p.depths.tolist() == [3.0]


def test_array_layouts() -> None:
    np.testing.assert_array_equal(to_xyxy(XYWH, "xywh"), XYXY)
    cxcywh = [[(a + c) / 2, (b + d) / 2, c - a, d - b] for a, b, c, d in XYXY]
    np.testing.assert_array_equal(to_xyxy(cxcywh, "cxcywh"), XYXY)
    with pytest.raises(InputError, match="boxes_format"):
        to_xyxy(XYXY, "yolo")


def test_yolo_lines_in_a_json_named_file_are_refused_naming_yolo(tmp_path: Path) -> None:
    path = _write(tmp_path / "labels.json", "0 0.5 0.5 0.2 0.3\n")
    with pytest.raises(InputError, match="--boxes-format yolo"):
        open_boxes(path)


def test_min_score_keeps_each_boxs_own_kind() -> None:
    """--min-score drops a box with everything that belongs to it, its box kind included."""
    from catfree3d.box_formats import with_min_score
    from catfree3d.inputs import BoxPrompts

    prompts = BoxPrompts(np.arange(12.0).reshape(3, 4), np.ones(3), ("a", "b", "c"), None, "x.json",
                         scores=np.array([0.1, 0.9, 0.5]), projected=np.array([True, False, True]))
    kept = with_min_score(prompts, 0.4)
    assert kept.labels == ("b", "c") and kept.projected.tolist() == [False, True]
