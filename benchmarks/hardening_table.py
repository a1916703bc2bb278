"""The hardening table: the worst careless or hostile inputs, each run as a new user would run them.

Every case runs the installed ``catfree3d`` command (the one on PATH, e.g. after ``pip install .``) in a fresh
process on the shipped bundle and prints one Markdown row: the case, the exit code, the first line of stderr
(temporary paths shortened to ``$T``) and the process's peak RSS (``os.wait4``)::

    python benchmarks/hardening_table.py

The external-data case needs the ``onnx`` package (the ``train`` extra) to write such a graph; without it the row
says so.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import zlib
from pathlib import Path

import cv2
import numpy as np

from catfree3d.inputs import MAX_BOXES, MAX_IMAGE_PIXELS, MAX_PROPOSALS
from catfree3d.runtime.bundle import default_bundle_path, sha256_file

W, H = 640, 480
K = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]
BOXES = [{"bbox": [100, 120, 260, 300], "depth": 3.0, "label": "chair"}, {"bbox": [300, 150, 520, 400], "depth": 4.5}]


def png_header(width: int, height: int, bit_depth: int = 8, color_type: int = 2) -> bytes:
    """A PNG whose header claims ``width`` x ``height`` pixels and holds no pixel data."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, color_type, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b"")


def rehash(bundle: Path, name: str) -> None:
    """Record a changed bundle file's size and sha256 in its manifest (a consistent, re-hashed bundle)."""
    manifest = json.loads((bundle / "manifest.json").read_text())
    manifest["files"][name] = {"sha256": sha256_file(bundle / name), "size": (bundle / name).stat().st_size}
    (bundle / "manifest.json").write_text(json.dumps(manifest))


