"""Tests of the evaluation suite (catfree3d.evaluation, `catfree3d eval`)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from catfree3d.box_noise import MIN_BOX_PX, BoxNoise, perturb_boxes
from catfree3d.data import load_omni3d
from catfree3d.depth_degrade import MapDegradation, lidar_pixels
from catfree3d.errors import InputError
from catfree3d.evaluation.context import ImageContext
from catfree3d.evaluation.evaluate import EvalConfig, run_eval
from catfree3d.evaluation.methods import (
    BlindCubeMethod,
    GroundTruthMethod,
    UnprojectionMethod,
)
from catfree3d.evaluation.runner import Setting, run_settings
from catfree3d.evaluation.scores import average_precision, score, summarize
from catfree3d.models_spec import DepthMapRule
from catfree3d.runtime.geometry import box_corners, box_to_2d

W, H = 640, 480
K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def _rot_y(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _annotation(aid: int, image_id: int, category_id: int, center, dims, R, tight: bool = False) -> dict:
    center, dims = np.asarray(center, float), np.asarray(dims, float)
    corners = box_corners(center, dims, R)
    proj, trunc = box_to_2d(corners, K, np.array([W, H], float))
    return {
        "id": aid, "image_id": image_id, "category_id": category_id, "valid3D": True,
        "bbox2D_tight": (proj + [2, 2, -2, -2]).tolist() if tight else [-1, -1, -1, -1],
        "bbox2D_proj": proj.tolist(), "bbox2D_trunc": trunc.tolist(), "bbox3D_cam": corners.tolist(),
        "center_cam": center.tolist(), "dimensions": dims.tolist(), "R_cam": np.asarray(R).tolist(),
        "depth": float(center[2]), "visibility": 1.0, "truncation": 0.0, "behind_camera": False,
    }


def _write_set(root: Path, annotations_per_image: list[list[dict]]) -> Path:
    """An Omni3D-format JSON with grey 640x480 images; categories chair (seen) and lamp (novel)."""
    (root / "images").mkdir(parents=True, exist_ok=True)
    images = []
    for i in range(len(annotations_per_image)):
        cv2.imwrite(str(root / "images" / f"{i}.png"), np.full((H, W, 3), 90 + 20 * i, np.uint8))
        images.append({"id": i, "file_path": f"images/{i}.png", "width": W, "height": H, "K": K.tolist()})
    payload = {
        "info": {}, "images": images,
        "categories": [{"id": 0, "name": "chair", "group": "seen"}, {"id": 1, "name": "lamp", "group": "novel"}],
        "annotations": [a for anns in annotations_per_image for a in anns],
    }
    path = root / "test.json"
    path.write_text(json.dumps(payload))
    return path


@pytest.fixture
def tiny_set(tmp_path: Path) -> Path:
    """Three images, five objects of a seen and a novel category, arbitrary rotations, one with a tight box."""
    return _write_set(tmp_path, [
        [_annotation(0, 0, 0, [0.0, 0.2, 5.0], [1.0, 2.0, 3.0], np.eye(3)),
         _annotation(1, 0, 1, [1.2, -0.3, 7.0], [0.5, 0.8, 0.6], _rot_y(30), tight=True)],
        [_annotation(2, 1, 0, [-0.8, 0.4, 4.0], [0.6, 0.9, 0.7], _rot_y(-50))],
        [_annotation(3, 2, 1, [0.3, 0.1, 6.0], [0.4, 1.5, 0.4], _rot_y(80)),
         _annotation(4, 2, 0, [-1.5, 0.5, 9.0], [1.0, 1.0, 2.0], _rot_y(10))],
    ])


@pytest.fixture
def hand_scene(tmp_path: Path) -> Path:
    """One axis-aligned [w, h, l] = [1, 2, 3] m box centred on the optical axis at z = 5 m, prompt = its projection."""
    return _write_set(tmp_path, [[_annotation(0, 0, 0, [0.0, 0.0, 5.0], [1.0, 2.0, 3.0], np.eye(3))]])


def test_gt_method_scores_perfectly(tiny_set: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = run_eval(EvalConfig(data=tiny_set, out=out, method="gt", seeds=3))
    for group in ("all", "seen", "novel"):
        assert result["average"][group]["iou3d"] == pytest.approx(1.0, abs=1e-9)
        assert result["average"][group]["nhd"] == pytest.approx(0.0, abs=1e-9)
        assert result["average"][group]["giou3d"] == pytest.approx(1.0, abs=1e-9)
    assert result["ap3d"]["mean"] == pytest.approx(1.0)
    assert result["n_objects"] == 5 and result["box_sources"] == {"proj_clipped": 4, "tight": 1}
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["results"][0]["per_category"]["lamp"]["group"] == "novel"
    report = (out / "report.md").read_text()
    assert "| seen | 1 |" in report and "bbox2D_tight: 1" in report
    for name in ("per_category.png", "histograms.png", "gallery.png"):
        assert cv2.imread(str(out / name)) is not None


def test_unprojection_matches_hand_computed_values(hand_scene: Path) -> None:
    # The tight 2D box is set by the front face (z = 4.5 m): back-projected at z = 5 m the box grows by 5 / 4.5 in
    # x and y, keeps the GT z-extent 1 m and still contains the GT box, so IoU = (4.5 / 5)^2 = 0.81. Corners move
    # by ((3.3333 - 3) / 2, (2.2222 - 2) / 2, 0) = 0.2003 m; the GT diagonal is sqrt(14): NHD = 0.053535.
    dataset = load_omni3d(hand_scene)
    pred = run_settings(dataset, [Setting("u", UnprojectionMethod(), (0,))])["u"]
    s = score(pred)
    assert s.iou3d[0, 0] == pytest.approx(0.81, abs=1e-9)
    assert s.nhd[0, 0] == pytest.approx(np.hypot(1 / 6, 1 / 9) / np.sqrt(14), abs=1e-9)
    assert s.nhd[0, 0] == pytest.approx(0.053535, abs=1e-6)
    # Camera-aligned orientation, depth kept.
    corners = pred.corners[0, 0]
    assert np.allclose(corners.mean(axis=0), [0.0, 0.0, 5.0])
    assert np.allclose(corners[:, 2].min(), 4.5) and np.allclose(corners[:, 2].max(), 5.5)


def test_unprojection_z_extent_is_the_gt_boxs_extent_along_z(tiny_set: Path) -> None:
    ctx = ImageContext.from_record(load_omni3d(tiny_set).images[2])
    centre = np.zeros(len(ctx.boxes), dtype=bool)
    out = UnprojectionMethod().predict(ctx, ctx.boxes, ctx.depths, centre, centre, seed=0)
    z_pred = np.ptp(out.corners[..., 2], axis=-1)
    z_gt = np.ptp(ctx.gt_corners[..., 2], axis=-1)
    assert np.allclose(z_pred, z_gt)
    # x extent = 2D width * z / fx
    assert np.allclose(np.ptp(out.corners[..., 0], axis=-1), (ctx.boxes[:, 2] - ctx.boxes[:, 0]) * ctx.depths / 500)


def test_blind_cube_is_as_deep_as_wide_and_camera_aligned(tiny_set: Path) -> None:
    ctx = ImageContext.from_record(load_omni3d(tiny_set).images[2])
    no = np.zeros(len(ctx.boxes), dtype=bool)
    out = BlindCubeMethod().predict(ctx, ctx.boxes, ctx.depths, no, no, seed=0)
    width = (ctx.boxes[:, 2] - ctx.boxes[:, 0]) * ctx.depths / 500
    assert np.allclose(np.ptp(out.corners[..., 0], axis=-1), width)
    assert np.allclose(np.ptp(out.corners[..., 2], axis=-1), width)
    assert np.allclose(out.corners.mean(axis=1)[:, 2], ctx.depths)


def test_depth_source_map_prompts_with_the_visible_surface(synth_set: Path) -> None:
    ctx = ImageContext.from_record(load_omni3d(synth_set).images[0])
    boxes, depths, surface = ctx.prompts(BoxNoise(), 0.0, np.random.default_rng(0), "map", depth_map_rule=DepthMapRule())
    assert np.array_equal(boxes, ctx.boxes) and surface.any()
    # the visible surface lies in front of the centre for most objects (not all: the centre of a chair's box may
    # show the wall behind it), and the map's values are what the prompt carries
    assert np.median(ctx.depths[surface] - depths[surface]) > 0
    np.testing.assert_array_equal(depths[~surface], ctx.depths[~surface])
    assert not np.array_equal(depths[surface], ctx.depths[surface])


def test_depth_source_map_masked_reads_each_objects_own_pixels(synth_set: Path, tmp_path: Path) -> None:
    """--depth-source map-masked reads each object's depth over its ideal mask (its pixels inside its GT 3D box):
    every such depth lies within the GT box's reach of the centre, which the box rule's reads do not all do (the
    background seen through an open object); the report says which read prompted."""
    ctx = ImageContext.from_record(load_omni3d(synth_set).images[0])
    rule = DepthMapRule()
    _, box_read, surface = ctx.prompts(BoxNoise(), 0.0, np.random.default_rng(0), "map", depth_map_rule=rule)
    _, masked, masked_surface = ctx.prompts(BoxNoise(), 0.0, np.random.default_rng(0), "map-masked",
                                            depth_map_rule=rule)
    np.testing.assert_array_equal(masked_surface, surface)
    reach = np.linalg.norm([o.dimensions for o in ctx.objects], axis=1) / 2 * 1.05 + 0.05
    assert np.all(np.abs(masked - ctx.depths)[surface] <= reach[surface])
    assert not np.array_equal(masked, box_read)
    run_eval(EvalConfig(data=synth_set, out=tmp_path / "m", method="unprojection", seeds=1, depth_source="map-masked"))
    assert "over each object's ideal mask" in (tmp_path / "m" / "report.md").read_text()


def test_depth_map_degrade_reads_a_smeared_noisy_map_with_the_exact_masks(synth_set: Path, tmp_path: Path) -> None:
    """--depth-map-degrade reads the maps degraded as a real depth source's, the same for every seed; the masked
    read still selects each object's pixels by the exact map (a segmenter's mask does not see the depth's noise),
    so with noise alone it is the median of the same pixels, noised; the report says so; without a map source it
    is a one-line error."""
    ctx = ImageContext.from_record(load_omni3d(synth_set).images[0])
    rule, smear = DepthMapRule(), MapDegradation(1.5, 0.02)
    _, exact, surface = ctx.prompts(BoxNoise(), 0.0, np.random.default_rng(0), "map", depth_map_rule=rule)
    _, degraded, _ = ctx.prompts(BoxNoise(), 0.0, np.random.default_rng(0), "map", depth_map_rule=rule,
                                 map_degradation=smear)
    _, again, _ = ctx.prompts(BoxNoise(), 0.0, np.random.default_rng(5), "map", depth_map_rule=rule,
                              map_degradation=smear)
    assert not np.array_equal(degraded[surface], exact[surface]) and np.array_equal(degraded, again)
    _, masked, _ = ctx.prompts(BoxNoise(), 0.0, np.random.default_rng(0), "map-masked", depth_map_rule=rule)
    _, noisy, _ = ctx.prompts(BoxNoise(), 0.0, np.random.default_rng(0), "map-masked", depth_map_rule=rule,
                              map_degradation=MapDegradation(0.0, 0.02))
    assert np.all(np.abs(np.log(noisy / masked))[surface] < 0.02)  # the same pixels' median, noised
    run_eval(EvalConfig(data=synth_set, out=tmp_path / "d", method="unprojection", seeds=1, depth_source="map",
                        depth_map_degrade=smear))
    assert "degraded as a real depth source's (edges smeared by a 1.5 px Gaussian" in \
        (tmp_path / "d" / "report.md").read_text()
    with pytest.raises(InputError, match="--depth-map-degrade .* needs --depth-source map"):
        EvalConfig(data=synth_set, out=tmp_path / "e", depth_map_degrade=smear)


def test_a_sparse_map_is_read_where_it_has_returns(synth_set: Path, tmp_path: Path) -> None:
    """--depth-map-degrade 0,0,KEEP keeps a KEEP fraction of each map's pixels, as a LiDAR's returns: every read
    is then one of those pixels' depths, as a surface depth (the whole box's where the central region has none),
    and the same draw for every seed; the report names the sparsity. 0,0,lidarBEAMS keeps the pixels that a level
    scanner's beams hit, level with the ground the objects stand on."""
    ctx = ImageContext.from_record(load_omni3d(synth_set).images[0])
    rule, sparse = DepthMapRule(percentile=0.001), MapDegradation(0.0, 0.0, 0.02)
    _, dense, surface = ctx.prompts(BoxNoise(), 0.0, np.random.default_rng(0), "map", depth_map_rule=rule)
    _, thin, thin_surface = ctx.prompts(BoxNoise(), 0.0, np.random.default_rng(0), "map", depth_map_rule=rule,
                                        map_degradation=sparse)
    _, again, _ = ctx.prompts(BoxNoise(), 0.0, np.random.default_rng(3), "map", depth_map_rule=rule,
                              map_degradation=sparse)
    assert np.array_equal(thin, again) and not np.array_equal(thin[surface], dense[surface])
    returns = ctx.cache["depth_map", sparse]
    assert 0.01 < np.isfinite(returns).mean() < 0.03
    values = returns[np.isfinite(returns)]
    assert thin_surface.all() and all(np.isclose(values, z, rtol=1e-3).any() for z in thin)  # its nearest return
    run_eval(EvalConfig(data=synth_set, out=tmp_path / "s", method="unprojection", seeds=1, depth_source="map",
                        depth_map_degrade=sparse))
    assert "2% of the pixels kept (sparse, as a LiDAR's)" in (tmp_path / "s" / "report.md").read_text()
    scan = MapDegradation(0.0, 0.0, beams=64)  # a level scanner's rows, level with the objects' upright axes
    ctx.prompts(BoxNoise(), 0.0, np.random.default_rng(0), "map", depth_map_rule=rule, map_degradation=scan)
    hit = np.isfinite(ctx.cache["depth_map", scan])
    np.testing.assert_array_equal(hit, lidar_pixels((ctx.record.width, ctx.record.height), ctx.record.K, 64,
                                                    ctx.ground_down()) & np.isfinite(ctx.cache["depth_map"]))
    np.testing.assert_allclose(ctx.ground_down(), ctx.objects[0].R_cam[:, 1], atol=1e-6)


