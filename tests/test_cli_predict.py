"""`catfree3d predict`: outputs, batch mode, determinism, and one-line exit-2 errors that leave no output file."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import catfree3d.detector
from catfree3d.atomic import write_text_atomic
from catfree3d.errors import InputError
from catfree3d.inputs import default_intrinsics, depth_region
from catfree3d.models_spec import DepthMapRule
from catfree3d.runtime.prompts import BAND_CELLS


REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples"
W, H = 320, 240
K = [[400.0, 0.0, 160.0], [0.0, 400.0, 120.0], [0.0, 0.0, 1.0]]
OBJECTS = [
    {"bbox": [40, 50, 120, 170], "depth": 3.0, "label": "chair"},
    {"bbox": [150, 80, 300, 200], "depth": 5.5, "label": "table"},
    {"bbox": [10, 10, 30, 40], "label": "cup"},
]


@pytest.fixture
def scene(tmp_path: Path) -> Path:
    """A folder with im.png (random pixels), boxes.json (objects, one without depth) and K.json."""
    rng = np.random.default_rng(5)
    cv2.imwrite(str(tmp_path / "im.png"), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    (tmp_path / "boxes.json").write_text(json.dumps(OBJECTS))
    (tmp_path / "K.json").write_text(json.dumps(K))
    return tmp_path


# ------------------------------------------------------------------------------------------------- outputs


def test_predict_one_image(scene: Path, tiny_bundle: Path, cli) -> None:
    out, viz = scene / "out.json", scene / "viz.png"
    code, stdout, stderr = cli(
        "predict", scene / "im.png", "--boxes", scene / "boxes.json", "--depth", 2.0,
        "--K", scene / "K.json", "--bundle", tiny_bundle, "--out", out, "--viz", viz,
    )
    assert (code, stdout, stderr) == (0, "", "")
    doc = json.loads(out.read_text())
    assert doc["image_size"] == [W, H] and doc["K"] == K and doc["K_source"] == "--K" and doc["K_assumed"] is False
    assert (doc["samples"], doc["steps"], doc["seed"]) == (10, 1, 0)
    assert doc["checkpoint_sha256"] == json.loads((tiny_bundle / "manifest.json").read_text())["checkpoint"]["sha256"]
    assert [b["label"] for b in doc["boxes"]] == ["chair", "table", "cup"]
    assert [b["bbox2D"] for b in doc["boxes"]] == [o["bbox"] for o in OBJECTS]
    assert [b["depth"] for b in doc["boxes"]] == [3.0, 5.5, 2.0]  # per-box depth overrides --depth
    assert [b["center_cam"][2] for b in doc["boxes"]] == pytest.approx([3.0, 5.5, 2.0])
    picture = cv2.imread(str(viz))
    assert picture.shape == (H, W, 3)
    assert not np.array_equal(picture, cv2.imread(str(scene / "im.png")))  # something was drawn


def test_viz_labels_carry_the_confidence(
    scene: Path, tiny_bundle: Path, cli, monkeypatch: pytest.MonkeyPatch
) -> None:
    import catfree3d.viz

    drawn = {}

    def spy(image_rgb: np.ndarray, corners: np.ndarray, K: np.ndarray, labels: list[str]) -> np.ndarray:
        drawn.update(corners=corners, K=K, labels=labels)
        return image_rgb

    monkeypatch.setattr(catfree3d.viz, "draw_boxes", spy)
    code, stdout, _ = cli("predict", scene / "im.png", "--boxes", scene / "boxes.json", "--depth", 2.0,
                          "--K", scene / "K.json", "--bundle", tiny_bundle, "--viz", scene / "v.png")
    boxes = json.loads(stdout)["boxes"]
    assert code == 0 and drawn["labels"] == [f"{b['label']} {b['confidence']:.2g}" for b in boxes]
    np.testing.assert_allclose(drawn["corners"], [b["bbox3D_cam"] for b in boxes], atol=1e-6)
    assert drawn["K"].tolist() == K


def test_stdout_and_assumed_intrinsics(scene: Path, tiny_bundle: Path, cli) -> None:
    code, stdout, stderr = cli(
        "predict", scene / "im.png", "--boxes", scene / "boxes.json", "--depth", 2.0,
        "--bundle", tiny_bundle,
    )
    assert code == 0 and "assumed" in stderr
    doc = json.loads(stdout)
    assert doc["K_assumed"] is True and doc["K_source"] == "assumed"
    assert doc["K"] == catfree3d.detector.json_ready(default_intrinsics((W, H)))


@pytest.mark.parametrize(
    ("option", "K_source", "fx"),
    [(("--intrinsics", "500,500,160,120"), "--intrinsics", 500.0), (("--fov", "90"), "--fov", 160.0)],
)
def test_other_intrinsics(scene: Path, tiny_bundle: Path, cli, option, K_source, fx) -> None:
    code, stdout, _ = cli(
        "predict", scene / "im.png", "--boxes", scene / "boxes.json", "--depth", 2.0,
        "--bundle", tiny_bundle, *option,
    )
    doc = json.loads(stdout)
    assert code == 0 and doc["K_source"] == K_source and doc["K"][0][0] == pytest.approx(fx)


def test_depth_map_gives_the_median_of_the_central_region(scene: Path, tiny_bundle: Path, cli) -> None:
    (scene / "boxes.json").write_text(json.dumps([o["bbox"] for o in OBJECTS]))
    mm = np.full((H, W), 9000, np.uint16)
    for i, box in enumerate(OBJECTS):
        c0, c1, r0, r1 = depth_region(np.array(box["bbox"], float), (W, H), 0.5)
        mm[r0:r1, c0:c1] = 1000 * (i + 1)
    cv2.imwrite(str(scene / "depth.png"), mm)
    code, stdout, _ = cli(
        "predict", scene / "im.png", "--boxes", scene / "boxes.json",
        "--depth-map", scene / "depth.png", "--K", scene / "K.json", "--bundle", tiny_bundle,
    )
    assert code == 0
    assert [b["depth"] for b in json.loads(stdout)["boxes"]] == [1.0, 2.0, 3.0]


def _rule_bundle(tmp_path_factory: pytest.TempPathFactory, name: str, rule: DepthMapRule) -> Path:
    """The tiny bundle's network exported from a checkpoint whose contract records the depth-map ``rule``."""
    torch = pytest.importorskip("torch")
    from catfree3d.export.contract import contract_record
    from catfree3d.export.onnx_export import export_checkpoint
    from conftest import build_tiny_bundle

    state = torch.load(build_tiny_bundle(tmp_path_factory)[1], map_location="cpu", weights_only=False)
    root = tmp_path_factory.mktemp(name)
    torch.save({**state, "contract": contract_record(rule)}, root / "last.pt")
    export_checkpoint(root / "last.pt", root / "bundle")
    return root / "bundle"


