"""`catfree3d doctor`: is this installation able to run? Versions, providers, the bundle, a 1-image self-test.

Checks, in order (each ``ok``, ``warn`` or ``FAIL``; the exit code is 1 when any check fails, else 0):

- ``python`` / ``platform``: interpreter and machine (x86_64, aarch64, ...);
- ``packages``: catfree3d, numpy, onnxruntime, opencv, typer versions, and the optional extras present;
- ``onnxruntime``: exactly one onnxruntime distribution installed (``onnxruntime``, ``onnxruntime-gpu``, ...: they
  share the ``onnxruntime`` module, so two of them shadow each other and which one runs is an accident);
- ``providers``: the execution providers this onnxruntime build offers;
- ``bundle``: the bundle's manifest, every file's size and sha256, its spec and graph headers
  (:meth:`catfree3d.runtime.bundle.Bundle.load`), with ``--variant`` the variant's graphs; ``warn`` for a spec
  format older than this catfree3d writes (it runs, but ``catfree3d upgrade-bundle`` makes a format-4 bundle's
  preprocessing cheaper);
- ``self-test``: a :class:`catfree3d.Detector3D` on the requested providers predicts two boxes on a synthetic
  512 x 384 image; the boxes must be finite with the given depths, and the providers that ran are reported with
  the median latency of 3 predictions after a warm-up.
"""

from __future__ import annotations

import json
import platform
import statistics
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Optional

import typer

#: onnxruntime distributions that all install the ``onnxruntime`` module.
ORT_DISTRIBUTIONS = ("onnxruntime", "onnxruntime-gpu", "onnxruntime-directml", "onnxruntime-openvino",
                     "onnxruntime-qnn", "onnxruntime-training")
#: Optional packages and the extra that installs them.
OPTIONAL = {"torch": "train", "onnx": "train", "numba": "train", "scipy": "eval", "matplotlib": "eval"}


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _self_test(bundle: Path | None, variant: str | None, providers: list[str] | None) -> tuple[str, str]:
    import numpy as np

    from catfree3d.detector import Detector3D

    detector = Detector3D(bundle, providers=providers, variant=variant)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (384, 512, 3), dtype=np.uint8)
    boxes, depths = [[60.0, 80.0, 220.0, 300.0], [280.0, 120.0, 470.0, 260.0]], [2.5, 4.0]
    K = [[450.0, 0.0, 255.5], [0.0, 450.0, 191.5], [0.0, 0.0, 1.0]]
    result = detector.predict(image, boxes, depths, K)
    ok = (len(result) == 2 and np.all(np.isfinite(result.corners)) and np.all(result.dimensions > 0)
          and np.allclose(result.centers[:, 2], depths))
    times = []
    for _ in range(3):
        start = time.perf_counter()
        detector.predict(image, boxes, depths, K)
        times.append(time.perf_counter() - start)
    detail = (f"2 boxes on a 512x384 image in {statistics.median(times) * 1e3:.1f} ms (median of 3) on "
              f"{', '.join(detector.providers)}{f', variant {variant}' if variant else ''}")
    return ("ok" if ok else "FAIL"), (detail if ok else f"unexpected boxes: {result.to_json()[:200]}")