def test_mask_erode_reads_each_masks_core_pixels(synth_set: Path, tmp_path: Path) -> None:
    """--mask-erode N reads each ideal mask eroded by N px: on a smeared map its reads move back towards the exact
    map's (the smeared border pixels are left out), on the exact map they stay within the GT box's reach; the report
    says so; it needs --depth-source map-masked and 0..50 px."""
    ctx = ImageContext.from_record(load_omni3d(synth_set).images[0])
    rule, smear = DepthMapRule(), MapDegradation(1.5, 0.0)

    def read(degradation: MapDegradation | None, erode: int) -> np.ndarray:
        return ctx.prompts(BoxNoise(), 0.0, np.random.default_rng(0), "map-masked", depth_map_rule=rule,
                           map_degradation=degradation, mask_erode_px=erode)[1]

    exact, smeared, cores = read(None, 0), read(smear, 0), read(smear, 2)
    off = np.abs(np.log(smeared / exact))
    assert np.abs(np.log(cores / exact)).sum() < off.sum()
    reach = np.linalg.norm([o.dimensions for o in ctx.objects], axis=1) / 2 * 1.05 + 0.05
    assert np.all(np.abs(read(None, 1) - ctx.depths) <= reach)
    run_eval(EvalConfig(data=synth_set, out=tmp_path / "e", method="unprojection", seeds=1,
                        depth_source="map-masked", mask_erode=1))
    assert "each mask eroded by 1 px first" in (tmp_path / "e" / "report.md").read_text()
    for wrong in ({"mask_erode": 1}, {"mask_erode": -1, "depth_source": "map-masked"}):
        with pytest.raises(InputError, match="--mask-erode"):
            EvalConfig(data=synth_set, out=tmp_path / "x", **wrong)


