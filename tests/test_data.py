"""The Omni3D reader: round trip of synthetic sets, validation errors, ignore rules, the real-mini frames, CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from catfree3d.data import IgnoreRules, Object3D, load_omni3d
from catfree3d.errors import InputError
from catfree3d.runtime.geometry import box_to_2d
from catfree3d.synth.writer import generate, make_scene


@pytest.fixture(scope="module")
def synth_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("set")
    generate(out, 5, seed=11, size=128, split="test")
    return out / "test.json"


def _cli(*args: str) -> subprocess.CompletedProcess:
    code = "import sys; from catfree3d.cli import main; sys.argv = ['catfree3d', *sys.argv[1:]]; main()"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def test_round_trip_matches_the_generated_ground_truth(synth_set: Path) -> None:
    ds = load_omni3d(synth_set)
    assert ds.path == synth_set and len(ds.images) == 5
    assert {c.group for c in ds.categories.values()} == {"seen", "novel"}
    for rec in ds.images:
        scene, rendered = make_scene(11, "test", rec.id, 128)
        assert rec.file_path.is_absolute() and rec.file_path.is_file() and rec.depth_path.is_file()
        assert (rec.width, rec.height) == (128, 128)
        np.testing.assert_allclose(rec.K, scene.camera.K, atol=1e-6)
        assert len(rec.objects) == len(rendered.objects)
        for obj, gt in zip(rec.objects, rendered.objects):
            assert isinstance(obj, Object3D) and obj.image_id == rec.id and obj.category == gt.category
            assert obj.group == ("novel" if gt.category in ("mirror", "picture_frame", "door", "toilet", "bathtub",
                                                            "traffic_cone", "globe") else "seen")
            np.testing.assert_allclose(obj.center_cam, gt.center, atol=1e-6)
            np.testing.assert_allclose(obj.dimensions, gt.dims, atol=1e-6)
            np.testing.assert_allclose(obj.R_cam, gt.R, atol=1e-6)
            np.testing.assert_allclose(obj.bbox3D_cam, gt.corners, atol=1e-5)
            np.testing.assert_allclose(obj.bbox2D_tight, gt.bbox2D_tight, atol=1e-4)
            np.testing.assert_allclose(obj.bbox2D_proj, gt.bbox2D_proj, atol=1e-4)
            assert obj.depth == pytest.approx(gt.center[2], abs=1e-6)
            assert obj.visibility == pytest.approx(gt.visibility, abs=1e-4) and obj.symmetric == gt.symmetric


def test_depth_maps_are_uint16_millimetres(synth_set: Path) -> None:
    import cv2

    ds = load_omni3d(synth_set)
    rec = ds.images[0]
    depth = cv2.imread(str(rec.depth_path), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == (128, 128)
    _, rendered = make_scene(11, "test", rec.id, 128)
    np.testing.assert_allclose(depth / 1000.0, rendered.depth, atol=6e-4)


def _broken(src: Path, dst_dir: Path, edit) -> Path:  # noqa: ANN001 - edit(doc) mutates the document
    doc = json.loads(src.read_text())
    edit(doc)
    dst = dst_dir / "broken.json"
    dst.write_text(json.dumps(doc))
    for sub in ("images", "depth"):
        link = dst_dir / sub
        if not link.exists():
            link.symlink_to(src.parent / sub)
    return dst


def _drop(d: dict, key: str) -> None:
    del d[key]


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda doc: _drop(doc["annotations"][0], "R_cam"), ["annotation 0", "'R_cam'", "missing"]),
        (lambda doc: doc["annotations"][1].update(R_cam=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]),
         ["annotation 1", "'R_cam'", "not a rotation"]),
        (lambda doc: doc["annotations"][0].update(R_cam=[[2, 0, 0], [0, 1, 0], [0, 0, 1]]), ["'R_cam'"]),
        (lambda doc: doc["annotations"][2]["bbox3D_cam"][3].__setitem__(0, 9.0),
         ["annotation 2", "'bbox3D_cam'", "inconsistent"]),
        (lambda doc: doc["annotations"][0].update(dimensions=[1, 2]), ["'dimensions'", "shape"]),
        (lambda doc: doc["images"][1].update(K=[[0, 0, 64], [0, 0, 64], [0, 0, 1]]), ["image 1", "'K'", "singular"]),
        (lambda doc: doc["images"][0].update(file_path="images/nope.jpg"), ["image 0", "'file_path'", "not found"]),
        (lambda doc: _drop(doc["images"][2], "width"), ["image 2", "'width'"]),
        (lambda doc: doc["annotations"][0].update(category_id=999), ["annotation 0", "'category_id'"]),
        (lambda doc: doc["annotations"][0].update(image_id=999), ["annotation 0", "'image_id'"]),
        (lambda doc: doc["annotations"][1].update(id=0), ["annotation 0", "duplicate"]),
        (lambda doc: doc["annotations"][0].update(visibility=1.5), ["'visibility'"]),
        (lambda doc: doc["annotations"][0].update(bbox2D_tight=[10, 10, 5, 20]), ["'bbox2D_tight'"]),
        (lambda doc: doc["categories"][0].update(group="unseen"), ["category 0", "'group'"]),
        (lambda doc: _drop(doc, "annotations"), ["'annotations'"]),
    ],
)
def test_validator_names_file_record_and_field(synth_set: Path, tmp_path: Path, edit, words: list[str]) -> None:
    path = _broken(synth_set, tmp_path, edit)
    with pytest.raises(InputError) as info:
        load_omni3d(path)
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg
    for w in words:
        assert w in msg, msg


def test_not_json_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "x.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="x.json"):
        load_omni3d(bad)
    with pytest.raises(InputError, match="no such"):
        load_omni3d(tmp_path / "missing.json")


def test_images_need_not_exist_when_not_checked(synth_set: Path, tmp_path: Path) -> None:
    doc = json.loads(synth_set.read_text())
    (tmp_path / "only.json").write_text(json.dumps(doc))
    ds = load_omni3d(tmp_path / "only.json", check_images=False)
    assert ds.images[0].file_path == (tmp_path / doc["images"][0]["file_path"]).absolute()
    ds = load_omni3d(tmp_path / "only.json", image_root=synth_set.parent)
    assert ds.images[0].file_path.is_file()


def test_invalid_3d_boxes_are_loaded_but_ignored(synth_set: Path, tmp_path: Path) -> None:
    def edit(doc: dict) -> None:
        doc["annotations"][0].update(valid3D=False, R_cam=[[-1] * 3] * 3, bbox3D_cam=[[-1] * 3] * 8)

    ds = load_omni3d(_broken(synth_set, tmp_path, edit))
    obj = ds.objects()[0]
    assert not obj.valid3D and obj.ignore


def _obj(**kw: object) -> Object3D:
    base = dict(id=0, image_id=0, category_id=0, category="chair", group="seen", bbox2D_tight=np.full(4, np.nan),
                bbox2D_proj=np.array([0.0, 0.0, 50.0, 50.0]), bbox2D_trunc=np.array([0.0, 0.0, 50.0, 50.0]),
                center_cam=np.array([0.0, 0.0, 3.0]), dimensions=np.ones(3), R_cam=np.eye(3),
                bbox3D_cam=np.zeros((8, 3)), depth=3.0, visibility=0.9, truncation=0.0, valid3D=True,
                behind_camera=False, symmetric=False)
    base.update(kw)
    return Object3D(**base)


def test_ignore_rules_follow_omni3d_and_are_configurable() -> None:
    train, test = IgnoreRules(), IgnoreRules.test()
    assert not train.ignores(_obj(), 100)
    assert train.ignores(_obj(visibility=0.25), 100) and not train.ignores(_obj(visibility=0.26), 100)
    assert train.ignores(_obj(truncation=0.75), 100) and not train.ignores(_obj(truncation=0.5), 100)
    assert test.ignores(_obj(truncation=0.33), 100) and not test.ignores(_obj(truncation=0.32), 100)
    assert not train.ignores(_obj(visibility=-1.0, truncation=-1.0), 100)  # unknown never ignores
    assert train.ignores(_obj(bbox2D_trunc=np.array([0.0, 0.0, 50.0, 4.0])), 100)  # under 5% of the height
    assert train.ignores(_obj(behind_camera=True), 100) and train.ignores(_obj(valid3D=False), 100)
    assert train.ignores(_obj(dimensions=np.array([1.0, 0.0, 1.0])), 100)
    assert IgnoreRules(categories=frozenset({"table"})).ignores(_obj(), 100)
    assert IgnoreRules(max_depth=2.0).ignores(_obj(), 100)
    assert not IgnoreRules.none().ignores(_obj(visibility=0.01, truncation=0.99), 100)


def test_ignore_rules_are_applied_when_loading(synth_set: Path) -> None:
    loose = load_omni3d(synth_set, rules=IgnoreRules.none())
    strict = load_omni3d(synth_set, rules=IgnoreRules(min_visibility=0.999, max_truncation=2.0, min_height_frac=0.0))
    assert len(loose.objects()) == len(strict.objects())
    assert not any(o.ignore for o in loose.objects())
    assert [o.ignore for o in strict.objects()] == [o.visibility <= 0.999 for o in strict.objects()]


def test_real_mini_loads_and_projected_boxes_overlap_the_datasets_2d_boxes(real_mini: Path) -> None:
    ds = load_omni3d(real_mini)
    objs = ds.objects()
    assert len(ds.images) == 4 and len(objs) == 13
    for rec in ds.images:
        for o in rec.objects:
            _, trunc = box_to_2d(o.bbox3D_cam, rec.K, np.array([rec.width, rec.height]))
            assert _iou(trunc, o.bbox2D_tight) >= 0.85, (rec.id, o.id, o.category)
            assert o.depth == pytest.approx(o.center_cam[2])


def test_cli_check_and_show(synth_set: Path, tmp_path: Path) -> None:
    res = _cli("data", "check", str(synth_set))
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["images"] == 5 and summary["objects"] == len(load_omni3d(synth_set).objects())
    res = _cli("data", "show", str(synth_set), "--out", str(tmp_path / "show"), "--limit", "2")
    assert res.returncode == 0, res.stderr
    assert len(list((tmp_path / "show").glob("*.png"))) == 2
    broken = _broken(synth_set, tmp_path, lambda doc: _drop(doc["annotations"][0], "center_cam"))
    res = _cli("data", "check", str(broken))
    assert res.returncode == 2 and res.stdout == ""
    line = res.stderr.strip()
    assert len(line.splitlines()) == 1 and line.startswith("error:") and "center_cam" in line


def test_merge_keeps_every_image_and_box_and_their_files(synth_set: Path, tmp_path: Path) -> None:
    """``data merge`` of a room set and a street set in other folders: one file whose images, depth maps and 3D
    boxes are those of the inputs (paths rewritten for the output's folder, ids renumbered, categories united by
    name), which ``data check`` passes with the images opened."""
    streets = tmp_path / "streets"
    generate(streets, 3, seed=4, size=96, split="train", scene="outdoor")
    out = tmp_path / "merged" / "all.json"
    res = _cli("data", "merge", str(synth_set), str(streets / "train.json"), "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["images"] == 8
    res = _cli("data", "check", str(out))
    assert res.returncode == 0, res.stderr
    merged = load_omni3d(out, check_images=True)
    parts = [load_omni3d(synth_set), load_omni3d(streets / "train.json")]
    originals = [rec for ds in parts for rec in ds.images]
    assert [rec.id for rec in merged.images] == list(range(8))
    for rec, orig in zip(merged.images, originals):
        assert rec.file_path.resolve() == orig.file_path.resolve()
        assert rec.depth_path.resolve() == orig.depth_path.resolve()
        assert [o.category for o in rec.objects] == [o.category for o in orig.objects]
        assert all(np.array_equal(a.bbox3D_cam, b.bbox3D_cam) for a, b in zip(rec.objects, orig.objects))
    doc = json.loads(out.read_text())
    names = [c["name"] for c in doc["categories"]]
    assert len(names) == len(set(names)) and {"car", "chair"} <= set(names)
    assert len({a["id"] for a in doc["annotations"]}) == len(doc["annotations"])


def test_merge_never_overwrites_an_input_and_rejects_conflicting_groups(synth_set: Path, tmp_path: Path) -> None:
    before = synth_set.read_bytes()
    res = _cli("data", "merge", str(synth_set), str(synth_set), "--out", str(synth_set))
    assert res.returncode == 2 and "one of the inputs" in res.stderr and synth_set.read_bytes() == before

    def regroup(doc: dict) -> None:  # the first category changes sides
        first = doc["categories"][0]
        first["group"] = "novel" if first.get("group") == "seen" else "seen"

    other = _broken(synth_set, tmp_path, regroup)
    out = tmp_path / "m.json"
    res = _cli("data", "merge", str(synth_set), str(other), "--out", str(out))
    assert res.returncode == 2 and "group" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not out.exists()
