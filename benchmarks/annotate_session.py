"""An annotation session with `catfree3d annotate`, measured as a user would work: key presses in Chromium.

A scripted annotator who can see the ground truth (an upper bound on what a careful person reaches, and a lower
bound on the presses they need) labels every object of the shipped example and of a few synthetic test images.
At each step it tries every allowed key on a copy of the object's state (the server's own edit functions),
presses the one that raises IoU3D to the ground truth the most in the real page (headless Chromium, Selenium)
and reads the label back from the labels file the page saved. It stops when no key helps, or as said below.

- (a) **depth and turn only**: depth keys (x1.01, x1.1 and back) and the 90 deg turn; until no key helps.
  Reported: IoU3D of the model's first box and IoU3D reached, per object.
- (b) **with the nudges** (yaw 5 deg, each dimension x1.05, the alternatives): presses until IoU3D >= 0.7.
- (c) **nine-DoF editing** (what the paper compares with), the same annotator and step sizes: a default cuboid
  (1 m cube, camera-aligned, centred on the 2D box's ray at the starting depth) moved along camera x / y / z by
  1% or 10% of its depth, rotated about each of its axes by 5 deg or turned 90 deg, each dimension x1.05:
  presses until IoU3D >= 0.7. Simulated in Python: the page has no nine-DoF editor.

Starting depths: the example's boxes.json depths; for the synthetic images (``catfree3d synth --images N
--split test --seed S --size 384``) the depth map (``--depth-map``, the median surface depth in the box's
centre: in front of the object's centre, as an RGB-D sensor gives), with the ground truth's 2D boxes and K.
Objects: those the evaluation keeps (not ignored). Prints one JSON object (per-object rows and summaries).
Usage: ``python benchmarks/annotate_session.py [--images 5] [--seed 3000] [--out result.json]``.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TARGET = 0.7
CAP = {"a": 60, "b": 100, "c": 400}

# (op, value, keys): the page's key for each action (keys: a Selenium key sequence; "shift+" holds Shift)
DEPTH_TURN = [("depth", "fine+", "ARROW_UP"), ("depth", "fine-", "ARROW_DOWN"), ("depth", "coarse+", "shift+ARROW_UP"),
              ("depth", "coarse-", "shift+ARROW_DOWN"), ("turn", 1, "t"), ("turn", -1, "T")]
NUDGES = DEPTH_TURN + [("yaw", 1, "e"), ("yaw", -1, "q"), ("alt", 1, "c"), ("alt", -1, "C")] + [
    ("dim", {"axis": a, "steps": s}, a if s > 0 else a.upper()) for a in "whl" for s in (1, -1)]


def _iou(a: object, b: np.ndarray) -> float:
    from catfree3d.metrics import iou_3d

    return float(iou_3d(np.asarray(a, dtype=np.float64)[None], b[None])[0])


def _depth_value(o, how: str) -> float:  # noqa: ANN001
    from catfree3d.annotate.edits import DEPTH_COARSE_STEP, DEPTH_STEP

    factor = DEPTH_STEP if how.startswith("fine") else DEPTH_COARSE_STEP
    return round(o.depth * (factor if how.endswith("+") else 1.0 / factor), 6)


def _trial(session, index: int, o, op: str, value: object) -> float | None:  # noqa: ANN001
    """The corners of the object's label after one edit, computed on a copy (None if the edit is refused)."""
    from catfree3d.annotate.ops import EDIT_OPS
    from catfree3d.errors import InputError

    trial = copy.deepcopy(o)
    try:
        EDIT_OPS[op](session, session.images[index], trial, _depth_value(o, value) if op == "depth" else value)
    except InputError:
        return None
    return np.asarray(session.box(index, trial)["bbox3D_cam"])


def _press(driver, keys: str) -> None:  # noqa: ANN001
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    from catfree3d.annotate.browser import wait_idle

    body = driver.find_element(By.TAG_NAME, "body")
    shift = keys.startswith("shift+")
    key = keys.removeprefix("shift+")
    key = getattr(Keys, key) if key.isupper() and len(key) > 1 else key
    chain = ActionChains(driver)
    if shift:
        chain = chain.key_down(Keys.SHIFT)
    chain = chain.send_keys_to_element(body, key)
    if shift:
        chain = chain.key_up(Keys.SHIFT)
    chain.perform()
    wait_idle(driver)