def test_image_condition_shows_the_model_each_image_at_night_or_in_haze(synth_set: Path, tmp_path: Path) -> None:
    """--image-condition night darkens every image the method sees, with one fixed draw per image, so the shipped
    model's boxes change; haze needs each image's depth map (one-line error without); the report names the
    condition; a wrong name and --predictions with it are one-line errors."""
    from dataclasses import replace

    from catfree3d.conditions import parse_condition

    record = load_omni3d(synth_set).images[0]
    clean = ImageContext.from_record(record).image_rgb
    night = ImageContext.from_record(record, parse_condition("night")).image_rgb
    assert night.shape == clean.shape and night.mean() < 0.8 * clean.mean()
    np.testing.assert_array_equal(night, ImageContext.from_record(record, parse_condition("night")).image_rgb)
    hazy = ImageContext.from_record(record, parse_condition("haze")).image_rgb
    assert hazy.std() < clean.std()  # the fog pulls every pixel towards one grey
    with pytest.raises(InputError, match="--image-condition haze needs a depth map"):
        _ = ImageContext.from_record(replace(record, depth_path=None), parse_condition("haze")).image_rgb
    runs = {name: run_eval(EvalConfig(data=synth_set, out=tmp_path / str(name), seeds=1, limit=2,
                                      image_condition=name)) for name in (None, "night")}
    assert runs[None]["average"]["all"]["iou3d"] != runs["night"]["average"]["all"]["iou3d"]
    assert "Images: every image seen at night" in (tmp_path / "night" / "report.md").read_text()
    assert "Images:" not in (tmp_path / "None" / "report.md").read_text()
    with pytest.raises(InputError, match="--image-condition must be one of night, haze"):
        EvalConfig(data=synth_set, out=tmp_path / "x", image_condition="rain")
    with pytest.raises(InputError, match="drop --image-condition"):
        EvalConfig(data=synth_set, out=tmp_path / "x", image_condition="night", predictions=tmp_path / "p.json")


