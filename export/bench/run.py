"""The benchmark coordinator: one worker process per thread count, cold starts, compute efficiency, the report.

This process never creates an onnxruntime session or imports torch: every measurement runs in a fresh child
(:mod:`catfree3d.export.bench.worker`, :mod:`catfree3d.export.bench.coldstart`) whose environment fixes the thread counts and
OMP_WAIT_POLICY=PASSIVE before anything is imported. The report is a JSON-serialisable dict (milliseconds unless
a key says otherwise); :mod:`catfree3d.export.bench.report` renders it as Markdown and checks the latency targets.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

from catfree3d.errors import InputError
from catfree3d.export.bench.machine import cpu_info, library_versions, load_average
from catfree3d.paths import display_path
from catfree3d.runtime.bundle import Bundle, sha256_file
from catfree3d.runtime.sessions import resolve_providers
from catfree3d.runtime.preprocess import LetterboxTransform

#: How the report describes the torch side's weights (``settings.torch_weights``).
TORCH_WEIGHTS = {"checkpoint": "the bundle's training checkpoint",
                 "random": "random head weights (ImageNet backbone) built from the bundle manifest's model_config: "
                           "no checkpoint found; the same computation, so the same latency"}
#: Fresh processes measured for the cold start (the report gives their median).
COLD_STARTS = 3
#: The reference configuration of the latency targets: 5 objects, 1 DDIM step (10 proposals, 2 threads,
#: 512 x 512 image).
HEADLINE = {"objects": 5, "steps": 1, "samples": 10, "threads": 2, "image_size": 512}


@dataclass(frozen=True)
class BenchOptions:
    """What ``catfree3d bench`` measures. ``time_budget_s`` bounds the grid's timed rounds of each thread count
    (every configuration keeps at least a few rounds); ``ckpt`` None takes the bundle manifest's checkpoint."""

    bundle: Path
    image_size: int = 512
    objects: tuple[int, ...] = (1, 5, 20)
    samples: int = 10
    steps: tuple[int, ...] = (1, 5)
    threads: tuple[int, ...] = (1, 2)
    providers: tuple[str, ...] | None = None
    compare_torch: bool = False
    ckpt: Path | None = None
    repeats: int = 50
    warmup: int = 3
    time_budget_s: float | None = 180.0
    scaling: bool = True
    scaling_repeats: int = 10
    int8: bool = True
    mirror: bool | None = None  #: the mirrored view (None: the bundle's ``sampling.mirror``)
    refine: bool | None = None  #: the refinement of tight boxes (None: where the bundle's spec has ``sampling.refine``)


def resolve_checkpoint(bundle: Bundle, ckpt: Path | None) -> Path | None:
    """The training checkpoint the bundle was exported from: ``ckpt`` if given, else the manifest's checkpoint
    file name looked up in the bundle folder, beside it, and in the run folder of its training config (relative
    to the working folder). Its sha256 must be the manifest's; InputError otherwise, naming the file. None when
    ``ckpt`` is None and no such file is found (a fresh clone): the torch side is then built from the manifest's
    recorded model config with random head weights (:func:`catfree3d.export.bench.worker.torch_model`), which
    times the same computation, since weights do not change latency."""
    want = bundle.checkpoint_sha256
    if ckpt is not None:
        if not Path(ckpt).is_file():
            raise InputError(f"{ckpt}: checkpoint not found")
        if sha256_file(Path(ckpt)) != want:
            raise InputError(f"{ckpt}: not the checkpoint this bundle was exported from (sha256 differs from "
                             f"the manifest's {want[:12]})")
        return Path(ckpt)
    name = bundle.manifest["checkpoint"].get("file") or "last.pt"
    out = ((bundle.manifest.get("training") or {}).get("train_config") or {}).get("out") or ""
    candidates = [bundle.path / name, bundle.path.parent / name]
    if out:
        candidates += [Path(out) / name, Path("runs") / Path(out).name / name]
    for candidate in candidates:
        if candidate.is_file() and sha256_file(candidate) == want:
            return candidate
    if not isinstance((bundle.manifest.get("training") or {}).get("model_config"), dict):
        raise InputError(f"{bundle.path.name}: no {name} with the manifest's sha256 {want[:12]} in "
                         f"{', '.join(display_path(c.parent) for c in candidates)}, and the manifest records no "
                         "model_config to build the torch side from; pass --ckpt")
    return None


