"""`catfree3d bench`: a stage-timed run computes what Pipeline.predict computes, the report holds every stage,
engine, ratio and machine fact, and the command fails in one line on bad input. No absolute times are asserted.

Uses the tiny random-weight bundle of test_export_parity.py (exported once per test session).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from catfree3d.export.bench.machine import cpu_info
from catfree3d.export.bench.stages import GLUE_STAGES, StageClock, make_scene
from catfree3d.export.bench.worker import MIN_REPEATS, interleave
from catfree3d.errors import InputError
from catfree3d.runtime.bundle import MANIFEST_NAME, Bundle, sha256_file, write_manifest
from catfree3d.runtime.pipeline import OrtEngine
from catfree3d.runtime.sampler import Sampler
from conftest import build_tiny_bundle

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Path, Path]:
    """(bundle folder, checkpoint) of the tiny model, the bundle given a second backbone as an "int8" variant
    (a copy of the fp32 graph: the benchmark only needs a variant to measure, not a quantised one)."""
    source, ckpt = build_tiny_bundle(tmp_path_factory)
    folder = Path(shutil.copytree(source, tmp_path_factory.mktemp("bench") / "bundle"))
    shutil.copyfile(folder / "backbone.onnx", folder / "backbone_int8.onnx")
    manifest = json.loads((folder / MANIFEST_NAME).read_text())
    manifest["variants"] = {"int8": {"graphs": {"backbone": "backbone_int8.onnx"}}}
    write_manifest(folder, manifest)
    return folder, ckpt


@pytest.mark.parametrize("steps", [1, 3])
def test_timed_run_equals_pipeline_predict_and_times_every_stage(tiny, steps):
    from catfree3d.runtime.pipeline import Pipeline

    bundle = Bundle.load(tiny[0])
    scene = make_scene(96, 4, seed=3)
    clock = StageClock()
    got = Sampler(OrtEngine(bundle), bundle.spec).predict(scene.image, scene.boxes, scene.depths, scene.K,
                                                          samples=7, steps=steps, clock=clock)
    want = Pipeline(bundle).predict(scene.image, scene.boxes, scene.depths, scene.K, samples=7, steps=steps)
    np.testing.assert_array_equal(got.corners, want.corners)
    np.testing.assert_array_equal(got.mu, want.mu)
    expected = {"backbone", "prompt_encoder", *GLUE_STAGES, *(f"denoise_{i + 1}" for i in range(steps))}
    assert set(clock.seconds) == expected and all(v >= 0 for v in clock.seconds.values())


def test_torch_engine_runs_the_same_pipeline(tiny):
    from catfree3d.export.checkpoint import load_checkpoint
    from catfree3d.export.torch_engine import torch_sampler

    bundle = Bundle.load(tiny[0])
    scene = make_scene(96, 3, seed=1)
    args = (scene.image, scene.boxes, scene.depths, scene.K)
    ort_out = Sampler(OrtEngine(bundle), bundle.spec).predict(*args, samples=5, steps=2, clock=StageClock())
    torch_out = torch_sampler(load_checkpoint(tiny[1])[0], bundle.spec).predict(*args, samples=5, steps=2)
    np.testing.assert_allclose(torch_out.corners, ort_out.corners, atol=bundle.spec.parity.corners_m)


def test_interleave_rotates_the_order_and_stops_at_the_budget():
    calls: list[str] = []
    runners = {name: (lambda name=name: calls.append(name) or {"total": 0.0}) for name in "abc"}
    records = interleave(runners, repeats=3, warmup=1)
    assert calls[:3] == ["a", "b", "c"] and calls[3:] == ["a", "b", "c", "b", "c", "a", "c", "a", "b"]
    assert {k: len(v) for k, v in records.items()} == {"a": 3, "b": 3, "c": 3}
    stopped = interleave({"a": lambda: {"total": 0.0}}, repeats=100, warmup=0, budget_s=0.0)
    assert len(stopped["a"]) == MIN_REPEATS


def test_backbone_macs_match_the_documented_count_and_scale_with_area(tiny):
    from catfree3d.export.bench.compute import graph_macs

    path = Bundle.load(tiny[0]).graph_files["backbone"]
    full, quarter = graph_macs(path, (1, 512, 512, 3)), graph_macs(path, (1, 256, 256, 3))
    assert full["total"] == pytest.approx(1.90e9, rel=0.01)  # docs/BENCH.md: 1.90 GMAC at 512^2
    assert full["Conv"] == full["total"] and quarter["total"] * 4 == full["total"]


def test_cpu_info_reads_model_cores_and_isa_flags(tmp_path):
    text = "".join(f"processor\t: {i}\nmodel name\t: Test CPU 9000\nphysical id\t: 0\ncore id\t: {i // 2}\n"
                   "flags\t\t: fpu sse4_2 avx avx2 fma avx512f\n\n" for i in range(4))
    (tmp_path / "cpuinfo").write_text(text)
    info = cpu_info(tmp_path / "cpuinfo")
    assert info["model"] == "Test CPU 9000" and info["physical_cores"] == 2
    assert info["isa_flags"] == ["sse4_2", "avx", "avx2", "fma", "avx512f"]


def test_checkpoint_must_be_the_bundles(tiny, tmp_path):
    from catfree3d.export.bench.run import resolve_checkpoint

    bundle = Bundle.load(tiny[0])
    assert sha256_file(resolve_checkpoint(bundle, tiny[1])) == bundle.checkpoint_sha256
    (tmp_path / "other.pt").write_bytes(b"another checkpoint")
    with pytest.raises(InputError, match="other.pt: not the checkpoint this bundle was exported from"):
        resolve_checkpoint(bundle, tmp_path / "other.pt")
    assert resolve_checkpoint(bundle, None) is None  # none beside the copied bundle: torch from the config


@pytest.fixture(scope="module")
def report(tiny, tmp_path_factory):
    from catfree3d.export.bench.report import write_outputs
    from catfree3d.export.bench.run import BenchOptions, run_bench

    options = BenchOptions(bundle=tiny[0], image_size=96, objects=(1, 3), samples=4, steps=(1, 2), threads=(1, 2),
                           compare_torch=True, ckpt=tiny[1], repeats=2, warmup=0, time_budget_s=None,
                           scaling=True, scaling_repeats=1)
    result = run_bench(options)
    out = tmp_path_factory.mktemp("bench_out")
    return result, out, write_outputs(result, out)


def test_report_has_every_stage_engine_and_configuration(report):
    result = report[0]
    assert [w["threads"] for w in result["workers"]] == [1, 2]
    for worker in result["workers"]:
        assert worker["peak_rss_mb"] > 0 and worker["matmul_peak_gflops"]["numpy"] > 0
        assert [(r["objects"], r["steps"]) for r in worker["runs"]] == [(1, 1), (1, 2), (3, 1), (3, 2)]
        for run in worker["runs"]:
            assert set(run["engines"]) == {"onnxruntime", "onnxruntime-int8", "torch"} and run["repeats"] == 2
            for engine in run["engines"].values():
                stages = engine["stages"]
                expected = {"backbone", "prompt_encoder", "denoise", "glue", "total", *GLUE_STAGES,
                            *(f"denoise_{i + 1}" for i in range(run["steps"]))}
                assert set(stages) == expected
                assert all(0 <= s["median_ms"] <= s["p90_ms"] for s in stages.values())
                assert stages["glue"]["median_ms"] <= stages["total"]["median_ms"]
                assert 0 < engine["glue_share"] < 1 and engine["objects_per_s"] > 0
            assert all(v > 0 for v in run["ratios"].values())
            assert {"torch_over_onnxruntime", "onnxruntime_over_onnxruntime-int8"} <= set(run["ratios"])
    headline = result["workers"][0]["runs"][0]
    assert "pipeline_predict" in headline  # the reference 5 objects / 1 step are not in this grid: the first


def test_report_records_machine_compute_cold_start_and_budgets(report):
    result = report[0]
    assert result["machine"]["isa_flags"] is not None and result["libraries"]["onnxruntime"]
    assert result["bundle"]["backbone_input"] == [384, 384]  # 96 px images grow to the bundle's letterbox
    compute = result["backbone_compute"]
    assert compute["macs"]["total"] > 0 and all(0 < c["fraction_of_peak"] for c in compute["by_threads"])
    cold = result["cold_start"]
    assert 0 < cold["import_s"] < cold["total_s"] <= cold["process_wall_s"] and cold["peak_rss_mb"] > 0
    assert {row["criterion"] for row in result["acceptance"]} >= {"torch eager / onnxruntime",
                                                                 "numpy glue share of fp32 total"}
    by_name = {row["criterion"]: row for row in result["acceptance"]}
    assert by_name["end to end fp32 (ms)"]["measured"] is None  # not the 512 px reference: reported "not run"
    assert by_name["cold start: import + load + first prediction (s)"]["met"] is not None
    scaling = result["scaling"]
    assert scaling["threads"] == 2 and set(scaling) == {"threads", "objects", "samples", "steps", "input_size"}
    assert [p["input_long_side"] for p in scaling["input_size"]] == [p["value"] for p in scaling["input_size"]]
    by_size = compute["by_input_size"]
    assert [c["input"] for c in by_size] == [[v, v] for v in (256, 384, 512, 640)]
    assert by_size[2]["macs"] == 4 * by_size[0]["macs"]  # MACs grow with the area


def test_outputs_are_written_without_machine_paths(report, tiny):
    result, out, paths = report
    assert sorted(p.name for p in paths) == ["bench_scaling.png", "report.json", "report.md"]
    assert json.loads((out / "report.json").read_text()) == json.loads(json.dumps(result))
    markdown = (out / "report.md").read_text()
    assert "| 2 | 3 | 2 | 2 | torch |" in markdown and "not run" in markdown
    assert (out / "bench_scaling.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for text in (markdown, (out / "report.json").read_text()):
        assert str(tiny[0].parent) not in text and str(tiny[1].parent) not in text


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-c", "from catfree3d.cli import main; main()", *args],
                          capture_output=True, text=True, env=env, timeout=120)


def test_cli_prints_the_json_report_with_its_command(tiny, tmp_path):
    result = _cli("bench", "--bundle", str(tiny[0]), "--image-size", "64", "--objects", "2", "--steps", "1",
                  "--threads", "1", "--repeats", "1", "--warmup", "0", "--no-scaling", "--no-int8", "--json",
                  "--out", str(tmp_path / "out"))
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["command"].startswith("catfree3d bench --bundle bundle --image-size 64")
    assert set(report["workers"][0]["runs"][0]["engines"]) == {"onnxruntime"}
    assert (tmp_path / "out" / "report.md").read_text().startswith(f"`{report['command']}`")


def test_cli_reports_bad_input_in_one_line(tiny, tmp_path):
    result = _cli("bench", "--bundle", str(tiny[0]), "--objects", "1,x")
    assert result.returncode == 2 and result.stderr.strip() == "error: --objects: expected comma-separated " \
                                                               "positive integers, got '1,x'"
    result = _cli("bench", "--bundle", str(tmp_path / "nothing"))
    assert result.returncode == 2 and result.stderr.strip().startswith("error: ") and "nothing" in result.stderr
    result = _cli("bench", "--bundle", str(tiny[0]), "--providers", "NoSuchProvider")
    assert result.returncode == 2 and "NoSuchProvider" in result.stderr and len(result.stderr.splitlines()) == 1


def test_compare_torch_without_a_checkpoint_builds_torch_from_the_manifest(tiny, tmp_path, monkeypatch):
    """A fresh clone has no last.pt: the torch side comes from the manifest's model_config (random head weights)."""
    from catfree3d.export.bench.report import to_markdown
    from catfree3d.export.bench.run import BenchOptions, run_bench

    monkeypatch.chdir(tmp_path)  # no runs/ folder with the checkpoint here
    options = BenchOptions(bundle=tiny[0], image_size=64, objects=(2,), samples=2, steps=(1,), threads=(1,),
                           compare_torch=True, repeats=1, warmup=0, time_budget_s=None, scaling=False, int8=False)
    result = run_bench(options)
    assert result["settings"]["ckpt"] is None and result["settings"]["torch_weights"].startswith("random")
    run = result["workers"][0]["runs"][0]
    assert run["engines"]["torch"]["stages"]["total"]["median_ms"] > 0
    assert run["ratios"]["torch_over_onnxruntime"] > 0
    assert "torch eager weights: random head weights" in to_markdown(result)