def test_projected_prompt_boxes_are_the_clipped_projections(tiny_set: Path, tmp_path: Path) -> None:
    """--prompt-boxes projected prompts with the projected 3D box clipped to the image, also where a tight box
    exists (object 1), and the report says so; a wrong value is a one-line error."""
    ctx = ImageContext.from_record(load_omni3d(tiny_set).images[0])
    boxes, _, _ = ctx.prompts(BoxNoise(), 0.0, np.random.default_rng(0), "gt", "projected")
    proj = np.array([a["bbox2D_trunc"] for a in json.loads(tiny_set.read_text())["annotations"][:2]])
    np.testing.assert_allclose(boxes, proj, atol=1e-9)
    assert not np.allclose(ctx.boxes[1], proj[1])  # the GT rule takes object 1's tight box
    run_eval(EvalConfig(data=tiny_set, out=tmp_path / "o", method="unprojection", seeds=1, prompt_boxes="projected"))
    assert "projected and clipped to the image" in (tmp_path / "o" / "report.md").read_text()
    with pytest.raises(InputError, match="--prompt-boxes"):
        EvalConfig(data=tiny_set, out=tmp_path / "p", prompt_boxes="tight")


def test_the_model_is_told_which_prompt_boxes_are_projections(tiny_set: Path, tmp_path: Path) -> None:
    """--box-kind auto tells the model that a projection (the GT rule's fallback, or --prompt-boxes projected) is a
    projected box and a tight box is tight (a detector's, not exact); tight / projected / exact force one kind; the
    report names it."""
    ctx = ImageContext.from_record(load_omni3d(tiny_set).images[0])
    assert ctx.box_source == ["proj_clipped", "tight"]
    np.testing.assert_array_equal(ctx.box_kinds("gt", "auto"), ["projected", "tight"])
    np.testing.assert_array_equal(ctx.box_kinds("projected", "auto"), ["projected", "projected"])
    np.testing.assert_array_equal(ctx.box_kinds("projected", "tight"), ["tight", "tight"])
    np.testing.assert_array_equal(ctx.box_kinds("gt", "projected"), ["projected", "projected"])
    np.testing.assert_array_equal(ctx.box_kinds("gt", "exact"), ["exact", "exact"])
    run_eval(EvalConfig(data=tiny_set, out=tmp_path / "o", method="cube", seeds=1, box_kind="projected"))
    assert "Box kind: projected" in (tmp_path / "o" / "report.md").read_text()
    run_eval(EvalConfig(data=tiny_set, out=tmp_path / "e", method="cube", seeds=1, box_kind="exact"))
    assert "Box kind: exact (all told as exact tight boxes)" in (tmp_path / "e" / "report.md").read_text()
    with pytest.raises(InputError, match="--box-kind"):
        EvalConfig(data=tiny_set, out=tmp_path / "p", box_kind="amodal")


