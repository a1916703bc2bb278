"""Real pipelines through `catfree3d predict` and Detector3D: detector formats, providers, variants, frames, video."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest


W, H = 320, 240
K = [[400.0, 0.0, 160.0], [0.0, 400.0, 120.0], [0.0, 0.0, 1.0]]
XYXY = [[40.0, 50.0, 120.0, 170.0], [150.0, 80.0, 300.0, 200.0]]


@pytest.fixture
def scene(tmp_path: Path) -> Path:
    rng = np.random.default_rng(3)
    cv2.imwrite(str(tmp_path / "000007.png"), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    (tmp_path / "K.json").write_text(json.dumps(K))
    return tmp_path


def test_coco_results_file_through_predict(scene: Path, tiny_bundle: Path, cli) -> None:
    records = [{"image_id": 7, "category_id": c, "bbox": [x1, y1, x2 - x1, y2 - y1], "score": s}
               for (x1, y1, x2, y2), c, s in zip(XYXY, (3, 5), (0.9, 0.3))]
    (scene / "results.json").write_text(json.dumps(records))
    code, out, err = cli("predict", scene / "000007.png", "--boxes", scene / "results.json", "--depth", 3,
                         "--K", scene / "K.json", "--bundle", tiny_bundle, "--min-score", 0.5)
    assert code == 0, err
    doc = json.loads(out)
    assert [(b["bbox2D"], b["label"], b["score"]) for b in doc["boxes"]] == [(XYXY[0], 3, 0.9)]
    assert doc["providers"] == ["CPUExecutionProvider"] and doc["variant"] is None


def test_ambiguous_box_file_exits_2_naming_the_format(scene: Path, tiny_bundle: Path, cli) -> None:
    (scene / "b.json").write_text(json.dumps([{"bbox": b, "score": 0.5} for b in XYXY]))
    code, out, err = cli("predict", scene / "000007.png", "--boxes", scene / "b.json", "--depth", 3,
                         "--bundle", tiny_bundle)
    assert (code, out) == (2, "") and "--boxes-format" in err and err.count("\n") == 1


def test_unavailable_provider_exits_2_naming_the_installed_ones(scene: Path, tiny_bundle: Path, cli) -> None:
    import onnxruntime as ort

    (scene / "b.json").write_text(json.dumps(XYXY))
    code, out, err = cli("predict", scene / "000007.png", "--boxes", scene / "b.json", "--depth", 3,
                         "--bundle", tiny_bundle, "--providers", "tensorrt")
    assert (code, out) == (2, "")
    assert err.startswith("error: ") and "'tensorrt' is not available" in err and err.count("\n") == 1
    assert all(p in err for p in ort.get_available_providers())


def test_provider_that_fails_to_load_is_an_error_not_a_silent_cpu_run(
    scene: Path, tiny_bundle: Path, cli, monkeypatch: pytest.MonkeyPatch
) -> None:
    """onnxruntime-gpu without CUDA libraries lists CUDA as available but falls back to CPU: catfree3d refuses."""
    import onnxruntime as ort

    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("a real CUDA build is installed")
    real = ort.get_available_providers
    monkeypatch.setattr(ort, "get_available_providers", lambda: ["CUDAExecutionProvider", *real()])
    (scene / "b.json").write_text(json.dumps(XYXY))
    code, out, err = cli("predict", scene / "000007.png", "--boxes", scene / "b.json", "--depth", 3,
                         "--bundle", tiny_bundle, "--providers", "cuda")
    assert (code, out) == (2, "")
    assert "CUDAExecutionProvider did not load" in err and "installed: CUDAExecutionProvider" in err


def test_variant_is_recorded_and_unknown_variant_exits_2(scene: Path, tiny_bundle: Path, cli) -> None:
    (scene / "b.json").write_text(json.dumps(XYXY))
    args = ("predict", scene / "000007.png", "--boxes", scene / "b.json", "--depth", 3)
    code, out, err = cli(*args, "--bundle", tiny_bundle, "--variant", "int8")
    assert code == 2 and "variant 'int8' is not in this bundle; it has: none" in err
    code, out, err = cli(*args, "--variant", "int8")  # the shipped bundle has an int8 backbone
    assert code == 0 and json.loads(out)["variant"] == "int8"
    fp32 = json.loads(cli(*args)[1])
    assert fp32["variant"] is None and fp32["boxes"] != json.loads(out)["boxes"]


def test_detector_variant_and_providers(tiny_bundle: Path) -> None:
    from catfree3d import Detector3D
    from catfree3d.errors import InputError

    det = Detector3D(tiny_bundle)
    assert det.providers == ["CPUExecutionProvider"] and det.variant is None
    with pytest.raises(InputError, match="variant 'int4'"):
        Detector3D(tiny_bundle, variant="int4")


def test_bgr_pil_and_set_image_give_the_rgb_result(tiny_bundle: Path) -> None:
    from catfree3d import Detector3D

    det = Detector3D(tiny_bundle)
    rgb = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    want = det.predict(rgb, XYXY, [3.0, 4.0], K, seed=2).to_dicts()
    assert det.predict(np.ascontiguousarray(rgb[:, :, ::-1]), XYXY, [3.0, 4.0], K, seed=2,
                       image_format="BGR").to_dicts() == want
    assert det.predict(rgb[:, :, ::-1].copy(), XYXY, [3.0, 4.0], K, seed=2).to_dicts() != want  # BGR read as RGB

    class FakePIL:  # the duck type of a PIL.Image.Image
        mode = "RGB"

        def convert(self, mode: str) -> np.ndarray:
            assert mode == "RGB"
            return rgb

    assert det.predict(FakePIL(), XYXY, [3.0, 4.0], K, seed=2).to_dicts() == want
    det.set_image(rgb)
    assert det.predict_boxes(XYXY, [3.0, 4.0], K, seed=2).to_dicts() == want
    xywh = [[x1, y1, x2 - x1, y2 - y1] for x1, y1, x2, y2 in XYXY]
    assert det.predict_boxes(xywh, [3.0, 4.0], K, seed=2, boxes_format="xywh").to_dicts() == want


def _write_video(path: Path, frames: int) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (W, H))
    assert writer.isOpened()
    for i in range(frames):
        frame = np.full((H, W, 3), 40, np.uint8)
        cv2.rectangle(frame, (40 + i, 50), (120 + i, 170), (0, 200, 255), -1)
        writer.write(frame)
    writer.release()


def test_video_jsonl_in_jsonl_and_annotated_mp4_out(tmp_path: Path, tiny_bundle: Path, cli) -> None:
    video = tmp_path / "clip.mp4"
    _write_video(video, 20)
    lines = [json.dumps({"frame": i, "boxes": [{"bbox": [40 + i, 50, 120 + i, 170], "label": "box",
                                                "score": 0.8}]}) for i in range(0, 20, 2)]
    (tmp_path / "per-frame.jsonl").write_text("\n".join(lines) + "\n")
    out, viz = tmp_path / "boxes3d.jsonl", tmp_path / "annotated.mp4"
    code, stdout, err = cli("predict", video, "--boxes", tmp_path / "per-frame.jsonl", "--depth", 3,
                            "--bundle", tiny_bundle, "--out", out, "--viz", viz)
    assert code == 0, err
    docs = [json.loads(line) for line in out.read_text().splitlines()]
    assert [d["frame"] for d in docs] == list(range(20))
    assert [len(d["boxes"]) for d in docs] == [1 if i % 2 == 0 else 0 for i in range(20)]
    assert docs[4]["boxes"][0]["bbox2D"] == [44, 50, 124, 170] and docs[4]["time_s"] == pytest.approx(0.4)
    assert docs[0]["K_assumed"] is True and docs[0]["providers"] == ["CPUExecutionProvider"]
    capture = cv2.VideoCapture(str(viz))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    assert len(frames) == 20 and frames[0].shape == (H, W, 3)
    source = cv2.VideoCapture(str(video))
    ok0, src0 = source.read()
    ok1, src1 = source.read()
    assert np.abs(frames[0].astype(int) - src0).mean() > np.abs(frames[1].astype(int) - src1).mean()  # drawn


def test_video_boxes_outside_the_frame_exit_2_before_any_output(tmp_path: Path, tiny_bundle: Path, cli) -> None:
    video = tmp_path / "clip.mp4"
    _write_video(video, 3)
    (tmp_path / "f.jsonl").write_text(json.dumps([[400, 10, 500, 50]]) + "\n")
    code, out, err = cli("predict", video, "--boxes", tmp_path / "f.jsonl", "--depth", 3, "--bundle", tiny_bundle,
                         "--out", tmp_path / "o.jsonl", "--viz", tmp_path / "v.mp4")
    assert code == 2 and "line 1 (frame 0): box 0" in err
    assert not (tmp_path / "o.jsonl").exists() and not (tmp_path / "v.mp4").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
