"""The synthetic scene engine (rooms, streets, mixed): ground-truth self-consistency, determinism, category split,
the indoor byte pin, depth maps, CLI."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from catfree3d.runtime.geometry import box_corners, box_to_2d, project_points
from catfree3d.synth.categories import (
    BY_NAME,
    CATEGORIES,
    CATEGORY_NAMES,
    RANDOM_OBJECT,
)
from catfree3d.synth.outdoor_categories import (
    ALL_NAMES,
    OUTDOOR_BY_NAME,
    OUTDOOR_CATEGORIES,
)
from catfree3d.synth.outdoor import cast_shadow
from catfree3d.synth.randobj import flatten, random_object
from catfree3d.synth.render import render_scene
from catfree3d.synth.scene import allowed_categories, sample_scene
from catfree3d.synth.shapes import BOX, Parts
from catfree3d.synth.world import centred_mesh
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


def test_flattened_random_objects_are_panels_a_few_percent_thick() -> None:
    """A flat panel (a sign, a board, a picture) is 2-8% as thick along local x as its largest side, whatever
    the assembly; the assemblies themselves are never that thin."""
    rng = np.random.default_rng(4)
    ratios, plain = [], []
    for _ in range(100):
        parts, _ = random_object(rng)
        dims = centred_mesh(parts)[1]  # [w, h, l]: l on local x
        plain.append(dims[2] / dims[:2].max())
        flatten(parts, rng)
        dims = centred_mesh(parts)[1]
        ratios.append(dims[2] / dims[:2].max())
    assert min(plain) > 0.1
    assert 0.02 - 1e-9 <= min(ratios) and max(ratios) <= 0.08 + 1e-9


def test_flat_share_adds_wall_panels_and_zero_keeps_the_files(small_set: Path, tmp_path: Path) -> None:
    """``--flat-share 0`` (the default) draws nothing more, so it writes the files it wrote before the option;
    a positive share makes some random objects flat panels and records the share in the JSON's info."""
    generate(tmp_path / "zero", 6, seed=3, size=96, split="train", flat_share=0.0)
    for rel in ("train.json", "images/train_000000.jpg", "depth/train_000005.png"):
        assert (small_set / rel).read_bytes() == (tmp_path / "zero" / rel).read_bytes(), rel
    generate(tmp_path / "flat", 12, seed=5, size=96, split="train", scene="mixed", flat_share=1.0)
    doc = json.loads((tmp_path / "flat" / "train.json").read_text())
    assert doc["info"]["flat_share"] == 1.0
    thin = [min(a["dimensions"]) / max(a["dimensions"]) for a in doc["annotations"]
            if a["category_name"] == "random_object"]
    assert thin and max(thin) <= 0.08 + 1e-6
    res = _cli("synth", "--out", str(tmp_path / "bad"), "--images", "1", "--flat-share", "1.5")
    assert res.returncode == 2 and "--flat-share" in res.stderr and not (tmp_path / "bad" / "train.json").exists()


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


# --- byte pin of the indoor scenes -------------------------------------------------------------------------------