@pytest.fixture(scope="module")
def p25_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A bundle trained on the 25th percentile of each box's central 50% x 50%."""
    return _rule_bundle(tmp_path_factory, "p25", DepthMapRule(percentile=25))


@pytest.fixture(scope="module")
def whole_box_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A bundle trained on the 25th percentile of each whole box."""
    return _rule_bundle(tmp_path_factory, "whole", DepthMapRule(percentile=25, region=1.0))


def test_depth_map_is_read_by_the_bundles_own_rule(scene: Path, tiny_bundle: Path, p25_bundle: Path,
                                                    whole_box_bundle: Path, cli) -> None:
    """Each bundle reads a map by the rule it was trained with. A post filling a third of each box's central
    region before a far wall gives the wall's depth to a median-trained bundle and the post's to a p25 one; nearer
    posts in the box's margins, outside the central region, are what a bundle trained on the whole box reads; in
    the CLI and in Python alike."""
    boxes = [o["bbox"] for o in OBJECTS]
    (scene / "boxes.json").write_text(json.dumps(boxes))
    mm = np.full((H, W), 9000, np.uint16)
    for i, box in enumerate(boxes):
        c0, c1, r0, r1 = depth_region(np.array(box, float), (W, H), 0.5)
        mm[r0:r1, c0:c0 + (c1 - c0) // 3 + 1] = 1000 * (i + 1)
        x0, x1, y0, y1 = depth_region(np.array(box, float), (W, H), 1.0)
        mm[y0:y1, x0:c0] = mm[y0:y1, c1:x1] = 500 * (i + 1)  # half the box, all outside its central region
    cv2.imwrite(str(scene / "depth.png"), mm)
    for bundle, expected in ((tiny_bundle, [9.0] * 3), (p25_bundle, [1.0, 2.0, 3.0]),
                             (whole_box_bundle, [0.5, 1.0, 1.5])):
        code, stdout, _ = cli("predict", scene / "im.png", "--boxes", scene / "boxes.json", "--depth-map",
                              scene / "depth.png", "--K", scene / "K.json", "--bundle", bundle)
        assert code == 0
        out = json.loads(stdout)["boxes"]
        assert [b["depth"] for b in out] == expected
        python = catfree3d.detector.Detector3D(bundle).predict(scene / "im.png", boxes, K=K,
                                                               depth_map=scene / "depth.png")
        assert [b.to_dict() for b in python] == out


def test_depth_map_prompts_carry_the_spread_of_each_region(scene: Path, tiny_bundle: Path, cli) -> None:
    """--depth-map gives the model each box's depth spread, as Detector3D.predict(depth_map=...) does: the same
    medians with a far background around each box's central region (a thin object before a wall) give other
    boxes than a flat map."""
    boxes = [o["bbox"] for o in OBJECTS]
    (scene / "boxes.json").write_text(json.dumps(boxes))
    flat = np.full((H, W), 3000, np.uint16)
    deep = flat.copy()
    for box in boxes:
        x1, y1, x2, y2 = box
        deep[y1:y2 + 1, x1:x2 + 1] = 20000
        c0, c1, r0, r1 = depth_region(np.array(box, float), (W, H), 0.5)
        deep[r0:r1, c0:c1] = 3000
    out = {}
    for name, mm in (("flat", flat), ("deep", deep)):
        cv2.imwrite(str(scene / f"{name}.png"), mm)
        code, stdout, _ = cli("predict", scene / "im.png", "--boxes", scene / "boxes.json", "--depth-map",
                              scene / f"{name}.png", "--K", scene / "K.json", "--bundle", tiny_bundle)
        assert code == 0
        out[name] = json.loads(stdout)["boxes"]
    assert [b["depth"] for b in out["deep"]] == [3.0] * len(boxes)
    assert all(a["center_cam"] != b["center_cam"] for a, b in zip(out["flat"], out["deep"]))
    python = catfree3d.detector.Detector3D(tiny_bundle).predict(scene / "im.png", boxes, K=K,
                                                                 depth_map=scene / "deep.png")
    assert [b.to_dict() for b in python] == out["deep"]


def test_a_bundle_with_near_depth_cells_reads_where_the_near_surface_lies(scene: Path, tmp_path_factory, cli) -> None:
    """A bundle trained with the dn fields (catfree3d.runtime.prompts.BAND_CELLS) tells a near object in the top
    of a box's side thirds from the same depths in its bottom (the same surface depth and dq quantiles: the
    cells alone differ), and the same object on the other side is the same prompt (the sides are pooled)."""
    from conftest import build_tiny_bundle

    bundle = build_tiny_bundle(tmp_path_factory, tuple(f"dn_{c}" for c in BAND_CELLS))[0]
    box = [40, 48, 129, 167]  # 90 x 120 px: the side thirds are 30 columns, the rows 40
    (scene / "one.json").write_text(json.dumps([box]))
    out = {}
    for name, rows, cols in (("top left", (48, 88), (40, 70)), ("bottom left", (128, 168), (40, 70)),
                             ("top right", (48, 88), (100, 130))):
        mm = np.full((H, W), 6000, np.uint16)
        mm[rows[0]:rows[1], cols[0]:cols[1]] = 2000  # a near object outside the box's central region
        cv2.imwrite(str(scene / "map.png"), mm)
        code, stdout, _ = cli("predict", scene / "im.png", "--boxes", scene / "one.json", "--depth-map",
                              scene / "map.png", "--K", scene / "K.json", "--bundle", bundle, "--no-mirror")
        assert code == 0
        out[name] = json.loads(stdout)["boxes"][0]
    assert out["top left"]["depth"] == out["bottom left"]["depth"] == 6.0  # the central region shows the wall
    assert out["top left"]["center_cam"] != out["bottom left"]["center_cam"]
    assert out["top left"] == out["top right"]


@pytest.fixture(scope="module")
def mask_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny bundle trained with the dn fields and the masked field (a bundle that takes masked reads)."""
    from conftest import build_tiny_bundle

    return build_tiny_bundle(tmp_path_factory, (*(f"dn_{c}" for c in BAND_CELLS), "masked"))[0]


