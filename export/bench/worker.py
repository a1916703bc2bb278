"""One benchmark process for one thread count: ``python -m catfree3d.export.bench.worker CONFIG.json RESULT.json``.

onnxruntime sizes its global thread pool once per process, so the coordinator (:mod:`catfree3d.export.bench.run`)
starts one worker per thread count, with OMP_NUM_THREADS / OPENBLAS_NUM_THREADS / MKL_NUM_THREADS set to it and
OMP_WAIT_POLICY=PASSIVE (otherwise torch's OpenMP threads spin-wait on the cores onnxruntime's pool needs) in its
environment before anything is imported.

For every (objects, steps) configuration the engines (onnxruntime fp32, the int8 variant, torch eager) run
:meth:`catfree3d.runtime.sampler.Sampler.predict` (stage-timed) in turn within each repeat, the order rotating
from one repeat to the next, so machine drift reaches all of them alike; ratios are medians of the per-repeat
ratios. Progress lines ``progress DONE TOTAL`` go to stdout; the result is written to RESULT.json. Times are
milliseconds.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable

#: Stage summaries: the median and this percentile over the repeats.
PERCENTILE = 90
#: Scaling sweeps: one axis varied at a time around the base configuration (5 objects, 1 step, the grid's
#: proposals, the bundle's letterbox size); "input_size" is the letterbox long side of a square image.
SCALING_AXES = {"objects": (1, 2, 5, 10, 20, 50), "samples": (1, 5, 10, 20, 50), "steps": (1, 2, 5, 10),
                "input_size": (256, 384, 512, 640)}
SCALING_BASE_OBJECTS = 5
#: Fewest timed rounds of a configuration, whatever the time budget.
MIN_REPEATS = 5


def summarize(values_ms: list[float]) -> dict[str, float]:
    """{"median_ms", "p90_ms"} of a list of milliseconds."""
    import numpy as np

    return {"median_ms": float(np.median(values_ms)), f"p{PERCENTILE}_ms": float(np.percentile(values_ms, PERCENTILE))}


def _stage_summary(records: list[dict[str, float]], objects: int) -> dict[str, Any]:
    """Summaries of per-repeat stage seconds: every stage, the denoise sum, the glue sum, total, objects/s."""
    from catfree3d.export.bench.stages import GLUE_STAGES

    names = list(records[0])
    ms = {name: [r[name] * 1e3 for r in records] for name in names}
    ms["denoise"] = [sum(r[n] for n in names if n.startswith("denoise_")) * 1e3 for r in records]
    ms["glue"] = [sum(r.get(n, 0.0) for n in GLUE_STAGES) * 1e3 for r in records]
    ms["total"] = [r["total"] * 1e3 for r in records]
    out = {name: summarize(values) for name, values in ms.items()}
    median_total = out["total"]["median_ms"]
    return {"stages": out, "objects_per_s": objects / (median_total / 1e3),
            "glue_share": out["glue"]["median_ms"] / median_total}


def _timed(run: Callable[[Any], Any]) -> Callable[[], dict[str, float]]:
    """A runner: one call of ``run(clock)`` -> per-stage seconds plus its wall-clock ``total``."""
    from catfree3d.export.bench.stages import StageClock

    def runner() -> dict[str, float]:
        clock = StageClock()
        start = time.perf_counter()
        run(clock)
        total = time.perf_counter() - start
        return {**clock.seconds, "total": total}

    return runner


def interleave(runners: dict[str, Callable[[], dict[str, float]]], repeats: int, warmup: int,
               budget_s: float | None = None, tick: Callable[[], None] = lambda: None
               ) -> dict[str, list[dict[str, float]]]:
    """``warmup`` untimed calls of each runner, then up to ``repeats`` rounds in which every runner runs once,
    the order rotating by one each round; rounds stop early once ``budget_s`` seconds have passed (after at least
    :data:`MIN_REPEATS`). Returns each runner's per-round records."""
    names = list(runners)
    for name in names:
        for _ in range(warmup):
            runners[name]()
    records: dict[str, list[dict[str, float]]] = {name: [] for name in names}
    start = time.perf_counter()
    for r in range(repeats):
        if budget_s is not None and r >= MIN_REPEATS and time.perf_counter() - start > budget_s:
            break
        for k in range(len(names)):
            name = names[(r + k) % len(names)]
            records[name].append(runners[name]())
        tick()
    return records