#: sha256 of ``catfree3d synth --images 4 --seed 7 --size 128 --split train|test`` (indoor) as recorded before the
#: street scenes were added; JSON hashes with the "generator" version string blanked.
INDOOR_PIN = {
    "train.json": "611b33a97553c98480bfcc553bb3f3609a8035758c2601e0c95c6937de27ce45",
    "test.json": "5008881493bc7ac3ec2cde5cefa5e2d130758a03c5b5ff7a03d8c802e905ff3e",
    "images/test_000000.jpg": "cffb56719b89645834f5454acb0e2d53ad61b6109702a427f657bbc52e499795",
    "images/test_000001.jpg": "36bbba3f632fbf9b7b1e553e352c27639097e8d8775f9aa4fbaad0dec37318a4",
    "images/test_000002.jpg": "25d2f3d8f141a95c18afeacbd94b2e3560b0db927c4bd23f1c5e568206881abe",
    "images/test_000003.jpg": "d43557d56dcaf0e13a425e918db415b60fd94be568cded5640f7051cdc7874b1",
    "images/train_000000.jpg": "aa126f04e7ac7515dc51e15978f9d17b4eff69512a8920079beb6be34a5d98f2",
    "images/train_000001.jpg": "f5ea01f829c5649314db973f8ea861b65c4d8c6b47f38a0e3b19525f9798f7cf",
    "images/train_000002.jpg": "a2621a2177020e9cc2e523e34add33b3c02befbe32fc604e5965d659d81cbc6b",
    "images/train_000003.jpg": "86ab8d6e60a9357e11d75d76e3a0279ff0b1ed12464c7098164057a95b1bd9c9",
    "depth/test_000000.png": "33113f348e0a1cf3d303172b623c813884246ffcada5d99c6cd6a37d08020f7c",
    "depth/test_000001.png": "f3186dd166e547d0d5f0f217b742eb8e9cd1a62362778c5c1b2d57a40072e506",
    "depth/test_000002.png": "9502e1d091ba3095ef49f79f83501146aba1393d4b528d23c19054782da18f96",
    "depth/test_000003.png": "958b45d7a9b74a9f02b5a1caba75a750b3d7e87155132993395dc582d6f97f24",
    "depth/train_000000.png": "7fa2eae6f701db139ff8746f62be3f4853862f97d0c5659706119427bf3a0294",
    "depth/train_000001.png": "bb8810e26cc374ae10153238a8d34673d36a9ea96068c40eccd75f938b6a90a4",
    "depth/train_000002.png": "e21e29a01a9a8d66d35db315e49b1c778f75fd44ab346e69bcdd1bce6ad2798c",
    "depth/train_000003.png": "a230750b32d1ac1ac0a7503490d7a3305de070f3cfc79e4aa49fbc57e2a820f2",
}


def test_indoor_output_is_byte_identical_to_the_pinned_set(tmp_path: Path) -> None:
    from catfree3d import __version__

    for split in ("train", "test"):
        generate(tmp_path, 4, seed=7, size=128, split=split)
    files = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file())
    assert files == sorted(INDOOR_PIN)
    version = f'"generator":"catfree3d {__version__}"'.encode()
    for rel, digest in INDOOR_PIN.items():
        data = (tmp_path / rel).read_bytes()
        if rel.endswith(".json"):
            assert data.count(version) == 1
            data = data.replace(version, b'"generator":""')
        assert hashlib.sha256(data).hexdigest() == digest, rel


# --- street scenes and the mixed set -----------------------------------------------------------------------------

#: Expected [w, h, l] ranges (m) of the street categories (real sizes).
SIZES = {
    "car": ((1.6, 2.0), (1.38, 1.85), (3.5, 5.0)), "van": ((1.9, 2.1), (2.0, 2.2), (4.75, 5.25)),
    "truck": ((2.4, 2.6), (2.85, 3.15), (7.0, 10.0)), "bus": ((2.8, 2.9), (3.2, 3.4), (11.0, 12.0)),
    "pedestrian": ((0.5, 0.7), (1.35, 1.9), (0.25, 1.15)), "cyclist": ((0.58, 0.65), (1.6, 1.85), (1.7, 1.8)),
    "barrier": ((1.5, 3.0), (0.9, 1.05), (0.45, 0.55)), "pole": ((0.2, 0.41), (1.0, 4.0), (0.2, 0.41)),
    "bicycle": ((0.6, 0.6), (0.95, 1.05), (1.6, 1.8)),
}
STREET = 160


@pytest.fixture(scope="module")
def street_scenes() -> list:
    return [make_scene(7, split, i, STREET, scene="outdoor") for split in ("train", "test") for i in range(14)]


def test_street_category_ids_and_groups() -> None:
    assert ALL_NAMES[:len(CATEGORY_NAMES)] == CATEGORY_NAMES  # the indoor ids do not move
    seen = [c.name for c in OUTDOOR_CATEGORIES if c.group == "seen"]
    novel = [c.name for c in OUTDOOR_CATEGORIES if c.group == "novel"] + ["traffic_cone"]
    assert len(seen) >= 8 and len(novel) >= 4
    train = allowed_categories("train", scene="outdoor")
    test = allowed_categories("test", scene="outdoor")
    assert set(train) == set(seen) | {RANDOM_OBJECT}
    assert set(test) == set(seen) | set(novel)
    assert not set(novel) & set(allowed_categories("val", scene="mixed"))


