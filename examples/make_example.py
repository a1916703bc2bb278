"""Rebuild the shipped example from our own synthetic engine: ``python examples/make_example.py``.

Renders the test-split scene ``SCENE`` of ``catfree3d synth --seed SEED --size 512 --split test`` (rendering is
deterministic per seed and image index for one version of the engine; a changed engine renders another scene)
and writes, next to this file:

- ``scene.jpg``: the 512 x 512 image;
- ``boxes.json``: the prompts a user would bring: per object its tight 2D box (pixels, 0.1 px), the depth of its
  3D centre (metres, rounded to the centimetre) and its category name as the label;
- ``K.json``: the 3x3 intrinsics;
- ``scene_gt.json``: the ground truth as an Omni3D file (one image, ``file_path`` ``scene.jpg``), to compare with
  the predictions; it is also a valid ``--boxes`` file (boxes, depths and K taken from it).
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import tempfile
from pathlib import Path

from catfree3d.atomic import write_text_atomic
from catfree3d.cli import app

#: The scene: seed and image index of `catfree3d synth --split test --size 512`.
SEED = 11
SCENE = 6
HERE = Path(__file__).resolve().parent


def main() -> None:
    """Render the scene and write the four example files."""
    with tempfile.TemporaryDirectory() as tmp:
        args = ["synth", "--out", tmp, "--images", str(SCENE + 1), "--seed", str(SEED), "--size", "512",
                "--split", "test"]
        with contextlib.redirect_stdout(io.StringIO()):
            app(args, standalone_mode=False)
        data = json.loads((Path(tmp) / "test.json").read_text())
        image = next(im for im in data["images"] if im["id"] == SCENE)
        anns = [a for a in data["annotations"] if a["image_id"] == SCENE]
        shutil.copyfile(Path(tmp) / image["file_path"], HERE / "scene.jpg")

    boxes = [
        {"bbox": [round(v, 1) for v in a["bbox2D_tight"]], "depth": round(a["depth"], 2), "label": a["category_name"]}
        for a in anns
    ]
    write_text_atomic(HERE / "boxes.json", "[\n" + ",\n".join("  " + json.dumps(b) for b in boxes) + "\n]\n")
    write_text_atomic(HERE / "K.json", "[\n" + ",\n".join("  " + json.dumps(row) for row in image["K"]) + "\n]\n")
    used = {a["category_id"] for a in anns}
    gt = {
        "info": {**data["info"], "images": 1, "scene": SCENE},
        "images": [{**{k: v for k, v in image.items() if k != "depth_path"}, "file_path": "scene.jpg"}],
        "categories": [c for c in data["categories"] if c["id"] in used],
        "annotations": anns,
    }
    write_text_atomic(HERE / "scene_gt.json", json.dumps(gt, indent=1) + "\n")


if __name__ == "__main__":
    main()