def test_box_noise_follows_the_papers_equations() -> None:
    # w' = w + N(0, s^2), x' = x + N(0, t^2 w) in normalised image units (w = 0.25 W, h = 0.5 H here).
    n, s, t = 40000, 0.05, 0.1
    box = np.array([[160.0, 120.0, 320.0, 360.0]])  # centre (240, 240), w = 160 px = 0.25 W, h = 240 px = 0.5 H
    noisy = perturb_boxes(np.repeat(box, n, axis=0), (W, H), BoxNoise(s, t), np.random.default_rng(0))
    dw = (noisy[:, 2] - noisy[:, 0] - 160.0) / W
    dh = (noisy[:, 3] - noisy[:, 1] - 240.0) / H
    dx = ((noisy[:, 0] + noisy[:, 2]) / 2 - 240.0) / W
    dy = ((noisy[:, 1] + noisy[:, 3]) / 2 - 240.0) / H
    for d, std in ((dw, s), (dh, s), (dx, t * np.sqrt(0.25)), (dy, t * np.sqrt(0.5))):
        assert abs(d.mean()) < 4 * std / np.sqrt(n)
        assert d.std() == pytest.approx(std, rel=0.02)
    assert abs(np.corrcoef(dw, dx)[0, 1]) < 0.02  # scale and translation noise are independent