@pytest.mark.parametrize("name", sorted(SIZES))
def test_street_category_sizes_are_real_sizes(name: str) -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        mesh, dims = centred_mesh(OUTDOOR_BY_NAME[name].build(rng))
        v = mesh.tris.reshape(-1, 3)
        np.testing.assert_allclose(v.max(0) - v.min(0), dims[::-1], atol=1e-9)
        for k, (lo, hi) in enumerate(SIZES[name]):
            assert lo - 0.02 <= dims[k] <= hi + 0.02, (name, "whl"[k], dims)  # within 2 cm (lights, glass)


def test_sun_shadow_falls_on_the_ground_away_from_the_sun() -> None:
    parts = Parts()
    parts.add(BOX, [0.0, -1.0, 0.0], [0.2, 2.0, 0.2], np.full(3, 0.5))  # a 2 m post standing on y = 0
    mesh, _ = centred_mesh(parts)
    ground, el = 1.5, np.deg2rad(30)
    sun = np.array([0.0, -np.sin(el), np.cos(el)])  # towards the sun: up and ahead (+z)
    shadow = cast_shadow(mesh, np.eye(3), np.array([0.0, ground - 1.0, 0.0]), ground, sun, np.zeros(3))
    v = shadow.tris.reshape(-1, 3)
    np.testing.assert_allclose(v[:, 1], ground - 0.005)  # on the ground (5 mm above it)
    assert abs(v[:, 0]).max() == pytest.approx(0.1)  # as wide as the post
    # From the foot away from the sun: the 2 m top lands 2 / tan(30 deg) = 3.46 m behind (minus the 5 mm lift).
    assert v[:, 2].min() == pytest.approx(-0.1 - 1.995 / np.tan(el))
    assert v[:, 2].max() == pytest.approx(0.1 + 0.005 / np.tan(el))
    assert np.all(shadow.color == 0.0)


def test_street_gt_is_self_consistent(street_scenes: list) -> None:
    n = 0
    for scene, rendered in street_scenes:
        cam = scene.camera
        wh = np.array([cam.width, cam.height])
        for o in rendered.objects:
            np.testing.assert_allclose(o.corners, box_corners(o.center, o.dims, o.R), atol=1e-12)
            np.testing.assert_allclose(o.R @ o.R.T, np.eye(3), atol=1e-9)
            proj, trunc = box_to_2d(o.corners, cam.K, wh)
            np.testing.assert_allclose(o.bbox2D_proj, proj)
            np.testing.assert_allclose(o.bbox2D_trunc, trunc)
            t = o.bbox2D_tight
            assert t[0] >= trunc[0] - 1 and t[1] >= trunc[1] - 1 and t[2] <= trunc[2] + 1 and t[3] <= trunc[3] + 1
            if o.truncation == 0.0:  # untruncated: the projected box lies inside the image
                assert proj[0] >= -0.5 and proj[1] >= -0.5 and proj[2] <= wh[0] - 0.5 and proj[3] <= wh[1] - 0.5
            assert 1.0 <= o.center[2] <= 80.0
            n += 1
    assert n >= 60


def test_street_cameras_shapes_and_heights() -> None:
    from catfree3d.synth.street import sample_camera, sample_street

    aspects, level_h, high_h, level_pitch, high_pitch, fovs = [], [], [], [], [], []
    for i in range(400):
        rng = np.random.default_rng(i)
        cam, high = sample_camera(rng, 384, sample_street(rng))
        assert cam.width == 384
        aspects.append(cam.width / cam.height)
        fovs.append(np.degrees(2 * np.arctan(cam.width / 2 / cam.K[0, 0])))
        pitch = np.degrees(np.arcsin(cam.R_cw[2, 1]))  # forward's world Y (down): > 0 looks down
        (high_h if high else level_h).append(-cam.position[1])
        (high_pitch if high else level_pitch).append(pitch)
    for ratio in (16 / 9, 4 / 3, 1242 / 375):
        assert any(abs(a - ratio) < 0.03 for a in aspects), ratio
    assert 40 <= min(fovs) and max(fovs) <= 100 and max(fovs) - min(fovs) > 40
    assert 1.2 <= min(level_h) and max(level_h) <= 2.2 + 0.16  # + the kerb for cameras on the pavement
    assert -5.5 <= min(level_pitch) and max(level_pitch) <= 10.5
    assert 0.08 <= len(high_h) / 400 <= 0.25
    assert 4.0 <= min(high_h) and max(high_h) <= 40.2 and max(high_h) > 15
    assert 14 <= min(high_pitch) and max(high_pitch) <= 61


