"""The refinement of a detector's 2D boxes (catfree3d.runtime.box_refine) and the sampler's second prompt pass."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from catfree3d.models_spec import (
    RefineSpec,
    SpecError,
    load_spec,
    parse_spec,
    template_dict,
)
from catfree3d.runtime.box_refine import refine_boxes
from catfree3d.runtime.geometry import box_corners, box_to_2d

REPO = Path(__file__).resolve().parents[1]
K = np.array([[400.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
SPEC = RefineSpec(center_weight=0.5, center_deadzone=0.05, center_deadzone_px=2.0, size_deadzone=0.2,
                  tight_over_projected=(0.9, 0.95))


def _scene() -> tuple[np.ndarray, np.ndarray]:
    """Three 3D boxes (3, 8, 3) m and the tight boxes (3, 4) px they imply under SPEC."""
    corners = box_corners(np.array([[0.0, 0.2, 6.0], [-1.5, 0.0, 9.0], [1.0, 0.5, 4.0]]),
                          np.array([[1.0, 1.2, 2.0], [0.5, 1.8, 0.5], [0.8, 0.8, 0.8]]),
                          np.broadcast_to(np.eye(3), (3, 3, 3)))
    trunc = box_to_2d(corners, K, np.array(SIZE, dtype=np.float64))[1]
    centre, size = (trunc[:, :2] + trunc[:, 2:]) / 2, (trunc[:, 2:] - trunc[:, :2]) * SPEC.tight_over_projected
    return corners, np.concatenate([centre - size / 2, centre + size / 2], axis=1)


def test_a_box_where_the_model_saw_the_object_is_left_exactly_as_it_is() -> None:
    corners, implied = _scene()
    boxes = implied + [1.5, -1.0, 1.5, -1.0]  # inside the 2 px centre dead zone, same size
    refined, moved = refine_boxes(boxes, corners, K, SIZE, SPEC)
    assert not moved.any()
    np.testing.assert_array_equal(refined, boxes)


def test_an_offset_box_moves_by_the_weight_of_its_offset_beyond_the_dead_zone() -> None:
    corners, implied = _scene()
    width = implied[:, 2] - implied[:, 0]
    boxes = implied + np.outer(0.3 * width, [1.0, 0.0, 1.0, 0.0])  # 30% of its width to the right
    refined, moved = refine_boxes(boxes, corners, K, SIZE, SPEC)
    assert moved.all()
    shift = ((refined[:, 0] + refined[:, 2]) - (boxes[:, 0] + boxes[:, 2])) / 2
    dead = np.maximum(0.05 * width, 2.0)
    np.testing.assert_allclose(shift, -0.5 * (0.3 * width - dead))
    np.testing.assert_allclose(refined[:, 2:] - refined[:, :2], boxes[:, 2:] - boxes[:, :2])  # size kept


def test_a_box_far_too_wide_is_clamped_to_the_size_band_and_one_within_it_keeps_its_size() -> None:
    corners, implied = _scene()
    centre, size = (implied[:, :2] + implied[:, 2:]) / 2, implied[:, 2:] - implied[:, :2]
    for factor, expected in ((2.0, np.exp(0.2)), (1.15, 1.15), (0.5, np.exp(-0.2))):
        half = size * [factor, 1.0] / 2
        boxes = np.concatenate([centre - half, centre + half], axis=1)
        refined, moved = refine_boxes(boxes, corners, K, SIZE, SPEC)
        np.testing.assert_allclose((refined[:, 2] - refined[:, 0]) / size[:, 0], expected)
        assert moved.all() == (factor != 1.15)
        np.testing.assert_allclose((refined[:, :2] + refined[:, 2:]) / 2, centre)


def test_the_step_commutes_with_the_metric_scale_and_leaves_boxes_behind_the_camera() -> None:
    corners, implied = _scene()
    boxes = implied + [12.0, 7.0, 30.0, 3.0]
    a = refine_boxes(boxes, corners, K, SIZE, SPEC)
    b = refine_boxes(boxes, corners * 5.0, K, SIZE, SPEC)
    np.testing.assert_allclose(a[0], b[0])
    behind = corners * [1.0, 1.0, -1.0]
    refined, moved = refine_boxes(boxes, behind, K, SIZE, SPEC)
    assert not moved.any()
    np.testing.assert_array_equal(refined, boxes)


def test_the_spec_section_is_optional_and_checked() -> None:
    data = template_dict()
    assert load_spec().sampling.refine is not None
    del data["sampling"]["refine"]
    assert parse_spec(data).sampling.refine is None  # absent: no refinement (every earlier bundle)
    assert load_spec().sampling.refine.passes == 1  # absent: one pass, as every bundle refines by default
    twice = template_dict()
    twice["sampling"]["refine"]["passes"] = 2
    assert parse_spec(twice).sampling.refine.passes == 2
    for field, value in (("center_weight", 1.5), ("size_deadzone", -0.1), ("tight_over_projected", [0.9]),
                         ("passes", 0), ("passes", 6), ("passes", 1.5)):
        bad = template_dict()
        bad["sampling"]["refine"][field] = value
        with pytest.raises(SpecError, match=f"sampling.refine.{field}"):
            parse_spec(bad)


def _image_size(path: str) -> tuple[int, int]:
    import cv2

    h, w = cv2.imread(path).shape[:2]
    return w, h


@pytest.fixture(scope="module")
def example() -> tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The shipped example: image path, its GT tight boxes (N, 4) px, centre depths (N,) m, K and GT corners."""
    from catfree3d.data import load_omni3d

    record = load_omni3d(REPO / "examples" / "scene_gt.json").images[0]
    objects = record.objects
    return (str(record.file_path), np.array([o.bbox2D_tight for o in objects]),
            np.array([o.center_cam[2] for o in objects]), record.K, np.array([o.bbox3D_cam for o in objects]))