def test_relative_box_noise_scales_with_the_box_as_a_detectors_errors_do() -> None:
    # w' = w exp(N(0, s^2)), x' = x + N(0, t^2) w: a box ten times as large gets ten times the pixel error, the same
    # error relative to its size, and the image's size plays no part (unlike the paper's image-unit noise)
    n, s, t = 40000, 0.1, 0.05
    small, large = np.array([[100.0, 100.0, 120.0, 110.0]]), np.array([[100.0, 100.0, 300.0, 200.0]])
    noise = BoxNoise(s, t, relative=True)
    a = perturb_boxes(np.repeat(small, n, axis=0), (W, H), noise, np.random.default_rng(0))
    b = perturb_boxes(np.repeat(large, n, axis=0), (4 * W, 4 * H), noise, np.random.default_rng(0))
    for box, noisy in ((small, a), (large, b)):
        size, noisy_size = box[0, 2:] - box[0, :2], noisy[:, 2:] - noisy[:, :2]
        shift = ((noisy[:, :2] + noisy[:, 2:]) - (box[0, :2] + box[0, 2:])) / 2 / size
        assert np.log(noisy_size / size).std(axis=0) == pytest.approx([s, s], rel=0.02)
        assert shift.std(axis=0) == pytest.approx([t, t], rel=0.02)
    np.testing.assert_allclose((b - large) / 10.0, a - small, atol=1e-9)
    paper = perturb_boxes(np.repeat(large, 10, axis=0), (W, H), BoxNoise(s, t), np.random.default_rng(0))
    assert not np.allclose(paper, b[:10])
    assert BoxNoise(s, t, relative=True).label().endswith(",relative")


def test_box_noise_is_off_at_zero_and_keeps_boxes_valid() -> None:
    box = np.array([[100.0, 100.0, 104.0, 104.0]])
    rng = np.random.default_rng(1)
    assert np.array_equal(perturb_boxes(box, (W, H), BoxNoise(), rng), box)
    noisy = perturb_boxes(np.repeat(box, 1000, axis=0), (W, H), BoxNoise(0.1, 0.0), rng)
    assert np.all(noisy[:, 2] - noisy[:, 0] >= MIN_BOX_PX - 1e-9)
    with pytest.raises(ValueError):
        BoxNoise(-0.1, 0.0)


def test_noisy_prompts_are_shared_across_methods_and_change_with_the_seed(tiny_set: Path) -> None:
    dataset = load_omni3d(tiny_set)
    noise = BoxNoise(0.05, 0.05)
    settings = [Setting("u", UnprojectionMethod(), (0, 1), noise), Setting("u2", UnprojectionMethod(), (0, 1), noise)]
    preds = run_settings(dataset, settings)
    assert np.array_equal(preds["u"].corners, preds["u2"].corners)
    assert not np.allclose(preds["u"].corners[0], preds["u"].corners[1])
    clean = run_settings(dataset, [Setting("c", UnprojectionMethod(), (0, 1))])["c"]
    assert clean.corners.shape[0] == 1  # a deterministic method on clean prompts runs one seed


def test_summary_averages_over_categories_not_objects(tiny_set: Path) -> None:
    pred = run_settings(load_omni3d(tiny_set), [Setting("gt", GroundTruthMethod(), (0,))])["gt"]
    s = score(pred)
    s.iou3d[:] = np.where(np.array(pred.categories) == "chair", 0.2, 0.8)[None]  # 3 chairs, 2 lamps
    summary = summarize(pred, s, with_ap=False)
    assert summary["average"]["all"]["iou3d"] == pytest.approx(0.5)  # not (3 * 0.2 + 2 * 0.8) / 5
    assert summary["average"]["seen"]["iou3d"] == pytest.approx(0.2)
    assert summary["average"]["novel"]["iou3d"] == pytest.approx(0.8)


def test_randomness_table_reports_spread_over_seeds(tiny_set: Path) -> None:
    pred = run_settings(load_omni3d(tiny_set), [Setting("n", UnprojectionMethod(), (0, 1, 2), BoxNoise(0.1, 0.1))])["n"]
    s = score(pred, with_giou=False)
    summary = summarize(pred, s, with_ap=False)
    r = summary["randomness"]["iou3d"]
    assert r["min"] < r["mean"] < r["max"] and r["std"] > 0
    per_seed = [np.mean([s.iou3d[k, np.array(pred.categories) == c].mean() for c in ("chair", "lamp")]) for k in range(3)]
    assert r["mean"] == pytest.approx(np.mean(per_seed)) and r["std"] == pytest.approx(np.std(per_seed))