def thread_env(threads: int) -> dict[str, str]:
    """The environment of a child measuring at ``threads`` threads (BLAS/OpenMP pools sized, OpenMP passive)."""
    env = dict(os.environ)
    for key in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[key] = str(threads)
    env["OMP_WAIT_POLICY"] = "PASSIVE"
    return env


def _child(args: list[str], env: dict[str, str], on_line: Callable[[str], None] = lambda line: None) -> str:
    """Run ``python -m ...args`` and return its stdout; each stdout line also goes to ``on_line``. A failure
    raises RuntimeError with the child's last stderr line (or InputError/BundleError's one-line message)."""
    with tempfile.TemporaryFile(mode="w+") as err:
        proc = subprocess.Popen([sys.executable, "-m", *args], stdout=subprocess.PIPE, stderr=err, text=True,
                                env=env)
        lines = []
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            on_line(line.rstrip("\n"))
        code = proc.wait()
        if code != 0:
            err.seek(0)
            tail = [line for line in err.read().strip().splitlines() if line.strip()]
            last = tail[-1] if tail else f"exit code {code}"
            if last.startswith(("catfree3d.runtime.errors.InputError", "catfree3d.runtime.errors.BundleError")):
                raise InputError(last.split(": ", 1)[-1])
            raise RuntimeError(f"{args[0]} failed: {last}")
    return "".join(lines)


def cold_start(bundle: Path, image_size: int, objects: int, threads: int, mirror: bool, refine: bool,
               runs: int = COLD_STARTS) -> dict[str, Any]:
    """Median over ``runs`` fresh processes of import / load / first prediction seconds (with the mirrored view
    and the box refinement or not), the whole process's wall time (interpreter start-up included) and its peak
    RSS."""
    results = []
    for _ in range(runs):
        start = time.perf_counter()
        out = _child(["catfree3d.export.bench.coldstart", str(bundle), str(image_size), str(objects), str(threads),
                      str(int(mirror)), str(int(refine))], thread_env(threads))
        record = json.loads(out.strip().splitlines()[-1])
        record["process_wall_s"] = time.perf_counter() - start
        results.append(record)
    summary = {key: statistics.median(r[key] for r in results) for key in results[0]}
    return {**summary, "runs": runs, "threads": threads, "image_size": image_size, "objects": objects}


def backbone_input_size(bundle: Bundle, image_size: int) -> tuple[int, int]:
    """(W, H) px of the backbone input for a square ``image_size`` image under the bundle's letterbox."""
    return LetterboxTransform.for_spec(image_size, image_size, bundle.spec.image).input_size


