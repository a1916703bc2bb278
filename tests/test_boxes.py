"""Boxes3D: stacked arrays, filtering, drawing, JSON, world frame, meshes, and the Omni3D round trip through eval."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from catfree3d.errors import InputError

W, H = 320, 240
K = [[400.0, 0.0, 160.0], [0.0, 400.0, 120.0], [0.0, 0.0, 1.0]]
XYXY = [[40.0, 50.0, 120.0, 170.0], [150.0, 80.0, 300.0, 200.0], [10.0, 10.0, 60.0, 90.0]]


@pytest.fixture(scope="module")
def result(tiny_bundle: Path):
    from catfree3d import Detector3D

    image = np.random.default_rng(1).integers(0, 256, (H, W, 3), dtype=np.uint8)
    labels = [np.int64(3), np.int32(5), np.str_("cup")]  # numpy labels, as detectors give them
    boxes = Detector3D(tiny_bundle).predict(image, XYXY, [3.0, 5.0, 2.0], K, labels=labels,
                                            scores=[0.9, np.float32(0.4), 0.7])
    return image, boxes


def test_arrays_filtering_and_records(result) -> None:
    from catfree3d.boxes import Boxes3D
    from catfree3d.detector import Box3D

    _, boxes = result
    assert isinstance(boxes, Boxes3D) and len(boxes) == 3
    assert boxes.centers.shape == (3, 3) and boxes.dimensions.shape == (3, 3) and boxes.R.shape == (3, 3, 3)
    assert boxes.corners.shape == (3, 8, 3) and boxes.confidence.shape == (3,)
    assert all(isinstance(b, Box3D) for b in boxes)
    np.testing.assert_array_equal(boxes.centers[1], boxes[1].center_cam)
    np.testing.assert_allclose(boxes.scores, [0.9, 0.4, 0.7], rtol=1e-6)
    assert boxes.labels == [3, 5, "cup"]
    mask = boxes.scores > 0.5
    kept = boxes[mask]
    assert isinstance(kept, Boxes3D) and len(kept) == 2 and kept.labels == [3, "cup"]
    np.testing.assert_array_equal(kept.corners, boxes.corners[[0, 2]])
    assert boxes[[2, 0]].labels == ["cup", 3] and len(boxes[1:]) == 2 and len(boxes[np.zeros(3, bool)]) == 0
    with pytest.raises(IndexError):
        boxes[np.ones(2, bool)]
    np.testing.assert_array_equal(boxes.extents_xyz, boxes.dimensions[:, ::-1])


def test_to_json_serialises_numpy_labels_and_scores(result) -> None:
    _, boxes = result
    records = json.loads(boxes.to_json())
    assert [r["label"] for r in records] == [3, 5, "cup"]
    assert [r["score"] for r in records] == pytest.approx([0.9, 0.4, 0.7], rel=1e-6)
    assert records == [b.to_dict() for b in boxes]
    json.dumps(boxes[0].to_dict())  # a single record too


def test_plot_returns_a_new_overlay(result) -> None:
    image, boxes = result
    before = image.copy()
    overlay = boxes.plot(image)
    assert overlay.shape == image.shape and overlay.dtype == np.uint8
    assert np.array_equal(image, before) and not np.array_equal(overlay, image)


def test_to_world_moves_boxes_rigidly(result) -> None:
    _, boxes = result
    c, s = np.cos(0.7), np.sin(0.7)
    T = np.array([[c, -s, 0, 1.0], [s, c, 0, -2.0], [0, 0, 1, 0.5], [0, 0, 0, 1]])
    world = boxes.to_world(T)
    np.testing.assert_allclose(world.centers, boxes.centers @ T[:3, :3].T + T[:3, 3])
    np.testing.assert_allclose(world.corners.mean(axis=1), world.centers, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(world.corners[:, 1] - world.corners[:, 0], axis=1),
                               boxes.dimensions[:, 2], rtol=1e-9)  # l along local x is kept
    assert len(world[world.confidence > -1]) == 3 and "center_world" in json.loads(world.to_json())[0]
    with pytest.raises(InputError, match="rotation"):
        boxes.to_world(np.diag([2.0, 2.0, 2.0, 1.0]))


def test_mesh_is_closed_outward_and_has_the_box_volume(result, tmp_path: Path) -> None:
    _, boxes = result
    vertices, faces = boxes.to_mesh()
    assert vertices.shape == (24, 3) and faces.shape == (36, 3)
    for k in range(3):
        f = faces[12 * k:12 * (k + 1)]
        a, b, c = vertices[f[:, 0]], vertices[f[:, 1]], vertices[f[:, 2]]
        volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0  # > 0 only when all faces point outward
        assert volume == pytest.approx(np.prod(boxes.dimensions[k]), rel=1e-6)
        edges = {(int(u), int(v)) for tri in f for u, v in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0]))}
        assert len(edges) == 36 and all((v, u) in edges for u, v in edges)  # closed, consistently oriented
    path = tmp_path / "boxes.ply"
    boxes.save_ply(path)
    text = path.read_text().splitlines()
    assert "element vertex 24" in text and "element face 36" in text
    assert len(text) == text.index("end_header") + 1 + 24 + 36


def test_to_omni3d_records(result) -> None:
    _, boxes = result
    with pytest.raises(InputError, match="category_ids"):
        boxes.to_omni3d(4)  # "cup" is no category id
    records = boxes.to_omni3d(4, category_ids=[3, 5, 9])
    assert [r["category_id"] for r in records] == [3, 5, 9] and records[0]["image_id"] == 4
    assert records[1]["bbox"] == [150.0, 80.0, 150.0, 120.0]
    assert records[0]["pose"] == boxes[0].to_dict()["R_cam"] and records[0]["score"] == boxes[0].to_dict()["confidence"]
    json.dumps(records)


def test_omni3d_round_trip_through_eval_predictions(tmp_path: Path, tiny_bundle: Path, monkeypatch, capsys) -> None:
    """Boxes3D.to_omni3d, then `eval --predictions`, gives the IoU3D of `eval` running the model directly."""
    sys.path.insert(0, str(Path(__file__).parent))
    from test_eval import _annotation, _rot_y, _write_set

    from catfree3d import Detector3D
    from catfree3d.cli import main
    from catfree3d.evaluation.evaluate import load_eval_data
    from catfree3d.evaluation.context import ImageContext, sampler_seed

    data = _write_set(tmp_path, [
        [_annotation(0, 0, 0, [0.0, 0.2, 5.0], [1.0, 2.0, 3.0], np.eye(3)),
         _annotation(1, 0, 1, [1.2, -0.3, 7.0], [0.5, 0.8, 0.6], _rot_y(30), tight=True)],
        [_annotation(2, 1, 0, [-0.8, 0.4, 4.0], [0.6, 0.9, 0.7], _rot_y(-50))],
    ])

    def run(*args: object) -> dict:
        monkeypatch.setattr(sys, "argv", ["catfree3d", "eval", "--data", str(data), *map(str, args)])
        with pytest.raises(SystemExit) as exc:
            main()
        captured = capsys.readouterr()
        assert exc.value.code in (0, None), captured.err
        return json.loads(captured.out)

    direct = run("--bundle", tiny_bundle, "--seeds", 1, "--out", tmp_path / "direct")
    detector = Detector3D(tiny_bundle)
    sampling = detector.bundle.spec.sampling
    records = []
    for record in load_eval_data(data, None).images:
        ctx = ImageContext.from_record(record)
        boxes = detector.predict(ctx.image_rgb, ctx.boxes, ctx.depths, record.K, samples=sampling.samples,
                                 steps=sampling.steps, seed=sampler_seed(0, record.id),
                                 box_kind=list(ctx.box_kinds()),
                                 labels=[o.category for o in ctx.objects])
        records += boxes.to_omni3d(record.id, category_ids={"chair": 0, "lamp": 1})
    (tmp_path / "results.json").write_text(json.dumps(records[::-1]))  # order must not matter
    scored = run("--predictions", tmp_path / "results.json", "--out", tmp_path / "scored")
    assert scored["n_objects"] == direct["n_objects"] == 3
    for metric in ("iou3d", "nhd"):
        assert scored["average"]["all"][metric] == pytest.approx(direct["average"]["all"][metric], abs=1e-5)
    assert scored["ap3d"]["mean"] == pytest.approx(direct["ap3d"]["mean"], abs=1e-6)
    (tmp_path / "few.json").write_text(json.dumps(records[:1]))
    monkeypatch.setattr(sys, "argv", ["catfree3d", "eval", "--data", str(data), "--predictions",
                                      str(tmp_path / "few.json"), "--out", str(tmp_path / "few")])
    with pytest.raises(SystemExit) as exc:
        main()
    assert exc.value.code == 2 and "no record" in capsys.readouterr().err