def _seconds(record: dict[str, float], stage: str) -> float:
    """A stage's seconds in one record; ``denoise`` is the sum of the per-step ``denoise_i``."""
    if stage == "denoise":
        return sum(v for k, v in record.items() if k.startswith("denoise_"))
    return record[stage]


def _paired_ratio(a: list[dict[str, float]], b: list[dict[str, float]], stage: str = "total") -> float:
    """Median over rounds of a[stage] / b[stage] (each round measured side by side)."""
    import numpy as np

    return float(np.median([_seconds(x, stage) / _seconds(y, stage) for x, y in zip(a, b)]))


def torch_model(bundle: Any) -> Any:
    """The torch model of the bundle manifest's recorded ``model_config`` and diffusion schedule, head weights
    random (seed 0), eval mode: for timing torch when the training checkpoint is not at hand."""
    import numpy as np
    import torch

    from catfree3d.export.model import CatFree3D, ModelConfig

    torch.manual_seed(0)
    config = ModelConfig.from_dict(bundle.manifest["training"]["model_config"])
    return CatFree3D(config, np.asarray(bundle.spec.diffusion.alphas_cumprod)).eval()


def run_worker(config: dict[str, Any], progress: Callable[[int, int], None] = lambda done, total: None
               ) -> dict[str, Any]:
    """Measure everything ``config`` asks for at one thread count (keys: bundle, ckpt, providers, threads,
    image_size, objects, samples, steps, repeats, warmup, time_budget_s (seconds for the whole grid, or None),
    variants, compare_torch, headline, scaling, scaling_repeats). Returns the worker's part of the report."""
    from catfree3d.export.bench.compute import matmul_peak
    from catfree3d.export.bench.machine import load_average, peak_rss_mb
    from catfree3d.export.bench.stages import letterbox_spec, make_scene
    from catfree3d.runtime.bundle import Bundle
    from catfree3d.runtime.pipeline import OrtEngine, Pipeline
    from catfree3d.runtime.sampler import Sampler

    load_start = load_average()
    threads, samples, repeats, warmup = config["threads"], config["samples"], config["repeats"], config["warmup"]
    bundle = Bundle.load(config["bundle"])
    spec = bundle.spec
    modes = {"mirror": config["mirror"], "refine": config["refine"]}
    engines = {"onnxruntime": Sampler(OrtEngine(bundle, config["providers"], threads), spec, **modes)}
    for variant in config["variants"]:
        engines[f"onnxruntime-{variant}"] = Sampler(OrtEngine(Bundle.load(config["bundle"], variant=variant),
                                                              config["providers"], threads), spec, **modes)
    if config["compare_torch"]:
        import torch

        from catfree3d.export.checkpoint import load_checkpoint
        from catfree3d.export.torch_engine import torch_sampler

        torch.set_num_threads(threads)
        model = load_checkpoint(config["ckpt"])[0] if config["ckpt"] else torch_model(bundle)
        engines["torch"] = torch_sampler(model, spec, **modes)
    pipeline = Pipeline(bundle, config["providers"], threads, **modes)

    grid = [(n, s) for n in config["objects"] for s in config["steps"]]
    budget = None if config["time_budget_s"] is None else config["time_budget_s"] / len(grid)
    scaling_points = sum(len(v) for v in SCALING_AXES.values()) if config["scaling"] else 0
    total_ticks, done = len(grid) * repeats + scaling_points, 0

    def tick(to: int | None = None) -> None:
        nonlocal done
        done = done + 1 if to is None else to
        progress(done, total_ticks)

    runs = []
    for index, (objects, steps) in enumerate(grid):
        scene = make_scene(config["image_size"], objects, seed=objects)
        runners = {name: _timed(lambda clock, e=engine, sc=scene, st=steps: e.predict(
                       sc.image, sc.boxes, sc.depths, sc.K, samples=samples, steps=st, clock=clock))
                   for name, engine in engines.items()}
        headline = [objects, steps] == config["headline"]
        if headline:  # Pipeline.predict without a clock beside the timed runs: timing must not add any cost
            runners["pipeline.predict"] = _timed(lambda clock, sc=scene, st=steps: pipeline.predict(
                sc.image, sc.boxes, sc.depths, sc.K, samples=samples, steps=st))
        records = interleave(runners, repeats, warmup, budget, tick)
        tick((index + 1) * repeats)  # a configuration stopped by the time budget skips its remaining rounds
        entry: dict[str, Any] = {"objects": objects, "steps": steps, "samples": samples,
                                 "repeats": len(records["onnxruntime"]), "engines": {}}
        for name in engines:
            entry["engines"][name] = _stage_summary(records[name], objects)
        if headline:
            entry["pipeline_predict"] = summarize([r["total"] * 1e3 for r in records["pipeline.predict"]])
        ratios = {}
        if "torch" in records:
            ratios["torch_over_onnxruntime"] = _paired_ratio(records["torch"], records["onnxruntime"])
            for stage in ("backbone", "prompt_encoder", "denoise"):
                ratios[f"torch_over_onnxruntime.{stage}"] = _paired_ratio(records["torch"], records["onnxruntime"],
                                                                          stage)
        for variant in config["variants"]:
            name = f"onnxruntime-{variant}"
            ratios[f"onnxruntime_over_{name}"] = _paired_ratio(records["onnxruntime"], records[name])
            ratios[f"onnxruntime_over_{name}.backbone"] = _paired_ratio(records["onnxruntime"], records[name],
                                                                        "backbone")
        entry["ratios"] = ratios
        runs.append(entry)

    scaling = {}
    if config["scaling"]:
        ort = engines["onnxruntime"]
        for axis, values in SCALING_AXES.items():  # the points of an axis interleaved, like the engines
            points, runners = [], {}
            for value in values:
                point = {"value": value, "objects": value if axis == "objects" else SCALING_BASE_OBJECTS,
                         "samples": value if axis == "samples" else samples,
                         "steps": value if axis == "steps" else 1}
                image_spec = letterbox_spec(spec, value if axis == "input_size" else None)
                point["input_long_side"] = image_spec.input_long_side
                scene = make_scene(value if axis == "input_size" else config["image_size"], point["objects"],
                                   seed=point["objects"])
                runners[value] = _timed(lambda clock, sc=scene, pt=point, im=image_spec: ort.predict(
                    sc.image, sc.boxes, sc.depths, sc.K, samples=pt["samples"], steps=pt["steps"], clock=clock,
                    image_spec=im))
                points.append(point)
            records = interleave(runners, config["scaling_repeats"], 1)
            for point in points:
                point.update(_stage_summary(records[point["value"]], point["objects"]))
                tick()
            scaling[axis] = points

    result: dict[str, Any] = {"threads": threads, "providers": list(engines["onnxruntime"].engine.providers),
                              "load_average": {"start": load_start, "end": load_average()},
                              "runs": runs, "scaling": scaling}
    result["matmul_peak_gflops"] = matmul_peak(config["providers"])
    if "torch" in engines:
        import torch

        result["torch_threads"] = torch.get_num_threads()
    result["peak_rss_mb"] = peak_rss_mb()
    return result


def main(argv: list[str] | None = None) -> int:
    """Entry point of the worker process: read CONFIG.json, measure, write RESULT.json."""
    args = sys.argv[1:] if argv is None else argv
    config = json.loads(Path(args[0]).read_text(encoding="utf-8"))
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch is imported (the coordinator sets it too)

    def progress(done: int, total: int) -> None:
        print(f"progress {done} {total}", flush=True)

    result = run_worker(config, progress)
    Path(args[1]).write_text(json.dumps(result), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
