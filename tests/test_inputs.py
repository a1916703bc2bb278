"""The input layer of the SDK: images, boxes, depths, depth maps, intrinsics and box files (no model needed)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from catfree3d.errors import InputError
from catfree3d.inputs import (
    BoxSource,
    check_boxes,
    check_depths,
    check_K,
    default_intrinsics,
    depths_from_map,
    list_images,
    load_depth_map,
    load_image,
    load_K,
    map_depths,
    parse_intrinsics,
)
from catfree3d.models_spec import DepthMapRule
from catfree3d.runtime.geometry import box_corners, box_to_2d
from catfree3d.runtime.prompts import BAND_CELLS, SPREAD_PERCENTILES, SPREAD_WIDTH

K_OK = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]
#: The depth-map rule of a bundle without the fields: the median of the central 50% x 50%.
MEDIAN = DepthMapRule()


def _write_json(path: Path, data: object) -> Path:
    path.write_text(json.dumps(data))
    return path


# ---------------------------------------------------------------------------------------------------- images


def test_load_image_gives_rgb_in_file_order(tmp_path: Path) -> None:
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[..., 0] = 200  # red
    cv2.imwrite(str(tmp_path / "a.png"), rgb[:, :, ::-1])
    out = load_image(tmp_path / "a.png")
    assert out.shape == (4, 6, 3) and out.dtype == np.uint8
    assert np.array_equal(out, rgb)


def test_missing_image(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"nope\.jpg: no such image file"):
        load_image(tmp_path / "nope.jpg")


def test_unreadable_image_folder(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="is a folder"):
        load_image(tmp_path)


@pytest.mark.parametrize("data", [b"", b"\xff\xd8\xff\xe0 this is not really a jpeg"])
def test_corrupt_image_bytes(tmp_path: Path, data: bytes) -> None:
    (tmp_path / "bad.jpg").write_bytes(data)
    with pytest.raises(InputError, match=r"bad\.jpg: not a decodable image"):
        load_image(tmp_path / "bad.jpg")


@pytest.mark.parametrize(
    "array", [np.zeros((4, 4), np.uint8), np.zeros((4, 4, 3), np.float32), np.zeros((4, 4, 4), np.uint8)]
)
def test_image_array_must_be_rgb_uint8(array: np.ndarray) -> None:
    with pytest.raises(InputError, match=r"\(H, W, 3\) uint8"):
        load_image(array)


def test_list_images_files_folders_and_globs(tmp_path: Path) -> None:
    for name in ("b.jpg", "a.png", "notes.txt", "sub/c.jpg"):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_bytes(b"x")
    assert [p.name for p in list_images([tmp_path])] == ["a.png", "b.jpg"]
    assert [p.name for p in list_images([str(tmp_path / "**" / "*.jpg")])] == ["b.jpg", "c.jpg"]
    assert [p.name for p in list_images([tmp_path / "b.jpg", tmp_path, tmp_path / "b.jpg"])] == ["b.jpg", "a.png"]
    with pytest.raises(InputError, match=r"\*\.bmp: no files match"):
        list_images([str(tmp_path / "*.bmp")])
    with pytest.raises(InputError, match=r"none\.jpg: no such image file"):
        list_images([tmp_path / "none.jpg"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="empty: no image files in this folder"):
        list_images([tmp_path / "empty"])


# ----------------------------------------------------------------------------------------------------- boxes


def test_check_boxes_accepts_valid_and_partly_outside() -> None:
    out = check_boxes([[10, 20, 30, 40], [-50, -50, 5, 5], [-6400, 0, 64 * 101, 48 * 101]], (64, 48))
    assert out.dtype == np.float64 and out.shape == (3, 4)  # up to BOX_REACH image sizes past the image
    assert check_boxes([], (64, 48)).shape == (0, 4)


@pytest.mark.parametrize(
    ("boxes", "message"),
    [
        ([[1, 2, 3]], r"boxes\.json: boxes must be shaped \(N, 4\)"),
        ([1, 2, 3, 4], r"shaped \(N, 4\)"),
        ([[0, 0, 5, 5], [0, 0, 5, 5], [0, 0, 5, 5], [12, 0, 10, 5]],
         r"boxes\.json: box 3: x2 \(10\.0\) <= x1 \(12\.0\)"),
        ([[0, 9, 5, 9]], r"box 0: y2 \(9\.0\) <= y1 \(9\.0\)"),
        ([[0, 0, 5, float("nan")]], r"box 0: coordinates must be finite"),
        ([[0, 0, 5, 5], [70, 0, 80, 10]], r"box 1: .* entirely outside the 64x48 image"),
        ([[-20, -20, -1, -1]], r"box 0: .* entirely outside"),
        ([[-6401, 0, 5, 5]], r"box 0: .* reaches more than 100 image widths or heights past the 64x48 image"),
        ([[0, 0, 5, 48 * 101 + 1]], r"box 0: .* reaches more than 100"),
        ([[-4.9e37, 0.0, 0.0, 1.0]], r"box 0: .* reaches more than 100"),  # overflowed float32 (fuzz)
        ([["a", 0, 1, 1]], r"boxes\.json: expected a number, got \"a\""),
    ],
)
def test_check_boxes_rejects(boxes: object, message: str) -> None:
    with pytest.raises(InputError, match=message):
        check_boxes(boxes, (64, 48), "boxes.json")


def test_check_depths() -> None:
    assert check_depths(2.5, 3).tolist() == [2.5, 2.5, 2.5]
    assert check_depths([1, 2], 2).tolist() == [1.0, 2.0]
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(InputError, match=r"box 1: depth must be finite and in \(0\.001, 10000\)"):
            check_depths([1.0, bad], 2)
    with pytest.raises(InputError, match=r"^--depth: depth must be finite and in \(0\.001, 10000\) metres, got -2\.0$"):
        check_depths(-2.0, 3, "--depth")
    with pytest.raises(InputError, match="one depth per box"):
        check_depths([1.0, 2.0], 3)


# -------------------------------------------------------------------------------------------------- intrinsics


def test_check_K() -> None:
    assert check_K(K_OK).shape == (3, 3)
    with pytest.raises(InputError, match="singular"):
        check_K([[0, 0, 320], [0, 500, 240], [0, 0, 1]])
    with pytest.raises(InputError, match="must be 3x3"):
        check_K([[500, 0, 320], [0, 500, 240]])
    with pytest.raises(InputError, match="last row"):
        check_K([[500, 0, 320], [0, 500, 240], [0, 1, 1]])
    with pytest.raises(InputError, match="non-finite"):
        check_K([[math.nan, 0, 320], [0, 500, 240], [0, 0, 1]])
    with pytest.raises(InputError, match="focal lengths must be > 0"):
        check_K([[-500, 0, 320], [0, 500, 240], [0, 0, 1]])


def test_default_intrinsics_is_60_deg_centred() -> None:
    K = default_intrinsics((512, 384))
    # the image's left and right edges (x = -0.5 and W - 0.5) are 30 deg off the optical axis
    assert math.degrees(math.atan((511.5 - K[0, 2]) / K[0, 0])) == pytest.approx(30.0, abs=1e-9)
    assert K[0, 0] == K[1, 1] and (K[0, 2], K[1, 2]) == (255.5, 191.5)
    assert default_intrinsics((512, 384), 90.0)[0, 0] == pytest.approx(256.0)


def test_parse_intrinsics_and_K_files(tmp_path: Path) -> None:
    assert parse_intrinsics("500, 500,320,240").tolist() == K_OK
    with pytest.raises(InputError, match="--intrinsics: expected fx,fy,cx,cy"):
        parse_intrinsics("500,500,320")
    with pytest.raises(InputError, match="--intrinsics: expected fx,fy,cx,cy"):
        parse_intrinsics("a,b,c,d")
    for i, data in enumerate((K_OK, {"K": K_OK}, {"fx": 500, "fy": 500, "cx": 320, "cy": 240})):
        assert load_K(_write_json(tmp_path / f"K{i}.json", data)).tolist() == K_OK
    (tmp_path / "bad.json").write_text("[[500, 0, 320], [0, 500")
    with pytest.raises(InputError, match=r"bad\.json: malformed JSON"):
        load_K(tmp_path / "bad.json")
    with pytest.raises(InputError, match=r"K\.json: no such JSON file"):
        load_K(tmp_path / "K.json")


# -------------------------------------------------------------------------------------------------- box files


def test_box_file_list_of_boxes(tmp_path: Path) -> None:
    prompts = BoxSource(_write_json(tmp_path / "b.json", [[1, 2, 30, 40], [5, 5, 9, 9]])).for_image("x.jpg")
    assert prompts.boxes.tolist() == [[1, 2, 30, 40], [5, 5, 9, 9]]
    assert np.isnan(prompts.depths).all() and prompts.labels == (None, None) and prompts.K is None


def test_box_file_objects_pass_labels_through(tmp_path: Path) -> None:
    data = [{"bbox": [1, 2, 30, 40], "depth": 3.5, "label": "chair"}, {"bbox": [5, 5, 9, 9], "label": {"id": 7}}]
    prompts = BoxSource(_write_json(tmp_path / "b.json", data)).for_image("x.jpg")
    assert prompts.depths[0] == 3.5 and np.isnan(prompts.depths[1])
    assert prompts.labels == ("chair", {"id": 7})


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ([[1, 2, 3, 4], [1, 2, 3]], r"b\.json: box 1: expected \[x1, y1, x2, y2\]"),
        ([{"box": [1, 2, 3, 4]}], r'b\.json: box 0: object without a "bbox"'),
        ([{"bbox": [1, 2, 3, 4], "depth": -2}], r"b\.json: box 0: depth must be finite and in \(0\.001, 10000\)"),
        ([{"bbox": [1, 2, 3, 4], "depth": "far"}], r"b\.json: box 0: depth must be a number"),
        ("boxes", r"b\.json: expected a list of boxes"),
    ],
)
def test_box_file_rejects(tmp_path: Path, data: object, message: str) -> None:
    path = tmp_path / "b.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=message):
        BoxSource(path).for_image("x.jpg")


def test_box_file_nan_depth_named(tmp_path: Path) -> None:
    (tmp_path / "b.json").write_text('[{"bbox": [1, 2, 3, 4], "depth": NaN}]')
    with pytest.raises(InputError, match=r"box 0: depth must be finite and in \(0\.001, 10000\) metres, got nan"):
        BoxSource(tmp_path / "b.json").for_image("x.jpg")


def test_box_file_malformed_json(tmp_path: Path) -> None:
    (tmp_path / "b.json").write_text("[[1, 2, 3, 4],")
    with pytest.raises(InputError, match=r"b\.json: malformed JSON: .* line 1"):
        BoxSource(tmp_path / "b.json")


def test_box_file_omni3d_real_mini(real_mini: Path) -> None:
    data = json.loads(real_mini.read_text())
    source = BoxSource(real_mini)
    for img in data["images"]:
        prompts = source.for_image(Path(img["file_path"]))
        anns = [a for a in data["annotations"] if a["image_id"] == img["id"]]
        assert prompts.boxes.tolist() == [a["bbox2D_tight"] for a in anns]
        assert prompts.depths.tolist() == [a["depth"] for a in anns]
        assert prompts.labels == tuple(a["category_name"] for a in anns)
        assert prompts.K.tolist() == img["K"]
        prompts.check_image_size((img["width"], img["height"]))
        with pytest.raises(InputError, match=rf"image {img['id']}: width x height .* differs from the image's 10x20"):
            prompts.check_image_size((10, 20))


def test_box_file_omni3d_fallbacks(tmp_path: Path) -> None:
    """The GT rule of catfree3d.gt_prompts: tight, else proj clipped to the image, else computed from the 3D box;
    bbox2D_trunc is never read."""
    corners = box_corners(np.array([0.0, 0.0, 2.0]), np.array([0.4, 0.4, 0.4]), np.eye(3))
    data = {
        "images": [{"id": 3, "file_path": "images/s.jpg", "K": K_OK, "width": 640, "height": 480},
                   {"id": 4, "file_path": "images/t.jpg", "width": 100, "height": 50},
                   {"id": 5, "file_path": "images/v.jpg"}],
        "categories": [{"id": 1, "name": "lamp"}],
        "annotations": [
            {"image_id": 3, "category_id": 1, "bbox2D_tight": [-1, -1, -1, -1], "bbox2D_proj": [1, 2, 3, 4],
             "center_cam": [0, 0, 2.5]},
            {"image_id": 3, "bbox3D_cam": corners.tolist(), "bbox2D_trunc": [5, 6, 7, 8], "depth": 2.0},
            {"image_id": 4, "bbox2D_trunc": [5, 6, 7, 8], "bbox2D_proj": [-20, 10, 130, 40], "depth": 1.0},
            {"image_id": 5, "bbox2D_tight": [5, 6, 7, 8], "depth": 1.0},
        ],
    }
    source = BoxSource(_write_json(tmp_path / "o.json", data))
    s = source.for_image("s.jpg")
    _, computed = box_to_2d(corners, np.array(K_OK, dtype=np.float64), np.array([640.0, 480.0]))
    assert s.boxes[0].tolist() == [1, 2, 3, 4] and s.depths.tolist() == [2.5, 2.0] and s.labels == ("lamp", None)
    np.testing.assert_allclose(s.boxes[1], computed)
    source.for_image("v.jpg").check_image_size((640, 480))  # no size recorded: nothing to check
    t = source.for_image("elsewhere/t.jpg")
    assert t.boxes.tolist() == [[-0.5, 10, 99.5, 40]] and t.K is None
    # the boxes taken from the projection are projected boxes: --box-kind auto tells the model so
    from catfree3d.commands.predict_inputs import resolve_box_kinds

    assert s.projected.tolist() == [True, True] and t.projected.tolist() == [True]
    assert source.for_image("v.jpg").projected.tolist() == [False]
    assert resolve_box_kinds(s, "auto") == ("projected", "projected")
    assert resolve_box_kinds(source.for_image("v.jpg"), "auto") == ("tight",)
    assert resolve_box_kinds(s, "tight") == ("tight", "tight")
    with pytest.raises(InputError, match=r"o\.json: no entry for image 'u\.jpg'"):
        source.for_image("u.jpg")
    data["annotations"].append({"image_id": 4, "id": 99, "bbox3D_cam": corners.tolist(), "depth": 1.0})
    with pytest.raises(InputError, match=r"o\.json: annotation 99: no 2D box: give bbox2D_tight"):
        BoxSource(_write_json(tmp_path / "o.json", data))
    del data["images"][0]["width"]
    data["annotations"] = data["annotations"][:1]
    with pytest.raises(InputError, match=r"o\.json: annotation 0: no 2D box: .* bbox2D_proj with the image's width"):
        BoxSource(_write_json(tmp_path / "o.json", data))


def test_box_mapping_and_folder(tmp_path: Path) -> None:
    mapping = {"a.jpg": [[1, 1, 5, 5]], "b": [{"bbox": [2, 2, 6, 6], "depth": 2.0}]}
    source = BoxSource(_write_json(tmp_path / "m.json", mapping))
    assert source.for_image("imgs/a.jpg").boxes.tolist() == [[1, 1, 5, 5]]
    assert source.for_image("imgs/b.png").depths.tolist() == [2.0]
    with pytest.raises(InputError, match=r"m\.json: no entry for image 'c\.jpg'"):
        source.for_image("c.jpg")
    folder = tmp_path / "boxes"
    folder.mkdir()
    _write_json(folder / "a.json", [[1, 1, 5, 5]])
    assert BoxSource(folder).for_image("x/a.jpg").boxes.tolist() == [[1, 1, 5, 5]]
    with pytest.raises(InputError, match=r"b\.json: no such JSON file"):
        BoxSource(folder).for_image("x/b.jpg")


# -------------------------------------------------------------------------------------------------- depth maps


def test_depth_map_png_mm_and_npy_m(tmp_path: Path) -> None:
    mm = np.full((6, 8), 2500, np.uint16)
    mm[0, 0] = 0
    cv2.imwrite(str(tmp_path / "d.png"), mm)
    depth = load_depth_map(tmp_path / "d.png", (8, 6))
    assert depth[1, 1] == 2.5 and np.isnan(depth[0, 0])
    m = np.full((6, 8), 1.25)
    m[1, 1], m[2, 2] = -1.0, np.inf
    np.save(tmp_path / "d.npy", m)
    depth = load_depth_map(tmp_path / "d.npy", (8, 6))
    assert depth[0, 0] == 1.25 and np.isnan(depth[1, 1]) and np.isnan(depth[2, 2])


def test_depth_map_rejects(tmp_path: Path) -> None:
    np.save(tmp_path / "d.npy", np.ones((6, 8)))
    with pytest.raises(InputError, match=r"d\.npy: depth map is 8x6, the image is 10x6"):
        load_depth_map(tmp_path / "d.npy", (10, 6))
    cv2.imwrite(str(tmp_path / "d8.png"), np.ones((6, 8), np.uint8))
    with pytest.raises(InputError, match="16-bit"):
        load_depth_map(tmp_path / "d8.png", (8, 6))
    (tmp_path / "d.tif").write_bytes(b"x")
    with pytest.raises(InputError, match=r"\.png \(16-bit, mm\) or \.npy"):
        load_depth_map(tmp_path / "d.tif", (8, 6))
    with pytest.raises(InputError, match="no such depth map"):
        load_depth_map(tmp_path / "none.png", (8, 6))


def test_box_depth_is_a_percentile_of_central_region() -> None:
    depth = np.full((100, 100), 9.0)  # background
    depth[30:70, 30:70] = 3.0  # the object: a quarter of the box, all of its central region
    depth[45:55, 45:55] = np.nan  # a hole in the middle is skipped
    depth[40, 40] = 100.0  # one outlier does not move a median
    box = np.array([[10.0, 10.0, 89.0, 89.0]])
    assert np.nanmedian(depth[10:90, 10:90]) == 9.0  # the whole box would give the background
    assert depths_from_map(depth, box, rule=MEDIAN).tolist() == [3.0]
    # the region is clipped to the image first: a box half outside still samples its visible centre
    assert depths_from_map(depth, np.array([[20.0, -60.0, 80.0, 79.0]]), rule=MEDIAN).tolist() == [3.0]


def test_box_depth_percentile_reads_the_near_quarter_of_an_open_object() -> None:
    """A thin object before a far wall fills a third of its box's central region: the median reads the wall, the
    25th percentile (the rule of bundles with ``prompt.depth_map_percentile`` 25) the object."""
    depth = np.full((100, 100), 8.0)  # the wall behind
    depth[:, 40:54] = 2.0  # a post: 14 of the central region's 40 columns
    box = np.array([[10.0, 10.0, 89.0, 89.0]])
    assert depths_from_map(depth, box, rule=MEDIAN).tolist() == [8.0]
    assert depths_from_map(depth, box, rule=DepthMapRule(percentile=25)).tolist() == [2.0]
    z, spread = map_depths(depth, box, rule=DepthMapRule(percentile=25))
    assert z.tolist() == [2.0] and spread.shape == (1, SPREAD_WIDTH)
    # the near-depth cells: the post in every row's centre third, only the wall in the side thirds
    near = dict(zip(BAND_CELLS, spread[0, len(SPREAD_PERCENTILES):]))
    assert [near[f"{row}_c"] for row in ("top", "mid", "bot")] == [0.0, 0.0, 0.0]
    np.testing.assert_allclose([near[f"{row}_s"] for row in ("top", "mid", "bot")], np.log(8.0 / 2.0))


def test_box_depth_over_the_whole_box_reads_an_object_off_its_centre() -> None:
    """A bicycle's frame, a bench's legs: the object's pixels lie in the box's margins and its centre shows the wall
    behind. The central region reads the wall at any percentile; the whole box (``prompt.depth_map_region`` 1)
    reads the object."""
    depth = np.full((100, 100), 8.0)
    depth[10:90, 10:30] = depth[10:90, 70:90] = 2.0  # two posts, in the margins of the box: half its columns
    box = np.array([[10.0, 10.0, 89.0, 89.0]])
    assert depths_from_map(depth, box, rule=DepthMapRule(percentile=10)).tolist() == [8.0]
    assert depths_from_map(depth, box, rule=DepthMapRule(percentile=25, region=1.0)).tolist() == [2.0]
    z, spread = map_depths(depth, box, rule=DepthMapRule(percentile=25, region=1.0))
    assert z.tolist() == [2.0] and spread[0, 1] == 0.0  # the rule's own percentile of the whole box: dq25 = 0


def test_box_depth_without_valid_pixels_names_the_box() -> None:
    depth = np.full((50, 50), np.nan)
    depth[:, :10] = 2.0
    boxes = np.array([[0.0, 0.0, 10.0, 10.0], [20.0, 20.0, 40.0, 40.0]])
    for rule in (MEDIAN, DepthMapRule(region=1.0)):
        with pytest.raises(InputError, match=r"d\.png: box 7: no valid depth \(finite, > 0\) in its box x 20\.\.40"):
            depths_from_map(depth, boxes, "d.png", indices=[4, 7], rule=rule)


def test_box_depth_reads_the_whole_box_where_its_central_region_holds_none() -> None:
    """A LiDAR's returns projected into the image leave most pixels without depth: a small box's central region
    may hold none while its margins hold a few. The read then takes the rule's percentile of the whole box's
    instead of failing, and only a box without any valid depth is an error."""
    depth = np.full((60, 60), np.nan)
    depth[10, 10:30:4] = [5.0, 6.0, 7.0, 8.0, 9.0]  # one scan line through the box's top margin
    depth[40, 40] = 1.0  # outside the box
    box = np.array([[8.0, 8.0, 31.0, 31.0]])
    for rule in (MEDIAN, DepthMapRule(percentile=25)):
        assert depths_from_map(depth, box, rule=rule).tolist() == [np.percentile([5, 6, 7, 8, 9], rule.percentile)]
    depth[20, 20] = 4.0  # one return in the central region: the region's read, as for a dense map
    assert depths_from_map(depth, box, rule=MEDIAN).tolist() == [4.0]


def test_tiny_box_samples_its_nearest_pixel() -> None:
    depth = np.arange(100, dtype=np.float64).reshape(10, 10) + 1.0
    for region in (0.5, 1.0):
        rule = DepthMapRule(percentile=25, region=region)
        assert depths_from_map(depth, np.array([[4.8, 2.9, 5.1, 3.2]]), rule=rule).tolist() == [depth[3, 5]]