def test_average_precision_of_ranked_detections() -> None:
    # Two GT boxes; detections ranked TP, FP, TP: precision at recall 0.5 is 1, at recall 1 it is 2/3.
    ap = average_precision(np.array([0.9, 0.8, 0.7]), np.array([True, False, True]), 2)
    expected = (51 * 1.0 + 50 * (2 / 3)) / 101
    assert ap == pytest.approx(expected)
    assert average_precision(np.array([0.9]), np.array([False]), 1) == 0.0


def test_cli_reports_bad_input_in_one_line(tiny_set: Path, tmp_path: Path) -> None:
    cmd = [sys.executable, "-c", "from catfree3d.cli import main; main()", "eval", "--data", str(tiny_set),
           "--method", "gt", "--box-noise", "0.1", "--out", str(tmp_path / "o")]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 2
    assert res.stderr.strip().startswith("error: --box-noise") and len(res.stderr.strip().splitlines()) == 1
    res = subprocess.run(cmd[:-4] + ["--image-condition", "rain", "--out", str(tmp_path / "o")], capture_output=True,
                         text=True, check=False)
    assert res.returncode == 2 and res.stderr.strip().splitlines() == [
        "error: --image-condition must be one of night, haze, got 'rain'"]


def test_cli_box_noise_relative_draws_detector_like_noise_and_says_so(tiny_set: Path, tmp_path: Path) -> None:
    from catfree3d.cli import app
    from typer.testing import CliRunner

    results = {}
    for name, extra in (("paper", []), ("relative", ["--box-noise-relative"])):
        res = CliRunner().invoke(app, ["eval", "--data", str(tiny_set), "--method", "unprojection", "--seeds", "2",
                                       "--box-noise", "0.1,0.1", *extra, "--out", str(tmp_path / name)])
        assert res.exit_code == 0, res.output
        results[name] = json.loads(res.stdout)["average"]["all"]["iou3d"]
        report = (tmp_path / name / "report.md").read_text()
        assert ("(relative to each box)" in report) == (name == "relative")
    assert results["paper"] != results["relative"]
    res = CliRunner().invoke(app, ["eval", "--suite", "paper", "--data", str(tiny_set), "--box-noise-relative"])
    assert isinstance(res.exception, InputError) and "--box-noise-relative" in str(res.exception)