def test_street_distances_novel_split_and_variety(street_scenes: list) -> None:
    train = [o for s, r in street_scenes[:14] for o in r.objects]
    test = [o for s, r in street_scenes[14:] for o in r.objects]
    assert all(OUTDOOR_BY_NAME[o.category].group == "seen" for o in train if o.category != RANDOM_OBJECT)
    assert any(o.category == RANDOM_OBJECT for o in train)
    assert not any(o.category == RANDOM_OBJECT for o in test)
    assert any(OUTDOOR_BY_NAME[o.category].group == "novel" for o in test)
    depths = np.array([o.center[2] for o in train + test])
    assert depths.min() >= 1.0 and depths.max() <= 80.0 and np.percentile(depths, 90) > 25.0
    assert len({o.category for o in train + test}) >= 10
    random_sizes = [o.dims.max() for o in train if o.category == RANDOM_OBJECT]
    assert min(random_sizes) >= 0.3 - 1e-6 and max(random_sizes) <= 6.0 + 1e-6


def test_street_vehicles_follow_the_road(street_scenes: list) -> None:
    """Most vehicles' fronts point along the road (world +-Z), in either direction."""
    along = []
    for scene, _ in street_scenes:
        for o in scene.objects:
            if o.category in ("car", "van", "truck", "bus"):
                front = o.R_wo[:, 0]
                along.append(abs(front[2]) > 0.95)
                np.testing.assert_allclose(o.R_wo[:, 1], [0.0, 1.0, 0.0], atol=1e-9)  # upright
    assert len(along) >= 20 and np.mean(along) >= 0.8


def test_street_depth_map_matches_the_boxes(street_scenes: list) -> None:
    n, sky = 0, 0
    for scene, rendered in street_scenes:
        d = rendered.depth
        assert d.shape == (scene.camera.height, scene.camera.width)
        sky += bool(np.isinf(d).any())
        for o in rendered.objects:
            # solid bodies only: a plank barrier's central half sees through its gaps
            if o.category not in ("car", "van", "truck", "bus") or o.visibility < 0.9 or o.truncation > 0:
                continue
            x0, y0, x1, y1 = o.bbox2D_tight
            cx, cy, hw, hh = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 4, (y1 - y0) / 4  # the box's central half
            r0, r1, c0, c1 = (round(v) for v in (cy - hh, cy + hh, cx - hw, cx + hw))
            patch = d[max(r0, 0):r1 + 1, max(c0, 0):c1 + 1]
            med = float(np.median(patch))
            assert o.corners[:, 2].min() - 0.05 <= med <= o.center[2] + 0.05, (o.category, med, o.center[2])
            n += 1
    assert n >= 10 and sky >= len(street_scenes) // 2


def test_dense_rooms_are_dense_and_occluded() -> None:
    counts, vis = [], []
    for i in range(30):
        rng = np.random.default_rng(np.random.SeedSequence([11, i]))
        scene = sample_scene(rng, 128, "train", allowed_categories("train"), dense=True)
        rendered = render_scene(scene)
        counts.append(len(rendered.objects))
        vis += [o.visibility for o in rendered.objects]
        assert scene.camera.width == 128 and scene.camera.height <= 128
    assert 5 <= np.median(counts) <= 12
    assert np.median(vis) < 0.9


@pytest.fixture(scope="module")
def street_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("street")
    generate(out, 5, seed=2, size=128, split="test", scene="outdoor")
    generate(out, 8, seed=2, size=96, split="train", scene="mixed")
    return out