def run_bench(options: BenchOptions, progress: Callable[[str, int, int], None] = lambda what, done, total: None
              ) -> dict[str, Any]:
    """Measure everything ``options`` asks for; returns the report (see the module docstring)."""
    for name, values in (("objects", options.objects), ("steps", options.steps), ("threads", options.threads)):
        if not values or any(v < 1 for v in values):
            raise InputError(f"--{name}: need positive integers, got {list(values)}")
    if options.samples < 1 or options.repeats < 1 or options.image_size < 1:
        raise InputError("--samples, --repeats and --image-size must be positive")
    bundle = Bundle.load(options.bundle)
    providers = resolve_providers(list(options.providers) if options.providers else None)
    if max(options.steps) > bundle.spec.diffusion.T:
        raise InputError(f"--steps: at most T={bundle.spec.diffusion.T}, got {max(options.steps)}")
    ckpt = resolve_checkpoint(bundle, options.ckpt) if options.compare_torch else None
    variants = sorted(bundle.manifest.get("variants") or {}) if options.int8 else []
    mirror = bundle.spec.sampling.mirror if options.mirror is None else options.mirror
    views = 2 if mirror else 1  # backbone passes per prediction
    refine = bundle.spec.sampling.refine is not None if options.refine is None else options.refine
    if refine and bundle.spec.sampling.refine is None:
        raise InputError("--refine: this bundle's spec has no sampling.refine")
    headline = [HEADLINE["objects"], HEADLINE["steps"]]
    if headline[0] not in options.objects or headline[1] not in options.steps:
        headline = [options.objects[0], options.steps[0]]

    load_before = load_average()
    workers = []
    with tempfile.TemporaryDirectory(prefix="catfree3d-bench-") as tmp:
        for i, threads in enumerate(options.threads):
            config = {"bundle": str(Path(options.bundle).resolve()), "ckpt": None if ckpt is None else str(ckpt),
                      "providers": providers, "threads": threads, "image_size": options.image_size,
                      "objects": list(options.objects), "samples": options.samples, "steps": list(options.steps),
                      "repeats": options.repeats, "warmup": options.warmup, "variants": variants,
                      "time_budget_s": None if options.time_budget_s is None
                      else options.time_budget_s / len(options.threads),
                      "compare_torch": options.compare_torch, "headline": headline, "mirror": mirror,
                      "refine": refine,
                      "scaling": options.scaling and i == options.threads.index(max(options.threads)),
                      "scaling_repeats": options.scaling_repeats}
            cfg, res = Path(tmp) / f"config_{threads}.json", Path(tmp) / f"result_{threads}.json"
            cfg.write_text(json.dumps(config), encoding="utf-8")

            def on_line(line: str, threads: int = threads) -> None:
                if line.startswith("progress "):
                    done, total = (int(v) for v in line.split()[1:3])
                    progress(f"{threads} thread(s)", done, total)

            _child(["catfree3d.export.bench.worker", str(cfg), str(res)], thread_env(threads), on_line)
            workers.append(json.loads(res.read_text(encoding="utf-8")))
    progress("cold start", 0, COLD_STARTS)
    cold = cold_start(Path(options.bundle).resolve(), options.image_size, headline[0], max(options.threads), mirror,
                      refine)

    size = backbone_input_size(bundle, options.image_size)
    from catfree3d.export.bench.compute import graph_macs

    image = bundle.spec.graphs["backbone"].inputs[0]
    macs = graph_macs(bundle.graph_files["backbone"], image.resolve(bundle.spec.sizes(H=size[1], W=size[0])))
    compute = []
    for worker in workers:
        backbone_ms = statistics.median(run["engines"]["onnxruntime"]["stages"]["backbone"]["median_ms"]
                                        for run in worker["runs"])
        achieved = 2 * views * macs["total"] / (backbone_ms / 1e3) / 1e9
        peak = max(worker["matmul_peak_gflops"]["numpy"], worker["matmul_peak_gflops"]["onnxruntime"])
        compute.append({"threads": worker["threads"], "backbone_ms": backbone_ms, "achieved_gflops": achieved,
                        "matmul_peak_gflops": worker["matmul_peak_gflops"], "fraction_of_peak": achieved / peak})

    by_size = []
    scaling_worker = next((w for w in workers if w["scaling"]), None)
    if scaling_worker is not None:
        peak = max(scaling_worker["matmul_peak_gflops"]["numpy"], scaling_worker["matmul_peak_gflops"]["onnxruntime"])
        for point in scaling_worker["scaling"]["input_size"]:
            side = point["input_long_side"]
            count = graph_macs(bundle.graph_files["backbone"], image.resolve(bundle.spec.sizes(H=side, W=side)))["total"]
            backbone_ms = point["stages"]["backbone"]["median_ms"]
            achieved = 2 * views * count / (backbone_ms / 1e3) / 1e9
            by_size.append({"input": [side, side], "macs": count, "backbone_ms": backbone_ms,
                            "achieved_gflops": achieved, "fraction_of_peak": achieved / peak})

    settings = asdict(options)
    settings.update(bundle=display_path(options.bundle), ckpt=None if ckpt is None else display_path(ckpt),
                    torch_weights=None if not options.compare_torch else TORCH_WEIGHTS["checkpoint" if ckpt else
                                                                                       "random"],
                    providers=providers, headline={"objects": headline[0], "steps": headline[1]}, mirror=mirror,
                    refine=refine)
    scaling = next(({"threads": w["threads"], **w["scaling"]} for w in workers if w["scaling"]), None)
    report = {
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "settings": settings,
        "bundle": {"name": display_path(options.bundle), "checkpoint_sha256": bundle.checkpoint_sha256,
                   "objective": bundle.spec.diffusion.objective, "T": bundle.spec.diffusion.T,
                   "letterbox_long_side": max(size), "backbone_input": list(size),
                   "variants": variants},
        "machine": cpu_info(), "load_average": {"before": load_before, "after": load_average()},
        "libraries": library_versions(),
        "workers": [{k: v for k, v in w.items() if k != "scaling"} for w in workers],
        "scaling": scaling,
        "cold_start": cold,
        "backbone_compute": {"macs": macs, "input": list(size), "count": "Conv/MatMul/Gemm MACs of the ONNX graph "
                             "after shape inference at the backbone input", "by_threads": compute,
                             "by_input_size": by_size},
    }
    from catfree3d.export.bench.report import acceptance

    report["acceptance"] = acceptance(report)
    return report