def _annotate(driver, session, out: Path, index: int, obj_id: int, gt: np.ndarray, actions: list,  # noqa: ANN001
              target: float | None, cap: int) -> dict:
    """Greedy presses for one object in the page; the IoU3D read back from the saved labels after each press."""
    from selenium.webdriver.common.by import By

    from catfree3d.annotate.browser import wait_idle

    driver.find_element(By.CSS_SELECTOR, f'#objects tr[data-id="{obj_id}"]').click()
    wait_idle(driver)
    assert driver.execute_script("return window.cf3d.selected") == obj_id
    o = session.obj(index, obj_id)
    start = current = _iou(session.box(index, o)["bbox3D_cam"], gt)
    presses = 0
    while presses < cap and not (target is not None and current >= target):
        scored = [(_iou(c, gt), op, value, keys) for op, value, keys in actions
                  if (c := _trial(session, index, o, op, value)) is not None]
        best = max(scored, key=lambda s: s[0])
        if best[0] <= current + 1e-4:
            break
        _press(driver, best[3])
        presses += 1
        o = session.obj(index, obj_id)
        saved = json.loads(out.read_text())
        label = next(a for a in saved["annotations"] if a["id"] == obj_id)
        current = _iou(label["bbox3D_cam"], gt)
        if abs(current - best[0]) > 1e-3:
            raise RuntimeError(f"object {obj_id}: the page saved IoU {current:.4f}, the trial gave {best[0]:.4f}")
    return {"iou_start": round(start, 4), "iou": round(current, 4), "presses": presses,
            "reached": target is not None and current >= target}


def _nine_dof(gt: np.ndarray, bbox: list[float], depth: float, K: np.ndarray) -> dict:
    """Greedy nine-DoF editing from a default cuboid, same step sizes (see the module docstring)."""
    from catfree3d.annotate.edits import DEPTH_COARSE_STEP, DEPTH_STEP, DIM_STEP, YAW_STEP_DEG
    from catfree3d.metrics import iou_3d
    from catfree3d.runtime.geometry import box_corners

    def rot(axis: int, deg: float) -> np.ndarray:
        a = math.radians(deg)
        c, s = math.cos(a), math.sin(a)
        i, j = [k for k in range(3) if k != axis]
        R = np.eye(3)
        R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
        return R

    uv = np.array([(bbox[0] + bbox[2]) / 2, (bbox[1] + bbox[3]) / 2, 1.0])
    center, dims, R = depth * np.linalg.solve(K, uv), np.ones(3), np.eye(3)
    moves = [("t", k, f * (DEPTH_STEP - 1)) for k in range(3) for f in (1, -1)] + \
            [("t", k, f * (DEPTH_COARSE_STEP - 1)) for k in range(3) for f in (1, -1)] + \
            [("r", k, f * YAW_STEP_DEG) for k in range(3) for f in (1, -1)] + [("r", 1, 90.0), ("r", 1, -90.0)] + \
            [("d", k, f) for k in range(3) for f in (1, -1)]

    def apply(state: tuple, move: tuple) -> tuple:
        c, d, r = state
        kind, k, v = move
        if kind == "t":
            c = c.copy()
            c[k] += v * c[2]
        elif kind == "r":
            r = r @ rot(k, v)
        else:
            d = d.copy()
            d[k] *= DIM_STEP ** v
        return c, d, r

    state = (center, dims, R)
    current = float(iou_3d(box_corners(*state)[None], gt[None])[0])
    presses = 0
    while presses < CAP["c"] and current < TARGET:
        trials = [apply(state, m) for m in moves]
        ious = iou_3d(np.stack([box_corners(*t) for t in trials]), np.repeat(gt[None], len(trials), axis=0))
        k = int(np.argmax(ious))
        if ious[k] <= current + 1e-4:
            break
        state, current, presses = trials[k], float(ious[k]), presses + 1
    return {"iou": round(current, 4), "presses": presses, "reached": current >= TARGET}


def _run(name: str, inputs, gts: dict, browser, tmp: Path) -> list[dict]:  # noqa: ANN001
    """Both page modes (a, b) on fresh sessions, then the nine-DoF simulation; one row per object."""
    from selenium.webdriver.common.by import By

    from catfree3d.annotate.browser import wait_idle
    from catfree3d.annotate.serve import AppServer, open_session

    rows: dict[tuple[int, int], dict] = {}
    for mode, actions, target in (("a", DEPTH_TURN, None), ("b", NUDGES, TARGET)):
        out = tmp / f"{name}_{mode}.json"
        opened = open_session(inputs, out, threads=2)
        server = AppServer(opened)
        driver = browser.driver
        try:
            driver.get(server.start())
            wait_idle(driver)
            session = opened.session
            for index, entry in enumerate(session.images):
                if index:
                    driver.find_element(By.ID, "next-image").click()
                    wait_idle(driver)
                assert driver.execute_script("return window.cf3d.index") == index
                for k, o in enumerate(list(entry.objects)):
                    gt = gts[(index, k)]
                    row = rows.setdefault((index, k), {"set": name, "image": entry.name, "label": o.label,
                                                       "depth_start": round(o.depth, 3),
                                                       "depth_gt": round(float(gt[:, 2].mean()), 3)})
                    result = _annotate(driver, session, out, index, o.id, gt, actions, target, CAP[mode])
                    row["iou_model"] = result["iou_start"]
                    row[mode] = {k2: v for k2, v in result.items() if k2 != "iou_start"}
                    if mode == "a":
                        row["c"] = _nine_dof(gt, o.bbox2D, o.depth, entry.K)
        finally:
            server.stop()
            opened.lock.close()
    return list(rows.values())