def _pole_scene(scene: Path) -> tuple[list[int], np.ndarray]:
    """A wall at 6 m with a thin pole at 2 m in the left side of one box (outside its central region): the box
    and the pole's mask (H, W) bool. Writes map.png (mm) and one.json."""
    box = [40, 48, 129, 167]
    mm = np.full((H, W), 6000, np.uint16)
    pole = np.zeros((H, W), dtype=bool)
    pole[48:168, 44:53] = True
    mm[pole] = 2000
    cv2.imwrite(str(scene / "map.png"), mm)
    (scene / "one.json").write_text(json.dumps([box]))
    return box, pole


def test_masks_read_each_box_over_its_own_pixels(scene: Path, mask_bundle: Path, cli) -> None:
    """--masks reads a box's depth as the median of the map over its own pixels (a thin pole before a wall gives
    the pole's depth, where the rule's central region sees the wall); an (N, H, W) .npy, a label PNG and the
    Python array give the same boxes; a mask without a valid depth falls back to the rule's read; --mask-erode
    gives Python's ``mask_erode_px``."""
    box, pole = _pole_scene(scene)
    np.save(scene / "masks.npy", pole[None])
    cv2.imwrite(str(scene / "labels.png"), pole.astype(np.uint8))
    holes = np.zeros((1, H, W), dtype=bool)
    holes[0, :10, :10] = True  # outside the box: no pixel of the box is in the mask
    np.save(scene / "outside.npy", holes)
    base = ["predict", scene / "im.png", "--boxes", scene / "one.json", "--depth-map", scene / "map.png", "--K",
            scene / "K.json", "--bundle", mask_bundle, "--no-mirror"]
    out = {}
    for name, extra in (("rule", []), ("npy", ["--masks", scene / "masks.npy"]),
                        ("png", ["--masks", scene / "labels.png"]), ("outside", ["--masks", scene / "outside.npy"]),
                        ("eroded", ["--masks", scene / "masks.npy", "--mask-erode", "2"])):
        code, stdout, stderr = cli(*base, *extra)
        assert (code, stderr) == (0, "")
        out[name] = json.loads(stdout)["boxes"][0]
    assert out["rule"]["depth"] == 6.0 and out["npy"]["depth"] == 2.0
    assert out["npy"] == out["png"] and out["outside"] == out["rule"]
    assert out["npy"]["center_cam"][2] < 4.0 < out["rule"]["center_cam"][2]
    detector = catfree3d.detector.Detector3D(mask_bundle, mirror=False)
    python = detector.predict(scene / "im.png", [box], K=K, depth_map=scene / "map.png",
                              masks=pole[None].astype(np.float32))
    assert python[0].to_dict() == out["npy"]
    eroded = detector.predict(scene / "im.png", [box], K=K, depth_map=scene / "map.png", masks=pole[None],
                              mask_erode_px=2)
    assert eroded[0].to_dict() == out["eroded"] and out["eroded"]["depth"] == 2.0