def test_cli_gt_run_prints_a_json_summary(tiny_set: Path, tmp_path: Path) -> None:
    from catfree3d.cli import app
    from typer.testing import CliRunner

    res = CliRunner().invoke(app, ["eval", "--data", str(tiny_set), "--method", "unprojection", "--seeds", "2",
                                   "--limit", "2", "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["n_images"] == 2 and summary["n_objects"] == 3
    assert 0.0 < summary["average"]["all"]["iou3d"] < 1.0


@pytest.fixture
def synth_set(tmp_path: Path) -> Path:
    """A tiny rendered test split (seen and novel categories) from catfree3d.synth."""
    from catfree3d.synth.writer import generate

    path, _ = generate(tmp_path / "synth", 6, seed=1, size=160, split="test")
    return Path(path)


def test_gt_method_on_a_generated_set_scores_iou_1_nhd_0(synth_set: Path, tmp_path: Path) -> None:
    result = run_eval(EvalConfig(data=synth_set, out=tmp_path / "o", method="gt", seeds=1))
    assert result["n_objects"] > 0
    for c in result["per_category"].values():
        assert c["iou3d"] == pytest.approx(1.0, abs=1e-9) and c["nhd"] == pytest.approx(0.0, abs=1e-9)


def _count_backbone_calls(pipeline) -> list[int]:
    calls = [0]
    encode = pipeline.encode_image

    def counted(image, *args, **kwargs):
        calls[0] += 1
        return encode(image, *args, **kwargs)

    pipeline.encode_image = counted
    return calls


def _model_checks(bundle: Path, data: Path) -> None:
    from catfree3d.evaluation.model_method import ModelMethod, load_pipeline

    pipeline, _ = load_pipeline(bundle, threads=None)
    calls = _count_backbone_calls(pipeline)
    dataset = load_omni3d(data)
    settings = [Setting("a", ModelMethod(pipeline, samples=3, steps=1), (0, 1)),
                Setting("b", ModelMethod(pipeline, samples=3, steps=2), (0,)),
                Setting("c", ModelMethod(pipeline, samples=3, steps=1), (0,), BoxNoise(0.05, 0.05))]
    preds = run_settings(dataset, settings)
    n_images = sum(1 for im in dataset.images if any(not o.ignore for o in im.objects))
    assert calls[0] == n_images  # one backbone pass per image for every setting and seed
    a = preds["a"]
    assert a.corners.shape == (2, len(a.categories), 8, 3) and np.all(np.isfinite(a.corners))
    assert np.all((a.confidence > 0) & (a.confidence <= 1))
    assert not np.allclose(a.corners[0], a.corners[1])  # seeds change the samples
    again = run_settings(dataset, settings[:1])["a"]
    assert np.array_equal(again.corners, a.corners)  # and are reproducible
    s = score(a)
    assert np.all((s.iou3d >= 0) & (s.iou3d <= 1)) and np.all(s.nhd >= 0)
    # another letterbox on the same pipeline gets its own backbone pass, never the cached features of the first
    from catfree3d.evaluation.evaluate import letterbox_override

    small = letterbox_override(pipeline.spec.image, 40_000, None)
    both = run_settings(dataset, [settings[0], Setting("d", ModelMethod(pipeline, samples=3, steps=1,
                                                                         image_spec=small), (0, 1))])
    assert calls[0] == 4 * n_images  # the two runs above: one pass per image each; this one: one per letterbox
    assert not np.allclose(both["d"].corners, both["a"].corners)


def test_model_method_with_the_shipped_bundle(synth_set: Path) -> None:
    from catfree3d.runtime.bundle import default_bundle_path

    if not (default_bundle_path() / "manifest.json").is_file():
        pytest.skip("no bundle shipped in sdk/models/default yet")
    _model_checks(default_bundle_path(), synth_set)


@pytest.mark.slow
def test_model_method_and_paper_suite_with_a_random_weight_bundle(synth_set: Path, tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from catfree3d.evaluation.paper_tables import SuiteConfig, run_paper_suite
    from catfree3d.export.model import CatFree3D, ModelConfig
    from catfree3d.export.onnx_export import export_bundle

    torch.manual_seed(0)
    model = CatFree3D(ModelConfig(d_model=32, stages=1, attn_dim=16, attn_heads=2, roi_channels=8, fourier_bands=2))
    bundle = tmp_path / "bundle"
    export_bundle(model, bundle, {"sha256": "0" * 64, "file": "random.pt"})
    _model_checks(bundle, synth_set)
    out = tmp_path / "suite"
    result = run_paper_suite(SuiteConfig(data=synth_set, out=out, bundle=bundle, seeds=2, ablation_seeds=1))
    assert set(result["claims"]) >= {"the diffusion model beats Unprojection on novel categories",
                                     "translation noise hurts more than scale noise"}
    report = (out / "README.md").read_text()
    for table in ("Table 2", "Table 4a", "Table 4b", "Table 4c", "Table 5", "Table 6", "Tables 7 and 8"):
        assert f"## {table}" in report
    results = json.loads((out / "metrics.json").read_text())["results"]
    assert {"model", "unprojection", "steps=3", "samples=100", "noise=0.10,0.10"} <= set(results)


def test_noisy_depth_is_a_relative_log_normal_error() -> None:
    from catfree3d.box_noise import perturb_depths

    z = np.full(40000, 4.0)
    noisy = perturb_depths(z, 0.1, np.random.default_rng(2))
    assert np.all(noisy > 0)
    assert np.log(noisy / z).std() == pytest.approx(0.1, rel=0.02) and abs(np.log(noisy / z).mean()) < 0.002


def test_suite_refuses_options_it_would_ignore(tiny_set: Path, tmp_path: Path) -> None:
    from catfree3d.cli import app
    from typer.testing import CliRunner

    res = CliRunner().invoke(app, ["eval", "--suite", "paper", "--data", str(tiny_set), "--steps", "3"])
    assert isinstance(res.exception, InputError) and "--steps" in str(res.exception)


def test_metric_study_pairs_show_the_papers_points() -> None:
    from catfree3d.evaluation.metric_study import MIRROR_SHIFT, pairs, sweeps

    p = pairs()
    mirror = p[f"mirror shifted {100 * MIRROR_SHIFT:.0f} cm"]
    assert mirror["IoU"] == 0.0 and mirror["GIoU"] < 0 and 0 < mirror["NHD"] < 0.05  # Figure 4
    assert p["aligned"] == pytest.approx({"IoU": 1.0, "GIoU": 1.0, "NHD": 0.0}, abs=1e-9)
    assert p["pair scaled x10"] == pytest.approx(p["pair"], rel=1e-9)  # scale invariance
    _, shift, m = sweeps(n=9)["translation"]
    apart = shift > 2.0  # the 2 m long boxes no longer overlap: IoU flat at 0, NHD still grows
    assert np.all(m["IoU"][apart] == 0) and np.all(np.diff(m["NHD"]) > 0)
