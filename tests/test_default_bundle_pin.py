"""The shipped default bundle's predictions on the shipped example are pinned byte for byte (sha256 of the JSON).

A refactoring of the runtime, the sampler or the CLI must not change a single byte of what a user gets. The pin
changes only with the bundle, the output format or a new release of numpy, onnxruntime or opencv; update it then,
with the command in the test's docstring.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: sha256 of the JSON below, from the bundle of checkpoint 0e10e598 (sdk/models/default: the mirrored view on, its
#: confidence refitted with it, tight boxes refined) with numpy 2.4.6, onnxruntime 1.32.0 and opencv 5.1.0 (other
#: releases of these may move the last printed digits: re-pin then).
PREDICTION_SHA256 = "885fc5b027392a5b8edfd04e95934119adac167166797237c87f31321d892629"


def test_default_bundle_predictions_are_byte_identical() -> None:
    """``catfree3d predict examples/scene.jpg --boxes examples/boxes.json --K examples/K.json --all-proposals``
    (run from the repository root; ``| sha256sum`` gives the pin)."""
    args = ["predict", "examples/scene.jpg", "--boxes", "examples/boxes.json", "--K", "examples/K.json",
            "--all-proposals"]
    run = subprocess.run([sys.executable, "-c", "from catfree3d.cli import main; main()", *args], cwd=REPO,
                         capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=120)
    assert run.returncode == 0, run.stderr.decode()
    assert hashlib.sha256(run.stdout).hexdigest() == PREDICTION_SHA256