def test_a_masks_folder_gives_each_image_its_own_masks(scene: Path, mask_bundle: Path, cli) -> None:
    """Many images: --masks FOLDER takes <stem>.npy for each image, as --depth-map FOLDER takes <stem>.png; an image
    without its masks stops the run before anything is written."""
    _, pole = _pole_scene(scene)
    for folder in ("photos", "boxes", "maps", "masks"):
        (scene / folder).mkdir()
    for stem, mask in (("a", pole), ("b", np.zeros_like(pole))):
        shutil.copy(scene / "im.png", scene / "photos" / f"{stem}.png")
        shutil.copy(scene / "one.json", scene / "boxes" / f"{stem}.json")
        shutil.copy(scene / "map.png", scene / "maps" / f"{stem}.png")
        np.save(scene / "masks" / f"{stem}.npy", mask[None])
    args = ["predict", scene / "photos", "--boxes", scene / "boxes", "--depth-map", scene / "maps", "--masks",
            scene / "masks", "--K", scene / "K.json", "--bundle", mask_bundle, "--no-mirror", "--out"]
    code, _, stderr = cli(*args, scene / "preds")
    assert (code, stderr) == (0, "")
    depths = {stem: json.loads((scene / "preds" / f"{stem}.json").read_text())["boxes"][0]["depth"] for stem in "ab"}
    assert depths == {"a": 2.0, "b": 6.0}  # b's empty mask falls back to the rule's read
    (scene / "masks" / "b.npy").unlink()
    code, _, stderr = cli(*args, scene / "preds2")
    assert code == 2 and "no masks for image 'b.png'" in stderr and not (scene / "preds2").exists()


