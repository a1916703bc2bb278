"""Property-based fuzzing of `catfree3d predict` over boxes.json, K.json and depth inputs (hypothesis).

Whatever the files hold, a run either succeeds (exit 0, a complete output with one finite record per box) or
refuses (exit 2, one `error:` line, no output file); never exit 1, a traceback, a warning or a temporary file left
behind. The default suite runs a few hundred examples; ``-m slow`` runs 2,500.
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

import catfree3d.detector
from catfree3d.cli import main

W, H = 64, 48
#: The near plane bbox2D_proj clips at (metres, catfree3d.runtime.geometry.box_to_2d's default).
NEAR_M = 0.05

#: Numbers as a careless or hostile JSON file holds them: huge, tiny, negative, non-finite, huge integers, booleans.
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-10, max_value=80),
    st.integers(min_value=-(10 ** 30), max_value=10 ** 30),
    st.integers(min_value=0, max_value=70),
    st.sampled_from([10 ** 400, -(10 ** 400), True, False, 0, 1e-300, 1e300, 5e-324]),
)
json_scalars = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=8))
json_values = st.recursive(json_scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                                 st.dictionaries(st.text(max_size=5), inner,
                                                                                 max_size=4)), max_leaves=12)
box = st.one_of(st.lists(numbers, min_size=4, max_size=4), st.lists(json_scalars, max_size=5),
                st.tuples(st.floats(-5, 40), st.floats(-5, 30), st.floats(0, 70), st.floats(0, 55)).map(list))
depth_value = st.one_of(numbers, st.floats(0.01, 50), st.none(), st.text(max_size=3))
box_object = st.fixed_dictionaries({"bbox": box}, optional={"depth": depth_value, "label": json_values})
plausible_box = st.tuples(st.floats(-5, 60), st.floats(-5, 45), st.floats(0.01, 80), st.floats(0.01, 60)).map(
    lambda b: [b[0], b[1], b[0] + b[2], b[1] + b[3]])
plausible_object = st.fixed_dictionaries({"bbox": plausible_box},
                                         optional={"depth": st.one_of(st.floats(0.002, 9000), depth_value),
                                                   "label": json_values})
boxes_doc = st.one_of(
    st.lists(plausible_box, max_size=5),
    st.lists(plausible_object, max_size=5),
    st.lists(plausible_object, max_size=5),
    st.lists(box, max_size=4),
    st.lists(box_object, max_size=4),
    st.lists(st.one_of(box, box_object, json_values), max_size=3),
    json_values,
)
plausible_K = st.tuples(st.floats(1, 6000), st.floats(1, 6000), st.floats(-60, 120), st.floats(-45, 90),
                        st.floats(-1, 1)).map(lambda f: [[f[0], f[4], f[2]], [0, f[1], f[3]], [0, 0, 1]])
K_doc = st.one_of(
    plausible_K,
    plausible_K,
    plausible_K,
    st.lists(st.lists(numbers, min_size=3, max_size=3), min_size=3, max_size=3),
    st.fixed_dictionaries({k: numbers for k in ("fx", "fy", "cx", "cy")}),
    st.fixed_dictionaries({"K": json_values}),
    json_values,
)
depth_map = st.one_of(
    st.none(),
    st.none(),
    st.tuples(st.just((H, W)), st.just("<f8"), st.sampled_from([0.0, 2.5, np.nan, 1e-300])),
    st.tuples(st.sampled_from([(H, W), (H, W, 1), (W, H), (H, W, 3), (3,), (0, 0)]),
              st.sampled_from(["<f8", "<f4", ">f8", "<i2", "<u2", "|b1", "<c8"]),
              st.sampled_from([0.0, -1.0, 2.5, np.nan, np.inf, 1e300, 1e-300])),
)
plausible_depth = st.floats(0.0011, 9999).map(repr)
cli_depth = st.one_of(plausible_depth, plausible_depth, plausible_depth, st.none(),
                      st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=4))


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("fuzz")
    rng = np.random.default_rng(3)
    cv2.imwrite(str(folder / "im.png"), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    return folder


@pytest.fixture(scope="module")
def cached_detector(tiny_bundle: Path) -> catfree3d.detector.Detector3D:
    """The tiny-bundle detector, its backbone run once: every example uses the same image, and the fuzzed inputs
    (boxes, K, depths) enter after the backbone."""
    detector = catfree3d.detector.Detector3D(tiny_bundle)
    pipeline = detector._pipeline
    encode, cache = pipeline.encode_image, {}

    def encode_once(image_rgb: np.ndarray, *args, **kwargs):
        key = image_rgb.tobytes()
        if key not in cache:
            cache[key] = encode(image_rgb, *args, **kwargs)
        return cache[key]

    pipeline.encode_image = encode_once
    return detector


def _write_depth_map(path: Path, spec: tuple) -> None:
    shape, dtype, fill = spec
    arr = np.full(shape, 3.0, dtype=np.float64)
    if arr.size:
        arr.flat[:: max(1, arr.size // 7)] = fill
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # casting nan/inf to integer dtypes while building the input
        np.save(path, arr.astype(dtype))


def check_run(scene: Path, detector: catfree3d.detector.Detector3D, monkeypatch: pytest.MonkeyPatch,
              capsys: pytest.CaptureFixture[str], boxes: object, K: object, dmap: tuple | None, depth: str | None
              ) -> None:
    """One fuzz example: write the inputs, run `predict` in-process, check the outcome's contract."""
    work = Path(tempfile.mkdtemp(dir=scene))
    (work / "boxes.json").write_text(json.dumps(boxes))
    (work / "K.json").write_text(json.dumps(K))
    args = ["catfree3d", "predict", str(scene / "im.png"), "--boxes", str(work / "boxes.json"), "--K",
            str(work / "K.json"), "--samples", "2", "--out", str(work / "out.json")]
    if dmap is not None:
        _write_depth_map(work / "depth.npy", dmap)
        args += ["--depth-map", str(work / "depth.npy")]
    elif depth is not None:
        args += ["--depth", depth]
    before = sorted(p.name for p in work.iterdir())
    monkeypatch.setattr(sys, "argv", args)
    monkeypatch.setattr(catfree3d.detector, "Detector3D", lambda *a, **k: detector)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any numpy RuntimeWarning fails the example
        with pytest.raises(SystemExit) as exc:
            main()
    code = int(exc.value.code or 0)
    event(f"exit {code}")
    out, err = capsys.readouterr()
    assert out == "" and "Traceback" not in err
    after = sorted(p.name for p in work.iterdir())
    if code == 2:
        assert err.startswith("error: ") and err.count("\n") == 1, err
        assert after == before, after  # no output, no temporary file
        return
    assert code == 0, err
    assert after == sorted(before + ["out.json"]), after
    doc = json.loads((work / "out.json").read_text())
    if isinstance(boxes, list):  # a plain list: one record per input box
        assert len(doc["boxes"]) == len(boxes)
    for record in doc["boxes"]:
        for key in ("center_cam", "dimensions", "R_cam", "bbox3D_cam", "bbox2D_proj", "confidence"):
            values = np.ravel(np.array(record[key], dtype=object))
            if key == "bbox2D_proj" and max(c[2] for c in record["bbox3D_cam"]) < NEAR_M:
                assert all(v is None for v in values)  # wholly nearer than the near plane: no projection (null)
                continue
            assert all(isinstance(v, float) and math.isfinite(v) for v in values), (key, record[key])


