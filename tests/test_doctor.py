"""`catfree3d doctor`, `python -m catfree3d`, and the install line printed for a missing extra."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import run_cli


def test_doctor_passes_on_a_good_install(tiny_bundle: Path, monkeypatch, capsys) -> None:
    code, out, _ = run_cli(monkeypatch, capsys, "doctor", "--bundle", tiny_bundle, "--json")
    report = json.loads(out)
    assert code == 0 and report["ok"] is True
    checks = {c["check"]: c for c in report["checks"]}
    assert {"python", "platform", "packages", "onnxruntime", "providers", "bundle", "self-test"} <= set(checks)
    assert "CPUExecutionProvider" in checks["self-test"]["detail"] and " ms " in checks["self-test"]["detail"]


def test_doctor_fails_on_a_tampered_bundle(tiny_bundle: Path, tmp_path: Path, monkeypatch, capsys) -> None:
    bundle = Path(shutil.copytree(tiny_bundle, tmp_path / "bundle"))
    data = bytearray((bundle / "denoise_step.onnx").read_bytes())
    data[-1] ^= 1
    (bundle / "denoise_step.onnx").write_bytes(bytes(data))
    code, out, _ = run_cli(monkeypatch, capsys, "doctor", "--bundle", bundle)
    assert code == 1 and "FAIL  bundle" in out and "sha256" in out and "something is wrong" in out


def test_doctor_fails_when_two_onnxruntime_builds_shadow_each_other(tiny_bundle: Path, monkeypatch, capsys) -> None:
    from catfree3d.commands import doctor

    real = doctor._version
    monkeypatch.setattr(doctor, "_version", lambda d: "1.20.0" if d == "onnxruntime-gpu" else real(d))
    code, out, _ = run_cli(monkeypatch, capsys, "doctor", "--bundle", tiny_bundle)
    assert code == 1 and "FAIL  onnxruntime" in out and "shadow" in out and "onnxruntime-gpu 1.20.0" in out


def test_doctor_fails_for_a_provider_that_is_not_installed(tiny_bundle: Path, monkeypatch, capsys) -> None:
    code, out, _ = run_cli(monkeypatch, capsys, "doctor", "--bundle", tiny_bundle, "--providers", "tensorrt")
    assert code == 1 and "FAIL  self-test" in out and "'tensorrt' is not available" in out


def test_python_dash_m_runs_the_cli() -> None:
    import catfree3d

    done = subprocess.run([sys.executable, "-m", "catfree3d", "--version"], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.strip() == f"catfree3d {catfree3d.__version__}"


@pytest.mark.parametrize("blocked, args, extra", [
    (("torch",), ("train", "--data", "x.json", "--out", "runs/x"), "train"),
    (("torch", "onnx"), ("export", "--ckpt", "x.pt", "--out", "models/x"), "train"),
    (("numba",), ("synth", "--out", "data/x", "--images", "1"), "train"),
    (("scipy", "matplotlib"), ("eval", "--data", "x.json"), "eval"),
    (("torch",), ("bench", "--compare-torch"), "train"),
])
def test_a_missing_extra_names_its_install_line(blocked: tuple[str, ...], args: tuple[str, ...], extra: str,
                                                tmp_path: Path) -> None:
    """A fresh process where the extra's modules cannot be imported (as after a plain `pip install catfree3d`)."""
    code = (f"import sys; sys.modules.update(dict.fromkeys({list(blocked)!r})); "
            f"sys.argv = ['catfree3d', *{list(args)!r}]; from catfree3d.cli import main; main()")
    (tmp_path / "x.pt").write_bytes(b"not read")
    (tmp_path / "x.json").write_text("{}")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 2 and done.stdout == "", done.stderr
    assert done.stderr.startswith(f"error: catfree3d {args[0]} needs the '{extra}' extra (")
    assert done.stderr.endswith(f"is not installed): pip install 'catfree3d[{extra}]'\n")