def _summary(rows: list[dict]) -> dict:
    def med(xs: list[float]) -> float | None:
        return round(statistics.median(xs), 3) if xs else None

    out = {"objects": len(rows), "iou_model_mean": round(statistics.mean(r["iou_model"] for r in rows), 3),
           "a_iou_mean": round(statistics.mean(r["a"]["iou"] for r in rows), 3),
           "a_iou_median": med([r["a"]["iou"] for r in rows]),
           "a_presses_median": med([r["a"]["presses"] for r in rows]),
           "a_reached_0.7": sum(r["a"]["iou"] >= TARGET for r in rows)}
    for mode in ("b", "c"):
        reached = [r[mode]["presses"] for r in rows if r[mode]["reached"]]
        out[f"{mode}_reached_0.7"] = len(reached)
        out[f"{mode}_presses_median_when_reached"] = med(reached)
        out[f"{mode}_presses_mean_when_reached"] = round(statistics.mean(reached), 1) if reached else None
    both = [r for r in rows if r["b"]["reached"] and r["c"]["reached"]]
    out["objects_reached_by_b_and_c"] = len(both)
    out["b_presses_median_on_those"] = med([r["b"]["presses"] for r in both])
    out["c_presses_median_on_those"] = med([r["c"]["presses"] for r in both])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=5, help="synthetic test images")
    parser.add_argument("--seed", type=int, default=3000)
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args()

    from catfree3d.annotate.browser import Browser
    from catfree3d.annotate.load import Inputs
    from catfree3d.data import load_omni3d

    ex = ROOT / "examples"
    rows = []
    with tempfile.TemporaryDirectory() as tmp_name, Browser(size=(1280, 900)) as browser:
        tmp = Path(tmp_name)
        # the shipped example: its boxes.json (2D boxes, depths) against examples/scene_gt.json
        gt_example = load_omni3d(ex / "scene_gt.json")
        boxes = json.loads((ex / "boxes.json").read_text())
        by_box = {tuple(o.bbox2D_tight): o for o in gt_example.objects()}
        gts = {(0, k): by_box[tuple(b["bbox"])].bbox3D_cam for k, b in enumerate(boxes)}
        rows += _run("example", Inputs(images=[str(ex / "scene.jpg")], boxes=ex / "boxes.json",
                                       K_file=ex / "K.json"), gts, browser, tmp)
        # synthetic test images: GT 2D boxes and K, depth from the depth maps
        synth = tmp / "synth"
        subprocess.run([str(Path(sys.executable).with_name("catfree3d")), "synth", "--out", str(synth), "--images",
                        str(args.images), "--split", "test", "--seed", str(args.seed), "--size", "384"],
                       check=True, capture_output=True, timeout=600)
        ds = load_omni3d(synth / "test.json")
        prompts = {"images": [], "annotations": []}
        gts = {}
        for index, rec in enumerate(ds.images):
            prompts["images"].append({"id": rec.id, "file_path": rec.file_path.name, "K": rec.K.tolist(),
                                      "width": rec.width, "height": rec.height})
            kept = [o for o in rec.objects if not o.ignore and np.isfinite(o.bbox2D_tight).all()]
            for k, o in enumerate(kept):
                prompts["annotations"].append({"id": o.id, "image_id": rec.id, "category_name": o.category,
                                               "bbox2D_tight": o.bbox2D_tight.tolist()})
                gts[(index, k)] = o.bbox3D_cam
        (tmp / "prompts.json").write_text(json.dumps(prompts))
        rows += _run("synthetic", Inputs(images=[str(synth / "images")], boxes=tmp / "prompts.json",
                                         depth_map=synth / "depth"), gts, browser, tmp)
    result = {
        "command": f"python benchmarks/annotate_session.py --images {args.images} --seed {args.seed}",
        "target_iou": TARGET, "caps": CAP,
        "summary": {name: _summary([r for r in rows if r["set"] == name]) for name in ("example", "synthetic")},
        "rows": rows,
    }
    text = json.dumps(result, indent=1)
    if args.out is not None:
        args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
