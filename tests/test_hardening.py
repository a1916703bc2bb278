"""Hardening of `catfree3d predict`, Detector3D and bundle loading against careless or hostile input.

One section per class of failure: inputs never overwritten, allocations bounded before they happen, the bundle
check closed end to end, one-line errors, implausible values refused, batches checked before they run, the Python
API as strict as the CLI, EXIF orientation, and the small things (stale temporary files, locks, --threads).
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
import warnings
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

import catfree3d.detector
import catfree3d.inputs
from catfree3d.errors import BundleError, InputError
from catfree3d.inputs import orient
from catfree3d.runtime.bundle import Bundle, sha256_file, write_manifest

W, H = 320, 240
K = [[400.0, 0.0, 160.0], [0.0, 400.0, 120.0], [0.0, 0.0, 1.0]]
BOXES = [{"bbox": [40, 50, 120, 170], "depth": 3.0, "label": "chair"}, {"bbox": [150, 80, 300, 200], "label": "t"}]


def png_header(width: int, height: int, bit_depth: int = 8, color_type: int = 2) -> bytes:
    """A PNG whose header claims ``width`` x ``height`` pixels, with no pixel data (a decompression bomb's header)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, color_type, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b"")


@pytest.fixture
def scene(tmp_path: Path) -> Path:
    """im.png (random pixels, W x H), boxes.json (one box without depth), K.json."""
    rng = np.random.default_rng(5)
    cv2.imwrite(str(tmp_path / "im.png"), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    (tmp_path / "boxes.json").write_text(json.dumps(BOXES))
    (tmp_path / "K.json").write_text(json.dumps(K))
    return tmp_path


@pytest.fixture
def no_model(monkeypatch: pytest.MonkeyPatch) -> None:
    """Loading the model fails the test: the checks under test must come first."""
    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("the model was loaded before the inputs were refused")

    monkeypatch.setattr(catfree3d.detector.Detector3D, "__init__", refuse)


def one_line_error(code: int, stdout: str, stderr: str, message: str) -> None:
    assert code == 2 and stdout == "", stderr
    assert stderr.startswith("error: ") and stderr.count("\n") == 1 and "Traceback" not in stderr, stderr
    assert message in stderr, stderr


def predict_args(scene: Path, bundle: Path, **changes: object) -> list[object]:
    """`predict` arguments for the scene; ``changes`` replace options (``None`` drops one)."""
    options: dict[str, object] = {"--boxes": scene / "boxes.json", "--depth": 2.0, "--K": scene / "K.json",
                                  "--bundle": bundle}
    image = changes.pop("image", scene / "im.png")
    options.update({f"--{k.replace('_', '-')}": v for k, v in changes.items()})
    args: list[object] = ["predict", *([image] if not isinstance(image, list) else image)]
    for key, value in options.items():
        if value is True:
            args.append(key)
        elif value is not None:
            args += [key, value]
    return args


# ------------------------------------------------------------------------------------ 1. no input is overwritten


def _batch(scene: Path) -> tuple[Path, Path]:
    photos, boxes = scene / "photos", scene / "boxes"
    photos.mkdir()
    boxes.mkdir()
    for name in ("a", "b"):
        shutil.copy(scene / "im.png", photos / f"{name}.png")
        (boxes / f"{name}.json").write_text(json.dumps(BOXES))
    return photos, boxes


@pytest.mark.parametrize("case", ["out=boxes", "out=K", "out=image", "viz=image", "batch viz=photos",
                                  "batch out=boxes", "out=viz", "out=hardlink of image", "viz=symlink to K"])
def test_an_output_that_is_an_input_is_refused_before_the_model(case: str, scene: Path, cli, no_model) -> None:
    photos, boxes = _batch(scene)
    (scene / "hard.json").unlink(missing_ok=True)
    os.link(scene / "im.png", scene / "hard.json")
    (scene / "link.png").symlink_to(scene / "K.json")
    before = {p: p.read_bytes() for p in scene.rglob("*") if p.is_file()}
    changes: dict[str, object] = {
        "out=boxes": dict(out=scene / "boxes.json"),
        "out=K": dict(out=scene / "K.json"),
        "out=image": dict(out=scene / "im.png"),
        "viz=image": dict(viz=scene / "im.png"),
        "batch viz=photos": dict(image=photos, boxes=boxes, out=scene / "res", viz=photos),
        "batch out=boxes": dict(image=photos, boxes=boxes, out=boxes),
        "out=viz": dict(out=scene / "x.png", viz=scene / "x.png"),
        "out=hardlink of image": dict(out=scene / "hard.json"),
        "viz=symlink to K": dict(viz=scene / "link.png"),
    }[case]
    code, stdout, stderr = cli(*predict_args(scene, Path("unused"), **changes))
    one_line_error(code, stdout, stderr, "refusing to overwrite it")
    assert " is the input " in stderr or " is the output " in stderr
    assert {p: p.read_bytes() for p in scene.rglob("*") if p.is_file()} == before


# ----------------------------------------------------------------------------------- 2. allocations are bounded


def test_limits_are_checked_before_the_model(scene: Path, cli, no_model, monkeypatch: pytest.MonkeyPatch) -> None:
    def case(message: str, **changes: object) -> None:
        one_line_error(*cli(*predict_args(scene, Path("unused"), **changes)), message)

    many = scene / "many.json"
    many.write_text(json.dumps([[1, 1, 20, 20]] * 1001))
    case("many.json: 1001 boxes, more than the limit of 1000 per image", boxes=many)
    case("--samples: must be in 1..256, got 1000000", samples=1000000)
    case("--steps: must be in 1..50, got 51", steps=51)
    hundred = scene / "hundred.json"
    hundred.write_text(json.dumps([[1, 1, 20, 20]] * 100))
    case("100 boxes x 256 samples = 25600 proposals, more than the limit of 20000", boxes=hundred, samples=256)
    (scene / "bomb.png").write_bytes(png_header(46000, 46000))  # 2.1 Gpx: Pillow's own bomb guard fires
    case("bomb.png: more than the 50,000,000-pixel limit", image=scene / "bomb.png")
    (scene / "big.png").write_bytes(png_header(8000, 7000))
    case("big.png: 8000x7000 = 56,000,000 pixels, more than the 50,000,000-pixel limit", image=scene / "big.png")
    (scene / "dbig.png").write_bytes(png_header(20000, 20000, bit_depth=16, color_type=0))
    case("dbig.png: more than the 50,000,000-pixel limit", depth=None, depth_map=scene / "dbig.png")
    (scene / "dwide.png").write_bytes(png_header(6000, 5000, bit_depth=16, color_type=0))
    case("dwide.png: depth map is 6000x5000, the image is 320x240", depth=None, depth_map=scene / "dwide.png")
    header = "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000, 1000000), }"
    header += " " * (117 - len(header)) + "\n"
    (scene / "huge.npy").write_bytes(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode())
    assert (scene / "huge.npy").stat().st_size < 200  # a 7.28 TiB array by its header
    case("huge.npy: the file's length does not match its header's shape (1000000, 1000000)", depth=None,
         depth_map=scene / "huge.npy")
    np.save(scene / "wrong.npy", np.ones((H * 2, W * 2)))
    case("wrong.npy: depth map is 640x480, the image is 320x240", depth=None, depth_map=scene / "wrong.npy")
    for option in ("image", "boxes", "K"):
        case("/dev/zero: not a regular file", **{option: Path("/dev/zero")})
    deep = scene / "deep.json"
    deep.write_text("[" * 40 + "]" * 40)
    case("deep.json: JSON nested deeper than the limit of 32 levels", boxes=deep)
    deep.write_text("[" * 200_000 + "]" * 200_000)
    case("deep.json: JSON nested deeper than the limit of 32 levels", boxes=deep)
    monkeypatch.setattr(catfree3d.inputs, "MAX_JSON_BYTES", 100)
    size = (scene / "boxes.json").stat().st_size
    case(f"boxes.json: {size} bytes, more than the 100 bytes limit for JSON files")
    monkeypatch.setattr(catfree3d.inputs, "MAX_JSON_BYTES", 1 << 20)
    monkeypatch.setattr(catfree3d.inputs, "MAX_IMAGE_BYTES", 1000)
    size = (scene / "im.png").stat().st_size
    case(f"im.png: {size} bytes, more than the 1000 bytes limit for image files")


def test_a_bundle_spec_size_beyond_its_limit_is_refused(tiny_bundle: Path, tmp_path: Path) -> None:
    bundle = Path(shutil.copytree(tiny_bundle, tmp_path / "b"))
    spec = json.loads((bundle / "spec.json").read_text())
    spec["image"]["input_long_side"] = 32768
    _rewrite(bundle, "spec.json", json.dumps(spec).encode())
    with pytest.raises(BundleError, match=r"^spec.json: image.input_long_side is 32768, more than the limit of 4096"):
        Bundle.load(bundle)


#: A small process that runs the command and prints its peak RSS (KiB) on stdout. Linux starts a child's peak RSS
#: at its parent's RSS at fork time (and keeps it across exec), so the command must not be forked from this test
#: process, which may hold gigabytes by the time the suite gets here.
_LAUNCHER = ("import os, subprocess, sys; p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL); "
             "_, status, usage = os.wait4(p.pid, 0); print(usage.ru_maxrss); sys.exit(os.waitstatus_to_exitcode(status))")


def _peak_rss_mb(args: list[str]) -> tuple[int, str, float]:
    """Run ``catfree3d *args`` in a fresh process: (exit code, stderr, peak RSS in MB of that process)."""
    code = "import sys; from catfree3d.cli import main; sys.argv = ['catfree3d'] + sys.argv[1:]; main()"
    env = {k: v for k, v in os.environ.items() if k != "CATFREE3D_DEBUG"}
    proc = subprocess.run([sys.executable, "-c", _LAUNCHER, sys.executable, "-c", code, *args], capture_output=True,
                          env=env)
    return proc.returncode, proc.stderr.decode(), int(proc.stdout.decode().split()[-1]) / 1024


def test_peak_memory_of_inputs_up_to_10_mb_stays_under_2_gb(tmp_path: Path) -> None:
    """The worst small inputs, on the shipped bundle: the largest accepted image and depth map (compressible PNGs)
    with the most boxes x proposals, and refused bombs (box count, nesting, pixel and .npy headers)."""
    from catfree3d.inputs import MAX_BOXES, MAX_IMAGE_PIXELS, MAX_PROPOSALS

    side = int(MAX_IMAGE_PIXELS ** 0.5)
    cv2.imwrite(str(tmp_path / "big.png"), np.full((side, side, 3), 90, np.uint8))
    cv2.imwrite(str(tmp_path / "depth.png"), np.full((side, side), 3000, np.uint16))
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, side - 400, (MAX_BOXES, 2))
    boxes = np.concatenate([xy, xy + rng.uniform(50, 400, (MAX_BOXES, 2))], axis=1).round(1).tolist()
    (tmp_path / "boxes.json").write_text(json.dumps(boxes))
    many = "[" + ",".join(["[1,2,30,40]"] * 800_000) + "]"
    (tmp_path / "many.json").write_text(many)
    (tmp_path / "deep.json").write_text("[" * 5_000_000 + "]" * 5_000_000)
    (tmp_path / "bomb.png").write_bytes(png_header(46000, 46000))
    header = "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000, 1000000), }"
    (tmp_path / "huge.npy").write_bytes(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header) + 1) + header.encode()
                                        + b"\n")
    out = tmp_path / "out.json"
    base = ["predict", str(tmp_path / "big.png"), "--boxes", str(tmp_path / "boxes.json"), "--threads", "1"]
    cases = {
        "largest accepted run": (base + ["--depth-map", str(tmp_path / "depth.png"), "--samples",
                                         str(MAX_PROPOSALS // MAX_BOXES), "--out", str(out)], 0),
        "800k boxes": (["predict", str(tmp_path / "big.png"), "--boxes", str(tmp_path / "many.json"),
                        "--depth", "2"], 2),
        "deep JSON": (["predict", str(tmp_path / "big.png"), "--boxes", str(tmp_path / "deep.json"),
                       "--depth", "2"], 2),
        "PNG bomb": (["predict", str(tmp_path / "bomb.png"), "--boxes", str(tmp_path / "boxes.json"),
                      "--depth", "2"], 2),
        ".npy bomb": (base + ["--depth-map", str(tmp_path / "huge.npy")], 2),
    }
    for name, (args, expected) in cases.items():
        assert all(Path(a).stat().st_size <= 10 << 20 for a in args if Path(a).is_file()), name
        code, stderr, peak = _peak_rss_mb(args)
        assert code == expected, (name, stderr)
        print(f"{name}: exit {code}, peak RSS {peak:.0f} MB")
        assert peak < 2048, f"{name}: peak RSS {peak:.0f} MB"
    assert len(json.loads(out.read_text())["boxes"]) == MAX_BOXES


# ---------------------------------------------------------------------------------------- 3. bundle integrity


def _rewrite(bundle: Path, name: str, data: bytes) -> None:
    """Replace a bundle file and record its new hash in the manifest (a consistent, re-hashed bundle)."""
    (bundle / name).write_bytes(data)
    write_manifest(bundle, json.loads((bundle / "manifest.json").read_text()))


def test_sessions_load_the_verified_bytes_not_the_path(tiny_bundle: Path, tmp_path: Path) -> None:
    bundle = Path(shutil.copytree(tiny_bundle, tmp_path / "b"))
    loaded = Bundle.load(bundle)
    # swapped after the check: a path-based load would now open the prompt encoder as the denoiser
    (bundle / "denoise_step.onnx").write_bytes((bundle / "prompt_encoder.onnx").read_bytes())
    sessions = loaded.open_sessions()
    assert [i.name for i in sessions["denoise_step"].get_inputs()] == list(loaded.spec.graphs["denoise_step"].input_names)


def test_external_data_is_refused(tiny_bundle: Path, tmp_path: Path) -> None:
    onnx = pytest.importorskip("onnx")
    bundle = Path(shutil.copytree(tiny_bundle, tmp_path / "b"))
    model = onnx.load(str(bundle / "denoise_step.onnx"))
    onnx.save_model(model, str(bundle / "denoise_step.onnx"), save_as_external_data=True,
                    all_tensors_to_one_file=True, location="weights.data", size_threshold=64)
    _rewrite(bundle, "denoise_step.onnx", (bundle / "denoise_step.onnx").read_bytes())
    with pytest.raises(BundleError, match=r"^denoise_step.onnx: keeps tensors in external data files \(weights.data\)"):
        Bundle.load(bundle)


def test_expected_sha256_pins_the_bundle(tiny_bundle: Path) -> None:
    digest = Bundle.load(tiny_bundle).sha256
    assert digest == sha256_file(tiny_bundle / "manifest.json")
    assert Bundle.load(tiny_bundle, expected_sha256=digest.upper()).sha256 == digest
    with pytest.raises(BundleError, match=r"^manifest.json: sha256 .* is not the expected 000000000000"):
        catfree3d.detector.Detector3D(tiny_bundle, expected_sha256="0" * 64)
    with pytest.raises(BundleError, match="is not the expected"):
        catfree3d.detector.Detector3D(Bundle.load(tiny_bundle), expected_sha256="0" * 64)
    with pytest.raises(InputError, match="expected_sha256: expected 64 hex digits"):
        Bundle.load(tiny_bundle, expected_sha256="abc")


@pytest.mark.parametrize("addition", ['"x": ' + "[" * 100 + "]" * 100, '"x": ' + "9" * 5000])
def test_hostile_manifest_json_is_a_bundle_error(tiny_bundle: Path, tmp_path: Path, addition: str) -> None:
    bundle = Path(shutil.copytree(tiny_bundle, tmp_path / "b"))
    text = (bundle / "manifest.json").read_text().rstrip()
    (bundle / "manifest.json").write_text(text[:-1] + ", " + addition + "}")
    with pytest.raises(BundleError, match=r"^manifest.json: (JSON nested deeper|not readable JSON)"):
        Bundle.load(bundle)


# ----------------------------------------------------------------------------- 4. exit 2 with one line, not 1


@pytest.mark.parametrize("content", ["[" * 5000 + "]" * 5000, "[[1, 2, 3, " + "4" * 5000 + "]]",
                                     "[[1, 2, 3, 1" + "0" * 400 + "]]"])
@pytest.mark.parametrize("option", ["boxes", "K"])
def test_hostile_numbers_and_nesting_exit_2(scene: Path, cli, no_model, content: str, option: str) -> None:
    path = scene / "hostile.json"
    path.write_text(content if option == "boxes" else content.replace("[[1, 2, 3, ", '{"fx": 1, "fy": 1, "cx": 1, '
                                                                     '"cy": ').replace("]]", "}"))
    code, stdout, stderr = cli(*predict_args(scene, Path("u"), **{option: path}))
    one_line_error(code, stdout, stderr, "hostile.json: ")


def test_output_folder_problems_are_refused_before_the_model(scene: Path, cli, no_model,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    (scene / "afile").write_text("x")
    one_line_error(*cli(*predict_args(scene, Path("u"), out=scene / "afile" / "out.json")),
                   f"--out {scene / 'afile' / 'out.json'}: cannot write: {scene / 'afile'} is a file, not a folder")
    locked = scene / "locked"
    locked.mkdir()
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if Path(p) == locked else real(p, mode))
    one_line_error(*cli(*predict_args(scene, Path("u"), viz=locked / "v.png")),
                   f"--viz {locked / 'v.png'}: cannot write: the folder {locked} is not writable")


def test_a_full_disk_names_the_users_path(scene: Path, tiny_bundle: Path, cli, monkeypatch: pytest.MonkeyPatch
                                          ) -> None:
    def full(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    out = scene / "res" / "out.json"
    code, stdout, stderr = cli(*predict_args(scene, tiny_bundle, out=out))
    assert (code, stdout, stderr) == (2, "", f"error: {out}: cannot write (No space left on device)\n")
    assert list((scene / "res").iterdir()) == []  # no temporary file left


# ---------------------------------------------------------------------------------- 5. implausible values


@pytest.mark.parametrize(("changes", "message"), [
    (dict(depth=1e300), "--depth: depth must be finite and in (0.001, 10000) metres, got 1e+300"),
    (dict(depth=1e-300), "--depth: depth must be finite and in (0.001, 10000) metres, got 1e-300"),
    (dict(K=None, intrinsics="0.001,0.001,160,120"), "--intrinsics: fx=0.001 px is implausible for a 320x240 image"),
    (dict(K=None, intrinsics="400,400,5000,120"), "--intrinsics: cx=5000 px is implausible for a 320x240 image"),
    (dict(K=None, fov=0.0001), "--fov: fx=1.83346e+08 px is implausible"),
    (dict(K="fxtrue"), "fxtrue.json: fx: expected a number, got true"),
    (dict(K="Ktrue"), "Ktrue.json: expected a number, got true"),
    (dict(boxes="deep1e300"), "deep1e300.json: box 0: depth must be finite and in (0.001, 10000) metres, got 1e+300"),
])
def test_implausible_values_are_refused(scene: Path, cli, no_model, changes: dict, message: str) -> None:
    (scene / "fxtrue.json").write_text('{"fx": true, "fy": 400, "cx": 160, "cy": 120}')
    (scene / "Ktrue.json").write_text("[[true, 0, 160], [0, 400, 120], [0, 0, 1]]")
    (scene / "deep1e300.json").write_text('[{"bbox": [1, 2, 30, 40], "depth": 1e300}]')
    changes = {k: scene / f"{v}.json" if k in ("K", "boxes") and isinstance(v, str) else v for k, v in changes.items()}
    one_line_error(*cli(*predict_args(scene, Path("u"), **changes)), message)


# ----------------------------------------------------------------------------------------- 6. one-line messages


@pytest.mark.parametrize("option", ["--samples", "--seed", "--depth", "--steps", "--threads"])
def test_non_numeric_option_values_give_one_line(scene: Path, cli, no_model, option: str) -> None:
    code, stdout, stderr = cli(*predict_args(scene, Path("u")), option, "abc")
    one_line_error(code, stdout, stderr, f"Invalid value for '{option}'")
    assert "catfree3d predict --help" in stderr


def test_onnxruntime_failures_print_one_line(tiny_bundle: Path, tmp_path: Path) -> None:
    """A re-hashed graph that onnxruntime cannot load: one line from catfree3d, nothing from onnxruntime's log."""
    onnx = pytest.importorskip("onnx")
    bundle = Path(shutil.copytree(tiny_bundle, tmp_path / "b"))
    model = onnx.load(str(bundle / "denoise_step.onnx"))
    model.graph.node.append(onnx.helper.make_node("NoSuchOp", [model.graph.input[0].name], ["junk"]))
    _rewrite(bundle, "denoise_step.onnx", model.SerializeToString())
    rng = np.random.default_rng(0)
    cv2.imwrite(str(tmp_path / "im.png"), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    (tmp_path / "boxes.json").write_text(json.dumps([[10, 10, 50, 60]]))
    code = "import sys; from catfree3d.cli import main; sys.argv = ['catfree3d'] + sys.argv[1:]; main()"
    run = subprocess.run([sys.executable, "-c", code, "predict", str(tmp_path / "im.png"), "--boxes",
                          str(tmp_path / "boxes.json"), "--depth", "2", "--bundle", str(bundle)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and run.stdout == ""
    assert run.stderr.count("\n") == 1 and run.stderr.startswith("error: denoise_step.onnx: onnxruntime cannot load it")


def test_a_successful_run_raises_no_warning(scene: Path, tiny_bundle: Path, cli) -> None:
    """Extreme but accepted values (depth near both ends, focal lengths at the limits) run warning-free."""
    boxes = [{"bbox": [0, 0, 319, 239], "depth": 9999.0}, {"bbox": [100, 100, 101, 101], "depth": 0.0011}]
    (scene / "extreme.json").write_text(json.dumps(boxes))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for intrinsics in ("3.2,3.2,-320,-240", "32000,32000,640,480"):
            code, stdout, stderr = cli(*predict_args(scene, tiny_bundle, boxes=scene / "extreme.json", K=None,
                                                     intrinsics=intrinsics))
            notes = [line for line in stderr.splitlines() if not line.startswith("note: ")]
            assert (code, notes) == (0, []), stderr  # only notes (here: outside the training range)
            assert all(v is not None for b in json.loads(stdout)["boxes"] for v in np.ravel(b["bbox3D_cam"]))


# ------------------------------------------------------------------------------------------------- 7. batches


def test_a_bad_image_anywhere_stops_the_batch_before_the_first_output(scene: Path, cli, no_model) -> None:
    photos, boxes = _batch(scene)
    (photos / "c.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    (boxes / "c.json").write_text(json.dumps(BOXES))
    code, stdout, stderr = cli(*predict_args(scene, Path("u"), image=photos, boxes=boxes, out=scene / "res"))
    one_line_error(code, stdout, stderr, "c.png: not a decodable image")
    assert not (scene / "res").exists()
    (photos / "c.png").unlink()
    (boxes / "b.json").write_text(json.dumps([[1, 1, 999, 2]] + [[5, 5, 1, 1]]))
    one_line_error(*cli(*predict_args(scene, Path("u"), image=photos, boxes=boxes, out=scene / "res")),
                   "b.json: box 1: x2 (1.0) <= x1 (5.0)")


def _truncated_png(path: Path) -> None:
    """A PNG whose header is fine and whose pixel data is cut off (only decoding finds it)."""
    rng = np.random.default_rng(1)
    ok, data = cv2.imencode(".png", rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    path.write_bytes(data.tobytes()[: len(data) // 2])


def test_a_batch_that_fails_while_decoding_keeps_finished_results(scene: Path, tiny_bundle: Path, cli) -> None:
    photos, boxes = _batch(scene)
    _truncated_png(photos / "c.png")
    (boxes / "c.json").write_text(json.dumps(BOXES))
    code, _, stderr = cli(*predict_args(scene, tiny_bundle, image=photos, boxes=boxes, jsonl=True,
                                        out=scene / "all.jsonl"))
    assert code == 2 and "c.png" in stderr and "(2 of 3 images done; the 2 finished results are written" in stderr
    lines = [json.loads(line) for line in (scene / "all.jsonl").read_text().splitlines()]
    assert [Path(d["image"]).name for d in lines] == ["a.png", "b.png"]
    code, _, stderr = cli(*predict_args(scene, tiny_bundle, image=photos, boxes=boxes, out=scene / "res"))
    assert code == 2 and "rerun with --resume" in stderr
    assert sorted(p.name for p in (scene / "res").iterdir()) == ["a.json", "b.json"]


def test_resume_skips_complete_outputs(scene: Path, tiny_bundle: Path, cli, monkeypatch: pytest.MonkeyPatch) -> None:
    photos, boxes = _batch(scene)
    args = predict_args(scene, tiny_bundle, image=photos, boxes=boxes, out=scene / "res")
    assert cli(*args)[0] == 0
    first = {p.name: p.read_bytes() for p in (scene / "res").iterdir()}
    (scene / "res" / "b.json").unlink()
    calls = []
    original = catfree3d.detector.Detector3D.predict
    monkeypatch.setattr(catfree3d.detector.Detector3D, "predict",
                        lambda self, image, *a, **k: calls.append(1) or original(self, image, *a, **k))
    assert cli(*args, "--resume")[0] == 0
    assert len(calls) == 1 and {p.name: p.read_bytes() for p in (scene / "res").iterdir()} == first
    (scene / "res" / "a.json").write_text('{"image": "somewhere/else.png", "boxes": []}')  # not this image's
    assert cli(*args, "--resume")[0] == 0 and len(calls) == 2
    assert (scene / "res" / "a.json").read_bytes() == first["a.json"]
    one_line_error(*cli(*predict_args(scene, tiny_bundle), "--resume"), "--resume: only for many images")


def test_a_second_process_on_the_same_folder_is_refused(scene: Path, tiny_bundle: Path, cli) -> None:
    photos, boxes = _batch(scene)
    res = scene / "res"
    res.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (res / ".catfree3d.lock").write_text(f"{holder.pid}\n")
        one_line_error(*cli(*predict_args(scene, tiny_bundle, image=photos, boxes=boxes, out=res)),
                       f"another catfree3d process (pid {holder.pid}) is writing to this folder")
    finally:
        holder.kill()
        holder.wait()
    # the holder is gone: its lock is stale and taken over, and released at the end
    assert cli(*predict_args(scene, tiny_bundle, image=photos, boxes=boxes, out=res))[0] == 0
    assert sorted(p.name for p in res.iterdir()) == ["a.json", "b.json"]


# --------------------------------------------------------------------------------------------- 8. Python API


@pytest.fixture(scope="module")
def detector(tiny_bundle: Path) -> catfree3d.detector.Detector3D:
    return catfree3d.detector.Detector3D(tiny_bundle)


@pytest.mark.parametrize("image", [[[1, 2, 3]], None, 7, b"\x89PNG"])
def test_api_image_of_a_wrong_type_is_a_type_error(detector, image: object) -> None:
    with pytest.raises(TypeError, match=r"^image: expected a file path \(str or os.PathLike\) or an \(H, W, 3\) uint8"):
        detector.predict(image, [[1, 1, 10, 10]], 2.0)


def test_api_bundle_of_a_wrong_type_is_a_type_error() -> None:
    with pytest.raises(TypeError, match=r"^bundle: expected a folder path"):
        catfree3d.detector.Detector3D(bundle=123)


@pytest.mark.parametrize(("boxes", "depth", "message"), [
    ([["1", 1, 10, 10]], 2.0, 'boxes: expected a number, got "1"'),
    ([[True, 1, 10, 10]], 2.0, "boxes: expected a number, got true"),
    ([[1 + 2j, 1, 10, 10]], 2.0, "boxes: expected a number, got complex"),
    (np.array([[1, 1, 10, 10]], dtype=complex), 2.0, "boxes: expected real numbers, got an array of dtype complex128"),
    (np.ones((1, 4), dtype=bool), 2.0, "boxes: expected real numbers, got an array of dtype bool"),
    ([[1, 1, 10, 10]], "2", 'depth: expected a number, got "2"'),
    ([[1, 1, 10, 10]], True, "depth: expected a number, got true"),
    ([[1, 1, 10, 10]], [2 + 0j], "depth: expected a number, got complex"),
    ([[1, 1, 10, 10]], 1e300, "depth: depth must be finite and in (0.001, 10000) metres"),
    (np.ones((1001, 4)) * [0, 0, 5, 5], 2.0, "boxes: 1001 boxes, more than the limit of 1000"),
])
def test_api_validates_like_the_cli(detector, boxes: object, depth: object, message: str) -> None:
    image = np.zeros((48, 64, 3), np.uint8)
    with pytest.raises(InputError) as exc:
        detector.predict(image, boxes, depth)
    assert message in str(exc.value)
    assert isinstance(exc.value, ValueError)


def test_api_intrinsics_and_sampling_limits(detector) -> None:
    image = np.zeros((48, 64, 3), np.uint8)
    with pytest.raises(InputError, match="K: fx=0.001 px is implausible for a 64x48 image"):
        detector.predict(image, [[1, 1, 10, 10]], 2.0, K=[[1e-3, 0, 32], [0, 1e-3, 24], [0, 0, 1]])
    with pytest.raises(InputError, match="samples: must be in 1..256, got 1000000"):
        detector.predict(image, [[1, 1, 10, 10]], 2.0, samples=1_000_000)
    with pytest.raises(InputError, match="samples: must be an integer, got 2.5"):
        detector.predict(image, [[1, 1, 10, 10]], 2.0, samples=2.5)


# --------------------------------------------------------------------------------------------------- 9. EXIF


def _jpeg_with_orientation(path: Path, rgb: np.ndarray, orientation: int) -> None:
    from PIL import Image

    exif = Image.Exif()
    exif[0x0112] = orientation
    Image.fromarray(rgb).save(path, quality=95, exif=exif.tobytes())


def test_exif_orientation_is_ignored_by_default_and_applied_on_request(scene: Path, tiny_bundle: Path, cli) -> None:
    rng = np.random.default_rng(2)
    _jpeg_with_orientation(scene / "rot.jpg", rng.integers(0, 256, (300, 512, 3), dtype=np.uint8), 6)
    (scene / "wide.json").write_text(json.dumps([[400, 20, 500, 120]]))  # outside a 300 px wide upright frame
    code, stdout, stderr = cli(*predict_args(scene, tiny_bundle, image=scene / "rot.jpg", boxes=scene / "wide.json",
                                             K=None))
    assert code == 0 and json.loads(stdout)["image_size"] == [512, 300]
    assert stderr.startswith(f"note: {scene / 'rot.jpg'}: EXIF orientation 6 ignored: boxes and K are in the stored "
                             "512x300 pixel frame")
    code, stdout, stderr = cli(*predict_args(scene, tiny_bundle, image=scene / "rot.jpg", boxes=scene / "wide.json",
                                             K=None, exif_orientation="apply"))
    one_line_error(code, stdout, stderr, "wide.json: box 0: [400.0, 20.0, 500.0, 120.0] lies entirely outside the "
                                         "300x512 image")
    (scene / "tall.json").write_text(json.dumps([[20, 400, 120, 500]]))
    code, stdout, stderr = cli(*predict_args(scene, tiny_bundle, image=scene / "rot.jpg", boxes=scene / "tall.json",
                                             K=None, exif_orientation="apply"))
    assert code == 0 and json.loads(stdout)["image_size"] == [300, 512] and "EXIF" not in stderr
    one_line_error(*cli(*predict_args(scene, tiny_bundle, exif_orientation="rotate")),
                   "--exif-orientation: expected ignore or apply, got 'rotate'")


@pytest.mark.parametrize("orientation", range(1, 9))
def test_orientation_turns_pixels_as_opencv_displays_them(tmp_path: Path, orientation: int) -> None:
    rng = np.random.default_rng(orientation)
    _jpeg_with_orientation(tmp_path / "o.jpg", rng.integers(0, 256, (6, 10, 3), dtype=np.uint8), orientation)
    stored = catfree3d.inputs.load_image(tmp_path / "o.jpg")
    upright = catfree3d.inputs.load_image(tmp_path / "o.jpg", exif_orientation="apply")
    assert stored.shape == (6, 10, 3)
    opencv = cv2.imread(str(tmp_path / "o.jpg"))[:, :, ::-1]  # cv2.imread applies the EXIF orientation itself
    assert np.array_equal(upright, opencv)
    assert np.array_equal(orient(stored, orientation), upright)


# --------------------------------------------------------------------------------------------------- 10. minor


def test_stale_temporary_files_are_removed_and_live_ones_kept(scene: Path, tiny_bundle: Path, cli) -> None:
    res = scene / "res"
    res.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = res / f".out.json.{dead.pid}-0123456789ab.tmp"
    live = res / f".out.json.{os.getpid()}-0123456789ab.tmp"
    stale.write_text("half")
    live.write_text("being written")
    assert cli(*predict_args(scene, tiny_bundle, out=res / "out.json"))[0] == 0
    assert sorted(p.name for p in res.iterdir()) == sorted([live.name, "out.json"])


def test_threads_beyond_the_cpus_are_refused(scene: Path, tiny_bundle: Path, cli) -> None:
    from catfree3d.runtime.sessions import available_cpus

    one_line_error(*cli(*predict_args(scene, tiny_bundle, threads=available_cpus() + 1)),
                   f"threads={available_cpus() + 1}: more than the {available_cpus()} CPUs this process may use")
