"""The shipped default bundle's predictions on the shipped example are pinned (`tests/fixtures/default_prediction.json`).

A refactoring of the runtime, the sampler or the CLI must not change what a user gets: every string, integer,
flag and key must be the pinned one, and every float within 1e-4 (absolute, or relative for large values) of it.
Not byte for byte, because onnxruntime's kernels differ with the CPU's instruction set (the previous bundle's
bytes, pinned on an AVX2 CPU, were not those an AVX-512 one printed); on one machine the output is byte-identical across runs and thread
counts (`tests/test_cli_predict.py`). The pin changes with the bundle or the output format; update it then with
the command in the test's docstring.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: from the bundle of checkpoint c4c501a0 (sdk/models/default: the previous default's network, the mean of the default
#: before it and its 6,000-step fine-tune with the dn prompt fields, plus the masked adapter trained alone; both
#: views, tight boxes refined; the example reads no mask, so only the checkpoint id moved), numpy 2.4.6, onnxruntime
#: 1.32.0, opencv 5.1.0, on an AVX-512 x86 CPU.
PINNED = REPO / "tests" / "fixtures" / "default_prediction.json"
TOLERANCE = 1e-4


def _mismatches(got: object, want: object, where: str = "$") -> list[str]:
    """Paths (``$.boxes[2].center_cam[0]``) where ``got`` differs from ``want``: floats beyond ``TOLERANCE``,
    anything else at all."""
    numbers = (int, float)
    if isinstance(want, float) or (isinstance(got, float) and isinstance(want, numbers)):
        close = (isinstance(got, numbers) and not isinstance(got, bool)
                 and math.isclose(got, want, rel_tol=TOLERANCE, abs_tol=TOLERANCE))
        return [] if close else [f"{where}: {got!r} != {want!r}"]
    if isinstance(want, dict) and isinstance(got, dict):
        if got.keys() != want.keys():
            return [f"{where}: keys {sorted(got)} != {sorted(want)}"]
        return [m for key in want for m in _mismatches(got[key], want[key], f"{where}.{key}")]
    if isinstance(want, list) and isinstance(got, list):
        if len(got) != len(want):
            return [f"{where}: {len(got)} items != {len(want)}"]
        return [m for i, (g, w) in enumerate(zip(got, want)) for m in _mismatches(g, w, f"{where}[{i}]")]
    return [] if type(got) is type(want) and got == want else [f"{where}: {got!r} != {want!r}"]


def test_default_bundle_predictions_match_the_pin() -> None:
    """``catfree3d predict examples/scene.jpg --boxes examples/boxes.json --K examples/K.json --all-proposals``
    (run from the repository root; ``> tests/fixtures/default_prediction.json`` re-pins)."""
    args = ["predict", "examples/scene.jpg", "--boxes", "examples/boxes.json", "--K", "examples/K.json",
            "--all-proposals"]
    run = subprocess.run([sys.executable, "-c", "from catfree3d.cli import main; main()", *args], cwd=REPO,
                         capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=120, check=False)
    assert run.returncode == 0, run.stderr.decode()
    mismatches = _mismatches(json.loads(run.stdout), json.loads(PINNED.read_text(encoding="utf-8")))
    assert not mismatches, f"{len(mismatches)} differences, first: {mismatches[:5]}"


def test_the_pin_comparison_catches_a_moved_box() -> None:
    """The comparison fails on what a refactoring could break: a coordinate moved by a millimetre, a changed flag,
    a lost proposal; and passes on a last-digit change."""
    want = json.loads(PINNED.read_text(encoding="utf-8"))
    assert not _mismatches(json.loads(json.dumps(want)), want)
    nudged = json.loads(json.dumps(want))
    nudged["boxes"][0]["center_cam"][0] += 1e-6
    assert not _mismatches(nudged, want)
    moved = json.loads(json.dumps(want))
    moved["boxes"][0]["center_cam"][0] += 1e-3
    assert _mismatches(moved, want) == [
        f"$.boxes[0].center_cam[0]: {moved['boxes'][0]['center_cam'][0]!r} != {want['boxes'][0]['center_cam'][0]!r}"]
    flag = json.loads(json.dumps(want))
    flag["boxes"][0]["out_of_range"] = not flag["boxes"][0]["out_of_range"]
    assert _mismatches(flag, want)
    lost = json.loads(json.dumps(want))
    lost["boxes"][0]["proposals"].pop()
    assert _mismatches(lost, want)