def test_the_detector_refines_shifted_boxes_towards_the_object_and_keeps_the_boxes_it_does_not_move(example) -> None:
    from catfree3d import Detector3D
    from catfree3d.metrics import iou_3d

    image, boxes, depths, K_img, gt = example
    plain, refining = Detector3D(refine=False), Detector3D()
    assert refining.refine and not plain.refine
    before, after = [], []
    for offset in ([0.25, 0.0, 0.25, 0.0], [0.0, 0.2, 0.0, 0.2]):  # a quarter width right, a fifth height down
        scale = np.concatenate([boxes[:, 2:] - boxes[:, :2]] * 2, axis=1)
        shifted = boxes + scale * offset
        before += list(iou_3d(np.array([b.bbox3D_cam for b in plain.predict(image, shifted, depths, K_img)]), gt))
        after += list(iou_3d(np.array([b.bbox3D_cam for b in refining.predict(image, shifted, depths, K_img)]), gt))
    # over both shifts of the example's few objects (one shift alone can gain nothing on so few)
    assert np.mean(after) > np.mean(before) + 0.01
    # a box inside both dead zones keeps its prediction exactly: the refinement re-predicts only boxes it moved
    first = plain.predict(image, boxes, depths, K_img)
    implied = box_to_2d(np.array([b.bbox3D_cam for b in first]), K_img, np.array(_image_size(image)))[1]
    ratio = np.asarray(refining.bundle.spec.sampling.refine.tight_over_projected)
    centre, size = (implied[:, :2] + implied[:, 2:]) / 2, (implied[:, 2:] - implied[:, :2]) * ratio
    steady = np.concatenate([centre - size / 2, centre + size / 2], axis=1)
    a = plain.predict(image, steady, depths, K_img)
    b = refining.predict(image, steady, depths, K_img)
    moved = refine_boxes(steady, np.array([x.bbox3D_cam for x in a]), K_img, _image_size(image),
                         refining.bundle.spec.sampling.refine)[1]
    assert (~moved).any()
    for i in np.flatnonzero(~moved):
        np.testing.assert_array_equal(a[i].bbox3D_cam, b[i].bbox3D_cam)
        assert a[i].confidence == b[i].confidence


def test_a_second_pass_refines_from_the_box_and_the_prediction_the_first_pass_left(example, tmp_path: Path) -> None:
    from catfree3d import Detector3D

    image, boxes, depths, K_img, _ = example
    shifted = boxes + np.concatenate([boxes[:, 2:] - boxes[:, :2]] * 2, axis=1) * [0.3, 0.1, 0.3, 0.1]
    plain, once = Detector3D(refine=False), Detector3D()
    twice = Detector3D(bundle=_edited_bundle(tmp_path / "twice",
                                             lambda spec: spec["sampling"]["refine"].update(passes=2)))
    rule = twice.bundle.spec.sampling.refine
    assert once.bundle.spec.sampling.refine.passes == 1 and rule.passes == 2
    first = np.array([b.bbox3D_cam for b in plain.predict(image, shifted, depths, K_img)])
    moved_to, moved = refine_boxes(shifted, first, K_img, _image_size(image), rule)
    assert moved.all()
    # two passes from the shifted boxes = one pass from the boxes the first pass moved them to (same noise rows)
    a = twice.predict(image, shifted, depths, K_img)
    b = once.predict(image, moved_to, depths, K_img)
    np.testing.assert_array_equal([x.bbox3D_cam for x in a], [x.bbox3D_cam for x in b])
    np.testing.assert_array_equal(a.confidence, b.confidence)
    c = once.predict(image, shifted, depths, K_img)
    assert not np.array_equal([x.bbox3D_cam for x in a], [x.bbox3D_cam for x in c])