@pytest.mark.parametrize("case", ["no map", "count", "size", "label", "values", "min score", "erode", "bundle"])
def test_bad_masks_exit_2_with_one_line(case: str, scene: Path, mask_bundle: Path, tiny_bundle: Path,
                                        cli) -> None:
    np.save(scene / "map.npy", np.full((H, W), 2.0))
    np.save(scene / "two.npy", np.ones((2, H, W), dtype=bool))
    np.save(scene / "small.npy", np.ones((3, H // 2, W // 2), dtype=bool))
    cv2.imwrite(str(scene / "labels.png"), np.full((H, W), 5, np.uint8))
    np.save(scene / "values.npy", np.full((3, H, W), 2.0))
    np.save(scene / "ok.npy", np.ones((3, H, W), dtype=bool))
    masks, extra, bundle, message = {
        "no map": ("ok.npy", ["--depth", "2"], mask_bundle, "--masks: give --depth-map too"),
        "count": ("two.npy", [], mask_bundle, "two.npy: expected one mask per box (3), got 2"),
        "size": ("small.npy", [], mask_bundle, "small.npy: mask is 160x120, the image is 320x240"),
        "label": ("labels.png", [], mask_bundle, ("labels.png: labels must lie in 0..3 (k + 1 = box k of 3), "
                                                 "got up to 5")),
        "values": ("values.npy", [], mask_bundle, "values.npy: mask values must lie in [0, 1]"),
        "min score": ("ok.npy", ["--min-score", "0.5"], mask_bundle, "--masks: not with --min-score"),
        "erode": ("ok.npy", ["--mask-erode", "51"], mask_bundle,
                  "--mask-erode: must be a whole number of pixels in 0..50, got 51"),
        "bundle": ("ok.npy", [], tiny_bundle, "masks: this bundle was not trained on masked depth reads"),
    }[case]
    if case != "no map":
        extra = [*extra, "--depth-map", scene / "map.npy"]
    out = scene / "result.json"
    code, stdout, stderr = cli("predict", scene / "im.png", "--boxes", scene / "boxes.json", "--K", scene / "K.json",
                               "--bundle", bundle, "--masks", scene / masks, *extra, "--out", out)
    assert code == 2 and stdout == "" and not out.exists()
    assert stderr.count("\n") == 1 and stderr.startswith("error: ") and message in stderr


def test_masks_without_a_depth_map_is_refused_in_python(mask_bundle: Path, scene: Path) -> None:
    with pytest.raises(InputError, match="^masks: give depth_map too"):
        catfree3d.detector.Detector3D(mask_bundle).predict(scene / "im.png", [[1, 2, 30, 40]], depth=2.0,
                                                           masks=np.ones((1, H, W), dtype=bool))


def test_all_proposals(scene: Path, tiny_bundle: Path, cli) -> None:
    code, stdout, _ = cli(
        "predict", scene / "im.png", "--boxes", scene / "boxes.json", "--depth", 2.0,
        "--bundle", tiny_bundle, "--samples", 4, "--all-proposals",
    )
    doc = json.loads(stdout)
    views = 2 if doc["mirror"] else 1  # the mirrored view's proposals follow the original ones
    assert code == 0 and all(len(b["proposals"]) == 4 * views for b in doc["boxes"])
    assert all(max(p["confidence"] for p in b["proposals"]) == b["confidence"] for b in doc["boxes"])
    code, stdout, _ = cli(
        "predict", scene / "im.png", "--boxes", scene / "boxes.json", "--depth", 2.0,
        "--bundle", tiny_bundle, "--samples", 4, "--all-proposals", "--no-mirror" if doc["mirror"] else "--mirror",
    )
    other = json.loads(stdout)
    assert code == 0 and other["mirror"] != doc["mirror"]
    assert all(len(b["proposals"]) == 4 * (3 - views) for b in other["boxes"])


def test_many_images_load_the_model_once(scene: Path, tiny_bundle: Path, cli, monkeypatch: pytest.MonkeyPatch) -> None:
    images, boxes = scene / "images", scene / "boxes"
    images.mkdir()
    boxes.mkdir()
    for i, name in enumerate(("a", "b")):
        shutil.copy(scene / "im.png", images / f"{name}.png")
        (boxes / f"{name}.json").write_text(json.dumps(OBJECTS[i : i + 2]))
    made = []
    original = catfree3d.detector.Detector3D.__init__

    def counting_init(self: object, *args: object, **kwargs: object) -> None:
        made.append(1)
        original(self, *args, **kwargs)

    monkeypatch.setattr(catfree3d.detector.Detector3D, "__init__", counting_init)
    common = ("--boxes", boxes, "--depth", 2.0, "--K", scene / "K.json", "--bundle", tiny_bundle)
    code, _, err = cli("predict", images, *common, "--out", scene / "res", "--viz", scene / "viz")
    assert code == 0 and len(made) == 1, err
    assert sorted(p.name for p in (scene / "res").iterdir()) == ["a.json", "b.json"]
    assert sorted(p.name for p in (scene / "viz").iterdir()) == ["a.png", "b.png"]
    code, stdout, _ = cli("predict", str(images / "*.png"), *common, "--jsonl")
    lines = [json.loads(line) for line in stdout.splitlines()]
    assert code == 0 and [Path(d["image"]).name for d in lines] == ["a.png", "b.png"]
    assert lines[1] == json.loads((scene / "res" / "b.json").read_text())
    # one JSON mapping image names to boxes gives the same as the folder of per-image files
    (scene / "map.json").write_text(json.dumps({"a.png": OBJECTS[0:2], "b": OBJECTS[1:3]}))
    code, stdout2, _ = cli(
        "predict", images, *common[2:], "--boxes", scene / "map.json", "--jsonl"
    )
    assert code == 0 and stdout2 == stdout
    code, stdout3, _ = cli("predict", images / "a.png", images / "b.png", *common, "--jsonl")
    assert code == 0 and stdout3 == stdout  # several file arguments are many images too


def test_same_seed_same_bytes_across_runs_and_threads(scene: Path, tiny_bundle: Path) -> None:
    """The console script, in fresh processes (onnxruntime sizes its thread pool once per process)."""
    exe = Path(sys.executable).with_name("catfree3d")
    base = [str(exe), "predict", str(scene / "im.png"), "--boxes", str(scene / "boxes.json"), "--depth", "2",
            "--K", str(scene / "K.json"), "--bundle", str(tiny_bundle), "--seed", "3", "--all-proposals"]
    env = {k: v for k, v in os.environ.items() if k != "CATFREE3D_DEBUG"}
    runs = [subprocess.run(base + ["--threads", t], capture_output=True, env=env, timeout=120) for t in ("1", "2", "1")]
    assert [r.returncode for r in runs] == [0, 0, 0], runs[0].stderr
    assert runs[0].stdout == runs[1].stdout == runs[2].stdout
    bad = subprocess.run(base + ["--depth", "-1"], capture_output=True, text=True, env=env, timeout=120)
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr == "error: --depth: depth must be finite and in (0.001, 10000) metres, got -1.0\n"


# -------------------------------------------------------------------------------------------------- errors


def _bad_inputs(scene: Path, tiny_bundle: Path) -> dict[str, tuple[list[object], str]]:
    """name -> (extra arguments replacing the defaults, expected message after 'error: ')."""
    def write(name: str, text: str | bytes) -> Path:
        path = scene / name
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(text) if isinstance(text, bytes) else path.write_text(text)
        return path

    np.save(scene / "small.npy", np.ones((H // 2, W // 2)))
    holes = np.full((H, W), 2.0)
    holes[:, :140] = np.nan  # no depth at all inside box 0 or box 2
    np.save(scene / "holes.npy", holes)
    tampered = scene / "tampered"
    shutil.copytree(tiny_bundle, tampered)
    data = bytearray((tampered / "denoise_step.onnx").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (tampered / "denoise_step.onnx").write_bytes(bytes(data))
    return {
        "missing image": (["--image", scene / "none.png"], f"{scene / 'none.png'}: no such image file"),
        "corrupt image": (["--image", write("bad.png", b"\x89PNG\r\n\x1a\n garbage")],
                          "bad.png: not a decodable image"),
        "malformed json": (["--boxes", write("m.json", '[{"bbox": [1, 2, 3, 4]')], "m.json: malformed JSON"),
        "box shape": (["--boxes", write("s.json", "[[1, 2, 3]]")], "s.json: box 0: expected [x1, y1, x2, y2]"),
        "x2 <= x1": (["--boxes", write("x/boxes.json", "[[0,0,5,5],[0,0,5,5],[0,0,5,5],[12,0,10,5]]")],
                     f"{scene / 'x' / 'boxes.json'}: box 3: x2 (10.0) <= x1 (12.0)"),
        "outside": (["--boxes", write("o.json", "[[0,0,5,5],[400,10,420,30]]")],
                    "o.json: box 1: [400.0, 10.0, 420.0, 30.0] lies entirely outside the 320x240 image"),
        "depth <= 0": (["--depth", "0"], "--depth: depth must be finite and in (0.001, 10000) metres, got 0.0"),
        "depth nan": (["--depth", "nan"], "--depth: depth must be finite and in (0.001, 10000) metres, got nan"),
        "depth inf": (["--boxes", write("z.json", '[{"bbox": [1, 2, 30, 40], "depth": Infinity}]')],
                      "z.json: box 0: depth must be finite and in (0.001, 10000) metres, got inf"),
        "no depth": (["--depth", None], "boxes.json: box 2: no depth"),
        "depth map size": (["--depth", None, "--depth-map", scene / "small.npy"],
                           "small.npy: depth map is 160x120, the image is 320x240"),
        "depth map holes": (["--depth", None, "--depth-map", scene / "holes.npy"],
                            "holes.npy: box 2: no valid depth (finite, > 0) in its box"),
        "singular K": (["--K", write("k0.json", json.dumps({"fx": 0, "fy": 400, "cx": 160, "cy": 120}))],
                       "k0.json: singular intrinsics matrix"),
        "two K options": (["--fov", "50"], "give only one of --intrinsics, --K, --fov (got --K, --fov)"),
        "erode without masks": (["--mask-erode", "1"], "--mask-erode: give --masks too"),
        "box kind": (["--box-kind", "amodal"],
                     "--box-kind: expected one of auto, tight, projected, exact, got 'amodal'"),
        "provider": (["--providers", "NoSuchExecutionProvider"],
                     "execution provider 'NoSuchExecutionProvider' is not available"),
        "missing bundle": (["--bundle", scene / "nobundle"], "nobundle: bundle folder not found"),
        "tampered bundle": (["--bundle", tampered], "denoise_step.onnx: sha256 differs from the manifest"),
    }


CASES = ["missing image", "corrupt image", "malformed json", "box shape", "x2 <= x1", "outside", "depth <= 0",
         "depth nan", "depth inf", "no depth", "depth map size", "depth map holes", "singular K", "two K options",
         "erode without masks", "box kind", "provider", "missing bundle", "tampered bundle"]


@pytest.mark.parametrize("case", CASES)
def test_bad_input_exits_2_with_one_line_and_no_output(case: str, scene: Path, tiny_bundle: Path, cli) -> None:
    extra, message = _bad_inputs(scene, tiny_bundle)[case]
    args = {"--image": scene / "im.png", "--boxes": scene / "boxes.json", "--depth": "2", "--K": scene / "K.json",
            "--bundle": tiny_bundle}
    rest: list[object] = []
    for key, value in zip(extra[::2], extra[1::2]):
        if key in args:
            args[key] = value
        else:
            rest += [key, value]
    argv = ["predict", args.pop("--image")]
    for key, value in args.items():
        if value is not None:
            argv += [key, value]
    out, viz = scene / "result.json", scene / "result.png"
    code, stdout, stderr = cli(*argv, *rest, "--out", out, "--viz", viz)
    assert code == 2 and stdout == ""
    assert stderr.count("\n") == 1 and stderr.startswith("error: ") and "Traceback" not in stderr
    assert message in stderr
    assert not out.exists() and not viz.exists()
    assert not [p for p in scene.iterdir() if p.name.startswith(".")]  # no temporary files left


def test_unreadable_image(scene: Path, tiny_bundle: Path, cli, monkeypatch: pytest.MonkeyPatch) -> None:
    real = Path.open

    def deny(self: Path, *args: object, **kwargs: object) -> object:
        if self.name == "im.png":
            raise PermissionError(13, "Permission denied", str(self))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Path, "open", deny)
    code, _, stderr = cli("predict", scene / "im.png", "--boxes", scene / "boxes.json",
                              "--depth", 2, "--bundle", tiny_bundle)
    assert code == 2 and stderr == f"error: {scene / 'im.png'}: cannot read the image (Permission denied)\n"


def test_internal_error_exits_1_with_one_line(
    scene: Path, tiny_bundle: Path, cli, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("boom")

    monkeypatch.setattr(catfree3d.detector.Detector3D, "predict", broken)
    out = scene / "result.json"
    code, stdout, stderr = cli("predict", scene / "im.png", "--boxes", scene / "boxes.json",
                                   "--depth", 2, "--bundle", tiny_bundle, "--out", out)
    assert (code, stdout, stderr) == (1, "", "internal error: RuntimeError: boom\n")
    assert not out.exists()


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "sub" / "out.json"
    write_text_atomic(target, "old\n")
    assert target.read_text() == "old\n" and (target.stat().st_mode & 0o777) != 0o600

    def fail(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(InputError, match=r"sub/out\.json: cannot write \(No space left on device\)$"):
        write_text_atomic(target, "new\n")
    assert target.read_text() == "old\n"
    assert [p.name for p in target.parent.iterdir()] == ["out.json"]


# ------------------------------------------------------------------------------------------ the shipped example


def test_shipped_example_matches_its_ground_truth() -> None:
    gt = json.loads((EXAMPLES / "scene_gt.json").read_text())
    boxes = json.loads((EXAMPLES / "boxes.json").read_text())
    (image,) = gt["images"]
    assert cv2.imread(str(EXAMPLES / image["file_path"])).shape == (image["height"], image["width"], 3) == (512, 512, 3)
    assert json.loads((EXAMPLES / "K.json").read_text()) == image["K"]
    assert [b["label"] for b in boxes] == [a["category_name"] for a in gt["annotations"]]
    for b, a in zip(boxes, gt["annotations"]):
        assert b["bbox"] == pytest.approx(a["bbox2D_tight"], abs=0.05)
        assert b["depth"] == pytest.approx(a["depth"], abs=0.005)
    shipped = [EXAMPLES / n for n in ("scene.jpg", "boxes.json", "K.json", "scene_gt.json")]
    assert sum(p.stat().st_size for p in shipped) < 200_000


def test_readme_first_command_on_the_default_bundle(tmp_path: Path, cli, monkeypatch: pytest.MonkeyPatch) -> None:
    from catfree3d.runtime.bundle import default_bundle_path

    if not (default_bundle_path() / "manifest.json").is_file():
        pytest.skip("the default bundle is not installed")
    monkeypatch.chdir(REPO)
    code, stdout, stderr = cli(
        "predict", "examples/scene.jpg", "--boxes", "examples/boxes.json", "--K",
        "examples/K.json", "--viz", tmp_path / "scene_viz.png",
    )
    assert (code, stderr) == (0, "")
    doc = json.loads(stdout)
    assert [b["label"] for b in doc["boxes"]] == [b["label"] for b in json.loads((EXAMPLES / "boxes.json").read_text())]
    assert all(0.02 < min(b["dimensions"]) and max(b["dimensions"]) < 10.0 for b in doc["boxes"])
    assert cv2.imread(str(tmp_path / "scene_viz.png")).shape == (512, 512, 3)


def test_a_bundles_own_sampling_defaults_hold_unless_overridden(tmp_path: Path, scene: Path, cli) -> None:
    """`catfree3d predict` and Detector3D take samples / steps / the mirrored view from the bundle's spec;
    --samples / --steps / --mirror win."""
    from catfree3d.runtime.bundle import default_bundle_path, write_manifest

    if not (default_bundle_path() / "manifest.json").is_file():
        pytest.skip("the default bundle is not installed")
    bundle = tmp_path / "bundle"
    shutil.copytree(default_bundle_path(), bundle)
    spec = json.loads((bundle / "spec.json").read_text())
    spec["sampling"].update(samples=3, steps=2, mirror=False)
    (bundle / "spec.json").write_text(json.dumps(spec, indent=2))
    write_manifest(bundle, json.loads((bundle / "manifest.json").read_text()))
    args = ("predict", scene / "im.png", "--boxes", scene / "boxes.json", "--K", scene / "K.json", "--depth", 4.0)

    code, own, stderr = cli(*args, "--bundle", bundle)
    assert (code, stderr) == (0, "")
    doc = json.loads(own)
    assert (doc["samples"], doc["steps"], doc["mirror"]) == (3, 2, False)
    with_proposals = json.loads(cli(*args, "--bundle", bundle, "--all-proposals")[1])
    assert all(len(b["proposals"]) == 3 for b in with_proposals["boxes"])
    mirrored = json.loads(cli(*args, "--bundle", bundle, "--all-proposals", "--mirror")[1])
    assert mirrored["mirror"] and all(len(b["proposals"]) == 6 for b in mirrored["boxes"])
    code, explicit, _ = cli(*args, "--samples", 3, "--steps", 2, "--no-mirror")
    assert code == 0 and json.loads(explicit) == doc
    code, overridden, _ = cli(*args, "--bundle", bundle, "--samples", 5, "--steps", 1)
    assert code == 0 and (json.loads(overridden)["samples"], json.loads(overridden)["steps"]) == (5, 1)

    rgb = cv2.cvtColor(cv2.imread(str(scene / "im.png")), cv2.COLOR_BGR2RGB)
    from_bundle = catfree3d.detector.Detector3D(bundle).predict(rgb, [[40, 50, 120, 170]], 3.0, K,
                                                                return_proposals=True)
    assert len(from_bundle[0].proposals) == 3
