"""The runtime, the top-level package, the metrics and ``catfree3d --help`` never load torch or onnx.

Each check runs in a fresh interpreter (this test process may already hold torch from other tests).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

#: Top-level modules the runtime side must never load.
FORBIDDEN = ("torch", "onnx", "onnxscript")
#: Heavy optional modules that ``catfree3d --help`` and plain imports must not load either (imported lazily).
LAZY = ("scipy", "numba", "matplotlib", "catfree3d.export")


def _loaded_after(code: str) -> set[str]:
    """Module names in sys.modules after running ``code`` in a fresh interpreter."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def _hits(modules: set[str], names: tuple[str, ...]) -> list[str]:
    return sorted(m for m in modules if any(m == n or m.startswith(n + ".") for n in names))


IMPORTS = "import catfree3d, catfree3d.runtime, catfree3d.runtime.geometry, catfree3d.metrics, catfree3d.errors"
HELP = (
    "import sys\nsys.argv = ['catfree3d', '--help']\nfrom catfree3d.cli import main\n"
    "try:\n    main()\nexcept SystemExit as exc:\n    assert exc.code in (0, None), exc.code"
)


@pytest.mark.parametrize("code", [IMPORTS, HELP], ids=["imports", "help"])
def test_no_torch_or_onnx(code: str) -> None:
    assert _hits(_loaded_after(code), FORBIDDEN) == []


@pytest.mark.parametrize("code", [IMPORTS, HELP], ids=["imports", "help"])
def test_heavy_optional_modules_stay_lazy(code: str) -> None:
    assert _hits(_loaded_after(code), LAZY) == []


def test_console_script_help_and_version() -> None:
    script = Path(sys.executable).with_name("catfree3d")
    if not script.exists():
        pytest.skip("the catfree3d console script is not installed beside this interpreter")
    help_run = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=120)
    assert help_run.returncode == 0, help_run.stderr
    assert "Usage" in help_run.stdout
    version = subprocess.run([str(script), "--version"], capture_output=True, text=True, timeout=120)
    import catfree3d

    assert version.returncode == 0 and version.stdout.split() == ["catfree3d", catfree3d.__version__]
