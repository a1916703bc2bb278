"""The synthetic scene engine: ground-truth self-consistency, determinism, category split, CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from catfree3d.runtime.geometry import box_corners, box_to_2d, project_points
from catfree3d.synth.categories import BY_NAME, CATEGORIES, CATEGORY_NAMES, RANDOM_OBJECT
from catfree3d.synth.randobj import random_object
from catfree3d.synth.scene import allowed_categories, centred_mesh
from catfree3d.synth.writer import generate, make_scene

SIZE = 160


@pytest.fixture(scope="module")
def scenes() -> list:
    """A few rendered scenes of each split (in memory)."""
    return [make_scene(7, split, i, SIZE) for split in ("train", "test") for i in range(12)]


@pytest.fixture(scope="module")
def small_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth")
    generate(out, 6, seed=3, size=96, split="train")
    return out


def _cli(*args: str) -> subprocess.CompletedProcess:
    code = "import sys; from catfree3d.cli import main; sys.argv = ['catfree3d', *sys.argv[1:]]; main()"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)


def test_category_split_has_enough_named_and_novel_categories() -> None:
    named = [c.name for c in CATEGORIES]
    novel = [c.name for c in CATEGORIES if c.group == "novel"]
    assert len(set(named)) == len(named) >= 24
    assert len(novel) >= 6 and {"mirror", "picture_frame", "door"} <= set(novel)
    assert RANDOM_OBJECT in allowed_categories("train")
    assert not set(novel) & set(allowed_categories("train")) and not set(novel) & set(allowed_categories("val"))
    assert set(novel) <= set(allowed_categories("test")) and RANDOM_OBJECT not in allowed_categories("test")


@pytest.mark.parametrize("name", [c.name for c in CATEGORIES])
def test_each_category_box_is_the_tight_box_of_its_mesh(name: str) -> None:
    rng = np.random.default_rng(0)
    for _ in range(3):
        mesh, dims = centred_mesh(BY_NAME[name].build(rng))
        v = mesh.tris.reshape(-1, 3)
        np.testing.assert_allclose(v.min(0), -v.max(0), atol=1e-9)  # centred on its tight box
        np.testing.assert_allclose(v.max(0) - v.min(0), dims[::-1], atol=1e-9)  # (l, h, w) on local (x, y, z)
        assert 0.03 <= dims.max() <= 3.0


@pytest.mark.parametrize("split", ["train", "test"])
def test_every_category_of_a_split_gets_placed_and_kept(split: str) -> None:
    """Placement works for every kind (floor, on top, on walls, against walls): each category shows up."""
    drawn = set(allowed_categories(split))
    seen = set()
    for i in range(80):
        seen |= {o.category for o in make_scene(21, split, i, 192)[1].objects}
    assert seen == drawn, sorted(drawn - seen)


def test_random_objects_vary_and_span_sizes() -> None:
    rng = np.random.default_rng(1)
    diag, n_parts, sym = [], [], []
    for _ in range(200):
        parts, symmetric = random_object(rng)
        diag.append(np.linalg.norm(centred_mesh(parts)[1]))
        n_parts.append(len(parts))
        sym.append(symmetric)
    assert min(diag) < 0.3 and max(diag) > 2.0
    assert min(n_parts) == 2 and max(n_parts) >= 8
    assert 0.1 < np.mean(sym) < 0.6


def test_gt_corners_match_centre_dims_rotation_and_projection(scenes: list) -> None:
    n = 0
    for scene, rendered in scenes:
        K, wh = scene.camera.K, np.array([SIZE, SIZE])
        for o in rendered.objects:
            np.testing.assert_allclose(o.corners, box_corners(o.center, o.dims, o.R), atol=1e-12)
            np.testing.assert_allclose(o.R @ o.R.T, np.eye(3), atol=1e-9)
            assert np.linalg.det(o.R) == pytest.approx(1.0)
            proj, trunc = box_to_2d(o.corners, K, wh)
            np.testing.assert_allclose(o.bbox2D_proj, proj)
            np.testing.assert_allclose(o.bbox2D_trunc, trunc)
            assert 0.0 < o.visibility <= 1.0 and 0.0 <= o.truncation <= 1.0
            t = o.bbox2D_tight  # the visible part lies inside the projected box, and inside the image
            assert t[0] >= trunc[0] - 1 and t[1] >= trunc[1] - 1 and t[2] <= trunc[2] + 1 and t[3] <= trunc[3] + 1
            n += 1
    assert n >= 40


def test_unoccluded_untruncated_tight_box_is_the_projected_mesh(scenes: list) -> None:
    """Within 2 px, except where a part thinner than a pixel falls between pixel centres (rare: < 3%)."""
    errors = []
    for scene, rendered in scenes:
        for o in rendered.objects:
            v = o.mesh_cam.reshape(-1, 3)
            if o.visibility < 1.0 or v[:, 2].min() < 0.1:
                continue
            uv = project_points(v, scene.camera.K)
            box = np.concatenate([uv.min(0), uv.max(0)])
            if box[0] < 0 or box[1] < 0 or box[2] > SIZE - 1 or box[3] > SIZE - 1:
                continue
            errors.append(np.abs(o.bbox2D_tight - box).max())
    assert len(errors) >= 10
    assert np.mean(np.array(errors) <= 2.0) >= 0.97 and max(errors) < 8.0, sorted(errors)[-3:]


def test_up_axis_is_gravity_for_upright_objects(scenes: list) -> None:
    """Camera +y is down: an upright object's local y (R's second column) points down in the world."""
    for scene, _ in scenes:
        for o in scene.objects:
            if o.category in ("table", "bed", "cabinet"):
                np.testing.assert_allclose(o.R_wo[:, 1], [0.0, 1.0, 0.0], atol=1e-9)


def test_depth_map_matches_box_depths(scenes: list) -> None:
    for scene, rendered in scenes[:6]:
        d = rendered.depth
        assert d.shape == (SIZE, SIZE) and np.isfinite(d).all()  # the room closes the view
        for o in rendered.objects:
            x0, y0, x1, y1 = np.round(o.bbox2D_tight).astype(int)
            patch = d[max(y0, 0):y1, max(x0, 0):x1]
            zmin, zmax = o.corners[:, 2].min(), o.corners[:, 2].max()
            assert patch.min() <= zmax + 1e-3 and np.any((patch >= zmin - 1e-3) & (patch <= zmax + 1e-3))


def test_density_and_variety(scenes: list) -> None:
    counts = [len(r.objects) for _, r in scenes]
    assert 2.5 <= np.mean(counts) <= 6.0
    fovs = [np.degrees(2 * np.arctan(SIZE / 2 / s.camera.K[0, 0])) for s, _ in scenes]
    assert 45 <= min(fovs) and max(fovs) <= 90 and max(fovs) - min(fovs) > 15
    test_cats = {o.category for s, r in scenes[12:] for o in r.objects}
    assert any(BY_NAME[c].group == "novel" for c in test_cats)
    train_cats = {o.category for s, r in scenes[:12] for o in r.objects}
    assert all(c == RANDOM_OBJECT or BY_NAME[c].group == "seen" for c in train_cats)


def test_same_seed_gives_identical_files_and_workers_do_not_matter(small_set: Path, tmp_path: Path) -> None:
    generate(tmp_path / "b", 6, seed=3, size=96, split="train", workers=2)
    a_files = sorted(p.relative_to(small_set) for p in small_set.rglob("*") if p.is_file())
    b_files = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    assert a_files == b_files and len(a_files) == 13
    for rel in a_files:
        assert (small_set / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    generate(tmp_path / "c", 6, seed=4, size=96, split="train")
    assert (tmp_path / "c" / "train.json").read_bytes() != (small_set / "train.json").read_bytes()


def test_json_schema(small_set: Path) -> None:
    doc = json.loads((small_set / "train.json").read_text())
    cats = {c["id"]: c for c in doc["categories"]}
    assert [c["name"] for c in doc["categories"]] == list(CATEGORY_NAMES)
    assert all(c["group"] in ("seen", "novel") for c in cats.values())
    for img in doc["images"]:
        assert (small_set / img["file_path"]).is_file() and (small_set / img["depth_path"]).is_file()
    for a in doc["annotations"]:
        assert cats[a["category_id"]]["name"] == a["category_name"]
        for key in ("bbox2D_tight", "bbox2D_proj", "bbox2D_trunc", "bbox3D_cam", "center_cam", "dimensions",
                    "R_cam", "visibility", "truncation", "symmetric", "valid3D", "behind_camera", "depth"):
            assert key in a, key


def test_cli_synth_then_check(tmp_path: Path) -> None:
    res = _cli("synth", "--out", str(tmp_path / "s"), "--images", "3", "--seed", "1", "--size", "64",
               "--split", "test")
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["images"] == 3 and Path(summary["json"]).name == "test.json"
    res = _cli("data", "check", str(tmp_path / "s" / "test.json"))
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["images"] == 3


@pytest.mark.parametrize("args, word", [(["--split", "bogus"], "--split"), (["--categories", "unicorn"], "unicorn"),
                                        (["--split", "train", "--categories", "mirror"], "train")])
def test_cli_synth_rejects_bad_options(tmp_path: Path, args: list[str], word: str) -> None:
    res = _cli("synth", "--out", str(tmp_path / "s"), "--images", "1", *args)
    assert res.returncode == 2
    assert res.stderr.strip().startswith("error:") and word in res.stderr and len(res.stderr.strip().splitlines()) == 1
