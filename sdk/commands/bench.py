"""`catfree3d bench`: per-stage latency of the runtime (and torch eager), cold start, compute efficiency, scaling."""

from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path

import typer

from catfree3d.commands.progress import progress_bar
from catfree3d.errors import InputError
from catfree3d.paths import display_path


def _ints(option: str, text: str) -> tuple[int, ...]:
    """``"1,5,20"`` -> (1, 5, 20); InputError naming ``option`` for anything but positive integers."""
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise InputError(f"{option}: expected comma-separated positive integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise InputError(f"{option}: expected comma-separated positive integers, got {text!r}")
    return values


def register(app: typer.Typer) -> None:
    """Add this module's command(s) to the app."""

    @app.command("bench")
    def bench_command(
        bundle: Path | None = typer.Option(None, "--bundle", help="Bundle folder (default: the shipped model)."),
        image_size: int = typer.Option(512, "--image-size", min=32, help="Side of the square input image, px "
                                                                         "(letterboxed as the bundle says)."),
        objects: str = typer.Option("1,5,20", "--objects", help="Objects per image, comma-separated."),
        samples: int = typer.Option(10, "--samples", min=1, help="Proposals per object (N_eval)."),
        steps: str = typer.Option("1,5", "--steps", help="DDIM steps, comma-separated."),
        threads: str = typer.Option("1,2", "--threads", help="Thread counts, comma-separated (one process each)."),
        providers: str | None = typer.Option(None, "--providers", help="onnxruntime execution providers, "
                                                                       "comma-separated (default CPU)."),
        compare_torch: bool = typer.Option(False, "--compare-torch", help="Also run the torch modules in eager "
                                                                          "mode, interleaved, and report ratios."),
        ckpt: Path | None = typer.Option(None, "--ckpt", help="Checkpoint for --compare-torch (default: the one "
                                                              "the bundle manifest names, found by its sha256)."),
        repeats: int = typer.Option(50, "--repeats", min=1, help="Timed repeats per configuration (at most)."),
        warmup: int = typer.Option(3, "--warmup", min=0, help="Untimed runs per engine before timing."),
        time_budget: float = typer.Option(180.0, "--time-budget", min=0.0,
                                          help="Seconds of timed grid rounds in all (repeats stop early; 0: none)."),
        scaling: bool = typer.Option(True, "--scaling/--no-scaling", help="Sweep objects, proposals, steps, size."),
        scaling_repeats: int = typer.Option(10, "--scaling-repeats", min=1, help="Timed repeats per sweep point."),
        int8: bool = typer.Option(True, "--int8/--no-int8", help="Measure the bundle's int8 variant if it has one."),
        mirror: bool | None = typer.Option(None, "--mirror/--no-mirror", help="With or without the mirrored view "
                                           "(a second backbone pass; default: the bundle spec's sampling.mirror)."),
        refine: bool | None = typer.Option(None, "--refine/--no-refine", help="With or without the refinement of "
                                           "tight boxes (default: the bundle spec's sampling.refine)."),
        as_json: bool = typer.Option(False, "--json", help="Print the JSON report (default: the Markdown table)."),
        out: Path | None = typer.Option(None, "--out", help="Folder for report.json, report.md, bench_scaling.png."),
    ) -> None:
        """Per-stage latency (median, p90) of the numpy + onnxruntime pipeline on a synthetic scene, with the
        machine, versions, peak memory, cold start and the backbone's GFLOP/s against a measured matmul peak."""
        from catfree3d.extras import require_modules

        require_modules("onnx", "matplotlib", *(["torch"] if compare_torch else []))  # the train extra
        from catfree3d.export.bench.run import BenchOptions, run_bench
        from catfree3d.runtime.bundle import default_bundle_path

        options = BenchOptions(
            bundle=bundle or default_bundle_path(), image_size=image_size, objects=_ints("--objects", objects),
            samples=samples, steps=_ints("--steps", steps), threads=_ints("--threads", threads),
            providers=tuple(p.strip() for p in providers.split(",") if p.strip()) if providers else None,
            compare_torch=compare_torch, ckpt=ckpt, repeats=repeats, warmup=warmup,
            time_budget_s=time_budget or None, scaling=scaling, scaling_repeats=scaling_repeats, int8=int8,
            mirror=mirror, refine=refine)
        with progress_bar("bench") as bar:
            report = run_bench(options, lambda what, done, total: bar.update(what, done, total))
        words = [display_path(Path(a)) if Path(a).is_absolute() else a for a in sys.argv[1:]]
        report = {"command": " ".join(["catfree3d", *(shlex.quote(w) for w in words)]), **report}
        if out is not None:
            from catfree3d.export.bench.report import write_outputs

            write_outputs(report, out)
        if as_json:
            typer.echo(json.dumps(report, indent=2))
        else:
            from catfree3d.export.bench.report import to_markdown

            typer.echo(to_markdown(report))