def test_street_set_files_load_and_depth_scale_round_trips(street_set: Path) -> None:
    import cv2
    from catfree3d.data import load_omni3d

    ds = load_omni3d(street_set / "test.json")
    doc = json.loads((street_set / "test.json").read_text())
    assert [c["name"] for c in doc["categories"]] == list(ALL_NAMES)
    assert all(c["group"] in ("seen", "novel") for c in doc["categories"])
    for rec in ds.images:
        assert rec.width == 128 and rec.height < 128 and rec.depth_scale == pytest.approx(1 / 256)
        depth = cv2.imread(str(rec.depth_path), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16 and depth.shape == (rec.height, rec.width)
        _, rendered = make_scene(2, "test", rec.id, 128, scene="outdoor")
        z = rendered.depth
        ok = np.round(z * 256.0) <= 65535  # representable: below 255.998 m
        np.testing.assert_allclose(depth[ok] * rec.depth_scale, z[ok], atol=0.5 / 256 + 1e-6)
        assert np.all(depth[~ok] == 0)  # sky / beyond range: unknown
        assert (depth[ok] * rec.depth_scale).max() > 100.0 or not ok.all()
    mixed = load_omni3d(street_set / "train.json")
    kinds = {r["scene"] for r in json.loads((street_set / "train.json").read_text())["images"]}
    assert kinds <= {"outdoor", "indoor_dense", "indoor"} and len(mixed.images) == 8
    for r in json.loads((street_set / "train.json").read_text())["images"]:
        assert r["depth_scale"] == (1 / 256 if r["scene"] == "outdoor" else 0.001)


def test_street_sets_are_deterministic_and_pass_data_check(street_set: Path, tmp_path: Path) -> None:
    generate(tmp_path, 5, seed=2, size=128, split="test", scene="outdoor", workers=2)
    for p in (street_set / "test.json", *sorted((street_set / "images").glob("test_*"))):
        rel = p.relative_to(street_set)
        assert (tmp_path / rel).read_bytes() == p.read_bytes(), rel
    for name in ("test.json", "train.json"):
        res = _cli("data", "check", str(street_set / name))
        assert res.returncode == 0, res.stderr


def test_cli_synth_scene_option(tmp_path: Path) -> None:
    res = _cli("synth", "--out", str(tmp_path / "s"), "--images", "2", "--size", "64", "--scene", "outdoor",
               "--split", "val")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["scene"] == "outdoor"
    res = _cli("synth", "--out", str(tmp_path / "s"), "--images", "1", "--scene", "beach")
    assert res.returncode == 2 and "--scene" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    res = _cli("synth", "--out", str(tmp_path / "s"), "--images", "1", "--scene", "outdoor", "--categories", "sofa")
    assert res.returncode == 2 and "sofa" in res.stderr


def test_mixed_picks_streets_dense_and_plain_rooms_per_image() -> None:
    kinds = [make_scene(5, "val", i, 48, scene="mixed")[0].kind for i in range(60)]
    share = kinds.count("outdoor") / len(kinds)
    assert set(kinds) == {"outdoor", "indoor_dense", "indoor"} and 0.35 <= share <= 0.75
    again = [make_scene(5, "val", i, 48, scene="mixed")[0].kind for i in range(0, 60, 7)]
    assert again == kinds[::7]  # each image's family depends on its own seed only


def test_stats_summarise_a_street_set(street_set: Path) -> None:
    from catfree3d.synth.stats import summarise

    doc = json.loads((street_set / "test.json").read_text())
    out = summarise(street_set / "test.json")
    assert out["images"] == 5 and out["objects"] == len(doc["annotations"]) > 0
    assert list(out["families"]) == ["outdoor"] and out["families"]["outdoor"]["images"] == 5
    assert sum(out["shapes"].values()) == 5
    assert sum(c["count"] for c in out["categories"].values()) == out["objects"]
    depths = [a["depth"] for a in doc["annotations"]]
    assert out["all"]["depth_m"][2] == pytest.approx(float(np.median(depths)), abs=0.01)
    # untruncated objects: the projected 3D box is at least as wide as the silhouette, to pixel rounding
    ratios = [(a["bbox2D_proj"][2] - a["bbox2D_proj"][0]) / (a["bbox2D_tight"][2] - a["bbox2D_tight"][0])
              for a in doc["annotations"] if a["truncation"] == 0]
    assert out["all"]["proj_to_tight_width"][2] == pytest.approx(float(np.median(ratios)), abs=0.01)
    assert out["all"]["proj_to_tight_width"][0] > 0.9


def test_stats_rejects_a_missing_file(tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "catfree3d.synth.stats", str(tmp_path / "nope.json")],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and res.stderr.startswith("error:") and len(res.stderr.strip().splitlines()) == 1