def test_a_later_pass_looks_only_at_the_boxes_the_pass_before_moved(example, tmp_path: Path, monkeypatch) -> None:
    from catfree3d import Detector3D
    from catfree3d.runtime import sampler

    image, boxes, depths, K_img, _ = example
    shifted = boxes.copy()
    shifted[::2] += np.concatenate([boxes[::2, 2:] - boxes[::2, :2]] * 2, axis=1) * [0.3, 0.1, 0.3, 0.1]
    thrice = Detector3D(bundle=_edited_bundle(tmp_path / "thrice",
                                              lambda spec: spec["sampling"]["refine"].update(passes=3)))
    before = thrice.predict(image, shifted, depths, K_img)
    calls: list[tuple[int, int]] = []

    def counted(*args, **kwargs):
        refined, moved = refine_boxes(*args, **kwargs)
        calls.append((len(moved), int(moved.sum())))
        return refined, moved

    monkeypatch.setattr(sampler, "refine_boxes", counted)
    after = thrice.predict(image, shifted, depths, K_img)
    np.testing.assert_array_equal([x.bbox3D_cam for x in after], [x.bbox3D_cam for x in before])
    assert calls[0] == (len(boxes), calls[0][1]) and 0 < calls[0][1] < len(boxes)
    for (_, moved), (looked_at, _) in pairwise(calls):
        assert looked_at == moved  # each pass after the first sees only the boxes the one before moved


def _edited_bundle(folder: Path, edit) -> Path:
    """A copy of the default bundle in ``folder`` whose spec ``edit`` (a function of the spec dict) changed, with
    its manifest rehashed."""
    from catfree3d.runtime.bundle import Bundle, default_bundle_path, write_manifest

    shutil.copytree(default_bundle_path(), folder)
    spec = json.loads((folder / "spec.json").read_text())
    edit(spec)
    (folder / "spec.json").write_text(json.dumps(spec, indent=2))
    write_manifest(folder, Bundle.load(default_bundle_path()).manifest)
    return folder


def test_exact_and_projected_boxes_are_never_refined(example) -> None:
    from catfree3d import Detector3D

    image, boxes, depths, K_img, _ = example
    shifted = boxes + np.concatenate([boxes[:, 2:] - boxes[:, :2]] * 2, axis=1) * [0.25, 0.0, 0.25, 0.0]
    plain, refining = Detector3D(refine=False), Detector3D()
    for kind in ("exact", "projected"):
        a = plain.predict(image, shifted, depths, K_img, box_kind=kind)
        b = refining.predict(image, shifted, depths, K_img, box_kind=kind)
        np.testing.assert_array_equal([x.bbox3D_cam for x in a], [x.bbox3D_cam for x in b])


def _cli(*args: str | Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", "from catfree3d.cli import main; main()", *map(str, args)],
                          cwd=REPO, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"},
                          timeout=300, check=False)


def test_predict_says_whether_it_refined_and_refuses_refine_for_a_bundle_without_it(tmp_path: Path) -> None:
    example = ["predict", "examples/scene.jpg", "--boxes", "examples/boxes.json", "--K", "examples/K.json"]
    on, off = _cli(*example), _cli(*example, "--no-refine")
    assert on.returncode == 0 and off.returncode == 0, on.stderr + off.stderr
    assert json.loads(on.stdout)["refine"] is True and json.loads(off.stdout)["refine"] is False
    bundle = _edited_bundle(tmp_path / "old", lambda spec: spec["sampling"].pop("refine"))
    old = _cli(*example, "--bundle", bundle)
    assert old.returncode == 0, old.stderr
    assert json.loads(old.stdout)["refine"] is False
    np.testing.assert_array_equal([b["center_cam"] for b in json.loads(old.stdout)["boxes"]],
                                  [b["center_cam"] for b in json.loads(off.stdout)["boxes"]])
    refused = _cli(*example, "--bundle", bundle, "--refine")
    assert refused.returncode == 2 and refused.stderr.strip().count("\n") == 0
    assert "sampling.refine" in refused.stderr