SUPPRESS = [HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large]


@settings(max_examples=300, deadline=None, suppress_health_check=SUPPRESS, database=None)
@given(boxes=boxes_doc, K=K_doc, dmap=depth_map, depth=cli_depth)
# found by a CI run: a box 1e19 px wide at fx = 1 puts corners 1e19 m out, where clipping at the near plane rounded
# a cut point's z to 0 (geometry.box_to_2d)
@example(boxes=[[-1.2057803518541429e+19, -29102465617.0, 0.0, 0.0]], K=[[1.0, 0.0, 0.0], [0, 1.0, 0.0], [0, 0, 1]],
         dmap=None, depth="1.0")
# found by a test run: a box 5e37 px wide overflowed float32 in the backbone input's pixels (inputs.BOX_REACH)
@example(boxes=[[-4.916043077630464e+37, 0.0, 0.0, 1.0]], K=[[1.0, 0.0, 0.0], [0, 1.0, 0.0], [0, 0, 1]],
         dmap=None, depth="1.0")
def test_fuzz_predict(scene, cached_detector, monkeypatch, capsys, boxes, K, dmap, depth) -> None:
    check_run(scene, cached_detector, monkeypatch, capsys, boxes, K, dmap, depth)


@pytest.mark.slow
@settings(max_examples=2500, deadline=None, suppress_health_check=SUPPRESS, database=None)
@given(boxes=boxes_doc, K=K_doc, dmap=depth_map, depth=cli_depth)
def test_fuzz_predict_slow(scene, cached_detector, monkeypatch, capsys, boxes, K, dmap, depth) -> None:
    check_run(scene, cached_detector, monkeypatch, capsys, boxes, K, dmap, depth)
