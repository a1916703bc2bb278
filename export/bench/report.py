"""The benchmark report as Markdown, the project's latency targets checked against it, and the output files.

:func:`acceptance` compares the reference configuration (2 threads, 512 x 512 image, 5 objects, 10 proposals,
1 step) with the latency targets :data:`BUDGETS` (docs/BENCH.md); every figure is reported measured or
"not run", met or not. :func:`write_outputs` writes ``report.json``, ``report.md`` and the scaling plot
``bench_scaling.png`` into a folder, atomically.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from catfree3d.atomic import write_text_atomic
from catfree3d.export.bench.run import HEADLINE

#: The project's latency targets at the reference configuration (docs/BENCH.md, "Latency targets").
BUDGETS = {"fp32_total_ms": 30.0, "int8_total_ms": 20.0, "torch_over_ort": 3.0, "glue_share": 0.10,
           "cold_start_s": 1.5}
#: Engine columns in tables, in this order when present.
ENGINE_ORDER = ("onnxruntime", "onnxruntime-int8", "torch")
#: Sums listed after the single stages in the stage table.
SUMMARY_ROWS = ("denoise", "glue", "total")


def _find_run(report: dict[str, Any], threads: int, objects: int, steps: int) -> dict[str, Any] | None:
    for worker in report["workers"]:
        if worker["threads"] == threads:
            for run in worker["runs"]:
                if run["objects"] == objects and run["steps"] == steps and run["samples"] == HEADLINE["samples"]:
                    return run
    return None


def acceptance(report: dict[str, Any]) -> list[dict[str, Any]]:
    """Rows {criterion, target, measured, met} for the latency targets; ``measured``/``met`` are None when the
    reference configuration (or the int8 variant, or torch) was not part of the run."""
    s = report["settings"]
    run = (_find_run(report, HEADLINE["threads"], HEADLINE["objects"], HEADLINE["steps"])
           if s["image_size"] == HEADLINE["image_size"] else None)
    engines = run["engines"] if run else {}

    def total(engine: str) -> float | None:
        return engines[engine]["stages"]["total"]["median_ms"] if engine in engines else None

    ratio = run["ratios"].get("torch_over_onnxruntime") if run else None
    glue = engines["onnxruntime"]["glue_share"] if "onnxruntime" in engines else None
    cold = report["cold_start"]["total_s"]
    rows = [("end to end fp32 (ms)", f"< {BUDGETS['fp32_total_ms']:g}", total("onnxruntime"),
             lambda v: v < BUDGETS["fp32_total_ms"]),
            ("end to end int8 (ms)", f"< {BUDGETS['int8_total_ms']:g}", total("onnxruntime-int8"),
             lambda v: v < BUDGETS["int8_total_ms"]),
            ("torch eager / onnxruntime", f">= {BUDGETS['torch_over_ort']:g}", ratio,
             lambda v: v >= BUDGETS["torch_over_ort"]),
            ("numpy glue share of fp32 total", f"< {BUDGETS['glue_share']:.0%}", glue,
             lambda v: v < BUDGETS["glue_share"]),
            ("cold start: import + load + first prediction (s)", f"< {BUDGETS['cold_start_s']:g}", cold,
             lambda v: v < BUDGETS["cold_start_s"])]
    return [{"criterion": c, "target": t, "measured": m, "met": None if m is None else bool(ok(m))}
            for c, t, m, ok in rows]


def _ms(summary: dict[str, float]) -> str:
    return f"{summary['median_ms']:.1f} ({summary['p90_ms']:.1f})"


def _ratio_label(key: str) -> str:
    """``torch_over_onnxruntime.backbone`` -> ``torch / onnxruntime (backbone)``."""
    ratio, _, stage = key.partition(".")
    label = ratio.replace("_over_", " / ")
    return f"{label} ({stage})" if stage else f"{label} (end to end)"


def _engines(run: dict[str, Any]) -> list[str]:
    return [e for e in ENGINE_ORDER if e in run["engines"]] + [e for e in run["engines"] if e not in ENGINE_ORDER]


def to_markdown(report: dict[str, Any]) -> str:
    """The report as Markdown: setup, latency table, stage detail, ratios, compute, cold start, acceptance."""
    s, b, m, lib = report["settings"], report["bundle"], report["machine"], report["libraries"]
    size = f"{b['backbone_input'][0]}x{b['backbone_input'][1]}"
    lines = [f"`{report['command']}`", ""] if "command" in report else []
    lines += [f"Run {report['created_utc']}: bundle `{b['name']}` (checkpoint {b['checkpoint_sha256'][:12]}, "
              f"{b['objective']}, variants: {', '.join(b['variants']) or 'none'}).", "",
              f"- Machine: {m['model']}, {m['physical_cores']} physical cores / {m['logical_cpus']} logical CPUs "
              f"({m['usable_cpus']} usable), ISA: {' '.join(m['isa_flags'])}; load average before / after: "
              f"{report['load_average']['before']} / {report['load_average']['after']}.",
              "- Libraries: " + ", ".join(f"{k} {v}" for k, v in lib.items()) + "; providers: "
              f"{', '.join(s['providers'])}.",
              *([f"- torch eager weights: {s['torch_weights']}."] if s.get("torch_weights") else []),
              f"- Input: {s['image_size']}x{s['image_size']} image -> {size} backbone input (the bundle's "
              f"letterbox), {s['samples']} proposals; median (p90) ms over the repeats after {s['warmup']} warm-up "
              "runs, engines interleaved within each repeat.", ""]
    lines += ["| threads | objects | steps | repeats | engine | backbone | prompt encoder | denoise (all steps) "
              "| numpy glue | end to end | objects/s |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for worker in report["workers"]:
        for run in worker["runs"]:
            for engine in _engines(run):
                e = run["engines"][engine]
                st = e["stages"]
                lines.append(f"| {worker['threads']} | {run['objects']} | {run['steps']} | {run['repeats']} | "
                             f"{engine} | {_ms(st['backbone'])} | {_ms(st['prompt_encoder'])} | "
                             f"{_ms(st['denoise'])} | {_ms(st['glue'])} ({e['glue_share']:.0%}) | "
                             f"{_ms(st['total'])} | {e['objects_per_s']:.0f} |")
    head = s["headline"]
    for worker in report["workers"]:
        run = _find_run(report, worker["threads"], head["objects"], head["steps"])
        if run is None:
            continue
        engines = _engines(run)
        lines += ["", f"Stages at {worker['threads']} thread(s), {run['objects']} objects, {run['steps']} step(s) "
                  "(median (p90) ms):", "", "| stage | " + " | ".join(engines) + " |",
                  "|---|" + "---|" * len(engines)]
        names = [n for n in run["engines"]["onnxruntime"]["stages"] if n not in SUMMARY_ROWS] + list(SUMMARY_ROWS)
        for stage in names:
            cells = [_ms(run["engines"][e]["stages"][stage]) if stage in run["engines"][e]["stages"] else "-"
                     for e in engines]
            lines.append(f"| {stage} | " + " | ".join(cells) + " |")
        if "pipeline_predict" in run:
            lines += ["", "`Pipeline.predict` (no stage clock) measured beside the timed runs: "
                      f"{_ms(run['pipeline_predict'])} ms."]
    ratio_keys = sorted({k for w in report["workers"] for r in w["runs"] for k in r["ratios"]})
    if ratio_keys:
        labels = [_ratio_label(k) for k in ratio_keys]
        lines += ["", "Ratios (median of per-repeat ratios, measured side by side):", "",
                  "| threads | objects | steps | " + " | ".join(labels) + " |",
                  "|---|---|---|" + "---|" * len(ratio_keys)]
        for worker in report["workers"]:
            for run in worker["runs"]:
                cells = [f"{run['ratios'][k]:.2f}" if k in run["ratios"] else "-" for k in ratio_keys]
                lines.append(f"| {worker['threads']} | {run['objects']} | {run['steps']} | " + " | ".join(cells) + " |")
    bc = report["backbone_compute"]
    lines += ["", f"Backbone compute: {bc['macs']['total'] / 1e9:.3f} GMAC at {size} ({bc['count']}).", "",
              "| threads | backbone ms (median of configurations) | achieved GFLOP/s | matmul peak numpy / "
              "onnxruntime GFLOP/s | fraction of peak | peak RSS MiB | load average start / end |",
              "|---|---|---|---|---|---|---|"]
    for c, worker in zip(bc["by_threads"], report["workers"]):
        p = c["matmul_peak_gflops"]
        lines.append(f"| {c['threads']} | {c['backbone_ms']:.1f} | {c['achieved_gflops']:.0f} | {p['numpy']:.0f} / "
                     f"{p['onnxruntime']:.0f} | {c['fraction_of_peak']:.0%} | {worker['peak_rss_mb']:.0f} | "
                     f"{worker['load_average']['start']} / {worker['load_average']['end']} |")
    if bc["by_input_size"]:
        lines += ["", f"Backbone against its input size ({report['scaling']['threads']} threads, scaling sweep):",
                  "", "| input | GMAC | backbone ms | achieved GFLOP/s | fraction of peak |", "|---|---|---|---|---|"]
        for c in bc["by_input_size"]:
            lines.append(f"| {c['input'][0]}x{c['input'][1]} | {c['macs'] / 1e9:.2f} | {c['backbone_ms']:.1f} | "
                         f"{c['achieved_gflops']:.0f} | {c['fraction_of_peak']:.0%} |")
    cold = report["cold_start"]
    lines += ["", f"Cold start (fresh process, {cold['threads']} threads, median of {cold['runs']}): import "
              f"{cold['import_s']:.2f} s + bundle load {cold['load_s']:.2f} s + first prediction "
              f"{cold['first_predict_s']:.2f} s = {cold['total_s']:.2f} s; whole process with interpreter start-up "
              f"{cold['process_wall_s']:.2f} s; peak RSS of that runtime-only process {cold['peak_rss_mb']:.0f} MiB."]
    lines += ["", f"Latency targets ({HEADLINE['threads']} threads, {HEADLINE['image_size']}x"
              f"{HEADLINE['image_size']} image, {HEADLINE['objects']} objects, {HEADLINE['samples']} proposals, "
              f"{HEADLINE['steps']} step):", "", "| criterion | target | measured | met |", "|---|---|---|---|"]
    for row in report["acceptance"]:
        value = "not run" if row["measured"] is None else (
            f"{row['measured']:.1%}" if "share" in row["criterion"] else f"{row['measured']:.2f}")
        met = "-" if row["met"] is None else ("yes" if row["met"] else "no")
        lines.append(f"| {row['criterion']} | {row['target']} | {value} | {met} |")
    return "\n".join(lines) + "\n"


def write_outputs(report: dict[str, Any], out: Path) -> list[Path]:
    """``report.json``, ``report.md`` and (with scaling data) ``bench_scaling.png`` in ``out``; returns the paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "report.json", out / "report.md"]
    write_text_atomic(paths[0], json.dumps(report, indent=2) + "\n")
    write_text_atomic(paths[1], to_markdown(report))
    if report.get("scaling"):
        from catfree3d.export.bench.plot import plot_scaling

        paths.append(out / "bench_scaling.png")
        plot_scaling(report, paths[-1])
    return paths