def diagnose(bundle: Path | None, variant: str | None, providers: list[str] | None) -> list[dict[str, str]]:
    """Every check as ``{"check", "status" (ok / warn / FAIL), "detail"}``; see the module docstring."""
    import catfree3d

    checks: list[dict[str, str]] = []

    def add(check: str, status: str, detail: str) -> None:
        checks.append({"check": check, "status": status, "detail": detail})

    add("python", "ok", f"{platform.python_implementation()} {platform.python_version()}")
    add("platform", "ok", f"{platform.system()} {platform.machine()}")
    core = {name: _version(dist) for name, dist in (("numpy", "numpy"), ("opencv", "opencv-python-headless"),
                                                    ("typer", "typer"))}
    if core["opencv"] is None:
        core["opencv"] = _version("opencv-python") or _version("opencv-contrib-python")
    extras = [f"{name} {_version(name)} ([{extra}])" if _version(name) else f"no {name} ([{extra}])"
              for name, extra in OPTIONAL.items()]
    add("packages", "ok" if all(core.values()) else "FAIL",
        f"catfree3d {catfree3d.__version__}, " + ", ".join(f"{k} {v}" for k, v in core.items()) + "; "
        + ", ".join(extras))
    installed = {d: v for d in ORT_DISTRIBUTIONS if (v := _version(d))}
    if len(installed) == 1:
        add("onnxruntime", "ok", ", ".join(f"{d} {v}" for d, v in installed.items()))
    else:
        add("onnxruntime", "FAIL", ("several distributions share the onnxruntime module and shadow each other: "
                                    + ", ".join(f"{d} {v}" for d, v in installed.items())
                                    + "; uninstall all of them, then install one (docs/DEPLOY.md)")
            if installed else "not installed")
    try:
        import onnxruntime as ort

        add("providers", "ok", f"onnxruntime {ort.__version__} offers {', '.join(ort.get_available_providers())}")
    except ImportError as exc:
        add("providers", "FAIL", f"import onnxruntime failed: {exc}")
        return checks
    from catfree3d.errors import BundleError, InputError
    from catfree3d.models_spec import SPEC_FORMAT_VERSION, UPGRADABLE_FORMAT
    from catfree3d.runtime.bundle import Bundle, default_bundle_path

    path = default_bundle_path() if bundle is None else bundle
    try:
        loaded = Bundle.load(path, variant=variant)
    except (BundleError, InputError) as exc:
        add("bundle", "FAIL", f"{path.name}: {exc}")
        return checks
    variants = ", ".join(loaded.manifest.get("variants") or {}) or "none"
    detail = (f"{path.name}: {len(loaded.manifest['files'])} files match their sha256, spec and graph headers "
              f"valid; spec format {loaded.spec.format_version}; checkpoint {loaded.checkpoint_sha256[:12]}; "
              f"variants: {variants}")
    if loaded.spec.format_version < SPEC_FORMAT_VERSION:
        how = (f"`catfree3d upgrade-bundle {path} --out NEW`" if loaded.spec.format_version == UPGRADABLE_FORMAT
               else "export its checkpoint anew")
        add("bundle", "warn", f"{detail}; its backbone takes a normalised float image, one float copy per view "
                              f"more than format {SPEC_FORMAT_VERSION}: {how}")
    else:
        add("bundle", "ok", detail)
    try:
        status, detail = _self_test(bundle, variant, providers)
    except (BundleError, InputError) as exc:
        status, detail = "FAIL", str(exc)
    add("self-test", status, detail)
    return checks


def doctor(
    bundle: Optional[Path] = typer.Option(None, "--bundle", help="Bundle folder (default: the shipped one)."),
    variant: Optional[str] = typer.Option(None, "--variant", help="Check a bundle variant too, e.g. int8."),
    providers: Optional[str] = typer.Option(
        None, "--providers", help="Execution providers for the self-test, comma-separated (default CPU)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the checks as JSON."),
) -> None:
    """Check the installation: versions, onnxruntime and its providers, the bundle, and a 1-image self-test."""
    provider_list = [p.strip() for p in providers.split(",") if p.strip()] if providers else None
    checks = diagnose(bundle, variant, provider_list)
    failed = any(c["status"] == "FAIL" for c in checks)
    if as_json:
        typer.echo(json.dumps({"ok": not failed, "checks": checks}, indent=2))
    else:
        for c in checks:
            typer.echo(f"{c['status']:>4}  {c['check']:<12} {c['detail']}")
        typer.echo("catfree3d doctor: " + ("something is wrong (FAIL above)" if failed else "all checks passed"))
    sys.exit(1 if failed else 0)


def register(app: typer.Typer) -> None:
    """Add ``doctor`` to the app."""
    app.command("doctor")(doctor)