def make_inputs(t: Path) -> None:
    """The files the cases use, in the folder ``t``."""
    rng = np.random.default_rng(0)
    cv2.imwrite(str(t / "im.png"), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    (t / "boxes.json").write_text(json.dumps(BOXES))
    (t / "K.json").write_text(json.dumps(K))
    for folder in ("photos", "boxes"):
        (t / folder).mkdir()
    for stem in ("a", "b", "c"):
        shutil.copy(t / "im.png", t / "photos" / f"{stem}.png")
        (t / "boxes" / f"{stem}.json").write_text(json.dumps(BOXES))
    (t / "bad_batch").mkdir()
    for stem in ("a", "b"):
        shutil.copy(t / "im.png", t / "bad_batch" / f"{stem}.png")
    (t / "bad_batch" / "c.png").write_bytes(b"\x89PNG\r\n\x1a\n not a png")
    xy = rng.uniform(0, 500, (10_000, 2)).round(1)
    (t / "10k.json").write_text(json.dumps(np.concatenate([xy, xy + 60], axis=1).tolist()))
    (t / "bomb.png").write_bytes(png_header(46_000, 46_000))
    cv2.imwrite(str(t / "depth_wrong.png"), np.full((5000, 6000), 3000, np.uint16))
    header = "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000, 1000000), }"
    (t / "huge.npy").write_bytes(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header) + 1) + header.encode() + b"\n")
    (t / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    (t / "digits.json").write_text("[[1, 2, 3, " + "4" * 5000 + "]]")
    (t / "K_1e400.json").write_text('{"fx": 1' + "0" * 400 + ', "fy": 500, "cx": 320, "cy": 240}')
    (t / "K_fx_tiny.json").write_text('{"fx": 0.001, "fy": 0.001, "cx": 320, "cy": 240}')
    (t / "K_fx_true.json").write_text('{"fx": true, "fy": 500, "cx": 320, "cy": 240}')
    (t / "depth_1e300.json").write_text('[{"bbox": [100, 120, 260, 300], "depth": 1e300}]')
    (t / "afile").write_text("x")
    side = int(MAX_IMAGE_PIXELS ** 0.5)
    cv2.imwrite(str(t / "50mp.png"), np.full((side, side, 3), 90, np.uint8))
    xy = rng.uniform(0, side - 400, (MAX_BOXES, 2))
    (t / "1000.json").write_text(json.dumps(np.concatenate([xy, xy + 300], axis=1).round(1).tolist()))
    from PIL import Image

    exif = Image.Exif()
    exif[0x0112] = 6
    Image.fromarray(rng.integers(0, 256, (300, 512, 3), dtype=np.uint8)).save(t / "rot6.jpg", exif=exif.tobytes())
    (t / "raw_boxes.json").write_text(json.dumps([[400, 20, 500, 120]]))  # in the stored 512x300 frame
    spec_bundle = Path(shutil.copytree(default_bundle_path(), t / "bundle_spec"))
    spec = json.loads((spec_bundle / "spec.json").read_text())
    spec["image"]["input_long_side"] = 32768
    (spec_bundle / "spec.json").write_text(json.dumps(spec))
    rehash(spec_bundle, "spec.json")
    deep_bundle = Path(shutil.copytree(default_bundle_path(), t / "bundle_deep"))
    text = (deep_bundle / "manifest.json").read_text().rstrip()
    (deep_bundle / "manifest.json").write_text(text[:-1] + ', "x": ' + "[" * 50_000 + "]" * 50_000 + "}")
    try:
        import onnx
    except ImportError:
        return
    ext_bundle = Path(shutil.copytree(default_bundle_path(), t / "bundle_external"))
    model = onnx.load(str(ext_bundle / "denoise_step.onnx"))
    onnx.save_model(model, str(ext_bundle / "denoise_step.onnx"), save_as_external_data=True,
                    all_tensors_to_one_file=True, location="weights.data", size_threshold=1024)
    rehash(ext_bundle, "denoise_step.onnx")


def cases(t: Path) -> list[tuple[str, list[str]]]:
    """(case, arguments after ``catfree3d``)."""
    base = ["predict", str(t / "im.png"), "--boxes", str(t / "boxes.json"), "--K", str(t / "K.json")]
    batch = ["predict", str(t / "photos"), "--boxes", str(t / "boxes"), "--K", str(t / "K.json")]
    bad = [
        ("--out equal to the --boxes file", base + ["--out", str(t / "boxes.json")]),
        ("--out equal to the K file", base + ["--out", str(t / "K.json")]),
        ("--out equal to the image", base + ["--out", str(t / "im.png")]),
        ("--viz equal to the image", base + ["--viz", str(t / "im.png")]),
        ("batch --viz over the input folder", batch + ["--out", str(t / "res"), "--viz", str(t / "photos")]),
        ("batch --out over the boxes folder", batch + ["--out", str(t / "boxes")]),
        ("10,000 boxes (a 1 MB file)", base[:2] + ["--boxes", str(t / "10k.json"), "--depth", "3"]),
        ("--samples 1000000", base + ["--samples", "1000000"]),
        ("PNG header of 46000x46000 pixels (bomb)", ["predict", str(t / "bomb.png")] + base[2:]),
        ("16-bit depth PNG of the wrong size (6000x5000)",
         base[:2] + ["--boxes", str(t / "raw_boxes.json"), "--depth-map", str(t / "depth_wrong.png")]),
        (".npy header asking for 7.28 TiB", base[:2] + ["--boxes", str(t / "raw_boxes.json"), "--depth-map",
                                                         str(t / "huge.npy")]),
        ("/dev/zero as the image", ["predict", "/dev/zero"] + base[2:]),
        ("/dev/zero as the boxes", base[:2] + ["--boxes", "/dev/zero"]),
        ("spec input_long_side 32768 (re-hashed bundle)", base + ["--bundle", str(t / "bundle_spec")]),
        ("graph with external data (re-hashed bundle)", base + ["--bundle", str(t / "bundle_external")]),
        ("manifest nested 50,000 deep", base + ["--bundle", str(t / "bundle_deep")]),
        ("boxes nested 100,000 deep", base[:2] + ["--boxes", str(t / "deep.json"), "--depth", "3"]),
        ("integer of 5,000 digits in boxes", base[:2] + ["--boxes", str(t / "digits.json"), "--depth", "3"]),
        ("1e400-sized integer fx in K", base[:4] + ["--K", str(t / "K_1e400.json")]),
        ("--out under a path that is a file", base + ["--out", str(t / "afile" / "out.json")]),
        ("--out /dev/full (a device)", base + ["--out", "/dev/full"]),
        ("--depth 1e300", base[:2] + ["--boxes", str(t / "raw_boxes.json"), "--depth", "1e300"]),
        ("--depth 1e-300", base[:2] + ["--boxes", str(t / "raw_boxes.json"), "--depth", "1e-300"]),
        ("depth 1e300 in boxes.json", base[:2] + ["--boxes", str(t / "depth_1e300.json")]),
        ("fx = 1e-3", base[:4] + ["--K", str(t / "K_fx_tiny.json")]),
        ('"fx": true', base[:4] + ["--K", str(t / "K_fx_true.json")]),
        ("--samples abc", base + ["--samples", "abc"]),
        ("--seed abc", base + ["--seed", "abc"]),
        ("--depth abc", base + ["--depth", "abc"]),
        ("bad 3rd image of a batch", ["predict", str(t / "bad_batch"), "--boxes", str(t / "boxes.json"),
                                      "--out", str(t / "res_bad")]),
        ("--threads 64", base + ["--threads", "64"]),
        ("largest accepted: 50 MP image (a 0.1 MB PNG), 1,000 boxes x 20 samples",
         ["predict", str(t / "50mp.png"), "--boxes", str(t / "1000.json"), "--depth", "3", "--samples",
          str(MAX_PROPOSALS // MAX_BOXES), "--out", str(t / "largest.json")]),
        ("EXIF orientation 6, boxes in the stored frame", ["predict", str(t / "rot6.jpg"), "--boxes",
                                                           str(t / "raw_boxes.json"), "--depth", "3"]),
    ]
    return bad


#: A small process that runs the command and writes its peak RSS (KiB) to argv[1]. Linux starts a child's peak RSS
#: at its parent's RSS at fork time, so the command is launched from this small process, not from this script.
LAUNCHER = ("import os, subprocess, sys; p = subprocess.Popen(sys.argv[2:]); _, status, usage = os.wait4(p.pid, 0); "
            "open(sys.argv[1], 'w').write(str(usage.ru_maxrss)); sys.exit(os.waitstatus_to_exitcode(status))")


def run(args: list[str], exe: str, t: Path) -> tuple[int, str, float]:
    """(exit code, stderr's first line with ``t`` shortened to $T, peak RSS MB) of ``catfree3d *args``."""
    env = {k: v for k, v in os.environ.items() if k != "CATFREE3D_DEBUG"}
    rss_file = t / "rss.txt"
    proc = subprocess.run([sys.executable, "-c", LAUNCHER, str(rss_file), exe, *args], stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, env=env)
    lines = proc.stderr.decode(errors="replace").strip().splitlines()
    first = (lines[0] if lines else "").replace(str(t), "$T")
    more = f" (+{len(lines) - 1} lines)" if len(lines) > 1 else ""
    return proc.returncode, first + more, int(rss_file.read_text()) / 1024


def main() -> None:
    exe = shutil.which("catfree3d")
    if exe is None:
        sys.exit("catfree3d is not on PATH: pip install . first")
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        make_inputs(t)
        print("| case | exit | message | peak RSS (MB) |")
        print("|---|---|---|---|")
        for name, args in cases(t):
            if "bundle_external" in " ".join(args) and not (t / "bundle_external").is_dir():
                print(f"| {name} | - | skipped: needs the onnx package to write the graph | - |")
                continue
            code, message, peak = run(args, exe, t)
            if "res_bad" in " ".join(args):
                written = len(list((t / "res_bad").glob("*.json"))) if (t / "res_bad").is_dir() else 0
                message += f" [outputs written: {written}]"
            print(f"| {name} | {code} | `{message.replace('|', '/')}` | {peak:.0f} |")


if __name__ == "__main__":
    main()
